"""The indoor world: exact moves, walls and furniture, sensors, one vmap over scenes and robot
parameters, the brax view, evaluation episodes by difficulty."""

import dataclasses
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training

from o4a_jax import metrics, navigate
from sims.indoor import (
    FORWARD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    STOP,
    Goal,
    IndoorBraxEnv,
    Start,
    episodes,
    randomize_appearance,
)
from sims.indoor.env import physics_bytes
from tests.world_cases import BATCH, STEPS, batched, indoor, rollout

pytestmark = pytest.mark.usefixtures("allow_rank_promotion")  # MJX promotes ranks

F, L, R, S = FORWARD, ROTATE_LEFT, ROTATE_RIGHT, STOP


def drive(rows, params=None):
    """Runs up to BATCH episodes [(scene, pose, actions)] through the shared compiled rollout;
    returns (first, states) of the given rows."""
    world, default = indoor()
    p = batched(default if params is None else params)
    rows = list(rows) + [rows[0]] * (BATCH - len(rows))
    poses = jnp.asarray([r[1] for r in rows], jnp.float32)
    scenes = jnp.asarray([r[0] for r in rows], jnp.int32)
    goal = Goal(scene=scenes, index=jnp.zeros(BATCH, jnp.int32), yaw=jnp.zeros(BATCH))
    acts = jnp.asarray([list(r[2]) + [S] * (STEPS - len(r[2])) for r in rows], jnp.int32)
    out = rollout(world)(Start(pose=poses, goal=goal), goal, acts, p)
    return out.first, out.states


def qpos(states, row):
    return np.asarray(states.data.qpos[row])


def test_forward_and_rotate_are_exact_in_open_space():
    actions = [F, L, F, R, R, F, S]
    _, states = drive([(0, [1.5, 1.75, 0.0], actions)])
    x, y, yaw = 1.5, 1.75, 0.0
    for t, action in enumerate(actions):
        if action == F:
            x, y = x + 0.25 * math.cos(yaw), y + 0.25 * math.sin(yaw)
        yaw += {L: 1, R: -1}.get(action, 0) * math.radians(15)
        np.testing.assert_allclose(qpos(states, 0)[t], [x, y, yaw], atol=2e-5)
    assert int(states.collisions[0, -1]) == 0
    np.testing.assert_allclose(float(states.path_length[0, -1]), 0.75, atol=1e-4)


def test_walls_and_furniture_stop_the_robot_and_are_sensed():
    world, params = indoor()
    no_slide = params.replace(robot=params.robot.replace(allow_sliding=jnp.bool_(False)))
    east = (0, [4.5, 1.75, 0.0], [F] * STEPS)  # the east wall's face is at x = 5.5
    table = (0, [3.5, 2.1, -math.pi / 2], [F] * STEPS)  # the table: r 0.3 at (3.5, 1.0)
    slide = (0, [2.0, 2.7, math.radians(30)], [F] * 4)  # 30 degrees into the north wall
    _, states = drive([east, table, slide])
    x = qpos(states, 0)[-1, 0]
    assert 5.5 - 0.2 - 0.03 <= x <= 5.5 - 0.2 + 0.03, x
    assert int(states.collisions[0, -1]) >= 3 and bool(states.collided[0, -1])
    free = np.asarray(states.free[0, -1])
    assert not free[F] and free[L] and free[R] and free[S]
    # the range sensor's middle ray (of 8 over 360 degrees) points ahead
    np.testing.assert_allclose(float(states.ranges[0, -1, 4]), 5.5 - x, atol=0.02)
    y = qpos(states, 1)[-1, 1]
    assert 1.0 + 0.3 + 0.2 - 0.03 <= y <= 1.0 + 0.3 + 0.2 + 0.03, y  # stopped by the table
    assert int(states.collisions[1, -1]) >= 1
    x, y, _ = qpos(states, 2)[3]
    assert x > 2.0 + 0.6 and y <= 3.0 - 0.2 + 0.03  # slid east along the wall
    assert int(states.collisions[2, 3]) >= 1
    # without sliding, a colliding action is undone
    _, undone = drive([(0, [5.15, 1.75, 0.0], [F])], no_slide)
    assert bool(undone.collided[0, 0])
    np.testing.assert_allclose(qpos(undone, 0)[0], [5.15, 1.75, 0.0], atol=1e-6)


def test_one_vmap_sweeps_scenes_and_robot_parameters():
    world, params = indoor()
    forward = jnp.asarray([0.25, 0.1, 0.3, 0.2], jnp.float32)
    swept = batched(params)
    swept = swept.replace(robot=swept.robot.replace(forward_m=forward))
    rows = [(0, [1.5, 1.75, 0.0], [F]), (1, [1.25, 1.25, 0.0], [F])] * 2
    poses = jnp.asarray([r[1] for r in rows], jnp.float32)
    goal = Goal(
        scene=jnp.asarray([r[0] for r in rows], jnp.int32),
        index=jnp.zeros(BATCH, jnp.int32),
        yaw=jnp.zeros(BATCH),
    )
    acts = jnp.full((BATCH, STEPS), S, jnp.int32).at[:, 0].set(F)
    out = rollout(world)(Start(pose=poses, goal=goal), goal, acts, swept)
    states, obs = out.states, out.obs
    moved = np.asarray(states.data.qpos[:, 0, 0] - poses[:, 0])
    np.testing.assert_allclose(moved, np.asarray(forward), atol=1e-4)
    assert not np.array_equal(np.asarray(obs[0]), np.asarray(obs[1]))  # two scenes
    assert not np.array_equal(np.asarray(obs[0, 0]), np.asarray(obs[0, 1]))  # front / back


def test_state_is_a_few_kb_and_holds_no_scene():
    world, params = indoor()
    start = Start(
        pose=jnp.zeros(3), goal=Goal(scene=jnp.int32(0), index=jnp.int32(0), yaw=jnp.float32(0))
    )
    leaves = jax.tree.leaves(jax.eval_shape(world.reset_to, start, params))
    size = sum(x.size * x.dtype.itemsize for x in leaves)
    assert size == world.state_bytes(params) and physics_bytes(world) <= size <= 4096
    grid = params.scenes.free.shape[1:]
    assert not any(x.shape[-2:] == grid for x in leaves), "a grid in the state"


def test_brax_wrappers():
    world, params = indoor()
    env = IndoorBraxEnv(world, params)
    wrapped = brax_training.AutoResetWrapper(brax_training.EpisodeWrapper(env, 3, 1))
    keys = jax.random.split(jax.random.key(0), 2)
    state = jax.jit(jax.vmap(wrapped.reset))(jax.vmap(jax.random.key_data)(keys))
    step = jax.jit(jax.vmap(wrapped.step))
    for _ in range(4):
        state = step(state, jnp.full((2,), FORWARD))
    assert state.obs.shape == (2, 2, 12, 12, 3) and state.obs.dtype == jnp.uint8
    assert np.isfinite(np.asarray(state.reward)).all()
    assert int(state.info["steps"].max()) <= 3  # the episode wrapper reset them


def test_appearance_randomisation():
    _, params = indoor()
    aug = randomize_appearance(jax.random.key(0), params)
    same = randomize_appearance(jax.random.key(0), params)
    chex.assert_trees_all_equal(aug, same)
    maps = params.scenes.maps.rgbp
    assert not np.array_equal(np.asarray(aug.scenes.maps.rgbp), np.asarray(maps))
    chex.assert_trees_all_close(
        randomize_appearance(jax.random.key(1), params, 0.0).lighting, params.lighting, atol=1e-6
    )


@dataclasses.dataclass(frozen=True)
class RandomAgent:
    """Random free moves (never STOP): with oracle stopping, a baseline of the thesis."""

    def init(self, params, goal_obs, key):
        return key

    def act(self, params, key, obs, free):
        key, sub = jax.random.split(key)
        moves = free.at[STOP].set(False)
        action = jax.random.categorical(sub, jnp.where(moves, 0.0, -jnp.inf))
        return action.astype(jnp.int32), key


def test_evaluate_an_agent_on_difficulty_bins():
    world, params = indoor()
    # the thesis's bins where the tiny scenes allow them; goals within 1 m succeed at once
    near = world.sample_episodes(jax.random.key(0), 4, params, 0.0, 0.9)
    bins = world.sample_difficulty(jax.random.key(1), 4, params)
    assert {"easy", "medium"} <= set(bins) and "very_hard" not in bins  # 5 m rooms
    easy, medium = bins["easy"], bins["medium"]
    with pytest.raises(ValueError, match=r"\[10.0, inf\]"):
        world.sample_episodes(jax.random.key(3), 4, params, 10.0, None)
    starts, goals = jax.tree.map(lambda *x: jnp.concatenate(x), near, easy, medium)
    evaluate = navigate.make_evaluate(world, RandomAgent(), max_steps=6, oracle_stop=True)
    rec = evaluate(params, None, starts, goals, jax.random.key(4))
    shortest = np.asarray(rec.shortest)
    assert (shortest[:4] <= 0.9 + 1e-4).all()
    assert ((shortest[4:8] >= 1.5 - 1e-4) & (shortest[4:8] <= 3.0 + 1e-4)).all()
    assert ((shortest[8:] >= 3.0 - 1e-4) & (shortest[8:] <= 5.0 + 1e-4)).all()
    assert np.asarray(rec.success[:4]).all() and (np.asarray(rec.path_length[:4]) == 0).all()
    assert not np.asarray(rec.success[8:]).any()  # 6 random moves cannot cover 3 m
    assert (np.asarray(rec.path_length) <= 0.25 * 6 + 1e-4).all()
    summary = metrics.summarize(rec)
    assert 1 / 3 <= summary["sr"] < 1 and np.isfinite(summary["spl"])


def test_geodesic_reads_a_robot_off_the_free_space_at_the_nearest_free_cell():
    world, params = indoor()
    sc = params.scenes
    scene, index = 1, 0  # the L-shaped room: a block of wall cells far from its free space
    goal = Goal(scene=jnp.int32(scene), index=jnp.int32(index), yaw=jnp.float32(0))
    origin, cell = sc.origin[scene], sc.cell[scene]
    field = np.asarray(sc.goals.field[scene, index])
    free = np.asarray(sc.free[scene])
    centre = lambda rc: np.asarray(origin) + (np.asarray(rc)[::-1] + 0.5) * float(cell)  # noqa: E731
    anywhere = jax.jit(lambda xy: episodes.distance_anywhere(sc.goals, goal, origin, cell, xy))
    plain = jax.jit(lambda xy: episodes.distance(sc.goals.field, goal, origin, cell, xy))
    # in the wall block, two cells from any free cell: all 9 cells around are unreachable
    deep = (1, 8)
    xy = jnp.asarray(centre(deep), jnp.float32)
    assert not free[deep] and np.isinf(plain(xy))
    cells = np.argwhere(free)
    gap = np.hypot(*(cells - np.asarray(deep)).T)
    assert (gap == gap.min()).sum() == 1  # one nearest free cell: no tie to break
    near = tuple(cells[np.argmin(gap)])
    want = field[near] + np.hypot(*(centre(near) - centre(deep)))
    np.testing.assert_allclose(anywhere(xy), want, rtol=1e-5)
    # off the grid too
    out = jnp.asarray(centre((0, 0)) - 2.0, jnp.float32)
    assert np.isinf(plain(out)) and np.isfinite(anywhere(out))
    # wherever the plain lookup is finite, the same value
    for rc in map(tuple, np.argwhere(np.isfinite(field) | ~free)[::3]):
        xy = jnp.asarray(centre(rc), jnp.float32)
        if np.isfinite(plain(xy)):
            assert anywhere(xy) == plain(xy)
