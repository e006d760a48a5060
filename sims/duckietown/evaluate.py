"""Closed-loop lane following and obstacle avoidance: every row of a table in one rollout.

A *table* is maps x lanes x driving groups. A group is one agent with its camera (resolution,
stride, lens, flat or realistic images); its robots (every map, every lane, ``robots`` start
poses per lane, each with its own look) are vmapped, and all groups advance together in one
``lax.scan`` over control periods, jitted once. Maps are padded and stacked (``town``,
``routes``), so a table over many maps is still one program.

Each control period: render the robot's camera, ask the agent for (v, omega), move the robot
(the Duckiebot's differential-drive kinematics, integrated exactly over the period, as
gym-duckietown does), then score against the ground-truth lane of the robot's route:

- minor infraction: a wheel reaches a white line or (lane following only) the yellow line;
  counted once per excursion (on its rising edge);
- major infraction: the robot's centre leaves the road, it leaves its route (a wrong turn at an
  intersection), it touches an object, or it drives the wrong way (|phi| > 90 degrees); the
  robot's pose is then put back on the lane centre (``collision_skip`` tiles on after an object),
  at the first pose there or a little further on that touches no object (``clear_tries``), as a
  human would, and the agent restarts from its initial state. (Put back onto an object, a robot
  counts a major a step for one incident: on the obstacle courses of ``o4a duckietown tune``,
  whose objects stand near the lane centres, 19 of the authors' controller's 61 majors were such
  repeats.)

Robots drive ``loops`` laps of their lane (thesis 3.3.2.1: 2 outer + 3 inner per model) and stop
counting when done; the episode lasts long enough for the slowest lane.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from o4a_jax.duckieformer.agents import DriveAgent, Observation
from sims.duckietown import appearance
from sims.duckietown.appearance import LOOK, LookConfig
from sims.duckietown.camera import CameraConfig, RouteWindow, render_frame
from sims.duckietown.maps import TileMap
from sims.duckietown.road import ROAD, RoadSpec
from sims.duckietown.routes import (
    LaneWidths,
    Move,
    lane_status,
    move_length,
    route_pose,
    route_window,
    stack_routes,
)
from sims.duckietown.town import stack_towns

TASKS = ("lane_following", "obstacle_avoidance")


@dataclasses.dataclass(frozen=True)
class DriveConfig:
    """Settings of a closed-loop evaluation.

    Attributes:
      loops: laps to drive in each map's first and second lane (outer / inner, or route /
        reverse); 0 skips a lane.
      robots: start poses per lane.
      speed: the agents' forward speed, m/s (sets the episode length).
      dt: control period, seconds.
      step_margin: episode steps = laps x lane length / (speed x dt) x this.
      collision_skip: after touching an object, the robot is put back this many steps on.
      clear_tries, clear_stride: the robot is put back (and starts) at the first of
        ``clear_tries`` poses, ``clear_stride`` route steps apart, that touches no object (the
        last if none is free).
      start_jitter: (lateral metres, heading radians) uniform start noise.
      max_speed, max_turn_rate: the Duckiebot's command limits, m/s and rad/s.
      seed: seed of the start poses and the looks.
    """

    loops: tuple[int, int] = (2, 3)
    robots: int = 2
    speed: float = 0.25
    dt: float = 0.05
    step_margin: float = 1.5
    collision_skip: float = 0.5
    clear_tries: int = 9
    clear_stride: float = 0.25
    start_jitter: tuple[float, float] = (0.02, 0.1)
    max_speed: float = 1.0
    max_turn_rate: float = 8.0
    seed: int = 0

    def __post_init__(self):
        if self.robots < 1 or min(self.loops) < 0 or max(self.loops) < 1:
            raise ValueError("robots must be >= 1, loops >= 0 and some lane must have laps")
        if self.clear_tries < 1 or self.clear_stride < 0:
            raise ValueError("clear_tries must be >= 1 and clear_stride >= 0")


@dataclasses.dataclass(frozen=True)
class DriveGroup:
    """Robots driven by one agent through one camera on some of the table's maps.

    Attributes:
      name: the agent's name in the table (e.g. "oracle", "hsv").
      agent: the agent.
      camera: its camera (``camera.realistic`` selects realistic images).
      task: "lane_following" (the yellow line is a minor infraction) or "obstacle_avoidance".
      maps: indices of the table's maps it drives (None: all).
      guide: the agent's mask shows the route's lane lines through intersections (the oracle's
        privileged view); otherwise the plain label.
      params: the agent's params (a pytree), or with ``variants`` > 1 a stack of them along a
        leading axis: every variant drives every lane (a parameter sweep in one rollout).
      variants: the number of stacked params (1: ``params`` is one agent's).
    """

    name: str
    agent: DriveAgent
    camera: CameraConfig
    task: str = "lane_following"
    maps: tuple[int, ...] | None = None
    guide: bool = False
    params: Any = None
    variants: int = 1

    def __post_init__(self):
        if self.task not in TASKS:
            raise ValueError(f"unknown task {self.task!r} (one of {TASKS})")

    @property
    def images(self) -> str:
        return "realistic" if self.camera.realistic else "flat"


class Counters(NamedTuple):
    """Per-robot tallies of one episode.

    Attributes:
      minor, major, collisions, off_route: () int32 infractions (collisions and wrong turns
        are majors too).
      travelled: () float32 route steps driven while counting.
      abs_d: () float32 sum of |d| over counted steps, metres.
      steps: () int32 counted steps.
    """

    minor: jax.Array
    major: jax.Array
    collisions: jax.Array
    off_route: jax.Array
    travelled: jax.Array
    abs_d: jax.Array
    steps: jax.Array


@struct.dataclass
class RobotState:
    """One robot's state in the rollout (the world's part is its pose).

    Attributes:
      pose, prev_pose: (3,) now and one control period ago.
      step: () int32 route step (unwrapped).
      progress: () float32 route position (unwrapped).
      touching: () bool a wheel was on a line at the last step.
      agent: the agent's state.
      key: the robot's key.
      counters: its tallies.
    """

    pose: jax.Array
    prev_pose: jax.Array
    step: jax.Array
    progress: jax.Array
    touching: jax.Array
    agent: Any
    key: jax.Array
    counters: Counters


class Job(NamedTuple):
    """What one robot drives (host side)."""

    map_index: int
    lane: str
    route_index: int
    laps: int
    progress: float
    lateral: float
    heading: float
    variant: int = 0


def integrate(pose: jax.Array, command: jax.Array, dt: float) -> jax.Array:
    """(3,) the pose after driving (v, omega) for ``dt`` seconds (exact unicycle arc)."""
    v, w = command[0], command[1]
    yaw = pose[2]
    small = jnp.abs(w) < 1e-6
    safe_w = jnp.where(small, 1.0, w)
    dx = jnp.where(
        small, v * dt * jnp.cos(yaw), v / safe_w * (jnp.sin(yaw + w * dt) - jnp.sin(yaw))
    )
    dy = jnp.where(
        small, v * dt * jnp.sin(yaw), -v / safe_w * (jnp.cos(yaw + w * dt) - jnp.cos(yaw))
    )
    return jnp.stack(
        [pose[0] + dx, pose[1] + dy, jnp.arctan2(jnp.sin(yaw + w * dt), jnp.cos(yaw + w * dt))]
    )


def touches(town, pose: jax.Array, body: tuple[float, float], samples: int = 5) -> jax.Array:
    """() bool the robot's body rectangle (length, width) at ``pose`` (3,) touches an object.

    The body's outline (``samples`` points a side) is tested against each object's rounded
    rectangle, and each object's centre inside the body (small objects).
    """
    hl, hw = body[0] / 2, body[1] / 2
    t = np.linspace(-1.0, 1.0, samples)
    outline = np.concatenate(
        [
            np.stack([t * hl, np.full_like(t, hw)], -1),
            np.stack([t * hl, np.full_like(t, -hw)], -1),
            np.stack([np.full_like(t, hl), t * hw], -1),
            np.stack([np.full_like(t, -hl), t * hw], -1),
        ]
    )
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    rot = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
    world = jnp.asarray(outline, jnp.float32) @ rot.T + pose[None, :2]  # (P, 2)
    oc, osn = jnp.cos(town.foot_yaw), jnp.sin(town.foot_yaw)  # (O,)
    rel = world[:, None, :] - town.foot_centre[None]  # (P, O, 2)
    lx = rel[..., 0] * oc[None] + rel[..., 1] * osn[None]
    ly = -rel[..., 0] * osn[None] + rel[..., 1] * oc[None]
    qx = jnp.maximum(jnp.abs(lx) - town.foot_half[None, :, 0], 0.0)
    qy = jnp.maximum(jnp.abs(ly) - town.foot_half[None, :, 1], 0.0)
    hit_outline = jnp.any((jnp.hypot(qx, qy) <= town.foot_round[None]) & town.foot_valid[None])
    rc = town.foot_centre - pose[None, :2]  # (O, 2)
    bx = rc[:, 0] * c + rc[:, 1] * s
    by = -rc[:, 0] * s + rc[:, 1] * c
    inside = jnp.any((jnp.abs(bx) <= hl) & (jnp.abs(by) <= hw) & town.foot_valid)
    return hit_outline | inside


def clear_progress(
    town,
    route,
    geo: LaneWidths,
    progress: jax.Array,
    body: tuple[float, float],
    tries: int,
    stride: float,
) -> jax.Array:
    """() the first route position of ``progress + k * stride`` (k < ``tries``) whose lane-centre
    pose touches no object (the last one if none is free)."""
    candidates = progress + stride * jnp.arange(tries, dtype=jnp.float32)
    poses = jax.vmap(lambda p: route_pose(route, p, geo))(candidates)
    free = ~jax.vmap(lambda pose: touches(town, pose, body))(poses)
    first = jnp.where(jnp.any(free), jnp.argmax(free), tries - 1)
    return candidates[first]


def flat_routes(routes: Sequence[dict[str, list[Move]]]) -> list[tuple[int, str, list[Move]]]:
    """(map index, lane name, moves) of every lane of every map, in order."""
    return [(m, lane, moves) for m, lanes in enumerate(routes) for lane, moves in lanes.items()]


def _lane_laps(routes, config: DriveConfig) -> list[int]:
    """Laps of each lane of ``flat_routes(routes)`` (a map's first lane, then its second)."""
    laps = []
    for lanes in routes:
        laps += [config.loops[min(k, len(config.loops) - 1)] for k in range(len(lanes))]
    return laps


def plan_jobs(
    routes: Sequence[dict[str, list[Move]]],
    config: DriveConfig,
    maps: Sequence[int] | None = None,
    variants: int = 1,
) -> list[Job]:
    """The robots of one group: every lane of its maps, ``config.robots`` start poses each,
    for every variant (the same start poses for every variant)."""
    rng = np.random.default_rng(config.seed)
    starts = []
    for r, ((m, lane, moves), laps) in enumerate(
        zip(flat_routes(routes), _lane_laps(routes, config), strict=True)
    ):
        n = len(moves)
        for k in range(config.robots):
            progress = (k + 0.5) * n / config.robots + rng.uniform(-0.2, 0.2)
            lateral = rng.uniform(-1, 1) * config.start_jitter[0]
            heading = rng.uniform(-1, 1) * config.start_jitter[1]
            if laps and (maps is None or m in maps):
                starts.append(Job(m, lane, r, laps, progress, lateral, heading))
    return [s._replace(variant=v) for v in range(variants) for s in starts]


def num_steps(tmaps, routes, config: DriveConfig, road: RoadSpec = ROAD, maps=None) -> int:
    """Control periods per episode: the longest lane's laps with a margin."""
    longest = 0.0
    for (m, _, moves), laps in zip(flat_routes(routes), _lane_laps(routes, config), strict=True):
        if maps is not None and m not in maps:
            continue
        size = tmaps[m].tile_size
        length = sum(move_length(mv, size, road.lane_offset * size) for mv in moves)
        longest = max(longest, laps * length)
    return int(math.ceil(longest / (config.speed * config.dt) * config.step_margin))


def make_table(
    tmaps: Sequence[TileMap],
    routes: Sequence[dict[str, list[Move]]],
    groups: Sequence[DriveGroup],
    config: DriveConfig,
    road: RoadSpec = ROAD,
    look: LookConfig = LOOK,
    steps: int | None = None,
):
    """A pure ``drive(key) -> tuple of Counters (B_g,), one per group`` over every row.

    Args:
      tmaps: the maps; routes: per map, its lanes (name -> moves), e.g. ``default_routes``.
      groups: the agents, their cameras, tasks and maps.
      config: the evaluation's settings.
      road, look: markings and the realistic looks' ranges.
      steps: control periods (None: ``num_steps`` over the groups' maps).

    Returns:
      (drive, jobs per group, steps).
    """
    lanes = flat_routes(routes)
    towns = stack_towns(tmaps)
    stacked_routes = stack_routes([tmaps[m] for m, _, _ in lanes], [mv for _, _, mv in lanes], road)
    used = sorted({m for g in groups for m in (g.maps or range(len(tmaps)))})
    steps = steps or num_steps(tmaps, routes, config, road, used)
    jobs = [plan_jobs(routes, config, g.maps, g.variants) for g in groups]
    for g, j in zip(groups, jobs, strict=True):
        if not j:
            raise ValueError(
                f"group {g.name!r} has no robots (maps {g.maps}, loops {config.loops})"
            )
    bot = groups[0].camera.bot
    body_size, wheel_base = bot.body[:2], bot.wheel_base

    def take(tree, i):
        return jax.tree.map(lambda a: a[i], tree)

    def robot_step(group: DriveGroup, state: RobotState, town, route, look, laps, params):
        geo = LaneWidths.of(town.tile_size, road)
        key, k_frame = jax.random.split(state.key)
        window = RouteWindow(*route_window(route, state.step)) if group.guide else None
        shot = render_frame(
            town, look, state.pose, k_frame, group.camera, road, state.prev_pose, window
        )
        obs = Observation(rgb=shot.rgb, mask=shot.guide if group.guide else shot.label)
        action, agent_state = group.agent.act(params, state.agent, obs)
        command = jnp.stack(
            [
                jnp.clip(action[0], -config.max_speed, config.max_speed),
                jnp.clip(action[1], -config.max_turn_rate, config.max_turn_rate),
            ]
        )
        pose = integrate(state.pose, command, config.dt)
        st = lane_status(route, state.step, pose, geo, wheel_base)
        c = state.counters
        active = c.travelled < laps * route.num
        hit = touches(town, pose, body_size)
        wrong_way = jnp.abs(st.phi) > math.pi / 2
        major = active & (~st.on_road | hit | wrong_way)
        lane_following = group.task == "lane_following"
        touching = st.over_white | (lane_following & st.over_yellow)
        minor = active & touching & ~state.touching & ~major
        back_to = clear_progress(
            town,
            route,
            geo,
            st.progress + jnp.where(hit, config.collision_skip, 0.0),
            body_size,
            config.clear_tries,
            config.clear_stride,
        )
        reset = route_pose(route, back_to, geo)
        init = group.agent.init(params)
        counters = Counters(
            minor=c.minor + minor,
            major=c.major + major,
            collisions=c.collisions + (major & hit),
            off_route=c.off_route + (major & ~st.on_route),
            travelled=jnp.where(active, c.travelled + st.progress - state.progress, c.travelled),
            abs_d=c.abs_d + jnp.where(active, jnp.abs(st.d), 0.0),
            steps=c.steps + active,
        )
        return RobotState(
            pose=jnp.where(major, reset, pose),
            prev_pose=jnp.where(major, reset, state.pose),
            step=jnp.where(major, jnp.floor(back_to).astype(jnp.int32), st.step),
            progress=jnp.where(major, back_to, st.progress),
            touching=touching & ~major,
            agent=jax.tree.map(lambda a, b: jnp.where(major, a, b), init, agent_state),
            key=key,
            counters=counters,
        )

    def start(group: DriveGroup, group_jobs: list[Job], key: jax.Array):
        """(initial RobotState (B,), per-robot inputs) of one group."""
        k_looks, k_run = jax.random.split(key)
        b = len(group_jobs)
        field = lambda name: jnp.asarray([getattr(j, name) for j in group_jobs])  # noqa: E731
        town_b = take(towns, field("map_index"))
        route_b = take(stacked_routes, field("route_index"))
        laps = field("laps").astype(jnp.float32)
        p0, lat0, yaw0 = (field(n).astype(jnp.float32) for n in ("progress", "lateral", "heading"))
        geo_b = jax.vmap(lambda s: LaneWidths.of(s, road))(town_b.tile_size)
        # a start drawn onto an object moves on along its lane, as a reset does
        p0 = jax.vmap(
            lambda t, r, g, p: clear_progress(
                t, r, g, p, body_size, config.clear_tries, config.clear_stride
            )
        )(town_b, route_b, geo_b, p0)
        pose0 = jax.vmap(route_pose)(route_b, p0, geo_b, lat0).at[:, 2].add(yaw0)
        if group.camera.realistic:
            look_keys = jax.random.split(k_looks, b)
            looks = jax.vmap(lambda k, t: appearance.sample_look(k, t, road, look))(
                look_keys, town_b
            )
        else:
            flat = appearance.flat_look(road, look)
            looks = jax.tree.map(lambda a: jnp.broadcast_to(a, (b,) + a.shape), flat)
        if group.variants > 1:
            params = take(group.params, field("variant"))
        else:
            params = jax.tree.map(lambda a: jnp.broadcast_to(a, (b,) + jnp.shape(a)), group.params)
        zero_i, zero_f = jnp.zeros(b, jnp.int32), jnp.zeros(b, jnp.float32)
        state = RobotState(
            pose=pose0,
            prev_pose=pose0,
            step=jnp.floor(p0).astype(jnp.int32),
            progress=p0,
            touching=jnp.zeros(b, bool),
            agent=jax.vmap(group.agent.init, axis_size=b)(params),
            key=jax.random.split(k_run, b),
            counters=Counters(zero_i, zero_i, zero_i, zero_i, zero_f, zero_f, zero_i),
        )
        return state, (town_b, route_b, looks, laps, params)

    def drive(key: jax.Array):
        keys = jax.random.split(key, len(groups))
        starts = [start(g, j, k) for g, j, k in zip(groups, jobs, keys, strict=True)]
        inputs = [inp for _, inp in starts]

        def body(carry, _):
            out = []
            for group, state, inp in zip(groups, carry, inputs, strict=True):
                step = jax.vmap(lambda s, *a, g=group: robot_step(g, s, *a))
                out.append(step(state, *inp))
            return tuple(out), None

        final, _ = jax.lax.scan(body, tuple(s for s, _ in starts), None, length=steps)
        return tuple(s.counters for s in final)

    return drive, jobs, steps


def summarize(
    counters: Counters,
    jobs: Sequence[Job],
    routes: Sequence[dict[str, list[Move]]],
    names,
    variant: int = 0,
) -> list[dict]:
    """Rows of the infraction table: one per (map, lane) a group drove, totals over its robots.

    Args:
      counters: one group's Counters (B,).
      jobs: that group's jobs.
      routes: per map, its lanes.
      names: per map, its name.
      variant: which of the group's variants.
    """
    c = jax.tree.map(np.asarray, counters)
    rows = []
    for m, lane, moves in flat_routes(routes):
        sel = np.array([(j.map_index, j.lane, j.variant) == (m, lane, variant) for j in jobs])
        if not sel.any():
            continue
        target = np.array([j.laps for j in jobs])[sel]
        laps = np.minimum(c.travelled[sel] / len(moves), target)
        rows.append(
            {
                "map": names[m],
                "lane": lane,
                "robots": int(sel.sum()),
                "loops_per_robot": int(target[0]),
                "loops": round(float(laps.sum()), 2),
                "completed": int((laps >= target - 1e-3).sum()),
                "minor": int(c.minor[sel].sum()),
                "major": int(c.major[sel].sum()),
                "collisions": int(c.collisions[sel].sum()),
                "off_route": int(c.off_route[sel].sum()),
                "mean_abs_d_m": round(float(c.abs_d[sel].sum() / max(c.steps[sel].sum(), 1)), 4),
                "route_steps": len(moves),
                "turns": "".join("LSR"[1 - mv.turn] for mv in moves),
            }
        )
    return rows
