"""What the learned baselines share: trajectory data, a backbone + pair-head model, its training.

GC-BC, SPTM and ViNG each train one network of O4A's capacity: the local backbone h (same
:class:`~o4a_jax.nets.BackboneConfig`) followed by a head over a pair of codes with the locomotion
head's architecture (:class:`~o4a_jax.nets.LocomotionHead`, its output width set per method). Their
training samples pairs of observations from exploration trajectories, and runs through
:func:`o4a_jax.train.fit` (resumable orbax checkpoints, non-finite-loss stop, best validation
checkpoint kept).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from o4a_jax import data as data_lib
from o4a_jax import train
from o4a_jax.nets import BackboneConfig, HeadsConfig, Network, make_backbone, make_locomotion_head

ProgressFn = Callable[[int, dict[str, float]], None]
# (params, batch_stats, data, key, train) -> (loss, (batch_stats, metrics))
LossFn = Callable[[Any, Any, Any, jax.Array, bool], tuple[jax.Array, tuple[Any, dict]]]


@struct.dataclass
class TrajectoryData:
    """Exploration trajectories on the device, for pair sampling.

    A trajectory is a maximal run of recorded transitions; its samples are contiguous.
    """

    obs: jax.Array  # (N, K, H, W, 3) uint8
    action: jax.Array  # (N,) int32, the action taken at each sample
    traj_first: jax.Array  # (N,) int32, first sample of each sample's trajectory
    traj_last: jax.Array  # (N,) int32, last sample of each sample's trajectory
    anchors: jax.Array  # (A,) int32, samples with a recorded successor
    # (N,) int32, equal exactly where two observations are pixel-identical; None where the
    # loss never compares images (GC-BC), which spares hashing every observation.
    image_id: jax.Array | None = None
    # (U, U) uint8 fewest steps seen between two images (``observed_offsets``), or None.
    image_offsets: jax.Array | None = None


def trajectory_bounds(has_next: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first, last) sample of each sample's trajectory, from (N,) bool ``has_next``."""
    has_next = np.asarray(has_next, bool)
    n = len(has_next)
    if n == 0:
        return np.zeros(0, np.int32), np.zeros(0, np.int32)
    starts = np.flatnonzero(np.concatenate([[True], ~has_next[:-1]]))
    ends = np.concatenate([starts[1:] - 1, [n - 1]])
    traj_id = np.cumsum(np.isin(np.arange(n), starts)) - 1
    return starts[traj_id].astype(np.int32), ends[traj_id].astype(np.int32)


def image_ids(obs: np.ndarray) -> np.ndarray:
    """(N,) int32 ids of (N, ...) observations, equal exactly where two are pixel-identical.

    In a grid world an observation is a function of the cell and heading, so one image recurs
    at many temporal offsets and in many trajectories; labels drawn from time alone then call a
    pair of identical images a negative (SPTM) or d_max apart (ViNG). The ids let the samplers
    see what an agent can see: the same image is the same place.
    """
    obs = np.asarray(obs)
    n = obs.shape[0]
    if n == 0:
        return np.zeros(0, np.int32)
    rows = obs.reshape(n, -1).view(np.uint8)
    # A 64-bit hash per row, then an exact check of every row against its hash group's first
    # row; a collision falls back to exact sorting (which copies the data).
    _, first, inverse = np.unique(_row_hashes(rows), return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    chunk = max(1, 2**24 // rows.shape[1])
    for lo in range(0, n, chunk):
        rep = first[inverse[lo : lo + chunk]]
        if not np.array_equal(rows[lo : lo + chunk], rows[rep]):
            keys = np.ascontiguousarray(rows).view(np.dtype((np.void, rows.shape[1])))[:, 0]
            inverse = np.unique(keys, return_inverse=True)[1].reshape(-1)
            break
    return inverse.astype(np.int32)


def _row_hashes(rows: np.ndarray, chunk_bytes: int = 2**24) -> np.ndarray:
    """(N,) uint64 hashes of (N, D) uint8 rows, computed a chunk at a time."""
    n, d = rows.shape
    width = -(-d // 8) * 8
    mult = np.random.default_rng(0).integers(1, 2**63, width // 8, dtype=np.uint64) | 1
    hashes = np.empty(n, np.uint64)
    chunk = max(1, chunk_bytes // width)
    for lo in range(0, n, chunk):
        block = np.zeros((min(chunk, n - lo), width), np.uint8)
        block[:, :d] = rows[lo : lo + chunk]
        hashes[lo : lo + chunk] = (block.view(np.uint64) * mult).sum(1, dtype=np.uint64)
    return hashes


def observed_offsets(
    image_id: np.ndarray, traj_first: np.ndarray, max_offset: int, max_images: int = 4096
) -> np.ndarray | None:
    """The fewest steps the data shows between two images: a (U, U) uint8 table.

    Entry (u, v) is the least |i - j| over samples i showing image u and j showing image v in
    one trajectory, or ``max_offset + 1`` when no such pair lies within ``max_offset`` steps. In
    a world whose images recur (a grid maze), the steps between two particular samples say
    little: a random walk comes back to a cell 50 steps later, so SPTM's "at least l x M steps
    apart" and ViNG's temporal targets label neighbouring places as far. The table is what the
    data does say about two images. None when no image recurs (it would repeat the per-sample
    rule) or there are more than ``max_images`` distinct images (the table would not fit).
    """
    image_id, traj_first = np.asarray(image_id), np.asarray(traj_first)
    n = len(image_id)
    if not 0 <= max_offset < 255:
        raise ValueError(f"max_offset must be in [0, 254], got {max_offset}")
    u = int(image_id.max()) + 1 if n else 0
    if u == n or u > max_images:
        return None
    table = np.full((u, u), max_offset + 1, np.uint8)
    for k in range(min(max_offset, n - 1) + 1):  # increasing k: the first write is the least
        i = np.arange(n - k)
        i = i[traj_first[i] == traj_first[i + k]]
        a, b = image_id[i], image_id[i + k]
        new = table[a, b] > k
        table[a[new], b[new]] = k
        table[b[new], a[new]] = k
    return table


def trajectory_data(
    ds: data_lib.Dataset, max_offset: int | None = None, with_images: bool = True
) -> TrajectoryData:
    """The device-side TrajectoryData of a dataset (all its samples); with ``max_offset``, its
    :func:`observed_offsets` table up to that many steps where its images recur. Without
    ``with_images`` no image ids either (and no table)."""
    if max_offset is not None and not with_images:
        raise ValueError("an observed_offsets table (max_offset) needs the image ids")
    has_next = ds.transitions()
    anchors = np.flatnonzero(has_next)
    if len(anchors) == 0:
        raise ValueError("the dataset has no transition (no sample with a recorded successor)")
    first, last = trajectory_bounds(has_next)
    ids = image_ids(np.asarray(ds.obs)) if with_images else None
    offsets = None if max_offset is None else observed_offsets(ids, first, max_offset)
    return TrajectoryData(
        obs=jnp.asarray(ds.obs),
        action=jnp.asarray(ds.action, jnp.int32),
        traj_first=jnp.asarray(first),
        traj_last=jnp.asarray(last),
        anchors=jnp.asarray(anchors, jnp.int32),
        image_id=None if ids is None else jnp.asarray(ids),
        image_offsets=None if offsets is None else jnp.asarray(offsets),
    )


def uniform_between(key: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """Integers uniform in [low, high] (inclusive, elementwise; high >= low)."""
    u = jax.random.uniform(key, jnp.shape(low))
    return jnp.minimum(low + jnp.floor(u * (high - low + 1)).astype(jnp.int32), high)


@dataclasses.dataclass(frozen=True)
class PairModel:
    """A backbone h and a head over pairs of codes: ``head(h(o_s), h(o_t)) -> (outputs,)``."""

    backbone: Network
    head: Network

    def encode(self, params, obs: jax.Array, batch_stats=None, train: bool = False):
        """Codes of (B, K, H, W, 3) uint8 observations; ``params`` is {"backbone", "head"}.

        With ``batch_stats`` given, they are the batch-norm statistics and ``train=True``
        returns (codes, new statistics); otherwise ``params["backbone"]`` holds both.
        """
        if batch_stats is None:
            return self.backbone.apply(params["backbone"], obs)
        variables = {"params": params["backbone"], "batch_stats": batch_stats}
        return self.backbone.apply(variables, obs, train=train)

    def pair(self, head_params, x_s: jax.Array, x_t: jax.Array) -> jax.Array:
        """(outputs,) for one pair of codes (n,)."""
        return self.head.apply({"params": head_params}, x_s, x_t)


def make_pair_model(
    backbone: BackboneConfig, heads: HeadsConfig, obs_shape: tuple[int, ...], outputs: int
) -> PairModel:
    """h (O4A's backbone) + a head with f-dagger's architecture and ``outputs`` outputs."""
    return PairModel(
        backbone=make_backbone(backbone, obs_shape),
        head=make_locomotion_head(heads, backbone.code_dim, outputs),
    )


def deployed_params(best) -> dict:
    """``fit``'s best {"params", "batch_stats"} as {"backbone": variables, "head": params}."""
    return {
        "backbone": {"params": best["params"]["backbone"], "batch_stats": best["batch_stats"]},
        "head": best["params"]["head"],
    }


def init_state(model: PairModel, optimizer: optax.GradientTransformation, key) -> train.TrainState:
    k_b, k_h = jax.random.split(key)
    variables = model.backbone.init(k_b)
    params = {"backbone": variables["params"], "head": model.head.init(k_h)["params"]}
    return train.TrainState(jnp.int32(0), params, optimizer.init(params), variables["batch_stats"])


def make_step(loss_fn: LossFn, optimizer: optax.GradientTransformation) -> train.StepFn:
    """A train step from a loss ``(params, batch_stats, data, key, train) -> (loss, aux)``."""

    def step(state: train.TrainState, data, key):
        grads, (batch_stats, metrics) = jax.grad(loss_fn, has_aux=True)(
            state.params, state.batch_stats, data, key, True
        )
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return train.TrainState(state.step + 1, params, opt_state, batch_stats), metrics

    return step


def make_eval(
    loss_fn: LossFn, data, key: jax.Array, num_batches: int = 4, select: str | None = None
):
    """``state -> {"val_loss", ...}`` on fixed validation batches (eval-mode batch norm).

    With ``select``, ``val_loss`` (what :func:`o4a_jax.train.fit` keeps the lowest of) is that
    metric of the loss function's instead, and the training loss is reported as
    ``val_objective``: a classifier's cross-entropy on unseen worlds can rise while it learns to
    tell them apart, so the lowest one may be a constant predictor.
    """
    if select == "loss":
        select = None

    @jax.jit
    def evaluate(params, batch_stats, data):
        def one(k):
            _, (_, metrics) = loss_fn(params, batch_stats, data, k, False)
            return metrics

        return jax.tree.map(jnp.mean, jax.lax.map(one, jax.random.split(key, num_batches)))

    def eval_fn(state):
        metrics = evaluate(state.params, state.batch_stats, data)
        out = {"val_" + k: v for k, v in metrics.items()}
        if select is not None:
            if select not in metrics:
                raise KeyError(f"select={select!r} is not a metric of the loss: {sorted(metrics)}")
            out["val_objective"], out["val_loss"] = out["val_loss"], out["val_" + select]
        return out

    return eval_fn


def role_datasets(
    dataset: data_lib.Dataset, roles: dict[str, str]
) -> tuple[data_lib.Dataset, data_lib.Dataset | None]:
    """(train data: the train worlds' train split, validation data: the val worlds' samples).

    The same split as O4A's local stage (``o4a_jax.pipeline.run``).
    """
    names = dataset.world_names
    unknown = set(roles) - set(names)
    if unknown:
        raise ValueError(f"roles name worlds not in the dataset: {sorted(unknown)}")
    ids = {r: [names.index(w) for w, role in roles.items() if role == r] for r in ("train", "val")}
    if not ids["train"]:
        raise ValueError("no train world: a learned baseline needs at least one to train on")
    train_ds = dataset.select(np.isin(dataset.world, ids["train"]) & (dataset.split == 0))
    val_ds = dataset.select(np.isin(dataset.world, ids["val"])) if ids["val"] else None
    return train_ds, val_ds


def fit_pair_model(
    name: str,
    model: PairModel,
    loss_fn: Callable[[PairModel], LossFn],
    dataset: data_lib.Dataset,
    roles: dict[str, str],
    fit_config: train.FitConfig,
    optim: train.OptimConfig,
    key: jax.Array,
    workdir: str | Path | None = None,
    progress_fn: ProgressFn | None = None,
    max_offset: int | None = None,
    select: str | None = None,
    with_images: bool = True,
) -> tuple[dict, list[dict[str, float]]]:
    """Trains a baseline's network with :func:`o4a_jax.train.fit`.

    Args:
      name: the stage name (metrics prefix, checkpoint folder ``workdir/name``).
      model: the network.
      loss_fn: ``loss_fn(model)`` is the method's loss over TrajectoryData.
      dataset, roles: all worlds' data and their roles (see :func:`role_datasets`).
      fit_config, optim: the schedule and the optimizer.
      key: the stage's key.
      workdir: the run's checkpoint folder (resumable); None for no checkpoints.
      progress_fn: ``(step, metrics)`` after every chunk.
      max_offset: the reach of the data's :func:`observed_offsets` table the loss reads (None:
        no table).
      select: the validation metric whose lowest value picks the kept parameters (None: the
        loss; see :func:`make_eval`).
      with_images: give the loss the data's image ids (``TrajectoryData.image_id``).

    Returns:
      ({"backbone": variables, "head": params} with the best validation loss, history).
    """
    k_init, k_fit, k_val = jax.random.split(key, 3)
    train_ds, val_ds = role_datasets(dataset, roles)
    loss = loss_fn(model)
    optimizer = optim.make(fit_config.num_steps)

    def device_data(ds):
        return trajectory_data(ds, max_offset, with_images)

    val_data = device_data(val_ds) if val_ds is not None else None
    eval_fn = make_eval(loss, val_data, k_val, select=select) if val_data is not None else None
    result = train.fit(
        name,
        init_state(model, optimizer, k_init),
        make_step(loss, optimizer),
        device_data(train_ds),
        k_fit,
        fit_config,
        eval_fn=eval_fn,
        checkpoint_dir=str(Path(workdir) / name) if workdir is not None else None,
        progress_fn=progress_fn,
    )
    return deployed_params(result.best), result.history
