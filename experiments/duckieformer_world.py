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
import math
from collections.abc import Callable

import jax
import numpy as np


@dataclasses.dataclass(frozen=True)
class PoseSampling:
    """Random camera poses on the road.

    Attributes:
      max_lateral: lateral offset from the lane centre, uniform within +-this, metres.
      max_yaw_deg: heading error, uniform within +-this, degrees.
      batch: frames rendered per jitted call.
      realistic: the realistic looks (a look drawn per frame: textures, lighting, shadows,
        white / yellow distractors, the Duckiebot's wide-angle lens, motion blur, sensor
        noise; ``sims.duckietown.frames``); False: flat colours through a pinhole camera.
    """

    max_lateral: float = 0.12
    max_yaw_deg: float = 25.0
    batch: int = 32
    realistic: bool = False


@functools.lru_cache(maxsize=16)
def _frame_renderer(map_name: str, hw: tuple[int, int], sampling: PoseSampling):
    """A jitted ``(key, num) -> (rgb (num, H, W, 3), label (num, H, W), pose (num, 3), map)``
    for one map (built once per map, size and pose distribution, so every split reuses its
    compile): ``sims.duckietown.frames`` at random poses of the map's lanes, in the looks
    ``sampling.realistic`` names."""
    from sims.duckietown.frames import PoseNoise, frame_sampler

    noise = PoseNoise(
        max_lateral=sampling.max_lateral, max_heading=math.radians(sampling.max_yaw_deg)
    )
    return frame_sampler(
        [map_name], hw, realistic=sampling.realistic, noise=noise, batch=sampling.batch, poses=True
    )


def render_road_frames(
    maps: tuple[str, ...],
    num_frames: int,
    hw: tuple[int, int],
    key: jax.Array,
    sampling: PoseSampling = PoseSampling(),
) -> dict[str, np.ndarray]:
    """Frames from random poses on the road, spread evenly over ``maps``.

    Args:
      maps: map names or YAML paths (any map with a road, intersections included).
      num_frames: frames in all (map i gets every len(maps)-th frame).
      hw: (height, width) of the camera, pixels.
      key: a typed key.
      sampling: the pose distribution.

    Returns:
      {"rgb": (N, H, W, 3) uint8, "label": (N, H, W) int32 classes (see
      ``sims.duckietown.labels.CLASS_NAMES``), "pose": (N, 3) float32 (x, y, yaw),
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
            r, lab, q, _ = render(jax.random.fold_in(k_map, start), sampling.batch)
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
      map: the map (a name or YAML path; maps with intersections drive a random closed route).
      task: "lane_following" or "obstacle_avoidance".
      outer_loops, inner_loops: laps per robot in each lane (thesis: 2 outer + 3 inner).
      robots: robots per lane.
      gamma: the potential-field gain of Eq. 3.2.2 (None: the steering preset's).
      speed: forward speed, m/s.
      max_steps: cap on control periods (None: enough for the laps).
      seed: start poses and routes.
      realistic: the camera sees the realistic looks through the Duckiebot lens (as
        ``PoseSampling.realistic`` renders them for training); False: flat, pinhole.
    """

    map: str = "small_loop"
    task: str = "lane_following"
    outer_loops: int = 2
    inner_loops: int = 3
    robots: int = 1
    gamma: float | None = None
    speed: float = 0.25
    max_steps: int | None = None
    seed: int = 0
    realistic: bool = False


def drive(
    spec: DriveSpec,
    hw: tuple[int, int],
    segment: Callable[[jax.Array], jax.Array] | str,
) -> dict:
    """Drives laps with a controller and counts infractions (``sims.duckietown.evaluate``).

    Args:
      spec: map, task, laps.
      hw: camera (height, width).
      segment: rgb (H, W, 3) uint8 -> (h, w) patch classes (the potential-field controller
        steers on it), or "oracle" (the exact patch labels) or "hsv" (the classic baseline).

    Returns:
      {"task", "map", "loops", "minor", "major", "lanes": per-lane rows, "steps"}.
    """
    from experiments.duckietown import driving_group, load_maps, run_table, steering
    from o4a_jax.duckieformer.agents import segmentation_agent
    from sims.duckietown.camera import CameraConfig
    from sims.duckietown.evaluate import DriveConfig, DriveGroup, num_steps

    tmaps, routes = load_maps([spec.map], seed=spec.seed)
    lens = "duckiebot" if spec.realistic else "pinhole"
    config = DriveConfig(
        loops=(spec.outer_loops, spec.inner_loops),
        robots=spec.robots,
        speed=spec.speed,
        seed=spec.seed,
    )
    if segment in ("oracle", "hsv"):
        if segment == "hsv" and spec.task != "lane_following":
            raise ValueError("the HSV baseline drives lane following only")
        group = driving_group(
            segment,
            spec.task,
            hw,
            realistic=spec.realistic,
            lens=lens,
            dt=config.dt,
            speed=spec.speed,
            gamma=spec.gamma,
        )
    elif callable(segment):
        params = (None, steering(spec.task, speed=spec.speed, gamma=spec.gamma))
        agent = segmentation_agent(lambda _, rgb: segment(rgb))
        camera = CameraConfig(*hw, lens=lens, realistic=spec.realistic, cull=16)
        group = DriveGroup("segmenter", agent, camera, spec.task, params=params)
    else:
        raise ValueError(f"segment must be a function, 'oracle' or 'hsv', got {segment!r}")
    steps = num_steps(tmaps, routes, config)
    if spec.max_steps is not None:
        steps = min(steps, spec.max_steps)
    ((_, _, lanes),), _, _, steps, _ = run_table(tmaps, routes, [group], config, steps)
    return {
        "task": spec.task,
        "map": tmaps[0].name,
        "loops": round(sum(r["loops"] for r in lanes), 2),
        "minor": sum(r["minor"] for r in lanes),
        "major": sum(r["major"] for r in lanes),
        "lanes": lanes,
        "steps": steps,
    }
