"""From a floor plan to a scene: walls merged into boxes, furniture, per-room appearance, MJCF.

Walls are the non-free cells within ``shell`` cells of the free space (the inside of thick walls
and the unknown outside of a scan are never seen), merged greedily into few large boxes. Every
room gets a seeded wall paint (a colour from a muted palette and, sometimes, a pattern) and a
floor finish; corridors stay plain, as in real buildings, so place recognition stays hard where
it is hard in reality. The appearance lives in two world-aligned maps (wall paint, floor) that
the renderer samples at the hit point, so one wall box is painted per room on each side.
"""

from __future__ import annotations

import colorsys
import dataclasses
import os
from pathlib import Path

import numpy as np
from scipy import ndimage

from sims.indoor.floorplan import FloorPlan
from sims.indoor.procgen import Obstacle
from sims.render.geoms import (
    PATTERN_CHECKER,
    PATTERN_HBANDS,
    PATTERN_NONE,
    PATTERN_VSTRIPES,
    PATTERN_WAINSCOT,
)

WALL_PALETTE = np.array(
    [
        [0.93, 0.92, 0.88],
        [0.90, 0.87, 0.80],
        [0.82, 0.84, 0.85],
        [0.88, 0.82, 0.74],
        [0.75, 0.82, 0.76],
        [0.78, 0.80, 0.88],
        [0.90, 0.80, 0.78],
        [0.70, 0.70, 0.70],
        [0.95, 0.90, 0.70],
        [0.62, 0.70, 0.78],
    ],
    np.float32,
)
FLOOR_PALETTE = np.array(
    [
        [0.55, 0.40, 0.26],
        [0.66, 0.52, 0.36],
        [0.45, 0.45, 0.47],
        [0.70, 0.68, 0.63],
        [0.40, 0.30, 0.25],
        [0.60, 0.58, 0.50],
        [0.35, 0.40, 0.48],
        [0.75, 0.72, 0.66],
    ],
    np.float32,
)
CORRIDOR_WALL = np.array([0.90, 0.90, 0.88], np.float32)
CORRIDOR_FLOOR = np.array([0.52, 0.52, 0.52], np.float32)
MAP_WALL, MAP_FLOOR = 0, 1


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """How a plan becomes geometry (metres).

    Attributes:
      wall_height: height of the extruded walls.
      shell: wall cells farther than this from free space are dropped (cells).
      max_box_cells: longest side of a merged wall box, cells (keeps MJX's nearest-geom
        broadphase meaningful); 0 for unlimited.
      ceiling: add a ceiling plane at wall height.
      wall_pattern_scale: period of the wall patterns (bands, stripes); wainscot height.
      floor_tile: checker period of tiled floors.
      wall_decor: wall features (doors, shelves, pictures, curtains: a stretch of wall in its own
        saturated colour and pattern) per metre of each room's walls, corridors included; 0
        (the default) keeps every room's walls in one paint. At 0.5 the quick preset's raw
        32-px images localise no better (nearest image of another trajectory within 0.5 m and
        30 degrees: 0.85-0.90 against 0.90-0.93 plain), ``indoor_decor0.5_cpu.md`` beside
        ``indoor_decor0.0_cpu.md``.
      decor_length: (min, max) length of one wall feature along the wall, metres.
    """

    wall_height: float = 2.5
    shell: int = 2
    max_box_cells: int = 40
    ceiling: bool = True
    wall_pattern_scale: float = 0.9
    floor_tile: float = 0.5
    wall_decor: float = 0.0
    decor_length: tuple[float, float] = (0.4, 1.6)

    def __post_init__(self):
        if not self.wall_decor >= 0:
            raise ValueError(f"SceneConfig.wall_decor must be >= 0, got {self.wall_decor}")
        lo, hi = self.decor_length
        if not 0 < lo <= hi:
            raise ValueError(f"SceneConfig.decor_length must be 0 < min <= max, got {lo, hi}")


@dataclasses.dataclass(frozen=True)
class Scene:
    """A scene ready to be written as MJCF and loaded into the environment.

    Attributes:
      plan: the floor plan.
      obstacles: furniture.
      boxes: (B, 6) [cx, cy, cz, hx, hy, hz] wall boxes then furniture boxes, metres.
      num_wall_boxes: how many of ``boxes`` are walls.
      cylinders: (C, 5) [cx, cy, cz, radius, half_height] furniture cylinders, metres.
      furniture_rgb: (B - num_wall_boxes + C, 3) colours of the furniture (boxes then cylinders).
      maps: (2, H, W, 4) uint8 wall-paint and floor maps on the plan's grid (rgb + pattern).
      occupied: (H, W) bool walls, unknown space and furniture footprints.
      config: the SceneConfig used.
      box_yaw: optional (B,) rotation of each box about the vertical axis, radians (None: all
        axis-aligned; ``occupied`` is the caller's footprint either way).
    """

    plan: FloorPlan
    obstacles: tuple[Obstacle, ...]
    boxes: np.ndarray
    num_wall_boxes: int
    cylinders: np.ndarray
    furniture_rgb: np.ndarray
    maps: np.ndarray
    occupied: np.ndarray
    config: SceneConfig
    box_yaw: np.ndarray | None = None

    @property
    def name(self) -> str:
        return self.plan.name


def merge_boxes(solid: np.ndarray, max_len: int = 0) -> list[tuple[int, int, int, int]]:
    """Greedy cover of ``solid`` (H, W) bool by disjoint rectangles (r0, r1, c0, c1), half-open.

    Each rectangle grows right as far as it can, then down while whole rows fit; sides are
    capped at ``max_len`` cells when positive.
    """
    solid = np.asarray(solid, bool)
    used = np.zeros_like(solid)
    h, w = solid.shape
    cap = max_len if max_len > 0 else max(h, w)
    rects = []
    for r in range(h):
        row = solid[r] & ~used[r]
        c = 0
        while c < w:
            if not row[c]:
                c += 1
                continue
            c1 = c + 1
            while c1 < w and row[c1] and c1 - c < cap:
                c1 += 1
            r1 = r + 1
            while r1 < h and r1 - r < cap and (solid[r1, c:c1] & ~used[r1, c:c1]).all():
                r1 += 1
            used[r:r1, c:c1] = True
            rects.append((r, r1, c, c1))
            row = solid[r] & ~used[r]
            c = c1
    return rects


def _footprints(plan: FloorPlan, obstacles) -> np.ndarray:
    h, w = plan.shape
    rr, cc = np.mgrid[0:h, 0:w]
    cx = plan.origin[0] + (cc + 0.5) * plan.resolution
    cy = plan.origin[1] + (rr + 0.5) * plan.resolution
    occ = np.zeros((h, w), bool)
    for ob in obstacles:
        if ob.kind == "box":
            occ |= (np.abs(cx - ob.x) <= ob.half_x) & (np.abs(cy - ob.y) <= ob.half_y)
        else:
            occ |= np.hypot(cx - ob.x, cy - ob.y) <= ob.half_x
    return occ


def _appearance(plan: FloorPlan, seed: int, config: SceneConfig) -> np.ndarray:
    """(2, H, W, 4) uint8 wall-paint and floor maps from the rooms (or connected free regions)."""
    rng = np.random.default_rng(seed)
    free = plan.free
    if plan.rooms is not None:
        rooms = plan.rooms.copy()
        kinds = list(plan.room_kinds)
    else:
        # no room annotation (scanned maps): regions of free space split at narrow passages
        opened = ndimage.binary_opening(free, iterations=max(1, int(round(0.4 / plan.resolution))))
        rooms, n = ndimage.label(opened)
        rooms = rooms.astype(np.int32) - 1
        kinds = ["room"] * n
    if (rooms < 0).all():
        rooms = np.where(free, 0, -1).astype(np.int32)
        kinds = ["room"]
    # every cell takes the nearest room (walls: the room they face)
    _, (ri, ci) = ndimage.distance_transform_edt(rooms < 0, return_indices=True)
    rooms = rooms[ri, ci]
    n = max(len(kinds), int(rooms.max()) + 1)
    kinds = kinds + ["room"] * (n - len(kinds))
    wall_rgb = WALL_PALETTE[rng.integers(0, len(WALL_PALETTE), n)]
    floor_rgb = FLOOR_PALETTE[rng.integers(0, len(FLOOR_PALETTE), n)]
    wall_pat = rng.choice(
        [PATTERN_NONE, PATTERN_WAINSCOT, PATTERN_VSTRIPES, PATTERN_HBANDS],
        n,
        p=[0.55, 0.2, 0.1, 0.15],
    )
    floor_pat = rng.choice([PATTERN_NONE, PATTERN_CHECKER], n, p=[0.5, 0.5])
    corridor = np.array([k == "corridor" for k in kinds])
    wall_rgb[corridor], floor_rgb[corridor] = CORRIDOR_WALL, CORRIDOR_FLOOR
    wall_pat[corridor], floor_pat[corridor] = PATTERN_NONE, PATTERN_NONE
    # small per-room jitter so that equal palette entries still differ slightly
    wall_rgb = np.clip(wall_rgb + rng.normal(0, 0.015, wall_rgb.shape), 0, 1)
    maps = np.zeros((2,) + plan.shape + (4,), np.uint8)
    maps[MAP_WALL, ..., :3] = np.round(wall_rgb[rooms] * 255)
    maps[MAP_WALL, ..., 3] = wall_pat[rooms]
    maps[MAP_FLOOR, ..., :3] = np.round(floor_rgb[rooms] * 255)
    maps[MAP_FLOOR, ..., 3] = floor_pat[rooms]
    if config.wall_decor > 0:
        # its own stream: the paints above stay those of the plain scene
        _decorate(
            maps[MAP_WALL], rooms, free, plan.resolution, config, np.random.default_rng([seed, 2])
        )
    return maps


def _decorate(wall_map, rooms, free, res, config: SceneConfig, rng) -> None:
    """Paints wall features into the wall map (H, W, 4) in place, room by room.

    The renderer samples the wall map just in front of the wall it hits, so a feature is a
    square of cells of the room's own label centred on a free cell next to a wall: it covers
    that stretch of wall (around a corner too) from the floor to the top, and never the far side
    of a partition, which belongs to the next room.
    """
    front = free & ndimage.binary_dilation(~free, structure=np.ones((3, 3), bool))
    h, w = free.shape
    for r in range(int(rooms.max()) + 1):
        cells = np.argwhere(front & (rooms == r))
        if not len(cells):
            continue
        for _ in range(rng.poisson(config.wall_decor * len(cells) * res)):
            rc = cells[rng.integers(len(cells))]
            half = max(1, int(round(rng.uniform(*config.decor_length) / (2 * res))))
            r0, r1 = max(rc[0] - half, 0), min(rc[0] + half + 1, h)
            c0, c1 = max(rc[1] - half, 0), min(rc[1] + half + 1, w)
            mine = rooms[r0:r1, c0:c1] == r
            hsv = (rng.uniform(), rng.uniform(0.35, 0.9), rng.uniform(0.3, 0.95))
            wall_map[r0:r1, c0:c1, :3][mine] = np.round(np.asarray(colorsys.hsv_to_rgb(*hsv)) * 255)
            wall_map[r0:r1, c0:c1, 3][mine] = rng.choice(
                [PATTERN_NONE, PATTERN_HBANDS, PATTERN_VSTRIPES, PATTERN_CHECKER, PATTERN_WAINSCOT],
                p=[0.4, 0.15, 0.15, 0.15, 0.15],
            )


def build_scene(
    plan: FloorPlan,
    obstacles=(),
    seed: int = 0,
    config: SceneConfig = SceneConfig(),
) -> Scene:
    """Extrudes the plan's walls, adds furniture and paints the rooms (seeded)."""
    free = plan.free
    dist = ndimage.distance_transform_cdt(~free, metric="chessboard")
    solid = (~free) & (dist <= config.shell)
    res, (x0, y0) = plan.resolution, plan.origin
    hz = config.wall_height / 2
    boxes = []
    for r0, r1, c0, c1 in merge_boxes(solid, config.max_box_cells):
        boxes.append(
            [
                x0 + (c0 + c1) * res / 2,
                y0 + (r0 + r1) * res / 2,
                hz,
                (c1 - c0) * res / 2,
                (r1 - r0) * res / 2,
                hz,
            ]
        )
    n_walls = len(boxes)
    rng = np.random.default_rng([seed, 1])
    furn_boxes, cyls = [], []
    for ob in obstacles:
        if ob.kind == "box":
            furn_boxes.append([ob.x, ob.y, ob.height / 2, ob.half_x, ob.half_y, ob.height / 2])
        elif ob.kind == "cylinder":
            cyls.append([ob.x, ob.y, ob.height / 2, ob.half_x, ob.height / 2])
        else:
            raise ValueError(f"{plan.name}: unknown obstacle kind {ob.kind!r}")
    furniture_rgb = rng.uniform(0.15, 0.85, (len(furn_boxes) + len(cyls), 3)).astype(np.float32)
    return Scene(
        plan=plan,
        obstacles=tuple(obstacles),
        boxes=np.asarray(boxes + furn_boxes, np.float32).reshape(-1, 6),
        num_wall_boxes=n_walls,
        cylinders=np.asarray(cyls, np.float32).reshape(-1, 5),
        furniture_rgb=furniture_rgb,
        maps=_appearance(plan, seed, config),
        occupied=(~free) | _footprints(plan, obstacles),
        config=config,
    )


def write_atomic(path: str | os.PathLike, text: str) -> Path:
    """Writes ``text`` to ``path`` atomically (``o4a_jax.checkpoint.write_text_atomic``)."""
    from o4a_jax.checkpoint import write_text_atomic

    path = Path(path)
    write_text_atomic(path, text)
    return path
