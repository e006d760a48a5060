"""The learned baselines beside a trained O4A, as the maze and indoor experiments both run them.

Glue only, shared by ``experiments.maze_baselines`` and ``experiments.indoor_o4a``: trains GC-BC,
SPTM or ViNG with the run's O4A backbone and head sizes (same capacity; checkpoints under
``out/checkpoints``, resumed by a rerun), builds SPTM's and ViNG's graphs from each navigated
world's own exploration data, trains the locomotion network that steers both to their waypoints
(:func:`waypoint_controller`), and picks a method's free value from validation summaries
(:func:`tune`). Which episodes validate and which test is the caller's.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from experiments import configs
from o4a_jax import baselines, pipeline
from o4a_jax import data as data_lib
from o4a_jax.baselines import topological as topo

LEARNED = ("gcbc", "sptm", "ving")
# fold_in(a seed's evaluation key, this) trains SPTM's and ViNG's shared waypoint policy
CONTROLLER_FOLD = 20_000


@dataclasses.dataclass
class PreparedMethod:
    """One method ready to evaluate.

    Attributes:
      agent_for: tuned values -> the agent.
      params_for: (world, tuned values) -> the agent's params in that world.
      oracle_stop: evaluate with the world's oracle STOP.
      sweep: the values to try on validation episodes (none: nothing to tune).
      graphs: world -> graph sizes (graph methods).
      timings: seconds spent preparing (training, graphs).
    """

    agent_for: Callable[[dict], Any]
    params_for: Callable[[str, dict], Any]
    oracle_stop: bool
    sweep: Sequence[dict] = ()
    graphs: Mapping[str, dict] = dataclasses.field(default_factory=dict)
    timings: dict[str, float] = dataclasses.field(default_factory=dict)


def jsonl_log(path: Path):
    """A ``progress_fn(step, metrics)`` appending one JSON line per report (flushed)."""
    path.parent.mkdir(parents=True, exist_ok=True)

    def log(step, metrics):
        with path.open("a") as f:
            f.write(json.dumps({"step": step, **metrics}) + "\n")

    return log


def with_capacity(config, o4a_config: pipeline.O4AConfig):
    """A baseline config with the run's O4A backbone and head sizes (same capacity)."""
    return dataclasses.replace(config, backbone=o4a_config.backbone, heads=o4a_config.heads)


def waypoint_policy(
    config: configs.BaselinesConfig,
    o4a_config: pipeline.O4AConfig,
    dataset: data_lib.Dataset,
    roles: Mapping[str, str],
    workdir: str | Path,
    log: Callable | None,
    key: jax.Array,
) -> baselines.GCBCModel:
    """The goal-conditioned waypoint policy of ``config.waypoint_offset`` (set): ``config.gcbc``'s
    network and schedule at the run's O4A capacity, on hindsight goals 1 to that many steps
    ahead, checkpointed in ``workdir/waypoint_policy`` (a rerun resumes it)."""
    policy_config = dataclasses.replace(
        with_capacity(config.gcbc, o4a_config), max_goal_offset=config.waypoint_offset
    )
    return baselines.train_gcbc(
        dataset, dict(roles), policy_config, key, workdir, log, name="waypoint_policy"
    )


def waypoint_controller(
    model: pipeline.O4AModel,
    dataset: data_lib.Dataset,
    roles: Mapping[str, str],
    config: configs.BaselinesConfig,
    workdir: Path,
    log: Callable,
    key: jax.Array,
) -> tuple[baselines.PairModel, dict]:
    """SPTM's and ViNG's controller L as ``(pair model, {"backbone", "head"})``: its first
    ``num_actions`` outputs score the moves toward a waypoint image.

    With ``config.waypoint_offset`` set, :func:`waypoint_policy` (a second caller resumes the
    finished run, so SPTM and ViNG of one seed share it); otherwise O4A's h and f-dagger.
    """
    if config.waypoint_offset is None:
        backbone, locomotion, _, _ = model.networks()
        return (
            baselines.PairModel(backbone, locomotion),
            {"backbone": model.backbone, "head": model.locomotion},
        )
    policy = waypoint_policy(config, model.config, dataset, roles, workdir, log, key)
    return policy.model, policy.params


def prepare_learned(
    method: str,
    model: pipeline.O4AModel,
    dataset: data_lib.Dataset,
    roles: Mapping[str, str],
    navigated: Mapping[str, data_lib.Dataset],
    config: configs.BaselinesConfig,
    stop_action: int,
    out: Path,
    key: jax.Array,
    controller_key: jax.Array,
) -> PreparedMethod:
    """Trains a learned baseline (resuming) and returns how to build its agents and params.

    Args:
      method: one of LEARNED.
      model: the trained O4A: its config sets the capacity (and, with
        ``config.waypoint_offset=None``, its h and f-dagger steer SPTM and ViNG).
      dataset, roles: every world's data and its role; trains on the train worlds' train
        split, validation loss on the val worlds (``o4a_jax.baselines.common.role_datasets``).
      navigated: world -> its own exploration data, for every world SPTM or ViNG navigate
        (each gets its graph; all are padded to one shape, so one compile serves them).
      config: the baselines' settings and sweeps.
      stop_action: the index of STOP.
      out: the seed's folder (checkpoints in ``out/checkpoints/<method>``, training curves
        appended to ``out/baseline_metrics.jsonl``).
      key: the method's training key.
      controller_key: the waypoint policy's training key (:func:`waypoint_controller`), the
        same for every method of a seed (``fold_in(eval key, CONTROLLER_FOLD)``), so SPTM and
        ViNG share one policy.
    """
    if method not in LEARNED:
        raise ValueError(f"not a learned baseline: {method!r}; choose from {', '.join(LEARNED)}")
    t0 = time.perf_counter()
    workdir = out / "checkpoints"
    log = jsonl_log(out / "baseline_metrics.jsonl")
    roles = dict(roles)
    if method == "gcbc":
        trained = baselines.train_gcbc(
            dataset, roles, with_capacity(config.gcbc, model.config), key, workdir, log
        )
        agents = {g: trained.agent(g, stop_action) for g in config.gcbc_greedy}
        return PreparedMethod(
            agent_for=lambda v: agents[v["greedy"]],
            params_for=lambda w, v: trained.params,
            oracle_stop=True,
            sweep=[{"greedy": g} for g in config.gcbc_greedy],
            timings={"train_s": time.perf_counter() - t0},
        )
    if method == "sptm":
        trained = baselines.train_sptm(
            dataset, roles, with_capacity(config.sptm, model.config), key, workdir, log
        )
        thresholds = config.sptm_stop_thresholds
    else:
        trained = baselines.train_ving(
            dataset, roles, with_capacity(config.ving, model.config), key, workdir, log
        )
        thresholds = config.ving_stop_thresholds
    t1 = time.perf_counter()
    steer, steer_params = waypoint_controller(
        model, dataset, roles, config, workdir, log, controller_key
    )
    t2 = time.perf_counter()
    graphs = {
        w: trained.world_graph(ds, steer, steer_params, model.config.encode_batch)
        for w, ds in navigated.items()
    }
    padding = {  # one shape for every world: one compile
        "num_nodes": topo.padded_size(max(g.graph.num_nodes for g in graphs.values())),
        "num_images": topo.padded_size(
            max(g.graph.num_images for g in graphs.values()), topo.IMAGE_BUCKET
        ),
    }
    agent = trained.agent(steer, stop_action=stop_action)
    return PreparedMethod(
        agent_for=lambda v: agent,
        params_for=lambda w, v: trained.agent_params(
            graphs[w], steer_params, v["stop_threshold"], **padding
        ),
        oracle_stop=False,
        sweep=[{"stop_threshold": t} for t in thresholds],
        graphs={
            w: {
                "nodes": g.graph.num_nodes,
                "edges": g.graph.num_edges,
                "images": g.graph.num_images,
            }
            for w, g in graphs.items()
        },
        timings={
            "train_s": t1 - t0,
            "controller_s": t2 - t1,
            "graph_s": time.perf_counter() - t2,
        },
    )


def better(a: dict, b: dict | None) -> bool:
    """Whether validation summary ``a`` beats ``b``: higher mean SR, then higher mean SPL."""
    return b is None or (a["sr"], a["spl"]) > (b["sr"], b["spl"])


def tune(
    sweep: Sequence[dict], validate: Callable[[dict], list[dict]], per: str
) -> tuple[dict, list[dict]]:
    """The swept values with the best mean validation SR (then SPL; the first on ties).

    Args:
      sweep: the values to try (empty: nothing to tune).
      validate: values -> one summary (with ``sr`` and ``spl``) per validation set.
      per: the key the summaries are recorded under.

    Returns:
      (the chosen values, ``{}`` for an empty sweep; one record per value tried:
      ``{**values, "mean": {"sr", "spl"}, per: summaries}``).
    """
    tuned, best, records = {}, None, []
    for values in sweep:
        summaries = validate(values)
        mean = {k: float(np.mean([s[k] for s in summaries])) for k in ("sr", "spl")}
        records.append({**values, "mean": mean, per: summaries})
        if better(mean, best):
            best, tuned = mean, values
    return tuned, records
