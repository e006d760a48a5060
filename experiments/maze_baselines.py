"""Thesis Table 4.3's methods on the mazes: the baselines beside O4A, in the same evaluator.

Glue only. :func:`evaluate_methods` runs after O4A is trained (``experiments.maze.run`` calls it
once per seed for ``--methods``): it trains GC-BC, SPTM and ViNG on the train mazes (checkpoints
under ``out/checkpoints``), builds SPTM's and ViNG's graphs from each navigated maze's own data,
tunes each method's free value on the validation mazes only, and evaluates every method on the
test mazes' episodes, the same episodes as O4A's. ``python -m experiments.maze_baselines`` runs
the whole maze experiment for several seeds and writes the table with means and deviations.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from experiments import baseline_methods, configs
from experiments.baseline_methods import PreparedMethod
from experiments.provenance import cpu_model, device_name, git_commit, result_paths
from o4a_jax import baselines, metrics, navigate, pipeline
from o4a_jax import data as data_lib
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic

METHODS = ("o4a", "random", "gcbc", "sptm", "ving", "o4a_no_repulsors", "o4a_no_attractor")


def parse_methods(text: str) -> tuple[str, ...]:
    """``"o4a,sptm"`` -> ("o4a", "sptm"); raises ValueError naming unknown methods."""
    names = [m.strip() for m in text.split(",") if m.strip()]
    if not names:
        raise ValueError(f"no method given; choose from {', '.join(METHODS)}")
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        raise ValueError(
            f"unknown method(s) {', '.join(unknown)}; choose from {', '.join(METHODS)}"
        )
    return tuple(dict.fromkeys(names))


def methods_argument(text: str) -> tuple[str, ...]:
    """:func:`parse_methods` for argparse (its errors become usage errors)."""
    try:
        return parse_methods(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _prepare(method, model, dataset, datasets, roles, mazes, config, out, key, controller_key=None):
    """Trains what ``method`` needs and returns how to build its agents and params
    (a ``baseline_methods.PreparedMethod``)."""
    stop = datasets[mazes["test"][0]].action_names.index("STOP")
    if method in ("o4a", "o4a_no_repulsors", "o4a_no_attractor"):
        nav = model.config.navigation
        if method == "o4a_no_repulsors":
            nav = dataclasses.replace(nav, use_repulsors=False)
        elif method == "o4a_no_attractor":
            nav = dataclasses.replace(nav, use_attractor=False)
        agent = model.agent(navigation=nav, stop_action=stop)
        return PreparedMethod(
            lambda v: agent, lambda m, v: model.agent_params(m), oracle_stop=False
        )
    if method == "random":
        agent = baselines.RandomAgent(stop)
        return PreparedMethod(lambda v: agent, lambda m, v: None, oracle_stop=True)
    navigated = {m: datasets[m] for m in mazes["val"] + mazes["test"]}
    return baseline_methods.prepare_learned(
        method, model, dataset, roles, navigated, config, stop, out, key, controller_key
    )


def evaluate_methods(
    methods: Sequence[str],
    model: pipeline.O4AModel,
    worlds: Mapping[str, tuple[Any, Any]],
    datasets: Sequence[data_lib.Dataset] | Mapping[str, data_lib.Dataset],
    roles: Mapping[str, str],
    exp: configs.MazeExperiment,
    out: Path,
    key: jax.Array,
    config: configs.BaselinesConfig | None = None,
    preset: str = "quick",
) -> list[dict]:
    """Evaluates ``methods`` on the test mazes, beside a trained O4A model.

    Args:
      methods: names from METHODS.
      model: the trained O4A (its p+ per test maze serves O4A and its ablations; its sizes
        are the baselines' capacity).
      worlds: maze name -> (world, params), every role.
      datasets: each maze's exploration data (a list in ``worlds`` order, or a mapping).
      roles: maze name -> "train", "val" or "test".
      exp: the run's experiment config (episodes, step cap, O4A sizes).
      out: the run's folder (checkpoints under ``out/checkpoints``; the validation sweeps go to
        ``out/baseline_sweeps.json``).
      key: the evaluation key of ``experiments.maze.run``: test maze i's episodes are
        ``world.sample_episodes(fold_in(key, i), exp.episodes, params)``, as O4A's are, and
        "o4a" is evaluated with this key, as there.
      config: the baselines' settings (default: ``configs.BASELINE_PRESETS[preset]()``).
      preset: names the default config.

    Returns:
      A row per test maze and method (``experiments.maze.aggregate`` adds the means): ``maze``,
      ``method``, ``seed`` (``exp.seed``), ``sr``, ``ssr``, ``spl``, ``soft_spl``, ``episodes``,
      ``cft``, ``dtg``, ``mean_steps``, ``stop_rate``, ``tuned`` (the values picked on the
      validation mazes), ``timings_s`` (the method's training, graphs, sweep, evaluation) and,
      for the graph methods, ``method_graph`` (its nodes, edges, distinct images).
    """
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; choose from {', '.join(METHODS)}")
    if config is None:
        if preset not in configs.BASELINE_PRESETS:
            raise ValueError(
                f"no baseline preset named {preset!r} (have {sorted(configs.BASELINE_PRESETS)}):"
                " pass config="
            )
        config = configs.BASELINE_PRESETS[preset]()
    names = list(worlds)
    if not isinstance(datasets, Mapping):
        datasets = dict(zip(names, datasets, strict=True))
    mazes = {r: [n for n in names if roles[n] == r] for r in ("train", "val", "test")}
    if not mazes["test"]:
        raise ValueError("no test maze to evaluate")
    tuned_methods = {"gcbc", "sptm", "ving"} & set(methods)
    if tuned_methods and not mazes["val"]:
        raise ValueError(f"{sorted(tuned_methods)} tune on validation mazes, but none is given")
    dataset = data_lib.concatenate([datasets[n] for n in names])
    k_val = jax.random.fold_in(key, 7_000)
    episodes = {
        m: worlds[m][0].sample_episodes(jax.random.fold_in(k, i), count, worlds[m][1])
        for k, count, group in ((key, exp.episodes, "test"), (k_val, config.sweep_episodes, "val"))
        for i, m in enumerate(mazes[group])
    }
    evaluators: dict = {}

    def evaluate(agent, maze, params, oracle_stop, eval_key):
        world, world_params = worlds[maze]
        if (agent, world, oracle_stop) not in evaluators:  # one compile per agent and shape
            evaluators[agent, world, oracle_stop] = navigate.make_evaluate(
                world, agent, exp.max_steps, oracle_stop=oracle_stop
            )
        fn = evaluators[agent, world, oracle_stop]
        return metrics.summarize(fn(world_params, params, *episodes[maze], eval_key))

    rows, sweeps = [], []
    k_controller = jax.random.fold_in(key, baseline_methods.CONTROLLER_FOLD)
    for method in methods:
        k_train, k_eval = jax.random.split(jax.random.fold_in(key, 10_000 + METHODS.index(method)))
        prep = _prepare(
            method, model, dataset, datasets, roles, mazes, config, out, k_train, k_controller
        )
        t0 = time.perf_counter()

        def validate(values, prep=prep, k_eval=k_eval):
            agent = prep.agent_for(values)
            return [
                {
                    "maze": m,
                    **evaluate(agent, m, prep.params_for(m, values), prep.oracle_stop, k_eval),
                }
                for m in mazes["val"]
            ]

        tuned, records = baseline_methods.tune(prep.sweep, validate, per="mazes")
        sweeps += [{"method": method, **r} for r in records]
        sweep_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        agent = prep.agent_for(tuned)
        eval_key = key if method == "o4a" else k_eval
        method_rows = []
        for m in mazes["test"]:
            summary = evaluate(agent, m, prep.params_for(m, tuned), prep.oracle_stop, eval_key)
            row = {"maze": m, "method": method, "seed": exp.seed, **summary, "tuned": tuned}
            if m in prep.graphs:
                row["method_graph"] = prep.graphs[m]
            method_rows.append(row)
        timings = dict(prep.timings, sweep_s=sweep_s, eval_s=time.perf_counter() - t0)
        for row in method_rows:
            row["timings_s"] = timings
        rows += method_rows
        sr, spl = (np.mean([r[k] for r in method_rows]) for k in ("sr", "spl"))
        spent = ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
        print(f"seed {exp.seed} {method}: SR {sr:.3f}, SPL {spl:.3f}, {tuned} ({spent})")
        write_json_atomic(out / "baseline_sweeps.json", sweeps)
    return rows


# --- several seeds, one table ------------------------------------------------------------------


def table_md(rows: Sequence[dict], header: str) -> str:
    """Markdown: per method the mean over test mazes (mean +- std over seeds), then per maze."""
    agg = {(r["method"], r["maze"], r["seed"]): r for r in rows if isinstance(r["seed"], str)}
    methods = list(dict.fromkeys(r["method"] for r in rows))
    mazes = list(dict.fromkeys(r["maze"] for r in rows if r["maze"] != "mean"))

    def cell(method, maze, k, digits=3):
        m, s = agg[method, maze, "mean"][k], agg[method, maze, "std"][k]
        return f"{m:.{digits}f} ± {s:.{digits}f}"

    lines = [header, "", "| method | SR | SSR | SPL | CFT | DTG | mean steps |", "|---" * 7 + "|"]
    for method in methods:
        cells = [cell(method, "mean", k) for k in ("sr", "ssr", "spl", "cft")]
        cells += [cell(method, "mean", "dtg", 1), cell(method, "mean", "mean_steps", 1)]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    lines += ["", "Per test maze (SR / SPL, mean ± std over seeds):", ""]
    lines += ["| method | " + " | ".join(mazes) + " |", "|---" * (len(mazes) + 1) + "|"]
    for method in methods:
        cells = [f"{cell(method, m, 'sr')} / {cell(method, m, 'spl')}" for m in mazes]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    ranked = sorted(methods, key=lambda m: -agg[m, "mean", "mean"]["sr"])
    lines += ["", f"Ranked by mean SR: {' > '.join(ranked)}.", ""]
    per_seed = [r for r in rows if isinstance(r["seed"], int) and r.get("tuned")]
    if per_seed:
        lines += ["Chosen on the validation mazes (per seed):", ""]
        for method in methods:
            chosen = {r["seed"]: r["tuned"] for r in per_seed if r["method"] == method}
            if chosen:
                text = "; ".join(
                    f"seed {s}: " + ", ".join(f"{k} {v}" for k, v in t.items())
                    for s, t in chosen.items()
                )
                lines.append(f"- {method}: {text}")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``o4a maze --methods ...`` for several seeds, then the baselines table with provenance."""
    from experiments import maze as maze_exp
    from sims.maze import layout

    split = layout.official_split()
    p = argparse.ArgumentParser(
        prog="python -m experiments.maze_baselines",
        description="The maze experiment with every method, for several seeds: one table.",
    )
    p.add_argument("--preset", choices=sorted(configs.MAZE_PRESETS), default="quick")
    p.add_argument("--methods", type=methods_argument, default=METHODS)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--episodes", type=int, help="episodes per test maze (preset: 500)")
    p.add_argument("--out", type=Path, default=Path("runs/maze_baselines"))
    p.add_argument("--results", type=Path, default=Path("experiments/results/baselines_maze"))
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    given = sys.argv[1:] if argv is None else list(argv)
    command = " ".join(["python -m experiments.maze_baselines", *given])
    load_start, t_start = os.getloadavg(), time.perf_counter()
    exp = configs.MAZE_PRESETS[args.preset]()
    if args.episodes is not None:
        exp = dataclasses.replace(exp, episodes=args.episodes)
    rows = maze_exp.run(
        exp,
        split["train"],
        split["val"],
        split["test"],
        args.out,
        preset=args.preset,
        show_progress=not args.no_progress,
        seeds=args.seeds,
        methods=args.methods,
    )
    wall = time.perf_counter() - t_start
    run_record = json.loads((args.out / "results.json").read_text())
    sweeps = {}
    for seed in args.seeds:
        path = args.out / f"seed_{seed}" / "baseline_sweeps.json"
        sweeps[seed] = json.loads(path.read_text()) if path.is_file() else []
    record = {
        "experiment": "maze baselines (thesis Table 4.3's methods on the maze worlds)",
        "preset": args.preset,
        "command": command,
        "git_commit": git_commit(),
        "device": device_name(),
        "cpu_model": cpu_model(),
        "load_average_start": list(load_start),
        "load_average_end": list(os.getloadavg()),
        "wall_clock_s": wall,
        "timings_s": run_record["timings_s"],
        "seeds": list(args.seeds),
        "methods": list(args.methods),
        "config": run_record["config"],
        "baselines_config": dataclasses.asdict(configs.BASELINE_PRESETS[args.preset]()),
        "split": split,
        "rows": rows,
        "sweeps": sweeps,
    }
    json_path, md_path = result_paths(args.results)
    write_json_atomic(json_path, record)
    header = (
        f"### Baselines on the mazes ({args.preset} preset, seeds {list(args.seeds)}, "
        f"{cpu_model()})\n\n`{command}` at commit {git_commit()}; {wall:.0f} s wall clock; "
        f"1-minute load average {load_start[0]:.1f} at the start, {os.getloadavg()[0]:.1f} "
        "at the end (times measured under that load)."
    )
    text = table_md(rows, header)
    write_text_atomic(md_path, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
