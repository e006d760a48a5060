"""Closed-loop lane following and obstacle avoidance, vectorised over robots and start poses.

Each robot starts on a lane centre (evenly spread along the loop, with a small seeded jitter)
and drives laps: the outer lane (the loop's counter-clockwise direction) for ``outer_loops``,
the inner lane for ``inner_loops`` (thesis 3.3.2.1: 2 outer + 3 inner per model). Every
control period: render the camera (RGB + labels), ask the controller for (v, omega), step the
MJX robot, then score against the ground-truth lanes:

- minor infraction: a wheel reaches a white line or (lane following only) the yellow line;
  counted once per excursion (on its rising edge);
- major infraction: the robot's centre leaves the road, it touches an object, or it drives
  the wrong way (|phi| > 90 degrees); the robot is then put back on its lane centre (after an
  object, ``collision_skip`` tiles further on), as a human intervention would.

The whole episode is one ``lax.scan``, vmapped over robots, jitted at the top.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from o4a_jax.duckieformer.controller import TASKS, SteeringConfig, command, patch_labels
from o4a_jax.duckieformer.lane_filter import (
    LaneBelief,
    LaneFilterConfig,
    init_belief,
    lane_following_step,
)
from sims.duckietown.env import CameraFrame, DuckietownEnv
from sims.duckietown.lanes import collides, lane_length, lane_pose, lane_status


class DriveController(NamedTuple):
    """A closed-loop controller: ``init() -> state``; ``act(state, frame) -> ((2,) (v, omega),
    state)``. Pure functions of one robot (vmapped by the evaluator)."""

    init: Callable[[], Any]
    act: Callable[[Any, CameraFrame], tuple[jax.Array, Any]]


@dataclasses.dataclass(frozen=True)
class DriveConfig:
    """Settings of a closed-loop evaluation.

    Attributes:
      task: "lane_following" (the yellow line is a minor infraction) or "obstacle_avoidance".
      outer_loops, inner_loops: laps to drive in the outer / inner lane.
      robots: start poses per lane (robots in the batch = 2 x robots; 0 laps skips a lane).
      speed: the forward speed the controllers drive at, m/s (sets the episode length).
      step_margin: episode steps = laps x lane length / (speed x dt) x this.
      collision_skip: after touching an object, the robot is put back this many tiles on.
      start_jitter: (lateral metres, heading radians) uniform start noise.
      seed: seed of the start poses.
    """

    task: str = "lane_following"
    outer_loops: int = 2
    inner_loops: int = 3
    robots: int = 2
    speed: float = 0.25
    step_margin: float = 1.5
    collision_skip: float = 0.5
    start_jitter: tuple[float, float] = (0.02, 0.1)
    seed: int = 0

    def __post_init__(self):
        if self.task not in TASKS:
            raise ValueError(f"unknown task {self.task!r} (one of {TASKS})")
        if self.robots < 1 or min(self.outer_loops, self.inner_loops) < 0:
            raise ValueError("robots must be >= 1 and loops >= 0")


class DriveCounters(NamedTuple):
    """Per-robot tallies of one episode.

    Attributes:
      minor: () int32 minor infractions.
      major: () int32 major infractions (resets).
      collisions: () int32 majors that were object contacts.
      travelled: () float32 laps driven (in tiles of the loop) while counting.
      touching: () bool a wheel was on a line at the last step.
      progress: () float32 loop position at the last step, tiles.
      abs_d: () float32 sum of |d| over counted steps, metres.
      steps: () int32 counted steps.
    """

    minor: jax.Array
    major: jax.Array
    collisions: jax.Array
    travelled: jax.Array
    touching: jax.Array
    progress: jax.Array
    abs_d: jax.Array
    steps: jax.Array


def start_poses(env: DuckietownEnv, config: DriveConfig) -> tuple[np.ndarray, np.ndarray]:
    """(progress (B,), direction (B,), target laps (B,), lateral (B,), heading (B,)) as arrays."""
    n = env.lanes.num_tiles
    rng = np.random.default_rng(config.seed)
    rows = []
    for direction, laps in ((1.0, config.outer_loops), (-1.0, config.inner_loops)):
        if laps == 0:
            continue
        for k in range(config.robots):
            progress = (k + 0.5) * n / config.robots + rng.uniform(-0.2, 0.2)
            lat = rng.uniform(-1, 1) * config.start_jitter[0]
            yaw = rng.uniform(-1, 1) * config.start_jitter[1]
            rows.append((progress, direction, laps, lat, yaw))
    return np.asarray(rows, np.float32).T


def num_steps(env: DuckietownEnv, config: DriveConfig) -> int:
    """Control periods per episode: enough for the longest lane's laps with a margin."""
    lengths = []
    if config.outer_loops:
        lengths.append(config.outer_loops * lane_length(env.lanes, 1.0))
    if config.inner_loops:
        lengths.append(config.inner_loops * lane_length(env.lanes, -1.0))
    dt = env.duck_config.dt
    return int(math.ceil(max(lengths) / (config.speed * dt) * config.step_margin))


def make_drive(env: DuckietownEnv, controller: DriveController, config: DriveConfig, steps=None):
    """A pure ``drive(key) -> (DriveCounters (B,), laps target (B,), direction (B,))``."""
    geo = env.lanes
    n = geo.num_tiles
    bot = env.duck_config.bot
    body = bot.body[:2]
    footprints = env.town.footprints
    lane_following = config.task == "lane_following"
    steps = steps or num_steps(env, config)
    progress0, direction, target, lateral, yaw0 = (jnp.asarray(a) for a in start_poses(env, config))
    world, params = env.world, env.params

    def put_on_lane(key, progress, direction, lateral=0.0, dyaw=0.0):
        del key  # the physics is deterministic
        pose = lane_pose(geo, progress, direction, lateral)
        pose = pose.at[2].add(dyaw)
        return world.reset_at(pose, params)

    def run_one(key, progress, direction, target, lateral, dyaw):
        k_start, k_run = jax.random.split(key)
        state = put_on_lane(k_start, progress, direction, lateral, dyaw)
        zero_i, zero_f = jnp.int32(0), jnp.float32(0.0)
        counters = DriveCounters(
            zero_i, zero_i, zero_i, zero_f, jnp.bool_(False), jnp.mod(progress, n), zero_f, zero_i
        )

        def body_fn(carry, key):
            state, cstate, c = carry
            frame = world.camera(state, params)
            action, cstate = controller.act(cstate, frame)
            state = world.step_velocity(state, action, params)
            pose = world.pose(state, params)
            st = lane_status(geo, pose, direction, bot.wheel_base)
            dp = jnp.mod(st.progress - c.progress + n / 2, n) - n / 2
            travelled = c.travelled + direction * dp
            active = c.travelled < target * n
            hit = collides(footprints, pose, body)
            major = active & (~st.on_road | hit | (jnp.abs(st.phi) > math.pi / 2))
            touching = st.over_white | (lane_following & st.over_yellow)
            minor = active & touching & ~c.touching & ~major
            # a major infraction: back onto the lane centre (past the object after a contact)
            back_to = st.progress + direction * jnp.where(hit, config.collision_skip, 0.0)
            reset = put_on_lane(key, back_to, direction)
            state = jax.tree.map(lambda a, b: jnp.where(major, a, b), reset, state)
            cstate = jax.tree.map(lambda a, b: jnp.where(major, a, b), controller.init(), cstate)
            c = DriveCounters(
                minor=c.minor + minor,
                major=c.major + major,
                collisions=c.collisions + (major & hit),
                travelled=jnp.where(active, travelled, c.travelled),
                touching=touching & ~major,
                progress=jnp.where(major, jnp.mod(back_to, n), st.progress),
                abs_d=c.abs_d + jnp.where(active, jnp.abs(st.d), 0.0),
                steps=c.steps + active,
            )
            return (state, cstate, c), None

        keys = jax.random.split(k_run, steps)
        (_, _, counters), _ = jax.lax.scan(body_fn, (state, controller.init(), counters), keys)
        return counters

    def drive(key: jax.Array):
        keys = jax.random.split(key, progress0.shape[0])
        counters = jax.vmap(run_one)(keys, progress0, direction, target, lateral, yaw0)
        return counters, target, direction

    return drive


def summarize(counters: DriveCounters, target, direction, num_tiles: int) -> list[dict]:
    """Rows of the infraction table: one per lane (outer / inner), totals over its robots."""
    counters = jax.tree.map(np.asarray, counters)
    target, direction = np.asarray(target), np.asarray(direction)
    rows = []
    for lane, d in (("outer", 1.0), ("inner", -1.0)):
        sel = direction == d
        if not sel.any():
            continue
        laps = np.minimum(counters.travelled[sel] / num_tiles, target[sel])
        rows.append(
            {
                "lane": lane,
                "robots": int(sel.sum()),
                "loops_per_robot": int(target[sel][0]),
                "loops": round(float(laps.sum()), 2),
                "completed": int((laps >= target[sel] - 1e-3).sum()),
                "minor": int(counters.minor[sel].sum()),
                "major": int(counters.major[sel].sum()),
                "collisions": int(counters.collisions[sel].sum()),
                "mean_abs_d_m": round(
                    float(counters.abs_d[sel].sum() / max(counters.steps[sel].sum(), 1)), 4
                ),
            }
        )
    return rows


def oracle_controller(steering: SteeringConfig, patch: int = 8) -> DriveController:
    """The potential-field controller (Eq. 3.2.2) on the ground-truth patch mask."""

    def act(omega, frame: CameraFrame):
        mask = patch_labels(frame.label, patch) if patch > 1 else frame.label
        action = command(omega, mask, steering)
        return action, action[1]

    return DriveController(init=lambda: jnp.float32(0.0), act=act)


def hsv_controller(config: LaneFilterConfig | None = None) -> DriveController:
    """The classic Duckietown baseline: HSV line detection, histogram lane filter, PD."""
    config = config or LaneFilterConfig()

    def act(belief: LaneBelief, frame: CameraFrame):
        action, belief, _ = lane_following_step(belief, frame.rgb, config)
        return action, belief

    return DriveController(init=lambda: init_belief(config), act=act)


def potential_field_controller(
    segment: Callable[[jax.Array], jax.Array], steering: SteeringConfig
) -> DriveController:
    """The potential-field controller on a segmentation model's output.

    Args:
      segment: rgb (H, W, 3) uint8 -> (h, w) class ids or (h, w, K) probabilities.
      steering: controller parameters.
    """

    def act(omega, frame: CameraFrame):
        action = command(omega, segment(frame.rgb), steering)
        return action, action[1]

    return DriveController(init=lambda: jnp.float32(0.0), act=act)
