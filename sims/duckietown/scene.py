"""From a Duckietown tile map to a scene: painted roads, objects as simple shapes, the Duckiebot.

The road is one textured floor plane: a world-aligned colour map (``WorldMaps``) painted tile by
tile with asphalt, white edge lines, a dashed yellow centre line and red stop lines at the real
widths, plus a label map (yellow line, white line, background) that the renderer reads for the
per-pixel class. Objects (duckies, duckiebots, cones, barriers, signs, ...) are a few boxes and
cylinders each, with their class label, built as an indoor ``Scene`` so that the MJX robot,
physics and renderer of ``sims/indoor`` run them unchanged. No Duckietown texture or mesh is used.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from o4a_jax.duckieformer.controller import (
    BACKGROUND,
    DUCKIE,
    DUCKIEBOT,
    OBSTACLE,
    SIGN,
    WHITE,
    YELLOW,
)
from sims.duckietown.maps import HEADINGS, TileMap
from sims.indoor.floorplan import FREE, FloorPlan
from sims.indoor.mjcf import RobotSpec
from sims.indoor.scene import Scene, SceneConfig


@dataclasses.dataclass(frozen=True)
class RoadSpec:
    """Road markings and colours (metres; RGB in [0, 1]). Widths from gym-duckietown and
    duckietown-world (``shared/data/README.md``).

    Attributes:
      white_width: white edge line width.
      yellow_width: yellow centre line width.
      dash_length: yellow dash length.
      gap_length: gap between yellow dashes.
      stop_width: red stop line width (intersections).
      lane_offset: lane centre from the road centre, as a fraction of the tile size.
      texels_per_tile: resolution of the painted road map.
    """

    white_width: float = 0.048
    yellow_width: float = 0.023
    dash_length: float = 0.042
    gap_length: float = 0.015
    stop_width: float = 0.048
    lane_offset: float = 0.22
    texels_per_tile: int = 128
    asphalt_rgb: tuple[float, float, float] = (0.20, 0.20, 0.22)
    white_rgb: tuple[float, float, float] = (0.95, 0.95, 0.95)
    yellow_rgb: tuple[float, float, float] = (0.95, 0.78, 0.10)
    red_rgb: tuple[float, float, float] = (0.80, 0.10, 0.10)
    floor_rgb: tuple[float, float, float] = (0.48, 0.40, 0.32)
    grass_rgb: tuple[float, float, float] = (0.25, 0.50, 0.20)


@dataclasses.dataclass(frozen=True)
class DuckiebotSpec:
    """The Duckiebot (metres, degrees), from gym-duckietown's simulator.

    The pose (x, y, yaw) is the midpoint of the wheel axle; the body is centred on it.

    Attributes:
      wheel_base: distance between the wheels.
      body: (length, width, height) of the body.
      camera_height: camera above the ground.
      camera_forward: camera ahead of the axle.
      camera_pitch_deg: camera tilted down by this angle.
      vfov_deg: vertical field of view.
      collision_radius: radius of the MJX collision sphere.
      mass: body mass, kg.
      timestep: physics step, seconds.
    """

    wheel_base: float = 0.102
    body: tuple[float, float, float] = (0.18, 0.15, 0.12)
    camera_height: float = 0.108
    camera_forward: float = 0.066
    camera_pitch_deg: float = 19.15
    vfov_deg: float = 75.0
    collision_radius: float = 0.08
    mass: float = 1.2
    timestep: float = 0.025

    def hfov_deg(self, height: int, width: int) -> float:
        """Horizontal FOV of a (height, width) image with this vertical FOV, degrees."""
        half = math.atan(math.tan(math.radians(self.vfov_deg) / 2) * width / height)
        return math.degrees(2 * half)

    def robot_spec(self) -> RobotSpec:
        """The indoor robot build for this Duckiebot."""
        length, width, _ = self.body
        return RobotSpec(
            radius=self.collision_radius,
            body_height=self.body[2],
            mass=self.mass,
            yaw_inertia=self.mass * (length**2 + width**2) / 12,
            timestep=self.timestep,
            camera_height=self.camera_height,
            max_geom_pairs=4,
        )


@dataclasses.dataclass(frozen=True)
class Footprints:
    """Object footprints on the ground as rounded rectangles (for collision checks).

    Attributes:
      centre: (O, 2) world (x, y), metres.
      half: (O, 2) half extents of the rectangle core, metres.
      yaw: (O,) rotation, radians.
      round: (O,) rounding radius (a disc: half = 0, round = radius), metres.
      label: (O,) class id.
    """

    centre: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    round: np.ndarray
    label: np.ndarray


@dataclasses.dataclass(frozen=True)
class DuckietownScene:
    """A map made into geometry.

    Attributes:
      tmap: the map.
      scene: the indoor scene (objects as boxes / cylinders, an all-free plan).
      road_rgbp: (Hm, Wm, 4) uint8 painted road colours (+ pattern code 0); row 0 south,
        with a border of ``PAD`` floor texels (the map's south-west corner is texel (PAD, PAD)).
      road_label: (Hm, Wm) int32 class per texel (BACKGROUND, WHITE or YELLOW).
      texel: texel size, metres.
      box_label, cylinder_label: class id of each box and cylinder of ``scene``.
      footprints: object footprints for collisions.
      road: the RoadSpec used.
    """

    tmap: TileMap
    scene: Scene
    road_rgbp: np.ndarray
    road_label: np.ndarray
    texel: float
    box_label: np.ndarray
    cylinder_label: np.ndarray
    footprints: Footprints
    road: RoadSpec


def _cross(a, b):
    return a[0] * b[..., 1] - a[1] * b[..., 0]


def _dot(a, b):
    return a[0] * b[..., 0] + a[1] * b[..., 1]


def paint_tile(kind: str, orient: str, local: np.ndarray, size: float, road: RoadSpec):
    """Colour index and class of texels of one tile.

    Args:
      kind, orient: the tile.
      local: (..., 2) texel centres relative to the tile centre (x east, y north), metres.
      size: tile size, metres.
      road: markings.

    Returns:
      (paint (...,) int: 0 asphalt, 1 white, 2 yellow, 3 red, 4 floor, 5 grass; label (...,)).
    """
    half = size / 2
    shape = local.shape[:-1]
    paint = np.zeros(shape, np.int32)
    if kind in ("floor", "empty"):
        return np.full(shape, 4), np.full(shape, BACKGROUND)
    if kind == "grass":
        return np.full(shape, 5), np.full(shape, BACKGROUND)
    if kind == "asphalt":
        return paint, np.full(shape, BACKGROUND)
    period = road.dash_length + road.gap_length
    if kind == "straight":
        h = np.asarray(HEADINGS[orient], np.float64)
        lat, along = _cross(h, local), _dot(h, local) + half
        outside = np.zeros(shape, bool)
    elif kind in ("curve_left", "curve_right"):
        h = np.asarray(HEADINGS[orient], np.float64)
        turn = np.array([-h[1], h[0]]) if kind == "curve_left" else np.array([h[1], -h[0]])
        pivot = (-h + turn) * half  # the corner between the entry and exit sides
        q = local - pivot
        r = np.hypot(q[..., 0], q[..., 1])
        lat = half - r  # from the centre line towards the pivot
        along = half * np.arctan2(np.abs(_cross(-turn, q)), _dot(-turn, q))
        outside = r > size
    else:  # intersections: closed sides get a white line, entries a red stop line
        from sims.duckietown.maps import tile_openings

        opens = set(tile_openings(kind, orient))
        label = np.full(shape, BACKGROUND)
        for d in HEADINGS.values():
            d = np.asarray(d, np.float64)
            edge = _dot(d, local)  # distance towards side d
            side = _cross(d, local)  # positive to the left looking out through side d
            if tuple(int(v) for v in d) in opens:
                # traffic enters through side d heading -d; its lane is to the left of d
                stop = (edge > half - road.stop_width) & (side > road.yellow_width / 2)
                stop &= side < half - road.white_width
                paint[stop] = 3
            else:
                white = edge > half - road.white_width
                paint[white], label[white] = 1, WHITE
        # inner corners between two openings: a quarter disc of white line
        for cx in (-half, half):
            for cy in (-half, half):
                corner = np.hypot(local[..., 0] - cx, local[..., 1] - cy) < road.white_width
                paint[corner], label[corner] = 1, WHITE
        return paint, label
    label = np.full(shape, BACKGROUND)
    white = np.abs(lat) > half - road.white_width
    yellow = (np.abs(lat) < road.yellow_width / 2) & (np.mod(along, period) < road.dash_length)
    paint[white], label[white] = 1, WHITE
    paint[yellow], label[yellow] = 2, YELLOW
    paint[outside], label[outside] = 4, BACKGROUND
    return paint, label


def paint_road(tmap: TileMap, road: RoadSpec = RoadSpec()) -> tuple[np.ndarray, np.ndarray, float]:
    """(rgbp (Hm, Wm, 4) uint8, label (Hm, Wm) int32, texel size) of the whole map, row 0 south,
    with ``PAD`` texels of floor around it."""
    n = road.texels_per_tile
    size = tmap.tile_size
    rows, cols = tmap.shape
    texel = size / n
    offs = (np.arange(n) + 0.5) * texel - size / 2
    xx, yy = np.meshgrid(offs, offs)  # row index = +y
    local = np.stack([xx, yy], -1)
    palette = np.array(
        [road.asphalt_rgb, road.white_rgb, road.yellow_rgb, road.red_rgb, road.floor_rgb]
        + [road.grass_rgb]
    )
    rgbp = np.zeros((rows * n, cols * n, 4), np.uint8)
    label = np.zeros((rows * n, cols * n), np.int32)
    for r in range(rows):
        for c in range(cols):
            paint, lab = paint_tile(tmap.kinds[r][c], tmap.orientations[r][c], local, size, road)
            r0 = (rows - 1 - r) * n
            rgbp[r0 : r0 + n, c * n : (c + 1) * n, :3] = np.round(palette[paint] * 255)
            label[r0 : r0 + n, c * n : (c + 1) * n] = lab
    # a border of floor: the renderer clamps lookups outside the map to the edge texels
    floor = np.append(np.round(np.asarray(road.floor_rgb) * 255), 0).astype(np.uint8)
    rgbp = np.pad(rgbp, ((PAD, PAD), (PAD, PAD), (0, 0)))
    rgbp[:PAD], rgbp[-PAD:], rgbp[:, :PAD], rgbp[:, -PAD:] = floor, floor, floor, floor
    label = np.pad(label, PAD, constant_values=BACKGROUND)
    return rgbp, label, texel


PAD = 2  # texels of floor around the painted map (its origin is at -PAD texels)


# (kind family) -> default height, metres
DEFAULT_HEIGHT = {
    "duckie": 0.06,
    "duckiebot": 0.12,
    "cone": 0.08,
    "barrier": 0.08,
    "sign": 0.18,
    "trafficlight": 0.3,
    "tree": 0.3,
    "house": 0.4,
    "building": 0.6,
    "bus": 0.2,
    "truck": 0.2,
}


def object_parts(family: str, height: float):
    """Simple shapes of an object in its own frame (x forward), scaled to ``height``.

    Returns:
      (parts, label, footprint): parts are ("box", x, y, z, hx, hy, hz, rgb) or
      ("cyl", x, y, z, r, hh, rgb) with z the centre height; footprint (hx, hy, round).
    """
    k = height / DEFAULT_HEIGHT[family]
    yellow, orange, dark = (1.0, 0.85, 0.05), (1.0, 0.45, 0.05), (0.12, 0.12, 0.14)
    if family == "duckie":
        parts = [
            ("cyl", 0.0, 0.0, 0.02 * k, 0.025 * k, 0.02 * k, yellow),
            ("cyl", 0.008 * k, 0.0, 0.05 * k, 0.015 * k, 0.01 * k, yellow),
            ("box", 0.027 * k, 0.0, 0.048 * k, 0.006 * k, 0.007 * k, 0.003 * k, orange),
        ]
        return parts, DUCKIE, (0.0, 0.0, 0.025 * k)
    if family == "duckiebot":
        length, width, h = 0.18 * k, 0.15 * k, 0.12 * k
        parts = [
            ("box", 0.0, 0.0, h * 0.4, length / 2, width / 2, h * 0.35, dark),
            ("box", 0.0, 0.0, h * 0.85, length * 0.3, width * 0.35, h * 0.1, (0.2, 0.2, 0.6)),
        ]
        return parts, DUCKIEBOT, (length / 2, width / 2, 0.0)
    if family == "cone":
        parts = [
            ("cyl", 0.0, 0.0, 0.01 * k, 0.03 * k, 0.01 * k, orange),
            ("cyl", 0.0, 0.0, 0.05 * k, 0.017 * k, 0.03 * k, orange),
        ]
        return parts, OBSTACLE, (0.0, 0.0, 0.03 * k)
    if family == "barrier":
        parts = [("box", 0.0, 0.0, 0.04 * k, 0.02 * k, 0.12 * k, 0.04 * k, (0.85, 0.25, 0.15))]
        return parts, OBSTACLE, (0.02 * k, 0.12 * k, 0.0)
    if family == "sign":
        parts = [
            ("cyl", 0.0, 0.0, 0.07 * k, 0.006 * k, 0.07 * k, (0.55, 0.55, 0.55)),
            ("box", 0.008 * k, 0.0, 0.155 * k, 0.003 * k, 0.032 * k, 0.025 * k, (0.85, 0.2, 0.2)),
        ]
        return parts, SIGN, (0.0, 0.0, 0.01 * k)
    if family == "tree":
        parts = [
            ("cyl", 0.0, 0.0, 0.05 * k, 0.02 * k, 0.05 * k, (0.4, 0.25, 0.1)),
            ("cyl", 0.0, 0.0, 0.2 * k, 0.09 * k, 0.1 * k, (0.15, 0.45, 0.15)),
        ]
        return parts, OBSTACLE, (0.0, 0.0, 0.02 * k)
    # houses, buildings, buses, trucks, traffic lights: one box
    hx, hy = {"trafficlight": (0.02, 0.02), "bus": (0.15, 0.06), "truck": (0.13, 0.06)}.get(
        family, (0.15, 0.15)
    )
    parts = [("box", 0.0, 0.0, height / 2, hx * k, hy * k, height / 2, (0.6, 0.55, 0.5))]
    return parts, OBSTACLE, (hx * k, hy * k, 0.0)


def build_scene(
    tmap: TileMap, road: RoadSpec = RoadSpec(), bot: DuckiebotSpec = DuckiebotSpec()
) -> DuckietownScene:
    """Paints the road and builds the objects of ``tmap``."""
    rgbp, label, texel = paint_road(tmap, road)
    boxes, box_yaw, box_rgb, box_label = [], [], [], []
    cyls, cyl_rgb, cyl_label = [], [], []
    fp = {"centre": [], "half": [], "yaw": [], "round": [], "label": []}
    for obj in tmap.objects:
        family = obj.family
        height = obj.height or DEFAULT_HEIGHT[family]
        parts, lab, (fhx, fhy, fr) = object_parts(family, height)
        c, s = math.cos(obj.yaw), math.sin(obj.yaw)
        for part in parts:
            px, py = obj.x + c * part[1] - s * part[2], obj.y + s * part[1] + c * part[2]
            if part[0] == "box":
                boxes.append([px, py, part[3], part[4], part[5], part[6]])
                box_yaw.append(obj.yaw)
                box_rgb.append(part[7])
                box_label.append(lab)
            else:
                cyls.append([px, py, part[3], part[4], part[5]])
                cyl_rgb.append(part[6])
                cyl_label.append(lab)
        fp["centre"].append((obj.x, obj.y))
        fp["half"].append((fhx, fhy))
        fp["yaw"].append(obj.yaw)
        fp["round"].append(fr)
        fp["label"].append(lab)
    width, height = tmap.extent
    cell = tmap.tile_size / 8
    grid = (max(3, int(round(height / cell))), max(3, int(round(width / cell))))
    plan = FloorPlan(np.full(grid, FREE, np.uint8), cell, (0.0, 0.0), tmap.name)
    maps = np.zeros((2,) + grid + (4,), np.uint8)
    maps[1, ..., :3] = np.round(np.asarray(road.asphalt_rgb) * 255)
    scene = Scene(
        plan=plan,
        obstacles=(),
        boxes=np.asarray(boxes, np.float32).reshape(-1, 6),
        num_wall_boxes=0,
        cylinders=np.asarray(cyls, np.float32).reshape(-1, 5),
        furniture_rgb=np.asarray(box_rgb + cyl_rgb, np.float32).reshape(-1, 3),
        maps=maps,
        occupied=np.zeros(grid, bool),
        config=SceneConfig(ceiling=False),
        box_yaw=np.asarray(box_yaw, np.float32),
    )
    footprints = Footprints(
        centre=np.asarray(fp["centre"], np.float32).reshape(-1, 2),
        half=np.asarray(fp["half"], np.float32).reshape(-1, 2),
        yaw=np.asarray(fp["yaw"], np.float32),
        round=np.asarray(fp["round"], np.float32),
        label=np.asarray(fp["label"], np.int32),
    )
    return DuckietownScene(
        tmap=tmap,
        scene=scene,
        road_rgbp=rgbp,
        road_label=label,
        texel=texel,
        box_label=np.asarray(box_label, np.int32),
        cylinder_label=np.asarray(cyl_label, np.int32),
        footprints=footprints,
        road=road,
    )
