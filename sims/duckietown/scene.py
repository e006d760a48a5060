"""From a Duckietown tile map to geometry: objects as simple shapes, the Duckiebot, the painted
road of the MJX world.

Every object family of the official collection is a few boxes, cylinders and spheres in its own
frame (x forward, y left, z up), scaled to the object's height, with its class label
(``object_parts``); no Duckietown texture or mesh is used. ``build_scene`` makes the indoor
``Scene`` that the MJX world (``env.py``) runs, with the road painted into a texture by the same
markings function the ray-cast camera evaluates per pixel (``road.paint_at``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sims.duckietown.labels import DUCKIE, DUCKIEBOT, OBSTACLE, SIGN
from sims.duckietown.maps import TileMap
from sims.duckietown.road import ROAD, RoadSpec, floor_tags, paint_at, tile_grid
from sims.render.geoms import PATTERN_CHECKER, PATTERN_HBANDS, PATTERN_NONE, PATTERN_VSTRIPES

if TYPE_CHECKING:  # the MJX world's types; imported where used, so the camera needs no MuJoCo
    from sims.indoor.mjcf import RobotSpec
    from sims.indoor.scene import Scene

__all__ = [
    "DEFAULT_HEIGHT",
    "DuckiebotSpec",
    "DuckietownScene",
    "Footprints",
    "Part",
    "RoadSpec",
    "build_scene",
    "object_parts",
    "paint_road",
]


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
      vfov_deg: vertical field of view of the (undistorted) pinhole camera.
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

    def camera(self, pose: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(pos (3,), mat (3, 3)) of the front camera at pose (x, y, yaw); MuJoCo's camera frame
        (columns: x right, y up, z backwards)."""
        yaw = pose[2]
        pitch = math.radians(self.camera_pitch_deg)
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        zero = jnp.zeros_like(c)
        forward = jnp.stack([c * math.cos(pitch), s * math.cos(pitch), zero - math.sin(pitch)])
        right = jnp.stack([s, -c, zero])
        up = jnp.cross(-forward, right)
        x, y = pose[0] + self.camera_forward * c, pose[1] + self.camera_forward * s
        pos = jnp.stack([x, y, zero + self.camera_height])
        return pos, jnp.stack([right, up, -forward], axis=1)

    def robot_spec(self) -> RobotSpec:
        """The indoor robot build for this Duckiebot."""
        from sims.indoor.mjcf import RobotSpec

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


class Part(NamedTuple):
    """One shape of an object, in the object's frame (x forward, y left, z up), metres.

    Attributes:
      shape: "box" (size = half extents), "cylinder" (size = (radius, half height, 0), axis z)
        or "sphere" (size = (radius, 0, 0)).
      pos: (x, y, z) centre.
      size: see ``shape``.
      rgb: main colour in [0, 1].
      rgb2: second colour of the pattern.
      pattern: a ``sims.render`` pattern code (stripes, bands, checker).
      pattern_scale: the pattern's period, metres.
    """

    shape: str
    pos: tuple[float, float, float]
    size: tuple[float, float, float]
    rgb: tuple[float, float, float]
    rgb2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pattern: int = PATTERN_NONE
    pattern_scale: float = 1.0


# (family) -> default height, metres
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
    "checkerboard": 0.17,
    "watchtower": 0.8,
    "floor_tag": 0.001,
    "generic": 0.1,
}

_YELLOW, _ORANGE, _DARK, _BLACK = (
    (1.0, 0.85, 0.05),
    (1.0, 0.45, 0.05),
    (0.14, 0.14, 0.16),
    (0.03,) * 3,
)
_WHITE, _GREY, _RED = (0.93, 0.93, 0.93), (0.55, 0.55, 0.57), (0.80, 0.12, 0.10)
SIGN_COLOURS = {
    "sign_stop": _RED,
    "sign_do_not_enter": _RED,
    "sign_yield": (0.95, 0.9, 0.9),
    "sign_t_light_ahead": (0.95, 0.8, 0.1),
    "sign_duck_crossing": (0.95, 0.8, 0.1),
    "sign_pedestrian": (0.15, 0.35, 0.75),
    "sign_parking": (0.15, 0.35, 0.75),
    "sign_blank": _WHITE,
}


def _box(pos, half, rgb, **kw):
    return Part("box", pos, half, rgb, **kw)


def _cyl(pos, radius, half_height, rgb):
    return Part("cylinder", pos, (radius, half_height, 0.0), rgb)


def _sphere(pos, radius, rgb):
    return Part("sphere", pos, (radius, 0.0, 0.0), rgb)


def object_parts(family: str, height: float, kind: str = "") -> tuple[list[Part], int, tuple]:
    """The shapes, class and footprint of an object of ``family``, scaled to ``height`` (m).

    Returns:
      (parts, label, footprint (half length, half width, rounding radius)).
    """
    k = height / DEFAULT_HEIGHT[family]
    s = lambda *v: tuple(x * k for x in v)  # noqa: E731  (scale metres by the height ratio)
    if family == "duckie":
        parts = [
            _sphere(s(0.0, 0.0, 0.022), 0.024 * k, _YELLOW),
            _sphere(s(0.012, 0.0, 0.048), 0.015 * k, _YELLOW),
            _box(s(0.028, 0.0, 0.046), s(0.007, 0.007, 0.003), _ORANGE),
        ]
        return parts, DUCKIE, (0.0, 0.0, 0.025 * k)
    if family == "duckiebot":
        parts = [
            _box(s(0.0, 0.0, 0.045), s(0.09, 0.055, 0.025), _DARK),
            _box(s(-0.01, 0.0, 0.085), s(0.07, 0.05, 0.015), (0.22, 0.22, 0.28)),
            _box(s(-0.02, 0.0, 0.11), s(0.045, 0.045, 0.01), (0.1, 0.1, 0.12)),
            _box(s(0.0, 0.066, 0.033), s(0.033, 0.01, 0.033), _BLACK),
            _box(s(0.0, -0.066, 0.033), s(0.033, 0.01, 0.033), _BLACK),
            _box(s(0.091, 0.04, 0.045), s(0.002, 0.008, 0.006), (1.0, 1.0, 0.95)),
            _box(s(0.091, -0.04, 0.045), s(0.002, 0.008, 0.006), (1.0, 1.0, 0.95)),
        ]
        return parts, DUCKIEBOT, (0.09 * k, 0.076 * k, 0.0)
    if family == "cone":
        parts = [
            _box(s(0.0, 0.0, 0.004), s(0.03, 0.03, 0.004), _ORANGE),
            _cyl(s(0.0, 0.0, 0.026), 0.022 * k, 0.018 * k, _ORANGE),
            _cyl(s(0.0, 0.0, 0.05), 0.0185 * k, 0.006 * k, _WHITE),
            _cyl(s(0.0, 0.0, 0.068), 0.014 * k, 0.012 * k, _ORANGE),
        ]
        return parts, OBSTACLE, (0.0, 0.0, 0.03 * k)
    if family == "barrier":
        stripes = dict(rgb2=_WHITE, pattern=PATTERN_VSTRIPES, pattern_scale=0.03 * k)
        parts = [
            _box(s(0.0, 0.1, 0.03), s(0.012, 0.008, 0.03), _WHITE),
            _box(s(0.0, -0.1, 0.03), s(0.012, 0.008, 0.03), _WHITE),
            _box(s(0.0, 0.0, 0.062), s(0.008, 0.12, 0.016), _RED, **stripes),
        ]
        return parts, OBSTACLE, (0.012 * k, 0.12 * k, 0.0)
    if family == "sign":
        symbol = SIGN_COLOURS.get(kind, (0.2, 0.4, 0.8))
        top = height
        parts = [
            _cyl((0.0, 0.0, (top - 0.035 * k) / 2), 0.005 * k, (top - 0.035 * k) / 2, _GREY),
            _box((0.0, 0.0, top - 0.03 * k), s(0.003, 0.03, 0.03), symbol),
            _box((0.0, 0.0, top - 0.095 * k), s(0.003, 0.034, 0.034), _WHITE),
            _box((0.0035 * k, 0.0, top - 0.095 * k), s(0.0008, 0.024, 0.024), _BLACK),
        ]
        return parts, SIGN, (0.0, 0.0, 0.01 * k)
    if family == "trafficlight":
        parts = [
            _cyl((0.0, 0.0, height / 2), 0.01 * k, height / 2, _GREY),
            _box((0.0, 0.0, height - 0.05 * k), s(0.025, 0.025, 0.05), _DARK),
        ]
        for dz, rgb in (
            (0.03, (0.9, 0.1, 0.1)),
            (0.0, (0.95, 0.75, 0.1)),
            (-0.03, (0.1, 0.8, 0.2)),
        ):
            parts.append(
                _box((0.026 * k, 0.0, height - (0.05 - dz) * k), s(0.002, 0.01, 0.01), rgb)
            )
        return parts, SIGN, (0.025 * k, 0.025 * k, 0.0)
    if family == "tree":
        parts = [
            _cyl(s(0.0, 0.0, 0.06), 0.02 * k, 0.06 * k, (0.4, 0.26, 0.12)),
            _sphere(s(0.0, 0.0, 0.18), 0.09 * k, (0.16, 0.45, 0.16)),
            _sphere(s(0.0, 0.0, 0.255), 0.06 * k, (0.2, 0.52, 0.2)),
        ]
        return parts, OBSTACLE, (0.0, 0.0, 0.07 * k)
    if family == "house":
        parts = [
            _box(s(0.0, 0.0, 0.13), s(0.15, 0.15, 0.13), (0.82, 0.72, 0.56)),
            _box(s(0.0, 0.0, 0.32), s(0.165, 0.165, 0.06), (0.55, 0.2, 0.15)),
            _box(s(0.151, 0.0, 0.06), s(0.002, 0.03, 0.06), (0.3, 0.2, 0.12)),
        ]
        return parts, OBSTACLE, (0.165 * k, 0.165 * k, 0.0)
    if family == "building":
        windows = dict(rgb2=(0.25, 0.3, 0.38), pattern=PATTERN_HBANDS, pattern_scale=0.04 * k)
        parts = [_box(s(0.0, 0.0, 0.3), s(0.2, 0.2, 0.3), (0.7, 0.7, 0.72), **windows)]
        return parts, OBSTACLE, (0.2 * k, 0.2 * k, 0.0)
    if family in ("bus", "truck"):
        if family == "bus":
            body = [
                _box(s(0.0, 0.0, 0.09), s(0.16, 0.055, 0.07), (0.95, 0.75, 0.1)),
                _box(s(0.0, 0.0, 0.125), s(0.15, 0.0555, 0.02), (0.2, 0.24, 0.3)),
            ]
        else:
            body = [
                _box(s(0.1, 0.0, 0.075), s(0.04, 0.055, 0.055), (0.2, 0.35, 0.7)),
                _box(s(-0.04, 0.0, 0.1), s(0.1, 0.06, 0.08), (0.85, 0.85, 0.82)),
            ]
        wheels = [
            _box(s(x, y, 0.022), s(0.022, 0.008, 0.022), _BLACK)
            for x in (-0.1, 0.1)
            for y in (-0.058, 0.058)
        ]
        return body + wheels, OBSTACLE, (0.16 * k, 0.06 * k, 0.0)
    if family == "checkerboard":
        board = dict(rgb2=_BLACK, pattern=PATTERN_CHECKER, pattern_scale=0.025 * k)
        parts = [
            _box((0.0, 0.0, height), s(0.004, 0.15, 0.1), _WHITE, **board),
            _box((0.0, 0.0, (height - 0.1 * k) / 2), (0.01, 0.02, (height - 0.1 * k) / 2), _GREY),
        ]
        return parts, OBSTACLE, (0.01 * k, 0.15 * k, 0.0)
    if family == "watchtower":
        parts = [
            _box((0.0, 0.0, 0.01), (0.08, 0.08, 0.01), _GREY),
            _cyl((0.0, 0.0, height / 2), 0.015, height / 2, _GREY),
            _box((0.0, 0.0, height), (0.04, 0.04, 0.04), _DARK),
        ]
        return parts, OBSTACLE, (0.08, 0.08, 0.0)
    if family == "floor_tag":  # painted on the floor (road.paint_at), no geometry
        return [], OBSTACLE, (0.0, 0.0, 0.0)
    # generic: an unknown kind is a plain box
    parts = [_box((0.0, 0.0, height / 2), (0.05, 0.05, height / 2), (0.55, 0.45, 0.6))]
    return parts, OBSTACLE, (0.05, 0.05, 0.0)


def object_height(obj) -> float:
    """An object's height (its own or the family's default), metres."""
    return obj.height or DEFAULT_HEIGHT[obj.family]


def placed_parts(obj) -> tuple[list[Part], int, tuple]:
    """``object_parts`` of a map object, moved to its world pose (yaw about its centre)."""
    parts, label, footprint = object_parts(obj.family, object_height(obj), obj.kind)
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    world = [
        p._replace(
            pos=(obj.x + c * p.pos[0] - s * p.pos[1], obj.y + s * p.pos[0] + c * p.pos[1], p.pos[2])
        )
        for p in parts
    ]
    return world, label, footprint


@dataclasses.dataclass(frozen=True)
class Footprints:
    """Object footprints on the ground as rounded rectangles (for collision checks).

    Attributes:
      centre: (O, 2) world (x, y), metres.
      half: (O, 2) half extents of the rectangle core, metres.
      yaw: (O,) rotation, radians.
      round: (O,) rounding radius (a disc: half = 0, round = radius), metres.
      label: (O,) class id.
      height: (O,) object height, metres (for shadows).
    """

    centre: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    round: np.ndarray
    label: np.ndarray
    height: np.ndarray


def footprints_of(tmap: TileMap) -> Footprints:
    """The footprints of every object of ``tmap`` that stands on the floor (not floor tags)."""
    rows = []
    for obj in tmap.objects:
        if obj.family == "floor_tag":
            continue
        _, label, (hx, hy, rr) = object_parts(obj.family, object_height(obj), obj.kind)
        rows.append((obj.x, obj.y, hx, hy, obj.yaw, rr, label, object_height(obj)))
    a = np.asarray(rows, np.float32).reshape(-1, 8)
    return Footprints(
        centre=a[:, 0:2],
        half=a[:, 2:4],
        yaw=a[:, 4],
        round=a[:, 5],
        label=a[:, 6].astype(np.int32),
        height=a[:, 7],
    )


@dataclasses.dataclass(frozen=True)
class DuckietownScene:
    """A map made into geometry for the MJX world.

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


PAD = 2  # texels of floor around the painted map (its origin is at -PAD texels)


def paint_road(tmap: TileMap, road: RoadSpec = ROAD) -> tuple[np.ndarray, np.ndarray, float]:
    """(rgbp (Hm, Wm, 4) uint8, label (Hm, Wm) int32, texel size) of the whole map, row 0 south,
    with ``PAD`` texels around it: ``road.paint_at`` sampled at the texel centres."""
    n = road.texels_per_tile
    size = tmap.tile_size
    rows, cols = tmap.shape
    texel = size / n
    height, width = rows * n + 2 * PAD, cols * n + 2 * PAD
    xs = (np.arange(width) - PAD + 0.5) * texel
    ys = (np.arange(height) - PAD + 0.5) * texel
    xx, yy = np.meshgrid(xs, ys)  # row index = +y
    grid = tile_grid(tmap)
    tags = floor_tags(tmap, grid[0].shape)
    points = jnp.asarray(np.stack([xx, yy], -1).reshape(-1, 2), jnp.float32)
    paint, label, _ = jax.jit(paint_at, static_argnums=(3, 4))(grid, tags, points, size, road)
    palette = np.round(road.palette() * 255).astype(np.uint8)
    rgbp = np.zeros((height, width, 4), np.uint8)
    rgbp[..., :3] = palette[np.asarray(paint).reshape(height, width)]
    return rgbp, np.asarray(label).reshape(height, width).astype(np.int32), texel


def build_scene(
    tmap: TileMap, road: RoadSpec = ROAD, bot: DuckiebotSpec = DuckiebotSpec()
) -> DuckietownScene:
    """Paints the road and builds the objects of ``tmap`` for the MJX world (spheres become
    cylinders there, patterns plain colours)."""
    from sims.indoor.floorplan import FREE, FloorPlan
    from sims.indoor.scene import Scene, SceneConfig

    rgbp, label, texel = paint_road(tmap, road)
    boxes, box_yaw, box_rgb, box_label = [], [], [], []
    cyls, cyl_rgb, cyl_label = [], [], []
    for obj in tmap.objects:
        parts, lab, _ = placed_parts(obj)
        for part in parts:
            (px, py, pz), size = part.pos, part.size
            if part.shape == "box":
                boxes.append([px, py, pz, *size])
                box_yaw.append(obj.yaw)
                box_rgb.append(part.rgb)
                box_label.append(lab)
            else:
                hh = size[1] if part.shape == "cylinder" else size[0]
                cyls.append([px, py, pz, size[0], hh])
                cyl_rgb.append(part.rgb)
                cyl_label.append(lab)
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
    return DuckietownScene(
        tmap=tmap,
        scene=scene,
        road_rgbp=rgbp,
        road_label=label,
        texel=texel,
        box_label=np.asarray(box_label, np.int32),
        cylinder_label=np.asarray(cyl_label, np.int32),
        footprints=footprints_of(tmap),
        road=road,
    )
