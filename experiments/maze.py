"""Table 4.1: One-4-All on the maze worlds, from exploration data to a results table.

Glue only: the data come from ``sims.maze``, the learning from ``o4a_jax.pipeline``, the metrics
from ``o4a_jax.metrics``. Outputs in ``--out DIR``: ``results.json`` / ``results.md`` (one row per
test maze and a mean row), ``metrics.jsonl`` (training curves), ``graph.png`` and ``pca.png``
(Fig. 4.4), ``data/`` (the exploration datasets) and ``checkpoints/`` (resumable stages).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

from experiments import configs, figures, maze_baselines, progress
from experiments.provenance import device_name, git_commit
from o4a_jax import data as data_lib
from o4a_jax import metrics, navigate, pipeline, sharding
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from sims.maze import env as maze_env
from sims.maze import explore, layout


def _load_or_explore(
    name: str, world, params, key, cfg: explore.ExploreConfig, path: Path
) -> data_lib.Dataset:
    """Exploration data for one maze, cached on disk (regenerated if the config differs)."""
    walls = np.asarray(params.walls).tolist()
    meta = {"maze": name, "explore": dataclasses.asdict(cfg), "walls": walls}
    meta["key"] = np.asarray(jax.random.key_data(key)).tolist()
    manifest = path / "manifest.json"
    if manifest.is_file() and json.loads(manifest.read_text()).get("meta") == meta:
        return data_lib.load(path)
    ds = explore.explore(world, params, key, cfg, name=name)
    data_lib.save(path, ds, **meta)
    return ds


def graph_quality(graph, ds: data_lib.Dataset) -> dict:
    """How many loop closures join cells one move apart (ground truth; evaluation only)."""
    rc = ds.pose[graph.first_sample, :2]
    cheb = np.abs(rc[graph.src] - rc[graph.dst]).max(1)
    closures = ~graph.is_chain
    return {
        "nodes": graph.num_nodes,
        "edges": graph.num_edges,
        "loop_closures": int(closures.sum()),
        "closure_precision": float(np.mean(cheb[closures] <= 1)) if closures.any() else 1.0,
        "closures_over_3_cells": int((closures & (cheb > 3)).sum()),
    }


def results_table(rows: list[dict], title: str) -> str:
    several = len({r.get("method", "o4a") for r in rows}) > 1
    lines = [
        f"### {title}",
        "",
        "| " + ("method | " if several else "") + "maze | SR | SSR | SPL | mean steps | episodes |",
        "|---|---|---|---|---|---|" + ("---|" if several else ""),
    ]
    for r in rows:
        lines.append(
            "| "
            + (f"{r.get('method', 'o4a')} | " if several else "")
            + f"{r['maze']} | {r['sr']:.3f} | {r['ssr']:.3f} | {r['spl']:.3f} | "
            f"{r['mean_steps']:.1f} | {r['episodes']} |"
        )
    return "\n".join(lines) + "\n"


def run(
    exp: configs.MazeExperiment,
    train_mazes: list[str],
    val_mazes: list[str],
    test_mazes: list[str],
    out: Path,
    preset: str = "custom",
    show_progress: bool = True,
    num_devices: int | None = 1,
    methods: tuple[str, ...] = ("o4a",),
) -> list[dict]:
    """Runs the whole maze experiment and writes its outputs under ``out``.

    ``methods`` (``experiments.maze_baselines.METHODS``) are evaluated on the same episodes.
    """
    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    layouts = {}
    for role, paths in (("train", train_mazes), ("val", val_mazes), ("test", test_mazes)):
        for p in paths:
            lay = layout.load(p)
            if lay.name in layouts:
                raise ValueError(f"maze name {lay.name!r} given twice ({p}); names must be unique")
            layouts[lay.name] = (role, lay)
    if not test_mazes:
        raise ValueError("no test maze given: nothing to evaluate")
    roles = {name: role for name, (role, _) in layouts.items()}
    worlds = {name: maze_env.make_maze(lay, exp.image_size) for name, (_, lay) in layouts.items()}
    key = jax.random.key(exp.seed)
    k_data, k_train, k_eval = jax.random.split(key, 3)

    t0 = time.perf_counter()
    datasets = [
        _load_or_explore(
            name, w, p, jax.random.fold_in(k_data, i), exp.explore, out / "data" / name
        )
        for i, (name, (w, p)) in enumerate(worlds.items())
    ]
    dataset = data_lib.concatenate(datasets)
    t_data = time.perf_counter() - t0

    mesh = sharding.make_mesh(num_devices) if num_devices != 1 else None
    bar = progress.StageProgress(exp.o4a, out / "metrics.jsonl", enabled=show_progress)
    model = pipeline.run(
        dataset,
        roles,
        exp.o4a,
        k_train,
        workdir=out / "checkpoints",
        geodesic_worlds=[n for n in worlds if roles[n] == "test"],
        progress_fn=bar,
        mesh=mesh,
    )
    bar.close()

    t0 = time.perf_counter()
    agent = model.agent(stop_action=maze_env.STOP)
    rows = []
    for i, name in enumerate(n for n in worlds if roles[n] == "test"):
        world, params = worlds[name]
        evaluate = navigate.make_evaluate(world, agent, exp.max_steps, mesh)
        starts, goals = world.sample_episodes(jax.random.fold_in(k_eval, i), exp.episodes, params)
        record = evaluate(params, model.agent_params(name), starts, goals, k_eval)
        quality = graph_quality(model.graphs[name], datasets[list(worlds).index(name)])
        rows.append({"maze": name, "method": "o4a", **metrics.summarize(record), "graph": quality})
    t_eval = time.perf_counter() - t0
    mean = {"maze": "mean", "method": "o4a"}
    for k in rows[0]:
        if k not in ("maze", "method", "graph"):
            mean[k] = float(np.mean([r[k] for r in rows]))
    mean["episodes"] = int(sum(r["episodes"] for r in rows))
    rows.append(mean)
    others = [m for m in methods if m != "o4a"]
    if others:
        rows = [r for r in rows if "o4a" in methods] + maze_baselines.evaluate_methods(
            others, model, worlds, datasets, roles, exp, out, k_eval, preset=preset
        )

    wall = time.perf_counter() - t_start
    timings = {"data_s": t_data, **model.timings, "eval_s": t_eval, "total_s": wall}
    record = {
        "experiment": "maze (thesis Table 4.1)",
        "preset": preset,
        "command": f"o4a maze --preset {preset}"
        + (f" --devices {num_devices}" if num_devices != 1 else "")
        + (f" --methods {','.join(methods)}" if tuple(methods) != ("o4a",) else ""),
        "device": device_name(),
        "git_commit": git_commit(),
        "wall_clock_s": wall,
        "timings_s": timings,
        "config": dataclasses.asdict(exp),
        "split": {r: [n for n in worlds if roles[n] == r] for r in ("train", "val", "test")},
        "rows": rows,
    }
    write_json_atomic(out / "results.json", record)
    md = results_table(rows, f"O4A on the mazes ({preset} preset, {device_name()})")
    md += f"\nWall clock {wall:.0f} s ({', '.join(f'{k} {v:.0f}' for k, v in timings.items())}).\n"
    write_text_atomic(out / "results.md", md)
    maze_params = {name: p for name, (_, p) in worlds.items()}
    figures.graph_figure(model, maze_params, datasets, out / "graph.png")
    figures.pca_figure(model, maze_params, datasets, out / "pca.png")
    return rows


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "maze",
        help="O4A on the thesis's mazes (Table 4.1)",
        description="Explore, train O4A, navigate the test mazes, write results + figures.",
    )
    p.add_argument("--preset", choices=sorted(configs.MAZE_PRESETS), default="quick")
    split = layout.official_split()
    p.add_argument("--train", nargs="+", default=split["train"], help="layout files or names")
    p.add_argument("--val", nargs="*", default=split["val"], help="layout files or names")
    p.add_argument("--test", nargs="+", default=split["test"], help="layout files or names")
    p.add_argument("--out", type=Path, default=Path("runs/maze"), help="output folder")
    p.add_argument("--episodes", type=int, help="episodes per test maze (preset: 500)")
    p.add_argument("--seed", type=int, help="the run's seed (preset: 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--devices",
        type=int,
        default=1,
        help="data-parallel over this many devices (0: all); batches and episodes are split",
    )
    p.add_argument(
        "--distributed",
        action="store_true",
        help="call jax.distributed.initialize first (multi-host; settings from the cluster)",
    )
    p.add_argument(
        "--methods",
        type=maze_baselines.methods_argument,
        default=("o4a",),
        help=f"comma list of methods to evaluate (default o4a): {','.join(maze_baselines.METHODS)}",
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    if args.distributed:
        sharding.initialize_distributed()
    exp = configs.MAZE_PRESETS[args.preset]()
    if args.episodes is not None:
        exp = dataclasses.replace(exp, episodes=args.episodes)
    if args.seed is not None:
        exp = dataclasses.replace(exp, seed=args.seed)
    rows = run(
        exp,
        args.train,
        args.val,
        args.test,
        args.out,
        preset=args.preset,
        show_progress=not args.no_progress,
        num_devices=args.devices or None,
        methods=args.methods,
    )
    print(results_table(rows, f"O4A on the mazes ({args.preset})"))
    print(f"results in {args.out}/results.json, results.md, graph.png, pca.png")
    return 0
