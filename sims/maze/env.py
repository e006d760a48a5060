"""A pure-JAX grid maze: 8 Moore moves + STOP, a top-down RGB camera, an exact BFS oracle.

The world is a pytree (:class:`MazeWorld`) of the layout's arrays, so its methods jit without
recompiling for another maze of the same shape, and ``jax.vmap`` over stacked worlds sweeps mazes.
States are flat cell indices (``row * cols + col``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from sims.maze.layout import Layout

ACTION_NAMES = ("STOP", "N", "NE", "E", "SE", "S", "SW", "W", "NW")
STOP = 0
# (d_row, d_col) per action; N is up (row - 1).
MOVES = np.array([(0, 0), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1)])
UNREACHABLE = np.iinfo(np.int32).max

WALL_RGB = (5, 55, 66)
FREE_RGB = (232, 240, 242)
AGENT_RGB = (240, 84, 84)


@struct.dataclass
class MazeState:
    """The state of one agent in one maze."""

    cell: jax.Array  # () int32, row * cols + col
    collisions: jax.Array  # () int32, moves refused because the target cell was a wall


@struct.dataclass
class MazeWorld:
    """One maze with everything its methods need, as arrays.

    Moves into walls or out of the grid are refused (the agent stays and a collision is counted).
    A diagonal move checks only its target cell, as in mazelab.
    """

    walls: jax.Array  # (rows, cols) bool
    background: jax.Array  # (S, S, 3) uint8, the maze drawn without the agent
    pixel_cell: jax.Array  # (S, S) int32, the cell each pixel shows
    dist: jax.Array  # (rows*cols, rows*cols) int32, BFS steps; UNREACHABLE where no path
    rows: int = struct.field(pytree_node=False)
    cols: int = struct.field(pytree_node=False)
    name: str = struct.field(pytree_node=False, default="maze")

    action_names = ACTION_NAMES
    stop_action = STOP
    num_cameras = 1

    @classmethod
    def from_layout(cls, layout: Layout, image_size: int = 64) -> MazeWorld:
        rows, cols = layout.shape
        if rows > image_size or cols > image_size:
            raise ValueError(
                f"{layout.source}: a {rows}x{cols} maze needs image_size >= {max(rows, cols)} "
                f"so every cell is visible, got {image_size}"
            )
        r = np.arange(image_size) * rows // image_size
        c = np.arange(image_size) * cols // image_size
        pixel_cell = (r[:, None] * cols + c[None, :]).astype(np.int32)
        wall_px = layout.walls.reshape(-1)[pixel_cell]
        background = np.where(wall_px[..., None], WALL_RGB, FREE_RGB).astype(np.uint8)
        return cls(
            walls=jnp.asarray(layout.walls),
            background=jnp.asarray(background),
            pixel_cell=jnp.asarray(pixel_cell),
            dist=jnp.asarray(grid_distances(layout.walls)),
            rows=rows,
            cols=cols,
            name=layout.name,
        )

    @property
    def num_cells(self) -> int:
        return self.rows * self.cols

    # --- the World contract --------------------------------------------------------------

    def reset(self, key: jax.Array) -> MazeState:
        """A state at a uniformly random free cell."""
        free = ~self.walls.reshape(-1)
        cell = jax.random.choice(key, self.num_cells, p=free / free.sum())
        return self.reset_to(cell)

    def reset_to(self, cell: jax.Array) -> MazeState:
        return MazeState(cell=jnp.asarray(cell, jnp.int32), collisions=jnp.int32(0))

    def _target(self, cell: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The cell an action leads to and whether that move is allowed."""
        moves = jnp.asarray(MOVES, jnp.int32)
        row, col = cell // self.cols + moves[action, 0], cell % self.cols + moves[action, 1]
        inside = (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)
        row_c = jnp.clip(row, 0, self.rows - 1)
        col_c = jnp.clip(col, 0, self.cols - 1)
        ok = inside & ~self.walls[row_c, col_c]
        return row_c * self.cols + col_c, ok

    def step(self, state: MazeState, action: jax.Array) -> MazeState:
        """Executes ``action``; a refused move leaves the agent in place and counts a collision."""
        target, ok = self._target(state.cell, action)
        return MazeState(
            cell=jnp.where(ok, target, state.cell).astype(jnp.int32),
            collisions=state.collisions + (~ok & (action != STOP)).astype(jnp.int32),
        )

    def free_actions(self, state: MazeState) -> jax.Array:
        """(9,) bool: actions that do not run into a wall (STOP is always free).

        This is the maze's simulated range measurement: the 8 neighbouring cells are sensed.
        """
        _, ok = jax.vmap(self._target, in_axes=(None, 0))(state.cell, jnp.arange(len(MOVES)))
        return ok.at[STOP].set(True)

    def render_cell(self, cell: jax.Array) -> jax.Array:
        """(S, S, 3) uint8: the top-down view with the agent at ``cell``."""
        agent = self.pixel_cell == cell
        rgb = jnp.asarray(AGENT_RGB, jnp.uint8).reshape(1, 1, 3)
        return jnp.where(agent[..., None], rgb, self.background)

    def observe(self, state: MazeState) -> jax.Array:
        """(1, S, S, 3) uint8: one top-down camera."""
        return self.render_cell(state.cell)[None]

    def goal_observation(self, goal_cell: jax.Array) -> jax.Array:
        """(1, S, S, 3) uint8: the observation taken at the goal cell."""
        return self.render_cell(goal_cell)[None]

    def geodesic(self, state: MazeState, goal_cell: jax.Array) -> jax.Array:
        """Shortest-path steps from the state's cell to ``goal_cell`` (evaluation only)."""
        return self.dist[state.cell, goal_cell].astype(jnp.float32)

    def at_goal(self, state: MazeState, goal_cell: jax.Array) -> jax.Array:
        """Success region: the exact goal cell."""
        return state.cell == goal_cell

    def travelled(self, state: MazeState, next_state: MazeState) -> jax.Array:
        """Path length of one step: every move, diagonal or not, is one step."""
        return (state.cell != next_state.cell).astype(jnp.float32)

    def pose(self, state: MazeState) -> jax.Array:
        """(3,) float32 (row, col, 0): ground truth for plots and evaluation."""
        return jnp.stack([state.cell // self.cols, state.cell % self.cols, 0]).astype(jnp.float32)

    # --- episodes --------------------------------------------------------------------------

    def sample_episodes(
        self, key: jax.Array, num: int, min_steps: int = 1, max_steps: int | None = None
    ) -> tuple[jax.Array, jax.Array]:
        """Uniform (start, goal) cell pairs whose shortest path has ``min_steps..max_steps`` steps.

        Returns:
          starts, goals: (num,) int32 flat cells.

        Raises:
          ValueError: if no pair of free cells satisfies the bounds.
        """
        dist = np.asarray(self.dist)
        hi = UNREACHABLE - 1 if max_steps is None else max_steps
        pairs = np.argwhere((dist >= min_steps) & (dist <= hi) & (dist != UNREACHABLE))
        if len(pairs) == 0:
            raise ValueError(
                f"maze {self.name!r}: no reachable start/goal pair with {min_steps}..{hi} steps"
            )
        idx = jax.random.randint(key, (num,), 0, len(pairs))
        pairs = jnp.asarray(pairs, jnp.int32)[idx]
        return pairs[:, 0], pairs[:, 1]

    def check_reachable(self, start: int, goal: int) -> None:
        """Raises ValueError naming the cells if ``goal`` cannot be reached from ``start``."""
        for c in (start, goal):
            if bool(self.walls.reshape(-1)[c]):
                raise ValueError(f"maze {self.name!r}: cell {divmod(c, self.cols)} is a wall")
        if int(self.dist[start, goal]) == UNREACHABLE:
            raise ValueError(
                f"maze {self.name!r}: goal {divmod(goal, self.cols)} is unreachable from "
                f"start {divmod(start, self.cols)}"
            )


def grid_distances(walls: np.ndarray) -> np.ndarray:
    """(C, C) int32 all-pairs BFS steps over the 8-connected free cells (C = rows * cols).

    Entries for walls or disconnected pairs are UNREACHABLE. A move's legality depends only on
    its target cell, so the graph is undirected.
    """
    rows, cols = walls.shape
    free = ~walls.reshape(-1)
    src, dst = [], []
    idx = np.arange(rows * cols).reshape(rows, cols)
    for dr, dc in MOVES[1:]:
        r0, r1 = max(0, -dr), rows - max(0, dr)
        c0, c1 = max(0, -dc), cols - max(0, dc)
        a = idx[r0:r1, c0:c1].reshape(-1)
        b = idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc].reshape(-1)
        keep = free[a] & free[b]
        src.append(a[keep])
        dst.append(b[keep])
    src, dst = np.concatenate(src), np.concatenate(dst)
    adj = csr_matrix((np.ones(len(src)), (src, dst)), shape=(rows * cols,) * 2)
    d = shortest_path(adj, method="D", unweighted=True, directed=True)
    out = np.full(d.shape, UNREACHABLE, np.int32)
    ok = np.isfinite(d)
    out[ok] = d[ok].astype(np.int32)
    out[~free, :] = UNREACHABLE
    out[:, ~free] = UNREACHABLE
    return out
