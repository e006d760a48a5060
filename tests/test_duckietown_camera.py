"""The Duckiebot camera over a town: exact labels, strides, the wide-angle lens, realistic looks,
culling, labelled frame batches, markings at their real widths."""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax.duckieformer.hsv import undistort_points
from sims.duckietown.appearance import flat_look, sample_look
from sims.duckietown.camera import (
    DUCKIEBOT_LENS,
    CameraConfig,
    camera_rays,
    cull_geoms,
    distort,
    project,
    render_frame,
    undistort,
)
from sims.duckietown.frames import frame_sampler
from sims.duckietown.labels import BACKGROUND, DUCKIE, OBSTACLE, WHITE, YELLOW
from sims.duckietown.maps import ROAD_KINDS, MapWarning, load_map, parse_map
from sims.duckietown.road import (
    PAINT_INK,
    PAINT_MAT,
    PAINT_WHITE,
    PAINT_YELLOW,
    RoadSpec,
    floor_tags,
    paint_at,
    tile_grid,
)
from sims.duckietown.routes import LaneWidths, build_route, default_routes, route_pose
from sims.duckietown.town import build_town, stack_towns
from sims.render.raycast import cast_rays

SMALL = CameraConfig(48, 64, cull=6)
REAL = CameraConfig(48, 64, realistic=True, cull=6)
render = jax.jit(render_frame, static_argnames=("config", "road"))


@pytest.fixture(scope="module")
def obstacles():
    tmap = load_map("loop_obstacles")
    lanes = default_routes(tmap)
    route = build_route(tmap, lanes["outer"])
    return tmap, build_town(tmap), route, LaneWidths.of(tmap.tile_size)


def _straight(tmap, route):
    return next(
        k for k in range(int(route.num)) if float(route.turn[k]) == 0 and not bool(route.cross[k])
    )


def test_markings_at_their_widths():
    tmap = parse_map(
        {
            "tiles": [["straight/E"]],
            "objects": {"t": {"kind": "floor_tag", "pose": {"~SE2Transform": {"p": [0.1, 0.1]}}}},
        },
        "one",
    )
    grid = tile_grid(tmap)
    tags = floor_tags(tmap, grid[0].shape)
    road = RoadSpec()
    size = tmap.tile_size
    half = size / 2
    # across the road at x = the middle of a dash, from the south edge to the north edge
    lat = np.linspace(-half + 1e-4, half - 1e-4, 401)
    xy = np.stack([np.full_like(lat, road.dash_length / 2), half + lat], -1)
    paint_jit = jax.jit(lambda xy: paint_at(grid, tags, xy, size, road))
    paint, label, _ = paint_jit(jnp.asarray(xy, jnp.float32))
    paint, label = np.asarray(paint), np.asarray(label)
    white = np.abs(lat) > half - road.white_width
    yellow = np.abs(lat) < road.yellow_width / 2
    np.testing.assert_array_equal(paint == PAINT_WHITE, white)
    np.testing.assert_array_equal(paint == PAINT_YELLOW, yellow)
    np.testing.assert_array_equal(paint == PAINT_MAT, ~white & ~yellow)
    np.testing.assert_array_equal(
        label, np.where(white, WHITE, np.where(yellow, YELLOW, BACKGROUND))
    )
    # a dash gap, and the floor tag's black border (background class)
    probe = jnp.asarray([[road.dash_length + 0.005, half], [0.1 - 0.039, 0.1]] + [[0.0, 0.0]] * 399)
    paint, label, _ = paint_jit(probe)
    assert int(paint[0]) == PAINT_MAT and int(paint[1]) == PAINT_INK and int(label[1]) == BACKGROUND


def test_labels_match_colours_and_strides_subsample(obstacles):
    tmap, town, route, geo = obstacles
    k = _straight(tmap, route)
    pose = route_pose(route, k + 0.3, geo)
    look, key = flat_look(), jax.random.key(0)
    a = render(town, look, pose, key, SMALL)
    b = render(town, look, pose, key, CameraConfig(48, 64, stride=4, cull=6))
    label, rgb = np.asarray(a.label), np.asarray(a.rgb).astype(int)
    assert a.rgb.shape == (48, 64, 3) and a.rgb.dtype == jnp.uint8 and b.label.shape == (12, 16)
    np.testing.assert_array_equal(np.asarray(b.label), label[::4, ::4])  # stride = nearest patch
    cols_yellow = np.nonzero((label == YELLOW).any(0))[0]
    cols_white = np.nonzero((label == WHITE).any(0))[0]
    assert cols_yellow.mean() < 32 < cols_white.mean()  # right lane: yellow left, white right
    assert (rgb[label == WHITE].min(1) > 150).all()
    yellow = rgb[label == YELLOW]
    assert (yellow[:, 0] > 150).all() and (yellow[:, 2] < 60).all()


def test_culling_keeps_every_hit(obstacles):
    tmap, town, route, geo = obstacles
    rays = jnp.asarray(camera_rays(CameraConfig(24, 32)))

    @jax.jit
    def hits(pose):
        pos, mat = SMALL.bot.camera(pose)
        dirs = rays @ mat.T
        full = cast_rays(town.geoms, pos, dirs, 8.0)
        culled = cull_geoms(town.geoms, pos, -mat[:, 2], 6, 8.0)
        some = cast_rays(culled, pos, dirs, 8.0)
        return (
            full.dist,
            some.dist,
            town.geoms.label[jnp.maximum(full.index, 0)],
            culled.label[jnp.maximum(some.index, 0)],
        )

    poses = [route_pose(route, p, geo) for p in (1.5, 6.2, 11.7)]
    for pose in poses:
        d_full, d_some, l_full, l_some = hits(pose)
        np.testing.assert_array_equal(np.asarray(d_full), np.asarray(d_some))
        seen = np.isfinite(np.asarray(d_full))
        np.testing.assert_array_equal(np.asarray(l_full)[seen], np.asarray(l_some)[seen])


def test_objects_are_labelled_and_seen_where_they_stand(obstacles):
    tmap, town, _, _ = obstacles
    duck = next(o for o in tmap.objects if o.name == "duckie1")
    pose = jnp.array([duck.x + 0.25, duck.y, math.pi])  # facing the duckie from 25 cm
    shot = render(town, flat_look(), pose, jax.random.key(0), SMALL)
    label = np.asarray(shot.label)
    assert (label == DUCKIE).sum() > 10
    cols = np.nonzero((label == DUCKIE).any(0))[0]
    assert abs(cols.mean() - 31.5) < 4  # straight ahead


def test_lens_model_round_trips_and_agrees_with_the_agents():
    h, w = 48, 64
    cfg = CameraConfig(h, w, lens="duckiebot")
    rays = camera_rays(cfg)
    grid, front = project(cfg, jnp.asarray(rays))
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    assert bool(jnp.all(front))
    np.testing.assert_allclose(
        np.asarray(grid), np.stack([rows, cols], -1).reshape(-1, 2), atol=2e-3
    )
    xy = np.random.default_rng(0).uniform(-1.2, 1.2, (200, 2))
    np.testing.assert_allclose(distort(undistort(distort(xy))), distort(xy), atol=1e-9)
    k = DUCKIEBOT_LENS
    lens = (*k["size"], k["fx"], k["fy"], k["cx"], k["cy"], k["k1"], k["k2"], k["p1"], k["p2"])
    xd = distort(xy)
    xu, yu = undistort_points(jnp.asarray(xd[:, 0]), jnp.asarray(xd[:, 1]), lens)
    np.testing.assert_allclose(np.stack([xu, yu], -1), undistort(xd), atol=1e-5)
    # wide angle: the corner ray leaves the axis further out than the pinhole's
    pin = camera_rays(CameraConfig(h, w))
    assert -rays[0, 2] < -pin[0, 2]


def test_realistic_looks_are_seeded_and_keep_labels(obstacles):
    tmap, town, route, geo = obstacles
    pose = route_pose(route, 3.4, geo)
    prev = pose - jnp.array([0.01, 0.0, 0.05])
    looks = jax.jit(jax.vmap(lambda k: sample_look(k, town)))(
        jax.random.split(jax.random.key(1), 2)
    )
    one, two = (jax.tree.map(lambda a, i=i: a[i], looks) for i in range(2))
    quiet = one.replace(
        box_valid=jnp.zeros_like(one.box_valid), scrap_valid=jnp.zeros_like(one.scrap_valid)
    )
    key = jax.random.key(3)
    a, a2 = (
        render(town, quiet, pose, key, REAL, prev_pose=prev),
        render(town, quiet, pose, key, REAL, prev_pose=prev),
    )
    b = render(town, two, pose, key, REAL, prev_pose=prev)
    flat = render(town, flat_look(), pose, key, REAL, prev_pose=prev)
    plain = render(town, flat_look(), pose, key, SMALL)
    np.testing.assert_array_equal(np.asarray(a.rgb), np.asarray(a2.rgb))
    assert not np.array_equal(np.asarray(a.rgb), np.asarray(b.rgb))
    np.testing.assert_array_equal(np.asarray(a.label), np.asarray(flat.label))
    assert np.abs(np.asarray(a.rgb, int) - np.asarray(flat.rgb, int)).mean() > 5
    # with every effect at zero the realistic pipeline draws the flat image
    np.testing.assert_array_equal(np.asarray(flat.label), np.asarray(plain.label))
    assert np.abs(np.asarray(flat.rgb, int) - np.asarray(plain.rgb, int)).max() <= 1
    # distractors stand beside the road: on an off-road tile next to a road tile
    boxes = np.asarray(one.box_pos)[np.asarray(one.box_valid)]
    assert len(boxes) >= 3
    for x, y, _ in boxes:
        row, col = tmap.tile_of(x, y)
        assert tmap.kinds[row][col] not in ROAD_KINDS
        assert any(
            tmap.kinds[r][c] in ROAD_KINDS
            for r in range(max(row - 1, 0), min(row + 2, tmap.shape[0]))
            for c in range(max(col - 1, 0), min(col + 2, tmap.shape[1]))
        )


def test_labelled_frames_at_random_poses():
    maps = ("small_loop", "loop_obstacles")
    sample = frame_sampler(maps, (24, 32), realistic=True, cull=8, poses=True)
    rgb, label, pose, which = sample(jax.random.key(0), 4)
    assert rgb.shape == (4, 24, 32, 3) and rgb.dtype == jnp.uint8
    assert label.shape == (4, 24, 32) and label.dtype == jnp.int32
    assert int(jnp.max(label)) <= OBSTACLE and bool(jnp.any(label == WHITE))
    again = sample(jax.random.key(0), 4)[0]
    other = sample(jax.random.key(1), 4)[0]
    np.testing.assert_array_equal(np.asarray(rgb), np.asarray(again))
    assert not np.array_equal(np.asarray(rgb), np.asarray(other))
    # each frame's pose lies on the road of its map
    assert pose.shape == (4, 3) and which.dtype == jnp.int32
    for (x, y, _), m in zip(np.asarray(pose), np.asarray(which), strict=True):
        tmap = load_map(maps[m])
        row, col = tmap.tile_of(float(x), float(y))
        assert tmap.kinds[row][col] in ROAD_KINDS


def test_the_official_collection_renders():
    from test_duckietown_maps import collection_folder

    folder = collection_folder()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MapWarning)
        tmaps = [load_map(p) for p in sorted(folder.glob("*.yaml"))]
    towns = stack_towns(tmaps)
    centre = jnp.asarray([(t.extent[0] / 2, t.extent[1] / 2, 0.3) for t in tmaps], jnp.float32)
    cfg = CameraConfig(12, 16, cull=8)
    shots = jax.jit(jax.vmap(lambda t, p: render_frame(t, flat_look(), p, jax.random.key(0), cfg)))(
        towns, centre
    )
    assert shots.rgb.shape == (44, 12, 16, 3)
    assert bool(jnp.all((shots.label >= 0) & (shots.label <= OBSTACLE)))
