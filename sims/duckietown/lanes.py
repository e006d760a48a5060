"""Ground-truth lane geometry of a road loop: lateral offset, heading error, line sides, progress.

The loop is traced through the map's straight and curve tiles. Each loop tile keeps its entry
and exit sides in the loop's reference direction (counter-clockwise seen from above), so the
road frame at any point is analytic: on a straight, the distance from the tile's centre line; on
a curve, the radius about the corner the road turns around. ``direction`` +1 drives the
reference direction in its right-hand lane (the outer lane of a counter-clockwise loop), -1 the
other way (the inner lane).

Signs: ``lat`` is positive to the left of the reference direction; a lane's offset ``d`` is
positive to the left of its centre line (towards the yellow line), as in Duckietown's lane
filter; ``phi`` is the robot's heading minus the lane's, wrapped to (-pi, pi].
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sims.duckietown.maps import MapError, TileMap, check_connections
from sims.duckietown.scene import Footprints, RoadSpec

STRAIGHT, CURVE = 1, 2


@struct.dataclass
class LaneGeometry:
    """The traced loop, as per-tile arrays over the map grid (R rows from the north, C cols).

    Attributes:
      order: (R, C) int32 index of the tile along the loop, -1 off the loop.
      kind: (R, C) int32 STRAIGHT, CURVE or 0.
      centre: (R, C, 2) tile centres, metres.
      entry: (R, C, 2) outward unit vector of the side the loop enters through.
      exit: (R, C, 2) outward unit vector of the side it leaves through.
      turn: (R, C) +1 left turn, -1 right turn, 0 straight (reference direction).
      tile_of_index: (N, 2) int32 (row, col) of the loop's N tiles in order.
      tile_size: metres; num_tiles: N; rows: R (static).
      half_width: road half width (centre line to the white line's outer edge), metres.
      white_inner: distance from the centre line to the white line's inner edge, metres.
      yellow_half: half the yellow line's width, metres.
      lane_offset: lane centre from the road centre, metres.
    """

    order: jax.Array  # (R, C)
    kind: jax.Array  # (R, C)
    centre: jax.Array  # (R, C, 2)
    entry: jax.Array  # (R, C, 2)
    exit: jax.Array  # (R, C, 2)
    turn: jax.Array  # (R, C)
    tile_of_index: jax.Array  # (N, 2)
    half_width: jax.Array  # ()
    white_inner: jax.Array  # ()
    yellow_half: jax.Array  # ()
    lane_offset: jax.Array  # ()
    tile_size: float = struct.field(pytree_node=False, default=0.585)
    num_tiles: int = struct.field(pytree_node=False, default=0)
    rows: int = struct.field(pytree_node=False, default=0)


def trace_loop(tmap: TileMap) -> list[tuple[int, int, tuple[int, int], tuple[int, int]]]:
    """The loop's tiles as (row, col, entry side, exit side), counter-clockwise.

    Raises:
      MapError: the map has intersections, dead ends or no loop of straight and curve tiles.
    """
    check_connections(tmap)
    rows, cols = tmap.shape
    road = [
        (r, c)
        for r in range(rows)
        for c in range(cols)
        if tmap.kinds[r][c] in ("straight", "curve_left", "curve_right")
    ]
    for r in range(rows):
        for c in range(cols):
            if tmap.kinds[r][c] in ("3way_left", "3way_right", "4way"):
                raise MapError(
                    f"{tmap.name}: tile (row {r}, col {c}) is an intersection "
                    f"({tmap.kinds[r][c]}); the lane evaluation needs a single loop"
                )
    if not road:
        raise MapError(f"{tmap.name}: no road tiles, so no loop to drive")
    start = road[0]
    exit_side = tmap.openings(*start)[1]
    entry_side = tmap.openings(*start)[0]
    loop = []
    r, c, entry = start[0], start[1], entry_side
    for _ in range(len(road) + 1):
        opens = tmap.openings(r, c)
        exit_side = opens[1] if opens[0] == entry else opens[0]
        loop.append((r, c, entry, exit_side))
        r, c = r - exit_side[1], c + exit_side[0]
        entry = (-exit_side[0], -exit_side[1])
        if (r, c) == start:
            break
    else:
        raise MapError(f"{tmap.name}: the road does not close into a loop")
    if len(loop) != len(road):
        raise MapError(
            f"{tmap.name}: the loop through tile {start} covers {len(loop)} of {len(road)} road "
            "tiles; maps with several loops are not supported by the evaluation"
        )
    # reference direction: counter-clockwise (positive shoelace area of the tile centres)
    pts = np.array([tmap.tile_centre(r, c) for r, c, _, _ in loop])
    area = np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    if area < 0:
        loop = [(r, c, ex, en) for r, c, en, ex in loop[::-1]]
    return loop


def lane_geometry(tmap: TileMap, road: RoadSpec | None = None) -> LaneGeometry:
    """Traces the loop of ``tmap`` and returns its lane geometry."""
    road = road or RoadSpec()
    loop = trace_loop(tmap)
    rows, cols = tmap.shape
    order = np.full((rows, cols), -1, np.int32)
    kind = np.zeros((rows, cols), np.int32)
    centre = np.zeros((rows, cols, 2), np.float32)
    entry = np.zeros((rows, cols, 2), np.float32)
    exit_ = np.zeros((rows, cols, 2), np.float32)
    turn = np.zeros((rows, cols), np.float32)
    for i, (r, c, en, ex) in enumerate(loop):
        order[r, c] = i
        straight = en == (-ex[0], -ex[1])
        kind[r, c] = STRAIGHT if straight else CURVE
        centre[r, c] = tmap.tile_centre(r, c)
        entry[r, c], exit_[r, c] = en, ex
        heading_in = (-en[0], -en[1])
        turn[r, c] = 0 if straight else np.sign(heading_in[0] * ex[1] - heading_in[1] * ex[0])
    for r in range(rows):
        for c in range(cols):
            centre[r, c] = tmap.tile_centre(r, c)
    size = tmap.tile_size
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return LaneGeometry(
        order=jnp.asarray(order),
        kind=jnp.asarray(kind),
        centre=f32(centre),
        entry=f32(entry),
        exit=f32(exit_),
        turn=f32(turn),
        tile_of_index=jnp.asarray(np.array([(r, c) for r, c, _, _ in loop], np.int32)),
        half_width=f32(size / 2),
        white_inner=f32(size / 2 - road.white_width),
        yellow_half=f32(road.yellow_width / 2),
        lane_offset=f32(road.lane_offset * size),
        tile_size=float(size),
        num_tiles=len(loop),
        rows=rows,
    )


def _rot90(v, sign):
    """v rotated by +90 degrees (sign +1) or -90 degrees (sign -1)."""
    return jnp.stack([-sign * v[..., 1], sign * v[..., 0]], -1)


class RoadPoint(NamedTuple):
    """A point in the loop's road frame.

    Attributes:
      on_loop: () bool the point lies in a loop tile.
      lat: () lateral offset from the road centre line, left of the reference direction, m.
      tangent: (2,) unit reference direction of the road there.
      progress: () position along the loop in tiles, in [0, N).
    """

    on_loop: jax.Array
    lat: jax.Array
    tangent: jax.Array
    progress: jax.Array


def road_point(geo: LaneGeometry, xy: jax.Array) -> RoadPoint:
    """The road frame at world point ``xy`` (2,), metres."""
    size = geo.tile_size
    rows, cols = geo.order.shape
    row = geo.rows - 1 - jnp.floor(xy[1] / size).astype(jnp.int32)
    col = jnp.floor(xy[0] / size).astype(jnp.int32)
    inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    row, col = jnp.clip(row, 0, rows - 1), jnp.clip(col, 0, cols - 1)
    idx = geo.order[row, col]
    on_loop = inside & (idx >= 0)
    centre, entry, exit_ = geo.centre[row, col], geo.entry[row, col], geo.exit[row, col]
    turn = geo.turn[row, col]
    local = xy - centre
    half = size / 2
    # straight: heading = exit side
    lat_s = exit_[0] * local[1] - exit_[1] * local[0]
    frac_s = (jnp.dot(exit_, local) + half) / size
    # curve: about the corner between the entry and exit sides
    pivot = (entry + exit_) * half
    q = local - pivot
    r = jnp.maximum(jnp.linalg.norm(q), 1e-6)
    u = q / r
    lat_c = turn * (half - r)
    u_in = -exit_  # pivot -> entry midpoint
    angle = jnp.arctan2(jnp.abs(u_in[0] * u[1] - u_in[1] * u[0]), jnp.dot(u_in, u))
    frac_c = angle / (math.pi / 2)
    tangent_c = _rot90(u, turn)
    curve = geo.kind[row, col] == CURVE
    lat = jnp.where(curve, lat_c, lat_s)
    frac = jnp.clip(jnp.where(curve, frac_c, frac_s), 0.0, 1.0 - 1e-6)
    tangent = jnp.where(curve, tangent_c, exit_)
    progress = jnp.maximum(idx, 0).astype(jnp.float32) + frac
    return RoadPoint(on_loop, lat, tangent, progress)


def lane_pose(
    geo: LaneGeometry, progress: jax.Array, direction: jax.Array, lateral: jax.Array = 0.0
) -> jax.Array:
    """(3,) pose (x, y, yaw) on a lane centre at loop position ``progress`` (tiles).

    Args:
      geo: the loop.
      progress: () position along the loop, tiles (any real; wrapped).
      direction: () +1 reference direction (outer lane), -1 the other way (inner lane).
      lateral: () offset to the left of the lane centre (Duckietown's d), metres.
    """
    n = geo.num_tiles
    p = jnp.mod(progress, n)
    i = jnp.floor(p).astype(jnp.int32)
    f = p - i
    row, col = geo.tile_of_index[i, 0], geo.tile_of_index[i, 1]
    centre, entry, exit_ = geo.centre[row, col], geo.entry[row, col], geo.exit[row, col]
    turn = geo.turn[row, col]
    half = geo.tile_size / 2
    lat = direction * (lateral - geo.lane_offset)  # reference-frame lateral offset
    left_s = _rot90(exit_, 1.0)
    point_s = centre + exit_ * (f - 0.5) * geo.tile_size + left_s * lat
    pivot = centre + (entry + exit_) * half
    theta = f * (math.pi / 2) * turn
    u_in = -exit_
    c, s = jnp.cos(theta), jnp.sin(theta)
    u = jnp.stack([c * u_in[0] - s * u_in[1], s * u_in[0] + c * u_in[1]])
    point_c = pivot + u * (half - turn * lat)
    curve = geo.kind[row, col] == CURVE
    point = jnp.where(curve, point_c, point_s)
    tangent = jnp.where(curve, _rot90(u, turn), exit_) * direction
    return jnp.stack([point[0], point[1], jnp.arctan2(tangent[1], tangent[0])])


class LaneStatus(NamedTuple):
    """Where the robot is relative to its lane and the lines.

    Attributes:
      d: () lateral offset from the lane centre, left positive, metres.
      phi: () heading error, radians.
      progress: () loop position, tiles.
      on_road: () bool the robot's centre is on the road (inside the white lines' outer edges).
      wheel_lat: (2,) left and right wheel offsets from the road centre, left of the driving
        direction positive, metres (+-inf off the loop).
      over_white: () bool a wheel is on or beyond a white line.
      over_yellow: () bool a wheel is on or beyond the yellow line.
    """

    d: jax.Array
    phi: jax.Array
    progress: jax.Array
    on_road: jax.Array
    wheel_lat: jax.Array
    over_white: jax.Array
    over_yellow: jax.Array


def wrap_angle(a: jax.Array) -> jax.Array:
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def lane_status(
    geo: LaneGeometry, pose: jax.Array, direction: jax.Array, wheel_base: float = 0.102
) -> LaneStatus:
    """The robot's lane status at ``pose`` (3,) driving in ``direction`` (+1 / -1).

    A wheel is "over" a line when its contact point (the wheel's mid-plane, half the wheel
    base from the axle centre) reaches the line's inner edge.
    """
    yaw = pose[2]
    centre = road_point(geo, pose[:2])
    lat = direction * centre.lat
    d = lat + geo.lane_offset
    lane_yaw = jnp.arctan2(direction * centre.tangent[1], direction * centre.tangent[0])
    phi = wrap_angle(yaw - lane_yaw)
    on_road = centre.on_loop & (jnp.abs(centre.lat) <= geo.half_width)
    left = jnp.stack([-jnp.sin(yaw), jnp.cos(yaw)])
    wheels = jnp.stack([pose[:2] + left * wheel_base / 2, pose[:2] - left * wheel_base / 2])
    pts = jax.vmap(lambda p: road_point(geo, p))(wheels)
    beyond = jnp.where(jnp.arange(2) == 0, jnp.inf, -jnp.inf)  # off the loop: outside
    wheel_lat = jnp.where(pts.on_loop, direction * pts.lat, beyond)
    over_white = jnp.any(jnp.abs(wheel_lat) >= geo.white_inner)
    # in its own lane a wheel sits at negative offsets; reaching -yellow_half touches yellow
    over_yellow = jnp.any(wheel_lat >= -geo.yellow_half)
    return LaneStatus(d, phi, centre.progress, on_road, wheel_lat, over_white, over_yellow)


def lane_length(geo: LaneGeometry, direction: float) -> float:
    """Length of one lap of the lane driven in ``direction``, metres (host)."""
    total = 0.0
    half = geo.tile_size / 2
    lane = float(geo.lane_offset)
    for r, c in np.asarray(geo.tile_of_index):
        turn = float(geo.turn[r, c])
        if turn == 0:
            total += geo.tile_size
        else:
            total += math.pi / 2 * (half + turn * direction * lane)
    return total


def collides(
    footprints: Footprints, pose: jax.Array, body: tuple[float, float], samples: int = 5
) -> jax.Array:
    """() bool the robot's body rectangle (length, width) at ``pose`` (3,) touches an object.

    The body's outline is sampled (``samples`` points per side) against each object's rounded
    rectangle, and each object's centre is tested inside the body (small objects).
    """
    if footprints.centre.shape[0] == 0:
        return jnp.bool_(False)
    hl, hw = body[0] / 2, body[1] / 2
    t = np.linspace(-1.0, 1.0, samples)
    outline = np.concatenate(
        [
            np.stack([t * hl, np.full_like(t, hw)], -1),
            np.stack([t * hl, np.full_like(t, -hw)], -1),
            np.stack([np.full_like(t, hl), t * hw], -1),
            np.stack([np.full_like(t, -hl), t * hw], -1),
        ]
    )
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    rot = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
    world = jnp.asarray(outline, jnp.float32) @ rot.T + pose[None, :2]  # (P, 2)
    oc, osn = jnp.cos(footprints.yaw), jnp.sin(footprints.yaw)  # (O,)
    rel = world[:, None, :] - jnp.asarray(footprints.centre)[None]  # (P, O, 2)
    lx = rel[..., 0] * oc[None] + rel[..., 1] * osn[None]
    ly = -rel[..., 0] * osn[None] + rel[..., 1] * oc[None]
    half = jnp.asarray(footprints.half)
    qx = jnp.maximum(jnp.abs(lx) - half[None, :, 0], 0.0)
    qy = jnp.maximum(jnp.abs(ly) - half[None, :, 1], 0.0)
    hit_outline = jnp.any(jnp.hypot(qx, qy) <= jnp.asarray(footprints.round)[None])
    rc = jnp.asarray(footprints.centre) - pose[None, :2]  # (O, 2)
    bx = rc[:, 0] * c + rc[:, 1] * s
    by = -rc[:, 0] * s + rc[:, 1] * c
    inside = jnp.any((jnp.abs(bx) <= hl) & (jnp.abs(by) <= hw))
    return hit_outline | inside
