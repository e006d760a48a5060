"""The indoor navigation environment: an MJX planar robot in floor-plan scenes, two cameras.

Pure functions over pytrees: ``reset(key, params) -> State`` and ``step(state, action) -> State``
(``brax.envs.State``; our own state is its ``pipeline_state``), so brax's wrappers work and
everything vmaps over environments and, with stacked params, over scenes of different sizes
(their geometry is padded to one ``Layout`` and their grids to one shape).

Actions (the thesis's): STOP, FORWARD 0.25 m, ROTATE_LEFT 15 deg, ROTATE_RIGHT 15 deg, each a
few physics substeps in ``lax.scan``. ``step_velocity(state, (v, omega))`` is the continuous
interface. A collision is any penetration of the robot's collision sphere during an action;
with ``allow_sliding`` the robot slides along the wall (frictionless contact), without it the
action is undone.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env as BraxEnv
from brax.envs.base import State
from flax import struct
from mujoco import mjx

from sims.indoor.geodesic import distance_field, lookup, robot_free_space
from sims.indoor.mjcf import Layout, RobotSpec, scene_appearance, scene_xml
from sims.indoor.scene import Scene
from sims.render import Geoms, Lighting, RenderConfig, RenderScene, WorldMaps, default_lighting
from sims.render import render as render_camera
from sims.render.geoms import geom_layout
from sims.render.raycast import cast_rays

STOP, FORWARD, ROTATE_LEFT, ROTATE_RIGHT = 0, 1, 2, 3
ACTION_NAMES = ("STOP", "FORWARD", "ROTATE_LEFT", "ROTATE_RIGHT")
CAMERA_YAWS = {"front": 0.0, "back": math.pi, "left": math.pi / 2, "right": -math.pi / 2}


@dataclasses.dataclass(frozen=True)
class IndoorConfig:
    """Static settings (they set shapes or the program; hashable).

    Attributes:
      image: camera image settings (96x96, 90 degrees HFOV by default).
      cameras: camera names, each a yaw offset in ``CAMERA_YAWS``; K = len(cameras).
      robot: the robot's build (radius, mass, timestep, ...).
      substeps: physics steps per discrete action.
      num_range_rays: rays of the range sensor, evenly spread over ``range_fov_deg``.
      range_fov_deg: angular span of the range sensor, centred ahead, degrees.
      range_max: range sensor's maximum range, metres.
      collision_box: (length ahead of the centre, half width) of the box whose occupancy
        blocks FORWARD in ``free_actions``, metres (the thesis's 0.5 m x 0.17 m).
      render: render the cameras in ``step`` (off: ``obs`` is a (1,) placeholder).
      goal_field: compute the geodesic field of the goal at reset (rewards, SPL, difficulty).
      episode_length: step cap (done when reached), steps.
      success_distance: STOP within this geodesic distance of the goal succeeds, metres.
      grid_shape: pad the occupancy grids to this (H, W); None: the largest scene's.
    """

    image: RenderConfig = RenderConfig(height=96, width=96, hfov_deg=90.0, max_dist=60.0)
    cameras: tuple[str, ...] = ("front", "back")
    robot: RobotSpec = RobotSpec()
    substeps: int = 5
    num_range_rays: int = 16
    range_fov_deg: float = 360.0
    range_max: float = 10.0
    collision_box: tuple[float, float] = (0.5, 0.17)
    render: bool = True
    goal_field: bool = True
    episode_length: int = 500
    success_distance: float = 1.0
    grid_shape: tuple[int, int] | None = None

    def __post_init__(self):
        bad = [c for c in self.cameras if c not in CAMERA_YAWS]
        if bad or not self.cameras:
            raise ValueError(
                f"cameras must be names among {sorted(CAMERA_YAWS)}, got {self.cameras}"
            )
        if self.substeps < 1 or self.num_range_rays < 1:
            raise ValueError("substeps and num_range_rays must be positive")


@struct.dataclass
class RobotParams:
    """Sweepable robot parameters (traced).

    Attributes:
      forward_m: FORWARD distance, metres.
      turn_rad: ROTATE_LEFT / ROTATE_RIGHT angle, radians.
      allow_sliding: slide along walls (True) or undo colliding actions (False).
      camera_height: height of the cameras, metres.
      max_speed: |v| limit of ``step_velocity``, m/s.
      max_turn_rate: |omega| limit of ``step_velocity``, rad/s.
    """

    forward_m: jax.Array  # ()
    turn_rad: jax.Array  # ()
    allow_sliding: jax.Array  # () bool
    camera_height: jax.Array  # ()
    max_speed: jax.Array  # ()
    max_turn_rate: jax.Array  # ()


@struct.dataclass
class SceneParams:
    """One scene's geometry and appearance, padded to the env's layout and grid shape.

    Attributes:
      geom_pos, geom_size, geom_rbound, geom_rgba: (ngeom, ...) the MuJoCo model's arrays.
      rgb2, pattern, pattern_scale, texture, label: (S,) renderer side arrays per scene slot.
      maps: world maps (2, Hg, Wg, 4) for wall paint and floor.
      occupied: (Hg, Wg) bool walls, unknown and furniture (padding: True).
      free: (Hg, Wg) bool robot-centre free space, main component (padding: False).
      origin: (2,) world (x, y) of the grid's corner, metres.
      cell: () grid cell size, metres.
    """

    geom_pos: jax.Array  # (ngeom, 3)
    geom_size: jax.Array  # (ngeom, 3)
    geom_rbound: jax.Array  # (ngeom,)
    geom_rgba: jax.Array  # (ngeom, 4)
    rgb2: jax.Array  # (S, 3)
    pattern: jax.Array  # (S,)
    pattern_scale: jax.Array  # (S,)
    texture: jax.Array  # (S,)
    label: jax.Array  # (S,)
    maps: WorldMaps
    occupied: jax.Array  # (Hg, Wg)
    free: jax.Array  # (Hg, Wg)
    origin: jax.Array  # (2,)
    cell: jax.Array  # ()


@struct.dataclass
class IndoorParams:
    """Everything ``reset`` may sweep: scene, robot, lights, episode difficulty.

    Attributes:
      scene: the scene.
      robot: robot parameters.
      lighting: the lights.
      difficulty: (2,) [min, max] geodesic start-goal distance of sampled episodes, metres.
    """

    scene: SceneParams
    robot: RobotParams
    lighting: Lighting
    difficulty: jax.Array  # (2,)


@struct.dataclass
class IndoorState:
    """The environment's own state (``brax.envs.State.pipeline_state``).

    Attributes:
      data: MJX data; ``qpos`` is the pose (x, y, yaw) in metres and radians.
      params: the parameters this episode runs with.
      key: typed PRNG key, split at every reset.
      goal: (3,) goal pose (x, y, yaw).
      goal_field: (Hg, Wg) geodesic distance to the goal, metres, or (1, 1) zeros when off.
      t: () steps taken.
      collisions: () collisions so far.
      collided: () whether the last action collided.
      ranges: (num_range_rays,) range sensor, metres.
      free_actions: (4,) bool the thesis's A_free (FORWARD blocked by an occupied box ahead).
      path_length: () metres travelled.
    """

    data: mjx.Data
    params: IndoorParams
    key: jax.Array
    goal: jax.Array  # (3,)
    goal_field: jax.Array  # (Hg, Wg)
    t: jax.Array  # ()
    collisions: jax.Array  # ()
    collided: jax.Array  # ()
    ranges: jax.Array  # (num_range_rays,)
    free_actions: jax.Array  # (4,)
    path_length: jax.Array  # ()


def _own(state) -> IndoorState:
    """The IndoorState inside a brax State (or the IndoorState itself)."""
    return state.pipeline_state if isinstance(state, State) else state


def default_robot_params() -> RobotParams:
    return RobotParams(
        forward_m=jnp.float32(0.25),
        turn_rad=jnp.float32(math.radians(15.0)),
        allow_sliding=jnp.bool_(True),
        camera_height=jnp.float32(1.25),
        max_speed=jnp.float32(1.0),
        max_turn_rate=jnp.float32(2.0),
    )


def camera_pose(qpos: jax.Array, yaw_offset: float, height: jax.Array):
    """(pos (3,), mat (3, 3)) of a horizontal camera on the robot looking at yaw + offset."""
    yaw = qpos[2] + yaw_offset
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    # columns: camera x (right), y (up), z (backward)
    mat = jnp.stack(
        [jnp.stack([s, -c, zero]), jnp.stack([zero, zero, one]), jnp.stack([-c, -s, zero])], axis=1
    )
    return jnp.stack([qpos[0], qpos[1], height]), mat


class IndoorEnv(BraxEnv):
    """Floor-plan scenes with a differential-drive robot (see the module docstring).

    Args:
      scenes: one scene or several (stack their params with ``stacked_params``).
      config: static settings.
    """

    def __init__(self, scenes: Scene | Sequence[Scene], config: IndoorConfig = IndoorConfig()):
        scenes = [scenes] if isinstance(scenes, Scene) else list(scenes)
        if not scenes:
            raise ValueError("IndoorEnv needs at least one scene")
        self.config = config
        self.scenes = scenes
        self.layout = Layout.fit(scenes)
        self.grid_shape = config.grid_shape or (
            max(s.plan.shape[0] for s in scenes),
            max(s.plan.shape[1] for s in scenes),
        )
        self.mj_models = [
            mujoco.MjModel.from_xml_string(scene_xml(s, config.robot, self.layout)) for s in scenes
        ]
        self.model = mjx.put_model(self.mj_models[0])
        self._data0 = mjx.make_data(self.model)
        self._render_ids, self._render_layout = geom_layout(
            self.mj_models[0].geom_type, np.arange(self.layout.num_scene_geoms)
        )
        self._scene_params = [
            self._scene_params_of(s, mm) for s, mm in zip(scenes, self.mj_models, strict=True)
        ]

    # -- parameters ------------------------------------------------------------------------

    def _scene_params_of(self, scene: Scene, mm: mujoco.MjModel) -> SceneParams:
        hg, wg = self.grid_shape
        h, w = scene.plan.shape
        if h > hg or w > wg:
            raise ValueError(f"{scene.name}: grid {h}x{w} exceeds the env's {hg}x{wg}")
        free = robot_free_space(
            scene.plan.free & ~scene.occupied, scene.plan.resolution, self.config.robot.radius
        )
        pad_free = np.zeros((hg, wg), bool)
        pad_free[:h, :w] = free
        pad_occ = np.ones((hg, wg), bool)
        pad_occ[:h, :w] = scene.occupied
        maps = np.zeros((2, hg, wg, 4), np.uint8)
        maps[:, :h, :w] = scene.maps
        side = scene_appearance(scene, self.layout)
        f32 = lambda x: jnp.asarray(x, jnp.float32)
        return SceneParams(
            geom_pos=f32(mm.geom_pos),
            geom_size=f32(mm.geom_size),
            geom_rbound=f32(mm.geom_rbound),
            geom_rgba=f32(mm.geom_rgba),
            rgb2=f32(side["rgb2"]),
            pattern=jnp.asarray(side["pattern"], jnp.int32),
            pattern_scale=f32(side["pattern_scale"]),
            texture=jnp.asarray(side["texture"], jnp.int32),
            label=jnp.asarray(side["label"], jnp.int32),
            maps=WorldMaps(
                rgbp=jnp.asarray(maps),
                origin=f32(scene.plan.origin),
                cell=jnp.float32(scene.plan.resolution),
                offset=jnp.float32(0.05),
            ),
            occupied=jnp.asarray(pad_occ),
            free=jnp.asarray(pad_free),
            origin=f32(scene.plan.origin),
            cell=jnp.float32(scene.plan.resolution),
        )

    def default_params(self, scene: int = 0) -> IndoorParams:
        """Parameters of scene ``scene`` with the thesis's robot and default lights."""
        return IndoorParams(
            scene=self._scene_params[scene],
            robot=default_robot_params(),
            lighting=default_lighting(),
            difficulty=jnp.array([0.0, jnp.inf], jnp.float32),
        )

    def stacked_params(self) -> IndoorParams:
        """Parameters of every scene, stacked on a leading axis (vmap over it)."""
        return jax.tree.map(
            lambda *x: jnp.stack(x), *[self.default_params(i) for i in range(len(self.scenes))]
        )

    # -- brax.envs.Env -----------------------------------------------------------------------

    @property
    def observation_size(self):
        c = self.config.image
        return (len(self.config.cameras), c.height, c.width, 3)

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def action_names(self) -> tuple[str, ...]:
        return ACTION_NAMES

    @property
    def dt(self) -> float:
        return self.config.robot.timestep * self.config.substeps

    # -- physics -------------------------------------------------------------------------------

    def _model_for(self, sp: SceneParams) -> mjx.Model:
        return self.model.replace(
            geom_pos=sp.geom_pos,
            geom_size=sp.geom_size,
            geom_rbound=sp.geom_rbound,
            geom_rgba=sp.geom_rgba,
        )

    def _pose_data(self, m: mjx.Model, pose: jax.Array) -> mjx.Data:
        d = self._data0.replace(qpos=pose.astype(jnp.float32), qvel=jnp.zeros(3, jnp.float32))
        return mjx.forward(m, d)

    def _drive(self, state: IndoorState, command_fn) -> IndoorState:
        """Runs the substeps with ctrl = command_fn(qpos) and records collisions."""
        p = state.params
        m = self._model_for(p.scene)
        start = state.data.qpos

        def substep(d, _):
            d = d.replace(ctrl=command_fn(d.qpos))
            d = mjx.step(m, d)
            return d, jnp.min(d._impl.contact.dist, initial=jnp.inf)

        d, dists = jax.lax.scan(substep, state.data, None, length=self.config.substeps)
        collided = jnp.min(dists) < 0.0
        undo = collided & ~p.robot.allow_sliding
        qpos = jnp.where(undo, start, d.qpos)
        # an undone pose leaves the robot's kinematics stale; mjx.step recomputes them first and
        # the renderer reads only the static scene geoms
        d = d.replace(qpos=qpos, qvel=jnp.where(undo, 0.0, d.qvel))
        moved = jnp.linalg.norm(qpos[:2] - start[:2])
        return state.replace(
            data=d,
            collided=collided,
            collisions=state.collisions + collided.astype(jnp.int32),
            path_length=state.path_length + moved,
        )

    # -- sensors -------------------------------------------------------------------------------

    def render_scene(self, state: IndoorState) -> RenderScene:
        """The renderer's view of the scene, read from the MJX model and data."""
        state = _own(state)
        sp, d, ids = state.params.scene, state.data, self._render_ids
        geoms = Geoms(
            pos=d.geom_xpos[ids],
            mat=d.geom_xmat[ids].reshape(-1, 3, 3),
            size=sp.geom_size[ids],
            rgb=sp.geom_rgba[ids, :3],
            rgb2=sp.rgb2[ids],
            pattern=sp.pattern[ids],
            pattern_scale=sp.pattern_scale[ids],
            texture=sp.texture[ids],
            visible=sp.geom_rgba[ids, 3] > 0,
            label=sp.label[ids],
            model_id=jnp.asarray(ids, jnp.int32),
            layout=self._render_layout,
        )
        return RenderScene(geoms=geoms, maps=sp.maps, lighting=state.params.lighting)

    def render_pose(self, state: IndoorState, pose: jax.Array, config: RenderConfig | None = None):
        """(K, H, W, 3) uint8 camera images at ``pose`` (3,) in the state's scene."""
        state = _own(state)
        config = config or self.config.image
        scene = self.render_scene(state)
        h = state.params.robot.camera_height
        frames = []
        for name in self.config.cameras:
            pos, mat = camera_pose(pose, CAMERA_YAWS[name], h)
            frames.append(render_camera(scene, pos, mat, config).rgb)
        return jnp.stack(frames)

    def observe(self, state: IndoorState) -> jax.Array:
        """(K, H, W, 3) uint8 images of the cameras at the robot's pose."""
        state = _own(state)
        return self.render_pose(state, state.data.qpos)

    def goal_observation(self, state: IndoorState) -> jax.Array:
        """(K, H, W, 3) uint8 images rendered at the goal pose."""
        state = _own(state)
        return self.render_pose(state, state.goal)

    def range_sensor(self, state: IndoorState) -> jax.Array:
        """(num_range_rays,) distances to walls and furniture at the sphere's centre height."""
        state = _own(state)
        cfg = self.config
        n = cfg.num_range_rays
        span = math.radians(cfg.range_fov_deg)
        step = span / n if cfg.range_fov_deg >= 360 else span / max(n - 1, 1)
        offsets = jnp.asarray(
            -span / 2 + step * np.arange(n) + (step / 2 if cfg.range_fov_deg >= 360 else 0)
        )
        qpos = state.data.qpos
        ang = qpos[2] + offsets
        dirs = jnp.stack([jnp.cos(ang), jnp.sin(ang), jnp.zeros_like(ang)], -1)
        origin = jnp.stack([qpos[0], qpos[1], jnp.float32(cfg.robot.radius)])
        hits = cast_rays(self.render_scene(state).geoms, origin, dirs, cfg.range_max)
        return jnp.minimum(hits.dist, cfg.range_max)

    def free_actions(self, state: IndoorState) -> jax.Array:
        """(4,) bool A_free: FORWARD is blocked when the box ahead of the robot is occupied."""
        state = _own(state)
        sp = state.params.scene
        length, half = self.config.collision_box
        us = np.linspace(0.0, length, max(2, int(math.ceil(length / 0.05)) + 1))
        vs = np.linspace(-half, half, max(2, int(math.ceil(2 * half / 0.05)) + 1))
        uu, vv = (jnp.asarray(a.ravel(), jnp.float32) for a in np.meshgrid(us, vs))
        x, y, yaw = state.data.qpos
        px = x + uu * jnp.cos(yaw) - vv * jnp.sin(yaw)
        py = y + uu * jnp.sin(yaw) + vv * jnp.cos(yaw)
        hg, wg = sp.occupied.shape
        col = jnp.floor((px - sp.origin[0]) / sp.cell).astype(jnp.int32)
        row = jnp.floor((py - sp.origin[1]) / sp.cell).astype(jnp.int32)
        inside = (row >= 0) & (row < hg) & (col >= 0) & (col < wg)
        occ = jnp.where(
            inside, sp.occupied[jnp.clip(row, 0, hg - 1), jnp.clip(col, 0, wg - 1)], True
        )
        return jnp.array([True, ~jnp.any(occ), True, True])

    def geodesic(self, state: IndoorState, goal: jax.Array | None = None) -> jax.Array:
        """() geodesic distance (metres) from the robot to ``goal`` (x, y, ...) or to the episode's
        goal (using its precomputed field). Evaluation only; never an agent input."""
        state = _own(state)
        sp = state.params.scene
        if goal is None:
            if not self.config.goal_field:
                raise ValueError("geodesic() to the episode goal needs IndoorConfig.goal_field")
            return lookup(state.goal_field, sp.origin, sp.cell, state.data.qpos[:2])
        field = distance_field(sp.free, self._cell_of(sp, goal[:2]), sp.cell)
        return lookup(field, sp.origin, sp.cell, state.data.qpos[:2])

    @staticmethod
    def _cell_of(sp: SceneParams, xy: jax.Array) -> jax.Array:
        return jnp.floor((xy[::-1] - sp.origin[::-1]) / sp.cell).astype(jnp.int32)

    # -- episodes ------------------------------------------------------------------------------

    def _sense(self, state: IndoorState) -> IndoorState:
        return state.replace(ranges=self.range_sensor(state), free_actions=self.free_actions(state))

    def _obs(self, state: IndoorState) -> jax.Array:
        return self.observe(state) if self.config.render else jnp.zeros((1,), jnp.uint8)

    def sample_episode(self, key: jax.Array, params: IndoorParams):
        """(start (3,), goal (3,), goal_field (Hg, Wg)) with the start's geodesic distance to the
        goal inside ``params.difficulty`` when any free cell allows it."""
        sp = params.scene
        k_goal, k_start, k_yaw = jax.random.split(key, 3)
        flat_free = sp.free.ravel()
        logits = jnp.where(flat_free, 0.0, -jnp.inf)
        g = jax.random.categorical(k_goal, logits)
        wg = sp.free.shape[1]
        goal_rc = jnp.stack([g // wg, g % wg]).astype(jnp.int32)
        centre = lambda rc: sp.origin + (rc[::-1].astype(jnp.float32) + 0.5) * sp.cell
        if self.config.goal_field:
            field = distance_field(sp.free, goal_rc, sp.cell)
            flat = field.ravel()
            lo, hi = params.difficulty[0], params.difficulty[1]
            ok = jnp.isfinite(flat) & (flat >= lo) & (flat <= hi) & flat_free
            ok = jnp.where(jnp.any(ok), ok, flat_free & jnp.isfinite(flat))
        else:
            field = jnp.zeros((1, 1), jnp.float32)
            ok = flat_free
        s = jax.random.categorical(k_start, jnp.where(ok, 0.0, -jnp.inf))
        start_rc = jnp.stack([s // wg, s % wg]).astype(jnp.int32)
        yaws = jax.random.uniform(k_yaw, (2,), minval=-jnp.pi, maxval=jnp.pi)
        start = jnp.concatenate([centre(start_rc), yaws[:1]])
        goal = jnp.concatenate([centre(goal_rc), yaws[1:]])
        return start, goal, field

    def reset_to(
        self,
        key: jax.Array,
        params: IndoorParams,
        start: jax.Array,
        goal: jax.Array,
        goal_field: jax.Array | None = None,
    ) -> State:
        """A State at pose ``start`` (3,) with goal ``goal`` (3,) (field computed if needed)."""
        sp = params.scene
        m = self._model_for(sp)
        if goal_field is None:
            goal_field = (
                distance_field(sp.free, self._cell_of(sp, goal[:2]), sp.cell)
                if self.config.goal_field
                else jnp.zeros((1, 1), jnp.float32)
            )
        zero_i, zero_f = jnp.int32(0), jnp.float32(0.0)
        ps = IndoorState(
            data=self._pose_data(m, start),
            params=params,
            key=key,
            goal=goal.astype(jnp.float32),
            goal_field=goal_field,
            t=zero_i,
            collisions=zero_i,
            collided=jnp.bool_(False),
            ranges=jnp.zeros(self.config.num_range_rays, jnp.float32),
            free_actions=jnp.ones(4, bool),
            path_length=zero_f,
        )
        ps = self._sense(ps)
        geo = self.geodesic(ps) if self.config.goal_field else zero_f
        metrics = {"collisions": zero_f, "success": zero_f, "geodesic": geo}
        return State(
            pipeline_state=ps,
            obs=self._obs(ps),
            reward=zero_f,
            done=zero_f,
            metrics=metrics,
            info={},
        )

    def reset(self, rng: jax.Array, params: IndoorParams | None = None) -> State:
        """A new episode: start and goal drawn in the free space (``params.difficulty``).

        Args:
          rng: a typed PRNG key (``jax.random.key``); raw uint32 keys are accepted for brax.
          params: scene, robot and light parameters (default: scene 0's).
        """
        params = self.default_params() if params is None else params
        if not jnp.issubdtype(rng.dtype, jax.dtypes.prng_key):
            rng = jax.random.wrap_key_data(rng)
        k_episode, k_state = jax.random.split(rng)
        start, goal, field = self.sample_episode(k_episode, params)
        return self.reset_to(k_state, params, start, goal, field)

    def _finish(self, state: State, ps: IndoorState, stop: jax.Array) -> State:
        ps = self._sense(ps.replace(t=ps.t + 1))
        if self.config.goal_field:
            geo = self.geodesic(ps)
            reward = state.metrics["geodesic"] - geo
        else:
            geo, reward = jnp.float32(0.0), jnp.float32(0.0)
        success = stop & (geo <= self.config.success_distance) & self.config.goal_field
        done = stop | (ps.t >= self.config.episode_length)
        metrics = {
            "collisions": ps.collisions.astype(jnp.float32),
            "success": success.astype(jnp.float32),
            "geodesic": geo,
        }
        return state.replace(
            pipeline_state=ps,
            obs=self._obs(ps),
            reward=(reward + 10.0 * success).astype(jnp.float32),
            done=done.astype(jnp.float32),
            metrics=metrics,
        )

    def step(self, state: State, action: jax.Array) -> State:
        """One discrete action (int in [0, 4), a scalar or shape (1,) for brax)."""
        ps = state.pipeline_state
        action = jnp.reshape(jnp.asarray(action), ()).astype(jnp.int32)
        r = ps.params.robot
        duration = self.dt
        v = jnp.where(action == FORWARD, r.forward_m / duration, 0.0)
        w = jnp.where(action == ROTATE_LEFT, 1.0, jnp.where(action == ROTATE_RIGHT, -1.0, 0.0))
        w = w * r.turn_rad / duration
        ps = self._drive(ps, lambda q: jnp.stack([v * jnp.cos(q[2]), v * jnp.sin(q[2]), w]))
        return self._finish(state, ps, action == STOP)

    def step_velocity(self, state: State, command: jax.Array) -> State:
        """One control period with body velocities ``command`` (2,) = (v m/s, omega rad/s),
        clipped to the robot's limits; never ends the episode by itself (no STOP)."""
        ps = state.pipeline_state
        r = ps.params.robot
        v = jnp.clip(command[0], -r.max_speed, r.max_speed)
        w = jnp.clip(command[1], -r.max_turn_rate, r.max_turn_rate)
        ps = self._drive(ps, lambda q: jnp.stack([v * jnp.cos(q[2]), v * jnp.sin(q[2]), w]))
        return self._finish(state, ps, jnp.bool_(False))


def randomize_appearance(
    key: jax.Array, params: IndoorParams, strength: float = 1.0
) -> IndoorParams:
    """Seeded appearance augmentation: light directions and intensities, colour gains of walls,
    floors and furniture. ``strength`` 0 leaves the params unchanged."""
    k_dir, k_int, k_maps, k_geom = jax.random.split(key, 4)
    light = params.lighting
    direction = light.direction + strength * 0.3 * jax.random.normal(k_dir, light.direction.shape)
    direction = direction.at[:, 2].set(jnp.minimum(direction[:, 2], -0.1))  # keep lights above
    direction = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
    gain = 1.0 + strength * jax.random.uniform(k_int, (2,), minval=-0.3, maxval=0.3)
    lighting = light.replace(
        direction=direction, diffuse=light.diffuse * gain[0], ambient=light.ambient * gain[1]
    )
    sp = params.scene
    # one colour gain for the wall paint, one for the floors
    tint = 1.0 + strength * jax.random.uniform(k_maps, (2, 1, 1, 3), minval=-0.15, maxval=0.15)
    rgb = jnp.clip(sp.maps.rgbp[..., :3].astype(jnp.float32) * tint, 0, 255)
    rgbp = jnp.concatenate([jnp.round(rgb).astype(jnp.uint8), sp.maps.rgbp[..., 3:]], -1)
    geom_tint = 1.0 + strength * jax.random.uniform(
        k_geom, sp.geom_rgba[:, :3].shape, minval=-0.2, maxval=0.2
    )
    rgba = sp.geom_rgba.at[:, :3].set(jnp.clip(sp.geom_rgba[:, :3] * geom_tint, 0, 1))
    scene = sp.replace(maps=sp.maps.replace(rgbp=rgbp), geom_rgba=rgba)
    return params.replace(scene=scene, lighting=lighting)
