"""Eq. 3.2.2 steering, patch labels, and the HSV + lane-filter baseline pieces (no simulator)."""

import colorsys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax.duckieformer import SteeringConfig, class_weights, patch_labels, steering_matrix
from o4a_jax.duckieformer import command as command_eq
from o4a_jax.duckieformer import navigation_mask as navigation_mask_eq
from o4a_jax.duckieformer import steer as steer_eq
from o4a_jax.duckieformer.hsv import CameraModel, ground_points, rgb_to_hsv
from o4a_jax.duckieformer.lane_filter import (
    LaneFilterConfig,
    estimate,
    init_belief,
    predict,
    update,
)

NAMES = ("background", "yellow", "white", "duckiebot", "sign", "duckie", "obstacle")
YELLOW, WHITE = 1, 2


def test_steering_repels_from_the_heavier_side():
    steer = jax.jit(steer_eq)
    config = SteeringConfig.authors("lane_following", NAMES)
    mask = np.zeros((30, 40), np.int32)
    left = mask.copy()
    left[-8:, :5] = WHITE
    assert float(steer(0.0, jnp.asarray(left), config)) < 0  # line on the left: turn right
    right = mask.copy()
    right[-8:, -5:] = WHITE
    assert float(steer(0.0, jnp.asarray(right), config)) > 0
    both = left | right
    assert float(steer(0.0, jnp.asarray(both), config)) == pytest.approx(0.0, abs=1e-6)
    top_only = mask.copy()
    top_only[:5, :5] = WHITE  # above the band: ignored
    assert float(steer(0.3, jnp.asarray(top_only), config)) == 0.0  # memory 0: the node's law
    integrating = SteeringConfig.authors("lane_following", NAMES, memory=1.0)
    assert float(steer(0.3, jnp.asarray(top_only), integrating)) == pytest.approx(0.3)
    heavy = mask.copy()
    heavy[-12:, :20] = YELLOW
    strong = SteeringConfig.authors("lane_following", NAMES, gamma=1000.0)
    assert float(steer(0.0, jnp.asarray(heavy), strong)) == -strong.omega_max  # clipped


def test_class_weights_by_name_and_probabilities_match_ids():
    command, navigation_mask = jax.jit(command_eq), jax.jit(navigation_mask_eq, static_argnums=1)
    avoid = class_weights("obstacle_avoidance", NAMES)
    assert avoid[YELLOW] == 0.0 and avoid[WHITE] == 1.5 and avoid[NAMES.index("duckie")] == 2.0
    assert class_weights("lane_following", ("white", "grass")) == (1.5, 0.0)
    assert class_weights("lane_following", NAMES, {"yellow": 2.0})[YELLOW] == 2.0
    key = jax.random.key(0)
    ids = jax.random.randint(key, (6, 8), 0, 7)
    probs = jax.nn.one_hot(ids, 7)
    w = class_weights("lane_following", NAMES)
    np.testing.assert_allclose(navigation_mask(ids, w), navigation_mask(probs, w))
    config = SteeringConfig.authors("lane_following", NAMES)
    np.testing.assert_allclose(command(0.0, ids, config), command(0.0, probs, config), atol=1e-6)
    assert float(command(0.0, ids, config)[0]) == config.speed
    with pytest.raises(ValueError, match="unknown task"):
        class_weights("parking", NAMES)
    with pytest.raises(ValueError, match="unknown class 'hand'"):
        class_weights("lane_following", NAMES, {"hand": 1.0})


def test_steering_matrix_profiles_and_a_sweep_in_one_vmap():
    flat = SteeringConfig.authors("lane_following", NAMES, band=0.5)
    u = np.asarray(steering_matrix(8, 10, flat))
    assert (u[:4] == 0).all() and (u[4:, :5] == 1).all() and (u[4:, 5:] == -1).all()
    shaped = SteeringConfig.authors(
        "lane_following", NAMES, band=0.5, column_power=1.0, row_power=1.0
    )
    v = np.asarray(steering_matrix(8, 10, shaped))
    assert v[7, 4] > v[7, 0] > 0 > v[7, 9] > v[7, 5]  # heavier towards the centre column
    assert v[7, 4] > v[4, 4] > 0  # and towards the bottom row
    # a stack of configs is a pytree: one vmap evaluates every gain
    mask = np.zeros((8, 10), np.int32)
    mask[-2:, :2] = WHITE
    gains = jnp.array([1.0, 2.0, 4.0])
    stack = jax.tree.map(lambda a: jnp.broadcast_to(a, (3,) + jnp.shape(a)), flat).replace(
        gamma=gains
    )
    out = jax.jit(jax.vmap(lambda c: steer_eq(0.0, jnp.asarray(mask), c)))(stack)
    np.testing.assert_allclose(np.asarray(out) / np.asarray(out)[0], [1.0, 2.0, 4.0], rtol=1e-6)


def test_patch_labels_nearest_neighbour():
    label = jnp.arange(48 * 64).reshape(48, 64)
    patches = patch_labels(label, 8)
    assert patches.shape == (6, 8)
    assert int(patches[1, 2]) == int(label[8, 16])


def test_rgb_to_hsv_matches_colorsys():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    hsv = np.asarray(rgb_to_hsv(jnp.asarray(rgb)))
    for (r, g, b), (h, s, v) in zip(rgb, hsv, strict=True):
        eh, es, ev = colorsys.rgb_to_hsv(r / 255, g / 255, b / 255)
        assert v == pytest.approx(ev * 255, abs=1e-3)
        assert s == pytest.approx(es * 255, abs=1e-2)
        if es > 0:
            assert min(abs(h - eh * 180), 180 - abs(h - eh * 180)) < 0.05


def test_ground_projection_of_the_image_centre():
    cam = CameraModel()
    # the optical axis (image centre) meets the ground at height / tan(pitch) ahead of the camera
    h, w = 120, 160
    point, below = ground_points(jnp.float32(h / 2 - 0.5), jnp.float32(w / 2 - 0.5), (h, w), cam)
    expect = cam.forward + cam.height / np.tan(np.radians(cam.pitch_deg))
    assert bool(below)
    np.testing.assert_allclose(point, [expect, 0.0], atol=1e-4)
    _, above = ground_points(jnp.float32(0.0), jnp.float32(80.0), (h, w), cam)
    assert not bool(above)  # the top row sees the sky


def test_lane_filter_follows_its_votes():
    config = LaneFilterConfig()
    state = init_belief(config)
    assert float(jnp.sum(state.belief)) == pytest.approx(1.0, abs=1e-5)
    nd, nphi = config.shape
    hist = jnp.zeros((nd, nphi)).at[22, 17].set(50.0)  # d = 0.15, phi = 0.25
    belief = state.belief
    step = jax.jit(lambda b: update(predict(state.replace(belief=b), config), hist, config))
    for _ in range(4):
        belief = step(belief)
    d, phi = (float(x) for x in estimate(belief, config))
    assert d == pytest.approx(0.15, abs=0.021) and phi == pytest.approx(0.25, abs=0.11)
    # no votes: the belief is only predicted
    moved = state.replace(command=jnp.array([0.25, 2.0]))
    out = jax.jit(lambda s: update(predict(s, config), jnp.zeros((nd, nphi)), config))(moved)
    assert float(estimate(out, config)[1]) > 0.0  # turning left moves phi up


def test_the_segmenter_predicts_the_worlds_classes():
    from o4a_jax.duckieformer.segmentation import SegmenterConfig
    from sims.duckietown.labels import NUM_CLASSES

    assert SegmenterConfig().num_classes == NUM_CLASSES


def _avoiding(**overrides):
    """The authors' obstacle-avoidance weights with obstacles and the yellow divider named."""
    from o4a_jax.duckieformer.controller import (
        DIVIDER_CLASSES,
        OBSTACLE_CLASSES,
        class_indicator,
    )

    roles = dict(
        obstacles=class_indicator(OBSTACLE_CLASSES, NAMES),
        divider=class_indicator(DIVIDER_CLASSES, NAMES),
    )
    return SteeringConfig.authors("obstacle_avoidance", NAMES, **{**roles, **overrides})


def test_the_lane_divider_is_the_line_through_the_yellow_cells():
    from o4a_jax.duckieformer.controller import lane_divider

    config = _avoiding()
    mask = np.zeros((30, 40), np.int32)
    rows = np.arange(10, 30)
    cols = (30 - rows // 2).astype(int)  # a slanted line, further right at the top
    mask[rows, cols] = YELLOW
    x = np.asarray(jax.jit(lane_divider)(jnp.asarray(mask), config))
    expect = (cols + 0.5) / 40 * 2 - 1
    np.testing.assert_allclose(x[rows], expect, atol=0.03)
    probs = jax.nn.one_hot(mask, 7)
    np.testing.assert_allclose(lane_divider(probs, config), x, atol=1e-5)
    few = np.zeros((30, 40), np.int32)
    few[-1, 5] = YELLOW  # one cell: under divider_min, the centre column
    assert (np.asarray(lane_divider(jnp.asarray(few), config)) == 0).all()


def test_obstacles_are_pushed_across_the_divider_and_felt_from_further_away():
    steer = jax.jit(steer_eq)
    duckie = NAMES.index("duckie")
    mask = np.zeros((30, 40), np.int32)
    mask[12:30, 34] = YELLOW  # the divider on the right: the robot has drifted into the left lane
    mask[-4:, 30:34] = duckie  # right of the image's centre, left of the divider
    centre, divided = _avoiding(), _avoiding(divider_split=1.0)
    plain = SteeringConfig.authors("obstacle_avoidance", NAMES)
    m = jnp.asarray(mask)
    assert float(steer(0.0, m, centre)) == pytest.approx(float(steer(0.0, m, plain)))  # Eq. 3.2.2
    assert float(steer(0.0, m, centre)) > 0  # the centre split turns left, across the divider
    assert float(steer(0.0, m, divided)) < 0  # the divider split turns right, into the free lane
    half = float(steer(0.0, m, _avoiding(divider_split=0.5)))  # splits at x = 0.36: turns left
    assert half > 0
    probs = jax.nn.one_hot(m, 7)
    assert float(steer(0.0, probs, divided)) == pytest.approx(float(steer(0.0, m, divided)))
    far = np.zeros((30, 40), np.int32)
    far[14:16, 5:9] = duckie  # above the bottom 3/8 of the rows
    f = jnp.asarray(far)
    assert float(steer(0.0, f, divided)) == 0.0
    reach = _avoiding(divider_split=1.0, obstacle_band=0.6)
    assert float(steer(0.0, f, reach)) < 0  # no divider seen: split at the centre, turn right
    lines = np.zeros((30, 40), np.int32)
    lines[14:16, 5:9] = WHITE  # lines keep the band of U
    assert float(steer(0.0, jnp.asarray(lines), reach)) == 0.0
    with pytest.raises(ValueError, match="obstacle_band"):
        _avoiding(obstacle_band=1.5)
