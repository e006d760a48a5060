"""A pure-JAX ray-casting camera for MuJoCo scenes: geoms -> RGB, depth, geom ids, labels.

Shared by the indoor and Duckietown worlds. The geometry comes from an MJX model and data; the
images agree with ``mjx.ray`` pixel by pixel (see ``tests/test_render.py``).
"""

from sims.render.camera import Frame, RenderConfig, camera_rays, look_at, pixel_directions, render
from sims.render.geoms import (
    BOX,
    CAPSULE,
    CYLINDER,
    NUM_PATTERNS,
    PATTERN_CHECKER,
    PATTERN_HBANDS,
    PATTERN_NONE,
    PATTERN_VSTRIPES,
    PATTERN_WAINSCOT,
    PLANE,
    SPHERE,
    SUPPORTED_TYPES,
    Geoms,
    Lighting,
    RenderScene,
    WorldMaps,
    default_lighting,
    empty_maps,
    geoms_from_model,
)
from sims.render.raycast import RayHits, cast_rays, hit_normals

__all__ = [
    "BOX",
    "CAPSULE",
    "CYLINDER",
    "NUM_PATTERNS",
    "PATTERN_CHECKER",
    "PATTERN_HBANDS",
    "PATTERN_NONE",
    "PATTERN_VSTRIPES",
    "PATTERN_WAINSCOT",
    "PLANE",
    "SPHERE",
    "SUPPORTED_TYPES",
    "Frame",
    "Geoms",
    "Lighting",
    "RayHits",
    "RenderConfig",
    "RenderScene",
    "WorldMaps",
    "camera_rays",
    "cast_rays",
    "default_lighting",
    "empty_maps",
    "geoms_from_model",
    "hit_normals",
    "look_at",
    "pixel_directions",
    "render",
]
