"""A forward model in image space from camera geometry alone: each action's next views guessed
by warping the current ones, no training.

A robot action that turns the body by ``theta`` turns every camera on it by ``theta`` about the
vertical axis: for a pinhole camera that is an exact homography of its image (new content
entering at the border excepted, filled by repeating the edge). A move of ``t`` metres along
the heading moves a camera looking at yaw offset ``phi`` by ``t cos(phi)`` along its axis: for
a scene at one assumed depth ``D`` ahead that is a zoom about the image centre by
``D / (D - t cos(phi))`` (the lateral ``t sin(phi)`` is left out: exact for front and back
cameras, a parallax error for side ones). Only the intrinsics (the horizontal field of view),
the cameras' yaws and each action's (distance, turn) enter: what a real robot knows of itself.

:func:`next_views` is one example's (K, H, W, C) images -> (A, K, H, W, C), one set per action;
vmap it over a batch. :class:`WarpAgent` is Algorithm 1 (``navigate.O4AAgent``) on h's codes of
these in place of f's guesses.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp

from o4a_jax import augment


@dataclasses.dataclass(frozen=True)
class ViewWarpConfig:
    """Camera geometry of the warp (static, hashable).

    Attributes:
      hfov_deg: horizontal field of view of every camera, degrees (square pixels).
      camera_yaws: each camera's yaw offset from the heading, radians (K of them; left > 0).
      motions: per action, (metres along the heading, radians of turn, left > 0); STOP (0, 0).
      depth: the assumed distance of what the cameras see, metres: sets a move's zoom.
    """

    hfov_deg: float
    camera_yaws: tuple[float, ...]
    motions: tuple[tuple[float, float], ...]
    depth: float = 2.0

    def __post_init__(self):
        if not 0 < self.hfov_deg < 180:
            raise ValueError(f"hfov_deg must be in (0, 180), got {self.hfov_deg}")
        if not self.camera_yaws or not self.motions:
            raise ValueError("camera_yaws and motions must each name at least one")
        if any(len(m) != 2 for m in self.motions):
            raise ValueError(f"motions must be (metres, radians) pairs, got {self.motions}")
        reach = max(abs(t) for t, _ in self.motions)
        if not self.depth > reach:
            raise ValueError(
                f"depth must exceed the longest move ({reach} m) or the zoom flips, "
                f"got {self.depth}"
            )


def _pixels_to_plane(hw: tuple[int, int], hfov_deg: float) -> jnp.ndarray:
    """(3, 3): pixel (row, col, 1) (centres at +0.5) -> image-plane (v, u, 1): u = tan of
    the angle right of the axis, v up, as ``sims.render.columns.pixel_tangents``."""
    h, w = hw
    tan_x = math.tan(math.radians(hfov_deg) / 2)
    tan_y = tan_x * h / w
    return jnp.array(
        [[-2 * tan_y / h, 0.0, tan_y], [0.0, 2 * tan_x / w, -tan_x], [0.0, 0.0, 1.0]], jnp.float32
    )


def motion_matrix(
    hw: tuple[int, int], hfov_deg: float, forward: jax.Array, turn: jax.Array
) -> jax.Array:
    """(3, 3) homography: a pixel of the view after the camera moves ``forward`` metres along
    its axis (as a zoom at depth 1: pass ``t / depth``) and then turns ``turn`` radians left
    -> where that ray falls in the view before (``augment.warp``'s output -> source map)."""
    n = _pixels_to_plane(hw, hfov_deg)
    c, s = jnp.cos(turn), jnp.sin(turn)
    zero, one = jnp.zeros(()), jnp.ones(())
    # turned left by `turn`: the new ray (u', v', 1) is (u' c - s, v', u' s + c) before it
    unturn = jnp.array([[one, zero, zero], [zero, c, -s], [zero, s, c]])
    # moved by d (in units of the depth): a point at depth 1 ahead appears 1 / (1 - d) larger
    unmove = jnp.diag(jnp.stack([1 - forward, 1 - forward, one]))
    return jnp.linalg.inv(n) @ unmove @ unturn @ n


def next_views(images: jax.Array, config: ViewWarpConfig) -> jax.Array:
    """(A, K, H, W, C) guesses of the views after each of ``config.motions`` from the current
    (K, H, W, C) views (one per ``config.camera_yaws``), of the input's dtype; STOP's (0, 0)
    returns the views unchanged (up to resampling)."""
    if images.ndim != 4 or images.shape[0] != len(config.camera_yaws):
        raise ValueError(
            f"images must be (K={len(config.camera_yaws)}, H, W, C), got {images.shape}"
        )
    hw = images.shape[1:3]
    motions = jnp.asarray(config.motions, jnp.float32)  # (A, 2)
    yaws = jnp.asarray(config.camera_yaws, jnp.float32)  # (K,)

    def one(motion, yaw, image):
        along = motion[0] * jnp.cos(yaw) / config.depth
        return augment.warp(image, motion_matrix(hw, config.hfov_deg, along, motion[1]), hw,
                            fill=None)[0]  # fmt: skip

    per_camera = jax.vmap(one, in_axes=(None, 0, 0))  # the K cameras of one action
    return jax.vmap(per_camera, in_axes=(0, None, None))(motions, yaws, images)


@dataclasses.dataclass(frozen=True)
class WarpAgent:
    """Algorithm 1 with f replaced by h of the warped views: each action's next views guessed
    by :func:`next_views` (STOP's are the current views), then
    ``navigate.O4AAgent.act_on_views``: h's codes of them in Algorithm 1 (the potential,
    A_free, the stop test and its patience, the scan). The world's observation must be
    (K, H, W, C) in ``warp``'s camera order; vmap over episodes as any agent
    (``navigate.evaluate``)."""

    agent: Any  # navigate.O4AAgent
    warp: ViewWarpConfig

    def init(self, params, goal_obs, key):
        return self.agent.init(params, goal_obs, key)

    def act(self, params, state, obs, free_actions):
        views = next_views(obs, self.warp).at[self.agent.stop_action].set(obs)
        return self.agent.act_on_views(params, state, views, free_actions)
