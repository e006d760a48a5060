"""Floor-plan loaders, the procedural generator, wall merging, MJCF and the geodesic oracle."""

from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sims.indoor import (
    FloorPlanError,
    ProcgenConfig,
    SceneConfig,
    build_scene,
    dijkstra,
    distance_field,
    generate,
    load_map_server,
    load_scene,
    load_text_grid,
    merge_boxes,
    parse_text_grid,
    robot_free_space,
    scene_xml,
    to_text_grid,
    write_mjcf,
)

pytestmark = pytest.mark.usefixtures("allow_rank_promotion")  # MJX promotes ranks

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
FLOORPLANS = SHARED / "floorplans"
MAP_YAMLS = sorted(p for p in FLOORPLANS.glob("*/*.yaml") if p.name != "navigation_goals.yaml")


@pytest.mark.skipif(not FLOORPLANS.is_dir(), reason=f"shared floor plans not found at {FLOORPLANS}")
@pytest.mark.parametrize("yaml_path", MAP_YAMLS, ids=lambda p: p.parent.name)
def test_map_server_loader_on_shared_maps(yaml_path, tmp_path):
    plan = load_map_server(yaml_path, resolution=0.2)
    assert plan.resolution == pytest.approx(0.2, rel=0.05)
    assert plan.free_area() > 10.0
    scene = build_scene(plan)
    # merging: far fewer boxes than wall cells (noisy scans still need hundreds)
    assert 4 <= len(scene.boxes) < 0.5 * (~plan.free).sum()
    path = write_mjcf(tmp_path / "scene.xml", scene)
    model = mujoco.MjModel.from_xml_path(str(path))
    assert model.ngeom == 2 + len(scene.boxes) + 1 + 3


def _write_map(tmp_path, yaml_text, image=True):
    from PIL import Image

    if image:
        img = np.full((20, 30), 254, np.uint8)
        img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
        Image.fromarray(img).save(tmp_path / "m.pgm")
    (tmp_path / "m.yaml").write_text(yaml_text)
    return tmp_path / "m.yaml"


GOOD = (
    "image: m.pgm\nresolution: 0.1\norigin: [1.0, 2.0, 0.0]\nnegate: 0\n"
    "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
)


def test_map_server_small_map_geometry(tmp_path):
    plan = load_map_server(_write_map(tmp_path, GOOD), margin=10.0)
    assert plan.shape == (20, 30) and plan.origin == (1.0, 2.0)
    assert plan.free_area() == pytest.approx(18 * 28 * 0.01)


@pytest.mark.parametrize(
    "text, image, match",
    [
        ("image: m.pgm\nresolution: [1\n", True, "invalid YAML"),
        ("- a\n- b\n", True, "mapping"),
        (GOOD.replace("image: m.pgm\n", ""), True, "'image'"),
        (GOOD.replace("resolution: 0.1", "resolution: -1"), True, "'resolution'"),
        (GOOD.replace("resolution: 0.1", "resolution: fast"), True, "'resolution'"),
        (GOOD.replace("origin: [1.0, 2.0, 0.0]", "origin: [1.0]"), True, "'origin'"),
        (GOOD.replace("negate: 0", "negate: 2"), True, "'negate'"),
        (GOOD.replace("free_thresh: 0.196", "free_thresh: 0.9"), True, "free_thresh"),
        (GOOD, False, "does not exist"),
    ],
)
def test_malformed_maps_raise_clear_errors(tmp_path, text, image, match):
    path = _write_map(tmp_path, text, image)
    with pytest.raises(FloorPlanError, match=match) as info:
        load_map_server(path)
    assert str(tmp_path) in str(info.value)


def test_unreadable_image_is_named(tmp_path):
    path = _write_map(tmp_path, GOOD, image=False)
    (tmp_path / "m.pgm").write_text("not an image")
    with pytest.raises(FloorPlanError, match="m.pgm"):
        load_map_server(path)


def test_text_grids(tmp_path):
    plan = parse_text_grid("#####\n#..?#\n#####\n", 0.5)
    assert plan.shape == (3, 5) and plan.free_area() == pytest.approx(0.5)
    assert to_text_grid(plan) == "#####\n#..?#\n#####\n"
    (tmp_path / "bad.txt").write_text("####\n#.x#\n####\n")
    with pytest.raises(FloorPlanError, match=r"bad.txt: line 2, column 3"):
        load_text_grid(tmp_path / "bad.txt")
    with pytest.raises(FloorPlanError, match="line 2 has"):
        parse_text_grid("####\n#.#\n####\n")
    with pytest.raises(FloorPlanError, match="no free cell"):
        parse_text_grid("###\n###\n###\n")


@pytest.mark.parametrize("style", ["apartment", "office"])
def test_procedural_scenes(style):
    config = ProcgenConfig(style=style)
    a, obs_a = generate(5, config)
    b, obs_b = generate(5, config)
    assert np.array_equal(a.cells, b.cells) and obs_a == obs_b
    for seed in range(4):
        plan, obstacles = generate(seed, config)
        scene = build_scene(plan, obstacles, seed=seed)
        free = plan.free & ~scene.occupied
        area = free.sum() * plan.resolution**2
        assert 67.0 <= area <= 121.0
        assert len(plan.room_kinds) >= 3
        reach = robot_free_space(free, plan.resolution, 0.2)
        # every room is reachable by the robot
        for room in np.unique(plan.rooms[plan.rooms >= 0]):
            assert reach[plan.rooms == room].any(), (seed, room)
        assert len(scene.boxes) < 80
    assert not np.array_equal(generate(0, config)[0].cells, generate(1, config)[0].cells)


def test_wall_features():
    """Wall features repaint stretches of the rooms' walls and nothing else: with
    ``wall_decor`` 0 every room's walls keep one paint; the floors, the geometry and the free
    space are the same either way, and the same seed gives the same features."""
    from scipy import ndimage

    from sims.indoor.scene import MAP_FLOOR, MAP_WALL

    plan, obstacles = generate(2, ProcgenConfig(style="apartment"))
    plain = build_scene(plan, obstacles, seed=2, config=SceneConfig(wall_decor=0.0))
    decor = build_scene(plan, obstacles, seed=2, config=SceneConfig(wall_decor=0.5))
    assert np.array_equal(
        decor.maps, build_scene(plan, obstacles, seed=2, config=decor.config).maps
    )
    assert np.array_equal(plain.maps[MAP_FLOOR], decor.maps[MAP_FLOOR])
    # each cell's room, as the painter assigns it (walls: the room they face)
    rooms = plan.rooms.copy()
    _, (ri, ci) = ndimage.distance_transform_edt(rooms < 0, return_indices=True)
    rooms = rooms[ri, ci]

    def paints(maps, room):
        cells = maps[MAP_WALL][rooms == room]
        return {tuple(c) for c in cells}

    changed = np.any(plain.maps[MAP_WALL] != decor.maps[MAP_WALL], axis=-1)
    assert changed.mean() > 0.02  # features exist
    for room in np.unique(rooms):
        assert len(paints(plain.maps, room)) == 1  # one paint a room without features
        assert len(paints(decor.maps, room)) >= 1
    # the features lie on the walls: a good part of the cells in front of a wall changed
    front = plan.free & ndimage.binary_dilation(~plan.free, structure=np.ones((3, 3), bool))
    assert (changed & front).sum() > 0.1 * front.sum()
    # the features change neither geometry nor free space
    assert np.array_equal(plain.boxes, decor.boxes)
    assert np.array_equal(plain.occupied, decor.occupied)
    with pytest.raises(ValueError, match="wall_decor"):
        SceneConfig(wall_decor=-1.0)
    with pytest.raises(ValueError, match="decor_length"):
        SceneConfig(decor_length=(1.0, 0.5))


def test_packaged_real_plans():
    """The real buildings shipped in the package load by name, free floor in the thesis's range,
    one region the robot's centre can reach, and the paper preset trains in them."""
    from scipy import ndimage

    from experiments import configs
    from sims.indoor.catalog import PACKAGED_PLANS

    assert set(configs.INDOOR_REAL_SCENES) <= set(PACKAGED_PLANS)
    assert set(configs.INDOOR_REAL_SCENES) <= set(configs.indoor_paper().scenes)
    for name in PACKAGED_PLANS:
        scene = load_scene(name)
        assert scene.name == name and scene.plan.resolution == PACKAGED_PLANS[name]
        free = scene.plan.free & ~scene.occupied
        assert 67.0 <= free.sum() * scene.plan.resolution**2 <= 121.0
        reach = robot_free_space(free, scene.plan.resolution, 0.2)
        assert ndimage.label(reach)[1] == 1  # no room the robot cannot drive into


def test_merge_boxes_covers_exactly():
    rng = np.random.default_rng(0)
    solid = rng.random((17, 23)) < 0.4
    cover = np.zeros(solid.shape, int)
    rects = merge_boxes(solid, max_len=5)
    for r0, r1, c0, c1 in rects:
        assert r1 - r0 <= 5 and c1 - c0 <= 5
        cover[r0:r1, c0:c1] += 1
    assert np.array_equal(cover, solid.astype(int))
    assert len(merge_boxes(np.ones((10, 10), bool))) == 1


def test_scene_mjcf_loads_and_load_scene(tmp_path):
    scene = load_scene("office_1")
    xml = scene_xml(scene)
    model = mujoco.MjModel.from_xml_string(xml)
    assert model.nu == 3 and model.njnt == 3
    assert scene.name == "office_1"
    grid = tmp_path / "g.txt"
    grid.write_text("#####\n#...#\n#####\n")
    assert load_scene(str(grid), resolution=0.5).plan.shape == (3, 5)
    with pytest.raises(FloorPlanError, match="not a scene name"):
        load_scene("castle_3")


def test_geodesic_field_matches_dijkstra():
    rng = np.random.default_rng(1)
    free = rng.random((14, 18)) > 0.25
    free[7, :] = True
    goal = tuple(int(v) for v in np.argwhere(free)[5])
    ours = np.asarray(distance_field(jnp.asarray(free), jnp.asarray(goal), 0.1))
    ref = dijkstra(free, goal, 0.1)
    np.testing.assert_array_equal(np.isinf(ours), np.isinf(ref))
    np.testing.assert_allclose(ours[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=1e-5)
    # in open space the 16-neighbour distance is within 3% of the straight line
    open_field = np.asarray(distance_field(jnp.ones((40, 40), bool), jnp.array([0, 0]), 1.0))
    rr, cc = np.mgrid[0:40, 0:40]
    euclid = np.hypot(rr, cc)
    assert np.all(open_field <= euclid * 1.03 + 1e-4) and np.all(open_field >= euclid - 1e-4)


def test_render_command_on_a_map_server_yaml(tmp_path):
    """``o4a indoor render`` on a ROS map_server map (skipped without the shared floor plans)."""
    from PIL import Image

    from experiments import indoor as indoor_cli

    yaml_path = FLOORPLANS / "wrs20_arena" / "map.yaml"
    if not yaml_path.is_file():
        pytest.skip(f"shared floor plan not found at {yaml_path}")
    out = tmp_path / "arena.png"
    args = ["render", "--scene", str(yaml_path), "--out", str(out), "--res", "8"]
    assert indoor_cli.main(args) == 0
    image = np.asarray(Image.open(out))
    assert image.ndim == 3 and image.shape[2] == 3 and image.std() > 10
