"""Duckie-Former's potential-field steering controller (thesis Eq. 3.2.2), over a class mask.

    omega_{t+1} = memory * omega_t - gamma * sum_i vec(U (.) m_t)^i ,   clipped to +-omega_max

``m_t`` is the navigation mask: per cell of a (patch or pixel) grid, the task's weight of the
class seen there (a hard mask, or the expectation of the weight under per-cell class
probabilities). Only a lower band of rows counts. ``U`` is +1 on the left half of the image and
-1 on the right half, so line or obstacle mass on the left makes omega negative (a right turn:
omega > 0 turns left, counter-clockwise). The sum is a mean over the band's cells, which makes
``gamma`` independent of the mask's resolution.

``memory = 1`` is the printed equation (an integrator of the steering signal); the authors' ROS
node instead sets omega from the current mask alone (``memory = 0``: the sum of +-0.01
matrices over the bottom 3/8, clipped at 300, normalised and scaled by omega_max = 6 rad/s,
which is ``gamma`` = 23 at 480p in our normalisation). Both are one config field apart.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

# The classes of the Duckie-Former segmentation (the simulator's labels); the real dataset's
# "hand" class has no simulated counterpart, and cones (which the dataset lacks) are "obstacle".
CLASS_NAMES = ("background", "yellow", "white", "duckiebot", "sign", "duckie", "obstacle")
BACKGROUND, YELLOW, WHITE, DUCKIEBOT, SIGN, DUCKIE, OBSTACLE = range(7)
NUM_CLASSES = len(CLASS_NAMES)

TASKS = ("lane_following", "obstacle_avoidance")


def task_weights(task: str) -> tuple[float, ...]:
    """Per-class mask weights of the authors' node (REFERENCE.md), cones weighted as duckies.

    lane following: white 1.5, yellow 3.0; obstacle avoidance: white 1.5, duckiebot 1.5,
    duckie 2.0, sign 1.0, obstacle 2.0, the yellow line ignored.
    """
    w = [0.0] * NUM_CLASSES
    if task == "lane_following":
        w[WHITE], w[YELLOW] = 1.5, 3.0
    elif task == "obstacle_avoidance":
        w[WHITE], w[DUCKIEBOT], w[DUCKIE], w[SIGN], w[OBSTACLE] = 1.5, 1.5, 2.0, 1.0, 2.0
    else:
        raise ValueError(f"unknown task {task!r} (one of {TASKS})")
    return tuple(w)


@dataclasses.dataclass(frozen=True)
class SteeringConfig:
    """Parameters of the potential-field controller (hashable; a static argument).

    Attributes:
      class_weights: (K,) weight of each class in the navigation mask.
      band: fraction of the mask's rows, from the bottom, that count.
      gamma: gain on the band-mean of U (.) m, rad/s.
      memory: weight of the previous omega (1: Eq. 3.2.2 as printed; 0: the authors' node).
      omega_max: |omega| clip, rad/s.
      speed: constant forward speed, m/s.
    """

    class_weights: tuple[float, ...] = task_weights("lane_following")
    band: float = 3 / 8
    gamma: float = 23.0
    memory: float = 0.0
    omega_max: float = 6.0
    speed: float = 0.25

    def __post_init__(self):
        if not 0.0 < self.band <= 1.0:
            raise ValueError(f"band must be in (0, 1], got {self.band}")
        if self.omega_max <= 0:
            raise ValueError(f"omega_max must be positive, got {self.omega_max}")

    @staticmethod
    def for_task(task: str, **overrides) -> SteeringConfig:
        return SteeringConfig(class_weights=task_weights(task), **overrides)


def navigation_mask(mask: jax.Array, class_weights: tuple[float, ...]) -> jax.Array:
    """(h, w) float weights m_t of a class mask.

    Args:
      mask: (h, w) int class ids, or (h, w, K) class probabilities.
      class_weights: (K,) weight per class.
    """
    w = jnp.asarray(class_weights, jnp.float32)
    if mask.ndim == 3:
        if mask.shape[-1] != w.shape[0]:
            raise ValueError(f"mask has {mask.shape[-1]} classes, weights {w.shape[0]}")
        return jnp.einsum("hwk,k->hw", mask.astype(jnp.float32), w)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (h, w) ids or (h, w, K) probabilities, got {mask.shape}")
    return w[jnp.clip(mask, 0, w.shape[0] - 1)] * (mask >= 0)


def steering_signal(mask: jax.Array, config: SteeringConfig) -> jax.Array:
    """() mean over the lower band of U (.) m_t (positive: more mass on the left)."""
    m = navigation_mask(mask, config.class_weights)
    h, w = m.shape
    rows = max(1, int(round(h * config.band)))
    band = m[h - rows :]
    sign = jnp.where(jnp.arange(w) < w / 2, 1.0, -1.0)  # U: +1 left half, -1 right half
    return jnp.mean(band * sign[None, :])


def steer(omega: jax.Array, mask: jax.Array, config: SteeringConfig) -> jax.Array:
    """Eq. 3.2.2: the next angular velocity, rad/s.

    Args:
      omega: () the current angular velocity, rad/s.
      mask: (h, w) class ids or (h, w, K) probabilities (one image; vmap for a batch).
      config: controller parameters.

    Returns:
      () omega_{t+1}, clipped to +-omega_max.
    """
    delta = config.gamma * steering_signal(mask, config)
    return jnp.clip(config.memory * omega - delta, -config.omega_max, config.omega_max)


def command(omega: jax.Array, mask: jax.Array, config: SteeringConfig) -> jax.Array:
    """(2,) the velocity command (v m/s, omega_{t+1} rad/s) at the configured constant speed."""
    omega_next = steer(omega, mask, config)
    return jnp.stack([jnp.float32(config.speed), omega_next.astype(jnp.float32)])


def patch_labels(label: jax.Array, patch: int = 8) -> jax.Array:
    """(H // patch, W // patch) patch labels by nearest-neighbour downsampling (thesis 3.2.1).

    Nearest neighbour at an integer factor picks the top-left pixel of each patch, as
    ``torch.nn.functional.interpolate(mode="nearest")`` does.
    """
    if label.ndim != 2:
        raise ValueError(f"label must be (H, W), got {label.shape}")
    h, w = label.shape
    return label[: h - h % patch : patch, : w - w % patch : patch]
