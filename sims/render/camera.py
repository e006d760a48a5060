"""Pinhole cameras rendered by ray casting: RGB with Lambert shading, depth and segmentation.

One call renders one camera of one scene; vmap it over cameras and environments at the call
site. The camera frame is MuJoCo's: x right, y up, looking along -z.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sims.render.geoms import (
    PATTERN_CHECKER,
    PATTERN_HBANDS,
    PATTERN_VSTRIPES,
    PATTERN_WAINSCOT,
    RenderScene,
)
from sims.render.raycast import RayHits, cast_rays, hit_normals


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Static settings of a camera image (hashable: a static argument of jit).

    Attributes:
      height: image rows, pixels.
      width: image columns, pixels.
      hfov_deg: horizontal field of view, degrees (the vertical one follows the aspect ratio).
      max_dist: hits beyond this distance are background, metres.
      background: RGB in [0, 1] of pixels that hit nothing.
      depth: also return the (H, W) distance along each pixel's ray.
      segmentation: also return per-pixel geom index and class label.
    """

    height: int = 96
    width: int = 96
    hfov_deg: float = 90.0
    max_dist: float = 100.0
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    depth: bool = False
    segmentation: bool = False

    def __post_init__(self):
        if self.height < 1 or self.width < 1:
            raise ValueError(f"image size must be positive, got {self.height}x{self.width}")
        if not 0.0 < self.hfov_deg < 180.0:
            raise ValueError(f"hfov_deg must be in (0, 180), got {self.hfov_deg}")


class Frame(NamedTuple):
    """A rendered camera image.

    Attributes:
      rgb: (H, W, 3) uint8.
      depth: (H, W) float32 distance along the pixel's ray, metres (inf: background), or None.
      geom: (H, W) int32 index of the geom seen (-1: background), or None.
      label: (H, W) int32 class label of the geom seen (-1: background), or None.
    """

    rgb: jax.Array
    depth: jax.Array | None
    geom: jax.Array | None
    label: jax.Array | None


def pixel_directions(config: RenderConfig) -> np.ndarray:
    """(H * W, 3) unit ray directions in the camera frame, row-major from the top-left pixel."""
    tan_x = math.tan(math.radians(config.hfov_deg) / 2)
    tan_y = tan_x * config.height / config.width
    u = (2 * (np.arange(config.width) + 0.5) / config.width - 1) * tan_x
    v = (1 - 2 * (np.arange(config.height) + 0.5) / config.height) * tan_y
    uu, vv = np.meshgrid(u, v)
    d = np.stack([uu, vv, -np.ones_like(uu)], -1).reshape(-1, 3)
    return (d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32)


def camera_rays(cam_pos: jax.Array, cam_mat: jax.Array, config: RenderConfig) -> jax.Array:
    """(H * W, 3) world-frame unit directions of a camera at ``cam_pos`` with rotation (3, 3)."""
    d = jnp.asarray(pixel_directions(config))
    # d @ cam_mat.T written elementwise (fusible; no 3x3 matrix product kernel)
    cols = cam_mat.T[None]  # (1, 3, 3): row k is camera axis k in the world
    return d[:, 0:1] * cols[:, 0] + d[:, 1:2] * cols[:, 1] + d[:, 2:3] * cols[:, 2]


def _pattern_mix(code: jax.Array, point: jax.Array, scale: jax.Array) -> jax.Array:
    """(R,) weight of the second colour for pattern ``code`` at world points (R, 3)."""
    # the small offset keeps surfaces lying exactly on a cell boundary (floors at z = 0, walls on
    # grid lines) from flickering between two cells with rounding noise
    point = point + 1e-3
    cell = jnp.floor(point / jnp.maximum(scale, 1e-6)[:, None]).astype(jnp.int32)
    checker = jnp.sum(cell, axis=-1) % 2
    bands = cell[:, 2] % 2
    stripes = (
        jnp.floor((point[:, 0] + point[:, 1]) / jnp.maximum(scale, 1e-6)).astype(jnp.int32) % 2
    )
    wainscot = (point[:, 2] < scale).astype(jnp.int32)
    mix = jnp.select(
        [
            code == PATTERN_CHECKER,
            code == PATTERN_HBANDS,
            code == PATTERN_VSTRIPES,
            code == PATTERN_WAINSCOT,
        ],
        [checker, bands, stripes, wainscot],
        0,
    )
    return mix.astype(jnp.float32)


def map_cells(scene: RenderScene, index: jax.Array, probe: jax.Array):
    """(texture (R,), row (R,), col (R,)) of the world-map cells sampled at ``probe`` (R, 2)
    (world xy) by hits of geoms ``index`` (R,) (-1: none)."""
    tex = scene.geoms.texture[jnp.maximum(index, 0)]
    maps = scene.maps
    ij = jnp.floor((probe - maps.origin[None]) / maps.cell).astype(jnp.int32)
    m_h, m_w = maps.rgbp.shape[1], maps.rgbp.shape[2]
    return tex, jnp.clip(ij[:, 1], 0, m_h - 1), jnp.clip(ij[:, 0], 0, m_w - 1)


def map_probe(scene: RenderScene, hits: RayHits, origin: jax.Array, dirs: jax.Array):
    """(R, 2) where each hit samples the world maps: ``offset`` metres back along its ray."""
    dist = jnp.where(hits.index >= 0, hits.dist, 0.0)
    return origin[None, :2] + (dist - scene.maps.offset)[:, None] * dirs[:, :2]


def shade_surface(
    scene: RenderScene,
    index: jax.Array,
    point: jax.Array,
    probe: jax.Array,
    normal: jax.Array,
    background,
) -> jax.Array:
    """(R, 3) float colours in [0, 1]: albedo x (ambient + Lambert lights) of surfaces.

    Args:
      scene: the geoms' appearance, the maps and the lights.
      index: (R,) geom seen (-1: background).
      point: (R, 3) hit points; probe: (R, 2) where the maps are sampled (``map_probe``).
      normal: (R, 3) unit normals facing the viewer.
      background: RGB of the background.

    Written elementwise (no small matrix products), so XLA fuses it with the caster.
    """
    g = scene.geoms
    idx = jnp.maximum(index, 0)
    hit = index >= 0
    rgb, rgb2 = g.rgb[idx], g.rgb2[idx]
    code, scale = g.pattern[idx], g.pattern_scale[idx]
    tex, row, col = map_cells(scene, index, probe)
    texel = scene.maps.rgbp[jnp.maximum(tex, 0), row, col]  # (R, 4)
    textured = (tex >= 0)[:, None]
    tex_rgb = texel[:, :3].astype(jnp.float32) / 255.0
    rgb = jnp.where(textured, tex_rgb, rgb)
    rgb2 = jnp.where(textured, tex_rgb * 0.78, rgb2)
    code = jnp.where(tex >= 0, texel[:, 3].astype(jnp.int32), code)
    mix = _pattern_mix(code, point, scale)[:, None]
    albedo = rgb * (1 - mix) + rgb2 * mix

    light = scene.lighting
    irradiance = jnp.broadcast_to(light.ambient[None], rgb.shape)
    for k in range(light.direction.shape[0]):  # a few lights: unrolled, elementwise
        d = light.direction[k]
        lambert = jnp.maximum(
            -(normal[:, 0] * d[0] + normal[:, 1] * d[1] + normal[:, 2] * d[2]), 0.0
        )
        irradiance = irradiance + lambert[:, None] * light.diffuse[k : k + 1]
    colour = albedo * irradiance
    return jnp.where(hit[:, None], colour, jnp.asarray(background, jnp.float32)[None])


def shade(
    scene: RenderScene, hits: RayHits, origin: jax.Array, dirs: jax.Array, background
) -> jax.Array:
    """(R, 3) float colours in [0, 1] of the hits of rays ``dirs`` (R, 3) from ``origin``."""
    hit = hits.index >= 0
    dist = jnp.where(hit, hits.dist, 0.0)
    point = origin[None] + dist[:, None] * dirs
    normal = hit_normals(scene.geoms, hits, origin, dirs)
    # face the viewer: a ray that sees a surface sees its front
    normal = jnp.where(jnp.sum(normal * dirs, -1, keepdims=True) > 0, -normal, normal)
    probe = map_probe(scene, hits, origin, dirs)
    return shade_surface(scene, hits.index, point, probe, normal, background)


def render(
    scene: RenderScene, cam_pos: jax.Array, cam_mat: jax.Array, config: RenderConfig
) -> Frame:
    """Renders one camera.

    Args:
      scene: geoms, maps and lights.
      cam_pos: (3,) camera position, metres.
      cam_mat: (3, 3) camera rotation, columns = camera x, y, z axes in the world frame.
      config: static image settings.

    Returns:
      The Frame: RGB (H, W, 3) uint8 and, if configured, depth, geom index and label.
    """
    cam_pos = jnp.asarray(cam_pos, jnp.float32)
    cam_mat = jnp.asarray(cam_mat, jnp.float32)
    if cam_pos.shape != (3,) or cam_mat.shape != (3, 3):
        raise ValueError(
            f"cam_pos must be (3,), cam_mat (3, 3); got {cam_pos.shape}, {cam_mat.shape}"
        )
    dirs = camera_rays(cam_pos, cam_mat, config)
    hits = cast_rays(scene.geoms, cam_pos, dirs, config.max_dist)
    return frame_from_hits(scene, hits, cam_pos, dirs, config)


def frame_from_hits(
    scene: RenderScene, hits: RayHits, cam_pos: jax.Array, dirs: jax.Array, config: RenderConfig
) -> Frame:
    """The Frame of a camera whose rays ``dirs`` (H * W, 3) from ``cam_pos`` hit ``hits``."""
    colour = shade(scene, hits, cam_pos, dirs, config.background)
    return frame_from_colour(scene, hits, colour, map_probe(scene, hits, cam_pos, dirs), config)


def frame_from_colour(
    scene: RenderScene, hits: RayHits, colour: jax.Array, probe: jax.Array, config: RenderConfig
) -> Frame:
    """The Frame of shaded hits: ``colour`` (H * W, 3) in [0, 1], ``probe`` (H * W, 2) where the
    maps were sampled (for painted labels); shared by the general and the column caster."""
    shape = (config.height, config.width)
    rgb = jnp.clip(jnp.round(colour * 255.0), 0, 255).astype(jnp.uint8).reshape(shape + (3,))
    depth = hits.dist.reshape(shape) if config.depth else None
    geom = label = None
    if config.segmentation:
        geom = hits.index.reshape(shape)
        label = jnp.where(hits.index >= 0, scene.geoms.label[jnp.maximum(hits.index, 0)], -1)
        if scene.maps.label is not None:
            tex, row, col = map_cells(scene, hits.index, probe)
            painted = scene.maps.label[jnp.maximum(tex, 0), row, col]
            label = jnp.where((hits.index >= 0) & (tex >= 0) & (painted >= 0), painted, label)
        label = label.reshape(shape)
    return Frame(rgb, depth, geom, label)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(3, 3) camera rotation looking from ``eye`` to ``target`` (host helper for tests/plots)."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(back, right), back], axis=1).astype(np.float32)
