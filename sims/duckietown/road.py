"""Road markings as a pure function of a world point: what is painted where, and its class.

Every tile kind is drawn analytically from the point's position in its tile, at the real widths:
white edge lines, a dashed yellow centre line, curves about the corner they turn around;
intersections (3-way, 4-way) get a white line along each closed side, a red stop line across
the incoming lane of each entry and white corner marks; off-road tiles are the lab floor, grass,
asphalt or the calibration mat's checkerboard; floor tags (AprilTags) are black-and-white
squares. The renderer evaluates this at every floor hit (exact at any resolution, nothing to
store per texel) and ``scene.paint_road`` at texel centres for the MJX world's texture.

Tile grids here are indexed ``[j, i]``: j the row counted from the south, i the column, with a
border of one empty tile all round (so tags just outside the map are drawn too).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from sims.duckietown.labels import BACKGROUND, WHITE, YELLOW

# tile kind codes
EMPTY, FLOOR, ASPHALT, GRASS, CALIBRATION = 0, 1, 2, 3, 4
STRAIGHT, CURVE_LEFT, CURVE_RIGHT, THREEWAY_LEFT, THREEWAY_RIGHT, FOURWAY = 5, 6, 7, 8, 9, 10
KIND_CODES = {
    "empty": EMPTY,
    "floor": FLOOR,
    "asphalt": ASPHALT,
    "grass": GRASS,
    "calibration_tile": CALIBRATION,
    "straight": STRAIGHT,
    "curve_left": CURVE_LEFT,
    "curve_right": CURVE_RIGHT,
    "3way_left": THREEWAY_LEFT,
    "3way_right": THREEWAY_RIGHT,
    "4way": FOURWAY,
}
ORIENT_CODES = {"N": 0, "E": 1, "S": 2, "W": 3, "": 0}
HEADING_VECS = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]], np.float32)  # N E S W

# paint codes (what the surface is made of)
PAINT_MAT, PAINT_WHITE, PAINT_YELLOW, PAINT_RED = 0, 1, 2, 3
PAINT_FLOOR, PAINT_GRASS, PAINT_PAPER, PAINT_INK = 4, 5, 6, 7
NUM_PAINTS = 8
PAINT_LABELS = np.array(
    [BACKGROUND, WHITE, YELLOW, BACKGROUND, BACKGROUND, BACKGROUND, BACKGROUND, BACKGROUND],
    np.int32,
)


@dataclasses.dataclass(frozen=True)
class RoadSpec:
    """Road markings and their flat colours (metres; RGB in [0, 1]). Widths from gym-duckietown
    and duckietown-world (``shared/data/README.md``).

    Attributes:
      white_width: white edge line width.
      yellow_width: yellow centre line width.
      dash_length: yellow dash length.
      gap_length: gap between yellow dashes.
      stop_width: red stop line width (intersections).
      lane_offset: lane centre from the road centre, as a fraction of the tile size.
      texels_per_tile: resolution of the painted texture of the MJX world.
      calibration_squares: squares per side of the calibration mat's checkerboard.
      *_rgb: flat colours of the paints (the realistic look varies them per episode).
    """

    white_width: float = 0.048
    yellow_width: float = 0.023
    dash_length: float = 0.042
    gap_length: float = 0.015
    stop_width: float = 0.048
    lane_offset: float = 0.22
    texels_per_tile: int = 128
    calibration_squares: int = 6
    asphalt_rgb: tuple[float, float, float] = (0.20, 0.20, 0.22)
    white_rgb: tuple[float, float, float] = (0.95, 0.95, 0.95)
    yellow_rgb: tuple[float, float, float] = (0.95, 0.78, 0.10)
    red_rgb: tuple[float, float, float] = (0.80, 0.10, 0.10)
    floor_rgb: tuple[float, float, float] = (0.48, 0.40, 0.32)
    grass_rgb: tuple[float, float, float] = (0.25, 0.50, 0.20)
    paper_rgb: tuple[float, float, float] = (0.92, 0.92, 0.90)
    ink_rgb: tuple[float, float, float] = (0.05, 0.05, 0.05)

    def palette(self) -> np.ndarray:
        """(NUM_PAINTS, 3) float32 flat colour per paint code."""
        return np.array(
            [
                self.asphalt_rgb,
                self.white_rgb,
                self.yellow_rgb,
                self.red_rgb,
                self.floor_rgb,
                self.grass_rgb,
                self.paper_rgb,
                self.ink_rgb,
            ],
            np.float32,
        )


ROAD = RoadSpec()  # the default markings


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _rot_left(v):
    return jnp.stack([-v[..., 1], v[..., 0]], -1)


def lane_lines(lat, along, size: float, road: RoadSpec):
    """(white (...,) bool, yellow (...,) bool) of a road frame: ``lat`` from the centre line,
    ``along`` the distance along it (for the dashes), metres."""
    half = size / 2
    period = road.dash_length + road.gap_length
    white = jnp.abs(lat) > half - road.white_width
    yellow = (jnp.abs(lat) < road.yellow_width / 2) & (jnp.mod(along, period) < road.dash_length)
    return white, yellow


def road_frame(kind, heading, local, size: float):
    """(lat, along, in_road) of points in a straight or curve tile's road frame.

    Args:
      kind: (...,) tile kind codes (only STRAIGHT / CURVE_* are meaningful).
      heading: (..., 2) unit heading of the tile's orientation.
      local: (..., 2) point minus the tile centre, metres.
      size: tile size, metres.
    """
    half = size / 2
    lat_s = _cross(heading, local)
    along_s = _dot(heading, local) + half
    turn = jnp.where((kind == CURVE_LEFT)[..., None], _rot_left(heading), -_rot_left(heading))
    pivot = (turn - heading) * half  # the corner between the entry and exit sides
    q = local - pivot
    r = jnp.sqrt(jnp.maximum(_dot(q, q), 1e-12))
    lat_c = half - r
    along_c = half * jnp.arctan2(jnp.abs(_cross(-turn, q)), _dot(-turn, q))
    curve = (kind == CURVE_LEFT) | (kind == CURVE_RIGHT)
    lat = jnp.where(curve, lat_c, lat_s)
    along = jnp.where(curve, along_c, along_s)
    in_road = jnp.where(curve, r <= size, True)
    return lat, along, in_road


def _intersection(opens, local, size, road: RoadSpec):
    """(white, red) of points in an intersection tile with openings ``opens`` (..., 4) N E S W."""
    half = size / 2
    d = jnp.asarray(HEADING_VECS)  # (4, 2)
    lx, ly = local[..., 0:1], local[..., 1:2]  # (..., 1)
    dx, dy = (
        d[:, 0].reshape((1,) * (local.ndim - 1) + (4,)),
        d[:, 1].reshape((1,) * (local.ndim - 1) + (4,)),
    )
    edge = lx * dx + ly * dy  # (..., 4) distance towards side d
    side = dx * ly - dy * lx  # positive to the left looking out through side d
    near = edge > half - road.stop_width
    # traffic entering through side d heads -d: its lane is on the left of d, looking out
    stop = near & (side > road.yellow_width / 2) & (side < half - road.white_width)
    red = jnp.any(opens & stop, -1)
    white = jnp.any(~opens & (edge > half - road.white_width), -1)
    corner = jnp.abs(jnp.abs(local) - half)  # (..., 2) distances to the nearest corner lines
    white = white | (corner[..., 0] ** 2 + corner[..., 1] ** 2 < road.white_width**2)
    return white, red


def _tag_paint(tags, tile_tags, gi, gj, xy):
    """(is_tag (P,) bool, ink (P,) bool) of floor tags at points ``xy`` (P, 2).

    A tag is its black square of side ``size`` (an 8 x 8 cell grid: a black border of one
    cell around 6 x 6 data cells, seeded from its id) inside a white margin of one cell.
    """
    pose, size, tag_id = tags
    rows, cols, per_tile = tile_tags.shape
    idx = tile_tags[jnp.clip(gj, 0, rows - 1), jnp.clip(gi, 0, cols - 1)]  # (P, K)
    ok = (idx >= 0) & ((gi >= 0) & (gi < cols) & (gj >= 0) & (gj < rows))[:, None]
    k = jnp.maximum(idx, 0)
    rel = xy[:, None, :] - pose[k][..., :2]  # (P, K, 2)
    c, s = jnp.cos(pose[k][..., 2]), jnp.sin(pose[k][..., 2])
    u = (c * rel[..., 0] + s * rel[..., 1]) / size[k]
    v = (-s * rel[..., 0] + c * rel[..., 1]) / size[k]
    cell_u, cell_v = jnp.floor((u + 0.5) * 8), jnp.floor((v + 0.5) * 8)
    inside_margin = ok & (jnp.abs(u) <= 0.5 + 1 / 8) & (jnp.abs(v) <= 0.5 + 1 / 8)
    inside_black = ok & (jnp.abs(u) <= 0.5) & (jnp.abs(v) <= 0.5)
    border = (cell_u <= 0) | (cell_u >= 7) | (cell_v <= 0) | (cell_v >= 7)
    code = cell_u.astype(jnp.uint32) * 8 + cell_v.astype(jnp.uint32)
    bit = (hash_u32(tag_id[k].astype(jnp.uint32) * 97 + code) >> 7) & 1
    ink = inside_black & (border | (bit == 1))
    return jnp.any(inside_margin, -1), jnp.any(ink, -1)


def hash_u32(x: jax.Array) -> jax.Array:
    """A 32-bit integer hash (lowbias32), elementwise on uint32 (for seeded procedural noise)."""
    x = x.astype(jnp.uint32)
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def paint_at(grid, tags, xy: jax.Array, size: float, road: RoadSpec):
    """(paint (P,) int32, label (P,) int32, tile (P, 2) int32 [gj, gi]) at world points (P, 2).

    Args:
      grid: (kind (Rg, Cg) int32, heading (Rg, Cg) int32, opens (Rg, Cg, 4) bool), [j, i] with a
        one-tile border (grid index = tile index + 1).
      tags: ((T, 3) pose x y yaw, (T,) size, (T,) id) floor tags and (Rg, Cg, K) tile index.
      xy: (P, 2) world points, metres.
      size: tile size, metres (static: the maps of one stack share it).
      road: markings.
    """
    kind_grid, heading_grid, opens_grid = (jnp.asarray(a) for a in grid)
    rows, cols = kind_grid.shape
    gi = jnp.floor(xy[:, 0] / size).astype(jnp.int32) + 1
    gj = jnp.floor(xy[:, 1] / size).astype(jnp.int32) + 1
    inside = (gi >= 0) & (gi < cols) & (gj >= 0) & (gj < rows)
    ci, cj = jnp.clip(gi, 0, cols - 1), jnp.clip(gj, 0, rows - 1)
    kind = jnp.where(inside, kind_grid[cj, ci], EMPTY)
    heading = jnp.asarray(HEADING_VECS)[heading_grid[cj, ci]]
    opens = opens_grid[cj, ci]
    centre = jnp.stack([(gi - 0.5) * size, (gj - 0.5) * size], -1)
    local = xy - centre
    lat, along, in_road = road_frame(kind, heading, local, size)
    white_r, yellow_r = lane_lines(lat, along, size, road)
    white_i, red_i = _intersection(opens, local, size, road)
    lane_tile = (kind >= STRAIGHT) & (kind <= CURVE_RIGHT)
    cross_tile = kind >= THREEWAY_LEFT
    white = jnp.where(lane_tile, white_r & in_road, cross_tile & white_i)
    yellow = lane_tile & yellow_r & in_road
    red = cross_tile & red_i & ~white_i
    squares = road.calibration_squares
    cu = jnp.floor((local[:, 0] / size + 0.5) * squares).astype(jnp.int32)
    cv = jnp.floor((local[:, 1] / size + 0.5) * squares).astype(jnp.int32)
    checker_ink = (cu + cv) % 2 == 0
    paint = jnp.select(
        [
            kind == EMPTY,
            kind == FLOOR,
            kind == GRASS,
            kind == ASPHALT,
            kind == CALIBRATION,
        ],
        [
            jnp.full_like(kind, PAINT_FLOOR),
            jnp.full_like(kind, PAINT_FLOOR),
            jnp.full_like(kind, PAINT_GRASS),
            jnp.full_like(kind, PAINT_MAT),
            jnp.where(checker_ink, PAINT_INK, PAINT_PAPER),
        ],
        PAINT_MAT,
    )
    paint = jnp.where(white, PAINT_WHITE, jnp.where(yellow, PAINT_YELLOW, paint))
    paint = jnp.where(red, PAINT_RED, paint)
    (tag_pose, tag_size, tag_id), tile_tags = jax.tree.map(jnp.asarray, tags)
    is_tag, ink = _tag_paint((tag_pose, tag_size, tag_id), tile_tags, gi, gj, xy)
    paint = jnp.where(is_tag, jnp.where(ink, PAINT_INK, PAINT_PAPER), paint)
    label = jnp.asarray(PAINT_LABELS)[paint]
    return paint.astype(jnp.int32), label, jnp.stack([gj, gi], -1)


def tile_grid(tmap, shape: tuple[int, int] | None = None):
    """Host arrays (kind, heading, opens) of a map, ``[j, i]`` with a one-tile empty border.

    Args:
      tmap: the TileMap.
      shape: (Rg, Cg) to pad to (at least rows + 2, cols + 2); None: exactly that.

    Returns:
      kind (Rg, Cg) int32, heading (Rg, Cg) int32 (N E S W = 0..3), opens (Rg, Cg, 4) bool.
    """
    from sims.duckietown.maps import HEADINGS, ORIENTATIONS

    rows, cols = tmap.shape
    rg, cg = shape or (rows + 2, cols + 2)
    if rg < rows + 2 or cg < cols + 2:
        raise ValueError(f"grid {shape} smaller than the map {tmap.shape} plus its border")
    kind = np.zeros((rg, cg), np.int32)
    heading = np.zeros((rg, cg), np.int32)
    opens = np.zeros((rg, cg, 4), bool)
    for r in range(rows):
        for c in range(cols):
            j, i = rows - 1 - r + 1, c + 1
            kind[j, i] = KIND_CODES[tmap.kinds[r][c]]
            heading[j, i] = ORIENT_CODES[tmap.orientations[r][c]]
            for d in tmap.openings(r, c):
                opens[j, i, ORIENTATIONS.index(next(k for k, v in HEADINGS.items() if v == d))] = 1
    return kind, heading, opens


def floor_tags(tmap, grid_shape: tuple[int, int], count: int | None = None, per_tile=None):
    """Host arrays of the map's floor tags and the per-tile index that finds them.

    Returns:
      ((pose (T, 3), size (T,), id (T,)), tile_tags (Rg, Cg, K) int32 indices, -1 for none),
      padded to ``count`` tags and ``per_tile`` indices per tile (None: as needed, >= 1).
    """
    tags = [o for o in tmap.objects if o.family == "floor_tag"]
    size = tmap.tile_size
    count = max(count or 0, len(tags), 1)
    pose = np.zeros((count, 3), np.float32)
    side = np.full(count, 0.08, np.float32)
    ids = np.zeros(count, np.int32)
    cells: dict[tuple[int, int], list[int]] = {}
    rg, cg = grid_shape
    for k, tag in enumerate(tags):
        pose[k] = (tag.x, tag.y, tag.yaw)
        side[k] = tag.tag_size or 0.08
        ids[k] = max(tag.tag_id, 0) if tag.tag_id >= 0 else k
        reach = side[k] * (0.5 + 1 / 8) * math.sqrt(2)  # the margin's circumradius
        for gj in range(
            int(math.floor((tag.y - reach) / size)) + 1, int((tag.y + reach) // size) + 2
        ):
            for gi in range(
                int(math.floor((tag.x - reach) / size)) + 1, int((tag.x + reach) // size) + 2
            ):
                if 0 <= gj < rg and 0 <= gi < cg:
                    cells.setdefault((gj, gi), []).append(k)
    need = max([len(v) for v in cells.values()] + [1])
    per_tile = max(per_tile or 0, need)
    tile_tags = np.full((rg, cg, per_tile), -1, np.int32)
    for (gj, gi), ks in cells.items():
        tile_tags[gj, gi, : len(ks)] = ks
    return (pose, side, ids), tile_tags
