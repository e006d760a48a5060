"""A seeded generator of apartments and offices: rooms, doors, corridors and furniture.

Apartments are a binary space partition of a rectangle into rooms, one door per partition wall
(so every room is reachable) plus a few extra doors that make loops. Offices are a corridor along
the long side with rooms on both sides, each opening onto the corridor. Furniture (boxes and
round tables) is placed away from doors and kept only while every room stays reachable for a
robot of the given radius. The free area is drawn from ``area_range`` (the thesis's eight Gibson
scenes have 67-121 square metres).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np
from scipy import ndimage

from sims.indoor.floorplan import FREE, WALL, FloorPlan

STYLES = ("apartment", "office")


class Obstacle(NamedTuple):
    """A piece of furniture standing on the floor.

    Attributes:
      kind: "box" or "cylinder".
      x, y: centre, metres.
      half_x, half_y: half extents (box) or radius, radius (cylinder), metres.
      height: metres.
    """

    kind: str
    x: float
    y: float
    half_x: float
    half_y: float
    height: float


@dataclasses.dataclass(frozen=True)
class ProcgenConfig:
    """Settings of the generator (lengths in metres).

    Attributes:
      style: "apartment" or "office".
      area_range: (min, max) free floor area, square metres.
      resolution: grid cell size.
      wall_thickness: thickness of inner and outer walls.
      min_room_side: rooms are not split below this side length.
      max_room_area: apartment rooms larger than this are split further, square metres.
      door_width: (min, max) door width.
      extra_door_prob: chance that a partition wall gets a second door.
      furniture_per_room: (min, max) pieces per room.
      robot_radius: clearance that must keep every room reachable.
    """

    style: str = "apartment"
    area_range: tuple[float, float] = (67.0, 121.0)
    resolution: float = 0.1
    wall_thickness: float = 0.2
    min_room_side: float = 2.4
    max_room_area: float = 22.0
    door_width: tuple[float, float] = (0.9, 1.2)
    extra_door_prob: float = 0.25
    furniture_per_room: tuple[int, int] = (0, 2)
    robot_radius: float = 0.2


def _reachable_rooms(free: np.ndarray, rooms: np.ndarray, clearance_cells: float) -> bool:
    """Whether one inflated free component touches every room."""
    inflated = ndimage.distance_transform_edt(free) > clearance_cells
    labels, n = ndimage.label(inflated)
    if n == 0:
        return False
    main = np.argmax(np.bincount(labels.ravel())[1:]) + 1
    ids = np.unique(rooms[rooms >= 0])
    return all((labels[rooms == i] == main).any() for i in ids)


def _split_region(rng, cfg, region, walls_rc, doors, depth, leaves):
    """Recursively partitions region (r0, r1, c0, c1) (free-cell bounds, half-open)."""
    r0, r1, c0, c1 = region
    res = cfg.resolution
    t = max(1, int(round(cfg.wall_thickness / res)))
    min_side = int(round(cfg.min_room_side / res))
    h, w = r1 - r0, c1 - c0
    area = h * w * res * res
    can_rows, can_cols = h >= 2 * min_side + t, w >= 2 * min_side + t
    wants = area > cfg.max_room_area or (depth < 1 and (can_rows or can_cols))
    if not wants or not (can_rows or can_cols):
        leaves.append(region)
        return
    split_rows = can_rows and (not can_cols or h > w or (h == w and rng.random() < 0.5))
    lo, hi = (r0, r1) if split_rows else (c0, c1)
    margin = int(round(0.35 / res))
    for _ in range(20):
        cut = int(rng.integers(lo + min_side, hi - min_side - t + 1))
        # keep clear of doors on the walls this one meets
        blocked = any(
            (d_rows != split_rows)
            and d_lo - margin < cut + t
            and cut < d_hi + margin
            and ((c0 - t <= d_line <= c1) if split_rows else (r0 - t <= d_line <= r1))
            for d_rows, d_line, d_lo, d_hi in doors
        )
        if not blocked:
            break
    else:
        leaves.append(region)
        return
    span = (c0, c1) if split_rows else (r0, r1)
    walls_rc.append((split_rows, cut, span))
    n_doors = 1 + int(rng.random() < cfg.extra_door_prob)
    length = span[1] - span[0]
    for _ in range(n_doors):
        width = int(round(rng.uniform(*cfg.door_width) / res))
        if length < width + 2 * margin:
            continue
        start = int(rng.integers(span[0] + margin, span[1] - margin - width + 1))
        doors.append((split_rows, cut, start, start + width))
    if split_rows:
        parts = [(r0, cut, c0, c1), (cut + t, r1, c0, c1)]
    else:
        parts = [(r0, r1, c0, cut), (r0, r1, cut + t, c1)]
    for part in parts:
        _split_region(rng, cfg, part, walls_rc, doors, depth + 1, leaves)


def _draw_walls(cells, walls_rc, doors, t):
    for split_rows, cut, (a, b) in walls_rc:
        if split_rows:
            cells[cut : cut + t, a:b] = WALL
        else:
            cells[a:b, cut : cut + t] = WALL
    for split_rows, cut, lo, hi in doors:
        if split_rows:
            cells[cut : cut + t, lo:hi] = FREE
        else:
            cells[lo:hi, cut : cut + t] = FREE


def _office(rng, cfg, h, w, t):
    """Corridor along the long axis (columns), rooms above and below."""
    res = cfg.resolution
    walls_rc, doors, leaves = [], [], []
    cw = int(round(rng.uniform(1.6, 2.2) / res))
    free_h = h - 2 * t
    side = (free_h - cw - 2 * t) // 2
    cor0 = t + side + t
    corridor = (cor0, cor0 + cw, t, w - t)
    walls_rc += [(True, t + side, (t, w - t)), (True, cor0 + cw, (t, w - t))]
    for r0, r1, wall_row in ((t, t + side, t + side), (cor0 + cw + t, h - t, cor0 + cw)):
        c = t
        while c < w - t:
            width = int(round(rng.uniform(2.6, 4.4) / res))
            c_end = min(c + width, w - t)
            if w - t - c_end < int(round(cfg.min_room_side / res)):
                c_end = w - t
            leaves.append((r0, r1, c, c_end))
            dw = int(round(rng.uniform(*cfg.door_width) / res))
            if c_end - c > dw + 4:
                start = int(rng.integers(c + 2, c_end - dw - 1))
                doors.append((True, wall_row, start, start + dw))
            if c_end < w - t:
                walls_rc.append((False, c_end, (r0, r1)))
                c = c_end + t
            else:
                c = c_end
    return walls_rc, doors, leaves, corridor


def generate(
    seed: int, config: ProcgenConfig = ProcgenConfig()
) -> tuple[FloorPlan, list[Obstacle]]:
    """A random apartment or office, reproducible from ``seed``.

    Returns:
      (plan, obstacles): the wall grid with room ids and the furniture (also the obstacles are
      not in ``plan.cells``, so walls and furniture can become different geoms).
    """
    if config.style not in STYLES:
        raise ValueError(f"style must be one of {STYLES}, got {config.style!r}")
    rng = np.random.default_rng(seed)
    res = config.resolution
    t = max(1, int(round(config.wall_thickness / res)))
    lo_area, hi_area = config.area_range
    for _attempt in range(60):
        target = rng.uniform(lo_area, hi_area)
        aspect = rng.uniform(1.0, 1.6) if config.style == "apartment" else rng.uniform(1.8, 2.6)
        gross = target * 1.06
        w_m, h_m = math.sqrt(gross * aspect), math.sqrt(gross / aspect)
        h, w = int(round(h_m / res)) + 2 * t, int(round(w_m / res)) + 2 * t
        cells = np.full((h, w), WALL, np.uint8)
        cells[t:-t, t:-t] = FREE
        corridor = None
        if config.style == "apartment":
            walls_rc, doors, leaves = [], [], []
            _split_region(rng, config, (t, h - t, t, w - t), walls_rc, doors, 0, leaves)
        else:
            walls_rc, doors, leaves, corridor = _office(rng, config, h, w, t)
        _draw_walls(cells, walls_rc, doors, t)
        rooms = np.full((h, w), -1, np.int32)
        kinds = []
        for k, (r0, r1, c0, c1) in enumerate(leaves):
            rooms[r0:r1, c0:c1] = k
            kinds.append("room")
        if corridor is not None:
            r0, r1, c0, c1 = corridor
            rooms[r0:r1, c0:c1] = len(kinds)
            kinds.append("corridor")
        clearance = config.robot_radius / res + 0.5
        if not _reachable_rooms(cells == FREE, rooms, clearance):
            continue
        obstacles, occ = _furnish(rng, config, cells, rooms, leaves, doors, t)
        free_area = float(((cells == FREE) & ~occ).sum()) * res * res
        if not lo_area <= free_area <= hi_area:
            continue
        plan = FloorPlan(
            cells=cells,
            resolution=res,
            origin=(0.0, 0.0),
            name=f"{config.style}_{seed}",
            rooms=rooms,
            room_kinds=tuple(kinds),
        )
        return plan, obstacles
    raise RuntimeError(f"procgen: no valid {config.style} for seed {seed} after 60 attempts")


def _furnish(rng, cfg, cells, rooms, leaves, doors, t):
    """Places furniture room by room, keeping every room reachable."""
    res = cfg.resolution
    occ = np.zeros(cells.shape, bool)
    door_centres = np.array(
        [
            ((cut + t / 2, (lo + hi) / 2) if rows else ((lo + hi) / 2, cut + t / 2))
            for rows, cut, lo, hi in doors
        ]
        or np.zeros((0, 2))
    ).reshape(-1, 2)
    obstacles = []
    clearance = cfg.robot_radius / res + 0.5
    for r0, r1, c0, c1 in leaves:
        for _ in range(int(rng.integers(cfg.furniture_per_room[0], cfg.furniture_per_room[1] + 1))):
            if rng.random() < 0.6:
                kind, hx, hy = "box", rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.45)
                if rng.random() < 0.5:
                    hx, hy = hy, hx
            else:
                kind = "cylinder"
                hx = hy = rng.uniform(0.2, 0.45)
            height = rng.uniform(0.45, 1.1)
            # against a wall or free-standing
            y_lo, y_hi = (r0 * res + hy, r1 * res - hy)
            x_lo, x_hi = (c0 * res + hx, c1 * res - hx)
            if x_hi <= x_lo or y_hi <= y_lo:
                continue
            x, y = rng.uniform(x_lo, x_hi), rng.uniform(y_lo, y_hi)
            if rng.random() < 0.5:
                x = x_lo if rng.random() < 0.5 else x_hi
            if door_centres.size:
                dc = door_centres * res
                if np.min(np.hypot(dc[:, 1] - x, dc[:, 0] - y)) < 1.0 + max(hx, hy):
                    continue
            rr, cc = np.mgrid[0 : cells.shape[0], 0 : cells.shape[1]]
            cx, cy = (cc + 0.5) * res, (rr + 0.5) * res
            if kind == "box":
                foot = (np.abs(cx - x) <= hx) & (np.abs(cy - y) <= hy)
            else:
                foot = np.hypot(cx - x, cy - y) <= hx
            trial = occ | foot
            if _reachable_rooms((cells == FREE) & ~trial, rooms, clearance):
                occ = trial
                obstacles.append(
                    Obstacle(kind, float(x), float(y), float(hx), float(hy), float(height))
                )
    return obstacles, occ
