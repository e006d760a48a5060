"""The training graph (4.2.2.4): chain edges plus loop closures predicted by f-dagger.

Vertices are the distinct observations of one world: byte-identical images (frequent in the maze,
where an observation is a pure function of the cell) are one vertex, which changes nothing that
h or f-dagger could tell apart. Edges are directed and weighted by d_h.

All-pairs f-dagger scoring runs blockwise on the device: a block of rows against all columns at a
time, reduced to one int8 class per pair before it leaves the device, so memory stays
O(block x N) and never holds N^2 logits. With a d_h radius on loop closures only the pairs
within it are found (blockwise distances) and scored.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

# Edge weights below this become this: scipy reads an explicit 0 as a missing edge.
MIN_WEIGHT = 1e-6

# f-dagger for one pair: (params, x_s (n,), x_t (n,)) -> logits (C,). The parameters are an
# argument, not a closure, so one compiled block function serves every world of a run.
PairFn = Callable[[object, jax.Array, jax.Array], jax.Array]
_COLUMN_BUCKET = 256  # pad the columns to a multiple of this so worlds share compiles


@dataclasses.dataclass(frozen=True)
class Graph:
    """A directed graph over the distinct observations of one world.

    Attributes:
      codes: (U, n) float32 code of each vertex.
      node_of_sample: (N,) int32 vertex of every sample of the world's data.
      first_sample: (U,) int32 a sample showing each vertex (for images and poses).
      src, dst: (E,) int32 edge ends (no self-loops, no duplicates).
      weight: (E,) float32 d_h(x_src, x_dst), at least MIN_WEIGHT.
      action: (E,) int32 f-dagger's action for the edge (the observed one where f-dagger
        answered NOT_CONNECTED on a recorded transition).
      is_chain: (E,) bool whether the edge was recorded in the trajectories (E_o).
      observed_action: (E,) int32 the recorded action of chain edges (-1 for loop closures).
    """

    codes: np.ndarray
    node_of_sample: np.ndarray
    first_sample: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    weight: np.ndarray
    action: np.ndarray
    is_chain: np.ndarray
    observed_action: np.ndarray

    @property
    def num_nodes(self) -> int:
        return int(self.codes.shape[0])

    @property
    def num_edges(self) -> int:
        return int(self.src.shape[0])

    def adjacency(self) -> csr_matrix:
        return csr_matrix(
            (self.weight.astype(np.float64), (self.src, self.dst)), shape=(self.num_nodes,) * 2
        )


def unique_observations(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct observations of (N, ...) uint8 data.

    Returns:
      first: (U,) int32 index of the first sample of each distinct observation, in data order.
      inverse: (N,) int32 the distinct observation of every sample.
    """
    flat = np.ascontiguousarray(obs.reshape(obs.shape[0], -1))
    rows = flat.view(np.dtype((np.void, flat.shape[1])))[:, 0]
    _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # renumber by first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return first[order].astype(np.int32), rank[inverse.reshape(-1)].astype(np.int32)


def predict_classes_blockwise(
    pair_fn: PairFn,
    params,
    codes_src: jax.Array,
    codes_dst: jax.Array,
    block_rows: int = 256,
    pairs_per_chunk: int = 1 << 18,
) -> np.ndarray:
    """f-dagger's class for every (src, dst) pair, computed in blocks on the device.

    Args:
      pair_fn: f-dagger for one pair, ``(params, x_s, x_t) -> logits``.
      params: its parameters.
      codes_src: (R, n) codes of the rows.
      codes_dst: (U, n) codes of the columns.
      block_rows: rows per device call.
      pairs_per_chunk: pairs evaluated at once inside a call (bounds device memory).

    Returns:
      (R, U) int8 argmax classes (host memory, 1 byte per pair). For graphs too large even for
      that, use :func:`iter_class_blocks` and reduce each block.
    """
    out = np.empty((codes_src.shape[0], codes_dst.shape[0]), np.int8)
    blocks = iter_class_blocks(pair_fn, params, codes_src, codes_dst, block_rows, pairs_per_chunk)
    for r0, block in blocks:
        out[r0 : r0 + block.shape[0]] = block
    return out


@functools.lru_cache(maxsize=64)
def _block_classifier(pair_fn: PairFn, sub: int):
    @jax.jit
    def block_fn(params, rows, dst):
        def one_chunk(chunk):  # (sub, n) -> (sub, U)
            per_pair = functools.partial(pair_fn, params)
            logits = jax.vmap(jax.vmap(per_pair, in_axes=(None, 0)), in_axes=(0, None))(chunk, dst)
            return jnp.argmax(logits, -1).astype(jnp.int8)

        chunks = rows.reshape(-1, sub, rows.shape[-1])
        return jax.lax.map(one_chunk, chunks).reshape(-1, dst.shape[0])

    return block_fn


def iter_class_blocks(
    pair_fn: PairFn, params, codes_src, codes_dst, block_rows=256, pairs_per_chunk=1 << 18
):
    """Yields ``(row0, (rows, U) int8 classes)`` blocks of f-dagger's all-pairs classes."""
    codes_src = jnp.asarray(codes_src)
    n_dst = codes_dst.shape[0]
    pad_cols = (-n_dst) % _COLUMN_BUCKET
    codes_dst = jnp.pad(jnp.asarray(codes_dst), ((0, pad_cols), (0, 0)))
    sub = max(1, min(block_rows, pairs_per_chunk // codes_dst.shape[0]))
    block_rows = max(sub, block_rows // sub * sub)
    block_fn = _block_classifier(pair_fn, sub)
    n_src = codes_src.shape[0]
    for r0 in range(0, n_src, block_rows):
        rows = codes_src[r0 : r0 + block_rows]
        pad = block_rows - rows.shape[0]  # every call has the same shape: one compile
        if pad:
            rows = jnp.concatenate([rows, jnp.zeros((pad, rows.shape[1]), rows.dtype)])
        cls = np.asarray(block_fn(params, rows, codes_dst))
        yield r0, cls[: min(block_rows, n_src - r0), :n_dst]


def pairs_within(
    codes: np.ndarray, radius: float, block_rows: int = 256
) -> tuple[np.ndarray, np.ndarray]:
    """Every ordered pair (s, t), s != t, of rows of ``codes`` with ||x_s - x_t|| <= ``radius``.

    Blockwise squared distances from one matrix product (float64, so memory stays O(block x N));
    a 1e-6 relative slack keeps every pair the exact norm of :func:`build_graph` keeps, and that
    norm decides afterwards. Returns (src, dst) int64, sorted by src then dst.
    """
    x = np.asarray(codes, np.float64)
    sq = (x * x).sum(-1)
    bound = (radius * (1 + 1e-6)) ** 2 + 1e-12
    srcs, dsts = [], []
    for r0 in range(0, x.shape[0], block_rows):
        d2 = sq[r0 : r0 + block_rows, None] + sq[None] - 2.0 * x[r0 : r0 + block_rows] @ x.T
        r, c = np.nonzero(d2 <= bound)
        keep = r + r0 != c
        srcs.append(r[keep] + r0)
        dsts.append(c[keep])
    if not srcs:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(srcs).astype(np.int64), np.concatenate(dsts).astype(np.int64)


@functools.lru_cache(maxsize=64)
def _pair_classifier(pair_fn: PairFn):
    @jax.jit
    def classify(params, x_s, x_t):
        logits = jax.vmap(functools.partial(pair_fn, params))(x_s, x_t)
        return jnp.argmax(logits, -1).astype(jnp.int8)

    return classify


def classify_pairs(
    pair_fn: PairFn,
    params,
    codes: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    chunk: int = 1 << 16,
) -> np.ndarray:
    """f-dagger's class (int32) for the listed pairs ``codes[src] -> codes[dst]``, in device calls
    of ``chunk`` pairs (the last one padded: one compile per chunk size)."""
    out = np.empty(len(src), np.int32)
    if not len(src):
        return out
    chunk = min(chunk, max(_COLUMN_BUCKET, -(-len(src) // _COLUMN_BUCKET) * _COLUMN_BUCKET))
    classify = _pair_classifier(pair_fn)
    codes = jnp.asarray(codes, jnp.float32)
    for i in range(0, len(src), chunk):
        s, t = src[i : i + chunk], dst[i : i + chunk]
        pad = chunk - len(s)
        s, t = np.pad(s, (0, pad)), np.pad(t, (0, pad))
        cls = np.asarray(classify(params, codes[s], codes[t]))
        out[i : i + chunk - pad] = cls[: chunk - pad]
    return out


def build_graph(
    pair_fn: PairFn,
    params,
    codes: np.ndarray,
    node_of_sample: np.ndarray,
    first_sample: np.ndarray,
    transitions: np.ndarray,
    observed_action: np.ndarray,
    not_connected: int,
    block_rows: int = 256,
    closure_max_distance: float | None = None,
    closures_per_action: int | None = None,
) -> Graph:
    """Builds G = (vertices, E_o u E_p) for one world.

    Args:
      pair_fn: f-dagger for one pair, ``(params, x_s, x_t) -> logits`` over actions +
        NOT_CONNECTED.
      params: its parameters.
      codes: (U, n) code of each vertex.
      node_of_sample: (N,) vertex of each sample.
      first_sample: (U,) a sample of each vertex.
      transitions: (N,) bool, sample i is followed by i + 1 in its trajectory.
      observed_action: (N,) int32 action recorded at each sample.
      not_connected: the NOT_CONNECTED class index (classes below it are actions).
      block_rows: rows per device call when scoring all pairs.
      closure_max_distance: keep a loop closure only if its codes are at most this far apart
        (d_h); None keeps every pair f-dagger calls traversable (the thesis). Recorded
        transitions are always kept. With a radius only the pairs within it are scored
        (:func:`pairs_within`), so a graph costs its candidates instead of all N^2 pairs.
      closures_per_action: keep, for each vertex and each action f-dagger predicts from it,
        only this many loop closures, those with the smallest d_h (an action taken in one
        place leads to one place: in a deterministic world with one vertex per view, 1).
        None keeps them all (the thesis).
    """
    if closures_per_action is not None and closures_per_action < 1:
        raise ValueError(f"closures_per_action must be >= 1 or None, got {closures_per_action}")
    if closure_max_distance is not None and not closure_max_distance > 0:
        raise ValueError(f"closure_max_distance must be > 0 or None, got {closure_max_distance}")
    codes = np.asarray(codes, np.float32)
    n_nodes = codes.shape[0]
    # E_o: recorded transitions, mapped to vertices.
    i = np.flatnonzero(transitions)
    chain_src, chain_dst = node_of_sample[i], node_of_sample[i + 1]
    keep = chain_src != chain_dst
    chain_src, chain_dst, chain_act = chain_src[keep], chain_dst[keep], observed_action[i][keep]
    # E_p: every pair f-dagger calls traversable (within closure_max_distance, if given: then
    # only the pairs that near are scored, so the cost follows the candidates, not N^2).
    if closure_max_distance is None:
        srcs, dsts, acts = [], [], []
        for r0, cls in iter_class_blocks(pair_fn, params, codes, codes, block_rows):
            r, c = np.nonzero(cls < not_connected)
            srcs.append(r + r0)
            dsts.append(c)
            acts.append(cls[r, c].astype(np.int32))
        pred_src = np.concatenate(srcs).astype(np.int64)
        pred_dst = np.concatenate(dsts).astype(np.int64)
        pred_act = np.concatenate(acts)
    else:
        pred_src, pred_dst = pairs_within(codes, closure_max_distance, block_rows)
        pred_act = classify_pairs(pair_fn, params, codes, pred_src, pred_dst)
        keep = pred_act < not_connected
        pred_src, pred_dst, pred_act = pred_src[keep], pred_dst[keep], pred_act[keep]
    keep = pred_src != pred_dst
    d_h = np.linalg.norm(codes[pred_src] - codes[pred_dst], axis=-1)
    if closure_max_distance is not None:
        keep &= d_h <= closure_max_distance
    pred_src, pred_dst, pred_act, d_h = pred_src[keep], pred_dst[keep], pred_act[keep], d_h[keep]
    if closures_per_action is not None and pred_src.size:
        # Rank each closure among those of its (source, action) group by d_h.
        order = np.lexsort((d_h, pred_act, pred_src))
        group = pred_src[order] * (not_connected + 1) + pred_act[order]
        starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
        rank = np.arange(order.size) - np.repeat(starts, np.diff(np.r_[starts, order.size]))
        kept = np.sort(order[rank < closures_per_action])
        pred_src, pred_dst, pred_act = pred_src[kept], pred_dst[kept], pred_act[kept]
    # Label chain edges with f-dagger's action where it predicts one (co-training labels).
    predicted = dict(zip((pred_src * n_nodes + pred_dst).tolist(), pred_act.tolist(), strict=True))
    chain_key = chain_src.astype(np.int64) * n_nodes + chain_dst
    recorded = dict(zip(chain_key.tolist(), chain_act.tolist(), strict=True))
    chain_act = np.array(
        [predicted.get(k, a) for k, a in zip(chain_key.tolist(), chain_act.tolist(), strict=True)],
        np.int32,
    )
    src = np.concatenate([chain_src, pred_src]).astype(np.int64)
    dst = np.concatenate([chain_dst, pred_dst]).astype(np.int64)
    act = np.concatenate([chain_act, pred_act]).astype(np.int32)
    # One edge per (src, dst).
    key = src * n_nodes + dst
    _, uniq = np.unique(key, return_index=True)
    src, dst, act = src[uniq], dst[uniq], act[uniq]
    is_chain = np.isin(key[uniq], chain_key)
    observed = np.array([recorded.get(k, -1) for k in key[uniq].tolist()], np.int32)
    weight = np.maximum(np.linalg.norm(codes[src] - codes[dst], axis=-1), MIN_WEIGHT)
    return Graph(
        codes=codes,
        node_of_sample=np.asarray(node_of_sample, np.int32),
        first_sample=np.asarray(first_sample, np.int32),
        src=src.astype(np.int32),
        dst=dst.astype(np.int32),
        weight=weight.astype(np.float32),
        action=act,
        is_chain=is_chain,
        observed_action=observed,
    )


def naive_connections(pair_fn: PairFn, params, codes: np.ndarray, not_connected: int) -> set:
    """The loop-closure edges by a plain double loop: the oracle for tests."""
    fn = jax.jit(functools.partial(pair_fn, params))
    edges = set()
    for s in range(codes.shape[0]):
        for t in range(codes.shape[0]):
            c = int(jnp.argmax(fn(jnp.asarray(codes[s]), jnp.asarray(codes[t]))))
            if s != t and c < not_connected:
                edges.add((s, t, c))
    return edges


def shortest_paths(graph: Graph, sources: np.ndarray | None = None) -> np.ndarray:
    """Directed shortest-path lengths d_G from ``sources`` (default: all vertices).

    Returns:
      (S, U) float32; inf where a vertex cannot be reached.
    """
    if graph.num_edges == 0:
        raise ValueError("the graph has no edge: no shortest path to learn")
    d = dijkstra(graph.adjacency(), directed=True, indices=sources)
    return np.asarray(d, np.float32).reshape(-1, graph.num_nodes)


def shortest_paths_to(graph: Graph, goals: np.ndarray) -> np.ndarray:
    """Directed shortest-path lengths toward ``goals``: row g holds d_G(v -> goals[g]) for every
    vertex v (Dijkstra from each goal over the reversed edges), what p+(x_v, x_goal) fits.

    Returns:
      (G, U) float32; inf where a vertex cannot reach the goal.
    """
    if graph.num_edges == 0:
        raise ValueError("the graph has no edge: no shortest path to learn")
    d = dijkstra(graph.adjacency().T.tocsr(), directed=True, indices=goals)
    return np.asarray(d, np.float32).reshape(-1, graph.num_nodes)
