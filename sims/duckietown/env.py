"""The Duckietown world: the indoor robot's physics as a Duckiebot on painted roads.

:class:`DuckietownWorld` follows ``sims/world.py`` like the maze and indoor worlds. It composes
the layers the indoor world is made of, not the indoor world's internals: the robot and its
MJX physics, A_free and the episode sampler come from an :class:`~sims.indoor.IndoorWorld` over
the maps' scenes (used through its public methods), the camera is the Duckiebot's own pitched
camera rendered by the general ray caster (``sims.render``). ``camera(state, params)`` returns
the RGB frame with the exact per-pixel class map (BACKGROUND, YELLOW, WHITE, DUCKIEBOT, SIGN,
DUCKIE, OBSTACLE) from the geometry each ray hit; ``step_velocity`` is the (v, omega) control
the lane controllers use. Several maps stack into one params pytree (one compile for all).

:class:`DuckietownEnv` bundles one map's world, params and host-side geometry (tile map, lanes,
object footprints) for the lane evaluator and the command line.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from o4a_jax.duckieformer.controller import patch_labels
from sims.duckietown.labels import BACKGROUND
from sims.duckietown.lanes import LaneGeometry, lane_geometry, lane_pose
from sims.duckietown.maps import MapError, TileMap, load_map
from sims.duckietown.scene import PAD, DuckiebotSpec, DuckietownScene, RoadSpec, build_scene
from sims.indoor.env import IndoorConfig, IndoorParams, IndoorWorld, default_params
from sims.indoor.episodes import Goal, Start
from sims.indoor.mjcf import FIRST_BOX_GEOM, FLOOR_GEOM, Layout
from sims.indoor.robot import PlanarRobot, RobotState
from sims.indoor.stack import Appearance, scene_view, stack_scenes
from sims.render import RenderConfig, RenderScene
from sims.render import render as render_camera

RESOLUTIONS = {"240p": (240, 320), "480p": (480, 640), "960p": (960, 1280)}


def image_size(resolution: str | int | tuple[int, int]) -> tuple[int, int]:
    """(height, width) of a 4:3 image: "240p" / "480p" / "960p", a height, or (h, w)."""
    if isinstance(resolution, tuple):
        return resolution
    if isinstance(resolution, str):
        if resolution in RESOLUTIONS:
            return RESOLUTIONS[resolution]
        resolution = int(resolution.rstrip("p"))
    height = int(resolution)
    if height < 3:
        raise ValueError(f"image height must be >= 3, got {height}")
    return height, int(round(height * 4 / 3))


@dataclasses.dataclass(frozen=True)
class DuckietownConfig:
    """Static settings of the Duckietown world.

    Attributes:
      height, width: camera image size, pixels (4:3: 240x320, 480x640, 960x1280).
      bot: the Duckiebot's build and camera.
      road: road markings.
      substeps: physics steps per control period (control period = substeps x timestep).
      max_dist: rays beyond this are background, metres.
      max_travel: the farthest one control period moves the robot, metres (1.2 m/s at the
        default period; below the robot's radius per driving step).
      goal_pool: goal cells per map for evaluation episodes.
    """

    height: int = 240
    width: int = 320
    bot: DuckiebotSpec = DuckiebotSpec()
    road: RoadSpec = RoadSpec()
    substeps: int = 2
    max_dist: float = 8.0
    max_travel: float = 0.06
    goal_pool: int = 16

    @property
    def image(self) -> RenderConfig:
        return RenderConfig(
            height=self.height,
            width=self.width,
            hfov_deg=self.bot.hfov_deg(self.height, self.width),
            max_dist=self.max_dist,
            background=(0.75, 0.78, 0.82),
            segmentation=True,
        )

    @property
    def dt(self) -> float:
        return self.substeps * self.bot.timestep

    def base_config(self) -> IndoorConfig:
        """The settings of the robot, physics and episodes under the Duckiebot camera."""
        return IndoorConfig(
            image=self.image,
            cameras=("front",),
            robot=self.bot.robot_spec(),
            substeps=self.substeps,
            max_travel=self.max_travel,
            num_range_rays=1,
            range_max=1.0,
            goal_pool=self.goal_pool,
            episode_length=2**30,
        )


class CameraFrame(NamedTuple):
    """One Duckiebot camera frame.

    Attributes:
      rgb: (H, W, 3) uint8.
      label: (H, W) int32 class per pixel (background where nothing is hit).
    """

    rgb: jax.Array
    label: jax.Array


def duckiebot_camera(pose: jax.Array, bot: DuckiebotSpec) -> tuple[jax.Array, jax.Array]:
    """(pos (3,), mat (3, 3)) of the front camera of a Duckiebot at pose (x, y, yaw)."""
    yaw = pose[2]
    pitch = math.radians(bot.camera_pitch_deg)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    forward = jnp.stack([c * math.cos(pitch), s * math.cos(pitch), -math.sin(pitch) + 0 * c])
    right = jnp.stack([s, -c, jnp.zeros_like(c)])
    back = -forward
    up = jnp.cross(back, right)
    pos = jnp.stack([pose[0] + bot.camera_forward * c, pose[1] + bot.camera_forward * s])
    pos = jnp.concatenate([pos, jnp.full((1,), bot.camera_height, jnp.float32)])
    return pos, jnp.stack([right, up, back], axis=1)


def _appearance(town: DuckietownScene, layout: Layout) -> Appearance:
    """The road map, its labels and the objects' class labels of one town."""
    n = layout.num_scene_geoms
    label = np.full(n, BACKGROUND, np.int32)
    nb, nc = len(town.scene.boxes), len(town.scene.cylinders)
    label[FIRST_BOX_GEOM : FIRST_BOX_GEOM + nb] = town.box_label
    first_cyl = FIRST_BOX_GEOM + layout.max_boxes
    label[first_cyl : first_cyl + nc] = town.cylinder_label
    texture = np.full(n, -1, np.int32)
    texture[FLOOR_GEOM] = 0
    return Appearance(
        label=label,
        texture=texture,
        pattern=np.zeros(n, np.int32),
        maps=town.road_rgbp[None],
        maps_label=town.road_label[None],
        maps_origin=(-PAD * town.texel, -PAD * town.texel),
        maps_cell=town.texel,
        maps_offset=0.0,
    )


@dataclasses.dataclass(frozen=True)
class DuckietownWorld:
    """Duckietown maps with a Duckiebot (see the module docstring); build it with
    :func:`make_duckietown`.

    Attributes:
      config: the static settings.
      base: the robot, its physics, A_free and episodes over the maps' scenes.
    """

    config: DuckietownConfig
    base: IndoorWorld

    action_names = IndoorWorld.action_names
    stop_action = IndoorWorld.stop_action
    num_cameras = 1

    @property
    def dt(self) -> float:
        return self.base.dt

    # --- the World contract: the robot's part is the base's ---------------------------------

    def reset(self, key: jax.Array, params: IndoorParams) -> RobotState:
        return self.base.reset(key, params)

    def reset_to(self, start: Start, params: IndoorParams) -> RobotState:
        return self.base.reset_to(start, params)

    def reset_at(self, pose: jax.Array, params: IndoorParams, scene=0) -> RobotState:
        """A state at ``pose`` (3,) in map ``scene``, with the map's first pool goal."""
        goal = Goal(scene=jnp.int32(scene), index=jnp.int32(0), yaw=jnp.float32(0.0))
        return self.base.reset_to(Start(pose=jnp.asarray(pose, jnp.float32), goal=goal), params)

    def step(self, key, state: RobotState, action: jax.Array, params: IndoorParams):
        return self.base.step(key, state, action, params)

    def step_velocity(self, state: RobotState, command: jax.Array, params: IndoorParams):
        """One control period at (v m/s, omega rad/s), clipped to the Duckiebot's limits."""
        return self.base.step_velocity(state, command, params)

    def observe(self, state: RobotState, params: IndoorParams) -> jax.Array:
        """(1, H, W, 3) uint8: the one front camera."""
        return self.camera(state, params).rgb[None]

    def free_actions(self, state: RobotState, params: IndoorParams) -> jax.Array:
        return self.base.free_actions(state, params)

    def collisions(self, state: RobotState) -> jax.Array:
        return self.base.collisions(state)

    def pose(self, state: RobotState, params: IndoorParams | None = None) -> jax.Array:
        return self.base.pose(state, params)

    def sample_episodes(
        self, key, num, params, min_distance=0.0, max_distance=None, scenes=None
    ) -> tuple[Start, Goal]:
        return self.base.sample_episodes(key, num, params, min_distance, max_distance, scenes)

    def goal_observation(self, goal: Goal, params: IndoorParams) -> jax.Array:
        """(1, H, W, 3) uint8 camera image at the goal pose."""
        return self.camera_at(self.base.goal_pose(goal, params), goal.scene, params).rgb[None]

    def at_goal(self, state: RobotState, goal: Goal, params: IndoorParams) -> jax.Array:
        return self.base.at_goal(state, goal, params)

    def geodesic(self, state: RobotState, goal: Goal, params: IndoorParams) -> jax.Array:
        return self.base.geodesic(state, goal, params)

    def travelled(self, state, next_state, params=None) -> jax.Array:
        return self.base.travelled(state, next_state, params)

    # --- the camera ---------------------------------------------------------------------------

    def render_scene(self, scene: jax.Array, params: IndoorParams) -> RenderScene:
        """The renderer's view of map ``scene``."""
        return scene_view(params.scenes, scene, params.lighting)

    def camera_at(
        self, pose: jax.Array, scene, params: IndoorParams, config: RenderConfig | None = None
    ) -> CameraFrame:
        """The Duckiebot camera's frame at ``pose`` (3,) in map ``scene``."""
        config = config or self.config.image
        pos, mat = duckiebot_camera(pose, self.config.bot)
        frame = render_camera(self.render_scene(scene, params), pos, mat, config)
        return CameraFrame(frame.rgb, jnp.maximum(frame.label, BACKGROUND))

    def camera(
        self, state: RobotState, params: IndoorParams, config: RenderConfig | None = None
    ) -> CameraFrame:
        """The RGB frame and per-pixel class map of the robot's camera."""
        return self.camera_at(state.data.qpos, state.scene, params, config)

    def patch_labels(self, state: RobotState, params: IndoorParams, patch: int = 8):
        """(H // patch, W // patch) nearest-neighbour patch labels of the camera frame."""
        return patch_labels(self.camera(state, params).label, patch)

    def state_bytes(self, params: IndoorParams) -> int:
        return self.base.state_bytes(params)


def _town(town, config: DuckietownConfig) -> DuckietownScene:
    if isinstance(town, DuckietownScene):
        return town
    tmap = town if isinstance(town, TileMap) else load_map(town)
    return build_scene(tmap, config.road, config.bot)


def make_duckietown(
    towns: Sequence, config: DuckietownConfig = DuckietownConfig()
) -> tuple[DuckietownWorld, IndoorParams, list[DuckietownScene]]:
    """The world of several maps (names, YAML paths, ``TileMap`` or built scenes), its params
    (the maps stacked, the Duckiebot's limits |v| <= 1 m/s, |omega| <= 8 rad/s) and the built
    scenes."""
    towns = [_town(t, config) for t in towns]
    if not towns:
        raise ValueError("make_duckietown needs at least one map")
    base_config = config.base_config()
    scenes = [t.scene for t in towns]
    layout = Layout.fit(scenes)
    arrays, (box_slots, cyl_slots) = stack_scenes(
        scenes, base_config.stack_config(), [_appearance(t, layout) for t in towns]
    )
    robot = PlanarRobot(
        base_config.robot, base_config.substeps, box_slots, cyl_slots, base_config.max_travel
    )
    params = default_params(arrays)
    params = params.replace(
        robot=params.robot.replace(
            camera_height=jnp.float32(config.bot.camera_height),
            max_speed=jnp.float32(1.0),
            max_turn_rate=jnp.float32(8.0),
        )
    )
    world = DuckietownWorld(config, IndoorWorld(base_config, robot))
    return world, params, towns


class DuckietownEnv:
    """One map's world, params and host-side geometry, for the lane evaluator and commands.

    Args:
      town: a map name, YAML path, ``TileMap`` or built ``DuckietownScene``.
      config: static settings.

    Attributes:
      world, params: the world and its params (the map is scene 0).
      town: the built scene (tile map, object footprints, road texture).
      duck_config: the settings.
    """

    def __init__(self, town, config: DuckietownConfig = DuckietownConfig()):
        self.world, self.params, (self.town,) = make_duckietown([town], config)
        self.duck_config = config
        # built here, never lazily inside a jit trace (its arrays would leak as tracers)
        self._lanes: LaneGeometry | None = None
        self._lanes_error: MapError | None = None
        try:
            self._lanes = lane_geometry(self.town.tmap, config.road)
        except MapError as e:  # intersections or dead ends: the world works, lanes do not
            self._lanes_error = e

    @property
    def lanes(self) -> LaneGeometry:
        """The loop's lane geometry (raises MapError for maps without a single loop)."""
        if self._lanes is None:
            raise self._lanes_error
        return self._lanes

    def render_scene(self, state: RobotState) -> RenderScene:
        """The renderer's view of the state's map (for top views)."""
        return self.world.render_scene(state.scene, self.params)

    def lane_start(self, progress, direction, lateral=0.0) -> RobotState:
        """A state on a lane of the loop at ``progress`` (tiles), ``direction`` +1 / -1."""
        return self.world.reset_at(lane_pose(self.lanes, progress, direction, lateral), self.params)
