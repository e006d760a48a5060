"""The One-4-All pipeline, written once for every world: data -> h, f-dagger -> graphs -> f, p+
(and, optionally, the reach head r that ``NavigationConfig.stop_on="reach"`` stops with).

The pipeline sees only datasets (``o4a_jax.data.Dataset``) and the role of each world:
``train`` worlds train h, f-dagger and f; ``val`` worlds select h's checkpoint; every world named
in ``geodesic_worlds`` (the test worlds, typically) gets its own graph and p+, from its own data,
which h, f-dagger and f never saw. Each stage checkpoints under ``workdir`` and a rerun resumes.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from o4a_jax import checkpoint as ckpt_lib
from o4a_jax import data as data_lib
from o4a_jax import graph as graph_lib
from o4a_jax import train
from o4a_jax.checkpoint import PARAM_DTYPES, write_json_atomic
from o4a_jax.navigate import NavigationConfig, O4AAgent, O4AParams
from o4a_jax.nets import (
    BackboneConfig,
    HeadsConfig,
    Network,
    ResNetConfig,
    make_backbone,
    make_forward_dynamics,
    make_geodesic_regressor,
    make_locomotion_head,
    make_reach_head,
)

ProgressFn = Callable[[int, dict[str, float]], None]
STAGES = ("local", "dynamics", "geodesic")


@dataclasses.dataclass(frozen=True)
class O4AConfig:
    """Everything that defines an O4A run (defaults: the thesis's maze settings, 4.3.1.2).

    Attributes:
      backbone, heads: network sizes (the maze's conv backbone, or ResNet-18 for indoors).
      local: the siamese + locomotion objective and batch.
      local_fit, dynamics_fit, geodesic_fit: steps per stage (thesis: 100k, 45k, 10k).
      optim: Adam, lr 5e-4.
      dynamics_batch_size: edges per step for f.
      geodesic: p+ batch and input noise.
      navigation: Algorithm 1's settings.
      dynamics_edges: the edges f trains on: ``"all"`` (E_o and E_p labelled by f-dagger, the
        thesis's co-training) or ``"chain"`` (the recorded transitions E_o with their recorded
        actions only, for when f-dagger's loop closures are still imprecise).
      dynamics_shift_noise: std of the shift added to both ends of f's training edges.
      dynamics_retrieval: an optional term beside f's squared error (``train.RetrievalConfig``:
        f's guess should be nearer its edge's end than other codes); weight 0: the thesis.
      closures_per_action: at most this many loop closures per vertex and predicted action,
        the nearest in d_h (``graph.build_graph``); None: all (the thesis). When h's metric
        collapses on an unseen world, the radius test alone lets many far pairs through.
      local_restarts, local_restart_steps: train this many initialisations of h and f-dagger
        for ``local_restart_steps`` each and continue the one with the lowest loss on the val
        worlds (needs val worlds; 1: a single initialisation, the thesis). Short schedules
        split by initialisation: some seeds reach val locomotion accuracy 0.95 within 1,000
        steps, others stay below 0.4 after 4,500, and the val loss tells them apart early.
      dynamics_on_navigated: f also fits the edges of every world that gets a p+ (from that
        world's own exploration data, the data its graph and p+ are built from; no ground
        truth). False: f sees the train worlds only (the thesis). For short schedules whose h
        does not yet generalise to unseen worlds, f then predicts in the codes it navigates.
        f is then kept at its last step (no selection on the val worlds).
      closure_max_distance: a loop closure f-dagger predicts enters the graph only if the two
        codes are within this d_h (``"margin"``: the siamese loss's positive margin m+, the
        radius h is trained to keep one-step transitions in); None: every predicted closure
        (the thesis, 4.2.2.4). Short schedules leave f-dagger a few false closures between
        distant places ("wormholes"), which the metric h already puts far apart.
      graph_max_goals: goal vertices per world whose d_G tables p+ is fitted to (all vertices if
        fewer); every vertex is a first argument of p+ either way.
      encode_batch: images per device call when encoding datasets.
      reach: the reach head r (``train.ReachConfig``), trained after p+ on the train worlds'
        codes when ``reach.num_steps`` > 0; the stop test ``navigation.stop_on="reach"``
        needs it. Default: none (the thesis).
      handoff_dtype: how the files that carry a run from one stage to the next store its
        networks: the local stage's hand-off (h, f-dagger) and the export the eval stage
        loads (every network). ``"float32"`` or ``"bfloat16"``, half the bytes: the paper
        preset's ResNet-18 is 45 MB in float32, over what one device call can carry beside
        the wheels. With ``"bfloat16"`` each network is rounded to it as soon as it is
        trained, before anything uses it (f before p+ is fitted on its guesses), so later
        stages see the same networks whether they run in the same process or from the files
        on another machine.
      local_slices: train h and f-dagger in this many slices of ``local_fit.num_steps /
        local_slices`` steps, each from the last one's hand-off (rounded to
        ``handoff_dtype``) with a fresh Adam (the orbax checkpoints that hold its moments are
        too large to travel between device calls). ``--stage local`` trains one slice a call,
        so a local stage longer than one call spreads over several; later stages train the
        slices left. The slices are the config's, not the calls': one process and n calls
        give the same networks. 1: one run of ``local_fit`` (the thesis).
      local_slice_warmup: with ``local_slices`` > 1, every slice warms the learning rate up
        linearly over this many steps: a fresh Adam's first updates are about the learning
        rate in every parameter, whatever its gradient.
    """

    backbone: BackboneConfig | ResNetConfig = BackboneConfig()
    heads: HeadsConfig = HeadsConfig()
    local: train.LocalConfig = train.LocalConfig()
    local_fit: train.FitConfig = train.FitConfig(100_000, 500, 5_000, 5_000)
    dynamics_fit: train.FitConfig = train.FitConfig(45_000, 500, 5_000, 5_000)
    geodesic_fit: train.FitConfig = train.FitConfig(10_000, 500, 0, 5_000)
    optim: train.OptimConfig = train.OptimConfig()
    dynamics_batch_size: int = 256
    geodesic: train.GeodesicConfig = train.GeodesicConfig()
    navigation: NavigationConfig = NavigationConfig()
    dynamics_edges: str = "all"
    dynamics_shift_noise: float = 0.0
    dynamics_retrieval: train.RetrievalConfig = train.RetrievalConfig()
    closure_max_distance: float | str | None = None
    closures_per_action: int | None = None
    local_restarts: int = 1
    local_restart_steps: int = 500
    dynamics_on_navigated: bool = False
    graph_max_goals: int = 4096
    encode_batch: int = 1024
    reach: train.ReachConfig = train.ReachConfig()
    handoff_dtype: str = "float32"
    local_slices: int = 1
    local_slice_warmup: int = 100

    def __post_init__(self):
        if self.local_slices < 1 or self.local_slice_warmup < 0:
            raise ValueError(
                f"local_slices must be >= 1 and local_slice_warmup >= 0, got "
                f"{self.local_slices} and {self.local_slice_warmup}"
            )
        if self.handoff_dtype not in PARAM_DTYPES:
            raise ValueError(
                f"handoff_dtype must be one of {PARAM_DTYPES}, got {self.handoff_dtype!r}"
            )
        if self.dynamics_edges not in ("all", "chain"):
            raise ValueError(
                f"dynamics_edges must be 'all' or 'chain', got {self.dynamics_edges!r}"
            )
        d = self.closure_max_distance
        if not (d is None or d == "margin" or (isinstance(d, (int, float)) and d > 0)):
            raise ValueError(f"closure_max_distance must be None, 'margin' or > 0, got {d!r}")
        if self.local_restarts < 1 or self.local_restart_steps < 1:
            raise ValueError(
                "local_restarts and local_restart_steps must be >= 1, got "
                f"{self.local_restarts} and {self.local_restart_steps}"
            )
        if self.local_restarts > 1 and self.local_restart_steps % self.local_fit.chunk_size:
            raise ValueError(
                f"local_restart_steps={self.local_restart_steps} must be a multiple of "
                f"local_fit.chunk_size={self.local_fit.chunk_size}"
            )
        k = self.closures_per_action
        if k is not None and not (isinstance(k, int) and k >= 1):
            raise ValueError(f"closures_per_action must be None or an int >= 1, got {k!r}")

    @property
    def closure_radius(self) -> float | None:
        """closure_max_distance as a number (``"margin"`` resolved to local.margin_pos)."""
        if self.closure_max_distance == "margin":
            return self.local.margin_pos
        return self.closure_max_distance


def o4a_networks(config: O4AConfig, obs_shape: tuple[int, ...], num_actions: int):
    """(h, f-dagger, f, p+) of an O4A config for observations of ``obs_shape`` (K, H, W, 3) and
    ``num_actions`` moves (STOP included; f-dagger adds NOT_CONNECTED). The local forward
    term's model g (``LocalConfig.forward_weight``) is f's architecture."""
    n = config.backbone.code_dim
    return (
        make_backbone(config.backbone, obs_shape),
        make_locomotion_head(config.heads, n, num_actions + 1),
        make_forward_dynamics(config.heads, n, num_actions),
        make_geodesic_regressor(config.heads, n),
    )


@dataclasses.dataclass
class O4AModel:
    """A trained O4A system: shared h, f-dagger, f and one p+ per navigated world."""

    config: O4AConfig
    num_actions: int
    obs_shape: tuple[int, ...]
    backbone: Any  # {"params", "batch_stats"}
    locomotion: Any  # params of f-dagger
    dynamics: Any  # params of f
    geodesic: dict[str, Any]  # world name -> params of its p+
    graphs: dict[str, graph_lib.Graph]
    timings: dict[str, float]
    history: list[dict[str, float]]
    reach: Any = None  # params of r, or None (``O4AConfig.reach``)

    def networks(self):
        return o4a_networks(self.config, self.obs_shape, self.num_actions)

    def reach_network(self):
        """r's network (``make_reach_head``); its params are ``self.reach``."""
        return make_reach_head(self.config.heads, self.config.backbone.code_dim)

    def agent(
        self,
        navigation: NavigationConfig | None = None,
        stop_action: int = 0,
        scan_action: int | None = None,
    ) -> O4AAgent:
        """Algorithm 1 with this model's networks (``navigation``: other settings than the
        config's; ``scan_action``: the world's turn, for ``navigation.scan_threshold``).
        The agent raises ValueError if the stop test is ``"reach"`` and there is no r."""
        backbone, _, dynamics, geodesic = self.networks()
        return O4AAgent(
            backbone=backbone,
            dynamics=dynamics,
            geodesic=geodesic,
            config=navigation or self.config.navigation,
            num_actions=self.num_actions,
            code_dim=self.config.backbone.code_dim,
            stop_action=stop_action,
            reach=self.reach_network() if self.reach is not None else None,
            scan_action=scan_action,
        )

    def agent_params(self, world: str) -> O4AParams:
        if world not in self.geodesic:
            raise KeyError(f"no geodesic regressor for world {world!r}; have {list(self.geodesic)}")
        return O4AParams(
            backbone=self.backbone,
            dynamics=self.dynamics,
            geodesic=self.geodesic[world],
            reach=self.reach,
        )


@functools.lru_cache(maxsize=16)
def _encoder(backbone):
    return jax.jit(backbone.apply)


def encode(backbone, variables, obs: np.ndarray, batch: int = 1024) -> np.ndarray:
    """h over (N, K, H, W, 3) uint8 in fixed-size device batches (one compile per run)."""
    fn = _encoder(backbone)
    n = obs.shape[0]
    out = []
    for i in range(0, n, batch):
        chunk = obs[i : i + batch]
        pad = batch - chunk.shape[0]
        if pad:
            chunk = np.concatenate([chunk, np.zeros((pad, *chunk.shape[1:]), chunk.dtype)])
        out.append(np.asarray(fn(variables, jnp.asarray(chunk)))[: batch - pad])
    return np.concatenate(out) if out else np.zeros((0,), np.float32)


def world_graph(
    ds: data_lib.Dataset,
    backbone,
    backbone_vars,
    pair_fn,
    pair_params,
    num_actions: int,
    encode_batch: int,
    closure_max_distance: float | None = None,
    closures_per_action: int | None = None,
) -> graph_lib.Graph:
    """The graph of one world's dataset (all of its samples, both splits)."""
    first, inverse = graph_lib.unique_observations(ds.obs)
    codes = encode(backbone, backbone_vars, ds.obs[first], encode_batch)
    return graph_lib.build_graph(
        pair_fn,
        pair_params,
        codes,
        node_of_sample=inverse,
        first_sample=first,
        transitions=ds.transitions(),
        observed_action=ds.action,
        not_connected=num_actions,
        closure_max_distance=closure_max_distance,
        closures_per_action=closures_per_action,
    )


def best_local_start(
    cfg: O4AConfig,
    backbone,
    head,
    opt,
    local_step,
    local_data,
    key,
    eval_fn,
    report,
    mesh=None,
    forward=None,
):
    """The local state, after ``cfg.local_restart_steps``, of the initialisation (of
    ``cfg.local_restarts``) with the lowest val loss; restart 0 is the single-start run's."""
    steps = cfg.local_restart_steps
    fit_cfg = train.FitConfig(steps, cfg.local_fit.chunk_size, steps, 0, cfg.local_fit.scan)
    best, best_val = None, float("inf")
    for r in range(cfg.local_restarts):
        k_init = key if r == 0 else jax.random.fold_in(key, 1_000_003 + r)
        start = train.init_local_state(backbone, head, opt, k_init, forward)
        result = train.fit(
            "local", start, local_step, local_data, key, fit_cfg, eval_fn=eval_fn, mesh=mesh
        )
        report(steps, {"local/restart": r, "local/restart_val_loss": result.best_val})
        if result.best_val < best_val:
            best, best_val = result.state, result.best_val
    return best


def dynamics_training_worlds(
    cfg: O4AConfig, train_worlds: Sequence[str], navigated_worlds: Sequence[str]
) -> list[str]:
    """The worlds whose graph edges train f (``cfg.dynamics_on_navigated``)."""
    worlds = list(train_worlds)
    if cfg.dynamics_on_navigated:
        worlds += [w for w in navigated_worlds if w not in worlds]
    return worlds


@functools.lru_cache(maxsize=16)
def _pair_fn(head):
    def pair_fn(params, x_s, x_t):
        return head.apply({"params": params}, x_s, x_t)

    return pair_fn


class StaleCheckpointError(RuntimeError):
    """A stage's checkpoints were trained from other inputs than the run now gives it."""


def inputs_fingerprint(*trees, **settings) -> str:
    """sha256 of parameter trees (shapes, dtypes, bytes) and JSON-able settings: what a
    stage's checkpoints were trained from. Parameters restored from a checkpoint are
    bit-identical on any machine, so a run resumed elsewhere gets the same fingerprint."""
    digest = hashlib.sha256()
    for tree in trees:
        for leaf in jax.tree.leaves(jax.device_get(tree)):
            a = np.asarray(leaf)
            digest.update(f"{a.shape}{a.dtype}".encode())
            digest.update(np.ascontiguousarray(a).tobytes())
    digest.update(json.dumps(settings, sort_keys=True, default=str).encode())
    return digest.hexdigest()


def _fit_local(
    cfg, backbone, head, opt, local_step, local_data, k_local, eval_fn, report, mesh, forward,
    workdir,
):  # fmt: skip
    """Stage 1's fit (with ``cfg.local_restarts`` starts, resuming from orbax checkpoints in
    ``workdir/local``): (h's variables, f-dagger's params) of the best validation step."""
    state = train.init_local_state(backbone, head, opt, k_local, forward)
    resuming = workdir is not None and has_stage_checkpoints(workdir / "local")
    if cfg.local_restarts > 1 and eval_fn is not None and not resuming:
        state = best_local_start(
            cfg, backbone, head, opt, local_step, local_data, k_local, eval_fn, report, mesh,
            forward,
        )  # fmt: skip
    result = train.fit(
        "local",
        state,
        local_step,
        local_data,
        k_local,
        cfg.local_fit,
        eval_fn=eval_fn,
        checkpoint_dir=str(workdir / "local") if workdir else None,
        progress_fn=report,
        mesh=mesh,
    )
    return _best_local(result)


HANDOFF = "handoff"  # stage_dir/handoff-*.safetensors + handoff.json: the finished local stage


def save_local_handoff(
    stage_dir: Path,
    backbone_vars,
    head_params,
    fingerprint: str,
    num_steps: int,
    dtype: str,
    forward_params=None,
) -> list[Path]:
    """The finished local stage as safetensors shards of at most 16 MiB (``handoff-*``) and
    ``handoff.json`` (what it was trained from, its step count, the dtype): what a later call
    on a fresh machine needs to go on with the graph and the heads, without the orbax
    checkpoints (optimizer state included, three times the size and hundreds of files).
    ``forward_params``: the forward term's g (``LocalConfig.forward_weight``), which a later
    slice of a sliced stage goes on training (the graph and the heads never read it)."""
    tree = {"backbone": jax.device_get(backbone_vars), "head": jax.device_get(head_params)}
    if forward_params is not None:
        tree["forward"] = jax.device_get(forward_params)
    paths = ckpt_lib.save_params(stage_dir / HANDOFF, tree, dtype)
    meta = {"fingerprint": fingerprint, "num_steps": int(num_steps), "dtype": dtype}
    write_json_atomic(stage_dir / f"{HANDOFF}.json", meta)
    return paths


def local_handoff_steps(stage_dir: Path, fingerprint: str) -> int:
    """Steps of h and f-dagger the hand-off in ``stage_dir`` holds (0: none, or trained from
    other inputs): a finished local stage's count, or a slice's (``local_slices``)."""
    meta_path = stage_dir / f"{HANDOFF}.json"
    if not (meta_path.is_file() and ckpt_lib.has_params(stage_dir / HANDOFF)):
        return 0
    meta = json.loads(meta_path.read_text())
    return int(meta.get("num_steps", 0)) if meta.get("fingerprint") == fingerprint else 0


def load_local_handoff(stage_dir: Path, fingerprint: str, num_steps: int):
    """(h's variables, f-dagger's params, g's params or None) from :func:`save_local_handoff`'s
    files in ``stage_dir``, or None when there are none, or they were trained from other inputs
    or for another step count (then the stage resumes from its orbax checkpoints, or trains)."""
    if local_handoff_steps(stage_dir, fingerprint) != num_steps:
        return None
    tree = ckpt_lib.load_params(stage_dir / HANDOFF)
    backbone_vars = {"params": {}, "batch_stats": {}} | tree["backbone"]  # empty ones unsaved
    return backbone_vars, tree["head"], tree.get("forward")


def _best_local(result: train.FitResult):
    """(h's variables, f-dagger's params) of a local fit's best step."""
    params, stats = result.best["params"], result.best["batch_stats"]
    return {"params": params["backbone"], "batch_stats": stats}, params["head"]


def _best_forward(result: train.FitResult):
    """g's params at a local fit's best step (``LocalConfig.forward_weight``), or None."""
    return result.best["params"].get("forward")


def _offset_report(report, offset: int, step: int, metrics: dict) -> None:
    """``report`` with a slice's steps counted from the stage's start (``train.fit`` also
    records its step in ``metrics``)."""
    if "step" in metrics:
        metrics = dict(metrics, step=offset + step)
    report(offset + step, metrics)


def _fit_local_slices(
    cfg, backbone, head, opt, local_step, local_data, k_local, eval_fn, report, mesh, forward,
    workdir, record, one_slice,
):  # fmt: skip
    """The local stage in ``cfg.local_slices`` slices (``O4AConfig.local_slices``), resuming
    after the last slice whose hand-off is in ``workdir/local``; with ``one_slice``, at most
    one slice this call. (h's variables, f-dagger's params), rounded to ``cfg.handoff_dtype``
    as the hand-off stores them. With the forward term (``forward``, its model g), g travels
    in the hand-off too and each slice goes on training it."""
    total, n = cfg.local_fit.num_steps, cfg.local_slices
    per = total // n
    fit = dataclasses.replace(cfg.local_fit, num_steps=per)
    stage_dir = None if workdir is None else workdir / "local"
    done = 0 if stage_dir is None else local_handoff_steps(stage_dir, record)
    meta = None if stage_dir is None else stage_dir / f"{HANDOFF}.json"
    if not done and meta is not None and meta.is_file():
        raise StaleCheckpointError(
            f"{stage_dir}: its hand-off was trained from other inputs than this run's (another "
            "local_slices, local_slice_warmup, data or objective); delete it to retrain"
        )
    if done % per or done > total:
        raise StaleCheckpointError(
            f"{stage_dir}: a hand-off of {done} local steps, not a multiple of this config's "
            f"slices of {per} steps: it was trained with other local_slices or local_fit"
        )
    forward_params = None
    if done:
        vars_, head_params, forward_params = load_local_handoff(stage_dir, record, done)
        if forward is not None and forward_params is None:
            raise StaleCheckpointError(
                f"{stage_dir}: its hand-off holds no forward model g, which this config's "
                "local.forward_weight > 0 trains on; delete it to retrain"
            )
    for k in range(done // per, n):
        if k:  # from the last slice's hand-off, with a fresh optimizer
            params = {"backbone": vars_["params"], "head": head_params}
            if forward is not None:
                params["forward"] = forward_params
            state = train.TrainState(jnp.int32(0), params, opt.init(params), vars_["batch_stats"])
        else:
            state = train.init_local_state(backbone, head, opt, k_local, forward)
        result = train.fit(
            "local",
            state,
            local_step,
            local_data,
            jax.random.fold_in(k_local, k) if k else k_local,
            fit,
            eval_fn=eval_fn,
            checkpoint_dir=None if stage_dir is None else str(stage_dir / f"slice_{k}"),
            progress_fn=functools.partial(_offset_report, report, k * per),
            mesh=mesh,
        )
        vars_, head_params = round_to(cfg.handoff_dtype, _best_local(result))
        forward_params = round_to(cfg.handoff_dtype, _best_forward(result))
        report((k + 1) * per, {"local/slice": float(k + 1)})
        if stage_dir is not None:
            save_local_handoff(
                stage_dir, vars_, head_params, record, (k + 1) * per, cfg.handoff_dtype,
                forward_params,
            )  # fmt: skip
        if one_slice:
            break
    return vars_, head_params


def round_to(dtype: str, tree):
    """``tree`` as the stage files store it in ``dtype`` (``PARAM_DTYPES``): rounded to
    bfloat16 (kept as float32), or as is."""
    if dtype == "float32":
        return tree
    return jax.tree.map(lambda v: jnp.asarray(v, jnp.bfloat16).astype(jnp.float32), tree)


def local_inputs(
    config: O4AConfig,
    key: jax.Array,
    samples: dict[str, int],
    obs_shape,
    data: dict | None = None,
) -> str:
    """What h's and f-dagger's checkpoints are trained from: the stage's key, the train
    worlds' sample counts and image shape (the data is regenerated from the run's key), what
    else made the data (``data``: the caller's, e.g. the scenes' appearance; None records
    nothing), the local objective, h's and f-dagger's (and the forward term's g's)
    architecture, the optimiser and the restarts; not the step count or chunking, so a longer
    schedule still resumes. Checkpoints from before this check have no record and resume as
    they are."""
    heads = {"locomotion_hidden": config.heads.locomotion_hidden}
    heads["pair_features"] = config.heads.pair_features
    if config.local.forward_weight > 0:
        heads["dynamics_hidden"] = config.heads.dynamics_hidden
    restarts = {"count": config.local_restarts}
    if config.local_restarts > 1:
        restarts["steps"] = config.local_restart_steps
    extra = {"data": data} if data else {}
    if config.local_slices > 1:  # each slice's length and its fresh optimizer shape the stage
        extra["slices"] = {
            "count": config.local_slices,
            "steps": config.local_fit.num_steps // config.local_slices,
            "warmup": config.local_slice_warmup,
        }
    return inputs_fingerprint(
        jax.random.key_data(key),
        samples=samples,
        obs_shape=list(obs_shape),
        **extra,
        local=_local_record(config.local),
        backbone=dataclasses.asdict(config.backbone),
        heads=heads,
        optim=dataclasses.asdict(config.optim),
        restarts=restarts,
    )


def _local_record(local: train.LocalConfig) -> dict:
    """The local objective as h's input record holds it: every field, but those added after
    runs were recorded (``negatives_in_batch``) only when set, so those runs' hand-offs still
    resume."""
    record = dataclasses.asdict(local)
    if not record["negatives_in_batch"]:
        del record["negatives_in_batch"]
    return record


def geodesic_inputs(config: O4AConfig, graph_fingerprint: str) -> str:
    """What p+'s checkpoints are trained from: the graph (``graph_fingerprint``) and p+'s own
    objective (batch, input noise, edge and guess weights, goal cap); not its step count, so a
    longer schedule still resumes. With the guess term on, also what f is trained from and
    its size and schedule (f is a deterministic function of them, and it is trained after
    this check): p+ is then fitted to f's guesses."""
    geodesic = dataclasses.asdict(config.geodesic)
    settings = {}
    if config.geodesic.guess_weight > 0:
        settings["dynamics"] = {
            "inputs": dynamics_inputs(config, graph_fingerprint),
            "hidden": config.heads.dynamics_hidden,
            "fit": dataclasses.asdict(config.dynamics_fit),
            "batch": config.dynamics_batch_size,
            "shift_noise": config.dynamics_shift_noise,
            "edges": config.dynamics_edges,
            "on_navigated": config.dynamics_on_navigated,
            "optim": dataclasses.asdict(config.optim),
        }
    else:  # the fingerprint of runs from before the guess term existed
        del geodesic["guess_weight"]
    return inputs_fingerprint(
        graph=graph_fingerprint,
        geodesic=geodesic,
        graph_max_goals=config.graph_max_goals,
        **settings,
    )


def dynamics_inputs(config: O4AConfig, graph_fingerprint: str) -> str:
    """What f's checkpoints are trained from: the graph and, when it is on, the retrieval term
    (without it, the graph's fingerprint alone, as before the term existed, so that earlier
    checkpoints still resume)."""
    if config.dynamics_retrieval.weight == 0:
        return graph_fingerprint
    return inputs_fingerprint(
        graph=graph_fingerprint, retrieval=dataclasses.asdict(config.dynamics_retrieval)
    )


def reach_inputs(config: O4AConfig, graph_fingerprint: str) -> str:
    """What r's checkpoints are trained from: the graphs' codes and r's objective and widths;
    not its step count or chunking, so a longer schedule still resumes."""
    objective = dataclasses.asdict(config.reach)
    del objective["num_steps"], objective["chunk_size"]
    return inputs_fingerprint(
        graph=graph_fingerprint,
        reach=objective,
        hidden=config.heads.locomotion_hidden,
        pair_features=config.heads.pair_features,
    )


def has_stage_checkpoints(stage_dir: Path) -> bool:
    """Whether ``stage_dir`` holds a step's checkpoint (orbax's numbered folders), not only
    the stage's ``inputs.json``."""
    return stage_dir.is_dir() and any(p.name[0].isdigit() for p in stage_dir.iterdir())


def check_stage_inputs(stage_dir: Path, fingerprint: str) -> None:
    """Records ``fingerprint`` as what ``stage_dir``'s checkpoints are trained from, or raises
    StaleCheckpointError if they exist and were trained from something else (h trained on,
    the graph settings changed): resuming them would pair new codes with heads fitted to old
    ones. Checkpoints written before fingerprints existed are accepted as they are."""
    record = stage_dir / "inputs.json"
    has_checkpoints = has_stage_checkpoints(stage_dir)
    if record.is_file():
        before = json.loads(record.read_text()).get("fingerprint")
        if has_checkpoints and before != fingerprint:
            raise StaleCheckpointError(
                f"{stage_dir}: its checkpoints were trained from other inputs than this run's "
                "(the local stage trained further, the graph settings or this stage's own "
                "objective changed); "
                f"delete {stage_dir} (and the stages after it) to retrain, or use a new workdir"
            )
    elif has_checkpoints:
        return
    write_json_atomic(record, {"fingerprint": fingerprint})


def edge_data(graphs: Sequence[graph_lib.Graph], which: str = "all") -> train.EdgeData:
    """f's training edges of ``graphs``: ``"all"`` (every edge, f-dagger's action labels) or
    ``"chain"`` (the recorded transitions with their recorded actions)."""
    keep = [np.ones(g.num_edges, bool) if which == "all" else g.is_chain for g in graphs]
    src = np.concatenate([g.codes[g.src[k]] for g, k in zip(graphs, keep, strict=True)])
    dst = np.concatenate([g.codes[g.dst[k]] for g, k in zip(graphs, keep, strict=True)])
    act = np.concatenate(
        [
            (g.action if which == "all" else g.observed_action)[k]
            for g, k in zip(graphs, keep, strict=True)
        ]
    )
    if len(src) == 0:
        raise ValueError("the training graphs have no edge to train forward dynamics on")
    return train.EdgeData(jnp.asarray(src), jnp.asarray(act, jnp.int32), jnp.asarray(dst))


@functools.partial(jax.jit, static_argnums=0)
def _guess_batch(apply: Callable[..., Any], params: Any, x: jax.Array, a: jax.Array) -> jax.Array:
    # f's params are an argument, not a closure: one compile per f and shape, for every graph
    return jax.vmap(lambda x, a: apply({"params": params}, x, a))(x, a)


def edge_guesses(
    dynamics: Network, dynamics_params: Any, graph: graph_lib.Graph, batch: int = 8192
) -> np.ndarray:
    """(E, n) f's guess f(x_u, a) of every edge u -> v of ``graph`` (a: the edge's action), in
    batches of ``batch`` edges: what the guess term of p+ (``GeodesicConfig.guess_weight``)
    fits p+ on. A batch is padded to a power of two (at most ``batch``), so graphs of any
    size share a few compiled shapes."""
    out = []
    for i in range(0, graph.num_edges, batch):
        src, act = graph.src[i : i + batch], graph.action[i : i + batch]
        size = min(batch, 1 << (len(src) - 1).bit_length())
        pad = size - len(src)
        x = np.pad(graph.codes[src], ((0, pad), (0, 0)))
        a = np.pad(np.asarray(act, np.int32), (0, pad))
        out.append(np.asarray(_guess_batch(dynamics.apply, dynamics_params, x, a))[: len(src)])
    return np.concatenate(out) if out else np.zeros((0, graph.codes.shape[1]), np.float32)


def _geodesic_data(
    graphs: Sequence[graph_lib.Graph],
    max_goals: int,
    key,
    guesses: Sequence[np.ndarray] | None = None,
) -> train.GeodesicData:
    """Stacks worlds' distance tables toward goal vertices (all vertices, or ``max_goals`` of
    them drawn from ``key``) and their edges, padded to common sizes, for vmapped p+ training.
    Every vertex is a first argument of p+ whatever the cap: the cap only thins the goals.
    ``guesses``: per graph, :func:`edge_guesses` (for the guess term); None: none."""
    u_max = max(g.num_nodes for g in graphs)
    e_max = max(g.num_edges for g in graphs)
    if guesses is not None and [len(x) for x in guesses] != [g.num_edges for g in graphs]:
        raise ValueError("guesses must hold one guess per edge of each graph")
    per_world = []
    for i, g in enumerate(graphs):
        if g.num_nodes > max_goals:
            rng = np.random.default_rng(np.asarray(jax.random.key_data(key))[-1] + i)
            goals = np.sort(rng.choice(g.num_nodes, max_goals, replace=False))
        else:
            goals = np.arange(g.num_nodes)
        per_world.append((g, goals.astype(np.int32), graph_lib.shortest_paths_to(g, goals)))
    g_max = max(len(s) for _, s, _ in per_world)
    fields = {k: [] for k in train.GeodesicData.__dataclass_fields__}
    for i, (g, goals, d) in enumerate(per_world):
        guess = guesses[i] if guesses is not None else np.zeros((g.num_edges, 0), np.float32)
        fields["edge_guess"].append(np.pad(guess, ((0, e_max - g.num_edges), (0, 0))))
        fields["codes"].append(np.pad(g.codes, ((0, u_max - g.num_nodes), (0, 0))))
        fields["num_nodes"].append(g.num_nodes)
        fields["goals"].append(np.pad(goals, (0, g_max - len(goals))))
        fields["num_goals"].append(len(goals))
        fields["dist"].append(
            np.pad(d, ((0, g_max - len(goals)), (0, u_max - g.num_nodes)), constant_values=np.inf)
        )
        fields["edge_src"].append(np.pad(g.src, (0, e_max - g.num_edges)))
        fields["edge_dst"].append(np.pad(g.dst, (0, e_max - g.num_edges)))
        fields["num_edges"].append(g.num_edges)
    return train.GeodesicData(**{k: jnp.asarray(np.stack(v)) for k, v in fields.items()})


def fit_dynamics(
    config: O4AConfig,
    edges: train.EdgeData,
    num_actions: int,
    key: jax.Array,
    checkpoint_dir: str | Path | None = None,
    name: str = "dynamics",
    eval_fn=None,
    progress_fn: ProgressFn | None = None,
    mesh: jax.sharding.Mesh | None = None,
) -> train.FitResult:
    """Stage 2: f of ``config``'s size, batch, shift noise and retrieval term fitted to
    ``edges`` (:func:`edge_data` of some graphs) from ``key``; the fit's result (``best``:
    the lowest ``eval_fn`` loss, else the last step)."""
    dynamics = make_forward_dynamics(config.heads, config.backbone.code_dim, num_actions)
    opt = config.optim.make(config.dynamics_fit.num_steps)
    step = train.make_dynamics_step(
        dynamics,
        config.dynamics_batch_size,
        opt,
        config.dynamics_shift_noise,
        mesh,
        config.dynamics_retrieval,
    )
    return train.fit(
        name,
        train.init_params_state(dynamics, opt, key),
        step,
        edges,
        key,
        config.dynamics_fit,
        eval_fn=eval_fn,
        checkpoint_dir=str(checkpoint_dir) if checkpoint_dir else None,
        progress_fn=progress_fn,
        mesh=mesh,
    )


def reach_data(
    graphs: Sequence[graph_lib.Graph], datasets: Sequence[data_lib.Dataset]
) -> train.LocalData:
    """r's training data: every sample of each world's dataset as its graph vertex's code (h's,
    ``graphs[i]`` built from ``datasets[i]``) with its trajectory bounds, world after world."""
    for g, ds in zip(graphs, datasets, strict=True):
        if len(g.node_of_sample) != len(ds.action):
            raise ValueError(
                f"a graph of {len(g.node_of_sample)} samples for a dataset of {len(ds.action)}"
            )
    return train.make_local_data(
        np.concatenate([g.codes[g.node_of_sample] for g in graphs]),
        np.concatenate([ds.action for ds in datasets]),
        np.concatenate([np.full(len(ds.action), i) for i, ds in enumerate(datasets)]),
        np.concatenate([ds.transitions() for ds in datasets]),
    )


def fit_reach(
    config: O4AConfig,
    data: train.LocalData,
    key: jax.Array,
    checkpoint_dir: str | Path | None = None,
    progress_fn: ProgressFn | None = None,
) -> Any:
    """Stage 4 (optional): r of ``config.heads``' locomotion widths fitted to ``data``
    (:func:`reach_data`) for ``config.reach.num_steps`` from ``key``; r's params (last step)."""
    head = make_reach_head(config.heads, config.backbone.code_dim)
    opt = config.optim.make(config.reach.num_steps)
    step = train.make_reach_step(head, config.reach, opt)
    result = train.fit(
        "reach",
        train.init_params_state(head, opt, key),
        step,
        data,
        key,
        config.reach.fit,
        checkpoint_dir=str(checkpoint_dir) if checkpoint_dir else None,
        progress_fn=progress_fn,
    )
    return result.state.params


def fit_geodesic(
    config: O4AConfig,
    graphs: dict[str, graph_lib.Graph],
    key: jax.Array,
    checkpoint_dir: str | Path | None = None,
    progress_fn: ProgressFn | None = None,
    dynamics: tuple[Network, Any] | None = None,
) -> dict[str, Any]:
    """Stage 3: one p+ per graph (Eq. 4.2.3, plus ``config.geodesic``'s edge and guess terms),
    all trained at once by vmap over worlds; world name -> p+'s params. Any graph over codes
    of ``config``'s size will do: :func:`run`'s learned graphs, or another graph over the same
    codes (e.g. a simulator's oracle graph, to measure what a perfect f-dagger would give).
    ``dynamics``: f and its params, whose guesses the guess term fits p+ on (needed then)."""
    names = list(graphs)
    regressor = make_geodesic_regressor(config.heads, config.backbone.code_dim)
    guesses = None
    if config.geodesic.guess_weight > 0:
        if dynamics is None:
            raise ValueError(
                "geodesic.guess_weight > 0 fits p+ on f's guesses: pass fit_geodesic's "
                "dynamics (f and its params)"
            )
        guesses = [edge_guesses(*dynamics, graphs[w]) for w in names]
    data = _geodesic_data([graphs[w] for w in names], config.graph_max_goals, key, guesses)
    opt = config.optim.make(config.geodesic_fit.num_steps)
    step = train.make_geodesic_step(regressor, config.geodesic, opt)

    def vstep(state, data, key):
        return jax.vmap(step)(state, data, jax.random.split(key, len(names)))

    state = jax.vmap(lambda k: train.init_params_state(regressor, opt, k))(
        jax.random.split(key, len(names))
    )
    result = train.fit(
        "geodesic",
        state,
        vstep,
        data,
        key,
        config.geodesic_fit,
        checkpoint_dir=str(checkpoint_dir) if checkpoint_dir else None,
        progress_fn=progress_fn,
    )
    return {w: jax.tree.map(lambda x, i=i: x[i], result.state.params) for i, w in enumerate(names)}


def run(
    dataset: data_lib.Dataset,
    roles: dict[str, str],
    config: O4AConfig,
    key: jax.Array,
    workdir: str | Path | None = None,
    geodesic_worlds: Sequence[str] | None = None,
    progress_fn: ProgressFn | None = None,
    mesh: jax.sharding.Mesh | None = None,
    until: str = "geodesic",
    data_inputs: dict | None = None,
) -> O4AModel:
    """Trains O4A on a multi-world dataset.

    Args:
      dataset: every world's data (``data.concatenate`` of per-world datasets).
      roles: world name -> "train", "val" or "test". Only train worlds' train split trains h,
        f-dagger and f; val worlds select h; test worlds only feed their own p+.
      config: the run's settings.
      key: the run's key.
      workdir: checkpoints per stage (``local/``, ``dynamics/``, ``geodesic/``); resumes.
      geodesic_worlds: worlds that get a graph and p+ (default: the test worlds).
      progress_fn: ``(step, metrics)`` after every chunk of every stage.
      mesh: train h, f-dagger and f data-parallel on this mesh (``o4a_jax.sharding``).
      until: the last stage to run: ``"local"`` (h and f-dagger; no graphs), ``"dynamics"``
        (graphs and f too) or ``"geodesic"`` (everything: p+, then the reach head r when
        ``config.reach.num_steps`` > 0). Splits a long run into device calls that each
        resume from the checkpoints of the one before.
      data_inputs: what made ``dataset`` beyond the run's key and its sample counts (JSON
        values, e.g. the scenes' appearance settings): recorded with h's checkpoints, and a
        resume from data made otherwise is refused (:func:`local_inputs`).

    Returns:
      The trained O4AModel (stages after ``until`` left empty: ``dynamics`` None, no p+,
      ``reach`` None).
    """
    if until not in STAGES:
        raise ValueError(f"until must be one of {STAGES}, got {until!r}")
    # checked here, on the finished config, not in O4AConfig (overrides arrive one at a time)
    if config.navigation.stop_on == "reach" and config.reach.num_steps == 0:
        raise ValueError(
            "navigation.stop_on='reach' needs the reach head: set o4a.reach.num_steps > 0"
        )
    if config.local_slices > 1:
        n, total = config.local_slices, config.local_fit.num_steps
        if total % n:
            raise ValueError(f"local_fit.num_steps={total} is not a multiple of local_slices={n}")
        if config.local_restarts > 1:
            raise ValueError(
                "local_slices > 1 goes on from the last slice's networks, not from the best of "
                "several starts: it needs local_restarts 1"
            )
    names = dataset.world_names
    unknown = set(roles) - set(names)
    if unknown:
        raise ValueError(f"roles name worlds not in the dataset: {sorted(unknown)}")
    for w, r in roles.items():
        if r not in ("train", "val", "test"):
            raise ValueError(f"world {w!r}: role must be train, val or test, got {r!r}")
    by_role = {r: [w for w in names if roles.get(w) == r] for r in ("train", "val", "test")}
    if not by_role["train"]:
        raise ValueError("no train world: O4A needs at least one world to train h on")
    geodesic_worlds = list(geodesic_worlds or by_role["test"])
    workdir = Path(workdir) if workdir is not None else None
    num_actions = len(dataset.action_names)
    obs_shape = tuple(dataset.obs.shape[1:])
    cfg = config
    k_local, k_dyn, k_geo, k_val = jax.random.split(key, 4)
    timings: dict[str, float] = {}
    history: list[dict[str, float]] = []

    def report(step, metrics):
        history.append(dict(metrics, step=step))
        if progress_fn:
            progress_fn(step, metrics)

    def world_ds(w):
        return dataset.select(dataset.world == names.index(w))

    backbone, head, dynamics, _ = o4a_networks(cfg, obs_shape, num_actions)

    # --- Stage 1: h and f-dagger ----------------------------------------------------------
    t0 = time.perf_counter()
    train_mask = np.isin(dataset.world, [names.index(w) for w in by_role["train"]])
    local_ds = dataset.select(train_mask & (dataset.split == 0))
    local_data = train.make_local_data(
        local_ds.obs, local_ds.action, local_ds.world, local_ds.transitions()
    )
    sliced = cfg.local_slices > 1
    if sliced:  # every slice's fresh Adam warms up (O4AConfig.local_slice_warmup)
        per_slice = cfg.local_fit.num_steps // cfg.local_slices
        opt = dataclasses.replace(cfg.optim, warmup_steps=cfg.local_slice_warmup).make(per_slice)
    else:
        opt = cfg.optim.make(cfg.local_fit.num_steps)
    # the local forward term's model g (LocalConfig.forward_weight), f's architecture
    forward = dynamics if cfg.local.forward_weight > 0 else None
    local_step = train.make_local_step(backbone, head, cfg.local, num_actions, opt, mesh, forward)
    eval_fn = None
    if by_role["val"]:
        val_mask = np.isin(dataset.world, [names.index(w) for w in by_role["val"]])
        val_ds = dataset.select(val_mask)
        val_data = train.make_local_data(
            val_ds.obs, val_ds.action, val_ds.world, val_ds.transitions()
        )
        eval_fn = train.make_local_eval(
            backbone, head, cfg.local, num_actions, val_data, k_val, forward=forward
        )
    record = None
    if workdir is not None:  # h trained from other data or objective: fail now, by name
        samples = {w: int((local_ds.world == names.index(w)).sum()) for w in by_role["train"]}
        record = local_inputs(cfg, k_local, samples, obs_shape, data_inputs)
        check_stage_inputs(workdir / "local", record)
    handoff = None
    if workdir is not None:
        handoff = load_local_handoff(workdir / "local", record, cfg.local_fit.num_steps)
    if handoff is not None:  # the finished stage, e.g. carried from another machine
        backbone_vars, head_params, _ = handoff  # g (a sliced stage's) only trains h further
        steps = float(cfg.local_fit.num_steps)
        report(cfg.local_fit.num_steps, {"local/resumed_from": steps, "local/from_handoff": 1.0})
    elif sliced:
        backbone_vars, head_params = _fit_local_slices(
            cfg, backbone, head, opt, local_step, local_data, k_local, eval_fn, report, mesh,
            forward, workdir, record, one_slice=until == "local",
        )  # fmt: skip
        # unfinished (one slice this call) only when until == "local": the stage ends below
    else:
        backbone_vars, head_params = _fit_local(
            cfg, backbone, head, opt, local_step, local_data, k_local, eval_fn, report, mesh,
            forward, workdir,
        )  # fmt: skip
        if workdir is not None:
            save_local_handoff(
                workdir / "local", backbone_vars, head_params, record, cfg.local_fit.num_steps,
                cfg.handoff_dtype,
            )  # fmt: skip
        backbone_vars, head_params = round_to(cfg.handoff_dtype, (backbone_vars, head_params))
    del local_data
    timings["local_s"] = time.perf_counter() - t0

    pair_fn = _pair_fn(head)

    def partial_model(dynamics_params, graphs, geodesic=None, reach=None):
        return O4AModel(
            config=cfg,
            num_actions=num_actions,
            obs_shape=obs_shape,
            backbone=backbone_vars,
            locomotion=head_params,
            dynamics=dynamics_params,
            geodesic=geodesic or {},
            graphs=graphs,
            timings=timings,
            history=history,
            reach=reach,
        )

    if until == "local":
        return partial_model(None, {})

    graph_worlds = list(dict.fromkeys(by_role["train"] + by_role["val"] + geodesic_worlds))
    # What f and p+ are trained from: h, f-dagger and everything that shapes the graphs.
    graph_inputs = inputs_fingerprint(
        backbone_vars,
        head_params,
        closure_radius=cfg.closure_radius,
        closures_per_action=cfg.closures_per_action,
        dynamics_edges=cfg.dynamics_edges,
        worlds={w: int((dataset.world == names.index(w)).sum()) for w in graph_worlds},
    )

    if workdir is not None:  # before the graphs: a stale run fails in seconds, not minutes
        check_stage_inputs(workdir / "dynamics", dynamics_inputs(cfg, graph_inputs))
        check_stage_inputs(workdir / "geodesic", geodesic_inputs(cfg, graph_inputs))
        if cfg.reach.num_steps:
            check_stage_inputs(workdir / "reach", reach_inputs(cfg, graph_inputs))

    # --- Graphs ------------------------------------------------------------------------
    t0 = time.perf_counter()
    graphs = {}
    for w in graph_worlds:
        graphs[w] = world_graph(
            world_ds(w),
            backbone,
            backbone_vars,
            pair_fn,
            head_params,
            num_actions,
            cfg.encode_batch,
            cfg.closure_radius,
            cfg.closures_per_action,
        )
        report(
            0, {f"graph/{w}/nodes": graphs[w].num_nodes, f"graph/{w}/edges": graphs[w].num_edges}
        )
    timings["graph_s"] = time.perf_counter() - t0

    # --- Stage 2: forward dynamics f on the train worlds' edges ------------------------------
    t0 = time.perf_counter()
    dynamics_worlds = dynamics_training_worlds(cfg, by_role["train"], geodesic_worlds)
    dyn_eval = None
    # Trained on the navigated worlds too, f is kept at its last step: unseen val worlds' loss
    # no longer measures what navigation needs (f's accuracy in the navigated worlds' codes).
    if by_role["val"] and not cfg.dynamics_on_navigated:
        dyn_eval = train.make_dynamics_eval(
            dynamics, edge_data([graphs[w] for w in by_role["val"]], cfg.dynamics_edges), k_val
        )
    result = fit_dynamics(
        cfg,
        edge_data([graphs[w] for w in dynamics_worlds], cfg.dynamics_edges),
        num_actions,
        k_dyn,
        workdir / "dynamics" if workdir else None,
        eval_fn=dyn_eval,
        progress_fn=report,
        mesh=mesh,
    )
    dynamics_params = round_to(cfg.handoff_dtype, result.best["params"])
    timings["dynamics_s"] = time.perf_counter() - t0
    if until == "dynamics":
        return partial_model(dynamics_params, graphs)

    # --- Stage 3: one p+ per navigated world, trained together by vmap ------------------------
    t0 = time.perf_counter()
    geodesic = fit_geodesic(
        cfg,
        {w: graphs[w] for w in geodesic_worlds},
        k_geo,
        checkpoint_dir=workdir / "geodesic" if workdir else None,
        progress_fn=report,
        dynamics=(dynamics, dynamics_params),
    )
    geodesic = round_to(cfg.handoff_dtype, geodesic)
    timings["geodesic_s"] = time.perf_counter() - t0

    # --- Stage 4 (optional): the reach head r on the train worlds' codes -----------------------
    reach = None
    if cfg.reach.num_steps:
        t0 = time.perf_counter()
        train_worlds = by_role["train"]
        reach = fit_reach(
            cfg,
            reach_data([graphs[w] for w in train_worlds], [world_ds(w) for w in train_worlds]),
            jax.random.fold_in(key, 4),  # beside the four stage keys, which stay as they were
            checkpoint_dir=workdir / "reach" if workdir else None,
            progress_fn=report,
        )
        reach = round_to(cfg.handoff_dtype, reach)
        timings["reach_s"] = time.perf_counter() - t0
    if workdir is not None:
        write_json_atomic(workdir / "timings.json", timings)
    return partial_model(dynamics_params, graphs, geodesic, reach)
