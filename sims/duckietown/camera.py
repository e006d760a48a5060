"""The Duckiebot's camera over a ``Town``: ray-cast RGB with exact per-pixel class labels.

One call renders one frame of one robot (vmap over robots and maps at the call site). Rays are
cast against the objects' geoms (``sims.render.cast_rays``) and the floor plane, whose colour
and class come from the road markings evaluated at each hit (``road.paint_at``), so labels are
exact at any resolution. Two lenses:

- ``pinhole``: the undistorted camera (vertical FOV 75 degrees, 4:3);
- ``duckiebot``: the calibrated wide-angle lens of the real Duckiebot (gym-duckietown's camera
  matrix and plumb-bob distortion for 640 x 480, scaled to the image size). Each output pixel
  casts the ray its distorted position maps to, so the distorted image and its labels are exact
  (no resampling of a pinhole image).

``stride`` renders only every stride-th row and column of the full-resolution image (the
top-left pixel of each block): the nearest-neighbour patch labels of Duckie-Former
(``stride = 8``) or the nearest-neighbour 120 x 160 input of the HSV line detector
(``stride = 2`` at 240p) at a fraction of the cost, identical to rendering the full image and
subsampling it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sims.duckietown import appearance
from sims.duckietown.appearance import Look
from sims.duckietown.labels import BACKGROUND, OBSTACLE, WHITE, YELLOW
from sims.duckietown.road import (
    CURVE_LEFT,
    CURVE_RIGHT,
    ROAD,
    STRAIGHT,
    THREEWAY_LEFT,
    RoadSpec,
    lane_lines,
    paint_at,
    road_frame,
)
from sims.duckietown.scene import DuckiebotSpec
from sims.render.geoms import BOX, Geoms
from sims.render.raycast import cast_rays, hit_normals

RESOLUTIONS = {"240p": (240, 320), "480p": (480, 640), "960p": (960, 1280)}
LENSES = ("pinhole", "duckiebot")

# gym-duckietown's calibration of the Duckiebot camera at 640 x 480 (OpenCV plumb-bob model)
DUCKIEBOT_LENS = {
    "size": (480, 640),
    "fx": 305.5718893575089,
    "fy": 308.8338858195428,
    "cx": 303.0797142544728,
    "cy": 231.8845403702499,
    "k1": -0.2,
    "k2": 0.0305,
    "p1": 0.0005859930422629722,
    "p2": -0.0006697840226199427,
}


def image_size(resolution: str | int | tuple[int, int]) -> tuple[int, int]:
    """(height, width) of a 4:3 image: "240p" / "480p" / "960p", a height, or (h, w)."""
    if isinstance(resolution, tuple):
        return resolution
    if isinstance(resolution, str):
        if resolution in RESOLUTIONS:
            return RESOLUTIONS[resolution]
        resolution = int(resolution.rstrip("p"))
    height = int(resolution)
    if height < 3:
        raise ValueError(f"image height must be >= 3, got {height}")
    return height, int(round(height * 4 / 3))


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Static settings of a camera frame (hashable).

    Attributes:
      height, width: the full-resolution image, pixels.
      stride: render rows and columns 0, stride, 2 stride, ... of it.
      lens: "pinhole" or "duckiebot" (the distorted wide-angle lens).
      max_dist: nothing is drawn beyond this distance, metres.
      realistic: draw the look's textures, shadows, distractors, paper scraps, motion blur and
        sensor noise (False: flat colours and lights only, whatever the look holds).
      cull: 0, or cast rays only against the ``cull`` nearest geoms of each shape type in front
        of the camera (big maps: a camera sees a few of their objects; exact while no more than
        ``cull`` of a type are in view).
      bot: the robot and its camera mount.
    """

    height: int = 240
    width: int = 320
    stride: int = 1
    lens: str = "pinhole"
    max_dist: float = 8.0
    realistic: bool = False
    cull: int = 0
    bot: DuckiebotSpec = DuckiebotSpec()

    def __post_init__(self):
        if self.lens not in LENSES:
            raise ValueError(f"unknown lens {self.lens!r} (one of {LENSES})")
        if self.stride < 1 or self.height < self.stride or self.width < self.stride:
            raise ValueError(f"bad stride {self.stride} for a {self.height}x{self.width} image")

    @property
    def grid(self) -> tuple[int, int]:
        """(h, w) of the rendered frame."""
        return self.height // self.stride, self.width // self.stride


# -- the lens model ---------------------------------------------------------------------------


def _lens_intrinsics(height: int, width: int):
    lens = DUCKIEBOT_LENS
    h0, w0 = lens["size"]
    sx, sy = width / w0, height / h0
    return (
        lens["fx"] * sx,
        lens["fy"] * sy,
        (lens["cx"] + 0.5) * sx - 0.5,
        (lens["cy"] + 0.5) * sy - 0.5,
    )


def distort(xy: np.ndarray) -> np.ndarray:
    """(..., 2) normalised undistorted image coordinates -> distorted ones (the lens model)."""
    lens = DUCKIEBOT_LENS
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + lens["k1"] * r2 + lens["k2"] * r2 * r2
    xd = x * radial + 2 * lens["p1"] * x * y + lens["p2"] * (r2 + 2 * x * x)
    yd = y * radial + lens["p1"] * (r2 + 2 * y * y) + 2 * lens["p2"] * x * y
    return np.stack([xd, yd], -1)


def undistort(xy_d: np.ndarray, iterations: int = 30) -> np.ndarray:
    """(..., 2) distorted normalised coordinates -> undistorted (Newton's method; the model is
    monotonic in the radius over the whole image, so the inverse is unique)."""
    xy = np.asarray(xy_d, np.float64).copy()
    eps = 1e-7
    for _ in range(iterations):
        f = distort(xy) - xy_d
        jx = (distort(xy + [eps, 0.0]) - distort(xy - [eps, 0.0])) / (2 * eps)
        jy = (distort(xy + [0.0, eps]) - distort(xy - [0.0, eps])) / (2 * eps)
        a, b, c, d = jx[..., 0], jy[..., 0], jx[..., 1], jy[..., 1]
        det = a * d - b * c
        step = np.stack(
            [(d * f[..., 0] - b * f[..., 1]) / det, (-c * f[..., 0] + a * f[..., 1]) / det], -1
        )
        xy = xy - step
        if np.max(np.abs(step)) < 1e-12:
            break
    return xy


def pixel_grid(config: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """(rows (h,), cols (w,)) full-resolution pixel indices of the rendered grid."""
    h, w = config.grid
    return np.arange(h) * config.stride, np.arange(w) * config.stride


@functools.lru_cache(maxsize=32)
def camera_rays(config: CameraConfig) -> np.ndarray:
    """(h * w, 3) unit ray directions in the camera frame (x right, y up, looking along -z),
    row-major from the top-left pixel of the rendered grid."""
    rows, cols = pixel_grid(config)
    cc, rr = np.meshgrid(cols.astype(np.float64), rows.astype(np.float64))
    if config.lens == "pinhole":
        tan_y = math.tan(math.radians(config.bot.vfov_deg) / 2)
        tan_x = tan_y * config.width / config.height
        u = (2 * (cc + 0.5) / config.width - 1) * tan_x
        v = (1 - 2 * (rr + 0.5) / config.height) * tan_y
    else:
        fx, fy, cx, cy = _lens_intrinsics(config.height, config.width)
        xy = undistort(np.stack([(cc - cx) / fx, (rr - cy) / fy], -1))
        u, v = xy[..., 0], -xy[..., 1]
    d = np.stack([u, v, -np.ones_like(u)], -1).reshape(-1, 3)
    return (d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32)


def project(config: CameraConfig, p_cam: jax.Array) -> tuple[jax.Array, jax.Array]:
    """((..., 2) (row, col) in the rendered grid's pixel units, (...,) bool in front) of camera-
    frame points (..., 3)."""
    depth = -p_cam[..., 2]
    front = depth > 1e-4
    x = p_cam[..., 0] / jnp.where(front, depth, 1.0)
    y = p_cam[..., 1] / jnp.where(front, depth, 1.0)  # up
    if config.lens == "pinhole":
        tan_y = math.tan(math.radians(config.bot.vfov_deg) / 2)
        tan_x = tan_y * config.width / config.height
        col = (x / tan_x + 1) / 2 * config.width - 0.5
        row = (1 - y / tan_y) / 2 * config.height - 0.5
    else:
        lens = DUCKIEBOT_LENS
        fx, fy, cx, cy = _lens_intrinsics(config.height, config.width)
        yd_ = -y
        r2 = x * x + yd_ * yd_
        radial = 1 + lens["k1"] * r2 + lens["k2"] * r2 * r2
        xd = x * radial + 2 * lens["p1"] * x * yd_ + lens["p2"] * (r2 + 2 * x * x)
        yd = yd_ * radial + lens["p1"] * (r2 + 2 * yd_ * yd_) + 2 * lens["p2"] * x * yd_
        col, row = fx * xd + cx, fy * yd + cy
    return jnp.stack([row, col], -1) / config.stride, front


# -- rendering ----------------------------------------------------------------------------------


class Shot(NamedTuple):
    """One camera frame.

    Attributes:
      rgb: (h, w, 3) uint8.
      label: (h, w) int32 class of what each pixel sees.
      guide: (h, w) int32 the label with the route's lane lines drawn through intersections
        (equal to ``label`` where no route window is given; for the oracle controller).
    """

    rgb: jax.Array
    label: jax.Array
    guide: jax.Array


class RouteWindow(NamedTuple):
    """Route steps near the robot, to draw virtual lane lines through their intersections.

    Attributes:
      tile: (K, 2) int32 grid cells [gj, gi] (``road`` grid indices).
      entry, exit: (K, 2) outward unit vectors of the sides the route enters and leaves by.
      valid: (K,) bool.
    """

    tile: jax.Array
    entry: jax.Array
    exit: jax.Array
    valid: jax.Array


def with_distractors(geoms: Geoms, look: Look) -> Geoms:
    """The town's geoms plus the look's distractor boxes (appended to the box group)."""
    d = look.box_pos.shape[0]
    c, s = jnp.cos(look.box_yaw), jnp.sin(look.box_yaw)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    mat = jnp.stack(
        [
            jnp.stack([c, -s, zero], -1),
            jnp.stack([s, c, zero], -1),
            jnp.stack([zero, zero, one], -1),
        ],
        -2,
    )
    extra = Geoms(
        pos=look.box_pos,
        mat=mat,
        size=look.box_half,
        rgb=look.box_rgb,
        rgb2=look.box_rgb,
        pattern=jnp.zeros(d, jnp.int32),
        pattern_scale=jnp.ones(d, jnp.float32),
        texture=jnp.full(d, -1, jnp.int32),
        visible=look.box_valid,
        label=jnp.full(d, OBSTACLE, jnp.int32),
        model_id=jnp.full(d, -1, jnp.int32),
    )
    layout = list(geoms.layout)
    kind, start, stop = layout[-1]
    if kind != BOX or stop != geoms.num_geoms:
        raise ValueError("a town's boxes must be its last geom group")
    joined = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), geoms.replace(layout=()), extra)
    layout[-1] = (BOX, start, stop + d)
    return joined.replace(layout=tuple(layout))


def cull_geoms(geoms: Geoms, pos: jax.Array, forward: jax.Array, keep: int, max_dist: float):
    """The ``keep`` geoms of each type group nearest to ``pos`` among those that can be in front
    of a camera looking along ``forward`` (3,) within ``max_dist`` (groups no larger: as is)."""
    parts, layout, start = [], [], 0
    for kind, lo, hi in geoms.layout:
        group = jax.tree.map(lambda a, lo=lo, hi=hi: a[lo:hi], geoms.replace(layout=()))
        if hi - lo > keep:
            radius = jnp.linalg.norm(group.size, axis=-1)
            rel = group.pos - pos[None]
            dist = jnp.linalg.norm(rel, axis=-1)
            seen = group.visible & (rel @ forward > -radius) & (dist - radius < max_dist)
            _, idx = jax.lax.top_k(-jnp.where(seen, dist, jnp.inf), keep)
            group = jax.tree.map(lambda a, idx=idx: a[idx], group)
        parts.append(group)
        n = group.pos.shape[0]
        layout.append((kind, start, start + n))
        start += n
    joined = jax.tree.map(lambda *a: jnp.concatenate(a), *parts)
    return joined.replace(layout=tuple(layout))


def _guide_lines(window: RouteWindow, tile, local, size, road: RoadSpec):
    """((P,) bool in a window intersection, (P,) white, (P,) yellow) virtual lane lines."""
    match = jnp.all(tile[:, None, :] == window.tile[None], -1) & window.valid[None]  # (P, K)
    k = jnp.argmax(match, -1)
    inside = jnp.any(match, -1)
    entry, exit_ = window.entry[k], window.exit[k]
    heading = -entry
    turn = heading[:, 0] * exit_[:, 1] - heading[:, 1] * exit_[:, 0]
    kind = jnp.where(turn > 0.5, CURVE_LEFT, jnp.where(turn < -0.5, CURVE_RIGHT, STRAIGHT))
    lat, along, in_road = road_frame(kind, heading, local, size)
    white, yellow = lane_lines(lat, along, size, road)
    return inside, white & in_road, yellow & in_road


def render_frame(
    town,
    look: Look,
    pose: jax.Array,
    key: jax.Array,
    config: CameraConfig = CameraConfig(),
    road: RoadSpec = ROAD,
    prev_pose: jax.Array | None = None,
    window: RouteWindow | None = None,
) -> Shot:
    """Renders the Duckiebot camera of one robot.

    Args:
      town: the ``town.Town`` (one map).
      look: the episode's appearance (``appearance.flat_look`` / ``sample_look``).
      pose: (3,) robot pose (x, y, yaw), metres and radians.
      key: the frame's sensor-noise key.
      config: static camera settings.
      road: markings (widths).
      prev_pose: (3,) the pose one control period earlier, for motion blur (None: none).
      window: route steps whose intersections get virtual lane lines in ``Shot.guide``.

    Returns:
      The Shot (RGB, label and guide label of the (h, w) grid).
    """
    h, w = config.grid
    rays = camera_rays(config)
    real = config.realistic
    pos, mat = config.bot.camera(pose)
    dirs = jnp.asarray(rays) @ mat.T
    geoms = with_distractors(town.geoms, look) if real else town.geoms
    if config.cull:
        geoms = cull_geoms(geoms, pos, -mat[:, 2], config.cull, config.max_dist)
    hits = cast_rays(geoms, pos, dirs, config.max_dist)
    t_floor = jnp.where(dirs[:, 2] < -1e-6, -pos[2] / jnp.minimum(dirs[:, 2], -1e-6), jnp.inf)
    t_floor = jnp.where(t_floor <= config.max_dist, t_floor, jnp.inf)
    floor = t_floor < hits.dist
    obj = (hits.index >= 0) & ~floor
    dist = jnp.where(floor, t_floor, hits.dist)
    dist = jnp.where(jnp.isfinite(dist), dist, config.max_dist)
    point = pos[None] + dist[:, None] * dirs
    xy = point[:, :2]
    size = town.tile_size
    paint, floor_label, tile = paint_at(town.grid, town.tags, xy, size, road)
    up = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0]), dirs.shape)
    if real:
        scrap, scrap_rgb = appearance.scraps(look, xy)
        floor_rgb = appearance.floor_albedo(look, paint, xy, size)
        floor_rgb = jnp.where(scrap[:, None], scrap_rgb, floor_rgb)
        lit = 1.0 - appearance.shadowed(look, town, xy)
        floor_label = jnp.where(scrap, BACKGROUND, floor_label)
    else:
        floor_rgb = look.palette[paint]
        lit = jnp.ones(xy.shape[0], jnp.float32)
    floor_rad = floor_rgb * appearance.irradiance(look, up, lit)
    idx = jnp.maximum(hits.index, 0)
    normal = hit_normals(geoms, hits, pos, dirs)
    normal = jnp.where(jnp.sum(normal * dirs, -1, keepdims=True) > 0, -normal, normal)
    mix = appearance.pattern_mix(geoms.pattern[idx], point, geoms.pattern_scale[idx])[:, None]
    obj_rgb = (geoms.rgb[idx] * (1 - mix) + geoms.rgb2[idx] * mix) * look.object_tint[None]
    obj_rad = obj_rgb * appearance.irradiance(look, normal, jnp.ones_like(lit))
    # what lies beyond: a wall-like backdrop, lighter towards the top
    backdrop = look.background[None] * (0.85 + 0.3 * jnp.clip(dirs[:, 2:3] + 0.2, 0.0, 1.0))
    colour = jnp.where(floor[:, None], floor_rad, jnp.where(obj[:, None], obj_rad, backdrop))
    label = jnp.where(floor, floor_label, jnp.where(obj, geoms.label[idx], BACKGROUND))
    guide = label
    if window is not None:
        centre = (tile[:, ::-1].astype(jnp.float32) - 0.5) * size
        inside, white, yellow = _guide_lines(window, tile, xy - centre, size, road)
        rows, cols = town.kind.shape
        kind = town.kind[jnp.clip(tile[:, 0], 0, rows - 1), jnp.clip(tile[:, 1], 0, cols - 1)]
        cross = floor & inside & (kind >= THREEWAY_LEFT)
        virtual = jnp.where(white, WHITE, jnp.where(yellow, YELLOW, BACKGROUND))
        guide = jnp.where(cross & (virtual != BACKGROUND), virtual, label)
    image = colour.reshape(h, w, 3)
    if not real:
        rgb = jnp.clip(jnp.round(image * 255.0), 0, 255).astype(jnp.uint8)
        return Shot(rgb=rgb, label=label.reshape(h, w), guide=guide.reshape(h, w))
    image = appearance.expose(look, image, -jnp.asarray(rays[:, 2]).reshape(h, w))
    if prev_pose is not None:
        prev_pos, prev_mat = config.bot.camera(prev_pose)
        grid, front = project(config, (point - prev_pos[None]) @ prev_mat)
        rr, cc = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
        here = jnp.asarray(np.stack([rr, cc], -1).reshape(-1, 2), jnp.float32)
        flow = jnp.where(front[:, None], grid - here, 0.0).reshape(h, w, 2)
        image = appearance.motion_blur(image, flow, look.shutter)
    rgb = appearance.sensor(look, image, key)
    return Shot(rgb=rgb, label=label.reshape(h, w), guide=guide.reshape(h, w))
