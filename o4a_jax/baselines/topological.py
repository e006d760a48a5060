"""Topological graphs over exploration data and their planning tables (SPTM and ViNG).

Vertices are samples of one world's exploration data (every frame for SPTM, the frames kept by
sparsification for ViNG). Many samples can show the same image (in the maze an observation is a
function of the cell), so networks are evaluated once per distinct image and their outputs are
gathered per vertex: an exact saving, since a network gives identical images identical outputs.

Planning is precomputed on the host: scipy's Dijkstra from every goal on the reversed graph gives
the all-pairs next-hop table ``next_hop[g, u]`` (the vertex after ``u`` on a shortest path to
``g``), which the jitted agents read as an array; :class:`GraphArrays` pads everything to common
sizes so one compiled evaluator serves every world of a shape.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from o4a_jax import graph as graph_lib
from o4a_jax import pipeline
from o4a_jax.baselines.common import PairModel, trajectory_bounds
from o4a_jax.graph import MIN_WEIGHT

# A network over one pair of codes: (params, x_s (n,), x_t (n,)) -> () score.
ScoreFn = Callable[[object, jax.Array, jax.Array], jax.Array]
BUCKET = 256  # vertex counts are padded to multiples of this
IMAGE_BUCKET = 32  # image counts to multiples of this (every image is scored at every step)


@dataclasses.dataclass(frozen=True)
class TopologicalGraph:
    """A directed graph whose vertices are samples of one world's data.

    Attributes:
      node_sample: (V,) int32 the sample each vertex is.
      node_image: (V,) int32 the distinct image each vertex shows (index into the world's
        distinct images, ``num_images`` of them).
      src, dst: (E,) int32 edge ends (no self-loops, no duplicates).
      weight: (E,) float32 edge lengths, at least ``o4a_jax.graph.MIN_WEIGHT``.
      num_images: U, the world's distinct images.
    """

    node_sample: np.ndarray
    node_image: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    weight: np.ndarray
    num_images: int

    @property
    def num_nodes(self) -> int:
        return int(self.node_sample.shape[0])

    @property
    def num_edges(self) -> int:
        return int(self.src.shape[0])

    def adjacency(self) -> csr_matrix:
        return csr_matrix(
            (self.weight.astype(np.float64), (self.src, self.dst)), shape=(self.num_nodes,) * 2
        )

    def nbytes(self) -> int:
        """Bytes of the vertex and edge arrays (not of the images' codes or of tables)."""
        arrays = (self.node_sample, self.node_image, self.src, self.dst, self.weight)
        return int(sum(a.nbytes for a in arrays))


def unique_edges(
    src: np.ndarray, dst: np.ndarray, weight: np.ndarray, num_nodes: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drops self-loops and keeps the lightest of duplicate (src, dst) edges, sorted by key."""
    src, dst = np.asarray(src, np.int64), np.asarray(dst, np.int64)
    weight = np.maximum(np.asarray(weight, np.float32), MIN_WEIGHT)
    keep = src != dst
    src, dst, weight = src[keep], dst[keep], weight[keep]
    key = src * num_nodes + dst
    order = np.lexsort((weight, key))  # by key, lightest first
    key, weight = key[order], weight[order]
    first = np.concatenate([[True], key[1:] != key[:-1]]) if len(key) else np.zeros(0, bool)
    key, weight = key[first], weight[first]
    return (key // num_nodes).astype(np.int32), (key % num_nodes).astype(np.int32), weight


@functools.lru_cache(maxsize=64)
def _block_scorer(score_fn: ScoreFn):
    @jax.jit
    def block(params, rows, cols):  # (R, n), (C, n) -> (R, C)
        per_pair = functools.partial(score_fn, params)
        return jax.lax.map(lambda x: jax.vmap(per_pair, in_axes=(None, 0))(x, cols), rows)

    return block


def pair_scores(
    score_fn: ScoreFn, params, codes_src: np.ndarray, codes_dst: np.ndarray, block_rows: int = 64
) -> np.ndarray:
    """(R, C) float32 ``score_fn(params, codes_src[i], codes_dst[j])`` in device blocks.

    Rows and columns are padded to fixed block and bucket sizes, so worlds share compiles.
    """
    n_src, n_dst = codes_src.shape[0], codes_dst.shape[0]
    cols = np.zeros((max(BUCKET, math.ceil(n_dst / BUCKET) * BUCKET), codes_dst.shape[1]))
    cols[:n_dst] = codes_dst
    cols = jnp.asarray(cols, jnp.float32)
    block = _block_scorer(score_fn)
    out = np.empty((n_src, n_dst), np.float32)
    for r0 in range(0, n_src, block_rows):
        rows = np.zeros((block_rows, codes_src.shape[1]), np.float32)
        chunk = codes_src[r0 : r0 + block_rows]
        rows[: len(chunk)] = chunk
        out[r0 : r0 + len(chunk)] = np.asarray(block(params, jnp.asarray(rows), cols))[
            : len(chunk), :n_dst
        ]
    return out


def planning_tables(graph: TopologicalGraph) -> tuple[np.ndarray, np.ndarray]:
    """All-pairs shortest paths toward every goal vertex.

    Returns:
      next_hop: (V, V) int32, ``next_hop[g, u]`` the vertex after ``u`` on a shortest path
        from ``u`` to ``g``; ``u`` itself where ``u == g`` or ``g`` is unreachable from ``u``.
      dist: (V, V) float32, ``dist[g, u]`` the length of that path (inf if unreachable).
    """
    v = graph.num_nodes
    if graph.num_edges == 0:
        next_hop = np.broadcast_to(np.arange(v, dtype=np.int32), (v, v)).copy()
        return next_hop, np.where(np.eye(v, dtype=bool), 0.0, np.inf).astype(np.float32)
    # From every goal on the reversed graph: the predecessor of u in the tree rooted at g is
    # the vertex that follows u on its shortest path to g in the original graph.
    dist, pred = dijkstra(graph.adjacency().T.tocsr(), directed=True, return_predecessors=True)
    next_hop = np.where(pred < 0, np.arange(v, dtype=np.int32)[None, :], pred).astype(np.int32)
    return next_hop, dist.astype(np.float32)


def goal_next_hops(graph: TopologicalGraph, goal: int) -> np.ndarray:
    """(V,) int32 the row ``planning_tables(graph)[0][goal]`` from one Dijkstra (for graphs too
    large for the all-pairs table)."""
    v = graph.num_nodes
    if graph.num_edges == 0:
        return np.arange(v, dtype=np.int32)
    _, pred = dijkstra(
        graph.adjacency().T.tocsr(), directed=True, indices=goal, return_predecessors=True
    )
    return np.where(pred < 0, np.arange(v), pred).astype(np.int32)


def table_dtype(num_nodes: int) -> np.dtype:
    """The narrowest signed integer type that indexes ``num_nodes`` vertices."""
    return np.dtype(np.int16 if num_nodes <= np.iinfo(np.int16).max else np.int32)


def padded_size(n: int, bucket: int = BUCKET) -> int:
    return max(bucket, math.ceil(n / bucket) * bucket)


@struct.dataclass
class GraphArrays:
    """A world's graph as the jitted agents read it, padded (V, U: padded vertex/image counts)."""

    image_codes: jax.Array  # (U, n) the method's codes of the distinct images
    image_steer: jax.Array  # (U, m) the controller's codes of the distinct images
    image_valid: jax.Array  # (U,) bool
    node_image: jax.Array  # (V,) int32
    node_traj: jax.Array  # (V,) int32 first sample of the vertex's trajectory
    node_sample: jax.Array  # (V,) int32
    node_valid: jax.Array  # (V,) bool
    next_hop: jax.Array  # (V, V) int16 or int32, goal-major (see planning_tables)


def graph_arrays(
    graph: TopologicalGraph,
    image_codes: np.ndarray,
    image_steer: np.ndarray,
    traj_first: np.ndarray,
    next_hop: np.ndarray,
    num_nodes: int | None = None,
    num_images: int | None = None,
) -> GraphArrays:
    """Pads a graph, its images' codes and its next-hop table to ``num_nodes`` / ``num_images``.

    Args:
      graph: the graph.
      image_codes: (U, n) the method's codes of the world's distinct images.
      image_steer: (U, m) the controller's codes of the same images.
      traj_first: (N,) first sample of each sample's trajectory (for local localisation).
      next_hop: (V, V) from :func:`planning_tables`.
      num_nodes, num_images: padded sizes (default: the next multiple of BUCKET and of
        IMAGE_BUCKET). Padded vertices are invalid and lead nowhere (their next hop is
        themselves); padded images are invalid.
    """
    v, u = graph.num_nodes, graph.num_images
    v_pad = num_nodes or padded_size(v)
    u_pad = num_images or padded_size(u, IMAGE_BUCKET)
    if v_pad < v or u_pad < u:
        raise ValueError(f"padded sizes ({v_pad}, {u_pad}) below the graph's ({v}, {u})")
    if image_codes.shape[0] != u or image_steer.shape[0] != u:
        raise ValueError(
            f"{u} distinct images but codes for {image_codes.shape[0]} / {image_steer.shape[0]}"
        )
    if next_hop.shape != (v, v):
        raise ValueError(f"next_hop must be ({v}, {v}), got {next_hop.shape}")

    def pad_rows(x, n, fill=0):
        out = np.full((n, *x.shape[1:]), fill, x.dtype)
        out[: x.shape[0]] = x
        return out

    table = np.broadcast_to(np.arange(v_pad), (v_pad, v_pad)).astype(table_dtype(v_pad))
    table[:v, :v] = next_hop
    return GraphArrays(
        image_codes=jnp.asarray(pad_rows(np.asarray(image_codes, np.float32), u_pad)),
        image_steer=jnp.asarray(pad_rows(np.asarray(image_steer, np.float32), u_pad)),
        image_valid=jnp.asarray(np.arange(u_pad) < u),
        node_image=jnp.asarray(pad_rows(graph.node_image.astype(np.int32), v_pad)),
        node_traj=jnp.asarray(pad_rows(traj_first[graph.node_sample].astype(np.int32), v_pad, -1)),
        node_sample=jnp.asarray(pad_rows(graph.node_sample.astype(np.int32), v_pad, -1)),
        node_valid=jnp.asarray(np.arange(v_pad) < v),
        next_hop=jnp.asarray(table),
    )


@dataclasses.dataclass(frozen=True)
class WorldGraph:
    """A world's graph with what its agent needs beside it, before padding.

    Attributes:
      graph: the graph.
      image_codes: (U, n) the method's codes of the world's distinct images.
      image_steer: (U, m) the controller's codes of the same images (its input).
      traj_first: (N,) first sample of each sample's trajectory.
      next_hop: (V, V) the next-hop table (:func:`planning_tables`).
    """

    graph: TopologicalGraph
    image_codes: np.ndarray
    image_steer: np.ndarray
    traj_first: np.ndarray
    next_hop: np.ndarray

    def arrays(self, num_nodes: int | None = None, num_images: int | None = None) -> GraphArrays:
        return graph_arrays(
            self.graph,
            self.image_codes,
            self.image_steer,
            self.traj_first,
            self.next_hop,
            num_nodes,
            num_images,
        )


@dataclasses.dataclass(frozen=True)
class EncodedWorld:
    """A one-world dataset's distinct images, encoded by a method's network and by the
    controller's backbone.

    Attributes:
      node_image: (N,) int32 the distinct image of every sample.
      traj_first, traj_last: (N,) int32 each sample's trajectory bounds.
      codes: (U, n) the method's codes of the distinct images (in order of first appearance).
      steer_codes: (U, m) the controller's codes of the same images.
    """

    node_image: np.ndarray
    traj_first: np.ndarray
    traj_last: np.ndarray
    codes: np.ndarray
    steer_codes: np.ndarray

    def with_graph(self, graph: TopologicalGraph) -> WorldGraph:
        """The graph with its planning table, keeping only the images its vertices show (the
        agents score every kept image at every step)."""
        used, node_image = np.unique(graph.node_image, return_inverse=True)
        graph = dataclasses.replace(
            graph, node_image=node_image.astype(np.int32), num_images=len(used)
        )
        next_hop, _ = planning_tables(graph)
        return WorldGraph(
            graph, self.codes[used], self.steer_codes[used], self.traj_first, next_hop
        )


def encode_world(
    ds, model: PairModel, params: dict, steer: PairModel, steer_params: dict, batch: int = 1024
) -> EncodedWorld:
    """Encodes a one-world dataset's distinct images with a method's network and the
    controller's backbone."""
    first, node_image = graph_lib.unique_observations(ds.obs)
    traj_first, traj_last = trajectory_bounds(ds.transitions())
    images = ds.obs[first]
    return EncodedWorld(
        node_image=node_image,
        traj_first=traj_first,
        traj_last=traj_last,
        codes=pipeline.encode(model.backbone, params["backbone"], images, batch),
        steer_codes=pipeline.encode(steer.backbone, steer_params["backbone"], images, batch),
    )


def image_scores(score_fn: Callable, arrays: GraphArrays, x: jax.Array, fill: float) -> jax.Array:
    """(U,) ``score_fn(x, image_code)`` for every distinct image; ``fill`` for padding."""
    scores = jax.vmap(score_fn, in_axes=(None, 0))(x, arrays.image_codes)
    return jnp.where(arrays.image_valid, scores, fill)


def node_values(arrays: GraphArrays, per_image: jax.Array, fill: float) -> jax.Array:
    """(V,) the per-image values gathered for every vertex; ``fill`` for padding."""
    return jnp.where(arrays.node_valid, per_image[arrays.node_image], fill)


def path_ahead(next_to_goal: jax.Array, node: jax.Array, horizon: int) -> jax.Array:
    """(horizon + 1,) int32 vertices of the shortest path from ``node``, ``node`` first.

    ``next_to_goal`` (V,) is the goal's row of the next-hop table; the path stays at the goal
    once it arrives (and at ``node`` if the goal is unreachable).
    """

    def hop(v, _):
        nxt = next_to_goal[v].astype(jnp.int32)
        return nxt, nxt

    _, ahead = jax.lax.scan(hop, node.astype(jnp.int32), None, length=horizon)
    return jnp.concatenate([node.astype(jnp.int32)[None], ahead])


def best_free_move(
    logits: jax.Array, free_actions: jax.Array, num_actions: int, stop_action: int
) -> jax.Array:
    """The collision-free move with the highest locomotion logit; STOP if none is free.

    ``logits``: (num_actions,) or more (f-dagger's NOT_CONNECTED last); the first
    ``num_actions`` score the actions.
    """
    moves = free_actions & (jnp.arange(num_actions) != stop_action)
    masked = jnp.where(moves, logits[:num_actions], -jnp.inf)
    return jnp.where(moves.any(), jnp.argmax(masked), stop_action).astype(jnp.int32)


def steer_towards(
    steer: PairModel,
    steer_params: dict,
    graph: GraphArrays,
    obs: jax.Array,
    waypoint: jax.Array,
    free_actions: jax.Array,
    stop_action: int,
) -> jax.Array:
    """The controller L(h(obs), h(waypoint's image)) over the collision-free moves (``steer``: a
    goal-conditioned policy, or O4A's h and f-dagger)."""
    x = steer.encode(steer_params, obs[None])[0]
    logits = steer.pair(steer_params["head"], x, graph.image_steer[graph.node_image[waypoint]])
    return best_free_move(logits, free_actions, free_actions.shape[0], stop_action)
