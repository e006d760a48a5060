from collections import deque

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sims.maze import env, explore, layout

SMALL = "#######\n#...#.#\n#.#...#\n#...#.#\n#######\n"


@pytest.fixture
def world():
    return env.MazeWorld.from_layout(layout.parse(SMALL, name="small"), image_size=16)


def cell(w, r, c):
    return r * w.cols + c


def bfs(walls, start):
    rows, cols = walls.shape
    dist = {start: 0}
    q = deque([start])
    while q:
        r, c = q.popleft()
        for dr, dc in env.MOVES[1:]:
            nr, nc = r + dr, c + dc
            if 0 <= nr < rows and 0 <= nc < cols and not walls[nr, nc] and (nr, nc) not in dist:
                dist[(nr, nc)] = dist[(r, c)] + 1
                q.append((nr, nc))
    return dist


def test_moves_and_wall_collisions(world):
    s = world.reset_to(cell(world, 1, 1))
    s = world.step(s, jnp.int32(3))  # E
    assert int(s.cell) == cell(world, 1, 2) and int(s.collisions) == 0
    s = world.step(s, jnp.int32(5))  # S into the wall at (2, 2)
    assert int(s.cell) == cell(world, 1, 2) and int(s.collisions) == 1
    s = world.step(s, jnp.int32(1))  # N out of the free space
    assert int(s.collisions) == 2
    s = world.step(s, jnp.int32(env.STOP))
    assert int(s.collisions) == 2


def test_free_actions_match_step(world):
    for r, c in layout.parse(SMALL).free_cells:
        s = world.reset_to(cell(world, r, c))
        free = np.asarray(world.free_actions(s))
        assert free[env.STOP]
        for a in range(1, 9):
            moved = int(world.step(s, jnp.int32(a)).collisions) == 0
            assert moved == free[a], (r, c, a)


def test_bfs_oracle_matches_reference(world):
    walls = np.asarray(world.walls)
    for r, c in layout.parse(SMALL).free_cells:
        ref = bfs(walls, (int(r), int(c)))
        for (r2, c2), d in ref.items():
            assert int(world.dist[cell(world, r, c), cell(world, r2, c2)]) == d


def test_observation_marks_agent(world):
    a = world.observe(world.reset_to(cell(world, 1, 1)))
    b = world.observe(world.reset_to(cell(world, 3, 5)))
    chex.assert_shape(a, (1, 16, 16, 3))
    assert a.dtype == jnp.uint8
    assert not np.array_equal(a, b)
    assert (np.asarray(a[0]) == env.AGENT_RGB).all(-1).sum() > 0


def test_unreachable_and_bad_cells(world):
    two_rooms = layout.parse("#####\n#.#.#\n#####\n", name="split")
    w = env.MazeWorld.from_layout(two_rooms, image_size=8)
    with pytest.raises(ValueError, match="unreachable"):
        w.check_reachable(cell(w, 1, 1), cell(w, 1, 3))
    with pytest.raises(ValueError, match="is a wall"):
        w.check_reachable(cell(w, 0, 0), cell(w, 1, 1))
    with pytest.raises(ValueError, match="no reachable start/goal"):
        w.sample_episodes(jax.random.key(0), 4)
    with pytest.raises(ValueError, match="image_size"):
        env.MazeWorld.from_layout(layout.load("omaze"), image_size=10)


def test_sampled_episodes_are_reachable(world):
    starts, goals = world.sample_episodes(jax.random.key(0), 64, min_steps=2)
    d = np.asarray(world.dist)[np.asarray(starts), np.asarray(goals)]
    assert (d >= 2).all() and (d < env.UNREACHABLE).all()


def test_exploration_is_deterministic_and_consistent(world):
    cfg = explore.ExploreConfig(num_trajectories=4, steps_per_trajectory=20)
    a = explore.explore(world, jax.random.key(3), cfg)
    b = explore.explore(world, jax.random.key(3), cfg)
    c = explore.explore(world, jax.random.key(4), cfg)
    assert np.array_equal(a.obs, b.obs) and np.array_equal(a.action, b.action)
    assert not np.array_equal(a.pose, c.pose)
    assert len(a) == 80 and a.split.tolist().count(1) == 40
    # Every recorded transition is one legal move (never into a wall, never a STOP).
    cells = (a.pose[:, 0] * world.cols + a.pose[:, 1]).astype(int)
    tr = a.transitions()
    steps = np.asarray(world.dist)[cells[:-1][tr[:-1]], cells[1:][tr[:-1]]]
    assert (steps == 1).all()
    assert (a.action[tr] != env.STOP).all()
    # The observation is the rendering of the recorded pose.
    np.testing.assert_array_equal(a.obs[5, 0], world.render_cell(cells[5]))
