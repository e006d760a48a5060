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

    python -m experiments.indoor_density --preset quick --trajectories 12 48 120 --descent \\
        --out experiments/results/indoor_oracle_density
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
from experiments.provenance import cpu_model, device_name, git_commit
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from sims.indoor import explore, make_indoor


def density_rows(
    exp: configs.IndoorNavExperiment, trajectories: list[int], descent: bool = False
) -> tuple[list[dict], list[dict]]:
    """One row per (trajectory count, scene): samples, oracle closures and the oracle graph's
    :func:`indoor_probe.probe_graph` columns; with ``descent``, also the navigation rows of
    ``indoor_oracle.pose_graph_rows`` per (trajectory count, scene, bin)."""
    scenes, _ = load_scenes(list(exp.scenes), [], exp.map_resolution, exp.seed)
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
        if descent:
            found = pose_graph_rows(graphs, ds, world, params, list(names), exp, k_eval)
            descent_rows += [dict(r, trajectories=count) for r in found]
    return rows, descent_rows


def descent_table(rows: list[dict], bins: list[str]) -> str:
    """Markdown: SR / SPL per bin of pose_graph_descent, averaged over scenes, per count."""
    counts = sorted({r["trajectories"] for r in rows})
    head = "| trajectories | " + " | ".join(f"{b} SR / SPL" for b in bins) + " | CFT |\n"
    head += "|---:|" + "---|" * len(bins) + "---:|\n"
    lines = []
    for c in counts:
        sel = [r for r in rows if r["trajectories"] == c]

        def mean(key, b=None, sel=sel):
            return float(np.mean([r[key] for r in sel if b is None or r["difficulty"] == b]))

        cells = [f"{mean('sr', b):.2f} / {mean('spl', b):.2f}" for b in bins]
        lines.append(f"| {c} | " + " | ".join(cells) + f" | {mean('cft'):.2f} |\n")
    return head + "".join(lines)


def density_table(rows: list[dict]) -> str:
    head = (
        "| trajectories | scene | samples | oracle closures | d_G vs geodesic (Spearman) "
        "| d_G local sign |\n|---:|---|---:|---:|---:|---:|\n"
    )
    return head + "".join(
        f"| {r['trajectories']} | {r['scene']} | {r['samples']:,} | {r['oracle_closures']:,} "
        f"| {r['oracle_graph_geodesic_spearman']:.3f} | {r['oracle_graph_local_sign']:.3f} |\n"
        for r in rows
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", choices=sorted(configs.INDOOR_PRESETS), default="quick")
    p.add_argument("--trajectories", type=int, nargs="+", default=[12, 48, 120])
    p.add_argument("--descent", action="store_true", help="also navigate on the oracle table")
    p.add_argument("--out", type=Path, required=True, help="writes OUT.json and OUT.md")
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    exp = configs.INDOOR_PRESETS[args.preset]()
    rows, descent = density_rows(exp, args.trajectories, args.descent)
    command = "python -m experiments.indoor_density " + " ".join(argv)
    record = {
        "rows": rows,
        "descent_rows": descent,
        "preset": args.preset,
        "oracle": {"tol_m": probe.ORACLE_M, "tol_deg": probe.ORACLE_DEG},
        "command": command,
        "device": device_name(),
        "cpu": cpu_model(),
        "git_commit": git_commit(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out.with_suffix(".json"), record)
    text = (
        f"# Oracle graph against exploration data ({args.preset} preset)\n\n"
        f"`{command}` at commit {record['git_commit']}, {record['cpu']}.\n\n"
        f"Oracle closures: one action (FORWARD {probe.FORWARD_M} m, ROTATE {probe.TURN_DEG:g} "
        f"deg) from one pose lands within {probe.ORACLE_M} m and {probe.ORACLE_DEG:g} deg of "
        "the other; one unit per edge. Local sign: on recorded moves that change the geodesic "
        "distance to a random goal vertex by more than 0.1 m, the share where d_G(v -> goal) "
        "changes the same way (ties half; 0.5 is chance).\n\n" + density_table(rows)
    )
    if descent:
        bins = [b for b, _, _ in exp.bins]
        text += (
            "\nAlgorithm 1 on the oracle graph's d_G table (up to "
            f"{LOOKUP_VERTICES:,} vertices a scene), localised by the true pose after each "
            f"action; repulsors of {DESCENT_REPULSOR_M} m in pose space, oracle STOP; "
            f"{exp.episodes} episodes per bin and scene, at most {exp.max_steps} steps, "
            "averaged over the scenes:\n\n" + descent_table(descent, bins)
        )
    write_text_atomic(args.out.with_suffix(".md"), text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
