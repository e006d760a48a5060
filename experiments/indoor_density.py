"""How much exploration data a scene needs before even a perfect graph is locally right.

For each number of trajectories, the preset's exploration data are generated and every scene's
oracle graph (``indoor_probe.oracle_graph``: the recorded transitions plus every pair one action
apart, by the simulator's poses) is probed as ``--stage probe`` probes a learned one. Its d_G
local sign bounds what any h and f-dagger can give on that much data: Algorithm 1 descends p+,
p+ fits d_G, and where d_G's sign along recorded moves is a coin toss, so is greedy descent.
No network is involved; minutes on CPU.

With ``--descent`` each trajectory count also navigates the preset's test episodes (the same
episodes and keys as ``o4a indoor-nav``) by ``indoor_oracle.pose_graph_rows``: Algorithm 1 on
the oracle graph's d_G table, localised by the simulator's poses. Where that fails, no h, f or
p+ trained on this much data can succeed; where it succeeds, what is left is localisation.
``--pixels`` asks how much of that the images themselves keep (the nearest raw image in place
of the pose), and ``--set scene.wall_decor=0.5`` (any preset field) on which scenes.

    python -m experiments.indoor_density --preset quick --trajectories 12 48 120 --descent \\
        --out experiments/results/indoor_oracle_density
    python -m experiments.indoor_density --preset quick --trajectories 48 --descent --pixels \\
        --set scene.wall_decor=0.5 --out runs/decor0.5
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import jax
import numpy as np

from experiments import configs
from experiments import indoor_probe as probe
from experiments.indoor_o4a import group_by_world, load_scenes
from experiments.indoor_oracle import DESCENT_REPULSOR_M, LOOKUP_VERTICES, pose_graph_rows
from experiments.provenance import cpu_model, device_name, git_commit, result_paths
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from sims.indoor import explore, make_indoor


def density_rows(
    exp: configs.IndoorNavExperiment,
    trajectories: list[int],
    descent: bool = False,
    pixels: bool = False,
) -> tuple[list[dict], list[dict]]:
    """One row per (trajectory count, scene): samples, oracle closures and the oracle graph's
    :func:`indoor_probe.probe_graph` columns; with ``descent``, also the navigation rows of
    ``indoor_oracle.pose_graph_rows`` per (trajectory count, scene, bin).

    With ``pixels``, how far the images themselves tell places apart, still without a network:
    each scene row gets :func:`indoor_probe.probe_localisation` on the raw images
    (``pixels_*``), and ``descent`` adds the ``pixel_graph_descent`` rows (the same oracle
    table localised by the nearest raw images of the views rendered after each action). What
    the raw images cannot tell apart, h has to learn to."""
    scenes, _ = load_scenes(list(exp.scenes), [], exp.map_resolution, exp.seed, exp.scene)
    names = tuple(s.name for s in scenes)
    world, params = make_indoor(scenes, exp.world)
    k_data, _, k_eval = jax.random.split(jax.random.key(exp.seed), 3)  # indoor-nav's keys
    rows, descent_rows = [], []
    for count in trajectories:
        if count < len(scenes):
            raise ValueError(f"{count} trajectories leave some of the {len(scenes)} scenes empty")
        cfg = dataclasses.replace(exp.explore, num_trajectories=count)
        ds = group_by_world(explore(k_data, world, params, cfg, names))
        graphs = {}
        for w, scene in enumerate(scenes):
            sel = np.flatnonzero(ds.world == w)
            pose, traj = ds.pose[sel], ds.traj[sel]
            g = graphs[scene.plan.name] = probe.oracle_graph(pose, traj)
            row = probe.probe_graph(g, pose, traj, scene, np.random.default_rng([exp.seed, w]))
            rows.append(
                {
                    "trajectories": count,
                    "scene": scene.plan.name,
                    "samples": int(sel.size),
                    "oracle_closures": row["closures"],
                    "oracle_graph_geodesic_spearman": row["graph_geodesic_spearman"],
                    "oracle_graph_unreachable": row["graph_unreachable"],
                    "oracle_graph_local_sign": row["graph_local_sign"],
                }
            )
            if pixels:
                rows[-1].update(probe.pixel_localisation(ds.obs[sel], pose, traj, exp.seed, w))
        if descent:
            found = pose_graph_rows(graphs, ds, world, params, list(names), exp, k_eval)
            if pixels:
                found += pose_graph_rows(graphs, ds, world, params, list(names), exp, k_eval, True)
            descent_rows += [dict(r, trajectories=count) for r in found]
    return rows, descent_rows


def descent_table(rows: list[dict], bins: list[str]) -> str:
    """Markdown: SR / SPL per bin of each descent row (``pose_graph_descent``, with ``--pixels``
    also ``pixel_graph_descent``), averaged over scenes, per count."""
    keys = sorted({(r["method"], r["trajectories"]) for r in rows}, key=lambda k: (k[1], k[0]))
    head = "| trajectories | localised by | " + " | ".join(f"{b} SR / SPL" for b in bins)
    head += " | CFT |\n|---:|---|" + "---|" * len(bins) + "---:|\n"
    lines = []
    for method, c in keys:
        sel = [r for r in rows if r["trajectories"] == c and r["method"] == method]

        def mean(key, b=None, sel=sel):
            return float(np.mean([r[key] for r in sel if b is None or r["difficulty"] == b]))

        cells = [f"{mean('sr', b):.2f} / {mean('spl', b):.2f}" for b in bins]
        by = "the true pose" if method == "pose_graph_descent" else "the raw images"
        lines.append(f"| {c} | {by} | " + " | ".join(cells) + f" | {mean('cft'):.2f} |\n")
    return head + "".join(lines)


def density_table(rows: list[dict]) -> str:
    pixels = all("pixels_localisation_right" in r for r in rows)
    head = (
        "| trajectories | scene | samples | oracle closures | d_G vs geodesic (Spearman) "
        "| d_G local sign |"
    )
    rule = "|---:|---|---:|---:|---:|---:|"
    if pixels:
        head += " raw images localise (0.5 m, 30 deg) | (0.2 m, 10 deg) | over 2 m |"
        rule += "---:|---:|---:|"
    lines = []
    for r in rows:
        line = (
            f"| {r['trajectories']} | {r['scene']} | {r['samples']:,} | {r['oracle_closures']:,} "
            f"| {r['oracle_graph_geodesic_spearman']:.3f} | {r['oracle_graph_local_sign']:.3f} |"
        )
        if pixels:
            line += (
                f" {r['pixels_localisation_right']:.3f} | {r['pixels_localisation_fine']:.3f} "
                f"| {r['pixels_localisation_over_2m']:.3f} |"
            )
        lines.append(line + "\n")
    return head + "\n" + rule + "\n" + "".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", choices=sorted(configs.INDOOR_PRESETS), default="quick")
    p.add_argument("--trajectories", type=int, nargs="+", default=[12, 48, 120])
    p.add_argument("--descent", action="store_true", help="also navigate on the oracle table")
    p.add_argument(
        "--pixels",
        action="store_true",
        help="also how far the raw images localise (and, with --descent, navigate)",
    )
    p.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE", help="preset overrides")
    p.add_argument("--out", type=Path, required=True, help="writes OUT.json and OUT.md")
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    exp = configs.INDOOR_PRESETS[args.preset]()
    for assignment in args.set:
        exp = configs.override(exp, assignment)
    rows, descent = density_rows(exp, args.trajectories, args.descent, args.pixels)
    command = "python -m experiments.indoor_density " + " ".join(argv)
    record = {
        "rows": rows,
        "descent_rows": descent,
        "preset": args.preset,
        "set": args.set,
        "oracle": {"tol_m": probe.ORACLE_M, "tol_deg": probe.ORACLE_DEG},
        "command": command,
        "device": device_name(),
        "cpu": cpu_model(),
        "git_commit": git_commit(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    json_path, md_path = result_paths(args.out)
    write_json_atomic(json_path, record)
    text = (
        f"# Oracle graph against exploration data ({args.preset} preset)\n\n"
        f"`{command}` at commit {record['git_commit']}, {record['cpu']}.\n\n"
        f"Oracle closures: one action (FORWARD {probe.FORWARD_M} m, ROTATE {probe.TURN_DEG:g} "
        f"deg) from one pose lands within {probe.ORACLE_M} m and {probe.ORACLE_DEG:g} deg of "
        "the other; one unit per edge. Local sign: on recorded moves that change the geodesic "
        "distance to a random goal vertex by more than 0.1 m, the share where d_G(v -> goal) "
        "changes the same way (ties half; 0.5 is chance)."
    )
    if args.pixels:
        text += (
            " Raw images localise: for 1,000 samples, the nearest raw image (L2 over both "
            "cameras) of another trajectory lies within 0.5 m and 30 deg (the revisit test), "
            f"within {probe.ORACLE_M} m and {probe.ORACLE_DEG:g} deg, or over 2 m away."
        )
    text += "\n\n" + density_table(rows)
    if descent:
        bins = [b for b, _, _ in exp.bins]
        text += (
            "\nAlgorithm 1 on the oracle graph's d_G table (up to "
            f"{LOOKUP_VERTICES:,} vertices a scene), localised by the true pose after each "
            f"action (repulsors of {DESCENT_REPULSOR_M} m in pose space) or, with --pixels, "
            "also by the nearest raw images of the views rendered after it (repulsors of twice "
            "the median pixel distance of consecutive samples); oracle STOP; "
            f"{exp.episodes} episodes per bin and scene, at most {exp.max_steps} steps, "
            "averaged over the scenes:\n\n" + descent_table(descent, bins)
        )
    write_text_atomic(md_path, text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
