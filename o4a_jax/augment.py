"""Image augmentations on the device, written for ONE image (``jax.vmap`` them for a batch).

Every function takes a typed key first and an image ``(H, W, C)``, uint8 (0..255) or float
(0..1), and returns the same dtype (uint8 results are rounded). Geometric transforms also take
an optional per-pixel label map ``(H, W)`` int, moved with the image (nearest neighbour; pixels
that come from outside the source get ``label_fill``, -1 by default, which the segmentation loss
and metrics ignore), so image and labels stay aligned.

Geometry is expressed as a 3x3 matrix mapping output pixel coordinates ``(row, col, 1)``
(pixel centres at +0.5) to source coordinates; crops, flips, shifts, scales and rotations
compose by matrix products and are applied by one :func:`warp` (one resampling).

- geometry: :func:`random_resized_crop`, :func:`random_flip`, :func:`random_affine`,
  :func:`random_shift` (DrQ-style pad-and-crop by whole pixels, any dtype, no resampling);
- photometric: :func:`color_jitter`, :func:`random_grayscale`, :func:`gaussian_blur`,
  :func:`random_solarize`;
- :func:`augment`: the segmentation pipeline of thesis 3.3.1.2 (crop, flip, shift, scale,
  rotation, colour jitter, blur) from an :class:`AugmentConfig`.

Each random function draws all its numbers with ONE ``jax.random.uniform`` call and hands them
to a deterministic twin (``crop_box``, ``similarity``, ``jitter``, ``blur``, ...) that takes
uniforms in [0, 1): XLA's CPU compiler spends seconds per threefry hash, so a pipeline that
draws once compiles several times faster than one that splits a key per draw. Pipelines
(:func:`augment`, DINO's multi-crop) draw one vector and slice it.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

LABEL_FILL = -1


def to_float(image: jax.Array) -> jax.Array:
    """(H, W, C) uint8 or float -> float32 in [0, 1]."""
    if image.ndim != 3:
        raise ValueError(f"expected one (H, W, C) image, got shape {image.shape}")
    if image.dtype == jnp.uint8:
        return image.astype(jnp.float32) / 255.0
    if not jnp.issubdtype(image.dtype, jnp.floating):
        raise TypeError(f"images must be uint8 or float, got {image.dtype}")
    return image.astype(jnp.float32)


def from_float(image: jax.Array, dtype) -> jax.Array:
    """Float [0, 1] -> ``dtype`` (uint8: scaled, rounded and clipped)."""
    if jnp.dtype(dtype) == jnp.uint8:
        return jnp.clip(jnp.round(image * 255.0), 0, 255).astype(jnp.uint8)
    return jnp.clip(image, 0.0, 1.0).astype(dtype)


# ---------------------------------------------------------------------------------------------
# Geometry.


def crop_matrix(box: jax.Array, out_hw: tuple[int, int]) -> jax.Array:
    """(3, 3) output -> source map that resizes the box (top, left, height, width) to out_hw."""
    top, left, height, width = box[0], box[1], box[2], box[3]
    sy, sx = height / out_hw[0], width / out_hw[1]
    zero, one = jnp.zeros_like(sy), jnp.ones_like(sy)
    return jnp.stack(
        [jnp.stack([sy, zero, top]), jnp.stack([zero, sx, left]), jnp.stack([zero, zero, one])]
    )


def _matrix(rows) -> jax.Array:
    """(3, 3) from three rows of three scalars (Python floats or traced)."""
    return jnp.stack([jnp.stack([jnp.asarray(v, jnp.float32) for v in row]) for row in rows])


def flip_matrix(width: int, flip: jax.Array) -> jax.Array:
    """(3, 3) horizontal mirror of a ``width``-pixel-wide grid when ``flip``, else identity."""
    s = jnp.where(flip, -1.0, 1.0)
    return _matrix([[1, 0, 0], [0, s, jnp.where(flip, float(width), 0.0)], [0, 0, 1]])


def similarity_matrix(hw, angle, scale, shift) -> jax.Array:
    """(3, 3) output -> source map of the similarity that rotates the source by ``angle``
    (radians) and zooms it by ``scale`` about the image centre, then shifts it by ``shift``
    (rows, cols) pixels."""
    cy, cx = hw[0] / 2, hw[1] / 2
    c, s = jnp.cos(angle) / scale, jnp.sin(angle) / scale
    to_centre = _matrix([[1, 0, -cy - shift[0]], [0, 1, -cx - shift[1]], [0, 0, 1]])
    unrotate = _matrix([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    back = _matrix([[1, 0, cy], [0, 1, cx], [0, 0, 1]])
    return back @ unrotate @ to_centre


def warp(
    image: jax.Array,
    matrix: jax.Array,
    out_hw: tuple[int, int],
    labels: jax.Array | None = None,
    fill: float | None = 0.0,
    label_fill: int = LABEL_FILL,
):
    """Resamples ``image`` (bilinear) and ``labels`` (nearest) through an output -> source map.

    Args:
      image: (H, W, C) uint8 or float.
      matrix: (3, 3) maps output (row, col, 1) to homogeneous source coordinates (pixel
        centres at +0.5), divided by the third: an affine map's last row is (0, 0, 1), a
        homography's need not be (``view_warp``'s camera rotations).
      out_hw: (rows, cols) of the output.
      labels: optional (H, W) int labels.
      fill: image value (in [0, 1]) where the source point is outside the image; None: the
        nearest border pixel's (the edge repeated).
      label_fill: label there.

    Returns:
      (out_h, out_w, C) image of the input's dtype, and (out_h, out_w) labels or None.
    """
    h, w = image.shape[:2]
    rows = jnp.arange(out_hw[0], dtype=jnp.float32) + 0.5
    cols = jnp.arange(out_hw[1], dtype=jnp.float32) + 0.5
    r, c = jnp.meshgrid(rows, cols, indexing="ij")
    src = jnp.einsum("ij,jhw->ihw", matrix, jnp.stack([r, c, jnp.ones_like(r)]))
    src = src[:2] / src[2:]
    y, x = src[0] - 0.5, src[1] - 0.5  # continuous pixel indices
    if fill is None:  # the edge repeated: every point samples the nearest inside one
        y, x = jnp.clip(y, 0.0, h - 1.0), jnp.clip(x, 0.0, w - 1.0)
        src = jnp.stack([y, x]) + 0.5
        fill = 0.0  # never read: every bilinear tap is inside
    inside = (y > -1) & (y < h) & (x > -1) & (x < w)
    img = to_float(image)
    y0, x0 = jnp.floor(y), jnp.floor(x)
    out = jnp.zeros((*out_hw, image.shape[2]), jnp.float32)
    for dy in (0, 1):
        for dx in (0, 1):
            yi, xi = y0 + dy, x0 + dx
            wgt = (1 - jnp.abs(y - yi)) * (1 - jnp.abs(x - xi))
            ok = (yi >= 0) & (yi < h) & (xi >= 0) & (xi < w)
            px = img[
                jnp.clip(yi, 0, h - 1).astype(jnp.int32), jnp.clip(xi, 0, w - 1).astype(jnp.int32)
            ]
            out = out + (wgt * ok)[..., None] * px + (wgt * ~ok)[..., None] * fill
    out = jnp.where(inside[..., None], out, fill)
    warped_labels = None
    if labels is not None:
        if labels.shape != image.shape[:2]:
            raise ValueError(f"labels {labels.shape} do not match the image {image.shape[:2]}")
        yn, xn = jnp.floor(src[0]).astype(jnp.int32), jnp.floor(src[1]).astype(jnp.int32)
        ok = (yn >= 0) & (yn < h) & (xn >= 0) & (xn < w)
        picked = labels[jnp.clip(yn, 0, h - 1), jnp.clip(xn, 0, w - 1)]
        warped_labels = jnp.where(ok, picked, label_fill).astype(labels.dtype)
    return from_float(out, image.dtype), warped_labels


CROP_TRIES = 10
CROP_UNIFORMS = 2 * CROP_TRIES + 2  # area and ratio per try, then top and left


def crop_box(
    u: jax.Array,
    hw: tuple[int, int],
    scale: tuple[float, float] = (0.08, 1.0),
    ratio: tuple[float, float] = (3 / 4, 4 / 3),
) -> jax.Array:
    """(4,) (top, left, height, width) of a crop from ``CROP_UNIFORMS`` uniforms, as
    torchvision's RandomResizedCrop: area fraction uniform in ``scale``, aspect ratio
    (width / height) log-uniform in ``ratio``; the first of ``CROP_TRIES`` candidates that
    fits, else the largest centred crop with an allowed ratio."""
    h, w = hw
    n = CROP_TRIES
    area = h * w * (scale[0] + (scale[1] - scale[0]) * u[:n])
    log_r = math.log(ratio[0]) + (math.log(ratio[1]) - math.log(ratio[0])) * u[n : 2 * n]
    aspect = jnp.exp(log_r)
    cw, ch = jnp.sqrt(area * aspect), jnp.sqrt(area / aspect)
    fits = (cw <= w) & (ch <= h)
    first = jnp.argmax(fits)
    ok = fits[first]
    in_ratio = w / h
    fw = h * ratio[1] if in_ratio > ratio[1] else w
    fh = w / ratio[0] if in_ratio < ratio[0] else h
    ch, cw = jnp.where(ok, ch[first], fh), jnp.where(ok, cw[first], fw)
    top = jnp.where(ok, u[2 * n] * (h - ch), (h - ch) / 2)
    left = jnp.where(ok, u[2 * n + 1] * (w - cw), (w - cw) / 2)
    return jnp.stack([top, left, ch, cw])


def sample_crop_box(key, hw, scale=(0.08, 1.0), ratio=(3 / 4, 4 / 3)) -> jax.Array:
    """A random :func:`crop_box`."""
    return crop_box(jax.random.uniform(key, (CROP_UNIFORMS,)), hw, scale, ratio)


def random_resized_crop(
    key: jax.Array,
    image: jax.Array,
    out_hw: tuple[int, int],
    scale: tuple[float, float] = (0.08, 1.0),
    ratio: tuple[float, float] = (3 / 4, 4 / 3),
    labels: jax.Array | None = None,
):
    """A random crop (see :func:`crop_box`) resized to ``out_hw``; (image, labels)."""
    box = sample_crop_box(key, image.shape[:2], scale, ratio)
    return warp(image, crop_matrix(box, out_hw), out_hw, labels)


def flip(image: jax.Array, labels: jax.Array | None, do: jax.Array):
    """Mirrors image (and labels) left-right where ``do``; (image, labels)."""
    image = jnp.where(do, image[:, ::-1], image)
    if labels is not None:
        labels = jnp.where(do, labels[:, ::-1], labels)
    return image, labels


def random_flip(key: jax.Array, image: jax.Array, labels: jax.Array | None = None, p=0.5):
    """Mirrors image (and labels) left-right with probability ``p``; (image, labels)."""
    return flip(image, labels, jax.random.uniform(key) < p)


SIMILARITY_UNIFORMS = 4


def similarity(u, hw, max_shift=0.1, scale=(0.9, 1.1), max_rotation_deg=10.0) -> jax.Array:
    """(3, 3) from 4 uniforms: a rotation uniform within +-max_rotation_deg, a zoom uniform in
    ``scale``, a shift uniform within +-max_shift of the height / width."""
    angle = math.radians(max_rotation_deg) * (2 * u[0] - 1)
    zoom = scale[0] + (scale[1] - scale[0]) * u[1]
    shift = max_shift * jnp.asarray(hw, jnp.float32) * (2 * u[2:4] - 1)
    return similarity_matrix(hw, angle, zoom, shift)


def random_affine(
    key: jax.Array,
    image: jax.Array,
    labels: jax.Array | None = None,
    max_shift: float = 0.1,
    scale: tuple[float, float] = (0.9, 1.1),
    max_rotation_deg: float = 10.0,
    fill: float = 0.0,
):
    """Random shift, zoom and rotation about the centre, same output size; (image, labels)."""
    hw = image.shape[:2]
    u = jax.random.uniform(key, (SIMILARITY_UNIFORMS,))
    matrix = similarity(u, hw, max_shift, scale, max_rotation_deg)
    return warp(image, matrix, hw, labels, fill=fill)


def random_shift(key: jax.Array, image: jax.Array, pad: int, labels: jax.Array | None = None):
    """DrQ's shift: pad by ``pad`` pixels (edge values repeated), crop back at a random
    whole-pixel offset. Any dtype, no resampling; (image, labels)."""
    if pad < 0:
        raise ValueError(f"pad must be >= 0, got {pad}")
    h, w = image.shape[:2]
    dy, dx = jax.random.randint(key, (2,), 0, 2 * pad + 1)
    padded = jnp.pad(image, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    image = jax.lax.dynamic_slice(padded, (dy, dx, 0), (h, w, image.shape[2]))
    if labels is not None:
        padded_l = jnp.pad(labels, pad, mode="edge")
        labels = jax.lax.dynamic_slice(padded_l, (dy, dx), (h, w))
    return image, labels


# ---------------------------------------------------------------------------------------------
# Photometric (labels never change).

_LUMA = (0.299, 0.587, 0.114)


def _gray(img: jax.Array) -> jax.Array:
    return jnp.einsum("hwc,c->hw", img, jnp.asarray(_LUMA))[..., None]


def adjust_brightness(img, factor):
    return jnp.clip(img * factor, 0, 1)


def adjust_contrast(img, factor):
    mean = jnp.mean(_gray(img))
    return jnp.clip((img - mean) * factor + mean, 0, 1)


def adjust_saturation(img, factor):
    g = _gray(img)
    return jnp.clip((img - g) * factor + g, 0, 1)


_TO_YIQ = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_FROM_YIQ = np.linalg.inv(_TO_YIQ)
# the hue rotation R(a) in YIQ acts on (I, Q): M(a) = inv(T) R(a) T = M0 + cos a M1 + sin a M2
_HUE_BASIS = tuple(
    (_FROM_YIQ @ r @ _TO_YIQ).astype(np.float32)
    for r in (
        np.diag([1.0, 0.0, 0.0]),
        np.diag([0.0, 1.0, 1.0]),
        np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    )
)


def adjust_hue(img, shift):
    """Rotates the chroma of an RGB image by ``shift`` turns (a fraction of 360 degrees) in
    YIQ space: the linear counterpart of shifting the HSV hue."""
    a = 2 * jnp.pi * shift
    m0, m1, m2 = (jnp.asarray(b) for b in _HUE_BASIS)
    m = m0 + jnp.cos(a) * m1 + jnp.sin(a) * m2
    # three multiply-adds per output channel rather than a (HW, 3) x (3, 3) dot: XLA's CPU
    # backend fuses these with the rest of the pipeline (experiments/augment_bench.py)
    out = jnp.stack([sum(m[d, c] * img[..., c] for c in range(3)) for d in range(3)], axis=-1)
    return jnp.clip(out, 0, 1)


JITTER_UNIFORMS = 5


def jitter(image, u, brightness=0.4, contrast=0.4, saturation=0.4, hue=0.1, p=0.8):
    """Colour jitter from 5 uniforms: applied where u[0] < p; brightness, contrast and
    saturation factors uniform in [1 - x, 1 + x], a hue shift uniform in [-hue, hue] turns,
    in that order."""
    img = to_float(image)

    def factor(v, x):
        lo = max(0.0, 1 - x)
        return lo + (1 + x - lo) * v

    out = adjust_brightness(img, factor(u[1], brightness))
    out = adjust_contrast(out, factor(u[2], contrast))
    out = adjust_saturation(out, factor(u[3], saturation))
    out = adjust_hue(out, hue * (2 * u[4] - 1))
    return from_float(jnp.where(u[0] < p, out, img), image.dtype)


def color_jitter(
    key: jax.Array,
    image: jax.Array,
    brightness: float = 0.4,
    contrast: float = 0.4,
    saturation: float = 0.4,
    hue: float = 0.1,
    p: float = 0.8,
) -> jax.Array:
    """A random :func:`jitter` (probability ``p``)."""
    u = jax.random.uniform(key, (JITTER_UNIFORMS,))
    return jitter(image, u, brightness, contrast, saturation, hue, p)


def grayscale(image: jax.Array, do: jax.Array) -> jax.Array:
    """The image's luma in every channel where ``do``."""
    img = to_float(image)
    gray = jnp.broadcast_to(_gray(img), img.shape)
    return from_float(jnp.where(do, gray, img), image.dtype)


def random_grayscale(key: jax.Array, image: jax.Array, p: float = 0.2) -> jax.Array:
    """:func:`grayscale` with probability ``p``."""
    return grayscale(image, jax.random.uniform(key) < p)


def _reflect_band(n: int, taps: jax.Array) -> jax.Array:
    """(n, n) matrix M with (M @ v)[i] = sum_t taps[t] v[reflect(i + t - r)], r = len(taps) // 2:
    a 1-D filter with reflected borders (numpy's "reflect": the edge sample is not repeated)."""
    r = taps.shape[0] // 2
    idx = np.arange(n)[:, None] + np.arange(-r, r + 1)[None, :]
    period = max(2 * (n - 1), 1)  # reflecting as often as the filter reaches past the edges
    idx = np.abs(idx) % period
    idx = np.where(idx > n - 1, period - idx, idx)
    rows = np.broadcast_to(np.arange(n)[:, None], idx.shape)
    return jnp.zeros((n, n), taps.dtype).at[rows, idx].add(jnp.broadcast_to(taps, idx.shape))


def blur(image, u, sigma=(0.1, 2.0), p=0.5, kernel_size: int | None = None) -> jax.Array:
    """A separable Gaussian blur from 2 uniforms: applied where u[0] < p, sigma (pixels)
    uniform in ``sigma``; the kernel spans +-3 sigma_max unless ``kernel_size`` (odd) is given;
    borders reflect."""
    size = kernel_size or 2 * math.ceil(3 * sigma[1]) + 1
    if size % 2 == 0:
        raise ValueError(f"kernel_size must be odd, got {size}")
    img = to_float(image)
    s = sigma[0] + (sigma[1] - sigma[0]) * u[1]
    t = jnp.arange(size, dtype=jnp.float32) - size // 2
    g = jnp.exp(-0.5 * jnp.square(t / s))
    g = g / g.sum()
    h, w = img.shape[:2]
    # both passes as one product with banded (H, H) and (W, W) matrices: more FLOPs than
    # shifted copies, but XLA's CPU backend fused the shifted reads with whatever produced the
    # image (a warp, a jitter) and recomputed it per tap; the pipeline runs 2-3x faster on CPU
    # (experiments/results/augment_bench_cpu.md), exact in float32 (HIGHEST)
    x = jnp.einsum(
        "ij,jwc,kw->ikc",
        _reflect_band(h, g),
        img,
        _reflect_band(w, g),
        precision=jax.lax.Precision.HIGHEST,
    )
    return from_float(jnp.where(u[0] < p, x, img), image.dtype)


def gaussian_blur(
    key: jax.Array,
    image: jax.Array,
    sigma: tuple[float, float] = (0.1, 2.0),
    p: float = 0.5,
    kernel_size: int | None = None,
) -> jax.Array:
    """A random :func:`blur` (probability ``p``)."""
    return blur(image, jax.random.uniform(key, (2,)), sigma, p, kernel_size)


def solarize(image: jax.Array, do: jax.Array, threshold: float = 0.5) -> jax.Array:
    """Inverts the pixels brighter than ``threshold`` (in [0, 1]) where ``do``."""
    img = to_float(image)
    out = jnp.where(img >= threshold, 1.0 - img, img)
    return from_float(jnp.where(do, out, img), image.dtype)


def random_solarize(key: jax.Array, image: jax.Array, p: float = 0.2, threshold=0.5):
    """:func:`solarize` with probability ``p``."""
    return solarize(image, jax.random.uniform(key) < p, threshold)


# ---------------------------------------------------------------------------------------------
# The segmentation pipeline.


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """The augmentations of thesis 3.3.1.2 for (image, labels) pairs; output = input size.

    Attributes:
      crop_scale: area fraction of the random resized crop (1, 1: no crop).
      crop_ratio: aspect-ratio range of the crop (width / height, relative to the image's).
      flip: probability of a left-right mirror.
      max_shift: shift, fraction of the height / width.
      scale: zoom range.
      max_rotation_deg: rotation range, degrees.
      brightness, contrast, saturation, hue: colour jitter strengths (see color_jitter).
      jitter_p: probability of the colour jitter.
      blur_sigma: Gaussian blur sigma range, pixels.
      blur_p: probability of the blur.
    """

    crop_scale: tuple[float, float] = (0.5, 1.0)
    crop_ratio: tuple[float, float] = (3 / 4, 4 / 3)
    flip: float = 0.5
    max_shift: float = 0.1
    scale: tuple[float, float] = (0.9, 1.1)
    max_rotation_deg: float = 10.0
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4
    hue: float = 0.05
    jitter_p: float = 0.8
    blur_sigma: tuple[float, float] = (0.1, 1.5)
    blur_p: float = 0.3

    def __post_init__(self):
        if not 0 < self.crop_scale[0] <= self.crop_scale[1] <= 1:
            raise ValueError(f"AugmentConfig.crop_scale must be in (0, 1], got {self.crop_scale}")
        for name in ("flip", "jitter_p", "blur_p"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"AugmentConfig.{name} must be a probability")


AUGMENT_UNIFORMS = CROP_UNIFORMS + 1 + SIMILARITY_UNIFORMS + JITTER_UNIFORMS + 2


def augment(key: jax.Array, image: jax.Array, labels: jax.Array | None, config: AugmentConfig):
    """One draw of the segmentation augmentations: crop, flip, shift / zoom / rotation as one
    warp (labels moved alike; uncovered pixels labelled -1), then colour jitter and blur.

    Args:
      key: a typed key.
      image: (H, W, 3) uint8 or float.
      labels: (H, W) int class map, or None.
      config: the augmentations.

    Returns:
      (image (H, W, 3) of the input dtype, labels (H, W) or None).
    """
    u = jax.random.uniform(key, (AUGMENT_UNIFORMS,))
    cuts = np.cumsum([CROP_UNIFORMS, 1, SIMILARITY_UNIFORMS, JITTER_UNIFORMS])
    u_crop, u_flip, u_sim, u_jit, u_blur = jnp.split(u, cuts)
    hw = image.shape[:2]
    ratio = (config.crop_ratio[0] * hw[1] / hw[0], config.crop_ratio[1] * hw[1] / hw[0])
    box = crop_box(u_crop, hw, config.crop_scale, ratio)
    mirror = flip_matrix(hw[1], u_flip[0] < config.flip)
    sim = similarity(u_sim, hw, config.max_shift, config.scale, config.max_rotation_deg)
    dtype = image.dtype
    image, labels = warp(to_float(image), crop_matrix(box, hw) @ mirror @ sim, hw, labels)
    image = jitter(
        image,
        u_jit,
        config.brightness,
        config.contrast,
        config.saturation,
        config.hue,
        config.jitter_p,
    )
    return from_float(blur(image, u_blur, config.blur_sigma, config.blur_p), dtype), labels
