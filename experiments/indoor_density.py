"""How much exploration data a scene needs before even a perfect graph is locally right.

For each number of trajectories, the preset's exploration data are generated and every scene's
oracle graph (``indoor_probe.oracle_graph``: the recorded transitions plus every pair one action
apart, by the simulator's poses) is probed as ``--stage probe`` probes a learned one. Its d_G
local sign bounds what any h and f-dagger can give on that much data: Algorithm 1 descends p+,
p+ fits d_G, and where d_G's sign along recorded moves is a coin toss, so is greedy descent.
No network is involved; minutes on CPU.

    python -m experiments.indoor_density --preset quick --trajectories 12 48 120 \\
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
from experiments.provenance import cpu_model, device_name, git_commit
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from sims.indoor import explore, make_indoor


def density_rows(exp: configs.IndoorNavExperiment, trajectories: list[int]) -> list[dict]:
    """One row per (trajectory count, scene): samples, oracle closures and the oracle graph's
    :func:`indoor_probe.probe_graph` columns."""
    scenes, _ = load_scenes(list(exp.scenes), [], exp.map_resolution, exp.seed)
    names = tuple(s.name for s in scenes)
    world, params = make_indoor(scenes, exp.world)
    k_data = jax.random.split(jax.random.key(exp.seed), 3)[0]
    rows = []
    for count in trajectories:
        if count < len(scenes):
            raise ValueError(f"{count} trajectories leave some of the {len(scenes)} scenes empty")
        cfg = dataclasses.replace(exp.explore, num_trajectories=count)
        ds = group_by_world(explore(k_data, world, params, cfg, names))
        for w, scene in enumerate(scenes):
            sel = np.flatnonzero(ds.world == w)
            pose, traj = ds.pose[sel], ds.traj[sel]
            g = probe.oracle_graph(pose, traj)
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
    return rows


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
    p.add_argument("--out", type=Path, required=True, help="writes OUT.json and OUT.md")
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    exp = configs.INDOOR_PRESETS[args.preset]()
    rows = density_rows(exp, args.trajectories)
    command = "python -m experiments.indoor_density " + " ".join(argv)
    record = {
        "rows": rows,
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
    write_text_atomic(args.out.with_suffix(".md"), text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
