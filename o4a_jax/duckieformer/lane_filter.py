"""Duckietown's histogram lane filter over (d, phi) and its PD lane controller, in JAX.

Each edge segment of the line detector votes for the (d, phi) that would put it on the edge of
its line: with the lane's centre at lateral 0 (left positive), the white line's inner edge is at
-lane_width / 2 and its outer edge a white line width further right; the yellow line's inner
edge at +lane_width / 2 and its outer edge a yellow width further left. The belief is a
histogram over d in [d_min, d_max) and phi in [phi_min, phi_max) (REFERENCE.md defaults);
``predict`` moves it by the commanded (v, omega) with Gaussian process noise; ``update``
multiplies it by the smoothed vote histogram. The controller steers on the belief's mode:
omega = k_d * d + k_phi * phi (phi, the heading error, is the derivative term of d).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from o4a_jax.duckieformer.hsv import EdgeSegments, LineDetectorConfig, detect_edges


@dataclasses.dataclass(frozen=True)
class LaneFilterConfig:
    """Histogram filter and controller settings (metres, radians, seconds).

    Attributes:
      d_range, phi_range: (min, max) of the histogram.
      d_step, phi_step: cell sizes.
      lane_width: between the lines' inner edges.
      white_width, yellow_width: line widths.
      sigma_d0, sigma_phi0: the initial belief's spread.
      process_d, process_phi: prediction noise per step.
      vote_blur: vote histogram smoothing, cells.
      dt: control period.
      k_d, k_phi: PD gains (omega = k_d d + k_phi phi), rad/s per metre / per radian.
      speed: constant forward speed, m/s.
      omega_max: |omega| clip, rad/s.
      detector: the line detector.
    """

    d_range: tuple[float, float] = (-0.3, 0.3)
    phi_range: tuple[float, float] = (-1.5, 1.5)
    d_step: float = 0.02
    phi_step: float = 0.1
    lane_width: float = 0.23
    white_width: float = 0.05
    yellow_width: float = 0.025
    sigma_d0: float = 0.1
    sigma_phi0: float = 0.1
    process_d: float = 0.01
    process_phi: float = 0.05
    vote_blur: float = 1.0
    dt: float = 0.05
    k_d: float = -6.0
    k_phi: float = -5.0
    speed: float = 0.25
    omega_max: float = 6.0
    detector: LineDetectorConfig = LineDetectorConfig()

    @property
    def shape(self) -> tuple[int, int]:
        nd = int(round((self.d_range[1] - self.d_range[0]) / self.d_step))
        nphi = int(round((self.phi_range[1] - self.phi_range[0]) / self.phi_step))
        return nd, nphi

    def centres(self) -> tuple[jax.Array, jax.Array]:
        nd, nphi = self.shape
        d = self.d_range[0] + (jnp.arange(nd) + 0.5) * self.d_step
        phi = self.phi_range[0] + (jnp.arange(nphi) + 0.5) * self.phi_step
        return d, phi


@struct.dataclass
class LaneBelief:
    """The filter's state.

    Attributes:
      belief: (nd, nphi) probabilities over (d, phi).
      command: (2,) the last (v, omega) command, for the prediction.
    """

    belief: jax.Array  # (nd, nphi)
    command: jax.Array  # (2,)


def _gaussian(centres, mean, sigma):
    return jnp.exp(-0.5 * ((centres - mean) / sigma) ** 2)


def init_belief(config: LaneFilterConfig) -> LaneBelief:
    """A Gaussian belief at (0, 0) with the initial sigmas."""
    d, phi = config.centres()
    b = _gaussian(d, 0.0, config.sigma_d0)[:, None] * _gaussian(phi, 0.0, config.sigma_phi0)[None]
    return LaneBelief(belief=b / jnp.sum(b), command=jnp.zeros(2, jnp.float32))


def _blur(h: jax.Array, sigma_cells: tuple[float, float]) -> jax.Array:
    """Separable Gaussian blur of (nd, nphi), edges zero-padded."""
    for axis, s in enumerate(sigma_cells):
        if s <= 0:
            continue
        r = max(1, int(math.ceil(3 * s)))
        k = jnp.exp(-0.5 * (jnp.arange(-r, r + 1) / s) ** 2)
        k = k / jnp.sum(k)
        h = jnp.apply_along_axis(lambda v, k=k: jnp.convolve(v, k, mode="same"), axis, h)
    return h


def votes(segments: EdgeSegments, config: LaneFilterConfig) -> tuple[jax.Array, jax.Array]:
    """((P, 2) voted (d, phi) per edge pixel, (P,) weight: 1 for valid white / yellow edges)."""
    t, p = segments.tangent, segments.point
    phi = -jnp.arctan2(t[:, 1], t[:, 0])
    left_normal = jnp.stack([-t[:, 1], t[:, 0]], -1)
    dist = jnp.sum(left_normal * p, -1)  # edge's offset to the left of the robot
    half = config.lane_width / 2
    # white: colour on the right of the edge = its inner (left) edge
    y_white = jnp.where(segments.colour_left, -half - config.white_width, -half)
    y_yellow = jnp.where(segments.colour_left, half, half + config.yellow_width)
    y_edge = jnp.where(segments.white, y_white, y_yellow)
    d = y_edge - dist
    weight = (segments.white | segments.yellow).astype(jnp.float32)
    return jnp.stack([d, phi], -1), weight


def measurement(segments: EdgeSegments, config: LaneFilterConfig) -> jax.Array:
    """(nd, nphi) vote histogram (counts; votes outside the grid are dropped)."""
    nd, nphi = config.shape
    dp, w = votes(segments, config)
    i = jnp.floor((dp[:, 0] - config.d_range[0]) / config.d_step).astype(jnp.int32)
    j = jnp.floor((dp[:, 1] - config.phi_range[0]) / config.phi_step).astype(jnp.int32)
    inside = (i >= 0) & (i < nd) & (j >= 0) & (j < nphi)
    flat = jnp.where(inside, i * nphi + j, 0)
    hist = jax.ops.segment_sum(jnp.where(inside, w, 0.0), flat, num_segments=nd * nphi)
    return hist.reshape(nd, nphi)


def predict(state: LaneBelief, config: LaneFilterConfig) -> jax.Array:
    """(nd, nphi) the belief moved by the last command over one period, plus process noise."""
    d, phi = config.centres()
    nd, nphi = config.shape
    v, omega = state.command[0], state.command[1]
    dd = v * jnp.sin(phi)[None, :] * config.dt + 0 * d[:, None]
    new_d = d[:, None] + dd
    new_phi = phi[None, :] + omega * config.dt + 0 * d[:, None]
    i = jnp.clip(jnp.round((new_d - d[0]) / config.d_step), 0, nd - 1).astype(jnp.int32)
    j = jnp.clip(jnp.round((new_phi - phi[0]) / config.phi_step), 0, nphi - 1).astype(jnp.int32)
    moved = jax.ops.segment_sum(state.belief.ravel(), (i * nphi + j).ravel(), nd * nphi)
    moved = _blur(
        moved.reshape(nd, nphi),
        (config.process_d / config.d_step, config.process_phi / config.phi_step),
    )
    return moved / jnp.maximum(jnp.sum(moved), 1e-12)


def update(belief: jax.Array, hist: jax.Array, config: LaneFilterConfig) -> jax.Array:
    """(nd, nphi) posterior: belief x smoothed votes (unchanged when nothing voted)."""
    like = _blur(hist, (config.vote_blur, config.vote_blur))
    total = jnp.sum(like)
    like = like / jnp.maximum(total, 1e-12) + 1e-4 / like.size
    post = belief * like
    post = post / jnp.maximum(jnp.sum(post), 1e-12)
    return jnp.where(total > 0, post, belief)


def estimate(belief: jax.Array, config: LaneFilterConfig) -> jax.Array:
    """(2,) the belief's mode (d metres, phi radians)."""
    d, phi = config.centres()
    k = jnp.argmax(belief.ravel())
    nphi = config.shape[1]
    return jnp.stack([d[k // nphi], phi[k % nphi]])


def lane_following_step(
    state: LaneBelief, rgb: jax.Array, config: LaneFilterConfig = LaneFilterConfig()
) -> tuple[jax.Array, LaneBelief, jax.Array]:
    """One step of the classic pipeline: detect, predict, update, PD.

    Args:
      state: the filter state.
      rgb: (H, W, 3) uint8 camera image.
      config: filter and controller settings.

    Returns:
      ((2,) command (v, omega), new state, (2,) estimated (d, phi)).
    """
    segments = detect_edges(rgb, config.detector)
    belief = update(predict(state, config), measurement(segments, config), config)
    d_phi = estimate(belief, config)
    omega = jnp.clip(
        config.k_d * d_phi[0] + config.k_phi * d_phi[1], -config.omega_max, config.omega_max
    )
    cmd = jnp.stack([jnp.float32(config.speed), omega.astype(jnp.float32)])
    return cmd, LaneBelief(belief=belief, command=cmd), d_phi
