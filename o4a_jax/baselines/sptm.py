"""SPTM (Savinov et al. 2018) with hard-negative mining: the thesis's baseline (4.3.2.3, Table 4.2).

- Retrieval network R: O4A's backbone h and a pair head with f-dagger's architecture and one logit,
  ``R(o_s, o_t) = sigmoid(head(h(o_s), h(o_t)))``: the probability that o_t is reachable from o_s.
  Positives lie within ``l`` steps of the anchor in its trajectory; negatives lie ``l x M`` or more
  steps away in it, or in another trajectory or world; each anchor also gets the highest-scoring
  valid negative of its batch (in-batch hard-negative mining). Where images recur (a grid maze:
  an image is a cell and heading), a pair is a negative only if the data never shows its two
  images within ``l x M`` steps (``common.observed_offsets``): a random walk's revisit is not far.
- Memory graph: every sample of the navigated world's data is a vertex; temporal edges join
  consecutive samples; a visual shortcut joins samples i and j when their (symmetrised) score
  and the median score of the ``dT_w`` aligned pairs (i + s, j + s) around them both reach
  ``s_shortcut``, and, within one trajectory, when they are more than ``dT_l`` steps apart. Edges
  are undirected and unweighted.
- Navigation: localisation among the ``k`` best-scoring vertices, preferring one near the previous
  localisation (same trajectory, within ``H_max`` steps) that scores at least ``s_local``;
  the waypoint is the furthest vertex of the shortest path, ``H_min..H_max`` hops ahead, that
  scores at least ``s_reach`` (``H_min`` if none); the controller L (a goal-conditioned
  policy, ``experiments.baseline_methods.waypoint_controller``) steers to it over the
  collision-free moves; STOP when R(current, goal) reaches the tuned threshold.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from o4a_jax import data as data_lib
from o4a_jax import losses, train
from o4a_jax.baselines import common
from o4a_jax.baselines import topological as topo
from o4a_jax.nets import BackboneConfig, HeadsConfig


@dataclasses.dataclass(frozen=True)
class SPTMGraphConfig:
    """The memory graph (Table 4.2).

    Attributes:
      shortcut_threshold: s_shortcut.
      min_shortcut_gap: dT_l: a shortcut inside one trajectory joins samples more than this
        many steps apart.
      shortcut_window: dT_w: the aligned pairs (i + s, j + s), s in [-dT_w // 2, dT_w - dT_w //
        2), whose median score must also reach s_shortcut (1: no smoothing).
      memory_stride: the memory keeps every this-many-th sample of each trajectory (1: every
        sample, the thesis's). The agent scores each memory image at every step, so its cost
        per step scales with the memory; with a stride the temporal edges join samples that
        many steps apart, and dT_l, dT_w and the waypoint window count kept samples.
    """

    shortcut_threshold: float = 0.7
    min_shortcut_gap: int = 5
    shortcut_window: int = 10
    memory_stride: int = 1

    def __post_init__(self):
        if self.min_shortcut_gap < 0 or self.shortcut_window < 1 or self.memory_stride < 1:
            raise ValueError(
                f"SPTMGraphConfig needs dT_l >= 0, dT_w >= 1 and memory_stride >= 1, got {self}"
            )


@dataclasses.dataclass(frozen=True)
class SPTMNavigationConfig:
    """Localisation and waypoints (Table 4.2).

    Attributes:
      num_neighbours: k, the best-scoring vertices localisation chooses from.
      local_threshold: s_local, the score a vertex near the previous localisation needs to be
        preferred to the best-scoring vertex.
      reach_threshold: s_reach, the score a waypoint candidate needs.
      window: (H_min, H_max), the hops along the shortest path searched for the waypoint.

    The STOP threshold on R(current, goal) is an agent parameter (``SPTMParams``), tuned on the
    validation worlds.
    """

    num_neighbours: int = 5
    local_threshold: float = 0.7
    reach_threshold: float = 0.7
    window: tuple[int, int] = (1, 20)

    def __post_init__(self):
        lo, hi = self.window
        if not 0 <= lo <= hi or self.num_neighbours < 1:
            raise ValueError(f"SPTMNavigationConfig needs 0 <= H_min <= H_max and k >= 1: {self}")


@dataclasses.dataclass(frozen=True)
class SPTMConfig:
    """SPTM's network, training, graph and navigation.

    Attributes:
      backbone, heads: the network's sizes (the run's O4A sizes: same capacity).
      batch_size: anchors per step.
      positive_window: l, positives are at most this many steps from the anchor.
      negative_factor: M, same-trajectory negatives are at least l x M steps away.
      hard_negatives: add each anchor's highest-scoring valid negative within the batch.
      fit, optim: the schedule and the optimizer.
      graph, navigation: see SPTMGraphConfig and SPTMNavigationConfig.
    """

    backbone: BackboneConfig = BackboneConfig()
    heads: HeadsConfig = HeadsConfig()
    batch_size: int = 256
    positive_window: int = 10
    negative_factor: int = 5
    hard_negatives: bool = True
    fit: train.FitConfig = train.FitConfig(100_000, 1_000, 5_000, 5_000)
    optim: train.OptimConfig = train.OptimConfig()
    graph: SPTMGraphConfig = SPTMGraphConfig()
    navigation: SPTMNavigationConfig = SPTMNavigationConfig()

    def __post_init__(self):
        if self.positive_window < 1 or self.negative_factor < 1 or self.batch_size < 1:
            raise ValueError(f"SPTMConfig needs l, M and the batch size >= 1, got {self}")

    @property
    def negative_gap(self) -> int:
        return self.positive_window * self.negative_factor


# --- training --------------------------------------------------------------------------------


def is_negative(data: common.TrajectoryData, a: jax.Array, b: jax.Array, gap: int) -> jax.Array:
    """Whether samples a and b are a negative pair: other trajectories, or >= gap steps apart,
    and never two pixel-identical observations (the same image is the same place). Where the
    data's images recur (``data.image_offsets``): the data never shows their images within
    ``gap`` steps of each other."""
    if data.image_offsets is not None:
        return data.image_offsets[data.image_id[a], data.image_id[b]] >= gap
    apart = (data.traj_first[a] != data.traj_first[b]) | (jnp.abs(a - b) >= gap)
    return apart & (data.image_id[a] != data.image_id[b])


def sample_reachability_pairs(
    data: common.TrajectoryData, key: jax.Array, batch_size: int, window: int, gap: int
):
    """Anchors and their positive, random negative and temporal negative samples.

    Returns:
      anchor, positive: (B,) int32; positives within ``window`` steps in the same trajectory.
      negatives: (B, 2) int32, a uniform sample and a same-trajectory sample >= ``gap`` away.
      valid: (B, 2) bool, whether each negative is one (the uniform draw may land near the
        anchor; a short trajectory may have no sample ``gap`` away; either may show the
        anchor's very image).
    """
    k_a, k_p, k_r, k_t = jax.random.split(key, 4)
    n = data.obs.shape[0]
    anchor = jax.random.randint(k_a, (batch_size,), 0, n)
    first, last = data.traj_first[anchor], data.traj_last[anchor]
    positive = common.uniform_between(
        k_p, jnp.maximum(first, anchor - window), jnp.minimum(last, anchor + window)
    )
    uniform = jax.random.randint(k_r, (batch_size,), 0, n)
    left = jnp.maximum(0, anchor - gap - first + 1)  # samples first .. anchor - gap
    right = jnp.maximum(0, last - anchor - gap + 1)  # samples anchor + gap .. last
    u = common.uniform_between(k_t, jnp.zeros_like(left), jnp.maximum(left + right - 1, 0))
    has_temporal = left + right > 0
    temporal = jnp.where(u < left, first + u, anchor + gap + (u - left))
    temporal = jnp.where(has_temporal, temporal, anchor)  # a valid index either way
    valid = jnp.stack(
        [is_negative(data, anchor, uniform, gap), is_negative(data, anchor, temporal, gap)], axis=1
    )
    return anchor, positive, jnp.stack([uniform, temporal], axis=1), valid


def hardest_negatives(logits: jax.Array, is_negative: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Each row's highest logit among its valid negatives (the choice carries no gradient).

    Args:
      logits: (B, M) R's logits of each anchor against M candidates.
      is_negative: (B, M) which candidates are negatives of the anchor.

    Returns:
      (B,) the hardest negative's logit, (B,) whether the row had a negative at all.
    """
    masked = jnp.where(is_negative, jax.lax.stop_gradient(logits), -jnp.inf)
    pick = jnp.argmax(masked, axis=1)
    return jnp.take_along_axis(logits, pick[:, None], 1)[:, 0], is_negative.any(1)


def make_loss(model: common.PairModel, config: SPTMConfig) -> common.LossFn:
    """Binary cross-entropy of R on positives and (random, temporal, hard) negatives."""
    gap = config.negative_gap

    def loss_fn(params, batch_stats, data: common.TrajectoryData, key, train: bool):
        b = config.batch_size
        anchor, positive, negatives, valid = sample_reachability_pairs(
            data, key, b, config.positive_window, gap
        )
        idx = jnp.concatenate([anchor, positive, negatives[:, 0], negatives[:, 1]])
        if train:
            codes, batch_stats = model.encode(params, data.obs[idx], batch_stats, train=True)
        else:
            codes = model.encode(params, data.obs[idx], batch_stats)
        x_a = codes[:b]
        logit = jax.vmap(lambda s, t: model.pair(params["head"], s, t)[0])
        pos = logit(x_a, codes[b : 2 * b])
        neg = jnp.stack([logit(x_a, codes[2 * b : 3 * b]), logit(x_a, codes[3 * b :])], 1)
        hard_share = jnp.float32(0.0)
        if config.hard_negatives:
            # Every anchor against every image of the batch; the best-scoring valid negative.
            def row(s):  # (n,) -> (4B,)
                return jax.vmap(lambda t: model.pair(params["head"], s, t)[0])(codes)

            ok = is_negative(data, anchor[:, None], idx[None, :], gap)  # (B, 4B)
            hard, hard_ok = hardest_negatives(jax.vmap(row)(x_a), ok)
            neg = jnp.concatenate([neg, hard[:, None]], 1)
            valid = jnp.concatenate([valid, hard_ok[:, None]], 1)
            hard_share = hard_ok.mean()
        pos_ce = optax.sigmoid_binary_cross_entropy(pos, jnp.ones_like(pos)).mean()
        neg_ce = losses.masked_mean(
            optax.sigmoid_binary_cross_entropy(neg, jnp.zeros_like(neg)), valid
        )
        loss = pos_ce + neg_ce
        pos_acc = jnp.mean(pos > 0)
        neg_acc = losses.masked_mean((neg < 0).astype(jnp.float32), valid)
        metrics = {
            "loss": loss,
            "balanced_error": 1.0 - 0.5 * (pos_acc + neg_acc),  # selects the kept parameters
            "negatives": valid.sum(1).mean(),  # per anchor
            "hard_negatives": hard_share,  # share of anchors with one
            "pos_acc": pos_acc,
            "neg_acc": neg_acc,
        }
        return loss, (batch_stats, metrics)

    return loss_fn


# --- the memory graph -------------------------------------------------------------------------


def _frames_by_image(node_image: np.ndarray, num_images: int) -> list[np.ndarray]:
    order = np.argsort(node_image, kind="stable")
    bounds = np.searchsorted(node_image[order], np.arange(num_images + 1))
    return [order[bounds[a] : bounds[a + 1]] for a in range(num_images)]


def shortcuts(
    scores: np.ndarray,
    node_image: np.ndarray,
    traj_first: np.ndarray,
    traj_last: np.ndarray,
    config: SPTMGraphConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """The visual shortcuts (i < j) of one world, image by image (memory O(candidates of one
    image)): the pair's own score reaches s_shortcut, dT_l allows it, and the median over the
    dT_w aligned pairs reaches s_shortcut too.

    Args:
      scores: (U, U) symmetric R between distinct images.
      node_image, traj_first, traj_last: (N,) per sample.
      config: the rule.
    """
    frames = _frames_by_image(node_image, scores.shape[0])
    src, dst = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    for a in range(scores.shape[0]):
        fa, fb = frames[a], np.flatnonzero(scores[a][node_image] >= config.shortcut_threshold)
        if len(fa) == 0 or len(fb) == 0:
            continue
        i, j = np.repeat(fa, len(fb)), np.tile(fb, len(fa))
        keep = (i < j) & ((traj_first[i] != traj_first[j]) | (j - i > config.min_shortcut_gap))
        i, j = i[keep], j[keep]
        if config.shortcut_window > 1 and len(i):
            med = window_median(
                scores, node_image, traj_first, traj_last, i, j, config.shortcut_window
            )
            i, j = i[med >= config.shortcut_threshold], j[med >= config.shortcut_threshold]
        src.append(i.astype(np.int64))
        dst.append(j.astype(np.int64))
    return np.concatenate(src), np.concatenate(dst)


def window_median(
    scores: np.ndarray,
    node_image: np.ndarray,
    traj_first: np.ndarray,
    traj_last: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    window: int,
    chunk: int = 1 << 18,
) -> np.ndarray:
    """(C,) median score of the aligned pairs (i + s, j + s), s in [-w // 2, w - w // 2), that
    stay inside both samples' trajectories (s = 0 always does)."""
    shifts = np.arange(-(window // 2), window - window // 2)
    out = np.empty(len(i), np.float32)
    n = len(node_image)
    for c0 in range(0, len(i), chunk):
        ia, ja = i[c0 : c0 + chunk, None], j[c0 : c0 + chunk, None]
        ic, jc = ia + shifts, ja + shifts
        ok = (ic >= traj_first[ia]) & (ic <= traj_last[ia])
        ok &= (jc >= traj_first[ja]) & (jc <= traj_last[ja])
        vals = scores[node_image[np.clip(ic, 0, n - 1)], node_image[np.clip(jc, 0, n - 1)]]
        out[c0 : c0 + chunk] = np.nanmedian(np.where(ok, vals, np.nan), axis=1)
    return out


def build_memory_graph(
    scores: np.ndarray,
    node_image: np.ndarray,
    traj_first: np.ndarray,
    traj_last: np.ndarray,
    config: SPTMGraphConfig,
) -> topo.TopologicalGraph:
    """SPTM's graph over every sample of one world.

    Args:
      scores: (U, U) R between the world's distinct images (symmetrised here).
      node_image: (N,) the distinct image of every sample.
      traj_first, traj_last: (N,) each sample's trajectory bounds.
      config: the shortcut rule.
    """
    n = len(node_image)
    sym = 0.5 * (scores + scores.T)
    i = np.flatnonzero(np.arange(n) < traj_last)
    temporal = (i, i + 1)
    si, sj = shortcuts(sym, node_image, traj_first, traj_last, config)
    src = np.concatenate([temporal[0], temporal[1], si, sj])
    dst = np.concatenate([temporal[1], temporal[0], sj, si])
    src, dst, weight = topo.unique_edges(src, dst, np.ones(len(src), np.float32), n)
    return topo.TopologicalGraph(
        node_sample=np.arange(n, dtype=np.int32),
        node_image=np.asarray(node_image, np.int32),
        src=src,
        dst=dst,
        weight=weight,
        num_images=int(scores.shape[0]),
    )


# --- the agent --------------------------------------------------------------------------------


@struct.dataclass
class SPTMParams:
    reach: dict  # {"backbone": variables, "head": params} of R
    steer: dict  # {"backbone", "head"} of the controller L
    graph: topo.GraphArrays
    stop_threshold: jax.Array  # ()


@struct.dataclass
class SPTMState:
    x_goal: jax.Array  # (n,) R's code of the goal image
    next_to_goal: jax.Array  # (V,) the goal vertex's row of the next-hop table
    node: jax.Array  # () int32 the latest localisation (-1 before the first step)
    waypoint: jax.Array  # () int32 the latest waypoint (for inspection)


@dataclasses.dataclass(frozen=True)
class SPTMAgent:
    reach: common.PairModel
    steer: common.PairModel
    config: SPTMNavigationConfig
    stop_action: int = 0

    def reachability(self, params: SPTMParams, x_s: jax.Array, x_t: jax.Array) -> jax.Array:
        return jax.nn.sigmoid(self.reach.pair(params.reach["head"], x_s, x_t)[0])

    def init(self, params: SPTMParams, goal_obs: jax.Array, key: jax.Array) -> SPTMState:
        del key
        g = params.graph
        x_goal = self.reach.encode(params.reach, goal_obs[None])[0]
        per_image = topo.image_scores(
            lambda x, c: self.reachability(params, c, x), g, x_goal, -jnp.inf
        )
        goal = jnp.argmax(topo.node_values(g, per_image, -jnp.inf)).astype(jnp.int32)
        return SPTMState(
            x_goal=x_goal, next_to_goal=g.next_hop[goal], node=jnp.int32(-1), waypoint=goal
        )

    def localise(self, graph: topo.GraphArrays, scores: jax.Array, previous: jax.Array):
        """The vertex among the k best-scoring ones, a local one first (see the module)."""
        cfg = self.config
        top_s, top_i = jax.lax.top_k(scores, cfg.num_neighbours)
        near = (graph.node_traj[top_i] == graph.node_traj[previous]) & (
            jnp.abs(graph.node_sample[top_i] - graph.node_sample[previous]) <= cfg.window[1]
        )
        local = near & (top_s >= cfg.local_threshold) & (previous >= 0)
        best_local = top_i[jnp.argmax(jnp.where(local, top_s, -jnp.inf))]
        return jnp.where(local.any(), best_local, top_i[0]).astype(jnp.int32)

    def waypoint(self, scores: jax.Array, next_to_goal: jax.Array, node: jax.Array) -> jax.Array:
        """The furthest path vertex H_min..H_max hops ahead scoring >= s_reach (else H_min)."""
        lo, hi = self.config.window
        path = topo.path_ahead(next_to_goal, node, hi)
        hops = jnp.arange(hi + 1)
        ok = (hops >= lo) & (scores[path] >= self.config.reach_threshold)
        pick = jnp.where(ok.any(), jnp.max(jnp.where(ok, hops, -1)), lo)
        return path[pick]

    def plan(self, params: SPTMParams, state: SPTMState, x: jax.Array):
        """The planning query of one step: (vertex, waypoint) for R's code ``x`` (n,)."""
        g = params.graph
        per_image = topo.image_scores(lambda x, c: self.reachability(params, x, c), g, x, -jnp.inf)
        scores = topo.node_values(g, per_image, -jnp.inf)
        node = self.localise(g, scores, state.node)
        return node, self.waypoint(scores, state.next_to_goal, node)

    def act(self, params: SPTMParams, state: SPTMState, obs: jax.Array, free_actions: jax.Array):
        g = params.graph
        x = self.reach.encode(params.reach, obs[None])[0]
        node, waypoint = self.plan(params, state, x)
        move = topo.steer_towards(
            self.steer, params.steer, g, obs, waypoint, free_actions, self.stop_action
        )
        at_goal = self.reachability(params, x, state.x_goal) >= params.stop_threshold
        action = jnp.where(at_goal, jnp.int32(self.stop_action), move)
        return action, state.replace(node=node, waypoint=waypoint)


# --- a trained SPTM -----------------------------------------------------------------------------


@dataclasses.dataclass
class SPTMModel:
    """A trained retrieval network and SPTM's settings."""

    config: SPTMConfig
    model: common.PairModel
    params: dict  # {"backbone": variables, "head": params}
    history: list[dict[str, float]]

    def score_fn(self):
        return _probability_fn(self.model.head)

    def world_graph(
        self,
        ds: data_lib.Dataset,
        steer: common.PairModel,
        steer_params: dict,
        encode_batch: int = 1024,
    ) -> topo.WorldGraph:
        """The memory graph of one world's data (every ``graph.memory_stride``-th sample of each
        trajectory) and its next-hop table."""
        ds = data_lib.every_nth_step(ds, self.config.graph.memory_stride)
        w = topo.encode_world(ds, self.model, self.params, steer, steer_params, encode_batch)
        scores = topo.pair_scores(self.score_fn(), self.params["head"], w.codes, w.codes)
        graph = build_memory_graph(
            scores, w.node_image, w.traj_first, w.traj_last, self.config.graph
        )
        return w.with_graph(graph)

    def agent_params(
        self, world: topo.WorldGraph, steer_params: dict, stop_threshold: float, **padding
    ) -> SPTMParams:
        return SPTMParams(
            reach=self.params,
            steer=steer_params,
            graph=world.arrays(**padding),
            stop_threshold=jnp.float32(stop_threshold),
        )

    def agent(self, steer: common.PairModel, stop_action: int = 0) -> SPTMAgent:
        return SPTMAgent(self.model, steer, self.config.navigation, stop_action)


@functools.lru_cache(maxsize=16)
def _probability_fn(head):
    """R as ``(head_params, x_s, x_t) -> probability``: one function per head, so the blockwise
    scorer compiles once per run."""

    def probability(params, x_s, x_t):
        return jax.nn.sigmoid(head.apply({"params": params}, x_s, x_t)[0])

    return probability


def train_sptm(
    dataset: data_lib.Dataset,
    roles: dict[str, str],
    config: SPTMConfig,
    key: jax.Array,
    workdir: str | Path | None = None,
    progress_fn: common.ProgressFn | None = None,
) -> SPTMModel:
    """Trains R on the train worlds (validation loss on the val worlds picks the checkpoint).

    Checkpoints go to ``workdir/sptm`` and a rerun resumes from them.
    """
    model = common.make_pair_model(config.backbone, config.heads, tuple(dataset.obs.shape[1:]), 1)
    params, history = common.fit_pair_model(
        "sptm",
        model,
        lambda m: make_loss(m, config),
        dataset,
        roles,
        config.fit,
        config.optim,
        key,
        workdir,
        progress_fn,
        max_offset=config.negative_gap,
        # On unseen worlds the cross-entropy was lowest for a near-constant R (seed 0 of the
        # quick mazes: val loss 1.29 at step 500, R = 0.64 on every pair; rising to 1.38 by
        # step 3,000 while balanced accuracy rose from 0.61 to 0.66).
        select="balanced_error",
    )
    return SPTMModel(config, model, params, history)
