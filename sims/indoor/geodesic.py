"""The geodesic-distance oracle over the free space, for choosing episodes and for SPL.

Free space for the robot's centre is the plan's free grid shrunk by the robot radius (a distance
transform), restricted to its largest connected component. Distances are shortest paths on the
grid graph with 16 neighbours (the 8 king moves and the 8 knight moves, each allowed only when
the cells it crosses are free), which are within about 3% of Euclidean lengths; the 8-neighbour
graph of the usual grid Dijkstra overestimates by up to 8%.

``geodesic_fields`` computes the fields of many goals at once on the host (scipy Dijkstra; the
worlds' goal tables); ``distance_field`` runs on the device (a min-plus relaxation until nothing
changes, vmappable), ``dijkstra`` is its host oracle. ``lookup_with`` / ``descent_with`` read a
field through an accessor at a few cells, so a field in a stacked table is never copied. Never
an input to agents.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

# (d_row, d_col, cells that must be free besides the two ends)
_MOVES = (
    ((0, 1), ()), ((0, -1), ()), ((1, 0), ()), ((-1, 0), ()),
    ((1, 1), ((1, 0), (0, 1))), ((1, -1), ((1, 0), (0, -1))),
    ((-1, 1), ((-1, 0), (0, 1))), ((-1, -1), ((-1, 0), (0, -1))),
    ((1, 2), ((0, 1), (1, 1))), ((2, 1), ((1, 0), (1, 1))),
    ((-1, 2), ((0, 1), (-1, 1))), ((-2, 1), ((-1, 0), (-1, 1))),
    ((1, -2), ((0, -1), (1, -1))), ((2, -1), ((1, 0), (1, -1))),
    ((-1, -2), ((0, -1), (-1, -1))), ((-2, -1), ((-1, 0), (-1, -1))),
)  # fmt: skip


def robot_free_space(free: np.ndarray, resolution: float, radius: float) -> np.ndarray:
    """(H, W) bool: cells where the robot's centre keeps ``radius`` from every non-free cell,
    restricted to the largest connected component."""
    clearance = ndimage.distance_transform_edt(np.pad(free, 1))[1:-1, 1:-1] * resolution
    ok = clearance > radius
    labels, n = ndimage.label(ok, structure=np.ones((3, 3)))
    if n == 0:
        raise ValueError(f"no cell keeps {radius} m from the walls: the plan is too narrow")
    main = np.argmax(np.bincount(labels.ravel())[1:]) + 1
    return labels == main


def _shift(x: jax.Array, dr: int, dc: int, fill) -> jax.Array:
    """y[r, c] = x[r + dr, c + dc] (``fill`` outside)."""
    h, w = x.shape
    pad = jnp.pad(x, ((2, 2), (2, 2)), constant_values=fill)
    return jax.lax.dynamic_slice(pad, (2 + dr, 2 + dc), (h, w))


def move_masks(free: jax.Array) -> jax.Array:
    """(16, H, W) bool: move k from cell (r, c) to (r + dr, c + dc) stays in free space."""
    masks = []
    for (dr, dc), via in _MOVES:
        ok = free & _shift(free, dr, dc, False)
        for vr, vc in via:
            ok &= _shift(free, vr, vc, False)
        masks.append(ok)
    return jnp.stack(masks)


def _costs(cell: float | jax.Array) -> jax.Array:
    return jnp.asarray([math.hypot(dr, dc) for (dr, dc), _ in _MOVES], jnp.float32) * cell


def distance_field(
    free: jax.Array, goal_rc: jax.Array, cell: float | jax.Array, max_iters: int = 100_000
) -> jax.Array:
    """(H, W) float32 geodesic distance (metres) from every cell to ``goal_rc`` (inf: unreachable).

    Args:
      free: (H, W) bool robot free space.
      goal_rc: (2,) int32 goal cell (row, col); a non-free goal gives an all-inf field.
      cell: cell size, metres.
      max_iters: cap on relaxation sweeps.
    """
    free = jnp.asarray(free, bool)
    masks = move_masks(free)
    costs = _costs(cell)
    h, w = free.shape
    rr = jax.lax.broadcasted_iota(jnp.int32, (h, w), 0)
    cc = jax.lax.broadcasted_iota(jnp.int32, (h, w), 1)
    start = jnp.where((rr == goal_rc[0]) & (cc == goal_rc[1]) & free, 0.0, jnp.inf)

    def sweep(dist):
        new = dist
        for k, ((dr, dc), _) in enumerate(_MOVES):
            via = _shift(dist, dr, dc, jnp.inf) + costs[k]
            new = jnp.minimum(new, jnp.where(masks[k], via, jnp.inf))
        return new

    def cond(carry):
        _, changed, it = carry
        return changed & (it < max_iters)

    def body(carry):
        dist, _, it = carry
        new = sweep(sweep(sweep(sweep(dist))))
        return new, jnp.any(new < dist), it + 4

    dist, _, _ = jax.lax.while_loop(cond, body, (start.astype(jnp.float32), True, 0))
    return dist


def grid_cell(
    xy: jax.Array, origin: jax.Array, cell: float | jax.Array, shape: tuple[int, int] | None = None
) -> jax.Array:
    """(2,) int32 (row, col) of the grid cell holding world point ``xy`` (2,); clipped into a
    grid of ``shape`` (H, W) when given (the border cell for a point off the grid), else as is
    (possibly outside)."""
    rc = jnp.floor((xy[::-1] - origin[::-1]) / cell).astype(jnp.int32)
    if shape is None:
        return rc
    return jnp.clip(rc, 0, jnp.array([shape[0] - 1, shape[1] - 1]))


def cell_centre(rc: jax.Array, origin: jax.Array, cell: float | jax.Array) -> jax.Array:
    """(..., 2) world (x, y) of the centres of cells (..., 2) = (row, col)."""
    return origin + (rc[..., ::-1].astype(jnp.float32) + 0.5) * cell


def lookup_with(
    values: Callable[[jax.Array, jax.Array], jax.Array],
    shape: tuple[int, int],
    origin: jax.Array,
    cell: float | jax.Array,
    xy: jax.Array,
) -> jax.Array:
    """() geodesic distance at world point ``xy`` (2,) of a field read through ``values(rows,
    cols)``: the best over the 3x3 cells around it of the cell's distance plus the straight line
    to its centre (robust next to walls). Only 9 cells are read, so a field that lives in a
    stacked table (``values = lambda r, c: fields[scene, goal, r, c]``) is never copied."""
    h, w = shape
    offs = jnp.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)], jnp.int32)
    cells = grid_cell(xy, origin, cell)[None] + offs
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < h) & (cells[:, 1] >= 0) & (cells[:, 1] < w)
    cells = jnp.clip(cells, 0, jnp.array([h - 1, w - 1]))
    d = values(cells[:, 0], cells[:, 1]) + jnp.linalg.norm(
        cell_centre(cells, origin, cell) - xy[None], axis=-1
    )
    return jnp.min(jnp.where(inside, d, jnp.inf))


def lookup(
    field: jax.Array, origin: jax.Array, cell: float | jax.Array, xy: jax.Array
) -> jax.Array:
    """() geodesic distance at ``xy`` (2,) of one field (H, W) (see :func:`lookup_with`)."""
    return lookup_with(lambda r, c: field[r, c], field.shape, origin, cell, xy)


def descent_with(
    values: Callable[[jax.Array, jax.Array], jax.Array],
    shape: tuple[int, int],
    origin: jax.Array,
    cell: float | jax.Array,
    xy: jax.Array,
) -> jax.Array:
    """() heading (radians) from ``xy`` toward the neighbour cell that lowers the distance most
    (the field read through ``values(rows, cols)``, as in :func:`lookup_with`)."""
    h, w = shape
    rc = grid_cell(xy, origin, cell, shape)
    moves = jnp.asarray([m for m, _ in _MOVES], jnp.int32)
    nb = jnp.clip(rc[None] + moves, 0, jnp.array([h - 1, w - 1]))
    here = lookup_with(values, shape, origin, cell, xy)
    val = values(nb[:, 0], nb[:, 1])
    centres = cell_centre(nb, origin, cell)
    # the neighbour's distance plus the way there, relative to the straight step
    gain = here - (val + jnp.linalg.norm(centres - xy[None], axis=-1))
    best = jnp.argmax(jnp.where(jnp.isfinite(val), gain, -jnp.inf))
    delta = centres[best] - xy
    return jnp.arctan2(delta[1], delta[0])


def descent_direction(field: jax.Array, origin, cell, xy: jax.Array) -> jax.Array:
    """() heading (radians) down one field (H, W) from ``xy`` (see :func:`descent_with`)."""
    return descent_with(lambda r, c: field[r, c], field.shape, origin, cell, xy)


def grid_graph(free: np.ndarray, cell: float):
    """The 16-neighbour graph of the free cells as a scipy CSR matrix (H * W nodes, metres)."""
    from scipy.sparse import coo_matrix

    free = np.asarray(free, bool)
    h, w = free.shape
    masks = np.asarray(move_masks(jnp.asarray(free)))
    rows, cols, vals = [], [], []
    idx = np.arange(h * w).reshape(h, w)
    for k, ((dr, dc), _) in enumerate(_MOVES):
        r, c = np.nonzero(masks[k])
        rows.append(idx[r, c])
        cols.append(idx[r + dr, c + dc])
        vals.append(np.full(r.size, math.hypot(dr, dc) * cell))
    return coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, h * w)
    ).tocsr()


def geodesic_fields(free: np.ndarray, goals_rc: np.ndarray, cell: float) -> np.ndarray:
    """(P, H, W) float32 geodesic distances (metres, inf: unreachable) to each of ``goals_rc``
    (P, 2) free cells, on the host (scipy Dijkstra; the graph is symmetric, so the distance
    from a goal is the distance to it)."""
    from scipy.sparse.csgraph import dijkstra as sp_dijkstra

    free = np.asarray(free, bool)
    h, w = free.shape
    goals_rc = np.asarray(goals_rc, np.int64).reshape(-1, 2)
    if not free[goals_rc[:, 0], goals_rc[:, 1]].all():
        raise ValueError("every goal cell must be free")
    nodes = goals_rc[:, 0] * w + goals_rc[:, 1]
    dist = sp_dijkstra(grid_graph(free, cell), indices=nodes)
    return dist.reshape(-1, h, w).astype(np.float32)


def dijkstra(free: np.ndarray, goal_rc: tuple[int, int], cell: float) -> np.ndarray:
    """Host oracle of :func:`distance_field`: scipy Dijkstra on the same 16-neighbour graph."""
    free = np.asarray(free, bool)
    if not free[goal_rc]:
        return np.full(free.shape, np.inf)
    return geodesic_fields(free, np.asarray([goal_rc]), cell)[0].astype(np.float64)
