"""view_warp: camera turns are exact homographies (checked on an analytic panorama), a move's
zoom is a guess; on the indoor world the warped views are nearer the rendered next views than
the current ones are."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax import augment, view_warp
from sims.indoor import (
    FORWARD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    STOP,
    IndoorConfig,
    build_scene,
    make_indoor,
    parse_text_grid,
)
from sims.render import RenderConfig
from tests.world_cases import ROOM, TABLE

pytestmark = pytest.mark.usefixtures("allow_rank_promotion")  # MJX promotes ranks

TURN = math.radians(15)
MOTIONS = ((0.0, 0.0), (0.25, 0.0), (0.0, TURN), (0.0, -TURN))  # STOP, FORWARD, LEFT, RIGHT


def tangents(hw, hfov_deg):
    """(u, v) (H, W): tangents of each pixel's ray, right and up, as ``sims.render.columns``."""
    h, w = hw
    tan_x = math.tan(math.radians(hfov_deg) / 2)
    u = (2 * (np.arange(w) + 0.5) / w - 1) * tan_x
    v = (1 - 2 * (np.arange(h) + 0.5) / h) * tan_x * h / w
    return np.meshgrid(u, v)


def panorama(hw, hfov_deg, turned=0.0):
    """(H, W, 1) float image of a smooth pattern fixed in the world, by each pixel's azimuth
    and elevation, from a camera turned ``turned`` radians left of the pattern's frame."""
    uu, vv = tangents(hw, hfov_deg)
    azimuth = np.arctan(uu) - turned  # right of the pattern's axis
    elevation = np.arctan2(vv, np.sqrt(1 + uu**2))
    image = 0.5 + 0.25 * np.sin(5 * azimuth) + 0.2 * np.cos(4 * elevation + azimuth)
    return jnp.asarray(image[..., None], jnp.float32)


def seen_before(hw, hfov_deg, turned, margin=1.5):
    """(H, W) bool: the pixels of the turned view whose ray the view before saw, ``margin``
    pixels inside its border (the rest turns in from outside: the warp repeats the edge)."""
    uu, vv = tangents(hw, hfov_deg)
    u0 = np.tan(np.arctan(uu) - turned)  # the same ray before the turn: azimuth shifts,
    v0 = vv * np.sqrt(1 + u0**2) / np.sqrt(1 + uu**2)  # elevation stays
    tan_x = math.tan(math.radians(hfov_deg) / 2)
    px, py = tan_x * (1 - 2 * margin / hw[1]), tan_x * hw[0] / hw[1] * (1 - 2 * margin / hw[0])
    return (np.abs(u0) < px) & (np.abs(v0) < py)


def test_a_turn_is_the_exact_homography_of_the_camera():
    hw, fov = (48, 64), 90.0
    config = view_warp.ViewWarpConfig(fov, (0.0,), MOTIONS)
    views = view_warp.next_views(panorama(hw, fov)[None], config)[:, 0]
    for action, turned in ((ROTATE_LEFT, TURN), (ROTATE_RIGHT, -TURN)):
        want, inside = panorama(hw, fov, turned), seen_before(hw, fov, turned)
        assert 0.6 < inside.mean() < 0.9  # a band turns in, the rest is checked
        err = np.abs(np.asarray(views[action] - want))[..., 0][inside]
        assert err.max() < 0.01, (action, err.max())
        assert np.abs(np.asarray(panorama(hw, fov) - want))[..., 0][inside].mean() > 0.1  # moved
    np.testing.assert_allclose(views[STOP], panorama(hw, fov), atol=1e-5)


def test_left_then_right_is_the_identity_and_the_third_row_divides():
    hw = (16, 20)
    left = view_warp.motion_matrix(hw, 70.0, jnp.zeros(()), jnp.asarray(TURN))
    right = view_warp.motion_matrix(hw, 70.0, jnp.zeros(()), jnp.asarray(-TURN))
    both = left @ right
    np.testing.assert_allclose(both / both[2, 2], np.eye(3), atol=1e-5)
    assert abs(float(left[2, 1])) > 1e-3  # a turn is projective, not affine
    image = jax.random.uniform(jax.random.key(0), (*hw, 3))
    scaled, _ = augment.warp(image, 3.0 * jnp.eye(3), hw)  # homogeneous: same map
    np.testing.assert_allclose(scaled, image, atol=1e-6)


def test_edge_fill_repeats_the_border():
    image = jnp.arange(12.0).reshape(3, 4, 1) / 12
    shift = jnp.array([[1.0, 0, 0], [0, 1, 2.0], [0, 0, 1]])  # source col = out col + 2
    out, _ = augment.warp(image, shift, (3, 4), fill=None)
    np.testing.assert_allclose(out[:, 2:, 0], np.repeat(image[:, 3:, 0], 2, axis=1), atol=1e-6)
    zero, _ = augment.warp(image, shift, (3, 4))
    np.testing.assert_allclose(zero[:, 3, 0], 0.0)


def test_a_moving_camera_sees_what_its_warp_guesses():
    # 32 x 32 as the quick preset: at 12 x 12 a 0.25 m move shifts less than the resampling blurs
    scenes = [build_scene(parse_text_grid(ROOM, 0.5, name="room"), [TABLE])]
    config = IndoorConfig(image=RenderConfig(height=32, width=32), num_range_rays=8, goal_pool=8)
    world, params = make_indoor(scenes, config)
    config = view_warp.ViewWarpConfig(
        world.config.image.hfov_deg, (0.0, math.pi), MOTIONS, depth=2.0
    )
    scene = jnp.int32(0)
    poses = jnp.asarray([[1.5, 1.75, 0.0], [2.0, 1.5, 1.0], [1.25, 2.0, -2.0], [2.5, 2.25, 2.5]])

    @jax.jit
    def errors(pose):
        now = world.render_pose(pose, scene, params)
        yaw = pose[2]
        after = {
            FORWARD: pose + jnp.array([0.25 * jnp.cos(yaw), 0.25 * jnp.sin(yaw), 0.0]),
            ROTATE_LEFT: pose + jnp.array([0.0, 0.0, TURN]),
            ROTATE_RIGHT: pose - jnp.array([0.0, 0.0, TURN]),
        }
        guessed = view_warp.next_views(now, config)
        f = lambda x: x.astype(jnp.float32)  # noqa: E731
        out = {}
        for a, p in after.items():
            seen = f(world.render_pose(p, scene, params))
            out[a] = (jnp.mean((f(now) - seen) ** 2), jnp.mean((f(guessed[a]) - seen) ** 2))
        return out

    found = [errors(pose) for pose in poses]
    for a in (ROTATE_LEFT, ROTATE_RIGHT):  # exact but for the band turning in: at every pose
        for pose, e in zip(poses, found, strict=True):
            stay, warp = (float(v) for v in e[a])
            assert warp < 0.5 * stay, (pose, a, stay, warp)
    # a move's zoom assumes one depth: wrong where the walls are nearer or farther than it
    # (at the first pose the front wall is 4 m off, the back 1 m), right on average
    stay, warp = (np.mean([float(e[FORWARD][i]) for e in found]) for i in (0, 1))
    assert warp < 0.6 * stay, (stay, warp)


def test_bad_configs_and_shapes_are_refused():
    with pytest.raises(ValueError, match="hfov_deg"):
        view_warp.ViewWarpConfig(180.0, (0.0,), MOTIONS)
    with pytest.raises(ValueError, match="depth must exceed"):
        view_warp.ViewWarpConfig(90.0, (0.0,), MOTIONS, depth=0.2)
    with pytest.raises(ValueError, match="pairs"):
        view_warp.ViewWarpConfig(90.0, (0.0,), ((0.0, 0.0, 1.0),))
    config = view_warp.ViewWarpConfig(90.0, (0.0, math.pi), MOTIONS)
    with pytest.raises(ValueError, match=r"\(K=2, H, W, C\)"):
        view_warp.next_views(jnp.zeros((1, 8, 8, 3), jnp.uint8), config)


def test_warp_check_tool_on_the_tiny_preset(tmp_path):
    from experiments import indoor_warp_check

    argv = ["--preset", "tiny", "--out", str(tmp_path), "--episodes", "2", "--depth", "1", "3"]
    assert indoor_warp_check.main(argv) == 0
    rows = json.loads((tmp_path / "warp_check.json").read_text())["rows"]
    assert {r["action"] for r in rows} == {"FORWARD", "ROTATE_LEFT", "ROTATE_RIGHT"}
    for r in rows:
        assert r["starts"] == 8 and r["mse_current"] > 0  # two scenes' 4 bins of 2
        assert all(np.isfinite(r[k]) for k in ("mse_warp_depth_1", "mse_warp_depth_3"))
        if r["action"] != "FORWARD":  # a turn's homography is exact but for the band
            assert r["mse_warp_depth_1"] == r["mse_warp_depth_3"] < r["mse_current"]
    assert (tmp_path / "warp_check.md").read_text().startswith("# view_warp")
