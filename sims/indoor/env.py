"""The indoor world: an MJX differential-drive robot in floor-plan scenes, front and back cameras.

:class:`IndoorWorld` follows ``sims/world.py``: a static, hashable object (settings and the
physics model) whose methods take the world's :class:`IndoorParams` last. The params hold every
scene of a stack once (``stack.SceneArrays``), the sweepable robot and lights and the reset
difficulty; an environment's state (``robot.RobotState``) holds a scene index, the robot's MJX
data, the goal (a pool index), counters and the range and A_free sensors: about 3 KB (see
:meth:`IndoorWorld.state_bytes`), so any scene of the stack runs in one compile and a batch of
states is not a batch of scenes.

The task logic composes short modules: ``robot`` (physics through ``sims.physics``, contact
slots), ``camera`` (column-cast front and back cameras), ``sensors`` (range, A_free),
``episodes`` (goal pools, shared geodesic fields, difficulty bins). Actions are the thesis's:
STOP, FORWARD 0.25 m, ROTATE_LEFT / ROTATE_RIGHT 15 degrees (``step``); ``step_velocity`` is the
continuous (v, omega) interface. A collision is an action during which a wall pushed the robot;
with ``allow_sliding`` the robot slides along it (frictionless contact), without it the action
is undone. :class:`IndoorBraxEnv` offers a world and its params as a ``brax.envs.Env``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env as BraxEnv
from brax.envs.base import State as BraxState
from flax import struct

from sims import physics
from sims.indoor import episodes
from sims.indoor.camera import CAMERA_YAWS, RENDERERS, render_cameras
from sims.indoor.episodes import Goal, Start
from sims.indoor.mjcf import RobotSpec
from sims.indoor.robot import (
    ACTION_NAMES,
    STOP,
    PlanarRobot,
    RobotParams,
    RobotState,
    default_robot_params,
)
from sims.indoor.scene import Scene
from sims.indoor.sensors import box_points, free_actions, range_offsets, range_scan
from sims.indoor.stack import SceneArrays, StackConfig, prisms_of, scene_view, stack_scenes
from sims.render import Lighting, RenderConfig, default_lighting

IndoorState = RobotState


@dataclasses.dataclass(frozen=True)
class IndoorConfig:
    """Static settings of the indoor world (they set shapes or the program; hashable).

    Attributes:
      image: camera image settings (96x96, 90 degrees HFOV by default).
      cameras: camera names, each a yaw offset in ``CAMERA_YAWS``; K = len(cameras).
      renderer: "columns" (fast path, exact for these scenes) or "general".
      robot: the robot's build (radius, mass, timestep, solver iterations).
      substeps: physics steps per action: ``substeps - 1`` driving, one settling.
      max_travel: the farthest one action moves the robot, metres (contact tables' reach;
        ``max_travel / (substeps - 1)`` must stay below the robot's radius).
      contact_cell: cell size of the contact tables, metres.
      num_range_rays: rays of the range sensor, evenly spread over ``range_fov_deg``.
      range_fov_deg: angular span of the range sensor, centred ahead, degrees.
      range_max: range sensor's maximum range, metres.
      collision_box: (length ahead of the centre, half width) of the box whose occupancy
        blocks FORWARD in A_free, metres (the thesis's 0.5 m x 0.17 m).
      goal_pool: P, goal cells per scene, each with a shared geodesic field.
      reset_candidates: random free cells ``reset`` tries for its difficulty bin.
      episode_length: step cap of the brax wrapper, steps.
      success_distance: STOP within this geodesic distance of the goal succeeds, metres.
      grid_shape: pad the occupancy grids to this (H, W); None: the largest scene's.
    """

    image: RenderConfig = RenderConfig(height=96, width=96, hfov_deg=90.0, max_dist=60.0)
    cameras: tuple[str, ...] = ("front", "back")
    renderer: str = "columns"
    robot: RobotSpec = RobotSpec()
    substeps: int = 3
    max_travel: float = 0.3
    contact_cell: float = 0.25
    num_range_rays: int = 16
    range_fov_deg: float = 360.0
    range_max: float = 10.0
    collision_box: tuple[float, float] = (0.5, 0.17)
    goal_pool: int = 64
    reset_candidates: int = 32
    episode_length: int = 500
    success_distance: float = 1.0
    grid_shape: tuple[int, int] | None = None

    def __post_init__(self):
        bad = [c for c in self.cameras if c not in CAMERA_YAWS]
        if bad or not self.cameras:
            raise ValueError(
                f"cameras must be names among {sorted(CAMERA_YAWS)}, got {self.cameras}"
            )
        if self.renderer not in RENDERERS:
            raise ValueError(f"renderer must be one of {RENDERERS}, got {self.renderer!r}")
        if self.substeps < 1 or self.num_range_rays < 1 or self.reset_candidates < 1:
            raise ValueError("substeps, num_range_rays and reset_candidates must be positive")

    def reversed_is_half_turn(self) -> bool:
        """Whether the cameras in reverse order are the same cameras turned half a circle
        (each camera's yaw in ``CAMERA_YAWS`` opposite its mirror's): front and back are;
        front alone is not. ``NavigationConfig.goal_reversed`` needs it."""
        yaws = np.array([CAMERA_YAWS[c] for c in self.cameras])
        return bool(np.allclose(np.cos(yaws - yaws[::-1]), -1.0))

    def stack_config(self) -> StackConfig:
        return StackConfig(
            robot=self.robot,
            grid_shape=self.grid_shape,
            goal_pool=self.goal_pool,
            contact_cell=self.contact_cell,
            max_travel=self.max_travel,
        )


@struct.dataclass
class IndoorParams:
    """Everything the indoor world reads: the scenes, the robot, the lights, reset difficulty.

    Attributes:
      scenes: every scene of the stack (leading axis S).
      robot: robot parameters.
      lighting: the lights.
      difficulty: (2,) [min, max] geodesic start-goal distance of ``reset``'s episodes, metres.
    """

    scenes: SceneArrays
    robot: RobotParams
    lighting: Lighting
    difficulty: jax.Array  # (2,)


@dataclasses.dataclass(frozen=True)
class IndoorWorld:
    """The indoor world for one stack's shapes (see the module docstring).

    Build it with :func:`make_indoor`.
    """

    config: IndoorConfig
    robot: PlanarRobot

    action_names = ACTION_NAMES
    stop_action = STOP

    @property
    def num_cameras(self) -> int:
        return len(self.config.cameras)

    @property
    def dt(self) -> float:
        """Duration of one action, seconds."""
        return self.robot.dt

    # --- the World contract ---------------------------------------------------------------

    def reset(self, key: jax.Array, params: IndoorParams) -> RobotState:
        """A random episode in a random scene of the stack (``params.difficulty``)."""
        k_scene, k_episode = jax.random.split(key)
        scene = jax.random.randint(k_scene, (), 0, params.scenes.cell.shape[0])
        return self.reset_in(k_episode, params, scene)

    def reset_in(self, key: jax.Array, params: IndoorParams, scene: jax.Array) -> RobotState:
        """A random episode in scene ``scene`` (() int32)."""
        sc = params.scenes
        start = episodes.sample_reset(
            key,
            sc.goals,
            scene,
            sc.origin[scene],
            sc.cell[scene],
            params.difficulty,
            self.config.reset_candidates,
        )
        return self.reset_to(start, params)

    def reset_to(self, start: Start, params: IndoorParams) -> RobotState:
        """A state at ``start`` (pose and goal; the scene is the goal's)."""
        zero_i, zero_f = jnp.int32(0), jnp.float32(0.0)
        state = RobotState(
            data=self.robot.init_data(start.pose),
            scene=jnp.asarray(start.goal.scene, jnp.int32),
            goal=start.goal,
            t=zero_i,
            collisions=zero_i,
            collided=jnp.bool_(False),
            ranges=jnp.zeros(self.config.num_range_rays, jnp.float32),
            free=jnp.ones(len(ACTION_NAMES), bool),
            path_length=zero_f,
        )
        return self.sense(state, params)

    def step(
        self, key: jax.Array | None, state: RobotState, action: jax.Array, params: IndoorParams
    ) -> RobotState:
        """One discrete action (int in [0, 4)); the physics is deterministic (``key`` unused)."""
        return self.sense(self.physics_step(key, state, action, params), params)

    def physics_step(
        self, key: jax.Array | None, state: RobotState, action: jax.Array, params: IndoorParams
    ) -> RobotState:
        """``step`` without the sensors (range, A_free keep their last values): the physics
        alone, for benchmarks and for rollouts that sense less often than they act."""
        del key
        action = jnp.reshape(jnp.asarray(action), ()).astype(jnp.int32)
        v, omega = self.robot.command(action, params.robot)
        return self._drive(state, v, omega, params)

    def step_velocity(
        self, state: RobotState, command: jax.Array, params: IndoorParams
    ) -> RobotState:
        """One action period at body velocities ``command`` (2,) = (v m/s, omega rad/s),
        clipped to the robot's limits."""
        r = params.robot
        v = jnp.clip(command[0], -r.max_speed, r.max_speed)
        omega = jnp.clip(command[1], -r.max_turn_rate, r.max_turn_rate)
        return self.sense(self._drive(state, v, omega, params), params)

    def observe(self, state: RobotState, params: IndoorParams) -> jax.Array:
        """(K, H, W, 3) uint8 images of the cameras at the robot's pose."""
        return self.render_pose(state.data.qpos, state.scene, params)

    def free_actions(self, state: RobotState, params: IndoorParams) -> jax.Array:
        """(4,) bool A_free (sensed at the last reset or step)."""
        del params
        return state.free

    def collisions(self, state: RobotState) -> jax.Array:
        return state.collisions

    def pose(self, state: RobotState, params: IndoorParams | None = None) -> jax.Array:
        """(3,) (x, y, yaw): ground truth for plots and evaluation only."""
        del params
        return state.data.qpos

    # --- evaluation: episodes, goals, the oracle ----------------------------------------------

    def sample_episodes(
        self,
        key: jax.Array,
        num: int,
        params: IndoorParams,
        min_distance: float = 0.0,
        max_distance: float | None = None,
        scenes: Sequence[int] | None = None,
    ) -> tuple[Start, Goal]:
        """``num`` (start, goal) pairs whose geodesic distance lies in [min, max] metres (host;
        see ``episodes.sample_episodes``); goals come from the scenes' pools."""
        sc = params.scenes
        starts = episodes.sample_episodes(
            key,
            num,
            sc.goals,
            np.asarray(sc.origin),
            np.asarray(sc.cell),
            min_distance,
            max_distance,
            None if scenes is None else np.asarray(scenes),
        )
        return starts, starts.goal

    def sample_difficulty(
        self,
        key: jax.Array,
        num: int,
        params: IndoorParams,
        bins: dict[str, tuple[float, float | None]] = episodes.DIFFICULTY_BINS,
        scenes: Sequence[int] | None = None,
    ) -> dict[str, tuple[Start, Goal]]:
        """``num`` episodes per difficulty bin (default: the thesis's 1.5-3 / 3-5 / 5-10 /
        > 10 m), keyed by bin name; bins the scenes are too small for are left out."""
        out = {}
        for k, (name, (lo, hi)) in zip(jax.random.split(key, len(bins)), bins.items(), strict=True):
            try:
                out[name] = self.sample_episodes(k, num, params, lo, hi, scenes)
            except ValueError:
                continue
        return out

    def goal_pose(self, goal: Goal, params: IndoorParams) -> jax.Array:
        """(3,) the pose the goal image is taken at."""
        sc = params.scenes
        return episodes.goal_pose(sc.goals, sc.origin[goal.scene], sc.cell[goal.scene], goal)

    def goal_observation(self, goal: Goal, params: IndoorParams) -> jax.Array:
        """(K, H, W, 3) uint8 images at the goal pose."""
        return self.render_pose(self.goal_pose(goal, params), goal.scene, params)

    def geodesic(self, state: RobotState, goal: Goal, params: IndoorParams) -> jax.Array:
        """() geodesic distance (metres) from the robot to ``goal`` (evaluation only), finite
        wherever the robot stands (``episodes.distance_anywhere``)."""
        sc = params.scenes
        return episodes.distance_anywhere(
            sc.goals, goal, sc.origin[goal.scene], sc.cell[goal.scene], state.data.qpos[:2]
        )

    def at_goal(self, state: RobotState, goal: Goal, params: IndoorParams) -> jax.Array:
        """() bool: within ``success_distance`` (geodesic) of the goal."""
        return self.geodesic(state, goal, params) <= self.config.success_distance

    def travelled(
        self, state: RobotState, next_state: RobotState, params: IndoorParams | None = None
    ) -> jax.Array:
        """() metres driven by the step from ``state`` to ``next_state``."""
        del params
        return next_state.path_length - state.path_length

    # --- the parts ----------------------------------------------------------------------------

    def render_pose(self, pose: jax.Array, scene: jax.Array, params: IndoorParams) -> jax.Array:
        """(K, H, W, 3) uint8 camera images at ``pose`` (3,) in scene ``scene``."""
        cfg = self.config
        view = scene_view(params.scenes, scene, params.lighting)
        return render_cameras(
            view,
            prisms_of(params.scenes, scene),
            pose,
            params.robot.camera_height,
            cfg.cameras,
            cfg.image,
            cfg.renderer,
        )

    def sense(self, state: RobotState, params: IndoorParams) -> RobotState:
        """The state with its range sensor and A_free read at the current pose."""
        cfg, sc, pose, scene = self.config, params.scenes, state.data.qpos, state.scene
        ranges = range_scan(
            prisms_of(sc, scene),
            pose,
            range_offsets(cfg.num_range_rays, cfg.range_fov_deg),
            cfg.robot.radius,
            cfg.range_max,
        )
        points = box_points(*cfg.collision_box)
        free = free_actions(sc.occupied, scene, sc.origin[scene], sc.cell[scene], pose, points)
        return state.replace(ranges=ranges, free=free)

    def _drive(self, state: RobotState, v, omega, params: IndoorParams) -> RobotState:
        sc = params.scenes
        model = self.robot.slot_model(
            sc.prisms.walls, sc.prisms.objects, sc.contacts, state.scene, state.data.qpos[:2]
        )
        data, touched, moved = self.robot.drive(
            model, state.data, v, omega, params.robot.allow_sliding
        )
        return state.replace(
            data=data,
            t=state.t + 1,
            collided=touched,
            collisions=state.collisions + touched.astype(jnp.int32),
            path_length=state.path_length + moved,
        )

    def state_bytes(self, params: IndoorParams) -> int:
        """Bytes of one environment's state."""
        start = Start(
            pose=jnp.zeros(3), goal=Goal(scene=jnp.int32(0), index=jnp.int32(0), yaw=jnp.float32(0))
        )
        shapes = jax.eval_shape(self.reset_to, start, params)
        return int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes)))


def default_params(scenes: SceneArrays) -> IndoorParams:
    """Params of a stack with the thesis's robot, default lights and no difficulty bin."""
    return IndoorParams(
        scenes=scenes,
        robot=default_robot_params(),
        lighting=default_lighting(),
        difficulty=jnp.array([0.0, jnp.inf], jnp.float32),
    )


def make_indoor(
    scenes: Scene | Sequence[Scene], config: IndoorConfig = IndoorConfig()
) -> tuple[IndoorWorld, IndoorParams]:
    """The world for a stack of scenes and its default params (scenes stacked once)."""
    scenes = [scenes] if isinstance(scenes, Scene) else list(scenes)
    arrays, (box_slots, cyl_slots) = stack_scenes(scenes, config.stack_config())
    robot = PlanarRobot(config.robot, config.substeps, box_slots, cyl_slots, config.max_travel)
    return IndoorWorld(config, robot), default_params(arrays)


def randomize_appearance(
    key: jax.Array, params: IndoorParams, strength: float = 1.0
) -> IndoorParams:
    """Seeded appearance augmentation: light directions and intensities, colour gains of walls,
    floors and furniture (per scene). ``strength`` 0 leaves the params unchanged."""
    k_dir, k_int, k_maps, k_geom = jax.random.split(key, 4)
    light = params.lighting
    direction = light.direction + strength * 0.3 * jax.random.normal(k_dir, light.direction.shape)
    direction = direction.at[:, 2].set(jnp.minimum(direction[:, 2], -0.1))  # keep lights above
    direction = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
    gain = 1.0 + strength * jax.random.uniform(k_int, (2,), minval=-0.3, maxval=0.3)
    lighting = light.replace(
        direction=direction, diffuse=light.diffuse * gain[0], ambient=light.ambient * gain[1]
    )
    sc = params.scenes
    maps = sc.maps
    # one colour gain per map (wall paint, floors) of each scene
    tint_shape = maps.rgbp.shape[:2] + (1, 1, 3)
    tint = 1.0 + strength * jax.random.uniform(k_maps, tint_shape, minval=-0.15, maxval=0.15)
    rgb = jnp.clip(maps.rgbp[..., :3].astype(jnp.float32) * tint, 0, 255)
    rgbp = jnp.concatenate([jnp.round(rgb).astype(jnp.uint8), maps.rgbp[..., 3:]], -1)
    geoms = sc.geoms
    geom_tint = 1.0 + strength * jax.random.uniform(
        k_geom, geoms.rgb.shape, minval=-0.2, maxval=0.2
    )
    geoms = geoms.replace(rgb=jnp.clip(geoms.rgb * geom_tint, 0, 1))
    scenes = sc.replace(maps=maps.replace(rgbp=rgbp), geoms=geoms)
    return params.replace(scenes=scenes, lighting=lighting)


class IndoorBraxEnv(BraxEnv):
    """A world and its params as a ``brax.envs.Env`` (brax's wrappers and trainers).

    ``State.pipeline_state`` is the world's state, ``obs`` the camera images; the reward is
    the decrease of the geodesic distance to the goal plus 10 for a successful STOP; an episode
    is done at STOP or after ``episode_length`` steps. The params are captured as constants:
    the state stays the world's few-KB state.
    """

    def __init__(self, world: IndoorWorld, params: IndoorParams):
        self.world = world
        self.params = params

    @property
    def observation_size(self):
        c = self.world.config.image
        return (self.world.num_cameras, c.height, c.width, 3)

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "mjx"

    def _metrics(self, state: RobotState) -> dict:
        return {
            "geodesic": self.world.geodesic(state, state.goal, self.params),
            "collisions": state.collisions.astype(jnp.float32),
        }

    def reset(self, rng: jax.Array) -> BraxState:
        """A new episode; ``rng`` a typed key or brax's raw uint32 key."""
        if not jnp.issubdtype(rng.dtype, jax.dtypes.prng_key):
            rng = jax.random.wrap_key_data(rng)
        state = self.world.reset(rng, self.params)
        zero = jnp.float32(0.0)
        return BraxState(
            pipeline_state=state,
            obs=self.world.observe(state, self.params),
            reward=zero,
            done=zero,
            metrics={**self._metrics(state), "success": zero},
            info={},
        )

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        """One discrete action (a scalar or shape (1,))."""
        world, params = self.world, self.params
        action = jnp.reshape(jnp.asarray(action), ()).astype(jnp.int32)
        ps = world.step(None, state.pipeline_state, action, params)
        metrics = self._metrics(ps)
        stop = action == STOP
        success = stop & (metrics["geodesic"] <= world.config.success_distance)
        done = stop | (ps.t >= world.config.episode_length)
        reward = state.metrics["geodesic"] - metrics["geodesic"] + 10.0 * success
        return state.replace(
            pipeline_state=ps,
            obs=world.observe(ps, params),
            reward=jnp.where(jnp.isfinite(reward), reward, 0.0).astype(jnp.float32),
            done=done.astype(jnp.float32),
            metrics={**metrics, "success": success.astype(jnp.float32)},
        )


def physics_bytes(world: IndoorWorld) -> int:
    """Bytes of the robot's MJX data alone (the largest part of a state)."""
    return physics.data_bytes(jax.eval_shape(world.robot.init_data, jnp.zeros(3)))
