"""Lanes through the tile graph: closed routes, turn sequences, the lane frame at intersections."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sims.duckietown.maps import MapError, load_map, parse_map
from sims.duckietown.routes import (
    LaneWidths,
    build_route,
    closed_route,
    default_routes,
    lane_moves,
    lane_status,
    move_length,
    place_obstacles,
    route_length,
    route_pose,
    signed_area,
)

# a 3 x 3 town: a 4-way in the middle, 3-ways on the sides, curves in the corners
CROSS = {
    "tiles": [
        ["curve_left/W", "3way_left/W", "curve_left/N"],
        ["3way_left/S", "4way", "3way_left/N"],
        ["curve_left/S", "3way_left/E", "curve_left/E"],
    ]
}


@pytest.fixture(scope="module")
def cross():
    return parse_map(CROSS, "cross")


def test_loop_lanes_are_the_two_directions():
    tmap = load_map("small_loop")
    lanes = default_routes(tmap)
    assert set(lanes) == {"outer", "inner"} and len(lanes["outer"]) == 8
    assert signed_area(tmap, lanes["outer"]) > 0 > signed_area(tmap, lanes["inner"])
    assert {m.turn for m in lanes["outer"]} == {0, 1}  # counter-clockwise: left turns only
    route = build_route(tmap, lanes["outer"])
    size, lane = tmap.tile_size, 0.22 * tmap.tile_size
    expect = 4 * size + 4 * math.pi / 2 * (size / 2 + lane)
    assert float(route_length(route)) == pytest.approx(expect, rel=1e-5)
    assert move_length(lanes["inner"][1], size, lane) in (
        size,
        pytest.approx(math.pi / 2 * (size / 2 - lane)),
    )


def test_routes_through_intersections(cross):
    moves = lane_moves(cross)
    assert any(m.turn == 1 for m in moves) and any(m.turn == -1 for m in moves)
    left = closed_route(cross, ["left"])
    assert all(m.turn in (0, 1) for m in left) and len(left) >= 4
    mixed = closed_route(cross, ["R", "S", "R"])
    crossings = [m for m in mixed if cross.kinds[m.row][m.col] in ("3way_left", "4way")]
    assert {m.turn for m in crossings} == {0, -1}
    # every step leads into the next one
    for a, b in zip(mixed, mixed[1:] + mixed[:1], strict=True):
        assert (b.row, b.col) == (a.row - a.exit[1], a.col + a.exit[0])
        assert b.entry == (-a.exit[0], -a.exit[1])
    random_a, random_b = closed_route(cross, seed=1), closed_route(cross, seed=1)
    assert random_a == random_b
    assert set(default_routes(cross)) == {"route", "reverse"}
    with pytest.raises(MapError, match=r"unknown turn 'up'"):
        closed_route(cross, ["left", "up"])


def test_lane_frame_round_trip_through_intersections(cross):
    moves = closed_route(cross, ["L", "L", "S"])
    route = build_route(cross, moves)
    geo = LaneWidths.of(cross.tile_size)
    n = len(moves)
    progress = jnp.linspace(0.05, n - 0.05, 4 * n)

    @jax.jit
    def check(p):
        pose = route_pose(route, p, geo, 0.02)
        st = lane_status(route, jnp.floor(p).astype(jnp.int32), pose, geo)
        return st.d, st.phi, st.progress, st.on_road, st.over_white, st.over_yellow

    d, phi, prog, on_road, white, yellow = jax.vmap(check)(progress)
    np.testing.assert_allclose(d, 0.02, atol=1e-4)
    np.testing.assert_allclose(phi, 0.0, atol=1e-4)
    np.testing.assert_allclose(prog, progress, atol=1e-3)
    assert bool(jnp.all(on_road)) and not bool(jnp.any(white)) and not bool(jnp.any(yellow))


def test_wheels_reach_the_lines_and_the_step_advances():
    tmap = load_map("small_loop")
    moves = default_routes(tmap)["outer"]
    route = build_route(tmap, moves)
    geo = LaneWidths.of(tmap.tile_size)
    k = next(i for i, m in enumerate(moves) if m.turn == 0)
    status = jax.jit(
        lambda lat, p: lane_status(route, jnp.int32(k), route_pose(route, p, geo, lat), geo)
    )
    assert bool(status(0.07, k + 0.5).over_yellow) and not bool(status(0.07, k + 0.5).over_white)
    assert bool(status(-0.07, k + 0.5).over_white)
    assert not bool(status(-0.35, k + 0.5).on_road)
    ahead = status(0.0, k + 1.3)  # in the next tile: the robot moved on a step
    assert int(ahead.step) == k + 1 and float(ahead.progress) == pytest.approx(k + 1.3, abs=1e-3)
    lost = lane_status(route, jnp.int32(k), jnp.array([-5.0, -5.0, 0.0]), geo)
    assert not bool(lost.on_route) and not bool(lost.on_road)


def test_obstacle_courses_stand_in_one_lane():
    tmap = load_map("small_loop")
    moves = default_routes(tmap)["outer"]
    course = place_obstacles(tmap, moves, seed=3, every=2.0)
    again = place_obstacles(tmap, moves, seed=3, every=2.0)
    added = course.objects[len(tmap.objects) :]
    assert course == again and 3 <= len(added) <= 5
    for obj in added:
        row, col = tmap.tile_of(obj.x, obj.y)
        assert tmap.kinds[row][col] in ("straight", "curve_left")
        assert obj.family in ("duckie", "cone", "duckiebot")
