"""The classic Duckietown line detector in JAX: HSV colour thresholds, edges, ground projection.

Following Duckietown's ``line_detector`` defaults: the image is resized to 120 x 160 and its
top 40 rows are cut; white is HSV [0, 0, 150]-[180, 100, 255] and yellow [15, 80, 50]-[45, 255,
255] in OpenCV's ranges (H in [0, 180), S and V in [0, 255]); edges are Canny-like (Sobel
gradient, L1 magnitude, non-maximum suppression, thresholds 80 / 200 with one step of
hysteresis) and kept where the dilated colour mask is. Instead of merging edge pixels into
Hough segments (variable-length, not jit-friendly), every edge pixel is a short segment along
its edge, with the side of the colour given by the image gradient (lines are brighter than the
road); each is projected to the ground with the camera's known pose and intrinsics.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class CameraModel:
    """A pinhole camera on the robot (metres, degrees); robot frame x forward, y left, z up.

    Attributes:
      height: above the ground.
      forward: ahead of the robot's origin (the axle centre).
      pitch_deg: tilted down by this angle.
      vfov_deg: vertical field of view (pinhole cameras).
      aspect: width / height of the image.
      lens: None for a pinhole camera, or the calibration of a distorted lens as (ref_height,
        ref_width, fx, fy, cx, cy, k1, k2, p1, p2): OpenCV's plumb-bob model for images of
        ref_height x ref_width (scaled to the image's size); pixel positions are undistorted
        before the ground projection, as Duckietown's ground projection does.
    """

    height: float = 0.108
    forward: float = 0.066
    pitch_deg: float = 19.15
    vfov_deg: float = 75.0
    aspect: float = 4 / 3
    lens: tuple[float, ...] | None = None


@dataclasses.dataclass(frozen=True)
class LineDetectorConfig:
    """Line detector settings (Duckietown defaults where they exist).

    Attributes:
      size: (rows, cols) the image is resized to.
      top_cutoff: rows cut from the top of the resized image.
      white_lo, white_hi, yellow_lo, yellow_hi: HSV thresholds (OpenCV ranges).
      canny_low, canny_high: edge thresholds on the L1 Sobel magnitude.
      dilate: half-size of the colour-mask dilation, pixels.
      max_range: ground points farther ahead than this are dropped, metres.
      camera: the camera model for the ground projection.
    """

    size: tuple[int, int] = (120, 160)
    top_cutoff: int = 40
    white_lo: tuple[float, float, float] = (0.0, 0.0, 150.0)
    white_hi: tuple[float, float, float] = (180.0, 100.0, 255.0)
    yellow_lo: tuple[float, float, float] = (15.0, 80.0, 50.0)
    yellow_hi: tuple[float, float, float] = (45.0, 255.0, 255.0)
    canny_low: float = 80.0
    canny_high: float = 200.0
    dilate: int = 1
    max_range: float = 0.6
    camera: CameraModel = CameraModel()


class EdgeSegments(NamedTuple):
    """Per-pixel edge segments on the ground (P = cropped rows x cols).

    Attributes:
      point: (P, 2) ground point in the robot frame, metres.
      tangent: (P, 2) unit direction along the edge, oriented forward (x >= 0).
      colour_left: (P,) bool the line's colour lies to the left of ``tangent``.
      white: (P,) bool a valid white-line edge.
      yellow: (P,) bool a valid yellow-line edge.
    """

    point: jax.Array
    tangent: jax.Array
    colour_left: jax.Array
    white: jax.Array
    yellow: jax.Array


def rgb_to_hsv(rgb: jax.Array) -> jax.Array:
    """(..., 3) uint8 RGB -> float HSV in OpenCV's ranges (H [0, 180), S, V [0, 255])."""
    x = rgb.astype(jnp.float32)
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    v = jnp.max(x, axis=-1)
    mn = jnp.min(x, axis=-1)
    delta = v - mn
    s = jnp.where(v > 0, 255.0 * delta / jnp.maximum(v, 1e-6), 0.0)
    safe = jnp.maximum(delta, 1e-6)
    h = jnp.where(
        v == r,
        60.0 * (g - b) / safe,
        jnp.where(v == g, 120.0 + 60.0 * (b - r) / safe, 240.0 + 60.0 * (r - g) / safe),
    )
    h = jnp.where(delta > 0, jnp.mod(h, 360.0), 0.0) / 2.0
    return jnp.stack([h, s, v], axis=-1)


def _in_range(hsv, lo, hi):
    lo, hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
    return jnp.all((hsv >= lo[None, None]) & (hsv <= hi[None, None]), axis=-1)


def _resize_nearest(img: jax.Array, size: tuple[int, int]) -> jax.Array:
    h, w = img.shape[:2]
    rows = (jnp.arange(size[0]) * h) // size[0]
    cols = (jnp.arange(size[1]) * w) // size[1]
    return img[rows][:, cols]


def _dilate(mask: jax.Array, k: int) -> jax.Array:
    if k <= 0:
        return mask
    x = mask.astype(jnp.float32)[None, :, :, None]
    out = jax.lax.reduce_window(
        x, -jnp.inf, jax.lax.max, (1, 2 * k + 1, 2 * k + 1, 1), (1,) * 4, "SAME"
    )
    return out[0, :, :, 0] > 0.5


def _sobel(gray: jax.Array) -> tuple[jax.Array, jax.Array]:
    p = jnp.pad(gray, 1, mode="edge")
    gx = (p[:-2, 2:] + 2 * p[1:-1, 2:] + p[2:, 2:]) - (p[:-2, :-2] + 2 * p[1:-1, :-2] + p[2:, :-2])
    gy = (p[2:, :-2] + 2 * p[2:, 1:-1] + p[2:, 2:]) - (p[:-2, :-2] + 2 * p[:-2, 1:-1] + p[:-2, 2:])
    return gx, gy


def canny_edges(gray: jax.Array, low: float, high: float):
    """(edges (h, w) bool, gx, gy): Sobel, NMS over 4 directions, thresholds with hysteresis."""
    gx, gy = _sobel(gray)
    mag = jnp.abs(gx) + jnp.abs(gy)
    angle = jnp.mod(jnp.arctan2(gy, gx), math.pi)
    sector = jnp.round(angle / (math.pi / 4)).astype(jnp.int32) % 4  # 0: x, 1: diag, 2: y, 3
    p = jnp.pad(mag, 1)
    h, w = mag.shape
    shifts = {(0, 1): None, (1, 1): None, (1, 0): None, (1, -1): None}
    for dy, dx in shifts:
        shifts[(dy, dx)] = (
            p[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w],
            p[1 - dy : 1 - dy + h, 1 - dx : 1 - dx + w],
        )
    # gradient sector -> neighbours along the gradient (rows grow downwards: gy > 0 is down)
    order = [(0, 1), (1, 1), (1, 0), (1, -1)]
    a = jnp.select([sector == i for i in range(4)], [shifts[o][0] for o in order])
    b = jnp.select([sector == i for i in range(4)], [shifts[o][1] for o in order])
    peak = (mag >= a) & (mag >= b) & (mag > low)
    strong = peak & (mag >= high)
    near_strong = _dilate(strong, 1)
    return peak & near_strong, gx, gy


def undistort_points(xd: jax.Array, yd: jax.Array, lens: tuple[float, ...], iterations: int = 10):
    """Normalised distorted image coordinates -> undistorted (Newton's method on the
    plumb-bob model with coefficients ``lens[6:10]`` = k1, k2, p1, p2)."""
    k1, k2, p1, p2 = lens[6:10]
    x, y = xd, yd
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        d_radial = 2 * k1 + 4 * k2 * r2
        fx = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
        fy = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
        a = radial + x * x * d_radial + 2 * p1 * y + 6 * p2 * x
        b = x * y * d_radial + 2 * p1 * x + 2 * p2 * y
        d = radial + y * y * d_radial + 6 * p1 * y + 2 * p2 * x
        det = a * d - b * b
        x, y = x - (d * fx - b * fy) / det, y - (-b * fx + a * fy) / det
    return x, y


def pixel_rays(rows: jax.Array, cols: jax.Array, shape: tuple[int, int], camera: CameraModel):
    """(..., 3) robot-frame directions of pixels (rows, cols) of an image of ``shape``."""
    h, w = shape
    if camera.lens is None:
        tan_y = math.tan(math.radians(camera.vfov_deg) / 2)
        tan_x = tan_y * camera.aspect
        xc = (2 * (cols + 0.5) / w - 1) * tan_x
        yc = (1 - 2 * (rows + 0.5) / h) * tan_y
    else:
        ref_h, ref_w, fx, fy, cx, cy = camera.lens[:6]
        sx, sy = w / ref_w, h / ref_h
        xd = (cols - ((cx + 0.5) * sx - 0.5)) / (fx * sx)
        yd = (rows - ((cy + 0.5) * sy - 0.5)) / (fy * sy)
        xc, y_down = undistort_points(xd, yd, camera.lens)
        yc = -y_down
    p = math.radians(camera.pitch_deg)
    sp, cp = math.sin(p), math.cos(p)
    return jnp.stack([yc * sp + cp, -xc, yc * cp - sp], axis=-1)


def ground_points(rows, cols, shape, camera: CameraModel):
    """((..., 2) robot-frame ground points of pixels, (...,) bool below the horizon)."""
    d = pixel_rays(rows, cols, shape, camera)
    below = d[..., 2] < -1e-4
    t = camera.height / jnp.maximum(-d[..., 2], 1e-4)
    x = camera.forward + t * d[..., 0]
    y = t * d[..., 1]
    return jnp.stack([x, y], axis=-1), below


def detect_edges(rgb: jax.Array, config: LineDetectorConfig = LineDetectorConfig()) -> EdgeSegments:
    """White and yellow line edges of one camera image, as per-pixel ground segments.

    Args:
      rgb: (H, W, 3) uint8 camera image (any size; resized to ``config.size``).
      config: detector settings.
    """
    img = _resize_nearest(rgb, config.size)
    hsv = rgb_to_hsv(img)
    gray = img.astype(jnp.float32) @ jnp.asarray([0.299, 0.587, 0.114], jnp.float32)
    white = _dilate(_in_range(hsv, config.white_lo, config.white_hi), config.dilate)
    yellow = _dilate(_in_range(hsv, config.yellow_lo, config.yellow_hi), config.dilate)
    edges, gx, gy = canny_edges(gray, config.canny_low, config.canny_high)
    top = config.top_cutoff
    edges, gx, gy = edges[top:], gx[top:], gy[top:]
    white, yellow = white[top:], yellow[top:]
    h, w = edges.shape
    rr, cc = jnp.meshgrid(
        jnp.arange(h, dtype=jnp.float32) + top, jnp.arange(w, dtype=jnp.float32), indexing="ij"
    )
    shape = config.size
    norm = jnp.maximum(jnp.hypot(gx, gy), 1e-6)
    ux, uy = gx / norm, gy / norm  # towards brighter (the line), image (col, row) axes
    eps = 0.5
    p0, ok0 = ground_points(rr, cc, shape, config.camera)
    p_along, ok1 = ground_points(rr + eps * ux, cc - eps * uy, shape, config.camera)
    p_bright, ok2 = ground_points(rr + eps * uy, cc + eps * ux, shape, config.camera)
    tangent = p_along - p0
    tangent = tangent / jnp.maximum(jnp.linalg.norm(tangent, axis=-1, keepdims=True), 1e-9)
    tangent = jnp.where(tangent[..., :1] < 0, -tangent, tangent)
    to_colour = p_bright - p0
    colour_left = (tangent[..., 0] * to_colour[..., 1] - tangent[..., 1] * to_colour[..., 0]) > 0
    valid = edges & ok0 & ok1 & ok2 & (p0[..., 0] < config.max_range)
    return EdgeSegments(
        point=p0.reshape(-1, 2),
        tangent=tangent.reshape(-1, 2),
        colour_left=colour_left.reshape(-1),
        white=(valid & white & ~yellow).reshape(-1),
        yellow=(valid & yellow).reshape(-1),
    )
