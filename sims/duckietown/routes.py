"""Lanes through the tile graph: moves, closed routes (loops, random or given turns at
intersections) and the lane frame of a robot along a route.

A *move* crosses one road tile in the right-hand lane: it enters through one side and leaves by
another (straight on, or a left / right turn about the corner between the two sides). Moves
chain into the *lane graph*; a *route* is a closed chain of moves. A loop map has two routes, its
counter-clockwise ("outer", the right-hand lane of a counter-clockwise loop) and clockwise
("inner") lanes; a map with intersections gets a route of random turns (seeded) or of a given
turn sequence, and the same route driven backwards ("reverse").

The lane frame along a route is analytic: on a straight move, the offset from the tile's centre
line; on a turn, the radius about the corner it turns around, so intersections have lanes too
(their virtual lane lines are drawn for the oracle by ``camera.render_frame``'s ``window``).
Signs: ``lat`` is positive to the left of the driving direction from the road's centre line;
``d`` (Duckietown's lane-filter convention) from the lane centre, left positive; ``phi`` the
robot's heading minus the lane's, wrapped to (-pi, pi].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sims.duckietown.maps import INTERSECTION_KINDS, MapError, TileMap
from sims.duckietown.road import ROAD, RoadSpec

TURNS = {"left": 1, "straight": 0, "right": -1, "l": 1, "s": 0, "r": -1}

Side = tuple[int, int]


class Move(NamedTuple):
    """One tile crossed in the right-hand lane (map coordinates: row from the north).

    Attributes:
      row, col: the tile.
      entry: outward unit vector (dx, dy) of the side it enters through.
      exit: outward unit vector of the side it leaves by.
    """

    row: int
    col: int
    entry: Side
    exit: Side

    @property
    def turn(self) -> int:
        """+1 left, -1 right, 0 straight."""
        hx, hy = -self.entry[0], -self.entry[1]
        return int(np.sign(hx * self.exit[1] - hy * self.exit[0]))

    def reversed(self) -> Move:
        return Move(self.row, self.col, self.exit, self.entry)


def _next_tile(tmap: TileMap, row: int, col: int, side: Side):
    r, c = row - side[1], col + side[0]
    rows, cols = tmap.shape
    if not (0 <= r < rows and 0 <= c < cols):
        return None
    if (-side[0], -side[1]) not in tmap.openings(r, c):
        return None
    return r, c


def lane_moves(tmap: TileMap) -> list[Move]:
    """Every move whose exit leads into a tile that connects back (dead ends left out)."""
    moves = []
    rows, cols = tmap.shape
    for r in range(rows):
        for c in range(cols):
            opens = tmap.openings(r, c)
            for entry in opens:
                if _next_tile(tmap, r, c, entry) is None:
                    continue  # nothing can come in through a side without a neighbour
                for exit_ in opens:
                    if exit_ != entry and _next_tile(tmap, r, c, exit_) is not None:
                        moves.append(Move(r, c, entry, exit_))
    return moves


def _successors(tmap: TileMap, moves: Sequence[Move]) -> dict[Move, list[Move]]:
    by_segment: dict[tuple, list[Move]] = {}
    for m in moves:
        by_segment.setdefault((m.row, m.col, m.entry), []).append(m)
    out = {}
    for m in moves:
        r, c = _next_tile(tmap, m.row, m.col, m.exit)
        out[m] = by_segment.get((r, c, (-m.exit[0], -m.exit[1])), [])
    return out


def _strong_components(nodes, succ) -> list[list]:
    """Tarjan's strongly connected components (iterative), largest first."""
    index, low, on_stack, stack, comps = {}, {}, set(), [], []
    counter = 0
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(succ[root]))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, it = work[-1]
            advanced = False
            for nxt in it:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(succ[nxt])))
                    advanced = True
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    x = stack.pop()
                    on_stack.discard(x)
                    comp.append(x)
                    if x == node:
                        break
                comps.append(comp)
    comps = [c for c in comps if len(c) > 1 or c[0] in succ[c[0]]]
    return sorted(comps, key=lambda c: (-len(c), min(c)))


def _turn_name(turn: int) -> str:
    return {1: "left", 0: "straight", -1: "right"}[turn]


def _walk(tmap, succ, comp, start, plan, rng) -> list[Move]:
    """Follows the lane graph from ``start`` (turns from ``plan`` or ``rng``) until a state
    repeats; returns the cycle it closed."""
    seen: dict[tuple, int] = {}
    path: list[Move] = []
    move, t = start, 0
    while (move, t) not in seen:
        seen[(move, t)] = len(path)
        path.append(move)
        options = [m for m in succ[move] if m in comp]
        if len(options) == 1:
            move = options[0]
        elif plan is None:
            move = options[int(rng.integers(len(options)))]
        else:
            want = plan[t]
            pick = [m for m in options if m.turn == want]
            if not pick:
                r, c = options[0].row, options[0].col
                desc = f"{tmap.kinds[r][c]}/{tmap.orientations[r][c]}".rstrip("/")
                raise MapError(
                    f"{tmap.name}: cannot turn {_turn_name(want)} at tile (row {r}, col {c}) "
                    f"{desc} (possible: {sorted(_turn_name(m.turn) for m in options)})"
                )
            move, t = pick[0], (t + 1) % len(plan)
    return path[seen[(move, t)] :]


def closed_route(
    tmap: TileMap, turns: Sequence[str] | None = None, seed: int = 0, tries: int = 32
) -> list[Move]:
    """A closed route through the largest strongly connected part of the lane graph.

    Args:
      tmap: the map.
      turns: the turns to take at successive intersections ("left", "straight", "right" or
        L / S / R), repeated until the route closes, from the first start where they are all
        possible; None: random turns.
      seed: seed of the random turns and starts.
      tries: random walks drawn (random turns); the route is the one of them that visits the
        most tiles.

    Raises:
      MapError: the map has no closed route (dead ends only, no road), or a given turn is not
        possible at an intersection (the message names the tile).
    """
    moves = lane_moves(tmap)
    succ = _successors(tmap, moves)
    comps = _strong_components(moves, succ)
    if not comps:
        raise MapError(
            f"{tmap.name}: no closed route: the roads end at the map's edge or at tiles that do "
            "not connect back (a lane evaluation needs a loop)"
        )
    comp = set(comps[0])
    ordered = sorted(comp)
    rng = np.random.default_rng(seed)
    if turns is not None:
        try:
            plan = [TURNS[t.strip().lower()] for t in turns if t.strip()]
        except KeyError as e:
            raise MapError(
                f"{tmap.name}: unknown turn {e.args[0]!r} (left, straight, right)"
            ) from e
        if not plan:
            raise MapError(f"{tmap.name}: the turn sequence is empty")
        first = None
        for start in ordered:  # the first start from which every turn of the plan is possible
            try:
                return _walk(tmap, succ, comp, start, plan, rng)
            except MapError as e:
                first = first or e
        raise first
    best: list[Move] = []
    for _ in range(tries):
        start = ordered[int(rng.integers(len(ordered)))]
        cycle = _walk(tmap, succ, comp, start, None, rng)
        if len({(m.row, m.col) for m in cycle}) > len({(m.row, m.col) for m in best}):
            best = cycle
    return best


def signed_area(tmap: TileMap, moves: Sequence[Move]) -> float:
    """Shoelace area of the route's tile centres (> 0: counter-clockwise)."""
    pts = np.array([tmap.tile_centre(m.row, m.col) for m in moves])
    return 0.5 * float(
        np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    )


def reverse(moves: Sequence[Move]) -> list[Move]:
    """The route driven the other way (every road here is two-way)."""
    return [m.reversed() for m in reversed(moves)]


def default_routes(
    tmap: TileMap, turns: Sequence[str] | None = None, seed: int = 0
) -> dict[str, list[Move]]:
    """The lanes the evaluation drives: {"outer", "inner"} for a map without intersections
    (its loop's counter-clockwise and clockwise lanes), {"route", "reverse"} otherwise."""
    route = closed_route(tmap, turns, seed)
    if tmap.has_intersections or turns is not None:
        return {"route": route, "reverse": reverse(route)}
    if signed_area(tmap, route) < 0:
        route = reverse(route)
    return {"outer": route, "inner": reverse(route)}


def move_length(move: Move, size: float, lane_offset: float) -> float:
    """Length of a move's lane centre, metres."""
    if move.turn == 0:
        return size
    return math.pi / 2 * (size / 2 + move.turn * lane_offset)


@struct.dataclass
class Route:
    """A closed route as arrays, padded to K steps (steps wrap around modulo ``num``).

    Attributes:
      tile: (K, 2) int32 grid cells [gj, gi] (``road`` grid: row from the south + 1, col + 1).
      entry, exit: (K, 2) float32 outward unit vectors of the entry and exit sides.
      turn: (K,) float32 +1 left, -1 right, 0 straight.
      cross: (K,) bool the step crosses an intersection tile.
      length: (K,) float32 lane length of the step, metres.
      num: () int32 number of steps.
    """

    tile: jax.Array
    entry: jax.Array
    exit: jax.Array
    turn: jax.Array
    cross: jax.Array
    length: jax.Array
    num: jax.Array


def build_route(
    tmap: TileMap, moves: Sequence[Move], steps: int | None = None, road: RoadSpec = ROAD
):
    """The arrays of ``moves`` padded to ``steps`` (None: len(moves))."""
    n = len(moves)
    steps = steps or n
    if steps < n:
        raise ValueError(f"{tmap.name}: the route has {n} steps, more than {steps}")
    rows = tmap.shape[0]
    size = tmap.tile_size
    pad = [moves[k % n] for k in range(steps)]
    return Route(
        tile=jnp.asarray([[rows - m.row, m.col + 1] for m in pad], jnp.int32),
        entry=jnp.asarray([m.entry for m in pad], jnp.float32),
        exit=jnp.asarray([m.exit for m in pad], jnp.float32),
        turn=jnp.asarray([m.turn for m in pad], jnp.float32),
        cross=jnp.asarray([tmap.kinds[m.row][m.col] in INTERSECTION_KINDS for m in pad]),
        length=jnp.asarray(
            [move_length(m, size, road.lane_offset * size) for m in pad], jnp.float32
        ),
        num=jnp.int32(n),
    )


def route_length(route: Route) -> jax.Array:
    """() lane length of one lap, metres."""
    return jnp.sum(jnp.where(jnp.arange(route.length.shape[0]) < route.num, route.length, 0.0))


# -- the lane frame -----------------------------------------------------------------------------


class LaneWidths(NamedTuple):
    """A map's lane widths (metres; traced so maps of different tile sizes stack).

    Attributes:
      tile_size: () tile side.
      lane_offset: () lane centre from the road centre.
      white_inner: () road centre to the white line's inner edge.
      yellow_half: () half the yellow line's width.
    """

    tile_size: jax.Array
    lane_offset: jax.Array
    white_inner: jax.Array
    yellow_half: jax.Array

    @staticmethod
    def of(tile_size, road: RoadSpec = ROAD) -> LaneWidths:
        size = jnp.asarray(tile_size, jnp.float32)
        return LaneWidths(
            tile_size=size,
            lane_offset=size * road.lane_offset,
            white_inner=size / 2 - road.white_width,
            yellow_half=jnp.float32(road.yellow_width / 2),
        )


def _rot_left(v, sign):
    return jnp.stack([-sign * v[..., 1], sign * v[..., 0]], -1)


def _step(route: Route, k):
    i = jnp.mod(k, route.num)
    return route.tile[i], route.entry[i], route.exit[i], route.turn[i]


def _centre(tile, size):
    return (tile[::-1].astype(jnp.float32) - 0.5) * size


class StepFrame(NamedTuple):
    """A point in one route step's lane frame.

    Attributes:
      inside: () bool the point lies in the step's tile.
      lat: () offset left of the road centre line, metres.
      tangent: (2,) the lane's unit driving direction there.
      frac: () how far through the step, in [0, 1).
    """

    inside: jax.Array
    lat: jax.Array
    tangent: jax.Array
    frac: jax.Array


def step_frame(route: Route, k: jax.Array, xy: jax.Array, size: jax.Array) -> StepFrame:
    """The frame of route step ``k`` (any integer; wrapped) at world point ``xy`` (2,)."""
    tile, entry, exit_, turn = _step(route, k)
    half = size / 2
    centre = _centre(tile, size)
    local = xy - centre
    cell = jnp.floor(xy / size).astype(jnp.int32) + 1  # (gi, gj)
    inside = jnp.all(cell[::-1] == tile)
    lat_s = exit_[0] * local[1] - exit_[1] * local[0]
    frac_s = (jnp.dot(exit_, local) + half) / size
    pivot = (entry + exit_) * half
    q = local - pivot
    r = jnp.maximum(jnp.linalg.norm(q), 1e-6)
    u = q / r
    u_in = -exit_
    angle = jnp.arctan2(jnp.abs(u_in[0] * u[1] - u_in[1] * u[0]), jnp.dot(u_in, u))
    curve = turn != 0
    lat = jnp.where(curve, turn * (half - r), lat_s)
    frac = jnp.clip(jnp.where(curve, angle / (math.pi / 2), frac_s), 0.0, 1.0 - 1e-6)
    tangent = jnp.where(curve, _rot_left(u, turn), exit_)
    return StepFrame(inside, lat, tangent, frac)


def route_pose(
    route: Route, progress: jax.Array, geo: LaneWidths, lateral: jax.Array = 0.0
) -> jax.Array:
    """(3,) pose (x, y, yaw) on the lane centre at route position ``progress`` (steps; any
    real, wrapped), ``lateral`` metres to the left of it (Duckietown's d)."""
    size = geo.tile_size
    half = size / 2
    k = jnp.floor(progress).astype(jnp.int32)
    f = progress - k
    tile, entry, exit_, turn = _step(route, k)
    centre = _centre(tile, size)
    lat = lateral - geo.lane_offset
    point_s = centre + exit_ * (f - 0.5) * size + _rot_left(exit_, 1.0) * lat
    pivot = centre + (entry + exit_) * half
    theta = f * (math.pi / 2) * turn
    u_in = -exit_
    c, s = jnp.cos(theta), jnp.sin(theta)
    u = jnp.stack([c * u_in[0] - s * u_in[1], s * u_in[0] + c * u_in[1]])
    point_c = pivot + u * (half - turn * lat)
    curve = turn != 0
    point = jnp.where(curve, point_c, point_s)
    tangent = jnp.where(curve, _rot_left(u, turn), exit_)
    return jnp.stack([point[0], point[1], jnp.arctan2(tangent[1], tangent[0])])


def wrap_angle(a: jax.Array) -> jax.Array:
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


class LaneStatus(NamedTuple):
    """Where a robot is relative to its route's lane.

    Attributes:
      step: () int32 the route step the robot is in (unwrapped: it counts laps too).
      progress: () float32 step + fraction through it (unwrapped).
      d: () offset from the lane centre, left positive, metres.
      phi: () heading error, radians.
      on_route: () bool the robot's centre is in the current, previous or next route tile.
      on_road: () bool on route and inside the road's outer edges.
      wheel_lat: (2,) left and right wheel offsets from the road centre line, metres.
      over_white: () bool a wheel reaches a white line's inner edge.
      over_yellow: () bool a wheel reaches the yellow line.
    """

    step: jax.Array
    progress: jax.Array
    d: jax.Array
    phi: jax.Array
    on_route: jax.Array
    on_road: jax.Array
    wheel_lat: jax.Array
    over_white: jax.Array
    over_yellow: jax.Array


def _locate(route: Route, k, xy, size):
    """(step among k+1, k, k-1 whose tile holds xy (k if none), its frame, found)."""
    frames = jax.vmap(lambda dk: step_frame(route, k + dk, xy, size))(jnp.array([1, 0, -1]))
    inside = frames.inside
    found = jnp.any(inside)
    pick = jnp.where(inside[0], 0, jnp.where(inside[1] | ~found, 1, 2))
    frame = jax.tree.map(lambda a: a[pick], frames)
    return k + 1 - pick, frame, found


def lane_status(
    route: Route, step: jax.Array, pose: jax.Array, geo: LaneWidths, wheel_base: float = 0.102
) -> LaneStatus:
    """The lane status of a robot at ``pose`` (3,) that was in route step ``step`` (unwrapped).

    A wheel is "over" a line when its contact point (half the wheel base from the axle centre)
    reaches the line's inner edge. The robot moves on to the next step when its centre enters
    the next step's tile (or back a step); in no nearby route tile it is off its route.
    """
    size = geo.tile_size
    k, frame, found = _locate(route, step, pose[:2], size)
    d = frame.lat + geo.lane_offset
    phi = wrap_angle(pose[2] - jnp.arctan2(frame.tangent[1], frame.tangent[0]))
    on_road = found & (jnp.abs(frame.lat) <= size / 2)
    yaw = pose[2]
    left = jnp.stack([-jnp.sin(yaw), jnp.cos(yaw)])
    wheels = jnp.stack([pose[:2] + left * wheel_base / 2, pose[:2] - left * wheel_base / 2])
    wheel_lat = jax.vmap(lambda p: _locate(route, k, p, size)[1].lat)(wheels)
    over_white = jnp.any(jnp.abs(wheel_lat) >= geo.white_inner)
    over_yellow = jnp.any(wheel_lat >= -geo.yellow_half)
    progress = k.astype(jnp.float32) + frame.frac
    return LaneStatus(k, progress, d, phi, found, on_road, wheel_lat, over_white, over_yellow)


def route_window(route: Route, step: jax.Array, before: int = 1, after: int = 2):
    """(tile (K, 2), entry, exit, valid) of steps ``step - before .. step + after`` (for the
    camera's virtual intersection lines)."""
    ks = step + jnp.arange(-before, after + 1)
    idx = jnp.mod(ks, route.num)
    return route.tile[idx], route.entry[idx], route.exit[idx], jnp.ones(ks.shape, bool)


def place_obstacles(
    tmap: TileMap,
    moves: Sequence[Move],
    seed: int = 0,
    every: float = 3.0,
    kinds: Sequence[str] = ("duckie", "cone", "duckiebot"),
    road: RoadSpec = ROAD,
) -> TileMap:
    """``tmap`` with obstacles standing in its lanes: one every ``every`` steps of ``moves``
    (jittered), in one lane or the other (the other left free), of a random kind, never in an
    intersection. An obstacle course for tuning on maps other than the evaluation ones."""
    import dataclasses

    from sims.duckietown.maps import MapObject

    rng = np.random.default_rng(seed)
    route = build_route(tmap, moves, road=road)
    geo = LaneWidths.of(tmap.tile_size, road)
    objects = list(tmap.objects)
    spots = np.arange(rng.uniform(0, every), len(moves), every)
    for k, p in enumerate(spots + rng.uniform(-0.3, 0.3, len(spots))):
        step = int(np.floor(p)) % len(moves)
        if tmap.kinds[moves[step].row][moves[step].col] in INTERSECTION_KINDS:
            continue
        side = rng.choice([-1.0, 1.0])  # in one lane or the other, the other lane left free
        lateral = geo.lane_offset + side * rng.uniform(0.3, 1.1) * geo.lane_offset
        x, y, yaw = (float(v) for v in route_pose(route, p, geo, lateral))
        kind = str(rng.choice(kinds))
        objects.append(MapObject(f"course{k}", kind, x, y, yaw + rng.uniform(-1, 1), None))
    return dataclasses.replace(tmap, name=f"{tmap.name}+course{seed}", objects=tuple(objects))


def stack_routes(tmaps: Sequence[TileMap], routes: Sequence[Sequence[Move]], road: RoadSpec = ROAD):
    """Routes of (possibly different) maps padded to one length and stacked (leading axis)."""
    steps = max(len(r) for r in routes)
    built = [build_route(t, r, steps, road) for t, r in zip(tmaps, routes, strict=True)]
    return jax.tree.map(lambda *a: jnp.stack(a), *built)
