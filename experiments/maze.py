"""Table 4.1: One-4-All on the maze worlds, from exploration data to a 3-seed results table.

Glue only: the data come from ``sims.maze``, the learning from ``o4a_jax.pipeline``, the metrics
from ``o4a_jax.metrics``. A seed fixes the exploration data, the initialisation and the
evaluation episodes. Outputs in ``--out DIR``: ``results.json`` / ``results.md`` (one row per
test maze and seed, a mean row per seed, and the mean and standard deviation over seeds), and per
seed ``seed_S/``: ``metrics.jsonl`` (training curves), ``graph.png`` and ``pca.png`` (Fig. 4.4),
``data/`` (the exploration datasets) and ``checkpoints/`` (resumable stages).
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
from experiments.provenance import device_name, git_commit, result_paths, short_commit
from o4a_jax import data as data_lib
from o4a_jax import graph as graph_lib
from o4a_jax import metrics, navigate, pipeline, sharding
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from sims.maze import env as maze_env
from sims.maze import explore, layout

METRIC_KEYS = ("sr", "ssr", "spl", "soft_spl", "cft", "dtg", "mean_steps", "stop_rate")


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


def graph_quality(graph, ds: data_lib.Dataset, params: maze_env.MazeParams) -> dict:
    """How good the loop closures are, from ground truth (evaluation only).

    ``closure_precision``: the share joining cells one move apart. ``wormholes``: closures whose
    true shortest path is 4 moves or more, shortcuts that make p+ learn a wrong geometry (a
    closure through a one-cell wall is 2 cells apart but may be far around the wall).
    """
    rc = ds.pose[graph.first_sample, :2].astype(np.int64)
    cols = np.asarray(params.walls).shape[1]
    cell = rc[:, 0] * cols + rc[:, 1]
    steps = np.asarray(params.dist)[cell[graph.src], cell[graph.dst]]
    closures = ~graph.is_chain
    return {
        "nodes": graph.num_nodes,
        "edges": graph.num_edges,
        "loop_closures": int(closures.sum()),
        "closure_precision": float(np.mean(steps[closures] <= 1)) if closures.any() else 1.0,
        "wormholes": int((closures & (steps >= 4)).sum()),
    }


def geodesic_quality(model, name: str, ds: data_lib.Dataset, params, max_pairs=20_000, seed=0):
    """How well p+ (and the graph it was fitted to) predict the true shortest paths.

    Over random pairs of the maze's graph vertices: the Spearman rank correlation of p+ and of
    the graph distance d_G with the true BFS steps, and p+'s median relative error against d_G
    (its fitting target). Ground truth is used for this report only.
    """
    g = model.graphs[name]
    rc = ds.pose[g.first_sample, :2].astype(np.int64)
    cell = rc[:, 0] * np.asarray(params.walls).shape[1] + rc[:, 1]
    rng = np.random.default_rng(seed)
    src = rng.integers(0, g.num_nodes, max_pairs)
    dst = rng.integers(0, g.num_nodes, max_pairs)
    keep = src != dst
    src, dst = src[keep], dst[keep]
    true = np.asarray(params.dist)[cell[src], cell[dst]].astype(np.float64)
    d_graph = graph_lib.shortest_paths(g, np.unique(src))
    row = np.searchsorted(np.unique(src), src)
    d_g = d_graph[row, dst].astype(np.float64)
    _, _, _, regressor = model.networks()
    p_plus = np.asarray(
        jax.jit(jax.vmap(lambda a, b: regressor.apply({"params": model.geodesic[name]}, a, b)))(
            g.codes[src], g.codes[dst]
        )
    )
    ok = np.isfinite(d_g) & (true < maze_env.UNREACHABLE)

    def spearman(a, b):
        ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
        return float(np.corrcoef(ra, rb)[0, 1])

    return {
        "p_plus_rank_corr": spearman(p_plus[ok], true[ok]),
        "graph_rank_corr": spearman(d_g[ok], true[ok]),
        "p_plus_rel_err": float(
            np.median(np.abs(p_plus[ok] - d_g[ok]) / np.maximum(d_g[ok], 1e-6))
        ),
        "reachable_pairs": float(np.mean(np.isfinite(d_g))),
    }


def load_layouts(train: list, val: list, test: list) -> dict[str, tuple[str, layout.Layout]]:
    """name -> (role, layout) for the files or shipped names of each role."""
    layouts = {}
    for role, paths in (("train", train), ("val", val), ("test", test)):
        for p in paths:
            lay = layout.load(p)
            if lay.name in layouts:
                raise ValueError(f"maze name {lay.name!r} given twice ({p}); names must be unique")
            layouts[lay.name] = (role, lay)
    if not test:
        raise ValueError("no test maze given: nothing to evaluate")
    return layouts


def run_seed(
    exp: configs.MazeExperiment,
    layouts: dict[str, tuple[str, layout.Layout]],
    out: Path,
    show_progress: bool = True,
    mesh=None,
) -> tuple[list[dict], dict]:
    """One seed of the experiment in ``out``: data, O4A, evaluation on the test mazes.

    Returns:
      rows: one per test maze (``maze``, ``method``, ``seed``, the metrics, ``graph``).
      extra: ``model``, ``worlds`` (name -> (world, params)), ``datasets``, ``eval_key`` (the
        key the test episodes come from), ``timings_s``.
    """
    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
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
        try:
            starts, goals = world.sample_episodes(
                jax.random.fold_in(k_eval, i), exp.episodes, params
            )
        except ValueError as e:
            raise ValueError(f"maze {name!r}: {e}") from None
        record = evaluate(params, model.agent_params(name), starts, goals, k_eval)
        ds = datasets[list(worlds).index(name)]
        quality = graph_quality(model.graphs[name], ds, params)
        quality.update(geodesic_quality(model, name, ds, params))
        rows.append(
            {
                "maze": name,
                "method": "o4a",
                "seed": exp.seed,
                **metrics.summarize(record),
                "graph": quality,
            }  # fmt: skip
        )
    t_eval = time.perf_counter() - t0
    maze_params = {name: p for name, (_, p) in worlds.items()}
    figures.graph_figure(model, maze_params, datasets, out / "graph.png")
    figures.pca_figure(model, maze_params, datasets, out / "pca.png")
    timings = {"data_s": t_data, **model.timings, "eval_s": t_eval}
    timings["total_s"] = time.perf_counter() - t_start
    extra = {"model": model, "worlds": worlds, "datasets": datasets, "eval_key": k_eval}
    return rows, dict(extra, timings_s=timings)


def aggregate(rows: list[dict]) -> list[dict]:
    """Adds a ``maze: "mean"`` row per (method, seed), then ``seed: "mean"`` / ``"std"`` rows
    per (method, maze) over seeds (std with ddof=0, over the seeds run)."""
    out = list(rows)
    keys = [k for k in METRIC_KEYS if k in rows[0]]
    for method in dict.fromkeys(r["method"] for r in rows):
        for seed in dict.fromkeys(r["seed"] for r in rows if r["method"] == method):
            mine = [r for r in rows if r["method"] == method and r["seed"] == seed]
            mean = {"maze": "mean", "method": method, "seed": seed}
            mean.update({k: float(np.mean([r[k] for r in mine])) for k in keys})
            mean["episodes"] = int(sum(r["episodes"] for r in mine))
            out.append(mean)
    per_seed = list(out)
    for method in dict.fromkeys(r["method"] for r in rows):
        for maze in dict.fromkeys(r["maze"] for r in per_seed if r["method"] == method):
            mine = [r for r in per_seed if r["method"] == method and r["maze"] == maze]
            for stat, fn in (("mean", np.mean), ("std", np.std)):
                agg = {"maze": maze, "method": method, "seed": stat, "seeds": len(mine)}
                agg.update({k: float(fn([r[k] for r in mine])) for k in keys})
                agg["episodes"] = int(sum(r["episodes"] for r in mine))
                out.append(agg)
    return out


def results_table(rows: list[dict], title: str) -> str:
    """Markdown: mean +- std over seeds per maze and method, then each seed's rows."""
    lines = [f"### {title}", ""]
    agg = [r for r in rows if r["seed"] == "mean"]
    std = {(r["method"], r["maze"]): r for r in rows if r["seed"] == "std"}
    n_seeds = agg[0]["seeds"] if agg else 0
    lines += [
        f"Mean and standard deviation over {n_seeds} seed(s):",
        "",
        "| method | maze | SR | SSR | SPL | mean steps | episodes |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in agg:
        s = std[(r["method"], r["maze"])]
        lines.append(
            f"| {r['method']} | {r['maze']} | {r['sr']:.3f} ± {s['sr']:.3f} | "
            f"{r['ssr']:.3f} ± {s['ssr']:.3f} | {r['spl']:.3f} ± {s['spl']:.3f} | "
            f"{r['mean_steps']:.1f} | {r['episodes']} |"
        )
    lines += [
        "",
        "Per seed:",
        "",
        "| method | seed | maze | SR | SSR | SPL | stop rate | loop closures | precision | "
        "wormholes | rank corr. p+ / d_G |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if isinstance(r["seed"], int):
            g = r.get("graph")
            graph = (
                f"{g['loop_closures']} | {g['closure_precision']:.2f} | {g['wormholes']} | "
                f"{g['p_plus_rank_corr']:.3f} / {g['graph_rank_corr']:.3f}"
                if g
                else " | | | "
            )
            lines.append(
                f"| {r['method']} | {r['seed']} | {r['maze']} | {r['sr']:.3f} | {r['ssr']:.3f} | "
                f"{r['spl']:.3f} | {r.get('stop_rate', float('nan')):.3f} | {graph} |"
            )
    return "\n".join(lines) + "\n"


def merge_runs(run_dirs: list[Path], out: Path) -> dict:
    """One table from runs of the same preset made one seed at a time (one device call each).

    Reads each ``run_dir/results.json``, keeps its per-seed rows, recomputes the means and
    deviations over all seeds and writes ``out.json`` / ``out.md`` (``out`` without suffix).
    Raises ValueError when a file is missing, the presets or configs differ, or a seed repeats.
    """
    records = []
    for d in run_dirs:
        path = Path(d) / "results.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no results.json (did the run finish?)")
        records.append((path, json.loads(path.read_text())))
    if not records:
        raise ValueError("no run to merge")
    first_path, first = records[0]
    for path, rec in records[1:]:
        for key in ("preset", "config", "split"):
            if rec.get(key) != first.get(key):
                raise ValueError(f"{path} and {first_path} differ in {key!r}: not one experiment")
    seeds = [s for _, rec in records for s in rec["seeds"]]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed appears in more than one run: {seeds}")
    rows = [
        r
        for _, rec in records
        for r in rec["rows"]
        if isinstance(r["seed"], int) and r["maze"] != "mean"
    ]
    rows = aggregate(rows)
    devices = sorted({rec["device"] for _, rec in records})
    record = {
        "experiment": first["experiment"],
        "preset": first["preset"],
        "command": "; ".join(rec["command"] for _, rec in records),
        "merged_from": [
            {k: rec.get(k) for k in ("command", "device", "git_commit", "seeds", "wall_clock_s")}
            for _, rec in records
        ],
        "device": ", ".join(devices),
        "git_commit": ", ".join(dict.fromkeys(rec["git_commit"] for _, rec in records)),
        "seeds": seeds,
        "wall_clock_s": sum(rec["wall_clock_s"] for _, rec in records),
        "timings_s": {k: v for _, rec in records for k, v in rec["timings_s"].items()},
        "config": first["config"],
        "split": first["split"],
        "rows": rows,
    }
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    json_path, md_path = result_paths(out)
    write_json_atomic(json_path, record)
    md = results_table(rows, f"O4A on the mazes ({record['preset']} preset, {record['device']})")
    md += "\nMerged from one run per call: " + "; ".join(
        f"seeds {m['seeds']} at {short_commit(m['git_commit'])} on {m['device']}, "
        f"{m['wall_clock_s']:.0f} s"
        for m in record["merged_from"]
    )
    write_text_atomic(md_path, md + ".\n")
    return record


def use_compile_cache(directory: Path) -> None:
    """XLA's persistent compilation cache in ``directory``: every seed builds new jitted
    closures, so without it later seeds (and reruns) compile every stage again; with it they
    re-trace but load the compiled programs. A cache the user configured is left alone."""
    if jax.config.jax_compilation_cache_dir is None:
        directory.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(directory))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def run(
    exp: configs.MazeExperiment,
    train_mazes: list,
    val_mazes: list,
    test_mazes: list,
    out: Path,
    preset: str = "custom",
    show_progress: bool = True,
    num_devices: int | None = 1,
    seeds: list[int] | None = None,
    methods: tuple[str, ...] = ("o4a",),
) -> list[dict]:
    """Runs the experiment for each seed (default: the config's) and writes the table in ``out``.

    ``methods`` (``experiments.maze_baselines.METHODS``) are evaluated on O4A's test episodes.

    Returns:
      The rows: per test maze and seed, ``maze: "mean"`` per seed, ``seed: "mean"/"std"``.
    """
    t_start = time.perf_counter()
    layouts = load_layouts(train_mazes, val_mazes, test_mazes)
    use_compile_cache(out / ".xla_cache")
    seeds = list(seeds) if seeds else [exp.seed]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct, got {seeds}")
    mesh = sharding.make_mesh(num_devices) if num_devices != 1 else None
    command = f"o4a maze --preset {preset} --seeds {' '.join(map(str, seeds))}"
    if num_devices != 1:
        command += f" --devices {num_devices}"
    if tuple(methods) != ("o4a",):
        command += f" --methods {','.join(methods)}"
    rows, timings = [], {}
    for seed in seeds:
        seed_rows, extra = run_seed(
            dataclasses.replace(exp, seed=seed), layouts, out / f"seed_{seed}", show_progress, mesh
        )
        rows += seed_rows if "o4a" in methods else []
        if others := [m for m in methods if m != "o4a"]:
            rows += maze_baselines.evaluate_methods(
                others, extra["model"], extra["worlds"], extra["datasets"],
                {n: r for n, (r, _) in layouts.items()}, dataclasses.replace(exp, seed=seed),
                out / f"seed_{seed}", extra["eval_key"], preset=preset,
            )  # fmt: skip
        timings[f"seed_{seed}"] = extra["timings_s"]
        # After every seed, so a run stopped by a time limit keeps the seeds it finished
        # (a results file names only the seeds in it; ``maze-merge`` joins such files).
        table = _write_results(
            out, exp, layouts, rows, timings, command, preset, time.perf_counter() - t_start,
            seeds_requested=seeds,
        )  # fmt: skip
    return table


def _write_results(
    out: Path, exp, layouts, rows, timings, command, preset, wall, seeds_requested
) -> list[dict]:
    """Writes ``out/results.{json,md}`` for the seeds in ``timings`` (those finished so far)
    and returns their rows with the aggregates."""
    done = [int(s.removeprefix("seed_")) for s in timings]
    rows = aggregate(rows)
    record = {
        "experiment": "maze (thesis Table 4.1)",
        "preset": preset,
        "command": command,
        "device": device_name(),
        "git_commit": git_commit(),
        "seeds": done,
        "complete": done == list(seeds_requested),
        "wall_clock_s": wall,
        "timings_s": timings,
        "config": dataclasses.asdict(exp),
        "split": {
            r: [n for n, (role, _) in layouts.items() if role == r]
            for r in ("train", "val", "test")
        },  # fmt: skip
        "rows": rows,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "results.json", record)
    md = results_table(rows, f"O4A on the mazes ({preset} preset, {device_name()})")
    if not record["complete"]:
        md = f"Partial: seeds {done} of {list(seeds_requested)} finished.\n\n" + md
    md += f"\nWall clock {wall:.0f} s for {len(done)} seed(s); per seed: "
    md += "; ".join(
        f"{s}: " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()) for s, t in timings.items()
    )
    write_text_atomic(out / "results.md", md + ".\n")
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
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=[0, 1, 2],
        help="seeds to run one after the other (each fixes data, init and episodes)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--methods",
        type=maze_baselines.methods_argument,
        default=("o4a",),
        help=f"comma list of methods to evaluate (default o4a): {','.join(maze_baselines.METHODS)}",
    )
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
    p.set_defaults(func=main)
    m = subparsers.add_parser(
        "maze-merge",
        help="one table from maze runs made one seed per call",
        description="Merges the results.json of runs of one preset (distinct seeds) into one "
        "table: OUT.json and OUT.md with means and deviations over all their seeds.",
    )
    m.add_argument("runs", nargs="+", type=Path, help="run folders (each with results.json)")
    m.add_argument("--out", type=Path, required=True, help="output path without suffix")
    m.set_defaults(func=merge_main)


def merge_main(args: argparse.Namespace) -> int:
    record = merge_runs(args.runs, args.out)
    print(results_table(record["rows"], f"O4A on the mazes ({record['preset']}, merged)"))
    print("wrote {} and {}".format(*result_paths(args.out)))
    return 0


def main(args: argparse.Namespace) -> int:
    if args.distributed:
        sharding.initialize_distributed()
    exp = configs.MAZE_PRESETS[args.preset]()
    if args.episodes is not None:
        exp = dataclasses.replace(exp, episodes=args.episodes)
    rows = run(
        exp,
        args.train,
        args.val,
        args.test,
        args.out,
        preset=args.preset,
        show_progress=not args.no_progress,
        num_devices=args.devices or None,
        seeds=args.seeds,
        methods=args.methods,
    )
    print(results_table(rows, f"O4A on the mazes ({args.preset})"))
    print(f"results in {args.out}/results.json, results.md; figures in {args.out}/seed_*/")
    return 0
