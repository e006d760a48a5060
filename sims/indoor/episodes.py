"""Episodes: goals from a fixed pool per scene, their geodesic fields shared by every environment.

Each scene gets a pool of P goal cells (spread over its free space by farthest-point sampling,
seeded) and, once, on the host, the geodesic field of each pool goal: a (P, Hg, Wg) table in
the world's params. An episode's goal is then (scene, pool index, heading), a few bytes, and
every distance the task needs (rewards, success, SPL, the exploration follower, difficulty
bins) is a lookup of 9 cells of that table: no environment carries a field of its own.

Episode starts are free cells of the robot's free space. :func:`sample_episodes` (host, exact)
draws (start, goal) pairs whose geodesic distance lies in a difficulty bin (the thesis's 1.5-3,
3-5, 5-10, > 10 m); :func:`sample_reset` (device, vmappable) draws one for ``reset``, trying a
fixed number of random free cells for the bin before it takes any free cell.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from scipy import ndimage

from sims.indoor.geodesic import cell_centre, descent_with, grid_cell, lookup_with

# the thesis's difficulty bins (4.3.2.4): geodesic start-goal distance, metres (None: no bound)
DIFFICULTY_BINS = {
    "easy": (1.5, 3.0),
    "medium": (3.0, 5.0),
    "hard": (5.0, 10.0),
    "very_hard": (10.0, None),
}


@struct.dataclass
class Goal:
    """An episode goal: a pool cell of a scene and the heading its goal image is taken at.

    Attributes:
      scene: () int32 scene index in the stack.
      index: () int32 goal index in the scene's pool.
      yaw: () float32 heading of the goal view, radians.
    """

    scene: jax.Array
    index: jax.Array
    yaw: jax.Array


@struct.dataclass
class Start:
    """An episode start: the robot's pose and its goal (the start's scene is the goal's).

    Attributes:
      pose: (3,) float32 (x, y, yaw), metres and radians.
      goal: the episode's goal.
    """

    pose: jax.Array
    goal: Goal


@struct.dataclass
class GoalTable:
    """One scene's goal pool (stack tables on a leading scene axis).

    Attributes:
      cells: (P, 2) int32 (row, col) of each pool goal.
      field: (P, Hg, Wg) float32 geodesic distance to each pool goal, metres (inf: unreachable).
      free_cells: (F,) int32 flat indices (row * Wg + col) of the free cells, padded by repeats.
      num_free: () int32 valid entries of ``free_cells``.
      nearest_free: (Hg, Wg) int32 flat index of the free cell nearest each cell (itself on a
        free cell): where :func:`distance_anywhere` reads a robot that stands off the free
        space.
    """

    cells: jax.Array
    field: jax.Array
    free_cells: jax.Array
    num_free: jax.Array
    nearest_free: jax.Array


def nearest_free_cells(free: np.ndarray) -> np.ndarray:
    """(H, W) int32 flat index of the ``free`` (H, W) cell nearest each cell (Euclidean, on the
    host; a free cell is its own)."""
    free = np.asarray(free, bool)
    if not free.any():
        raise ValueError("the scene has no free cell")
    _, (rows, cols) = ndimage.distance_transform_edt(~free, return_indices=True)
    return (rows * free.shape[1] + cols).astype(np.int32)


def pool_cells(free: np.ndarray, count: int, seed: int) -> np.ndarray:
    """(count, 2) int32 goal cells spread over ``free`` (H, W) by farthest-point sampling from a
    seeded random first cell (straight-line distance). A scene with fewer free cells than
    ``count`` repeats its cells."""
    cells = np.argwhere(free)
    if len(cells) == 0:
        raise ValueError("the scene has no free cell for goals")
    rng = np.random.default_rng(seed)
    picked = [int(rng.integers(len(cells)))]
    nearest = np.full(len(cells), np.inf)
    for _ in range(min(count, len(cells)) - 1):
        nearest = np.minimum(nearest, np.hypot(*(cells - cells[picked[-1]]).T))
        picked.append(int(np.argmax(nearest)))
    picked = np.resize(np.asarray(picked), count)
    return cells[picked].astype(np.int32)


def goal_pose(goals: GoalTable, origin, cell, goal: Goal) -> jax.Array:
    """(3,) pose of ``goal`` from the stacked tables; ``origin``, ``cell`` are its scene's."""
    xy = cell_centre(goals.cells[goal.scene, goal.index], origin, cell)
    return jnp.concatenate([xy, goal.yaw[None]]).astype(jnp.float32)


def distance(fields: jax.Array, goal: Goal, origin, cell, xy: jax.Array) -> jax.Array:
    """() geodesic distance (metres) from ``xy`` (2,) to ``goal``, read from the stacked table
    ``fields`` (S, P, Hg, Wg) at 9 cells; ``origin``, ``cell`` are the goal scene's."""
    return lookup_with(
        lambda r, c: fields[goal.scene, goal.index, r, c], fields.shape[2:], origin, cell, xy
    )


def distance_anywhere(goals: GoalTable, goal: Goal, origin, cell, xy: jax.Array) -> jax.Array:
    """() :func:`distance` wherever the robot stands: off the free space, where all 9 cells
    around ``xy`` are unreachable (the robot's centre nearer a wall or a piece of furniture than
    the free space's clearance, or past a gap the grid closes), the distance of the nearest free
    cell plus the straight line to it; elsewhere :func:`distance` itself. What evaluation reads
    (success, final distance); exploration keeps :func:`distance`, which is inf there."""
    d = distance(goals.field, goal, origin, cell, xy)
    wg = goals.field.shape[3]
    rc = grid_cell(xy, origin, cell, goals.field.shape[2:])
    flat = goals.nearest_free[goal.scene, rc[0], rc[1]]
    near = jnp.stack([flat // wg, flat % wg])
    via = goals.field[goal.scene, goal.index, near[0], near[1]] + jnp.linalg.norm(
        cell_centre(near, origin, cell) - xy
    )
    return jnp.where(jnp.isfinite(d), d, via)


def descent(fields: jax.Array, goal: Goal, origin, cell, xy: jax.Array) -> jax.Array:
    """() heading (radians) of the shortest path from ``xy`` toward ``goal`` (stacked table)."""
    return descent_with(
        lambda r, c: fields[goal.scene, goal.index, r, c], fields.shape[2:], origin, cell, xy
    )


def sample_reset(
    key: jax.Array,
    goals: GoalTable,
    scene: jax.Array,
    origin: jax.Array,
    cell: jax.Array,
    difficulty: jax.Array,
    candidates: int,
) -> Start:
    """A random episode of scene ``scene`` (on the device, vmappable).

    Args:
      key: PRNG key.
      goals: the stacked goal tables (S, ...).
      scene: () int32 scene index; origin (2,), cell (): that scene's grid placement.
      difficulty: (2,) [min, max] geodesic start-goal distance, metres.
      candidates: random free cells tried for the difficulty bin (static); when none of them
        fits, the first candidate is the start.
    """
    k_goal, k_start, k_yaw = jax.random.split(key, 3)
    pool = goals.cells.shape[1]
    index = jax.random.randint(k_goal, (), 0, pool)
    pick = jax.random.randint(k_start, (candidates,), 0, goals.num_free[scene])
    flat = goals.free_cells[scene, pick]  # (C,)
    wg = goals.field.shape[3]
    rows, cols = flat // wg, flat % wg
    d = goals.field[scene, index, rows, cols]
    ok = (d >= difficulty[0]) & (d <= difficulty[1])
    first = jnp.argmax(ok)  # 0 when nothing fits
    rc = jnp.stack([rows[first], cols[first]])
    yaws = jax.random.uniform(k_yaw, (2,), minval=-jnp.pi, maxval=jnp.pi)
    goal = Goal(scene=jnp.int32(scene), index=index.astype(jnp.int32), yaw=yaws[1])
    pose = jnp.concatenate([cell_centre(rc, origin, cell), yaws[:1]])
    return Start(pose=pose.astype(jnp.float32), goal=goal)


def sample_episodes(
    key: jax.Array,
    num: int,
    goals: GoalTable,
    origin: np.ndarray,
    cell: np.ndarray,
    min_distance: float = 0.0,
    max_distance: float | None = None,
    scenes: np.ndarray | None = None,
) -> Start:
    """``num`` episodes whose start-goal geodesic distance lies in [min, max] metres (host).

    A scene is drawn uniformly among those that have such pairs (or among ``scenes``), then a
    (goal, start cell) pair uniformly among its pairs, with uniform headings.

    Args:
      key: PRNG key.
      num: episodes.
      goals: the stacked goal tables (S, ...); origin (S, 2), cell (S,) the grids' placement.
      min_distance, max_distance: the difficulty bin, metres (None: no upper bound).
      scenes: optional scene indices to draw from.

    Returns:
      Starts with a leading (num,) axis (their goals are the episodes' goals).

    Raises:
      ValueError: naming the bin when no scene has a pair in it.
    """
    field = np.asarray(goals.field)
    hi = np.inf if max_distance is None else max_distance
    num_scenes, pool, hg, wg = field.shape
    allowed = np.arange(num_scenes) if scenes is None else np.asarray(scenes)
    free = np.zeros((num_scenes, hg * wg), bool)
    for s in range(num_scenes):
        free[s, np.asarray(goals.free_cells[s])[: int(goals.num_free[s])]] = True
    pairs = []
    for s in allowed:
        ok = np.isfinite(field[s]) & (field[s] >= min_distance) & (field[s] <= hi)
        ok &= free[s].reshape(1, hg, wg)
        pairs.append(np.flatnonzero(ok))
    have = [i for i, p in enumerate(pairs) if len(p)]
    if not have:
        raise ValueError(
            f"no start/goal pair with a geodesic distance in [{min_distance}, {hi}] m "
            f"in scenes {allowed.tolist()}"
        )
    k_scene, k_pair, k_yaw = jax.random.split(key, 3)
    which = np.asarray(jax.random.randint(k_scene, (num,), 0, len(have)))
    u = np.asarray(jax.random.uniform(k_pair, (num,)))
    yaws = np.asarray(jax.random.uniform(k_yaw, (num, 2), minval=-np.pi, maxval=np.pi))
    scene_idx, goal_idx, cells = [], [], []
    for k in range(num):
        p = pairs[have[which[k]]]
        flat = int(p[min(int(u[k] * len(p)), len(p) - 1)])
        g, c = divmod(flat, hg * wg)
        scene_idx.append(int(allowed[have[which[k]]]))
        goal_idx.append(g)
        cells.append(divmod(c, wg))
    scene_idx = np.asarray(scene_idx, np.int32)
    rc = np.asarray(cells, np.int32).reshape(num, 2)
    xy = np.asarray(origin)[scene_idx] + (rc[:, ::-1] + 0.5) * np.asarray(cell)[scene_idx, None]
    pose = np.concatenate([xy, yaws[:, :1]], axis=1).astype(np.float32)
    goal = Goal(
        scene=jnp.asarray(scene_idx),
        index=jnp.asarray(np.asarray(goal_idx, np.int32)),
        yaw=jnp.asarray(yaws[:, 1], jnp.float32),
    )
    return Start(pose=jnp.asarray(pose), goal=goal)


def next_goal(
    key: jax.Array,
    goals: GoalTable,
    scene: jax.Array,
    origin: jax.Array,
    cell: jax.Array,
    xy: jax.Array,
    min_distance: float,
) -> Goal:
    """A random pool goal at least ``min_distance`` metres (straight line) from ``xy`` when the
    scene has one, else any pool goal (the exploration chain)."""
    k_index, k_yaw = jax.random.split(key)
    centres = cell_centre(goals.cells[scene], origin, cell)  # (P, 2)
    far = jnp.linalg.norm(centres - xy[None], axis=-1) >= min_distance
    logits = jnp.where(jnp.any(far), jnp.where(far, 0.0, -jnp.inf), 0.0)
    index = jax.random.categorical(k_index, logits).astype(jnp.int32)
    yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
    return Goal(scene=jnp.int32(scene), index=index, yaw=yaw)
