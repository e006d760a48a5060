"""Duckietown map loading: the shipped maps, the reference copies, clear errors for bad maps."""

import pytest
import yaml

from sims.duckietown import MapError, load_map, parse_map, shipped_maps, trace_loop

GOOD = {"tiles": [["curve_left/W", "curve_left/N"], ["curve_left/S", "curve_left/E"]]}


def test_shipped_maps_load_and_trace():
    assert set(shipped_maps()) >= {"loop_empty", "small_loop", "loop_obstacles"}
    small = load_map("small_loop")
    assert small.shape == (3, 3) and small.tile_size == 0.585
    assert len(trace_loop(small)) == 8
    obstacles = load_map("loop_obstacles")
    assert len(trace_loop(obstacles)) == 18
    kinds = {o.family for o in obstacles.objects}
    assert kinds == {"duckie", "cone", "duckiebot", "barrier"}
    # pos [x, z] in tiles: x along columns, z down the rows; y is north in the world frame
    bot = next(o for o in obstacles.objects if o.kind == "duckiebot")
    assert bot.x == pytest.approx(4.5 * 0.585) and bot.y == pytest.approx((7 - 5.75) * 0.585)


def test_shipped_copies_match_reference(shared_data):
    for name in ("loop_empty", "small_loop", "loop_obstacles"):
        ref = yaml.safe_load((shared_data / "duckietown_maps" / f"{name}.yaml").read_text())
        assert parse_map(ref, name) == load_map(name)


def test_minimal_loop_and_yaml_file(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(GOOD))
    tmap = load_map(path)
    assert tmap.name == "tiny" and len(trace_loop(tmap)) == 4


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


def test_other_bad_fields(tmp_path):
    with pytest.raises(MapError, match="tile_size must be positive"):
        parse_map({"tiles": [["floor"]], "tile_size": -1})
    with pytest.raises(MapError, match="unknown object kind 'spaceship'"):
        parse_map({"tiles": [["floor"]], "objects": {"x": {"kind": "spaceship", "pos": [0, 0]}}})
    with pytest.raises(FileNotFoundError, match="shipped maps"):
        load_map("no_such_map")
    # a dead end: loads (valid Duckietown), but has no loop to drive
    dead_end = parse_map({"tiles": [["straight/E", "floor"]]})
    with pytest.raises(MapError, match=r"tile \(row 0, col 0\) straight/E opens"):
        trace_loop(dead_end)
