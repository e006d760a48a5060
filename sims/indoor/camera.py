"""The indoor robot's cameras: horizontal pinhole cameras on the robot, rendered fast.

Cameras sit at the robot's position at ``camera_height`` and look along the heading plus a fixed
offset (front, back, left, right). Indoor scenes are vertical prisms between a floor and a
ceiling and these cameras have no pitch, so the column caster of ``sims.render.columns``
renders them exactly like the general ray caster at a fraction of its work;
``renderer="general"`` selects the general one (any geoms, the oracle of the fast path).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from sims.render import RenderConfig, RenderScene
from sims.render import render as render_general
from sims.render.columns import PrismScene, horizontal_camera, render_columns

CAMERA_YAWS = {"front": 0.0, "back": math.pi, "left": math.pi / 2, "right": -math.pi / 2}
RENDERERS = ("columns", "general")


def camera_pose(pose: jax.Array, yaw_offset: float, height: jax.Array):
    """(pos (3,), mat (3, 3)) of a horizontal camera on the robot at ``pose`` (x, y, yaw)
    looking at yaw + ``yaw_offset``, ``height`` metres above the floor."""
    yaw = pose[2] + yaw_offset
    pos = jnp.stack([pose[0], pose[1], jnp.asarray(height, jnp.float32)])
    return pos, horizontal_camera(pos, yaw)


def render_cameras(
    view: RenderScene,
    prisms: PrismScene,
    pose: jax.Array,
    height: jax.Array,
    cameras: tuple[str, ...],
    config: RenderConfig,
    renderer: str = "columns",
) -> jax.Array:
    """(K, H, W, 3) uint8 images of the named cameras of a robot at ``pose`` (3,).

    Args:
      view: the scene for the renderer (``stack.scene_view``); prisms: the same as prisms.
      pose: (3,) robot pose; height: () camera height, metres.
      cameras: names in ``CAMERA_YAWS`` (static).
      config: image settings (static).
      renderer: "columns" (fast, exact for vertical prisms) or "general" (static).
    """
    yaws = pose[2] + jnp.asarray([CAMERA_YAWS[name] for name in cameras], jnp.float32)
    pos = jnp.stack([pose[0], pose[1], jnp.asarray(height, jnp.float32)])

    def one(yaw):  # one program for all cameras (vmapped), not one per camera
        if renderer == "columns":
            return render_columns(view, prisms, pos, yaw, config).rgb
        return render_general(view, pos, horizontal_camera(pos, yaw), config).rgb

    return jax.vmap(one)(yaws)
