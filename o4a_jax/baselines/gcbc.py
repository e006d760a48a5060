"""Goal-conditioned behavioural cloning with hindsight relabelling (GC-BC + HER, thesis 4.3.2.3).

The network is O4A's local backbone h and a goal-conditioned action head with the locomotion head's
architecture minus the NOT_CONNECTED class (thesis A.1): ``pi(h(o), h(o_goal)) -> logits over the
actions``. It is trained by cross-entropy on the exploration data of the train worlds, each
anchor's goal relabelled to a future sample of its own trajectory (HER's "future" strategy), the
label being the action recorded at the anchor. It never learns STOP: evaluate it with
``oracle_stop=True``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
from flax import struct

from o4a_jax import data as data_lib
from o4a_jax import losses, train
from o4a_jax.baselines import common
from o4a_jax.nets import BackboneConfig, HeadsConfig


@dataclasses.dataclass(frozen=True)
class GCBCConfig:
    """GC-BC's network and training.

    Attributes:
      backbone, heads: the network's sizes (the run's O4A sizes: same capacity).
      batch_size: anchors per step.
      max_goal_offset: relabelled goals are uniform over the next 1..max_goal_offset samples
        of the anchor's trajectory (None: up to the trajectory's end).
      fit: the schedule.
      optim: the optimizer.
    """

    backbone: BackboneConfig = BackboneConfig()
    heads: HeadsConfig = HeadsConfig()
    batch_size: int = 256
    max_goal_offset: int | None = None
    fit: train.FitConfig = train.FitConfig(100_000, 1_000, 5_000, 5_000)
    optim: train.OptimConfig = train.OptimConfig()

    def __post_init__(self):
        if self.batch_size < 1:
            raise ValueError(f"GCBCConfig.batch_size must be positive, got {self.batch_size}")
        if self.max_goal_offset is not None and self.max_goal_offset < 1:
            raise ValueError(f"GCBCConfig.max_goal_offset must be >= 1, got {self.max_goal_offset}")


def sample_hindsight_goals(
    data: common.TrajectoryData, key: jax.Array, batch_size: int, max_goal_offset: int | None
) -> tuple[jax.Array, jax.Array]:
    """(anchor (B,), goal (B,)) sample indices: every goal is a later sample of its anchor's
    trajectory, at most ``max_goal_offset`` steps ahead."""
    k_anchor, k_goal = jax.random.split(key)
    anchor = data.anchors[jax.random.randint(k_anchor, (batch_size,), 0, data.anchors.shape[0])]
    last = data.traj_last[anchor]
    if max_goal_offset is not None:
        last = jnp.minimum(last, anchor + max_goal_offset)
    return anchor, common.uniform_between(k_goal, anchor + 1, last)


def make_loss(model: common.PairModel, config: GCBCConfig) -> common.LossFn:
    """Cross-entropy of pi(h(o_t), h(o_goal)) against the action taken at o_t."""

    def loss_fn(params, batch_stats, data: common.TrajectoryData, key, train: bool):
        anchor, goal = sample_hindsight_goals(data, key, config.batch_size, config.max_goal_offset)
        obs = data.obs[jnp.concatenate([anchor, goal])]
        if train:
            codes, batch_stats = model.encode(params, obs, batch_stats, train=True)
        else:
            codes = model.encode(params, obs, batch_stats)
        b = config.batch_size
        logits = jax.vmap(model.pair, in_axes=(None, 0, 0))(params["head"], codes[:b], codes[b:])
        label = data.action[anchor]
        ce = losses.classification_loss(logits, label).mean()
        acc = jnp.mean(jnp.argmax(logits, -1) == label)
        return ce, (batch_stats, {"loss": ce, "action_acc": acc})

    return loss_fn


@struct.dataclass
class GCBCState:
    x_goal: jax.Array  # (n,) code of the goal image
    key: jax.Array  # split every step (for sampled actions)


@dataclasses.dataclass(frozen=True)
class GCBCAgent:
    """Acts by the goal-conditioned policy over the collision-free moves; never STOPs itself.

    Attributes:
      model: h and the action head; the agent's params are {"backbone", "head"}.
      num_actions: the world's actions (the head's outputs).
      greedy: take the most likely free move (True) or sample it from the policy (False).
      stop_action: the index of STOP, excluded from the choice.
    """

    model: common.PairModel
    num_actions: int
    greedy: bool = False
    stop_action: int = 0

    def init(self, params, goal_obs: jax.Array, key: jax.Array) -> GCBCState:
        return GCBCState(x_goal=self.model.encode(params, goal_obs[None])[0], key=key)

    def act(self, params, state: GCBCState, obs: jax.Array, free_actions: jax.Array):
        k_action, k_next = jax.random.split(state.key)
        x = self.model.encode(params, obs[None])[0]
        logits = self.model.pair(params["head"], x, state.x_goal)
        moves = free_actions & (jnp.arange(self.num_actions) != self.stop_action)
        masked = jnp.where(moves, logits, -jnp.inf)
        if self.greedy:
            choice = jnp.argmax(masked)
        else:
            choice = jax.random.categorical(k_action, masked)
        action = jnp.where(moves.any(), choice, self.stop_action).astype(jnp.int32)
        return action, state.replace(key=k_next)


@dataclasses.dataclass
class GCBCModel:
    """A trained GC-BC policy."""

    config: GCBCConfig
    model: common.PairModel
    params: dict  # {"backbone": variables, "head": params}
    num_actions: int
    history: list[dict[str, float]]

    def agent(self, greedy: bool = False, stop_action: int = 0) -> GCBCAgent:
        return GCBCAgent(self.model, self.num_actions, greedy, stop_action)


def train_gcbc(
    dataset: data_lib.Dataset,
    roles: dict[str, str],
    config: GCBCConfig,
    key: jax.Array,
    workdir: str | Path | None = None,
    progress_fn: common.ProgressFn | None = None,
    name: str = "gcbc",
) -> GCBCModel:
    """Trains GC-BC on the train worlds (validation loss on the val worlds picks the checkpoint).

    Checkpoints go to ``workdir/<name>`` and a rerun resumes from them; ``name`` also prefixes
    the logged metrics (another name trains another policy beside GC-BC, e.g. SPTM's and ViNG's
    waypoint policy).
    """
    num_actions = len(dataset.action_names)
    model = common.make_pair_model(
        config.backbone, config.heads, tuple(dataset.obs.shape[1:]), num_actions
    )
    params, history = common.fit_pair_model(
        name,
        model,
        lambda m: make_loss(m, config),
        dataset,
        roles,
        config.fit,
        config.optim,
        key,
        workdir,
        progress_fn,
        with_images=False,  # relabelled goals are samples, never compared by image
    )
    return GCBCModel(config, model, params, num_actions, history)
