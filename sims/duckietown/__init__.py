"""The Duckietown world: road scenes from Duckietown tile maps (every map of the official
collection), a Duckiebot with its camera, exact per-pixel class labels, lanes through
intersections and closed-loop evaluation.

- ``maps``: the YAML maps (shipped ones in ``maps/``, others by path or ``O4A_DUCKIETOWN_MAPS``);
- ``labels``: the classes every camera pixel is labelled with;
- ``road``, ``scene``, ``town``: markings, objects and the arrays a map becomes (stackable);
- ``camera``, ``appearance``: the ray-cast camera (pinhole or the Duckiebot's wide-angle lens),
  flat or realistic looks;
- ``routes``: the lane graph, closed routes, the lane frame;
- ``evaluate``: lane following / obstacle avoidance tables as one vmapped rollout;
- ``frames``: batches of labelled frames at random on-road poses (segmentation data);
- ``env``: the MJX world (``DuckietownWorld``, the World contract of ``sims/world.py`` over the
  indoor robot's physics; ``make_duckietown`` stacks maps, ``DuckietownEnv`` bundles one map's
  world, params and lanes); imported on first use, so the pure-JAX camera and evaluation work
  without MuJoCo.
"""

from sims.duckietown.camera import RESOLUTIONS, CameraConfig, Shot, image_size, render_frame
from sims.duckietown.labels import CLASS_NAMES, NUM_CLASSES, class_id, label_colours
from sims.duckietown.maps import (
    MAPS_DIR,
    MAPS_ENV,
    MapError,
    MapObject,
    MapWarning,
    TileMap,
    load_map,
    map_names,
    parse_map,
    shipped_maps,
)
from sims.duckietown.road import RoadSpec
from sims.duckietown.routes import Route, closed_route, default_routes
from sims.duckietown.scene import DuckiebotSpec
from sims.duckietown.town import Town, build_town, stack_towns

_ENV_NAMES = (
    "CameraFrame",
    "DuckietownConfig",
    "DuckietownEnv",
    "DuckietownWorld",
    "DuckietownWorld",
    "duckiebot_camera",
    "make_duckietown",
)


def __getattr__(name):
    if name in _ENV_NAMES:
        from sims.duckietown import env

        return getattr(env, name)
    raise AttributeError(f"module 'sims.duckietown' has no attribute {name!r}")


__all__ = [
    "CLASS_NAMES",
    "MAPS_DIR",
    "MAPS_ENV",
    "NUM_CLASSES",
    "RESOLUTIONS",
    "CameraConfig",
    "CameraFrame",
    "DuckiebotSpec",
    "DuckietownConfig",
    "DuckietownEnv",
    "DuckietownWorld",
    "MapError",
    "MapObject",
    "MapWarning",
    "RoadSpec",
    "Route",
    "Shot",
    "TileMap",
    "Town",
    "build_town",
    "class_id",
    "closed_route",
    "default_routes",
    "duckiebot_camera",
    "image_size",
    "label_colours",
    "load_map",
    "make_duckietown",
    "map_names",
    "parse_map",
    "render_frame",
    "shipped_maps",
    "stack_towns",
]
