"""ViNG (Shah et al. 2021) as the thesis's baseline (4.3.2.3, Table 4.2).

- Temporal-distance regressor T: O4A's backbone h and a pair head with f-dagger's architecture and
  one output, regressing the number of steps from o_s to o_t, clipped at ``d_max``. Pairs come from
  one trajectory (o_t up to ``max_offset`` steps after o_s) or, for a share of the batch, from
  anywhere in the data (another trajectory: target d_max, ViNG's negative mining). Where images
  recur (a grid maze), the target is the fewest steps the data shows between the two images
  (``common.observed_offsets``), so T(o, o) = 0 however often o was seen.
- Graph: the samples of the navigated world, sparsified in data order: a sample within
  ``delta_sparsify`` predicted steps of an already kept vertex, both ways, is merged into the
  nearest such vertex. Kept vertices are joined by directed edges where T predicts at most
  ``edge_threshold`` steps, and where consecutive samples were merged into different vertices;
  every edge is weighted by T's prediction.
- Navigation: localisation at the vertex T predicts nearest; the waypoint is the next vertex of
  the shortest path to the goal's vertex; the controller L (a goal-conditioned policy,
  ``experiments.baseline_methods.waypoint_controller``) steers to it over the collision-free
  moves; STOP when T(current, goal) falls to the tuned threshold.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from o4a_jax import data as data_lib
from o4a_jax import train
from o4a_jax.baselines import common
from o4a_jax.baselines import topological as topo
from o4a_jax.nets import BackboneConfig, HeadsConfig


@dataclasses.dataclass(frozen=True)
class ViNGGraphConfig:
    """The graph (Table 4.2's delta_sparsify; the edge threshold is not in the table).

    Attributes:
      sparsify_threshold: delta_sparsify, in predicted steps.
      edge_threshold: join kept vertices whose predicted distance is at most this.
    """

    sparsify_threshold: float = 5.0
    edge_threshold: float = 10.0


@dataclasses.dataclass(frozen=True)
class ViNGConfig:
    """ViNG's network, training and graph (the STOP threshold on T(current, goal) is an agent
    parameter, ``ViNGParams``, tuned on the validation worlds).

    Attributes:
      backbone, heads: the network's sizes (the run's O4A sizes: same capacity).
      batch_size: pairs per step.
      max_distance: d_max, the regression target's clip (steps).
      max_offset: same-trajectory pairs are 0..max_offset steps apart.
      negative_fraction: share of each batch paired with a uniform sample of the data.
      fit, optim: the schedule and the optimizer.
      graph: see ViNGGraphConfig.
    """

    backbone: BackboneConfig = BackboneConfig()
    heads: HeadsConfig = HeadsConfig()
    batch_size: int = 256
    max_distance: float = 20.0
    max_offset: int = 40
    negative_fraction: float = 0.25
    fit: train.FitConfig = train.FitConfig(100_000, 1_000, 5_000, 5_000)
    optim: train.OptimConfig = train.OptimConfig()
    graph: ViNGGraphConfig = ViNGGraphConfig()

    def __post_init__(self):
        if self.max_distance <= 0 or self.max_offset < 1 or self.batch_size < 1:
            raise ValueError(f"ViNGConfig needs d_max > 0, max_offset >= 1, batch >= 1: {self}")
        if not 0.0 <= self.negative_fraction <= 1.0:
            raise ValueError(f"negative_fraction must be in [0, 1], got {self.negative_fraction}")


def sample_distance_pairs(
    data: common.TrajectoryData,
    key: jax.Array,
    batch_size: int,
    max_offset: int,
    num_negatives: int,
    max_distance: float,
):
    """(source (B,), target (B,), steps (B,) float32) with steps the clipped temporal distance.

    The first ``B - num_negatives`` targets lie 0..max_offset steps after their source in its
    trajectory; the rest are uniform over the data (d_max when in another trajectory). A target
    pixel-identical to its source is 0 steps away; where the data's images recur
    (``data.image_offsets``), a target is the fewest steps the data shows between the two
    images (d_max beyond d_max).
    """
    k_s, k_o, k_u = jax.random.split(key, 3)
    n = data.obs.shape[0]
    source = jax.random.randint(k_s, (batch_size,), 0, n)
    last = jnp.minimum(data.traj_last[source], source + max_offset)
    ahead = common.uniform_between(k_o, source, last)
    uniform = jax.random.randint(k_u, (batch_size,), 0, n)
    target = jnp.where(jnp.arange(batch_size) >= batch_size - num_negatives, uniform, ahead)
    if data.image_offsets is not None:  # images recur: the fewest steps seen between them
        steps = data.image_offsets[data.image_id[source], data.image_id[target]]
        return source, target, jnp.minimum(steps.astype(jnp.float32), max_distance)
    same = data.traj_first[target] == data.traj_first[source]
    steps = jnp.where(same, jnp.abs(target - source).astype(jnp.float32), max_distance)
    # Two pixel-identical observations are the same place: distance 0, whenever they were seen.
    steps = jnp.where(data.image_id[target] == data.image_id[source], 0.0, steps)
    return source, target, jnp.minimum(steps, max_distance)


def make_loss(model: common.PairModel, config: ViNGConfig) -> common.LossFn:
    """Squared error of T / d_max against the clipped distance / d_max."""
    num_negatives = int(round(config.batch_size * config.negative_fraction))
    d_max = config.max_distance

    def loss_fn(params, batch_stats, data: common.TrajectoryData, key, train: bool):
        b = config.batch_size
        source, target, steps = sample_distance_pairs(
            data, key, b, config.max_offset, num_negatives, d_max
        )
        obs = data.obs[jnp.concatenate([source, target])]
        if train:
            codes, batch_stats = model.encode(params, obs, batch_stats, train=True)
        else:
            codes = model.encode(params, obs, batch_stats)
        out = jax.vmap(lambda s, t: model.pair(params["head"], s, t)[0])(codes[:b], codes[b:])
        loss = jnp.mean(jnp.square(out - steps / d_max))
        error = jnp.mean(jnp.abs(jnp.clip(out * d_max, 0.0, d_max) - steps))
        return loss, (batch_stats, {"loss": loss, "abs_error_steps": error})

    return loss_fn


@functools.lru_cache(maxsize=16)
def _distance_fn(head, max_distance: float):
    """T as ``(head_params, x_s, x_t) -> steps in [0, d_max]``, one function per head."""

    def distance(params, x_s, x_t):
        return jnp.clip(head.apply({"params": params}, x_s, x_t)[0] * max_distance, 0, max_distance)

    return distance


# --- the graph --------------------------------------------------------------------------------


def sparsify(distance: np.ndarray, node_image: np.ndarray, threshold: float):
    """Greedy sparsification in data order.

    Args:
      distance: (U, U) T between the world's distinct images.
      node_image: (N,) the distinct image of every sample.
      threshold: delta_sparsify.

    Returns:
      kept: (V,) int32 the samples kept as vertices.
      vertex_of: (N,) int32 the vertex every sample is (merged into).
    """
    kept: list[int] = []
    kept_image: list[int] = []
    vertex_of = np.empty(len(node_image), np.int32)
    for f, a in enumerate(node_image):
        if kept:
            imgs = np.asarray(kept_image)
            to_f, from_f = distance[imgs, a], distance[a, imgs]
            near = (to_f < threshold) & (from_f < threshold)
            if near.any():
                vertex_of[f] = int(np.argmin(np.where(near, to_f + from_f, np.inf)))
                continue
        vertex_of[f] = len(kept)
        kept.append(f)
        kept_image.append(int(a))
    return np.asarray(kept, np.int32), vertex_of


def build_graph(
    distance: np.ndarray,
    node_image: np.ndarray,
    traj_last: np.ndarray,
    config: ViNGGraphConfig,
) -> topo.TopologicalGraph:
    """ViNG's graph over one world's samples (see the module docstring).

    Args:
      distance: (U, U) T between the world's distinct images (steps).
      node_image: (N,) the distinct image of every sample.
      traj_last: (N,) the last sample of each sample's trajectory.
      config: sparsification and edges.
    """
    kept, vertex_of = sparsify(distance, node_image, config.sparsify_threshold)
    v = len(kept)
    images = node_image[kept]
    d = distance[np.ix_(images, images)]
    src, dst = np.nonzero(d <= config.edge_threshold)
    i = np.flatnonzero(np.arange(len(node_image)) < traj_last)
    t_src, t_dst = vertex_of[i], vertex_of[i + 1]
    src = np.concatenate([src, t_src])
    dst = np.concatenate([dst, t_dst])
    src, dst, weight = topo.unique_edges(src, dst, d[src, dst], v)
    return topo.TopologicalGraph(
        node_sample=kept,
        node_image=images.astype(np.int32),
        src=src,
        dst=dst,
        weight=weight,
        num_images=int(distance.shape[0]),
    )


# --- the agent --------------------------------------------------------------------------------


@struct.dataclass
class ViNGParams:
    distance: dict  # {"backbone": variables, "head": params} of T
    steer: dict  # {"backbone", "head"} of the controller L
    graph: topo.GraphArrays
    stop_threshold: jax.Array  # () steps


@struct.dataclass
class ViNGState:
    x_goal: jax.Array  # (n,) T's code of the goal image
    goal: jax.Array  # () int32 the goal's vertex
    next_to_goal: jax.Array  # (V,) the goal vertex's row of the next-hop table
    node: jax.Array  # () int32 the latest localisation
    waypoint: jax.Array  # () int32 the latest waypoint


@dataclasses.dataclass(frozen=True)
class ViNGAgent:
    temporal: common.PairModel
    steer: common.PairModel
    max_distance: float
    stop_action: int = 0

    def distance(self, params: ViNGParams, x_s: jax.Array, x_t: jax.Array) -> jax.Array:
        return _distance_fn(self.temporal.head, self.max_distance)(
            params.distance["head"], x_s, x_t
        )

    def init(self, params: ViNGParams, goal_obs: jax.Array, key: jax.Array) -> ViNGState:
        del key
        g = params.graph
        x_goal = self.temporal.encode(params.distance, goal_obs[None])[0]
        per_image = topo.image_scores(lambda x, c: self.distance(params, c, x), g, x_goal, jnp.inf)
        goal = jnp.argmin(topo.node_values(g, per_image, jnp.inf)).astype(jnp.int32)
        return ViNGState(
            x_goal=x_goal, goal=goal, next_to_goal=g.next_hop[goal], node=goal, waypoint=goal
        )

    def plan(self, params: ViNGParams, state: ViNGState, x: jax.Array):
        """The planning query of one step: (vertex, waypoint) for T's code ``x`` (n,)."""
        g = params.graph
        per_image = topo.image_scores(lambda x, c: self.distance(params, x, c), g, x, jnp.inf)
        node = jnp.argmin(topo.node_values(g, per_image, jnp.inf)).astype(jnp.int32)
        return node, state.next_to_goal[node].astype(jnp.int32)

    def act(self, params: ViNGParams, state: ViNGState, obs: jax.Array, free_actions: jax.Array):
        g = params.graph
        x = self.temporal.encode(params.distance, obs[None])[0]
        node, waypoint = self.plan(params, state, x)
        move = topo.steer_towards(
            self.steer, params.steer, g, obs, waypoint, free_actions, self.stop_action
        )
        at_goal = self.distance(params, x, state.x_goal) <= params.stop_threshold
        action = jnp.where(at_goal, jnp.int32(self.stop_action), move)
        return action, state.replace(node=node, waypoint=waypoint)


# --- a trained ViNG -----------------------------------------------------------------------------


@dataclasses.dataclass
class ViNGModel:
    """A trained temporal-distance regressor and ViNG's settings."""

    config: ViNGConfig
    model: common.PairModel
    params: dict  # {"backbone": variables, "head": params}
    history: list[dict[str, float]]

    def score_fn(self):
        return _distance_fn(self.model.head, self.config.max_distance)

    def world_graph(
        self,
        ds: data_lib.Dataset,
        steer: common.PairModel,
        steer_params: dict,
        encode_batch: int = 1024,
    ) -> topo.WorldGraph:
        """The sparsified graph of one world's data and its next-hop table."""
        w = topo.encode_world(ds, self.model, self.params, steer, steer_params, encode_batch)
        distance = topo.pair_scores(self.score_fn(), self.params["head"], w.codes, w.codes)
        return w.with_graph(build_graph(distance, w.node_image, w.traj_last, self.config.graph))

    def agent_params(
        self, world: topo.WorldGraph, steer_params: dict, stop_threshold: float, **padding
    ) -> ViNGParams:
        return ViNGParams(
            distance=self.params,
            steer=steer_params,
            graph=world.arrays(**padding),
            stop_threshold=jnp.float32(stop_threshold),
        )

    def agent(self, steer: common.PairModel, stop_action: int = 0) -> ViNGAgent:
        return ViNGAgent(self.model, steer, self.config.max_distance, stop_action)


def train_ving(
    dataset: data_lib.Dataset,
    roles: dict[str, str],
    config: ViNGConfig,
    key: jax.Array,
    workdir: str | Path | None = None,
    progress_fn: common.ProgressFn | None = None,
) -> ViNGModel:
    """Trains T on the train worlds (validation loss on the val worlds picks the checkpoint).

    Checkpoints go to ``workdir/ving`` and a rerun resumes from them.
    """
    model = common.make_pair_model(config.backbone, config.heads, tuple(dataset.obs.shape[1:]), 1)
    params, history = common.fit_pair_model(
        "ving",
        model,
        lambda m: make_loss(m, config),
        dataset,
        roles,
        config.fit,
        config.optim,
        key,
        workdir,
        progress_fn,
        max_offset=int(math.ceil(config.max_distance)),
    )
    return ViNGModel(config, model, params, history)
