"""Duckie-Former's only contact with the Duckietown world: rendered frames and closed-loop laps.

Everything chapter 3 needs from ``sims.duckietown`` goes through the two functions here, so a
new renderer (textures, lighting, distractors, more maps) changes this file alone:

- :func:`render_road_frames`: RGB frames with their exact per-pixel class labels, from random
  poses on the road (random loop position, lane, lateral offset and heading) of several maps;
- :func:`drive`: closed-loop lane following or obstacle avoidance with any frame -> patch
  classes function (a learned segmenter, the oracle mask) or the HSV baseline, returning the
  infraction rows of Tables 3.2 / 3.3.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class PoseSampling:
    """Random camera poses on the road.

    Attributes:
      max_lateral: lateral offset from the lane centre, uniform within +-this, metres.
      max_yaw_deg: heading error, uniform within +-this, degrees.
      batch: frames rendered per jitted call.
    """

    max_lateral: float = 0.12
    max_yaw_deg: float = 25.0
    batch: int = 32


def _env(map_name: str, hw: tuple[int, int]):
    from sims.duckietown import DuckietownConfig, DuckietownEnv

    return DuckietownEnv(map_name, DuckietownConfig(height=hw[0], width=hw[1]))


def _mjx_allows_rank_promotion(fn):
    """MJX and the scene code rely on implicit rank promotion: allow it while ``fn`` runs
    (traces inside included), whatever the caller's setting."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.numpy_rank_promotion("allow"):
            return fn(*args, **kwargs)

    return wrapped


@functools.lru_cache(maxsize=16)
def _frame_renderer(map_name: str, hw: tuple[int, int], sampling: PoseSampling):
    """A jitted ``key -> (rgb (b, H, W, 3), label (b, H, W), pose (b, 3))`` for one map
    (built once per map, size and pose distribution, so every split reuses its compile)."""
    from sims.duckietown import lane_pose

    env = _env(map_name, hw)
    lanes = env.lanes
    state = env.reset_to(jax.random.key(0), env.default_params(), jnp.zeros(3), jnp.zeros(3))

    @jax.jit
    def frames(k):
        k_p, k_d, k_l, k_y = jax.random.split(k, 4)
        b = sampling.batch
        progress = jax.random.uniform(k_p, (b,), maxval=lanes.num_tiles)
        direction = jnp.where(jax.random.bernoulli(k_d, 0.5, (b,)), 1.0, -1.0)
        lateral = sampling.max_lateral * jax.random.uniform(k_l, (b,), minval=-1, maxval=1)
        dyaw = jnp.radians(sampling.max_yaw_deg) * jax.random.uniform(
            k_y, (b,), minval=-1, maxval=1
        )

        def one(p, d, lat, dy):
            q = lane_pose(lanes, p, d, lat)
            q = q.at[2].add(dy)
            frame = env.camera_at(state, q)
            return frame.rgb, frame.label, q

        return jax.vmap(one)(progress, direction, lateral, dyaw)

    return frames


@_mjx_allows_rank_promotion
def render_road_frames(
    maps: tuple[str, ...],
    num_frames: int,
    hw: tuple[int, int],
    key: jax.Array,
    sampling: PoseSampling = PoseSampling(),
) -> dict[str, np.ndarray]:
    """Frames from random poses on the road, spread evenly over ``maps``.

    Args:
      maps: map names or YAML paths (each must hold one road loop).
      num_frames: frames in all (map i gets every len(maps)-th frame).
      hw: (height, width) of the camera, pixels.
      key: a typed key.
      sampling: the pose distribution.

    Returns:
      {"rgb": (N, H, W, 3) uint8, "label": (N, H, W) int32 classes (see
      ``o4a_jax.duckieformer.controller.CLASS_NAMES``), "pose": (N, 3) float32 (x, y, yaw),
      "map": (N,) int32 index into ``maps``}, in a shuffled order of maps.
    """
    if not maps:
        raise ValueError("no map to render")
    rgb = np.zeros((num_frames, *hw, 3), np.uint8)
    label = np.zeros((num_frames, *hw), np.int32)
    pose = np.zeros((num_frames, 3), np.float32)
    which = np.arange(num_frames) % len(maps)
    for m, name in enumerate(maps):
        rows = np.flatnonzero(which == m)
        if len(rows) == 0:
            continue
        render = _frame_renderer(name, tuple(hw), sampling)
        k_map = jax.random.fold_in(key, m)
        for start in range(0, len(rows), sampling.batch):
            sel = rows[start : start + sampling.batch]
            r, lab, q = render(jax.random.fold_in(k_map, start))
            rgb[sel], label[sel], pose[sel] = (np.asarray(x)[: len(sel)] for x in (r, lab, q))
    order = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel()).permutation(
        num_frames
    )
    return {
        "rgb": rgb[order],
        "label": label[order],
        "pose": pose[order],
        "map": which[order].astype(np.int32),
    }


@dataclasses.dataclass(frozen=True)
class DriveSpec:
    """One closed-loop evaluation.

    Attributes:
      map: the map.
      task: "lane_following" or "obstacle_avoidance".
      outer_loops, inner_loops: laps per robot in each lane (thesis: 2 outer + 3 inner).
      robots: robots per lane.
      gamma: the potential-field gain of Eq. 3.2.2.
      speed: forward speed, m/s.
      max_steps: cap on control periods (None: enough for the laps).
      seed: start poses and physics.
    """

    map: str = "small_loop"
    task: str = "lane_following"
    outer_loops: int = 2
    inner_loops: int = 3
    robots: int = 1
    gamma: float = 23.0
    speed: float = 0.25
    max_steps: int | None = None
    seed: int = 0


@_mjx_allows_rank_promotion
def drive(
    spec: DriveSpec,
    hw: tuple[int, int],
    segment: Callable[[jax.Array], jax.Array] | str,
) -> dict:
    """Drives laps with a controller and counts infractions.

    Args:
      spec: map, task, laps.
      hw: camera (height, width).
      segment: rgb (H, W, 3) uint8 -> (h, w) patch classes (the potential-field controller
        steers on it), or "oracle" (the exact patch labels) or "hsv" (the classic baseline).

    Returns:
      {"task", "map", "loops", "minor", "major", "lanes": per-lane rows, "steps"}.
    """
    from o4a_jax.duckieformer.controller import SteeringConfig
    from o4a_jax.duckieformer.lane_filter import LaneFilterConfig
    from sims.duckietown.evaluate import (
        DriveConfig,
        hsv_controller,
        make_drive,
        num_steps,
        oracle_controller,
        potential_field_controller,
        summarize,
    )

    env = _env(spec.map, hw)
    config = DriveConfig(
        task=spec.task,
        outer_loops=spec.outer_loops,
        inner_loops=spec.inner_loops,
        robots=spec.robots,
        speed=spec.speed,
        seed=spec.seed,
    )
    steering = SteeringConfig.for_task(spec.task, gamma=spec.gamma, speed=spec.speed)
    if segment == "oracle":
        controller = oracle_controller(steering)
    elif segment == "hsv":
        if spec.task != "lane_following":
            raise ValueError("the HSV baseline drives lane following only")
        controller = hsv_controller(LaneFilterConfig(dt=env.duck_config.dt, speed=spec.speed))
    elif callable(segment):
        controller = potential_field_controller(segment, steering)
    else:
        raise ValueError(f"segment must be a function, 'oracle' or 'hsv', got {segment!r}")
    steps = num_steps(env, config)
    if spec.max_steps is not None:
        steps = min(steps, spec.max_steps)
    counters, target, direction = jax.jit(make_drive(env, controller, config, steps))(
        jax.random.key(spec.seed)
    )
    lanes = summarize(counters, target, direction, env.lanes.num_tiles)
    return {
        "task": spec.task,
        "map": env.town.tmap.name,
        "loops": round(sum(r["loops"] for r in lanes), 2),
        "minor": sum(r["minor"] for r in lanes),
        "major": sum(r["major"] for r in lanes),
        "lanes": lanes,
        "steps": steps,
    }
