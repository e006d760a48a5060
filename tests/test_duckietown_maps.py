"""Duckietown map loading: shipped maps, every placement form, clear errors, the collection."""

import math
import os
import warnings
from pathlib import Path

import pytest
import yaml

from sims.duckietown.maps import (
    MAPS_ENV,
    MapError,
    MapWarning,
    connection_problems,
    load_map,
    map_names,
    parse_map,
    shipped_maps,
)
from sims.duckietown.routes import default_routes

GOOD = {"tiles": [["curve_left/W", "curve_left/N"], ["curve_left/S", "curve_left/E"]]}


def test_shipped_maps_load():
    assert set(shipped_maps()) >= {"loop_empty", "small_loop", "loop_obstacles"}
    small = load_map("small_loop")
    assert small.shape == (3, 3) and small.tile_size == 0.585
    obstacles = load_map("loop_obstacles")
    assert {o.family for o in obstacles.objects} == {"duckie", "cone", "duckiebot", "barrier"}
    # pos [x, z] in tiles: x along columns, z down the rows; y is north in the world frame
    bot = next(o for o in obstacles.objects if o.kind == "duckiebot")
    assert bot.x == pytest.approx(4.5 * 0.585) and bot.y == pytest.approx((7 - 5.75) * 0.585)
    assert bot.yaw == pytest.approx(math.radians(-45))
    assert not connection_problems(obstacles)


def test_shipped_copies_match_reference(shared_data):
    for name in ("loop_empty", "small_loop", "loop_obstacles"):
        ref = yaml.safe_load((shared_data / "duckietown_maps" / f"{name}.yaml").read_text())
        assert parse_map(ref, name) == load_map(name)


def test_every_placement_form_and_the_list_form():
    size = 0.5
    doc = {
        "tile_size": size,
        "tiles": [["floor"] * 4] * 3,
        "version": 2,
        "objects": [
            {"kind": "duckie", "pos": [1.5, 0.5], "rotate": 90},
            {
                "kind": "bus",
                "place": {
                    "tile": [2, 1],
                    "relative": {"~SE2Transform": {"p": [0.1, -0.05], "theta_deg": 30}},
                },
            },
            {
                "kind": "floor_tag",
                "pose": {"~SE2Transform": {"p": [0.7, 0.9], "theta_deg": 45}},
                "tag": {"~TagInstance": {"tag_id": 7, "size": 0.065, "family": "36h11"}},
            },
            {
                "kind": "sign_stop",
                "attach": {"tile": [1, 2], "slot": 3},
                "pose": {"~SE2Transform": {"theta_deg": 180}},
            },
            {"kind": "watchtower", "pos": [3.5, 2.5], "height": 0.9},
        ],
    }
    tmap = parse_map(doc, "forms")
    duckie, bus, tag, sign, tower = tmap.objects
    assert tmap.version == 2 and [o.name for o in tmap.objects][0] == "object0"
    assert (duckie.x, duckie.y, duckie.yaw) == pytest.approx((0.75, 1.25, math.pi / 2))
    # place: metres from the centre of tile (column 2, row 1 from the south)
    assert (bus.x, bus.y, bus.yaw) == pytest.approx(
        (2.5 * size + 0.1, 1.5 * size - 0.05, math.pi / 6)
    )
    assert (tag.x, tag.y, tag.yaw, tag.tag_id, tag.tag_size) == pytest.approx(
        (0.7, 0.9, math.pi / 4, 7, 0.065)
    )
    # attach: slot 3 = (-0.09, +0.035) tiles from grid corner (1, 2); heading from the pose
    assert (sign.x, sign.y, sign.yaw) == pytest.approx(
        ((1 - 0.09) * size, (2 + 0.035) * size, math.pi)
    )
    assert sign.family == "sign" and tower.family == "watchtower" and tower.height == 0.9


def test_unknown_kinds_warn_and_start_pose():
    doc = {
        "tiles": [["straight/E", "straight/E"]],
        "objects": {"ufo": {"kind": "spaceship", "pos": [0.5, 0.5]}},
        "start_tile": [1, 0],
        "start_pose": [[0.2, 0.0, 0.3], 0.5],
        "comment": "kept?",
    }
    with pytest.warns(MapWarning) as record:
        tmap = parse_map(doc, "odd")
    messages = " ".join(str(w.message) for w in record)
    assert "unknown object kind 'spaceship'" in messages and "'comment'" in messages
    assert tmap.objects[0].family == "generic"
    # start tile [column 1, row 0]: metres from its north-west corner, z southwards
    assert tmap.start_pose == pytest.approx((0.585 + 0.2, 0.585 - 0.3, 0.5))


def test_orientations_inferred_from_neighbours():
    doc = {
        "tiles": [
            ["curve_left/W", "straight", "curve_left/N"],
            ["curve_left/S", "straight/E", "curve_left/E"],
        ]
    }
    with pytest.warns(MapWarning, match=r"tile \(row 0, col 1\) 'straight' has no orientation"):
        tmap = parse_map(doc, "inferred")
    assert tmap.orientations[0][1] in ("E", "W") and not connection_problems(tmap)
    ambiguous = {"tiles": [["3way_left"]]}
    with pytest.raises(MapError, match=r"tile \(row 0, col 0\).*needs an orientation"):
        parse_map(ambiguous, "lonely")


def test_minimal_loop_and_yaml_file(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(GOOD))
    tmap = load_map(path)
    assert tmap.name == "tiny" and len(default_routes(tmap)["outer"]) == 4


def test_maps_folder_from_the_environment(tmp_path, monkeypatch):
    (tmp_path / "my_town.yaml").write_text(yaml.safe_dump(GOOD))
    monkeypatch.delenv(MAPS_ENV, raising=False)
    with pytest.raises(FileNotFoundError, match=MAPS_ENV):
        load_map("my_town")
    monkeypatch.setenv(MAPS_ENV, str(tmp_path))
    assert "my_town" in map_names() and load_map("my_town").shape == (2, 2)


@pytest.mark.parametrize(
    "tiles, message",
    [
        ([["straight/N", "bogus/E"]], r"tile \(row 0, col 1\).*unknown tile kind 'bogus'"),
        ([["floor", "floor"], ["floor"]], r"ragged tiles: row 1 has 1 tiles, row 0 has 2"),
        ([["straight/Q"]], r"tile \(row 0, col 0\).*bad orientation 'Q'"),
        ([["floor", "curve_left"]], r"tile \(row 0, col 1\).*needs an orientation"),
        ([["straight/N/E"]], r"more than one '/'"),
    ],
)
def test_malformed_maps_name_the_tile(tmp_path, tiles, message):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"tiles": tiles, "tile_size": 0.585}))
    with pytest.raises(MapError, match=message) as err:
        load_map(path)
    assert "bad.yaml" in str(err.value)


@pytest.mark.parametrize(
    "obj, message",
    [
        ({"kind": "duckie"}, r"object 'x': no placement"),
        ({"kind": "duckie", "pos": [1, "a"]}, r"object 'x': pos: expected a finite number"),
        ({"kind": "bus", "place": {"tile": [9, 0]}}, r"object 'x': place.tile \[9, 0\] is outside"),
        ({"kind": "sign_stop", "attach": {"tile": [0, 0], "slot": 8}}, r"object 'x': attach.slot"),
        (
            {"kind": "duckie", "pose": {"~SE2Transform": {"theta_deg": 3}}},
            r"object 'x': 'pose' needs",
        ),
        ({"kind": "duckie", "pos": [0, 0], "height": -1}, r"object 'x': height must be positive"),
    ],
)
def test_malformed_objects_name_the_object(obj, message):
    with pytest.raises(MapError, match=message):
        parse_map({"tiles": [["floor", "floor"]], "objects": {"x": obj}}, "objs")


def test_other_bad_fields():
    with pytest.raises(MapError, match="tile_size must be positive"):
        parse_map({"tiles": [["floor"]], "tile_size": -1})
    with pytest.raises(FileNotFoundError, match="known maps"):
        load_map("no_such_map")
    dead_end = parse_map({"tiles": [["straight/E", "floor"]]})
    assert "opens off the edge" in connection_problems(dead_end)[0]
    with pytest.raises(MapError, match="no closed route"):
        default_routes(dead_end)


def collection_folder() -> Path:
    folder = Path(os.environ.get(MAPS_ENV, "").split(os.pathsep)[0] or "/nonexistent")
    if not (folder / "udem1.yaml").is_file():
        pytest.skip(
            f"the official map collection is not at hand: set {MAPS_ENV} to duckietown-world's "
            "data/gd1/maps (pip download --no-deps --no-binary :all: "
            "duckietown-world-daffy==6.4.3, then unpack)"
        )
    return folder


def test_the_official_collection_loads_and_routes():
    folder = collection_folder()
    paths = sorted(folder.glob("*.yaml"))
    assert len(paths) == 44
    routed = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MapWarning)
        for path in paths:
            tmap = load_map(path)
            try:
                lanes = default_routes(tmap)
            except MapError as e:
                assert "no closed route" in str(e), path
                continue
            routed += 1
            assert all(len(m) >= 4 for m in lanes.values())
    assert routed == 38
    udem1 = load_map(folder / "udem1.yaml")
    assert udem1.has_intersections and set(default_routes(udem1)) == {"route", "reverse"}
