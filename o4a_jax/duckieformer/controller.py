"""Duckie-Former's potential-field steering controller (thesis Eq. 3.2.2), over a class mask.

    omega_{t+1} = memory * omega_t - gamma * sum_i vec(U (.) m_t)^i ,   clipped to +-omega_max

``m_t`` is the navigation mask: per cell of a (patch or pixel) grid, the task's weight of the
class seen there (a hard mask, or the expectation of the weight under per-cell class
probabilities). ``U`` is the steering matrix: zero above a lower band of rows, positive on the
left half of the image and negative on the right half, so line or obstacle mass on the left
makes omega negative (a right turn: omega > 0 turns left, counter-clockwise). The printed U is
+-1 over the band (``column_power = row_power = 0``); ``column_power > 0`` weighs cells near the
image's centre column more (a line drifting towards the robot's path pushes harder: the
potential of a repulsive field grows as the obstacle nears), ``row_power > 0`` weighs the
nearest rows more. The sum is normalised by sum |U|, which makes ``gamma`` independent of the
mask's resolution.

Obstacles (``SteeringConfig.obstacles``, the classes that are objects rather than lane markings)
may get their own sign matrix ``V`` in the same sum, ``sum U (.) m_lines + sum V (.) m_obstacles``:
``V`` changes sign at the lane divider (the yellow centre line, located in the mask itself)
instead of the image's centre column (``divider_split = 1``; 0 is the printed U), so an object
is pushed to the far side of the divider from it -- the free lane -- wherever the image centre
happens to point; and it may reach further up the image (``obstacle_band``), so objects are
felt earlier. With the centre split, the half an object falls in says little about where the
free road is: out of a curve, or off the middle of the road (where the white lines alone leave
the robot), an object in the other lane can fall in the robot's own half of the image, and one
in the robot's lane, in a curve, on the half towards the road's edge, so the field pushes the
robot into it or off the road (on loop_obstacles' inner lane: the two cones after its right
curve, every lap). ``obstacles = None`` is Eq. 3.2.2 as printed.

``memory = 1`` is the printed equation (an integrator of the steering signal); the authors' ROS
node instead sets omega from the current mask alone (``memory = 0``: the sum of +-0.01 matrices
over the bottom 3/8, clipped at 300, normalised and scaled by omega_max = 6 rad/s, which is
``gamma`` = 23 at 480p in our normalisation). ``SteeringConfig.authors`` gives those settings.

Class weights are given per class *name* (``TASK_WEIGHTS``), and ``class_weights`` lays them out
in the order of whatever class list a world or a segmentation model uses, so this module knows
no simulator.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
from flax import struct

TASKS = ("lane_following", "obstacle_avoidance")
# objects a robot must not touch, and the cue of the lane divider (Duckietown's yellow centre
# line), by class name
OBSTACLE_CLASSES = ("duckiebot", "sign", "duckie", "obstacle")
DIVIDER_CLASSES = ("yellow",)

# the authors' node (REFERENCE.md); "obstacle" (cones, barriers, which their dataset lacks) as
# their "duck"
TASK_WEIGHTS = {
    "lane_following": {"white": 1.5, "yellow": 3.0},
    "obstacle_avoidance": {
        "white": 1.5,
        "duckiebot": 1.5,
        "duckie": 2.0,
        "sign": 1.0,
        "obstacle": 2.0,
    },
}


def class_weights(
    task: str, class_names: Sequence[str], overrides: Mapping[str, float] | None = None
) -> tuple[float, ...]:
    """Per-class mask weights of ``task`` in the order of ``class_names`` (0 for classes the
    task ignores); ``overrides`` replaces weights by name."""
    if task not in TASK_WEIGHTS:
        raise ValueError(f"unknown task {task!r} (one of {TASKS})")
    weights = dict(TASK_WEIGHTS[task])
    for name, value in (overrides or {}).items():
        if name not in class_names:
            raise ValueError(f"weight for unknown class {name!r} (classes: {tuple(class_names)})")
        weights[name] = float(value)
    return tuple(float(weights.get(name, 0.0)) for name in class_names)


def class_indicator(selected: Sequence[str], class_names: Sequence[str]) -> tuple[float, ...]:
    """(K,) 1.0 for the classes of ``class_names`` named in ``selected``, else 0.0 (names that
    ``class_names`` lacks are skipped: a world need not have every class)."""
    return tuple(1.0 if name in selected else 0.0 for name in class_names)


@struct.dataclass
class SteeringConfig:
    """Parameters of the potential-field controller: a pytree (``band`` static), so a stack of
    configs vmaps (a parameter sweep is one program).

    Attributes:
      class_weights: (K,) weight of each class id in the navigation mask.
      band: fraction of the mask's rows, from the bottom, that count.
      gamma: gain on the normalised sum of U (.) m, rad/s.
      memory: weight of the previous omega (1: Eq. 3.2.2 as printed; 0: the authors' node).
      omega_max: |omega| clip, rad/s.
      speed: constant forward speed, m/s.
      column_power: U's column profile (1 - |x|)^column_power, x in [-1, 1] from the image's
        left to right edge (0: the printed +-1).
      row_power: U's row profile ((i + 1) / rows)^row_power over the band's rows i from the top
        of the band (0: flat); rows above the band (``obstacle_band`` > ``band``) take the band
        top's value.
      obstacles: (K,) 1 for the classes that are obstacles (their mass goes through V), 0 for
        lane markings (through U); None: every class through U (Eq. 3.2.2 as printed).
      obstacle_band: fraction of the rows, from the bottom, in which obstacles count (None:
        ``band``).
      divider_split: where V changes sign in each row, from the image's centre column (0, U's
        split) to the lane divider seen in that row (1).
      divider: (K,) weight of each class as a cue of the lane divider (None: no divider; V then
        splits at the centre).
      divider_min: the divider is used only when its cues cover at least this fraction of the
        mask's cells (else V splits at the centre).
    """

    class_weights: tuple[float, ...]
    band: float = struct.field(pytree_node=False, default=3 / 8)
    gamma: float = 23.0
    memory: float = 0.0
    omega_max: float = 6.0
    speed: float = 0.25
    column_power: float = 0.0
    row_power: float = 0.0
    obstacles: tuple[float, ...] | None = None
    obstacle_band: float | None = None
    divider_split: float = 0.0
    divider: tuple[float, ...] | None = None
    divider_min: float = 0.002

    def __post_init__(self):
        if not 0.0 < self.band <= 1.0:
            raise ValueError(f"band must be in (0, 1], got {self.band}")
        for name in ("obstacle_band", "divider_split"):
            value = getattr(self, name)
            if isinstance(value, (int, float)) and not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        for name in ("omega_max", "column_power", "row_power"):
            value = getattr(self, name)
            if isinstance(value, (int, float)) and (
                value < 0 or (name == "omega_max" and value == 0)
            ):
                raise ValueError(f"{name} must be {'positive' if name == 'omega_max' else '>= 0'}")

    @staticmethod
    def authors(task: str, class_names: Sequence[str], **overrides) -> SteeringConfig:
        """The authors' node: their class weights, bottom 3/8, memory 0, omega_max 6, v 0.25."""
        return SteeringConfig(class_weights=class_weights(task, class_names), **overrides)


def navigation_mask(mask: jax.Array, weights: Sequence[float]) -> jax.Array:
    """(h, w) float weights m_t of a class mask.

    Args:
      mask: (h, w) int class ids (negative: ignored), or (h, w, K) class probabilities.
      weights: (K,) weight per class.
    """
    w = jnp.asarray(weights, jnp.float32)
    if w.ndim != 1:
        raise ValueError(f"weights must be (K,), got {w.shape}")
    if mask.ndim == 3:
        if mask.shape[-1] != w.shape[0]:
            raise ValueError(f"mask has {mask.shape[-1]} classes, weights {w.shape[0]}")
        return jnp.einsum("hwk,k->hw", mask.astype(jnp.float32), w)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (h, w) ids or (h, w, K) probabilities, got {mask.shape}")
    return w[jnp.clip(mask, 0, w.shape[0] - 1)] * (mask >= 0)


def steering_matrix(height: int, width: int, config: SteeringConfig) -> jax.Array:
    """(h, w) U: zero above the band, sign(left) x column profile x row profile inside it."""
    rows = max(1, int(round(height * config.band)))
    x = (jnp.arange(width) + 0.5) / width * 2 - 1  # -1 left edge .. +1 right edge
    column = jnp.where(x < 0, 1.0, -1.0) * (1 - jnp.abs(x)) ** config.column_power
    depth = ((jnp.arange(rows) + 1.0) / rows) ** config.row_power  # top of band .. bottom
    band = depth[:, None] * column[None, :]
    return jnp.concatenate([jnp.zeros((height - rows, width)), band], 0)


def lane_divider(mask: jax.Array, config: SteeringConfig) -> jax.Array:
    """(h,) image x of the lane divider in each row (-1 left edge .. +1 right edge): the
    weighted least-squares line x = a + b * row through the divider cues (``config.divider``);
    0 (the centre column) where the cues cover less than ``divider_min`` of the cells.

    Args:
      mask: (h, w) class ids or (h, w, K) probabilities.
      config: controller parameters (``divider`` must be set).
    """
    cue = navigation_mask(mask, config.divider)
    h, w = cue.shape
    row = (jnp.arange(h, dtype=jnp.float32) + 0.5) / h  # 0 top .. 1 bottom
    x = (jnp.arange(w, dtype=jnp.float32) + 0.5) / w * 2 - 1
    mass = jnp.sum(cue)
    safe = jnp.maximum(mass, 1e-6)
    row_mean = jnp.sum(cue * row[:, None]) / safe
    x_mean = jnp.sum(cue * x[None, :]) / safe
    dr = row[:, None] - row_mean
    # a small ridge on the slope: cues on one or two rows give a vertical line, not a guess
    slope = jnp.sum(cue * dr * (x[None, :] - x_mean)) / (jnp.sum(cue * dr**2) + 1e-3 * safe)
    line = jnp.clip(x_mean + slope * (row - row_mean), -1.0, 1.0)
    return jnp.where(mass >= config.divider_min * h * w, line, 0.0)


def obstacle_matrix(mask: jax.Array, config: SteeringConfig) -> jax.Array:
    """(h, w) V: U's profiles over the bottom ``obstacle_band`` of the rows, its sign changing
    in each row at ``divider_split`` of the way from the centre column to the lane divider."""
    h, w = mask.shape[:2]
    rows = max(1, int(round(h * config.band)))
    reach = config.band if config.obstacle_band is None else config.obstacle_band
    x = (jnp.arange(w) + 0.5) / w * 2 - 1
    i = jnp.arange(h)
    depth = ((jnp.maximum(i - (h - rows), 0) + 1.0) / rows) ** config.row_power
    depth = jnp.where(h - i <= jnp.round(reach * h), depth, 0.0)
    split = jnp.zeros(h)
    if config.divider is not None:
        split = config.divider_split * lane_divider(mask, config)
    sign = jnp.where(x[None, :] < split[:, None], 1.0, -1.0)
    return depth[:, None] * sign * (1 - jnp.abs(x[None, :])) ** config.column_power


def steering_signal(mask: jax.Array, config: SteeringConfig) -> jax.Array:
    """() (sum U (.) m_lines + sum V (.) m_obstacles) over sum |U| (positive: more mass on the
    left, or obstacles left of the divider: a right turn).

    Without ``config.obstacles`` every class is a line: sum U (.) m over sum |U|.
    """
    weights = jnp.asarray(config.class_weights, jnp.float32)
    h, w = mask.shape[:2]
    u = steering_matrix(h, w, config)
    if config.obstacles is None:
        return jnp.sum(u * navigation_mask(mask, weights)) / jnp.sum(jnp.abs(u))
    obstacle = jnp.asarray(config.obstacles, jnp.float32)
    lines = navigation_mask(mask, weights * (1 - obstacle))
    objects = navigation_mask(mask, weights * obstacle)
    v = obstacle_matrix(mask, config)
    return (jnp.sum(u * lines) + jnp.sum(v * objects)) / jnp.sum(jnp.abs(u))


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
