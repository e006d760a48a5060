"""The Duckietown world: road scenes from Duckietown tile maps, a Duckiebot with its camera,
exact per-pixel class labels, ground-truth lane geometry and closed-loop evaluation.

``load_map`` parses Duckietown's YAML maps (the three of the thesis ship in ``maps/``);
``build_scene`` paints the road and builds the objects; ``DuckietownWorld`` is the MJX world
(the World contract of ``sims/world.py``; ``make_duckietown`` stacks maps, ``DuckietownEnv``
bundles one map's world, params and lanes); ``lane_geometry`` / ``lane_status`` give the lateral
offset, heading error and line sides; ``evaluate`` drives closed-loop laps and counts
infractions.
"""

from sims.duckietown.env import (
    RESOLUTIONS,
    CameraFrame,
    DuckietownConfig,
    DuckietownEnv,
    DuckietownWorld,
    duckiebot_camera,
    image_size,
    make_duckietown,
)
from sims.duckietown.lanes import (
    LaneGeometry,
    LaneStatus,
    collides,
    lane_geometry,
    lane_length,
    lane_pose,
    lane_status,
    road_point,
    trace_loop,
)
from sims.duckietown.maps import (
    MAPS_DIR,
    MapError,
    MapObject,
    TileMap,
    load_map,
    parse_map,
    shipped_maps,
)
from sims.duckietown.scene import (
    DuckiebotSpec,
    DuckietownScene,
    RoadSpec,
    build_scene,
    paint_road,
)

__all__ = [
    "MAPS_DIR",
    "RESOLUTIONS",
    "CameraFrame",
    "DuckiebotSpec",
    "DuckietownConfig",
    "DuckietownEnv",
    "DuckietownScene",
    "DuckietownWorld",
    "LaneGeometry",
    "LaneStatus",
    "MapError",
    "MapObject",
    "RoadSpec",
    "TileMap",
    "build_scene",
    "collides",
    "duckiebot_camera",
    "image_size",
    "lane_geometry",
    "lane_length",
    "lane_pose",
    "lane_status",
    "load_map",
    "make_duckietown",
    "paint_road",
    "parse_map",
    "road_point",
    "shipped_maps",
    "trace_loop",
]
