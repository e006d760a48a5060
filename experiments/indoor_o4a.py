"""Table 4.3: One-4-All on indoor scenes, from exploration to per-difficulty navigation rows.

Glue only: scenes and exploration come from ``sims.indoor``, the learning from
``o4a_jax.pipeline`` (ResNet-18 backbone, augmentations inside the jitted local step), the
episodes from ``o4a_jax.navigate.make_evaluate`` in the indoor world, the metrics from
``o4a_jax.metrics``. A seed fixes the exploration data, the initialisation and the episodes; the
data are regenerated from the seed on every call (never carried between device calls), the
networks resume from their orbax checkpoints under ``--out``.

Stages (``--stage``): ``local`` trains h and f-dagger; ``heads`` builds the graphs and trains f
and every scene's p+; ``eval`` navigates (``--methods``) and writes the table; ``all`` does
everything. Each resumes from what the ones before left in ``--out``. ``probe`` (after
``heads``) measures h, the graphs and p+ against the simulator's poses and geodesics
(:mod:`experiments.indoor_probe`) and writes ``probe.json`` / ``probe.md``.

``heads`` (and ``all``) export what navigation needs to ``seed_S/model/`` (safetensors files of
at most 16 MiB); an ``eval`` call that finds it navigates O4A, its ablations and Random without
data or training, so it can run on a fresh machine given only that folder.

The baselines GC-BC, SPTM and ViNG (``experiments.baseline_methods``; settings in
``configs.INDOOR_BASELINE_PRESETS``) train in ``eval`` / ``all`` on O4A's training data,
regenerated from the seed, with O4A's backbone and head sizes (checkpoints under
``seed_S/checkpoints/<method>``, resumed by the next call); SPTM and ViNG build each scene's
graph from its own data and steer with a waypoint policy
(``baseline_methods.waypoint_controller``). Their free values (GC-BC greedy or sampled,
SPTM / ViNG STOP thresholds) are tuned on validation episodes drawn apart from the test
episodes; the test episodes are O4A's. ``seed_S/eval_<method>.json`` keeps the sweep.

Outputs in ``--out DIR``: ``results.json`` / ``results.md`` (rows per method, scene,
difficulty and seed; ``scene: "mean"`` over scenes, ``difficulty: "mean"`` over bins,
``seed: "mean"/"std"`` over seeds), built from every ``seed_S/eval_<method>.json`` present, so
seeds and methods evaluated by separate calls merge; per seed ``seed_S/metrics.jsonl`` (training
curves) and ``seed_S/checkpoints/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from experiments import baseline_methods, configs, progress
from experiments.indoor_probe import probe_model, probe_table, radius_table
from experiments.maze import use_compile_cache
from experiments.provenance import device_name, git_commit
from o4a_jax import data as data_lib
from o4a_jax import metrics, navigate, pipeline, view_warp
from o4a_jax.baselines.random_agent import RandomAgent
from o4a_jax.checkpoint import load_params, save_params, write_json_atomic, write_text_atomic
from sims.indoor import (
    FORWARD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    STOP,
    FloorPlanError,
    Scene,
    SceneConfig,
    explore,
    load_scene,
    make_indoor,
)
from sims.indoor.camera import CAMERA_YAWS

METRIC_KEYS = ("sr", "ssr", "spl", "soft_spl", "cft", "dtg", "mean_steps", "stop_rate")
STAGES = ("local", "heads", "eval", "all", "probe")
_UNTIL = {s: "local" if s == "local" else "geodesic" for s in STAGES}
VALIDATION_FOLD = 7_000  # fold_in(eval key, this): the baselines' validation episodes


def parse_scene_spec(spec: str) -> tuple[str, tuple[float, float, float, float] | None]:
    """``"PATH.yaml@x0,y0,x1,y1"`` -> (PATH.yaml, crop box in metres); names pass through."""
    if "@" not in spec:
        return spec, None
    path, box = spec.rsplit("@", 1)
    try:
        crop = tuple(float(v) for v in box.split(","))
    except ValueError:
        crop = ()
    if len(crop) != 4 or not (crop[0] < crop[2] and crop[1] < crop[3]):
        raise ValueError(f"scene {spec!r}: the crop must be @x_min,y_min,x_max,y_max in metres")
    return path, crop  # type: ignore[return-value]


def load_scenes(
    train: list[str],
    test: list[str],
    resolution: float,
    seed: int = 0,
    config: SceneConfig | None = None,
) -> tuple[list[Scene], dict[str, str]]:
    """The scenes (train first, then test) and name -> role ("train" / "test"), built by
    ``config`` (walls, appearance; None: ``SceneConfig()``).

    Raises:
      ValueError: a malformed or missing map file (naming it), or a name given twice.
    """
    scenes, roles = [], {}
    for role, specs in (("train", train), ("test", test)):
        for spec in specs:
            path, crop = parse_scene_spec(spec)
            if path.endswith((".yaml", ".yml", ".txt")) and not Path(path).is_file():
                raise FileNotFoundError(f"scene {spec!r}: no such map file {path}")
            try:
                scene = load_scene(path, resolution=resolution, seed=seed, config=config, crop=crop)
            except (FloorPlanError, OSError) as e:
                raise ValueError(f"scene {spec!r}: {e}") from None
            name = scene.name if crop is None else f"{scene.name}@{','.join(map(str, crop))}"
            if name in roles:
                raise ValueError(f"scene {name!r} given twice; scene names must be unique")
            roles[name] = role
            scenes.append(
                dataclasses.replace(scene, plan=dataclasses.replace(scene.plan, name=name))
            )
    if not any(r == "train" for r in roles.values()):
        raise ValueError("no training scene: O4A needs at least one scene to train h on")
    return scenes, roles


def group_by_world(ds: data_lib.Dataset) -> data_lib.Dataset:
    """The samples reordered so that each world's are contiguous (the local stage's layout);
    whole trajectories move together, so every transition is kept."""
    order = np.argsort(ds.world, kind="stable")
    arrays = {f: getattr(ds, f)[order] for f in ("obs", "action", "traj", "step", "world")}
    arrays.update(pose=ds.pose[order], split=ds.split[order])
    return data_lib.Dataset(**arrays, action_names=ds.action_names, world_names=ds.world_names)


def warp_config(world, params, depth: float) -> view_warp.ViewWarpConfig:
    """The indoor robot's camera geometry and actions for ``view_warp`` at an assumed
    ``depth`` (metres): its cameras' field of view and yaws, FORWARD's distance and the turns'
    angle, in the world's action order."""
    forward, turn = float(params.robot.forward_m), float(params.robot.turn_rad)
    motions = [(0.0, 0.0)] * len(world.action_names)
    motions[FORWARD], motions[ROTATE_LEFT], motions[ROTATE_RIGHT] = (
        (forward, 0.0), (0.0, turn), (0.0, -turn)
    )  # fmt: skip
    return view_warp.ViewWarpConfig(
        hfov_deg=world.config.image.hfov_deg,
        camera_yaws=tuple(CAMERA_YAWS[c] for c in world.config.cameras),
        motions=tuple(motions),
        depth=depth,
    )


def agent_for(
    method: str, model: pipeline.O4AModel | None, warp: view_warp.ViewWarpConfig | None = None
):
    """(agent, oracle_stop) of a method; the ablations change the potential only, ``o4a_warp``
    the forward model only (``view_warp.WarpAgent`` with ``warp``, which it needs)."""
    if method == "random":
        return RandomAgent(stop_action=STOP), True
    nav = model.config.navigation
    if method == "o4a_no_repulsors":
        nav = dataclasses.replace(nav, use_repulsors=False)
    elif method == "o4a_no_attractor":
        nav = dataclasses.replace(nav, use_attractor=False)
    agent = model.agent(navigation=nav, stop_action=STOP, scan_action=ROTATE_LEFT)
    if method == "o4a_warp":
        if warp is None:
            raise ValueError("o4a_warp needs the cameras' warp config (warp_config)")
        agent = view_warp.WarpAgent(agent, warp)
    return agent, False


def episodes_by_bin(
    world, params, exp: configs.IndoorNavExperiment, scene: int, key, count: int | None = None
):
    """bin name -> (starts, goals) of ``count`` (default ``exp.episodes``) episodes in
    ``scene``; bins the scene has no start/goal pair for are left out."""
    count = exp.episodes if count is None else count
    out = {}
    for i, (name, lo, hi) in enumerate(exp.bins):
        try:
            out[name] = world.sample_episodes(
                jax.random.fold_in(key, i), count, params, lo, hi, scenes=[scene]
            )
        except ValueError:
            continue
    return out


def bin_episodes(world, params, exp: configs.IndoorNavExperiment, scene: int, key, count=None):
    """[(bin name, starts, goals, rollout key)] of ``scene`` under the evaluation ``key``: the
    episodes (``count`` a bin, default ``exp.episodes``) and keys every method's rows of that
    scene are measured on (:func:`bin_rows`), and what a figure retraces."""
    k_episodes, k_run = jax.random.split(key)
    bins = episodes_by_bin(world, params, exp, scene, jax.random.fold_in(k_episodes, scene), count)
    k_scene = jax.random.fold_in(k_run, scene)
    return [
        (difficulty, starts, goals, jax.random.fold_in(k_scene, b))
        for b, (difficulty, (starts, goals)) in enumerate(bins.items())
    ]


def evaluate_method(
    method: str,
    model: pipeline.O4AModel | None,
    world,
    params,
    names: list[str],
    exp: configs.IndoorNavExperiment,
    key: jax.Array,
) -> list[dict]:
    """Rows (scene, difficulty) of O4A, an ablation, O4A with the warp (at ``exp.warp_depth``)
    or Random (see :func:`bin_rows`)."""
    warp = warp_config(world, params, exp.warp_depth) if method == "o4a_warp" else None
    agent, oracle_stop = agent_for(method, model, warp)
    evaluate = navigate.make_evaluate(world, agent, exp.max_steps, oracle_stop=oracle_stop)
    params_for = (lambda name: None) if method == "random" else model.agent_params
    return bin_rows(method, evaluate, params_for, world, params, names, exp, key)


def bin_rows(
    method: str,
    evaluate: Callable,
    params_for: Callable[[str], Any],
    world,
    params,
    names: list[str],
    exp: configs.IndoorNavExperiment,
    key: jax.Array,
    count: int | None = None,
) -> list[dict]:
    """Rows (scene, difficulty) of one agent, every episode of a bin in one vmapped rollout.

    Every method given the same ``key`` sees the same episodes (they depend on ``key`` and the
    scene only) and the same rollout keys; one compile serves every scene and bin (a bin is
    always ``count`` episodes).

    Args:
      method: the rows' name.
      evaluate: ``navigate.make_evaluate``'s function of the agent.
      params_for: scene name -> the agent's params there.
      key: the evaluation key.
      count: episodes per bin (default ``exp.episodes``).
    """
    rows = []
    for s, name in enumerate(names):
        agent_params = params_for(name)
        for difficulty, starts, goals, k in bin_episodes(world, params, exp, s, key, count):
            t0 = time.perf_counter()
            record = jax.block_until_ready(evaluate(params, agent_params, starts, goals, k))
            rows.append(
                {
                    "method": method,
                    "scene": name,
                    "difficulty": difficulty,
                    "seed": exp.seed,
                    **metrics.summarize(record),
                    "eval_s": time.perf_counter() - t0,
                }  # fmt: skip
            )
    return rows


def evaluate_baseline(
    method: str,
    model: pipeline.O4AModel,
    dataset: data_lib.Dataset,
    roles: dict[str, str],
    world,
    params,
    exp: configs.IndoorNavExperiment,
    config: configs.BaselinesConfig,
    out: Path,
    key: jax.Array,
) -> dict:
    """GC-BC, SPTM or ViNG beside a trained O4A: trained on O4A's training data (resuming from
    ``out/checkpoints/<method>``), every scene's graph from its own exploration data, the free
    value tuned on validation episodes, then the rows of the test episodes.

    The test episodes and rollout keys are O4A's (:func:`bin_rows` with ``key``); the
    validation episodes are drawn with ``fold_in(key, VALIDATION_FOLD)``, ``config.
    sweep_episodes`` per scene and bin, so they are other draws from the same bins. The
    method trains with ``fold_in(key, 10_000 + its index in configs.INDOOR_METHODS)``.

    Args:
      dataset: every scene's exploration data (``run_seed``'s, in ``dataset.world_names``
        order, the order of the world's scenes).

    Returns:
      ``rows`` (as :func:`evaluate_method`'s), ``tuned`` (the values chosen), ``sweep`` (one
      record per value tried: its mean SR and SPL and its validation rows), ``graphs`` (scene
      -> nodes, edges, images: SPTM and ViNG) and ``timings_s``.
    """
    if method not in baseline_methods.LEARNED:
        raise ValueError(f"not a learned baseline: {method!r}")
    names = list(dataset.world_names)
    k_train = jax.random.fold_in(key, 10_000 + configs.INDOOR_METHODS.index(method))
    navigated = {n: dataset.select(dataset.world == i) for i, n in enumerate(names)}
    prep = baseline_methods.prepare_learned(
        method,
        model,
        dataset,
        roles,
        navigated,
        config,
        STOP,
        out,
        k_train,
        jax.random.fold_in(key, baseline_methods.CONTROLLER_FOLD),
    )
    evaluators: dict = {}

    def rows_for(values, eval_key, count=None):
        agent = prep.agent_for(values)
        if agent not in evaluators:  # one compile per agent (and episode count)
            evaluators[agent] = navigate.make_evaluate(
                world, agent, exp.max_steps, oracle_stop=prep.oracle_stop
            )
        return bin_rows(
            method,
            evaluators[agent],
            lambda n: prep.params_for(n, values),
            world,
            params,
            names,
            exp,
            eval_key,
            count,
        )

    t0 = time.perf_counter()
    k_val = jax.random.fold_in(key, VALIDATION_FOLD)
    tuned, sweep = baseline_methods.tune(
        prep.sweep, lambda v: rows_for(v, k_val, config.sweep_episodes), per="validation"
    )
    t1 = time.perf_counter()
    rows = rows_for(tuned, key)
    timings = dict(prep.timings, sweep_s=t1 - t0, eval_s=time.perf_counter() - t1)
    return {
        "rows": rows,
        "tuned": tuned,
        "sweep": sweep,
        "graphs": dict(prep.graphs),
        "timings_s": timings,
    }


PLAIN_SCENES = SceneConfig()  # how every run's scenes were built before SceneConfig was a field


def scene_inputs(config: SceneConfig) -> dict | None:
    """The scene settings that differ from ``PLAIN_SCENES`` (None if none): what h's
    checkpoints and an export record of the scenes, so that a model trained on scenes built
    otherwise (``--set scene.wall_decor=0.5``) is refused by name, while runs of the default
    scenes, earlier ones included, resume as they did."""
    plain = dataclasses.asdict(PLAIN_SCENES)
    changed = {k: v for k, v in dataclasses.asdict(config).items() if v != plain[k]}
    return json.loads(json.dumps(changed)) if changed else None  # as model.json reads back


def export_model(model: pipeline.O4AModel, folder: Path, scene: dict | None = None) -> None:
    """What navigation needs (h, f-dagger, f, every scene's p+, r if trained) as safetensors
    files of at most 16 MiB plus ``model.json``, every network in the config's
    ``handoff_dtype`` (to which the pipeline rounded each as it was trained, so nothing is
    lost): small enough to travel to a fresh device for the ``eval`` stage, which then needs
    neither data nor training. The paper preset's, in bfloat16: about 34 MB (ResNet-18 22.5
    MB, ten 256-wide p+ 1.05 MB each). ``scene``: the scenes' :func:`scene_inputs`, recorded."""
    tree = {
        "backbone": model.backbone,
        "locomotion": model.locomotion,
        "dynamics": model.dynamics,
        "geodesic": model.geodesic,
    }
    if model.reach is not None:
        tree["reach"] = model.reach
    dtype = model.config.handoff_dtype
    save_params(folder / "o4a", jax.device_get(tree), dtype)
    meta = {
        "dtype": dtype,
        "num_actions": model.num_actions,
        "obs_shape": list(model.obs_shape),
        "scenes": list(model.geodesic),
        "timings_s": model.timings,
    }
    if scene:
        meta["scene"] = scene
    write_json_atomic(folder / "model.json", meta)


def load_model(
    folder: Path, config: pipeline.O4AConfig, scenes: list[str], scene: dict | None = None
) -> pipeline.O4AModel:
    """The model :func:`export_model` wrote, for scenes built as ``scene`` (their
    :func:`scene_inputs`).

    Raises:
      ValueError: the export lacks a p+ for one of ``scenes``.
      pipeline.StaleCheckpointError: it was trained on scenes built otherwise.
    """
    meta = json.loads((folder / "model.json").read_text())
    missing = sorted(set(scenes) - set(meta["scenes"]))
    if missing:
        raise ValueError(f"{folder}: the exported model has no p+ for scenes {missing}")
    if meta.get("scene") != scene:
        raise pipeline.StaleCheckpointError(
            f"{folder}: the exported model was trained on scenes built with "
            f"{meta.get('scene') or 'the plain settings'} (SceneConfig fields that differ from "
            f"the plain scenes), these are built with {scene or 'the plain settings'}: "
            "train again in a new --out, or set scene.* as the run did"
        )
    tree = load_params(folder / "o4a")
    return pipeline.O4AModel(
        config=config,
        num_actions=meta["num_actions"],
        obs_shape=tuple(meta["obs_shape"]),
        backbone=tree["backbone"],
        locomotion=tree["locomotion"],
        dynamics=tree["dynamics"],
        geodesic=tree["geodesic"],
        graphs={},
        timings=meta["timings_s"],
        history=[],
        reach=tree.get("reach"),
    )


def run_seed(
    exp: configs.IndoorNavExperiment,
    train_scenes: list[str],
    test_scenes: list[str],
    out: Path,
    stage: str = "all",
    methods: tuple[str, ...] | None = None,
    show_progress: bool = True,
    baselines: configs.BaselinesConfig | None = None,
) -> dict:
    """One seed's stage in ``out``: explore, train (resuming), evaluate ``methods``.

    The exploration data are regenerated from the seed whenever something trains or builds
    graphs: O4A without an export, and the learned baselines (``baselines`` their settings)
    in ``eval`` and ``all``.

    Returns:
      ``timings_s`` and, after ``eval``/``all``, ``rows`` per method.
    """
    t_start = time.perf_counter()
    methods = tuple(methods or exp.methods)
    evaluating = stage in ("eval", "all")
    learned_baselines = [m for m in methods if m in baseline_methods.LEARNED] if evaluating else []
    if learned_baselines and baselines is None:
        raise ValueError(f"{learned_baselines} need their settings: pass baselines=")
    out.mkdir(parents=True, exist_ok=True)
    scenes, roles = load_scenes(train_scenes, test_scenes, exp.map_resolution, exp.seed, exp.scene)
    scene_record = scene_inputs(exp.scene)  # what h's checkpoints and the export record
    names = [s.name for s in scenes]
    world, params = make_indoor(scenes, exp.world)
    key = jax.random.key(exp.seed)
    k_data, k_train, k_eval = jax.random.split(key, 3)
    timings = {}

    exported = out / "model"
    learned = any(m != "random" for m in methods) or stage in ("local", "heads", "probe")
    from_export = learned and stage == "eval" and (exported / "model.json").is_file()
    dataset = None
    if (learned and not from_export) or learned_baselines:
        t0 = time.perf_counter()
        dataset = group_by_world(explore(k_data, world, params, exp.explore, tuple(names)))
        timings["data_s"] = time.perf_counter() - t0
    model = None
    if from_export:
        model = load_model(exported, exp.o4a, names, scene_record)
    elif learned:
        bar = progress.StageProgress(exp.o4a, out / "metrics.jsonl", enabled=show_progress)
        model = pipeline.run(
            dataset,
            roles,
            exp.o4a,
            k_train,
            workdir=out / "checkpoints",
            geodesic_worlds=names,
            progress_fn=bar,
            until=_UNTIL[stage],
            data_inputs=scene_record,
        )
        bar.close()
        timings.update(model.timings)
        if stage == "probe":
            rows = probe_model(model, dataset, scenes, exp.seed)
            record = {"rows": rows, "device": device_name(), "git_commit": git_commit()}
            write_json_atomic(out / "probe.json", record)
            return {"timings_s": timings, "rows": {}, "probe": rows}
        if not learned_baselines:
            dataset = None  # the paper preset's is gigabytes
        graphs = {n: [g.num_nodes, g.num_edges] for n, g in model.graphs.items()}
        write_json_atomic(out / f"train_{stage}.json", {"timings_s": timings, "graphs": graphs})
        if stage != "local":
            export_model(model, exported, scene_record)
    result = {"timings_s": timings, "rows": {}}
    if evaluating:
        for method in methods:
            t0 = time.perf_counter()
            extra = {}
            if method in learned_baselines:
                extra = evaluate_baseline(
                    method, model, dataset, roles, world, params, exp, baselines, out, k_eval
                )
                rows = extra.pop("rows")
                extra["config"] = dataclasses.asdict(baselines)
            else:
                rows = evaluate_method(method, model, world, params, names, exp, k_eval)
            timings[f"eval_{method}_s"] = time.perf_counter() - t0
            result["rows"][method] = rows
            write_json_atomic(
                out / f"eval_{method}.json",
                {"rows": rows, "roles": roles, "eval_s": timings[f"eval_{method}_s"], **extra},
            )
    timings["total_s"] = time.perf_counter() - t_start
    return result


def _mean_row(rows: list[dict], keys, **fields) -> dict:
    row = dict(fields)
    row.update({k: float(np.mean([r[k] for r in rows])) for k in keys})
    row["episodes"] = int(sum(r["episodes"] for r in rows))
    return row


def aggregate(rows: list[dict]) -> list[dict]:
    """Adds, per (method, seed): ``difficulty: "mean"`` rows per scene (the mean over its bins)
    and ``scene: "mean"`` rows per difficulty (the mean over scenes); then ``seed: "mean"`` /
    ``"std"`` rows per (method, scene, difficulty) over the seeds (std with ddof=0)."""
    keys = [k for k in METRIC_KEYS if k in rows[0]]
    out = list(rows)
    for method in dict.fromkeys(r["method"] for r in rows):
        for seed in dict.fromkeys(r["seed"] for r in rows if r["method"] == method):
            mine = [r for r in rows if r["method"] == method and r["seed"] == seed]
            for scene in dict.fromkeys(r["scene"] for r in mine):
                sub = [r for r in mine if r["scene"] == scene]
                out.append(
                    _mean_row(sub, keys, method=method, scene=scene, difficulty="mean", seed=seed)
                )
            with_means = [r for r in out if r["method"] == method and r["seed"] == seed]
            for diff in dict.fromkeys(r["difficulty"] for r in with_means):
                sub = [r for r in with_means if r["difficulty"] == diff]
                out.append(
                    _mean_row(sub, keys, method=method, scene="mean", difficulty=diff, seed=seed)
                )
    per_seed = list(out)
    groups = dict.fromkeys((r["method"], r["scene"], r["difficulty"]) for r in per_seed)
    for method, scene, diff in groups:
        mine = [
            r
            for r in per_seed
            if (r["method"], r["scene"], r["difficulty"]) == (method, scene, diff)
        ]
        for stat, fn in (("mean", np.mean), ("std", np.std)):
            agg = {"method": method, "scene": scene, "difficulty": diff, "seed": stat}
            agg.update({k: float(fn([r[k] for r in mine])) for k in keys})
            agg["seeds"] = len(mine)
            agg["episodes"] = int(sum(r["episodes"] for r in mine))
            out.append(agg)
    return out


def results_table(rows: list[dict], bins: list[str], title: str) -> str:
    """Markdown in Table 4.3's layout (SR / SSR / SPL per bin, CFT over all bins), averaged
    over scenes, mean +- std over seeds; then per scene (mean over seeds)."""
    stats = {(r["method"], r["scene"], r["difficulty"], r["seed"]): r for r in rows}
    methods = list(dict.fromkeys(r["method"] for r in rows))
    scenes = [s for s in dict.fromkeys(r["scene"] for r in rows) if s != "mean"]
    n_seeds = max((r.get("seeds", 0) for r in rows if r["seed"] == "mean"), default=0)
    head = "| method | " + " | ".join(f"{b} SR | {b} SSR | {b} SPL" for b in bins) + " | CFT |"
    sep = "|---|" + "---|" * (3 * len(bins) + 1)

    def cell(method, scene, diff, key):
        m, s = stats.get((method, scene, diff, "mean")), stats.get((method, scene, diff, "std"))
        if m is None:
            return "–"
        return f"{m[key]:.2f} ± {s[key]:.2f}" if n_seeds > 1 else f"{m[key]:.2f}"

    def line(method, scene):
        cells = [cell(method, scene, b, k) for b in bins for k in ("sr", "ssr", "spl")]
        return f"| {method} | " + " | ".join(cells) + f" | {cell(method, scene, 'mean', 'cft')} |"

    lines = [f"### {title}", "", f"Averaged over {len(scenes)} scene(s); {n_seeds} seed(s).", ""]
    lines += [head, sep] + [line(m, "mean") for m in methods]
    for scene in scenes:
        lines += ["", f"Scene {scene}:", "", head, sep] + [line(m, scene) for m in methods]
    return "\n".join(lines) + "\n"


def collect_rows(out: Path, seeds: list[int]) -> list[dict]:
    """Every per-seed, per-method row under ``out`` for ``seeds`` (sorted by seed, method)."""
    rows = []
    for seed in seeds:
        for path in sorted((out / f"seed_{seed}").glob("eval_*.json")):
            rows += json.loads(path.read_text())["rows"]
    return rows


def collect_tuned(out: Path, seeds: list[int]) -> dict[str, dict[str, dict]]:
    """method -> seed -> the values the baselines chose on validation episodes."""
    tuned = {}
    for seed in seeds:
        for path in sorted((out / f"seed_{seed}").glob("eval_*.json")):
            record = json.loads(path.read_text())
            if "tuned" in record:
                tuned.setdefault(path.stem.removeprefix("eval_"), {})[str(seed)] = record["tuned"]
    return tuned


def run(
    exp: configs.IndoorNavExperiment,
    train_scenes: list[str],
    test_scenes: list[str],
    out: Path,
    preset: str = "custom",
    stage: str = "all",
    methods: tuple[str, ...] | None = None,
    seeds: list[int] | None = None,
    show_progress: bool = True,
    baselines: configs.BaselinesConfig | None = None,
    overrides: tuple[str, ...] = (),
) -> list[dict]:
    """Runs ``stage`` for each seed, then rewrites the table from every evaluated row in ``out``.

    ``baselines`` sets GC-BC, SPTM and ViNG (default: ``configs.INDOOR_BASELINE_PRESETS[
    preset]()``); ``overrides``: the ``--set`` assignments ``exp`` already carries, named in the
    recorded command.

    Returns:
      The aggregated rows (empty when nothing has been evaluated yet).
    """
    if stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    methods = tuple(methods or exp.methods)
    bad = set(methods) - set(configs.INDOOR_METHODS)
    if bad:
        raise ValueError(f"unknown methods {sorted(bad)}; choose among {configs.INDOOR_METHODS}")
    evaluating = stage in ("eval", "all")
    if baselines is None and evaluating and set(methods) & set(baseline_methods.LEARNED):
        if preset not in configs.INDOOR_BASELINE_PRESETS:
            raise ValueError(
                f"no indoor baseline preset named {preset!r} (have "
                f"{sorted(configs.INDOOR_BASELINE_PRESETS)}): pass baselines="
            )
        baselines = configs.INDOOR_BASELINE_PRESETS[preset]()
    seeds = list(seeds) if seeds else [exp.seed]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct, got {seeds}")
    # fail early on bad maps
    load_scenes(train_scenes, test_scenes, exp.map_resolution, config=exp.scene)
    t_start = time.perf_counter()
    use_compile_cache(out / ".xla_cache")
    timings, rows, probes = {}, [], []
    for seed in seeds:
        result = run_seed(
            dataclasses.replace(exp, seed=seed),
            train_scenes,
            test_scenes,
            out / f"seed_{seed}",
            stage,
            methods,
            show_progress,
            baselines,
        )
        timings[f"seed_{seed}"] = result["timings_s"]
        if stage == "probe":
            probes += result["probe"]
            write_probe(out, probes, preset, seeds, timings, overrides)
            continue
        # rewritten after every seed: a run cut short keeps the table of the seeds it finished
        rows = write_results(
            exp,
            train_scenes,
            test_scenes,
            out,
            preset,
            stage,
            methods,
            seeds,
            timings,
            t_start,
            overrides,
        )
    return rows


def _set_flags(overrides) -> str:
    return f" --set {' '.join(overrides)}" if overrides else ""


def write_probe(out: Path, rows: list[dict], preset: str, seeds, timings, overrides=()) -> None:
    """``out/probe.json`` / ``probe.md``: :mod:`experiments.indoor_probe`'s rows of the seeds
    probed so far."""
    command = f"o4a indoor-nav --preset {preset} --stage probe --seeds {' '.join(map(str, seeds))}"
    command += _set_flags(overrides)
    record = {
        "command": command,
        "device": device_name(),
        "git_commit": git_commit(),
        "timings": timings,
        "rows": rows,
    }
    write_json_atomic(out / "probe.json", record)
    md = f"# Indoor O4A probe ({preset} preset)\n\n`{command}`, {device_name()}.\n\n"
    sweep = radius_table(rows)
    if sweep:
        sweep = "\nThe graph with a tighter loop-closure radius (d_h units):\n\n" + sweep
    write_text_atomic(out / "probe.md", md + probe_table(rows) + sweep)


def write_results(
    exp,
    train_scenes,
    test_scenes,
    out: Path,
    preset,
    stage,
    methods,
    seeds,
    timings,
    t_start,
    overrides=(),
) -> list[dict]:
    """Aggregates every evaluated row of ``seeds`` in ``out`` into results.json / results.md."""
    rows = collect_rows(out, seeds)
    if not rows:
        return []
    rows = aggregate(rows)
    wall = time.perf_counter() - t_start
    command = (
        f"o4a indoor-nav --preset {preset} --stage {stage} --methods {' '.join(methods)} "
        f"--seeds {' '.join(map(str, seeds))}" + _set_flags(overrides)
    )
    record = {
        "experiment": "indoor navigation (thesis Table 4.3)",
        "preset": preset,
        "command": command,
        "device": device_name(),
        "git_commit": git_commit(),
        "seeds": sorted({r["seed"] for r in rows if isinstance(r["seed"], int)}),
        "wall_clock_s": wall,
        "timings": timings,
        "config": dataclasses.asdict(exp),
        "scenes": {"train": list(train_scenes), "test": list(test_scenes)},
        "tuned": collect_tuned(out, seeds),
        "rows": rows,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "results.json", record)
    bins = [b for b, _, _ in exp.bins]
    md = results_table(rows, bins, f"O4A indoors ({preset} preset, {device_name()})")
    if record["tuned"]:
        md += "\nChosen on validation episodes (never the test episodes):\n\n"
        md += "".join(
            f"- {method}: "
            + "; ".join(f"seed {s}: {json.dumps(v)}" for s, v in per_seed.items())
            + "\n"
            for method, per_seed in record["tuned"].items()
        )
    md += f"\nThis call: {stage}, {wall:.0f} s so far; per seed: "
    md += "; ".join(
        f"{s}: " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()) for s, t in timings.items()
    )
    write_text_atomic(out / "results.md", md + ".\n")
    return rows


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "indoor-nav",
        help="O4A on indoor scenes (Table 4.3)",
        description="Explore indoor scenes, train O4A, navigate by difficulty, write the table.",
    )
    p.add_argument("--preset", choices=sorted(configs.INDOOR_PRESETS), default="quick")
    p.add_argument(
        "--scenes",
        nargs="+",
        help="training scenes: apartment_<n>, office_<n> or map_server YAMLs "
        "(PATH.yaml@x0,y0,x1,y1 crops, metres); default: the preset's",
    )
    p.add_argument(
        "--test-scenes",
        nargs="*",
        default=[],
        help="scenes only navigated (their graph and p+ from their own exploration data)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/indoor_nav"), help="output folder")
    p.add_argument("--stage", choices=STAGES, default="all", help="what this call runs")
    p.add_argument("--methods", nargs="+", choices=configs.INDOOR_METHODS, help="rows to evaluate")
    p.add_argument("--episodes", type=int, help="episodes per bin per scene (preset's default)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument(
        "--set",
        nargs="+",
        default=[],
        metavar="FIELD=VALUE",
        help="override preset fields, e.g. o4a.local.margin_neg=2.0 o4a.local.augment=null; "
        "baselines.FIELD=VALUE sets the preset's baselines (configs.BaselinesConfig), e.g. "
        "baselines.sptm.graph.memory_stride=5",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


BASELINES_PREFIX = "baselines."  # --set baselines.FIELD=VALUE: the BaselinesConfig's fields


def baselines_override(
    preset: str, assignments: list[str], methods: tuple[str, ...]
) -> configs.BaselinesConfig | None:
    """The preset's baselines with ``--set baselines.FIELD=VALUE`` items applied (the prefix
    dropped), or None when there are none (``run`` then takes the preset's).

    Raises:
      ValueError: no learned baseline is among ``methods`` (the items would change nothing),
        or the preset has no baselines.
    """
    if not assignments:
        return None
    learned = sorted(set(methods) & set(baseline_methods.LEARNED))
    if not learned:
        raise ValueError(
            f"--set {assignments[0]}: no learned baseline among the methods {list(methods)} "
            f"(add one of {list(baseline_methods.LEARNED)} to --methods)"
        )
    if preset not in configs.INDOOR_BASELINE_PRESETS:
        raise ValueError(f"--set {assignments[0]}: no indoor baseline preset named {preset!r}")
    baselines = configs.INDOOR_BASELINE_PRESETS[preset]()
    for assignment in assignments:
        baselines = configs.override(baselines, assignment[len(BASELINES_PREFIX) :])
    return baselines


def main(args: argparse.Namespace) -> int:
    exp = configs.INDOOR_PRESETS[args.preset]()
    mine = [a for a in args.set if a.startswith(BASELINES_PREFIX)]
    for assignment in (a for a in args.set if a not in mine):
        exp = configs.override(exp, assignment)
    methods = tuple(args.methods) if args.methods else exp.methods
    baselines = baselines_override(args.preset, mine, methods)
    if args.episodes is not None:
        exp = dataclasses.replace(exp, episodes=args.episodes)
    rows = run(
        exp,
        list(args.scenes or exp.scenes),
        list(args.test_scenes),
        args.out,
        preset=args.preset,
        stage=args.stage,
        methods=methods,
        seeds=args.seeds,
        show_progress=not args.no_progress,
        baselines=baselines,
        overrides=tuple(args.set),
    )
    if args.stage == "probe":
        print((args.out / "probe.md").read_text())
    elif rows:
        print(results_table(rows, [b for b, _, _ in exp.bins], f"O4A indoors ({args.preset})"))
        print(f"results in {args.out}/results.json, results.md")
    else:
        print(f"stage {args.stage} done; checkpoints in {args.out}/seed_*/checkpoints")
        total = exp.o4a.local_fit.num_steps
        for seed in args.seeds if args.stage == "local" else ():
            meta = args.out / f"seed_{seed}" / "checkpoints" / "local" / f"{pipeline.HANDOFF}.json"
            done = json.loads(meta.read_text())["num_steps"] if meta.is_file() else total
            if done < total:  # o4a.local_slices: one slice a call
                print(
                    f"seed {seed}: the local stage has {done} of its {total} steps; run "
                    "--stage local again (from this hand-off) for the next slice"
                )
    return 0
