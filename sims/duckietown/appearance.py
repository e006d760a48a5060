"""How a Duckietown frame looks: flat colours, or a realistic look drawn per episode.

A ``Look`` holds everything about appearance that varies between episodes: the paints' colours,
procedural textures (asphalt grain and mottling, tile seams, line wear; seeded value noise in
world coordinates, so it stays put from frame to frame), the lights (a key light with cast
shadows, a fill light, ambient), white and yellow distractor objects beside the road and paper
scraps on it, and the camera's response (exposure, white balance, gamma, vignetting, motion
blur, read and shot noise). ``flat_look`` is the plain look (texture, noise and distractors off)
with the same array shapes as ``sample_look``'s, so flat and realistic episodes vmap together.

The functions here work on the renderer's outputs (paint codes, hit points, normals, per-pixel
rays) and the town's arrays; ``camera.render_frame`` strings them together. Labels are never
changed by the look: they are the scene's geometry (a worn line is still a line; a paper scrap
is background; a distractor box is an obstacle).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sims.duckietown.road import (
    HEADING_VECS,
    PAINT_FLOOR,
    PAINT_GRASS,
    PAINT_MAT,
    PAINT_RED,
    PAINT_WHITE,
    PAINT_YELLOW,
    ROAD,
    STRAIGHT,
    RoadSpec,
    hash_u32,
)
from sims.render.geoms import PATTERN_CHECKER, PATTERN_HBANDS, PATTERN_VSTRIPES


@dataclasses.dataclass(frozen=True)
class LookConfig:
    """What the realistic look draws from (hashable; ranges are uniform).

    Attributes:
      distractors: slots for white / yellow boxes beside the road (3-D, class obstacle).
      scraps: slots for white / yellow paper scraps on the road (flat, class background).
      distractor_prob, scrap_prob: chance each slot is used in an episode.
      texture: (lo, hi) strength of the procedural textures.
      wear: (lo, hi) share of line paint worn towards the mat.
      elevation_deg: (lo, hi) key light elevation.
      key_light: (lo, hi) key light intensity; ambient: (lo, hi) ambient level.
      exposure: (lo, hi) camera gain; white_balance: max per-channel gain deviation.
      gamma: (lo, hi) tone curve exponent.
      vignette: (lo, hi) corner darkening at the lens's edge.
      shutter: (lo, hi) share of the control period the shutter is open (motion blur).
      read_noise: (lo, hi) sensor read noise, in [0, 1] intensity units.
      shot_noise: (lo, hi) shot noise scale (sigma = shot * sqrt(intensity)).
    """

    distractors: int = 8
    scraps: int = 6
    distractor_prob: float = 0.7
    scrap_prob: float = 0.5
    texture: tuple[float, float] = (0.6, 1.0)
    wear: tuple[float, float] = (0.0, 0.35)
    elevation_deg: tuple[float, float] = (30.0, 80.0)
    key_light: tuple[float, float] = (0.35, 0.75)
    ambient: tuple[float, float] = (0.3, 0.55)
    exposure: tuple[float, float] = (0.85, 1.25)
    white_balance: float = 0.08
    gamma: tuple[float, float] = (0.85, 1.15)
    vignette: tuple[float, float] = (0.1, 0.45)
    shutter: tuple[float, float] = (0.1, 0.6)
    read_noise: tuple[float, float] = (0.004, 0.016)
    shot_noise: tuple[float, float] = (0.005, 0.02)


LOOK = LookConfig()  # the default ranges


@struct.dataclass
class Look:
    """One episode's appearance (D distractor slots, S scrap slots).

    Attributes:
      palette: (NUM_PAINTS, 3) albedo of each paint code.
      texture: () strength of the procedural textures (0: flat colours).
      wear: () line wear.
      seed: () uint32 seed of the textures.
      key_dir, fill_dir: (3,) unit directions the lights travel.
      key_rgb, fill_rgb, ambient: (3,) light colours.
      shadow: () shadow strength of the key light (0: none).
      object_tint: (3,) gain on object colours.
      background: (3,) colour of what lies beyond the drawn distance.
      exposure: () gain; white_balance: (3,) gains; gamma: () tone curve exponent.
      vignette: () corner darkening; shutter: () share of the control period exposed.
      read_noise, shot_noise: () sensor noise.
      box_pos: (D, 3) distractor centres; box_half: (D, 3) half extents; box_yaw: (D,);
      box_rgb: (D, 3); box_valid: (D,) bool.
      scrap_pose: (S, 3) (x, y, yaw); scrap_half: (S, 2); scrap_rgb: (S, 3); scrap_valid: (S,).
    """

    palette: jax.Array
    texture: jax.Array
    wear: jax.Array
    seed: jax.Array
    key_dir: jax.Array
    key_rgb: jax.Array
    fill_dir: jax.Array
    fill_rgb: jax.Array
    ambient: jax.Array
    shadow: jax.Array
    object_tint: jax.Array
    background: jax.Array
    exposure: jax.Array
    white_balance: jax.Array
    gamma: jax.Array
    vignette: jax.Array
    shutter: jax.Array
    read_noise: jax.Array
    shot_noise: jax.Array
    box_pos: jax.Array
    box_half: jax.Array
    box_yaw: jax.Array
    box_rgb: jax.Array
    box_valid: jax.Array
    scrap_pose: jax.Array
    scrap_half: jax.Array
    scrap_rgb: jax.Array
    scrap_valid: jax.Array


def _unit(v):
    v = jnp.asarray(v, jnp.float32)
    return v / jnp.linalg.norm(v)


def flat_look(road: RoadSpec = ROAD, config: LookConfig = LOOK) -> Look:
    """The plain look: flat paint colours, two fixed lights, no texture, noise or distractors."""
    f = jnp.float32
    d, s = config.distractors, config.scraps
    return Look(
        palette=jnp.asarray(road.palette()),
        texture=f(0.0),
        wear=f(0.0),
        seed=jnp.uint32(0),
        key_dir=_unit([0.6, 0.35, -0.7]),
        key_rgb=jnp.asarray([0.5, 0.5, 0.47], jnp.float32),
        fill_dir=_unit([-0.5, -0.7, -0.5]),
        fill_rgb=jnp.asarray([0.3, 0.3, 0.33], jnp.float32),
        ambient=jnp.full(3, 0.45, jnp.float32),
        shadow=f(0.0),
        object_tint=jnp.ones(3, jnp.float32),
        background=jnp.asarray([0.75, 0.78, 0.82], jnp.float32),
        exposure=f(1.0),
        white_balance=jnp.ones(3, jnp.float32),
        gamma=f(1.0),
        vignette=f(0.0),
        shutter=f(0.0),
        read_noise=f(0.0),
        shot_noise=f(0.0),
        box_pos=jnp.zeros((d, 3), jnp.float32).at[:, 2].set(-100.0),
        box_half=jnp.full((d, 3), 1e-3, jnp.float32),
        box_yaw=jnp.zeros(d, jnp.float32),
        box_rgb=jnp.zeros((d, 3), jnp.float32),
        box_valid=jnp.zeros(d, bool),
        scrap_pose=jnp.full((s, 3), -100.0, jnp.float32),
        scrap_half=jnp.full((s, 2), 1e-3, jnp.float32),
        scrap_rgb=jnp.zeros((s, 3), jnp.float32),
        scrap_valid=jnp.zeros(s, bool),
    )


class _Draws:
    """Uniform numbers from one draw, handed out in slices (one random call keeps the compiled
    program small: every ``jax.random`` call is a threefry graph of its own)."""

    def __init__(self, key: jax.Array, total: int):
        self.u = jax.random.uniform(key, (total,), jnp.float32)
        self.used = 0

    def __call__(self, lo_hi=(0.0, 1.0), shape=()) -> jax.Array:
        n = int(np.prod(shape, dtype=int))
        if self.used + n > self.u.shape[0]:
            raise ValueError("_Draws: drew more numbers than allocated")
        x = self.u[self.used : self.used + n].reshape(shape)
        self.used += n
        return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * x

    def choice(self, weights: jax.Array) -> jax.Array:
        """(...) index drawn along the last axis of ``weights`` (..., n) >= 0 (uniform if all
        are zero)."""
        weights = jnp.where(jnp.sum(weights, -1, keepdims=True) > 0, weights, 1.0)
        cdf = jnp.cumsum(weights, -1)
        u = self((0.0, 1.0), weights.shape[:-1])[..., None] * cdf[..., -1:]
        return jnp.minimum(jnp.sum(cdf <= u, -1), weights.shape[-1] - 1)


def _white_or_yellow(draw: _Draws, n: int) -> jax.Array:
    white = draw((0.8, 0.97), (n, 1)) * jnp.ones((1, 3))
    yellow = jnp.stack(
        [draw((0.88, 1.0), (n,)), draw((0.65, 0.88), (n,)), draw((0.0, 0.2), (n,))], -1
    )
    return jnp.where(draw((0.0, 1.0), (n, 1)) < 0.5, white, yellow)


def _road_tiles(draw: _Draws, town, n: int) -> jax.Array:
    """(n, 2) [gj, gi] grid cells of random road tiles (any tile if the map has none)."""
    rows, cols = town.kind.shape
    road = (town.kind >= STRAIGHT).reshape(-1).astype(jnp.float32)
    flat = draw.choice(jnp.broadcast_to(road, (n, rows * cols)))
    return jnp.stack([flat // cols, flat % cols], -1)


def sample_look(key: jax.Array, town, road: RoadSpec = ROAD, config: LookConfig = LOOK) -> Look:
    """A realistic look for one episode of ``town`` (a ``town.Town``; distractors are placed
    beside its roads, scraps on them)."""
    d, s = config.distractors, config.scraps
    k_draw, k_seed = jax.random.split(key)
    draw = _Draws(k_draw, 64 + 16 * d + 12 * s)
    base = jnp.asarray(road.palette())
    mat = draw((0.07, 0.2)) + draw((-0.015, 0.015), (3,))
    white = draw((0.78, 0.96)) * (1 + draw((-0.04, 0.04), (3,)))
    yellow = base[PAINT_YELLOW] * (1 + draw((-0.12, 0.08), (3,)))
    red = base[PAINT_RED] * (1 + draw((-0.15, 0.15), (3,)))
    floors = jnp.asarray(
        [[0.48, 0.40, 0.32], [0.55, 0.55, 0.55], [0.35, 0.36, 0.40], [0.62, 0.52, 0.38]],
        jnp.float32,
    )
    floor = floors[draw.choice(jnp.ones(4))] * (1 + draw((-0.1, 0.1), (3,)))
    grass = base[PAINT_GRASS] * (1 + draw((-0.2, 0.2), (3,)))
    palette = base.at[PAINT_MAT].set(mat).at[PAINT_WHITE].set(white).at[PAINT_YELLOW].set(yellow)
    palette = palette.at[PAINT_RED].set(red).at[PAINT_FLOOR].set(floor).at[PAINT_GRASS].set(grass)
    azimuth = draw((0.0, 2 * math.pi))
    elevation = jnp.radians(draw(config.elevation_deg))
    key_dir = -jnp.stack(
        [
            jnp.cos(elevation) * jnp.cos(azimuth),
            jnp.cos(elevation) * jnp.sin(azimuth),
            jnp.sin(elevation),
        ]
    )
    warmth = draw((-0.08, 0.08))
    colour = jnp.stack([1 + warmth, jnp.float32(1.0), 1 - warmth])
    key_rgb = draw(config.key_light) * colour
    fill_az = azimuth + math.pi + draw((-0.6, 0.6))
    fill_dir = _unit(jnp.stack([jnp.cos(fill_az), jnp.sin(fill_az), jnp.float32(-1.0)]))
    fill_rgb = draw((0.05, 0.25)) * jnp.ones(3)
    ambient = draw(config.ambient) * (1 + draw((-0.05, 0.05), (3,)))
    # distractors beside the road: past a side of a road tile with no road beyond it
    tiles = _road_tiles(draw, town, d)
    size = town.tile_size
    half = size / 2
    rows, cols = town.kind.shape
    step = jnp.asarray(HEADING_VECS, jnp.int32)  # (4, 2) (di, dj) towards N E S W
    nj = jnp.clip(tiles[:, 0:1] + step[None, :, 1], 0, rows - 1)
    ni = jnp.clip(tiles[:, 1:2] + step[None, :, 0], 0, cols - 1)
    offroad = town.kind[nj, ni] < STRAIGHT  # (d, 4) the neighbour across that side
    beside = ~town.opens[tiles[:, 0], tiles[:, 1]] & offroad
    usable = jnp.any(beside, -1)
    side = draw.choice(beside.astype(jnp.float32))
    normal = jnp.asarray(HEADING_VECS)[side]  # (d, 2) outward
    tangent = jnp.stack([-normal[:, 1], normal[:, 0]], -1)
    box_half = jnp.stack(
        [draw((0.015, 0.06), (d,)), draw((0.015, 0.06), (d,)), draw((0.01, 0.07), (d,))], -1
    )
    margin = draw((0.0, 0.08), (d,)) + jnp.max(box_half[:, :2], -1)
    along = draw((-0.45, 0.45), (d,)) * size
    centre = (tiles[:, ::-1].astype(jnp.float32) - 0.5) * size
    xy = centre + normal * (half + margin)[:, None] + tangent * along[:, None]
    box_pos = jnp.concatenate([xy, box_half[:, 2:]], -1)
    # paper scraps on the road: anywhere on a random road tile
    scrap_tiles = _road_tiles(draw, town, s)
    scrap_centre = (scrap_tiles[:, ::-1].astype(jnp.float32) - 0.5) * size
    scrap_xy = scrap_centre + draw((-0.45, 0.45), (s, 2)) * size
    scrap_pose = jnp.concatenate([scrap_xy, draw((0.0, math.pi), (s, 1))], -1)
    balance = 1 + draw((-config.white_balance, config.white_balance), (3,))
    return Look(
        palette=palette,
        texture=draw(config.texture),
        wear=draw(config.wear),
        seed=jax.random.bits(k_seed, (), jnp.uint32),
        key_dir=key_dir,
        key_rgb=key_rgb,
        fill_dir=fill_dir,
        fill_rgb=fill_rgb,
        ambient=ambient,
        shadow=draw((0.6, 0.9)),
        object_tint=1 + draw((-0.1, 0.1), (3,)),
        background=draw((0.35, 0.85)) * (1 + draw((-0.08, 0.08), (3,))),
        exposure=draw(config.exposure),
        white_balance=balance,
        gamma=draw(config.gamma),
        vignette=draw(config.vignette),
        shutter=draw(config.shutter),
        read_noise=draw(config.read_noise),
        shot_noise=draw(config.shot_noise),
        box_pos=box_pos,
        box_half=box_half,
        box_yaw=jnp.arctan2(tangent[:, 1], tangent[:, 0]) + draw((-0.3, 0.3), (d,)),
        box_rgb=_white_or_yellow(draw, d),
        box_valid=(draw((0.0, 1.0), (d,)) < config.distractor_prob) & usable,
        scrap_pose=scrap_pose,
        scrap_half=draw((0.008, 0.035), (s, 2)),
        scrap_rgb=_white_or_yellow(draw, s),
        scrap_valid=draw((0.0, 1.0), (s,)) < config.scrap_prob,
    )


# -- procedural textures ------------------------------------------------------------------------


def value_noise(seed: jax.Array, xy: jax.Array, scale: float) -> jax.Array:
    """(P,) smooth noise in [0, 1) at points (P, 2) with features of ``scale`` metres."""
    p = xy / scale
    cell = jnp.floor(p)
    f = p - cell
    f = f * f * (3 - 2 * f)
    ci = cell.astype(jnp.int32).astype(jnp.uint32)

    def corner(dx, dy):
        h = hash_u32(
            (ci[:, 0] + dx) * jnp.uint32(0x8DA6B343)
            ^ (ci[:, 1] + dy) * jnp.uint32(0xD8163841)
            ^ seed
        )
        return h.astype(jnp.float32) / 4294967296.0

    top = corner(0, 0) * (1 - f[:, 0]) + corner(1, 0) * f[:, 0]
    bottom = corner(0, 1) * (1 - f[:, 0]) + corner(1, 1) * f[:, 0]
    return top * (1 - f[:, 1]) + bottom * f[:, 1]


def floor_albedo(look: Look, paint: jax.Array, xy: jax.Array, tile_size: jax.Array) -> jax.Array:
    """(P, 3) albedo of floor points: the paint's colour with grain, mottling, seams and wear.

    Args:
      look: the look.
      paint: (P,) paint codes (``road.PAINT_*``).
      xy: (P, 2) world points, metres.
      tile_size: () metres (tile seams lie on its grid).
    """
    seed = look.seed
    colour = look.palette[paint]
    t = look.texture
    grain = value_noise(seed, xy, 0.006) - 0.5
    mottle = value_noise(seed + 1, xy, 0.15) - 0.5
    broad = value_noise(seed + 2, xy, 0.6) - 0.5
    is_mat = paint == PAINT_MAT
    is_line = (paint == PAINT_WHITE) | (paint == PAINT_YELLOW) | (paint == PAINT_RED)
    amp = jnp.where(is_mat, 0.45, jnp.where(paint == PAINT_GRASS, 0.6, 0.12))
    gain = 1 + t * (amp * grain + 0.25 * mottle + 0.12 * broad)
    # worn paint: patches where the mat shows through, in proportion to look.wear
    worn = jnp.clip((value_noise(seed + 3, xy, 0.02) - (1 - look.wear)) * 4, 0, 1)
    fade = jnp.where(is_line, 0.6 * worn, 0.0)[:, None]
    colour = colour * (1 - fade) + look.palette[PAINT_MAT][None] * fade
    # tile seams: the foam tiles' joints, a few millimetres wide
    frac = jnp.mod(xy / tile_size, 1.0) * tile_size
    edge = jnp.minimum(jnp.min(frac, -1), jnp.min(tile_size - frac, -1))
    on_tile = paint != PAINT_FLOOR
    seam = on_tile & (edge < 0.0025) & (t > 0)
    colour = colour * gain[:, None]
    return jnp.where(seam[:, None], colour * 0.55 + 0.02, colour)


def pattern_mix(code: jax.Array, point: jax.Array, scale: jax.Array) -> jax.Array:
    """(P,) weight of a geom's second colour for its pattern at world points (P, 3)."""
    point = point + 1e-3
    cell = jnp.floor(point / jnp.maximum(scale, 1e-6)[:, None]).astype(jnp.int32)
    checker = jnp.sum(cell, -1) % 2
    bands = cell[:, 2] % 2
    stripes = (
        jnp.floor((point[:, 0] + point[:, 1]) / jnp.maximum(scale, 1e-6)).astype(jnp.int32) % 2
    )
    mix = jnp.select(
        [code == PATTERN_CHECKER, code == PATTERN_HBANDS, code == PATTERN_VSTRIPES],
        [checker, bands, stripes],
        0,
    )
    return mix.astype(jnp.float32)


def irradiance(look: Look, normal: jax.Array, lit: jax.Array) -> jax.Array:
    """(P, 3) light reaching surfaces of normals (P, 3); ``lit`` (P,) in [0, 1] scales the key
    light (1: unshadowed)."""
    key = jnp.maximum(-normal @ look.key_dir, 0.0)[:, None] * look.key_rgb[None]
    fill = jnp.maximum(-normal @ look.fill_dir, 0.0)[:, None] * look.fill_rgb[None]
    return look.ambient[None] + key * lit[:, None] + fill


def shadowed(look: Look, town, xy: jax.Array, samples: int = 3) -> jax.Array:
    """(P,) in [0, 1]: how much of the key light objects and distractors block at floor points.

    An object's shadow is its footprint swept along the light's horizontal direction by its
    height / tan(elevation); the sweep is sampled at ``samples`` points. Returns 0 where the
    look has no shadows.
    """
    horizontal = -look.key_dir[:2]
    tan_el = jnp.maximum(-look.key_dir[2], 0.05) / jnp.maximum(jnp.linalg.norm(horizontal), 1e-3)
    toward = horizontal / jnp.maximum(jnp.linalg.norm(horizontal), 1e-6)
    centre = jnp.concatenate([town.foot_centre, look.box_pos[:, :2]])
    half = jnp.concatenate([town.foot_half, look.box_half[:, :2]])
    rounding = jnp.concatenate([town.foot_round, jnp.zeros_like(look.box_yaw)])
    yaw = jnp.concatenate([town.foot_yaw, look.box_yaw])
    height = jnp.concatenate([town.foot_height, 2 * look.box_half[:, 2]])
    valid = jnp.concatenate([town.foot_valid, look.box_valid])
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    dark = jnp.zeros(xy.shape[0], jnp.float32)
    for k in range(samples):
        reach = (k + 0.5) / samples * height / tan_el  # (O,)
        # the point, moved towards the light, inside the footprint?
        rel = xy[:, None, :] + toward[None, None] * reach[None, :, None] - centre[None]
        lx = jnp.abs(rel[..., 0] * c[None] + rel[..., 1] * s[None]) - half[None, :, 0]
        ly = jnp.abs(-rel[..., 0] * s[None] + rel[..., 1] * c[None]) - half[None, :, 1]
        outside = jnp.hypot(jnp.maximum(lx, 0), jnp.maximum(ly, 0)) - rounding[None]
        soft = jnp.clip(0.5 - outside / 0.01, 0.0, 1.0) * valid[None]
        dark = jnp.maximum(dark, jnp.max(soft, -1))
    return dark * look.shadow


def scraps(look: Look, xy: jax.Array) -> tuple[jax.Array, jax.Array]:
    """((P,) bool a paper scrap covers the point, (P, 3) its colour)."""
    rel = xy[:, None, :] - look.scrap_pose[None, :, :2]
    c, s = jnp.cos(look.scrap_pose[:, 2]), jnp.sin(look.scrap_pose[:, 2])
    u = jnp.abs(rel[..., 0] * c[None] + rel[..., 1] * s[None])
    v = jnp.abs(-rel[..., 0] * s[None] + rel[..., 1] * c[None])
    inside = (u <= look.scrap_half[None, :, 0]) & (v <= look.scrap_half[None, :, 1])
    inside = inside & look.scrap_valid[None]
    which = jnp.argmax(inside, -1)
    return jnp.any(inside, -1), look.scrap_rgb[which]


# -- the camera's response ----------------------------------------------------------------------


def expose(look: Look, linear: jax.Array, cos_angle: jax.Array) -> jax.Array:
    """(..., 3) radiance after gain, white balance and vignetting (``cos_angle`` (...,): the
    cosine between each pixel's ray and the optical axis)."""
    falloff = 1 - look.vignette * (1 - cos_angle**4)
    gain = (look.exposure * look.white_balance).reshape((1,) * (linear.ndim - 1) + (3,))
    return linear * gain * falloff[..., None]


def motion_blur(image: jax.Array, flow: jax.Array, shutter: jax.Array, taps: int = 5) -> jax.Array:
    """(h, w, 3) the image averaged along each pixel's motion over the exposure.

    Args:
      image: (h, w, 3) float image.
      flow: (h, w, 2) where each pixel's scene point was one control period earlier, minus
        where it is now, in pixels of this grid (rows, cols).
      shutter: () share of the control period the shutter is open (0: no blur).
      taps: samples along the motion.
    """
    h, w = image.shape[:2]
    rows, cols = jnp.meshgrid(
        jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32), indexing="ij"
    )
    out = jnp.zeros_like(image)
    for k in range(taps):
        t = shutter * k / max(taps - 1, 1)
        r = jnp.clip(rows + t * flow[..., 0], 0, h - 1)
        c = jnp.clip(cols + t * flow[..., 1], 0, w - 1)
        r0, c0 = jnp.floor(r).astype(jnp.int32), jnp.floor(c).astype(jnp.int32)
        r1, c1 = jnp.minimum(r0 + 1, h - 1), jnp.minimum(c0 + 1, w - 1)
        fr, fc = (r - r0)[..., None], (c - c0)[..., None]
        top = image[r0, c0] * (1 - fc) + image[r0, c1] * fc
        bottom = image[r1, c0] * (1 - fc) + image[r1, c1] * fc
        out = out + top * (1 - fr) + bottom * fr
    return out / taps


def sensor(look: Look, image: jax.Array, key: jax.Array) -> jax.Array:
    """(h, w, 3) uint8: tone curve, read and shot noise, quantisation."""
    x = jnp.clip(image, 0.0, 1.0) ** look.gamma
    sigma = jnp.sqrt(look.read_noise**2 + look.shot_noise**2 * x)
    x = x + sigma * jax.random.normal(key, x.shape, jnp.float32)
    return jnp.clip(jnp.round(x * 255.0), 0, 255).astype(jnp.uint8)
