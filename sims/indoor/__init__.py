"""The MJX indoor world: floor-plan scenes, a differential-drive robot, front and back cameras.

Scenes come from a seeded generator of apartments and offices, ROS map_server maps or text
grids (``load_scene``); ``IndoorEnv`` is the environment (``brax.envs.Env``); ``explore`` writes
the thesis's exploration data.
"""

from sims.indoor.catalog import load_scene
from sims.indoor.env import (
    ACTION_NAMES,
    FORWARD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    STOP,
    IndoorConfig,
    IndoorEnv,
    IndoorParams,
    IndoorState,
    RobotParams,
    SceneParams,
    camera_pose,
    default_robot_params,
    randomize_appearance,
)
from sims.indoor.explore import ExploreConfig, explore, make_rollout, write_exploration
from sims.indoor.floorplan import (
    FREE,
    UNKNOWN,
    WALL,
    FloorPlan,
    FloorPlanError,
    crop_plan,
    downsample,
    load_map_server,
    load_text_grid,
    parse_text_grid,
    to_text_grid,
)
from sims.indoor.geodesic import (
    descent_direction,
    dijkstra,
    distance_field,
    lookup,
    robot_free_space,
)
from sims.indoor.mjcf import Layout, RobotSpec, scene_xml, write_mjcf
from sims.indoor.preview import compose, save_png, top_down
from sims.indoor.procgen import Obstacle, ProcgenConfig, generate
from sims.indoor.scene import Scene, SceneConfig, build_scene, merge_boxes

__all__ = [
    "ACTION_NAMES",
    "FORWARD",
    "FREE",
    "ROTATE_LEFT",
    "ROTATE_RIGHT",
    "STOP",
    "UNKNOWN",
    "WALL",
    "ExploreConfig",
    "FloorPlan",
    "FloorPlanError",
    "IndoorConfig",
    "IndoorEnv",
    "IndoorParams",
    "IndoorState",
    "Layout",
    "Obstacle",
    "ProcgenConfig",
    "RobotParams",
    "RobotSpec",
    "Scene",
    "SceneConfig",
    "SceneParams",
    "build_scene",
    "camera_pose",
    "compose",
    "crop_plan",
    "default_robot_params",
    "descent_direction",
    "dijkstra",
    "distance_field",
    "downsample",
    "explore",
    "generate",
    "load_map_server",
    "load_scene",
    "load_text_grid",
    "lookup",
    "make_rollout",
    "merge_boxes",
    "parse_text_grid",
    "randomize_appearance",
    "robot_free_space",
    "save_png",
    "scene_xml",
    "to_text_grid",
    "top_down",
    "write_exploration",
    "write_mjcf",
]
