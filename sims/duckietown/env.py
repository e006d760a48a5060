"""The Duckietown environment: the indoor MJX robot as a Duckiebot on painted roads.

``DuckietownEnv`` is an ``IndoorEnv`` (so a ``brax.envs.Env``, with the same reset / step /
``step_velocity`` and physics) over a scene built from a Duckietown map, with the Duckiebot's
pitched front camera. ``camera(state)`` returns the RGB frame with the exact per-pixel class map
(BACKGROUND, YELLOW, WHITE, DUCKIEBOT, SIGN, DUCKIE, OBSTACLE) from the geometry each ray hit.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from o4a_jax.duckieformer.controller import patch_labels
from sims.duckietown.labels import BACKGROUND
from sims.duckietown.lanes import LaneGeometry, lane_geometry, lane_pose
from sims.duckietown.maps import MapError, TileMap, load_map
from sims.duckietown.scene import PAD, DuckiebotSpec, DuckietownScene, RoadSpec, build_scene
from sims.indoor.env import IndoorConfig, IndoorEnv, IndoorParams, SceneParams, _own
from sims.indoor.mjcf import CEILING_GEOM, FIRST_BOX_GEOM, FLOOR_GEOM
from sims.render import RenderConfig, WorldMaps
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
    """

    height: int = 240
    width: int = 320
    bot: DuckiebotSpec = DuckiebotSpec()
    road: RoadSpec = RoadSpec()
    substeps: int = 2
    max_dist: float = 8.0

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


class DuckietownEnv(IndoorEnv):
    """A Duckietown map with a Duckiebot (see the module docstring).

    Args:
      town: a map name, YAML path, ``TileMap`` or built ``DuckietownScene``.
      config: static settings.
    """

    def __init__(self, town, config: DuckietownConfig = DuckietownConfig()):
        if not isinstance(town, DuckietownScene):
            tmap = town if isinstance(town, TileMap) else load_map(town)
            town = build_scene(tmap, config.road, config.bot)
        self.town = town
        self.duck_config = config
        indoor = IndoorConfig(
            image=config.image,
            cameras=("front",),
            robot=config.bot.robot_spec(),
            substeps=config.substeps,
            num_range_rays=1,
            range_max=1.0,
            render=False,
            goal_field=False,
            episode_length=2**30,
        )
        super().__init__(town.scene, indoor)
        # built here, never lazily inside a jit trace (its arrays would leak as tracers)
        self._lanes: LaneGeometry | None = None
        self._lanes_error: MapError | None = None
        try:
            self._lanes = lane_geometry(town.tmap, config.road)
        except MapError as e:  # intersections or dead ends: the world works, lanes do not
            self._lanes_error = e

    @property
    def lanes(self) -> LaneGeometry:
        """The loop's lane geometry (raises MapError for maps without a single loop)."""
        if self._lanes is None:
            raise self._lanes_error
        return self._lanes

    def _scene_params_of(self, scene, mm: mujoco.MjModel) -> SceneParams:
        sp = super()._scene_params_of(scene, mm)
        town = self.town
        n = self.layout.num_scene_geoms
        label = np.full(n, BACKGROUND, np.int32)
        nb, nc = len(scene.boxes), len(scene.cylinders)
        label[FIRST_BOX_GEOM : FIRST_BOX_GEOM + nb] = town.box_label
        first_cyl = FIRST_BOX_GEOM + self.layout.max_boxes
        label[first_cyl : first_cyl + nc] = town.cylinder_label
        texture = np.full(n, -1, np.int32)
        texture[FLOOR_GEOM] = 0
        rgba = np.asarray(sp.geom_rgba).copy()
        rgba[CEILING_GEOM, 3] = 0.0
        maps = WorldMaps(
            rgbp=jnp.asarray(town.road_rgbp[None]),
            origin=jnp.full(2, -PAD * town.texel, jnp.float32),
            cell=jnp.float32(town.texel),
            offset=jnp.float32(0.0),
            label=jnp.asarray(town.road_label[None]),
        )
        return sp.replace(
            label=jnp.asarray(label),
            texture=jnp.asarray(texture),
            pattern=jnp.zeros(n, jnp.int32),
            geom_rgba=jnp.asarray(rgba, jnp.float32),
            maps=maps,
        )

    def default_params(self, scene: int = 0) -> IndoorParams:
        """Indoor parameters with the Duckiebot's limits (|v| <= 1 m/s, |omega| <= 8 rad/s)."""
        params = super().default_params(scene)
        robot = params.robot.replace(
            camera_height=jnp.float32(self.duck_config.bot.camera_height),
            max_speed=jnp.float32(1.0),
            max_turn_rate=jnp.float32(8.0),
        )
        return params.replace(robot=robot)

    def camera_at(self, state, pose: jax.Array, config: RenderConfig | None = None) -> CameraFrame:
        """The Duckiebot camera's frame at ``pose`` (3,) in the state's scene."""
        state = _own(state)
        config = config or self.duck_config.image
        pos, mat = duckiebot_camera(pose, self.duck_config.bot)
        frame = render_camera(self.render_scene(state), pos, mat, config)
        return CameraFrame(frame.rgb, jnp.maximum(frame.label, BACKGROUND))

    def camera(self, state, config: RenderConfig | None = None) -> CameraFrame:
        """The RGB frame and per-pixel class map of the robot's camera."""
        state = _own(state)
        return self.camera_at(state, state.data.qpos, config)

    def observe(self, state) -> jax.Array:
        """(1, H, W, 3) uint8: the one front camera (the World contract)."""
        return self.camera(state).rgb[None]

    def patch_labels(self, state, patch: int = 8) -> jax.Array:
        """(H // patch, W // patch) nearest-neighbour patch labels of the camera frame."""
        return patch_labels(self.camera(state).label, patch)

    def lane_start(self, key: jax.Array, params: IndoorParams, progress, direction, lateral=0.0):
        """A State on a lane of the loop at ``progress`` (tiles), ``direction`` +1 / -1."""
        pose = lane_pose(self.lanes, progress, direction, lateral)
        return self.reset_to(key, params, pose, pose)
