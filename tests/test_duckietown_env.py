"""The Duckietown world: camera geometry, exact labels, lane geometry, infractions, closed loop."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax.duckieformer import DUCKIE, WHITE, YELLOW, SteeringConfig, patch_labels
from o4a_jax.duckieformer.hsv import detect_edges
from o4a_jax.duckieformer.lane_filter import LaneFilterConfig, init_belief, lane_following_step
from sims.duckietown import (
    DuckiebotSpec,
    DuckietownConfig,
    DuckietownEnv,
    collides,
    duckiebot_camera,
    image_size,
    lane_pose,
    lane_status,
)
from sims.duckietown.evaluate import (
    DriveConfig,
    DriveController,
    make_drive,
    oracle_controller,
    summarize,
)
from sims.render import render


@pytest.fixture(autouse=True)
def _mjx_allows_rank_promotion():
    # MJX's own kinematics (mjx/_src/smooth.py) rely on rank promotion
    with jax.numpy_rank_promotion("allow"):
        yield


@pytest.fixture(scope="module")
def small_env():
    return DuckietownEnv("small_loop", DuckietownConfig(height=24, width=32))


def test_image_sizes_and_fov():
    assert image_size("480p") == (480, 640) and image_size(240) == (240, 320)
    bot = DuckiebotSpec()
    hfov = bot.hfov_deg(480, 640)
    assert math.tan(math.radians(hfov / 2)) == pytest.approx(math.tan(math.radians(37.5)) * 4 / 3)


def test_camera_pose_and_depth_match_geometry(small_env):
    bot = DuckiebotSpec()
    env = small_env
    pose = jnp.array([1.0, 0.5, 0.3])
    pos, mat = duckiebot_camera(pose, bot)
    np.testing.assert_allclose(
        pos, [1 + 0.066 * np.cos(0.3), 0.5 + 0.066 * np.sin(0.3), 0.108], atol=1e-6
    )
    np.testing.assert_allclose(mat.T @ mat, np.eye(3), atol=1e-6)
    forward = -np.asarray(mat[:, 2])
    assert np.degrees(np.arcsin(-forward[2])) == pytest.approx(19.15, abs=1e-4)
    # the optical axis (the centre pixel of an odd-sized image) meets the ground h / sin(pitch)
    # away
    cfg = dataclasses.replace(env.duck_config.image, height=25, width=33, depth=True)

    view = env.world.render_scene(0, env.params)
    frame_depth = jax.jit(lambda: render(view, pos, mat, cfg).depth)()
    expect = 0.108 / np.sin(np.radians(19.15))
    assert float(frame_depth[12, 16]) == pytest.approx(expect, rel=1e-4)


def test_labels_on_a_straight(small_env):
    env = small_env
    state = jax.jit(env.lane_start)(1.5, 1.0)  # heading south
    frame = jax.jit(env.world.camera)(state, env.params)
    assert frame.rgb.shape == (24, 32, 3) and frame.rgb.dtype == jnp.uint8
    label = np.asarray(frame.label)
    cols_yellow = np.nonzero((label == YELLOW).any(0))[0]
    cols_white = np.nonzero((label == WHITE).any(0))[0]
    assert cols_yellow.size and cols_white.size
    assert cols_yellow.mean() < 16 < cols_white.mean()  # yellow on the left, white on the right
    # exact: a white-labelled pixel is rendered white, a yellow one yellow
    rgb = np.asarray(frame.rgb).astype(int)
    assert (rgb[label == WHITE].min(1) > 150).all()
    yellow = rgb[label == YELLOW]
    assert (yellow[:, 0] > 150).all() and (yellow[:, 2] < 60).all()
    assert patch_labels(frame.label, 8).shape == (3, 4)
    assert jax.eval_shape(env.world.observe, state, env.params).shape == (1, 24, 32, 3)


def test_objects_are_labelled():
    env = DuckietownEnv("loop_obstacles", DuckietownConfig(height=48, width=64))
    duck = next(o for o in env.town.tmap.objects if o.name == "duckie1")
    pose = jnp.array([duck.x + 0.25, duck.y, math.pi])  # facing the duckie from 25 cm
    label = np.asarray(jax.jit(env.world.camera_at)(pose, 0, env.params).label)
    assert (label == DUCKIE).sum() > 10
    assert bool(
        collides(env.town.footprints, jnp.array([duck.x + 0.05, duck.y, 0.0]), (0.18, 0.15))
    )
    assert not bool(collides(env.town.footprints, pose, (0.18, 0.15)))


def test_lane_geometry_round_trip(small_env):
    geo = small_env.lanes
    for progress in (0.3, 1.5, 4.7, 7.9):
        for direction in (1.0, -1.0):
            pose = lane_pose(geo, progress, direction, 0.03)
            st = lane_status(geo, pose, direction)
            assert float(st.d) == pytest.approx(0.03, abs=1e-4)
            assert float(st.phi) == pytest.approx(0.0, abs=1e-4)
            assert float(st.progress) == pytest.approx(progress, abs=1e-3)
            assert bool(st.on_road) and not bool(st.over_white) and not bool(st.over_yellow)
    # wheels reach the yellow line, then the white line
    assert bool(lane_status(geo, lane_pose(geo, 1.5, 1.0, 0.07), 1.0).over_yellow)
    assert bool(lane_status(geo, lane_pose(geo, 1.5, 1.0, -0.07), 1.0).over_white)
    off = lane_status(geo, lane_pose(geo, 1.5, 1.0, -0.35), 1.0)
    assert not bool(off.on_road)


def test_hsv_detects_both_lines_and_estimates_offset():
    env = DuckietownEnv("small_loop", DuckietownConfig(height=120, width=160))
    world, params = env.world, env.params
    config = LaneFilterConfig(dt=env.duck_config.dt)

    @jax.jit
    def detect(lateral):
        frame = world.camera_at(lane_pose(env.lanes, 1.5, 1.0, lateral), 0, params)
        seg = detect_edges(frame.rgb, config.detector)
        _, _, d_phi = lane_following_step(init_belief(config), frame.rgb, config)
        return seg.white.sum(), seg.yellow.sum(), d_phi[0]

    est = []
    for lateral in (-0.05, 0.05):
        n_white, n_yellow, d = detect(jnp.float32(lateral))
        assert int(n_white) > 20 and int(n_yellow) > 20
        est.append(float(d))
    assert est[0] < -0.02 and est[1] > 0.02


def test_closed_loop_oracle_and_a_bad_controller(small_env):
    env = small_env
    config = DriveConfig(outer_loops=1, inner_loops=1, robots=1, step_margin=1.2)
    steering = SteeringConfig.for_task("lane_following")
    counters, target, direction = jax.jit(make_drive(env, oracle_controller(steering), config))(
        jax.random.key(0)
    )
    rows = summarize(counters, target, direction, env.lanes.num_tiles)
    assert [r["lane"] for r in rows] == ["outer", "inner"]
    assert all(r["major"] == 0 and r["completed"] == 1 for r in rows), rows
    # circling on the spot at full speed leaves the road: major infractions, resets
    circle = DriveController(
        init=lambda: jnp.float32(0.0), act=lambda s, f: (jnp.array([0.25, 1.0]), s)
    )
    bad = jax.jit(make_drive(env, circle, config, steps=200))(jax.random.key(0))[0]
    assert int(bad.major.sum()) > 0 and int(bad.minor.sum()) > 0
