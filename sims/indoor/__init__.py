"""The MJX indoor world: floor-plan scenes, a differential-drive robot, front and back cameras.

Scenes come from a seeded generator of apartments and offices, ROS map_server maps or text
grids (``load_scene``); ``make_indoor`` stacks them into an ``IndoorWorld`` (the World contract
of ``sims/world.py``) and its ``IndoorParams``; ``IndoorBraxEnv`` is the ``brax.envs.Env`` view;
``explore`` writes the thesis's exploration data.
"""

from sims.indoor.camera import CAMERA_YAWS, camera_pose, render_cameras
from sims.indoor.catalog import load_scene
from sims.indoor.env import (
    IndoorBraxEnv,
    IndoorConfig,
    IndoorParams,
    IndoorState,
    IndoorWorld,
    default_params,
    make_indoor,
    randomize_appearance,
)
from sims.indoor.episodes import DIFFICULTY_BINS, Goal, GoalTable, Start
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
    geodesic_fields,
    lookup,
    robot_free_space,
)
from sims.indoor.mjcf import Layout, RobotSpec, robot_xml, scene_xml, write_mjcf
from sims.indoor.preview import compose, save_png, top_down
from sims.indoor.procgen import Obstacle, ProcgenConfig, generate
from sims.indoor.robot import (
    ACTION_NAMES,
    FORWARD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    STOP,
    ContactTable,
    PlanarRobot,
    RobotParams,
    RobotState,
    default_robot_params,
)
from sims.indoor.scene import Scene, SceneConfig, build_scene, merge_boxes
from sims.indoor.stack import Appearance, SceneArrays, StackConfig, stack_scenes

__all__ = [
    "ACTION_NAMES",
    "CAMERA_YAWS",
    "DIFFICULTY_BINS",
    "FORWARD",
    "FREE",
    "ROTATE_LEFT",
    "ROTATE_RIGHT",
    "STOP",
    "UNKNOWN",
    "WALL",
    "Appearance",
    "ContactTable",
    "ExploreConfig",
    "FloorPlan",
    "FloorPlanError",
    "Goal",
    "GoalTable",
    "IndoorBraxEnv",
    "IndoorConfig",
    "IndoorParams",
    "IndoorState",
    "IndoorWorld",
    "Layout",
    "Obstacle",
    "PlanarRobot",
    "ProcgenConfig",
    "RobotParams",
    "RobotSpec",
    "RobotState",
    "Scene",
    "SceneArrays",
    "SceneConfig",
    "StackConfig",
    "Start",
    "build_scene",
    "camera_pose",
    "compose",
    "crop_plan",
    "default_params",
    "default_robot_params",
    "descent_direction",
    "dijkstra",
    "distance_field",
    "downsample",
    "explore",
    "generate",
    "geodesic_fields",
    "load_map_server",
    "load_scene",
    "load_text_grid",
    "lookup",
    "make_indoor",
    "make_rollout",
    "merge_boxes",
    "parse_text_grid",
    "randomize_appearance",
    "render_cameras",
    "robot_free_space",
    "robot_xml",
    "save_png",
    "scene_xml",
    "stack_scenes",
    "to_text_grid",
    "top_down",
    "write_exploration",
    "write_mjcf",
]
