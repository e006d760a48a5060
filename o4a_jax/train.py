"""Training: one resumable loop (:func:`fit`) and the jitted steps of the three O4A stages.

Every step is a pure ``step(state, data, key) -> (state, metrics)``; :func:`fit` runs chunks of
steps as one ``lax.scan`` inside ``jit`` (donating the state), derives the key of step ``s`` as
``fold_in(key, s)`` so a resumed run draws exactly the batches the uninterrupted one would, saves
orbax checkpoints, reports through ``progress_fn(step, metrics)`` and stops with
:class:`NonFiniteLossError` when a loss goes NaN or infinite.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from o4a_jax import augment as augment_lib
from o4a_jax import losses
from o4a_jax import sharding as shard_lib
from o4a_jax.checkpoint import Checkpointer
from o4a_jax.nets import Network

Metrics = dict[str, jax.Array]
StepFn = Callable[[Any, Any, jax.Array], tuple[Any, Metrics]]


class NonFiniteLossError(FloatingPointError):
    """A training loss became NaN or infinite."""


@struct.dataclass
class TrainState:
    step: jax.Array  # () int32, steps taken
    params: Any
    opt_state: Any
    batch_stats: Any  # the backbone's batch-norm statistics; {} for networks without


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Adam as in the thesis (4.3.1.2: learning rate 5e-4)."""

    learning_rate: float = 5e-4
    clip_norm: float | None = None
    warmup_steps: int = 0

    def make(self, num_steps: int) -> optax.GradientTransformation:
        lr: Any = self.learning_rate
        if self.warmup_steps:
            lr = optax.warmup_constant_schedule(0.0, self.learning_rate, self.warmup_steps)
        opt = optax.adam(lr)
        if self.clip_norm:
            opt = optax.chain(optax.clip_by_global_norm(self.clip_norm), opt)
        return opt


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Length and rhythm of a training run.

    Attributes:
      num_steps: gradient steps in all.
      chunk_size: steps per jitted ``lax.scan`` call (the rhythm of progress reports).
      eval_every: run ``eval_fn`` every this many steps (a multiple of ``chunk_size``).
      save_every: save a checkpoint every this many steps (a multiple of ``chunk_size``).
      scan: run a chunk as one ``lax.scan`` (True), as jitted steps in a Python loop (False),
        or pick by backend (None: scan everywhere but on CPU).
    """

    num_steps: int
    chunk_size: int = 100
    eval_every: int = 1000
    save_every: int = 1000
    scan: bool | None = None

    def __post_init__(self):
        if self.num_steps < 1 or self.chunk_size < 1:
            raise ValueError(f"FitConfig needs positive num_steps and chunk_size, got {self}")
        for name in ("eval_every", "save_every"):
            v = getattr(self, name)
            if v and v % self.chunk_size:
                raise ValueError(f"FitConfig.{name}={v} must be a multiple of chunk_size")


@dataclasses.dataclass
class FitResult:
    state: Any  # the final TrainState
    best: Any  # {"params", "batch_stats"} with the best validation loss (final without eval_fn)
    best_val: float
    history: list[dict[str, float]]


def _apply_gradients(state: TrainState, grads, optimizer, batch_stats=None) -> TrainState:
    """One optimizer update; ``batch_stats`` replaces the state's (None keeps them)."""
    updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    stats = state.batch_stats if batch_stats is None else batch_stats
    return TrainState(state.step + 1, params, opt_state, stats)


def _step_key(key: jax.Array, state) -> jax.Array:
    """The key of the state's current step (vmapped stages share one step count)."""
    return jax.random.fold_in(key, jnp.ravel(state.step)[0])


def _chunk_runner(step_fn: StepFn, scan: bool, mesh=None):
    """``run(state, data, key, length) -> (state, mean metrics)`` over ``length`` steps.

    With ``scan`` the chunk is one ``lax.scan`` (one dispatch; the fast path on GPU/TPU).
    Without it, each step is its own jitted call: XLA's CPU backend runs convolution gradients
    inside loops far slower than outside (measured here: 19 s against 0.58 s per backbone step).
    """
    if scan:

        def run(state, data, key, length):
            def body(state, _):
                state, metrics = step_fn(state, data, _step_key(key, state))
                return state, metrics

            state, metrics = jax.lax.scan(body, state, None, length=length)
            return state, jax.tree.map(jnp.mean, metrics)

        if mesh is None:
            return jax.jit(run, static_argnames="length", donate_argnums=0)
        rep = shard_lib.replicated(mesh)
        return jax.jit(run, static_argnames="length", donate_argnums=0, out_shardings=(rep, rep))

    out_shardings = None if mesh is None else (shard_lib.replicated(mesh),) * 2

    @functools.partial(jax.jit, donate_argnums=0, out_shardings=out_shardings)
    def one(state, data, key):
        return step_fn(state, data, _step_key(key, state))

    def run_loop(state, data, key, length):
        records = []
        for _ in range(length):
            state, metrics = one(state, data, key)
            records.append(metrics)
        return state, jax.tree.map(lambda *xs: jnp.mean(jnp.stack(xs), axis=0), *records)

    return run_loop


def _step_of(state) -> int:
    steps = np.asarray(state.step)
    return int(steps.reshape(-1)[0])


def fit(
    name: str,
    state: Any,
    step_fn: StepFn,
    data: Any,
    key: jax.Array,
    config: FitConfig,
    *,
    eval_fn: Callable[[Any], dict[str, float]] | None = None,
    checkpoint_dir: str | None = None,
    progress_fn: Callable[[int, dict[str, float]], None] | None = None,
    mesh: jax.sharding.Mesh | None = None,
) -> FitResult:
    """Runs ``step_fn`` for ``config.num_steps`` steps, resuming from a checkpoint if present.

    Args:
      name: the stage's name, used in messages and metrics.
      state: the initial state (a pytree with a ``step`` field; leading axes allowed for
        vmapped stages, whose steps advance together).
      step_fn: ``(state, data, key) -> (state, metrics)``, pure.
      data: device arrays the step samples from (passed to jit, not baked in as constants).
      key: the stage's key; step ``s`` uses ``fold_in(key, s)``.
      config: length and rhythm.
      eval_fn: ``state -> {"val_loss": ..., ...}``; the params (and batch statistics) with the
        lowest ``val_loss`` are returned as ``best``.
      checkpoint_dir: where to save and resume; no checkpoints when None.
      progress_fn: called as ``progress_fn(step, metrics)`` after every chunk.
      mesh: run data-parallel on this mesh (state and data replicated, the step shards its
        batch; build the step with the same mesh). None: the default device.

    Raises:
      NonFiniteLossError: a metric went NaN or infinite (the last checkpoint stays usable).
    """
    scan = config.scan if config.scan is not None else jax.default_backend() != "cpu"
    run = _chunk_runner(step_fn, scan, mesh)
    state = shard_lib.put_replicated(state, mesh)
    data = shard_lib.put_replicated(data, mesh)
    ckpt = Checkpointer(checkpoint_dir, config.save_every) if checkpoint_dir else None

    def snapshot(state):  # a copy: the state's own buffers are donated to the next chunk
        return jax.tree.map(jnp.copy, {"params": state.params, "batch_stats": state.batch_stats})

    best, best_val = snapshot(state), math.inf
    if ckpt is not None and ckpt.latest_step() is not None:
        target = {"state": state, "best": best, "best_val": jnp.float32(0)}
        restored = shard_lib.put_replicated(ckpt.restore(target), mesh)
        state, best, best_val = restored["state"], restored["best"], float(restored["best_val"])
        if progress_fn:
            progress_fn(_step_of(state), {f"{name}/resumed_from": float(_step_of(state))})
    history: list[dict[str, float]] = []
    while (step := _step_of(state)) < config.num_steps:
        length = min(config.chunk_size - step % config.chunk_size, config.num_steps - step)
        state, metrics = run(state, data, key, length)
        step = _step_of(state)
        record = {f"{name}/{k}": float(np.mean(v)) for k, v in metrics.items()}
        bad = [k for k, v in record.items() if not math.isfinite(v)]
        if bad:
            raise NonFiniteLossError(
                f"{name}: {', '.join(bad)} became non-finite at step {step}; "
                f"the last good checkpoint is in {checkpoint_dir or '(no checkpoint_dir)'}"
            )
        if eval_fn is not None and (
            step == config.num_steps or (config.eval_every and step % config.eval_every == 0)
        ):
            val = {f"{name}/{k}": float(v) for k, v in eval_fn(state).items()}
            record.update(val)
            if val[f"{name}/val_loss"] < best_val:
                best_val = val[f"{name}/val_loss"]
                best = snapshot(state)
        record["step"] = step
        history.append(record)
        if progress_fn:
            progress_fn(step, record)
        if ckpt is not None and (ckpt.due(step) or step == config.num_steps):
            ckpt.save(step, {"state": state, "best": best, "best_val": jnp.float32(best_val)})
    if eval_fn is None:
        best = snapshot(state)
    if ckpt is not None:
        ckpt.close()
    return FitResult(state=state, best=best, best_val=best_val, history=history)


# ---------------------------------------------------------------------------------------------
# Stage 1: the local backbone h and the locomotion head f-dagger, trained jointly.


@dataclasses.dataclass(frozen=True)
class LocalConfig:
    """The local stage's objective and batches (thesis maze values by default).

    Attributes:
      batch_size: anchors per step.
      negatives_same_world: negatives per anchor drawn from the anchor's own world.
      negatives_any_world: negatives per anchor drawn from all the data (other worlds too).
      negatives_temporal: negatives per anchor drawn from the anchor's own trajectory,
        ``temporal_offsets`` steps away (before or after): hard negatives that teach f-dagger
        where one step ends. Not in the thesis (its negatives are random); 0 disables them.
        Some are false negatives (a walk can come back), the same noise the thesis accepts.
      temporal_offsets: (min, max) steps between an anchor and its temporal negatives.
      margin_pos: m+ of Eq. 4.2.2.
      margin_neg: m- of Eq. 4.2.2.
      locomotion_weight: weight of f-dagger's cross-entropy beside the siamese loss.
      stop_on_self: also train f-dagger to answer STOP on (x, x) pairs, so loop closures
        between views of one place are recognised.
      augment: image augmentations applied on the device to every camera image of a training
        batch, independently per image (thesis Fig. 4.6); None: none. Keep ``flip`` at 0: a
        mirror swaps ROTATE_LEFT and ROTATE_RIGHT.
      negatives_in_batch: more negatives per anchor for the siamese loss, taken from the
        batch's other positives (already encoded: no image more is rendered or encoded), so
        the set N of Eq. 4.2.2 grows without its cost; f-dagger's NOT_CONNECTED pairs keep the
        drawn negatives alone. Each anchor's are the positives of the next K anchors of the
        batch (random draws, of any world); as with drawn negatives, a few lie near it.
        Must stay below ``batch_size``. 0: none (the thesis).
      forward_weight: weight of a forward term beside the siamese loss: a forward model g
        (f's architecture, ``HeadsConfig.dynamics_hidden``) trained with h to predict the
        code of each anchor's successor from the anchor's code and recorded action, the
        squared d_h error reaching h too. The siamese loss leaves where a code sits inside its
        successor's m+ ball free, so which way a code moves under an action is unshaped and
        f, fitted afterwards, cannot predict it (its error stays near 0.7 of a step); this
        term shapes h so that it can. Needs ``make_local_step``'s ``forward``. 0: none (the
        thesis). Not in the thesis: an addition of ours.
    """

    batch_size: int = 256
    negatives_same_world: int = 1
    negatives_any_world: int = 1
    negatives_temporal: int = 0
    temporal_offsets: tuple[int, int] = (2, 6)
    margin_pos: float = 1.0
    margin_neg: float = 2.0
    locomotion_weight: float = 1.0
    stop_on_self: bool = True
    augment: augment_lib.AugmentConfig | None = None
    forward_weight: float = 0.0
    negatives_in_batch: int = 0

    def __post_init__(self):
        if not 0 <= self.negatives_in_batch < self.batch_size:
            raise ValueError(
                f"LocalConfig.negatives_in_batch must be in [0, batch_size={self.batch_size}), "
                f"got {self.negatives_in_batch}"
            )
        if self.forward_weight < 0:
            raise ValueError(f"LocalConfig.forward_weight must be >= 0, got {self.forward_weight}")
        if self.augment is not None and self.augment.flip > 0:
            raise ValueError("LocalConfig.augment.flip must be 0: a mirror swaps the rotations")
        if not 0 < self.margin_pos < self.margin_neg:
            raise ValueError(
                f"LocalConfig needs 0 < margin_pos < margin_neg, got {self.margin_pos}, "
                f"{self.margin_neg}"
            )
        if self.negatives_per_anchor < 1:
            raise ValueError("LocalConfig needs at least one negative per anchor")
        lo, hi = self.temporal_offsets
        if not 2 <= lo <= hi:
            raise ValueError(f"LocalConfig.temporal_offsets must be 2 <= min <= max, got {lo, hi}")

    @property
    def negatives_per_anchor(self) -> int:
        """M, the negatives each anchor is pushed from (:func:`sample_local_batch`'s columns)."""
        return self.negatives_same_world + self.negatives_any_world + self.negatives_temporal


@struct.dataclass
class LocalData:
    """Trajectories the local stage samples from; samples are grouped by world."""

    obs: jax.Array  # (N, K, H, W, 3) uint8
    action: jax.Array  # (N,) int32
    world: jax.Array  # (N,) int32, 0..W-1, non-decreasing
    anchors: jax.Array  # (A,) int32, samples whose successor i + 1 is recorded
    world_start: jax.Array  # (W,) int32, first sample of each world
    world_count: jax.Array  # (W,) int32, samples of each world
    traj_first: jax.Array  # (N,) int32, first sample of each sample's trajectory
    traj_last: jax.Array  # (N,) int32, last sample of each sample's trajectory


def make_local_data(obs, action, world, has_next) -> LocalData:
    """Builds LocalData from numpy arrays; ``world`` is renumbered to 0..W-1 in order.

    Trajectories are the maximal runs of recorded transitions (``has_next``).
    """
    world = np.asarray(world)
    order = np.argsort(world, kind="stable")
    if not np.array_equal(order, np.arange(len(world))):
        raise ValueError("local-stage samples must be grouped by world (sorted world ids)")
    _, world, counts = np.unique(world, return_inverse=True, return_counts=True)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    anchors = np.flatnonzero(has_next)
    if len(anchors) == 0:
        raise ValueError("local-stage data has no transition (no sample with a successor)")
    has_next = np.asarray(has_next, bool)
    n = len(has_next)
    starts_traj = np.flatnonzero(np.concatenate([[True], ~has_next[:-1]])) if n else np.zeros(0)
    traj_id = np.cumsum(np.isin(np.arange(n), starts_traj)) - 1
    ends_traj = np.concatenate([starts_traj[1:] - 1, [n - 1]]) if n else np.zeros(0)
    return LocalData(
        obs=jnp.asarray(obs),
        action=jnp.asarray(action, jnp.int32),
        world=jnp.asarray(world, jnp.int32),
        anchors=jnp.asarray(anchors, jnp.int32),
        world_start=jnp.asarray(starts, jnp.int32),
        world_count=jnp.asarray(counts, jnp.int32),
        traj_first=jnp.asarray(starts_traj[traj_id], jnp.int32),
        traj_last=jnp.asarray(ends_traj[traj_id], jnp.int32),
    )


def temporal_negatives(
    data: LocalData, anchor: jax.Array, key: jax.Array, num: int, offsets: tuple[int, int]
) -> jax.Array:
    """(num,) negatives from ``anchor``'s own trajectory, ``offsets`` steps away.

    Each offset is drawn uniformly in [min, max] and its direction (before or after the anchor)
    among those that stay inside the trajectory, so a negative never crosses the trajectory's
    first or last sample. Where neither direction fits (a trajectory shorter than the offset),
    the negative is a uniform sample of the anchor's world instead.
    """
    k_off, k_dir, k_fallback = jax.random.split(key, 3)
    lo, hi = offsets
    offset = jax.random.randint(k_off, (num,), lo, hi + 1)
    first, last = data.traj_first[anchor], data.traj_last[anchor]
    after_ok = anchor + offset <= last
    before_ok = anchor - offset >= first
    go_after = jnp.where(after_ok & before_ok, jax.random.bernoulli(k_dir, 0.5, (num,)), after_ok)
    target = jnp.where(go_after, anchor + offset, anchor - offset)
    w = data.world[anchor]
    fallback = data.world_start[w] + jax.random.randint(k_fallback, (num,), 0, data.world_count[w])
    return jnp.where(after_ok | before_ok, target, fallback).astype(jnp.int32)


def sample_local_batch(data: LocalData, key: jax.Array, config: LocalConfig):
    """Indices (anchor (B,), positive (B,), negatives (B, M)) into ``data``.

    M = ``config.negatives_per_anchor``: same-world, any-world, then temporal negatives.
    """
    k_a, k_same, k_any, k_temp = jax.random.split(key, 4)
    b = config.batch_size
    anchor = data.anchors[jax.random.randint(k_a, (b,), 0, data.anchors.shape[0])]
    w = data.world[anchor]
    same = jax.random.randint(
        k_same, (b, config.negatives_same_world), 0, data.world_count[w, None]
    )
    same = same + data.world_start[w, None]
    other = jax.random.randint(k_any, (b, config.negatives_any_world), 0, data.obs.shape[0])
    negatives = [same, other]
    if config.negatives_temporal:
        temporal = jax.vmap(
            lambda a, k: temporal_negatives(
                data, a, k, config.negatives_temporal, config.temporal_offsets
            )
        )(anchor, jax.random.split(k_temp, b))
        negatives.append(temporal)
    return anchor, anchor + 1, jnp.concatenate(negatives, axis=1)


def augment_observations(
    key: jax.Array, obs: jax.Array, config: augment_lib.AugmentConfig
) -> jax.Array:
    """(B, K, H, W, 3) uint8 -> the same, each of the B * K images augmented with its own key."""
    flat = obs.reshape((-1,) + obs.shape[2:])
    keys = jax.random.split(key, flat.shape[0])
    out = jax.vmap(lambda k, im: augment_lib.augment(k, im, None, config)[0])(keys, flat)
    return out.reshape(obs.shape)


def local_loss(
    backbone: Network,
    head: Network,
    config: LocalConfig,
    num_actions: int,
    params,
    batch_stats,
    data: LocalData,
    key: jax.Array,
    train: bool,
    mesh: jax.sharding.Mesh | None = None,
    forward: Network | None = None,
):
    """The joint loss of h and f-dagger on one sampled batch; returns (loss, (stats, metrics)).

    With a ``mesh`` the batch is split over its devices (batch norm still sees the global
    batch: XLA computes its statistics across devices). ``config.augment`` acts in training
    only (``train=True``). ``forward``: the forward term's model g (its params under
    ``params["forward"]``), needed when ``config.forward_weight`` > 0.
    """
    if config.forward_weight > 0 and forward is None:
        raise ValueError("LocalConfig.forward_weight > 0 needs the forward model g (forward=)")
    augment = train and config.augment is not None
    if augment:  # without augmentations the batch key stays the key (same batches as before)
        key, k_aug = jax.random.split(key)
    anchor, pos, neg = sample_local_batch(data, key, config)
    b, m = neg.shape
    idx = jnp.concatenate([anchor, pos, neg.reshape(-1)])
    idx = shard_lib.constrain_batch(idx, mesh)
    variables = {"params": params["backbone"], "batch_stats": batch_stats}
    obs = data.obs[idx]
    if augment:
        obs = augment_observations(k_aug, obs, config.augment)
    if train:
        codes, batch_stats = backbone.apply(variables, obs, train=True)
    else:
        codes = backbone.apply(variables, obs)
    x_t, x_pos, x_neg = codes[:b], codes[b : 2 * b], codes[2 * b :].reshape(b, m, -1)
    x_set = x_neg  # the set N of Eq. 4.2.2
    if config.negatives_in_batch:  # the next K anchors' positives, anchor i's at (i + r) % B
        shifted = [jnp.roll(x_pos, -r, axis=0) for r in range(1, config.negatives_in_batch + 1)]
        x_set = jnp.concatenate([x_neg, jnp.stack(shifted, axis=1)], axis=1)
    siamese = jax.vmap(losses.siamese_loss, in_axes=(0, 0, 0, None, None))(
        x_t, x_pos, x_set, config.margin_pos, config.margin_neg
    )
    not_connected = num_actions  # the extra class after the actions
    f_dagger = jax.vmap(lambda s, t: head.apply({"params": params["head"]}, s, t))
    x_rep = jnp.broadcast_to(x_t[:, None], x_neg.shape).reshape(b * m, -1)
    pairs = [
        (x_t, x_pos, data.action[anchor]),
        (x_rep, x_neg.reshape(b * m, -1), jnp.full(b * m, not_connected)),
    ]
    if config.stop_on_self:
        pairs.append((x_t, x_t, jnp.zeros(b, jnp.int32)))
    ce, acc = [], []
    for s, t, label in pairs:
        logits = f_dagger(s, t)
        ce.append(losses.classification_loss(logits, label))
        acc.append(jnp.argmax(logits, -1) == label)
    loc = jnp.mean(jnp.stack([c.mean() for c in ce]))  # each pair type weighs the same
    loss = siamese.mean() + config.locomotion_weight * loc
    d_pos = losses.local_distance(x_t, x_pos)
    d_neg = losses.local_distance(x_t[:, None], x_neg)
    metrics = {
        "siamese": siamese.mean(),
        "locomotion_ce": loc,
        "action_acc": acc[0].mean(),
        "not_connected_acc": acc[1].mean(),
        "d_pos": d_pos.mean(),
        "d_neg": d_neg.mean(),
    }
    if config.forward_weight > 0:
        guess = jax.vmap(lambda x, a: forward.apply({"params": params["forward"]}, x, a))(
            x_t, data.action[anchor]
        )
        err = jnp.sum(jnp.square(guess - x_pos), -1)  # d_h(g(x_t, a_t), x_t+1)^2
        loss = loss + config.forward_weight * err.mean()
        metrics["forward_sq"] = err.mean()
        # g's mean error over the mean step: 1 is no better than guessing "no move"
        metrics["forward_ratio"] = jnp.mean(jnp.sqrt(err)) / jnp.maximum(d_pos.mean(), 1e-6)
    metrics["loss"] = loss
    return loss, (batch_stats, metrics)


def make_local_step(
    backbone: Network,
    head: Network,
    config: LocalConfig,
    num_actions: int,
    optimizer: optax.GradientTransformation,
    mesh: jax.sharding.Mesh | None = None,
    forward: Network | None = None,
) -> StepFn:
    """The train step of (h, f-dagger) (and g, the forward term's model, when ``forward`` is
    given: :func:`local_loss`); data-parallel over ``mesh`` when given."""
    shard_lib.check_divisible(config.batch_size, mesh, "LocalConfig.batch_size")

    def step(state: TrainState, data: LocalData, key: jax.Array):
        grad_fn = jax.grad(local_loss, argnums=4, has_aux=True)
        grads, (batch_stats, metrics) = grad_fn(
            backbone,
            head,
            config,
            num_actions,
            state.params,
            state.batch_stats,
            data,
            key,
            True,
            mesh,
            forward,
        )
        return _apply_gradients(state, grads, optimizer, batch_stats), metrics

    return step


def make_local_eval(
    backbone, head, config, num_actions, data: LocalData, key, num_batches=4, forward=None
):
    """``state -> metrics`` on fixed validation batches (eval-mode batch norm)."""

    @jax.jit
    def evaluate(params, batch_stats, data):
        def one(k):
            _, (_, m) = local_loss(
                backbone,
                head,
                config,
                num_actions,
                params,
                batch_stats,
                data,
                k,
                False,
                forward=forward,
            )
            return m

        return jax.tree.map(jnp.mean, jax.lax.map(one, jax.random.split(key, num_batches)))

    def eval_fn(state):
        m = evaluate(state.params, state.batch_stats, data)
        return {"val_loss": m["loss"], "val_action_acc": m["action_acc"]}

    return eval_fn


def init_local_state(backbone, head, optimizer, key, forward: Network | None = None) -> TrainState:
    """h's and f-dagger's (and, given ``forward``, g's) initial params and optimizer state."""
    k_b, k_h = jax.random.split(key)
    variables = backbone.init(k_b)
    params = {"backbone": variables["params"], "head": head.init(k_h)["params"]}
    if forward is not None:  # its own key: h's and f-dagger's initialisations stay as they were
        params["forward"] = forward.init(jax.random.fold_in(key, 2))["params"]
    return TrainState(jnp.int32(0), params, optimizer.init(params), variables["batch_stats"])


# ---------------------------------------------------------------------------------------------
# Stage 2: forward dynamics f on graph edges (co-training, 4.2.2.5).


@struct.dataclass
class EdgeData:
    src: jax.Array  # (E, n) codes of edge starts
    action: jax.Array  # (E,) int32, f-dagger's action label of the edge
    dst: jax.Array  # (E, n) codes of edge ends


def _dynamics_error(dynamics: Network, params, data: EdgeData, idx, shift) -> jax.Array:
    """Mean MSE of f on the edges ``idx``, both ends moved by ``shift`` (0 or (B, n))."""
    pred = _predict(dynamics, params, data, idx, shift)
    return jax.vmap(losses.dynamics_loss)(pred, data.dst[idx] + shift).mean()


def _predict(dynamics: Network, params, data: EdgeData, idx, shift) -> jax.Array:
    return jax.vmap(lambda x, a: dynamics.apply({"params": params}, x, a))(
        data.src[idx] + shift, data.action[idx]
    )


@dataclasses.dataclass(frozen=True)
class RetrievalConfig:
    """An optional term beside f's squared error (``losses.retrieval_loss``): f(x_u, a) should
    pick its edge's end x_v out of candidates by nearness: the batch's other edge ends, the
    batch's edge starts (the "no move" guess of each edge among them) and ``negatives``
    random edge ends of the whole edge set.

    Attributes:
      weight: the term's weight; 0: squared error alone (the thesis).
      temperature: of the softmax over -squared distances (codes' units squared).
      negatives: random edge ends added to the candidates each step.
    """

    weight: float = 0.0
    temperature: float = 1.0
    negatives: int = 1024

    def __post_init__(self):
        if self.weight < 0 or self.temperature <= 0 or self.negatives < 0:
            raise ValueError(
                "RetrievalConfig needs weight >= 0, temperature > 0 and negatives >= 0, got "
                f"{self.weight}, {self.temperature} and {self.negatives}"
            )


def make_dynamics_step(
    dynamics: Network,
    batch_size: int,
    optimizer: optax.GradientTransformation,
    shift_noise: float = 0.0,
    mesh: jax.sharding.Mesh | None = None,
    retrieval: RetrievalConfig = RetrievalConfig(),
) -> StepFn:
    """The step of f. ``shift_noise`` adds one Gaussian shift to both ends of each edge, which
    teaches f that a small move of x moves f(x, a) alike (a regulariser against overfitting
    the train worlds' codes; 0 is the plain MSE of the thesis). ``retrieval`` adds its term
    when its weight is above 0."""

    def loss_fn(params, data: EdgeData, key):
        # two keys without the retrieval term: the same batches as before it existed
        k_idx, k_noise, *k_neg = jax.random.split(key, 3 if retrieval.weight > 0 else 2)
        idx = jax.random.randint(k_idx, (batch_size,), 0, data.src.shape[0])
        idx = shard_lib.constrain_batch(idx, mesh)
        shift = shift_noise * jax.random.normal(k_noise, data.src[idx].shape)
        pred = _predict(dynamics, params, data, idx, shift)
        dst = data.dst[idx] + shift
        loss = jax.vmap(losses.dynamics_loss)(pred, dst).mean()
        metrics = {}
        if retrieval.weight > 0:
            metrics["mse_loss"] = loss
            pick = jax.random.randint(k_neg[0], (retrieval.negatives,), 0, data.dst.shape[0])
            neg = data.dst[pick]
            candidates = jnp.concatenate([dst, data.src[idx] + shift, neg])
            term = jax.vmap(losses.retrieval_loss, in_axes=(0, None, 0, None))(
                pred, candidates, jnp.arange(batch_size), retrieval.temperature
            ).mean()
            metrics["retrieval_loss"] = term
            loss = loss + retrieval.weight * term
        return loss, metrics

    def step(state: TrainState, data: EdgeData, key):
        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, data, key)
        return _apply_gradients(state, grads, optimizer), {"loss": loss, **metrics}

    return step


def make_dynamics_eval(dynamics: Network, data: EdgeData, key, batch_size: int = 1024):
    @jax.jit
    def evaluate(params, data):
        idx = jax.random.randint(key, (batch_size,), 0, data.src.shape[0])
        return _dynamics_error(dynamics, params, data, idx, 0.0)

    return lambda state: {"val_loss": evaluate(state.params, data)}


def init_params_state(network: Network, optimizer, key) -> TrainState:
    params = network.init(key)["params"]
    return TrainState(jnp.int32(0), params, optimizer.init(params), {})


# ---------------------------------------------------------------------------------------------
# Stage 3: a geodesic regressor p+ per world (Eq. 4.2.3), all worlds trained at once by vmap.


@struct.dataclass
class GeodesicData:
    """One world's graph distances toward sampled goal vertices, and its edges; vmapped stages
    stack worlds on a leading axis (padding marked by the counts)."""

    codes: jax.Array  # (U, n) codes of the graph's nodes, real nodes first
    num_nodes: jax.Array  # () int32, real nodes (the rest is padding)
    goals: jax.Array  # (G, ) int32 node index of each row of ``dist``
    num_goals: jax.Array  # () int32, real goals
    dist: jax.Array  # (G, U) float32 d_G(v -> goal); inf where unreachable or padded
    edge_src: jax.Array  # (E, ) int32 the graph's edges, for the edge term
    edge_dst: jax.Array  # (E, ) int32
    num_edges: jax.Array  # () int32, real edges
    # (E, n) f's guess f(x_src, action) of each edge's destination, for the guess term; (E, 0)
    # when the term is off
    edge_guess: jax.Array


@dataclasses.dataclass(frozen=True)
class GeodesicConfig:
    """p+ training.

    Attributes:
      batch_size: (vertex, goal) pairs per step for Eq. 4.2.3 (and edges for the edge term).
      input_noise: std of the Gaussian noise added to input codes (authors' code).
      edge_weight: weight of an edge term beside Eq. 4.2.3: for a graph edge u -> v and a goal
        g, the squared error of p+(x_u, x_g) - p+(x_v, x_g) against d_G(u -> g) - d_G(v -> g),
        on the graph's own codes. Algorithm 1 compares p+ between a state's next states, so
        what it needs is this local order; squared error on raw d_G (tens of units) is met by
        fits whose errors exceed one move's change. 0: Eq. 4.2.3 alone (the thesis).
      guess_weight: weight of a guess term beside Eq. 4.2.3: for a graph edge u -> v with
        action a and a goal g, the squared error of p+(f(x_u, a), x_g) against d_G(v -> g).
        Algorithm 1 feeds p+ f's guesses, not codes of real views; fitted to real codes alone,
        p+ is asked off its training inputs (f's guesses sit nearer x_u than the true next code
        does). The guesses come from the run's trained f (``pipeline.fit_geodesic``'s
        ``dynamics``). 0: none (the thesis). Not in the thesis: an addition of ours.
    """

    batch_size: int = 256
    input_noise: float = 0.1
    edge_weight: float = 0.0
    guess_weight: float = 0.0

    def __post_init__(self):
        for name in ("edge_weight", "guess_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"GeodesicConfig.{name} must be >= 0, got {getattr(self, name)}")


def make_geodesic_step(
    regressor: Network, config: GeodesicConfig, optimizer: optax.GradientTransformation
) -> StepFn:
    """The step for ONE world; ``jax.vmap`` it (and its state) over worlds."""

    def loss_fn(params, data: GeodesicData, key):
        k_g, k_v, k_n1, k_n2, k_e, k_eg = jax.random.split(key, 6)
        b = config.batch_size
        p_plus = jax.vmap(lambda x, g: regressor.apply({"params": params}, x, g))
        row = jax.random.randint(k_g, (b,), 0, data.num_goals)
        col = jax.random.randint(k_v, (b,), 0, data.num_nodes)
        target = data.dist[row, col]
        valid = jnp.isfinite(target)
        x_v = data.codes[col]
        x_g = data.codes[data.goals[row]]
        x_v = x_v + config.input_noise * jax.random.normal(k_n1, x_v.shape)
        x_g = x_g + config.input_noise * jax.random.normal(k_n2, x_g.shape)
        err = losses.geodesic_loss(p_plus(x_v, x_g), jnp.where(valid, target, 0.0))
        loss = losses.masked_mean(err, valid)
        metrics = {"point_loss": loss}
        if config.edge_weight > 0:
            e = jax.random.randint(k_e, (b,), 0, data.num_edges)
            row = jax.random.randint(k_eg, (b,), 0, data.num_goals)
            u, v = data.edge_src[e], data.edge_dst[e]
            d_u, d_v = data.dist[row, u], data.dist[row, v]
            valid = jnp.isfinite(d_u) & jnp.isfinite(d_v)
            x_g = data.codes[data.goals[row]]
            pred = p_plus(data.codes[u], x_g) - p_plus(data.codes[v], x_g)
            err = losses.geodesic_loss(pred, jnp.where(valid, d_u - d_v, 0.0))
            edge = losses.masked_mean(err, valid)
            metrics["edge_loss"] = edge
            loss = loss + config.edge_weight * edge
        if config.guess_weight > 0:
            if data.edge_guess.shape[-1] != data.codes.shape[-1]:
                raise ValueError(
                    "GeodesicConfig.guess_weight > 0 needs f's guesses of the edges "
                    "(pipeline.fit_geodesic's dynamics)"
                )
            k_ge, k_gg, k_gn = jax.random.split(jax.random.fold_in(key, 1), 3)
            e = jax.random.randint(k_ge, (b,), 0, data.num_edges)
            row = jax.random.randint(k_gg, (b,), 0, data.num_goals)
            target = data.dist[row, data.edge_dst[e]]
            valid = jnp.isfinite(target)
            x_g = data.codes[data.goals[row]]
            x_g = x_g + config.input_noise * jax.random.normal(k_gn, x_g.shape)
            err = losses.geodesic_loss(
                p_plus(data.edge_guess[e], x_g), jnp.where(valid, target, 0.0)
            )
            guess = losses.masked_mean(err, valid)
            metrics["guess_loss"] = guess
            loss = loss + config.guess_weight * guess
        return loss, metrics

    def step(state: TrainState, data: GeodesicData, key):
        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, data, key)
        return _apply_gradients(state, grads, optimizer), {"loss": loss, **metrics}

    return step


# ---------------------------------------------------------------------------------------------
# The reach head r: a stop test on codes, trained on temporal windows (an addition of ours).


@dataclasses.dataclass(frozen=True)
class ReachConfig:
    """The reach head r(x, x_goal) -> logit that the goal lies within a few steps: the stop
    test ``NavigationConfig.stop_on="reach"`` reads. Not in the thesis, whose STOP is d_h <
    thresh (Algorithm 1): with m- 2, d_h saturates within a few steps and cannot tell a goal
    1 m off from one 3 m off; r learns that distinction from the trajectories' time alone
    (self-supervised, as SPTM's reachability network does), over h's frozen codes.

    Attributes:
      num_steps: gradient steps; 0: no reach head (the thesis).
      batch_size: anchors per step.
      window: a positive lies within this many steps of its anchor in its trajectory.
      negative_offsets: (min, max) steps between an anchor and its same-trajectory negatives
        (``temporal_negatives``): the hard ones, a few metres off. Keep min above ``window``:
        the steps between are left unlabelled.
      negatives_temporal: same-trajectory negatives per anchor.
      negatives_same_world: uniform negatives per anchor from the anchor's world (some land
        near the anchor: the label noise revisits bring, as in the local stage).
      chunk_size: steps per jitted chunk (and per checkpoint).
    """

    num_steps: int = 0
    batch_size: int = 256
    window: int = 3
    negative_offsets: tuple[int, int] = (8, 32)
    negatives_temporal: int = 2
    negatives_same_world: int = 2
    chunk_size: int = 500

    def __post_init__(self):
        lo, hi = self.negative_offsets
        if self.num_steps < 0 or self.batch_size < 1 or self.window < 0 or self.chunk_size < 1:
            raise ValueError(
                "ReachConfig needs num_steps >= 0, batch_size >= 1, window >= 0 and "
                f"chunk_size >= 1, got {self}"
            )
        if not (max(2, self.window + 1) <= lo <= hi):
            raise ValueError(
                f"ReachConfig.negative_offsets must satisfy window < min <= max and min >= 2, "
                f"got {self.negative_offsets} with window {self.window}"
            )
        if self.negatives_temporal + self.negatives_same_world < 1:
            raise ValueError("ReachConfig needs at least one negative per anchor")

    @property
    def fit(self) -> FitConfig:
        """The schedule: ``num_steps`` in chunks, a checkpoint per chunk, no evaluation."""
        return FitConfig(self.num_steps, self.chunk_size, 0, self.chunk_size)


def temporal_positives(
    data: LocalData, anchor: jax.Array, key: jax.Array, window: int
) -> jax.Array:
    """(B,) samples at most ``window`` steps from each anchor (either way, 0 included) inside
    its trajectory: an offset that would leave the trajectory is clipped to its end."""
    k_off, k_dir = jax.random.split(key)
    offset = jax.random.randint(k_off, anchor.shape, 0, window + 1)
    sign = jnp.where(jax.random.bernoulli(k_dir, 0.5, anchor.shape), 1, -1)
    target = anchor + sign * offset
    return jnp.clip(target, data.traj_first[anchor], data.traj_last[anchor]).astype(jnp.int32)


def sample_reach_batch(data: LocalData, key: jax.Array, config: ReachConfig):
    """Indices (anchor (B,), positive (B,), negatives (B, M)) into ``data`` (codes in
    ``data.obs``); M = negatives_temporal + negatives_same_world, in that column order."""
    k_a, k_p, k_t, k_s = jax.random.split(key, 4)
    b = config.batch_size
    anchor = jax.random.randint(k_a, (b,), 0, data.obs.shape[0])
    positive = temporal_positives(data, anchor, k_p, config.window)
    negatives = []
    if config.negatives_temporal:
        negatives.append(
            jax.vmap(
                lambda a, k: temporal_negatives(
                    data, a, k, config.negatives_temporal, config.negative_offsets
                )
            )(anchor, jax.random.split(k_t, b))
        )
    if config.negatives_same_world:
        w = data.world[anchor]
        same = jax.random.randint(
            k_s, (b, config.negatives_same_world), 0, data.world_count[w, None]
        )
        negatives.append(same + data.world_start[w, None])
    return anchor, positive, jnp.concatenate(negatives, axis=1)


def make_reach_step(
    head: Network, config: ReachConfig, optimizer: optax.GradientTransformation
) -> StepFn:
    """The step of r on codes (``LocalData`` whose ``obs`` are h's codes, (N, n)): binary
    cross-entropy of the positives against 1 and of the negatives against 0, the two halves
    weighted alike whatever the number of negatives."""

    def loss_fn(params, data: LocalData, key):
        anchor, positive, negatives = sample_reach_batch(data, key, config)
        logit = jax.vmap(lambda s, t: head.apply({"params": params}, s, t)[0])
        x_a = data.obs[anchor]
        pos = logit(x_a, data.obs[positive])
        m = negatives.shape[1]
        neg = logit(jnp.repeat(x_a, m, 0), data.obs[negatives.reshape(-1)])
        pos_ce = optax.sigmoid_binary_cross_entropy(pos, jnp.ones_like(pos)).mean()
        neg_ce = optax.sigmoid_binary_cross_entropy(neg, jnp.zeros_like(neg)).mean()
        metrics = {"pos_acc": jnp.mean(pos > 0), "neg_acc": jnp.mean(neg < 0)}
        return pos_ce + neg_ce, metrics

    def step(state: TrainState, data: LocalData, key):
        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, data, key)
        return _apply_gradients(state, grads, optimizer), {"loss": loss, **metrics}

    return step
