"""The indoor environment: exact discrete moves, walls, sensors, brax wrappers, vmap over scenes."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training

from sims.indoor import (
    FORWARD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    STOP,
    IndoorConfig,
    IndoorEnv,
    build_scene,
    parse_text_grid,
    randomize_appearance,
)
from sims.render import RenderConfig

pytestmark = pytest.mark.usefixtures("allow_rank_promotion")  # MJX promotes ranks

ROOM = """
############
#..........#
#..........#
#..........#
#..........#
#..........#
############
"""  # 12 x 7 cells of 0.5 m: free x in [0.5, 5.5], y in [0.5, 3.0]

ROOM_L = """
##########
#........#
#...######
#...######
##########
"""


@pytest.fixture(scope="module")
def env():
    scenes = [
        build_scene(parse_text_grid(ROOM, 0.5, name="room")),
        build_scene(parse_text_grid(ROOM_L, 0.5, name="l"), seed=1),
    ]
    config = IndoorConfig(image=RenderConfig(height=16, width=16, max_dist=30.0), num_range_rays=8)
    return IndoorEnv(scenes, config)


@pytest.fixture(scope="module")
def fns(env):
    return {
        "reset_to": jax.jit(env.reset_to),
        "step": jax.jit(env.step),
        "reset": jax.jit(jax.vmap(env.reset)),
    }


def _start(env, fns, pose, params=None):
    params = env.default_params() if params is None else params
    goal = jnp.array([5.0, 2.5, 0.0])
    return fns["reset_to"](jax.random.key(0), params, jnp.asarray(pose, jnp.float32), goal)


def test_forward_and_rotate_are_exact_in_open_space(env, fns):
    state = _start(env, fns, [1.5, 1.75, 0.0])
    x, y, yaw = 1.5, 1.75, 0.0
    for action in [FORWARD, ROTATE_LEFT, FORWARD, ROTATE_RIGHT, ROTATE_RIGHT, FORWARD, STOP]:
        state = fns["step"](state, action)
        if action == FORWARD:
            x, y = x + 0.25 * math.cos(yaw), y + 0.25 * math.sin(yaw)
        yaw += {ROTATE_LEFT: 1, ROTATE_RIGHT: -1}.get(action, 0) * math.radians(15)
        qpos = np.asarray(state.pipeline_state.data.qpos)
        np.testing.assert_allclose(qpos, [x, y, yaw], atol=2e-5)
    assert int(state.pipeline_state.collisions) == 0
    assert float(state.done) == 1.0  # STOP ends the episode
    np.testing.assert_allclose(float(state.pipeline_state.path_length), 0.75, atol=1e-4)


def test_driving_into_a_wall_stops_and_counts(env, fns):
    state = _start(env, fns, [4.5, 1.75, 0.0])  # the wall's face is at x = 5.5
    for _ in range(8):
        state = fns["step"](state, FORWARD)
    ps = state.pipeline_state
    x = float(ps.data.qpos[0])
    assert 5.5 - 0.2 - 0.03 <= x <= 5.5 - 0.2 + 0.03, x
    assert int(ps.collisions) >= 3
    assert bool(ps.collided)
    assert not bool(ps.free_actions[FORWARD]) and bool(ps.free_actions[ROTATE_LEFT])
    # the range sensor's first ray points backwards (360 degrees fan), the middle one ahead
    np.testing.assert_allclose(float(ps.ranges[4]), 5.5 - x, atol=0.02)


def test_no_sliding_undoes_colliding_moves(env, fns):
    params = env.default_params()
    params = params.replace(robot=params.robot.replace(allow_sliding=jnp.bool_(False)))
    state = _start(env, fns, [5.15, 1.75, 0.0], params)
    before = np.asarray(state.pipeline_state.data.qpos)
    state = fns["step"](state, FORWARD)
    assert bool(state.pipeline_state.collided)
    np.testing.assert_allclose(np.asarray(state.pipeline_state.data.qpos), before, atol=1e-6)


def test_sliding_along_a_wall(env, fns):
    # heading 30 degrees into the north wall (face at y = 3.0): the robot keeps moving east
    state = _start(env, fns, [2.0, 2.7, math.radians(30)])
    for _ in range(4):
        state = fns["step"](state, FORWARD)
    x, y, _ = np.asarray(state.pipeline_state.data.qpos)
    assert x > 2.0 + 0.6 and y <= 3.0 - 0.2 + 0.03
    assert int(state.pipeline_state.collisions) >= 1


def test_reset_over_scenes_is_deterministic(env, fns):
    params = env.stacked_params()  # two scenes of different sizes, padded to one layout
    keys = jax.random.split(jax.random.key(3), 2)
    s1, s2 = fns["reset"](keys, params), fns["reset"](keys, params)
    s3 = fns["reset"](jax.random.split(jax.random.key(4), 2), params)
    chex.assert_trees_all_equal(s1.obs, s2.obs)
    assert s1.obs.shape == (2, 2, 16, 16, 3) and s1.obs.dtype == jnp.uint8
    assert not np.array_equal(
        np.asarray(s1.pipeline_state.data.qpos), np.asarray(s3.pipeline_state.data.qpos)
    )
    assert np.isfinite(np.asarray(s1.metrics["geodesic"])).all()
    assert not np.array_equal(np.asarray(s1.obs[0]), np.asarray(s1.obs[1]))  # two scenes
    assert not np.array_equal(np.asarray(s1.obs[0, 0]), np.asarray(s1.obs[0, 1]))  # front/back
    goal_view = jax.jit(jax.vmap(env.goal_observation))(s1)
    assert goal_view.shape == (2, 2, 16, 16, 3)


def test_brax_wrappers(env):
    wrapped = brax_training.AutoResetWrapper(brax_training.EpisodeWrapper(env, 4, 1))
    keys = jax.random.split(jax.random.key(0), 3)
    state = jax.jit(jax.vmap(wrapped.reset))(jax.vmap(jax.random.key_data)(keys))
    step = jax.jit(jax.vmap(wrapped.step))
    for _ in range(5):
        state = step(state, jnp.full((3,), FORWARD))
    assert state.obs.shape == (3, 2, 16, 16, 3)
    assert np.isfinite(np.asarray(state.reward)).all()
    assert int(state.info["steps"].max()) <= 4  # the episode wrapper reset them


def test_appearance_randomisation(env):
    params = env.default_params()
    aug = randomize_appearance(jax.random.key(0), params)
    same = randomize_appearance(jax.random.key(0), params)
    chex.assert_trees_all_equal(aug, same)
    assert not np.array_equal(np.asarray(aug.scene.maps.rgbp), np.asarray(params.scene.maps.rgbp))
    chex.assert_trees_all_close(
        randomize_appearance(jax.random.key(1), params, 0.0).lighting, params.lighting, atol=1e-6
    )


def test_velocity_interface(env, fns):
    state = _start(env, fns, [1.5, 1.75, 0.0])
    state = jax.jit(env.step_velocity)(state, jnp.array([0.5, 0.0]))
    np.testing.assert_allclose(
        float(state.pipeline_state.data.qpos[0]), 1.5 + 0.5 * env.dt, atol=1e-5
    )
