"""The robot's range sensor and A_free, the thesis's collision check of FORWARD.

The range sensor casts horizontal rays at the collision sphere's centre height against the
scene's prisms (``cast_horizontal``: walls and the furniture standing at that height). A_free
follows the thesis (4.2.3): only FORWARD can collide, and it is blocked when the collision box
ahead of the robot (0.5 m x 0.17 m half width by default) covers an occupied grid cell.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from sims.indoor.robot import FORWARD
from sims.render.columns import PrismScene, cast_horizontal


def range_offsets(num_rays: int, fov_deg: float) -> np.ndarray:
    """(R,) ray angles relative to the heading, radians: evenly over ``fov_deg`` centred ahead
    (a full circle starts half a step past straight back, so no ray is doubled)."""
    span = math.radians(fov_deg)
    if fov_deg >= 360:
        step = span / num_rays
        return (-span / 2 + step * (np.arange(num_rays) + 0.5)).astype(np.float32)
    step = span / max(num_rays - 1, 1)
    return (-span / 2 + step * np.arange(num_rays)).astype(np.float32)


def range_scan(
    ps: PrismScene, pose: jax.Array, offsets: np.ndarray, height: float, max_range: float
) -> jax.Array:
    """(R,) distances (metres, at most ``max_range``) from ``pose`` (3,) at ``height`` along the
    headings ``pose[2] + offsets``."""
    ang = pose[2] + jnp.asarray(offsets)
    dirs = jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)
    origin = jnp.stack([pose[0], pose[1], jnp.float32(height)])
    return jnp.minimum(cast_horizontal(ps, origin, dirs).dist, max_range)


def box_points(length: float, half_width: float, spacing: float = 0.05) -> np.ndarray:
    """(n, 2) sample points (ahead, left) of the collision box, ``spacing`` metres apart."""
    us = np.linspace(0.0, length, max(2, int(math.ceil(length / spacing)) + 1))
    vs = np.linspace(-half_width, half_width, max(2, int(math.ceil(2 * half_width / spacing)) + 1))
    uu, vv = np.meshgrid(us, vs)
    return np.stack([uu.ravel(), vv.ravel()], -1).astype(np.float32)


def free_actions(
    occupied: jax.Array,
    scene: jax.Array,
    origin: jax.Array,
    cell: jax.Array,
    pose: jax.Array,
    points: np.ndarray,
    num_actions: int = 4,
) -> jax.Array:
    """(num_actions,) bool A_free: FORWARD is blocked when a point of the collision box
    ``points`` (n, 2) ahead of ``pose`` (3,) falls on an occupied cell of scene ``scene`` of the
    stacked grids ``occupied`` (S, Hg, Wg) (read at those cells only)."""
    pts = jnp.asarray(points)
    x, y, yaw = pose[0], pose[1], pose[2]
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    px = x + pts[:, 0] * c - pts[:, 1] * s
    py = y + pts[:, 0] * s + pts[:, 1] * c
    hg, wg = occupied.shape[1:]
    col = jnp.floor((px - origin[0]) / cell).astype(jnp.int32)
    row = jnp.floor((py - origin[1]) / cell).astype(jnp.int32)
    inside = (row >= 0) & (row < hg) & (col >= 0) & (col < wg)
    occ = occupied[scene, jnp.clip(row, 0, hg - 1), jnp.clip(col, 0, wg - 1)]
    blocked = jnp.any(jnp.where(inside, occ, True))
    return jnp.ones(num_actions, bool).at[FORWARD].set(~blocked)
