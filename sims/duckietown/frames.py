"""Batches of labelled camera frames at random on-road poses: segmentation data on the device.

``frame_sampler(maps, resolution, realistic=True)`` builds (once) a jitted
``sample(key, num) -> (rgb uint8 (num, H, W, 3), label int32 (num, H, W))``: each frame picks a
map, a lane move of its lane graph (straights, curves and turns through intersections), a
position along it, an offset of up to ``max_lateral`` from the lane centre and a heading error
of up to ``max_heading``; a realistic frame also draws its own look (textures, lights,
distractors, noise) and a motion (for the blur). The labels are exact (``labels.CLASS_NAMES``).
``render_labelled_frames`` is the one-call form.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp

from sims.duckietown import appearance
from sims.duckietown.appearance import LOOK, LookConfig
from sims.duckietown.camera import CameraConfig, image_size, render_frame
from sims.duckietown.maps import MapError, TileMap, load_map
from sims.duckietown.road import ROAD, RoadSpec
from sims.duckietown.routes import LaneWidths, lane_moves, route_pose, stack_routes
from sims.duckietown.town import stack_towns


@dataclasses.dataclass(frozen=True)
class PoseNoise:
    """How far from the lane centre frames are taken.

    Attributes:
      max_lateral: |d| bound, metres.
      max_heading: |phi| bound, radians.
      max_speed, max_turn_rate: bounds of the motion during the exposure (motion blur).
    """

    max_lateral: float = 0.08
    max_heading: float = 0.5
    max_speed: float = 0.4
    max_turn_rate: float = 3.0


def _as_map(m) -> TileMap:
    return m if isinstance(m, TileMap) else load_map(m)


def frame_sampler(
    maps: Sequence[str | TileMap],
    resolution: str | int | tuple[int, int] = "480p",
    realistic: bool = True,
    lens: str | None = None,
    noise: PoseNoise = PoseNoise(),
    look: LookConfig = LOOK,
    road: RoadSpec = ROAD,
    batch: int = 64,
    dt: float = 0.05,
    cull: int = 32,
    poses: bool = False,
):
    """A jitted ``sample(key, num) -> (rgb (num, H, W, 3) uint8, label (num, H, W) int32)``,
    with ``poses``: ``(rgb, label, pose (num, 3) float32 (x, y, yaw), map (num,) int32)``.

    Args:
      maps: map names, YAML paths or TileMaps (every one needs a road).
      resolution: "240p", "480p", "960p", a height (4:3) or (height, width).
      realistic: realistic looks (else flat colours).
      lens: "pinhole" or "duckiebot" (None: the Duckiebot lens when realistic).
      noise: pose and motion ranges.
      look, road: the looks' ranges and the markings.
      batch: frames rendered at once (``lax.map`` over chunks bounds the memory).
      dt: the control period the motion blur spans, seconds.
      cull: rays meet only the ``cull`` nearest geoms of each type in front of the camera
        (``CameraConfig.cull``; 0: all, exact on any map but slow on the biggest).
      poses: also return each frame's camera pose and the index of its map in ``maps``.
    """
    tmaps = [_as_map(m) for m in maps]
    moves = [lane_moves(t) for t in tmaps]
    for t, mv in zip(tmaps, moves, strict=True):
        if not mv:
            raise MapError(f"{t.name}: no road tile to put a robot on")
    height, width = image_size(resolution)
    camera = CameraConfig(
        height=height,
        width=width,
        lens=lens or ("duckiebot" if realistic else "pinhole"),
        realistic=realistic,
        cull=cull,
    )
    towns = stack_towns(tmaps)
    routes = stack_routes(tmaps, moves, road)
    flat = appearance.flat_look(road, look)

    def one(key):
        k_map, k_step, k_pose, k_look, k_frame, k_motion = jax.random.split(key, 6)
        m = jax.random.randint(k_map, (), 0, len(tmaps))
        town = jax.tree.map(lambda a: a[m], towns)
        route = jax.tree.map(lambda a: a[m], routes)
        geo = LaneWidths.of(town.tile_size, road)
        step = jax.random.randint(k_step, (), 0, route.num)
        frac, lat, dyaw = jax.random.uniform(k_pose, (3,), minval=-1.0, maxval=1.0)
        pose = route_pose(route, step + (frac + 1) / 2, geo, lat * noise.max_lateral)
        pose = pose.at[2].add(dyaw * noise.max_heading)
        v, w = jax.random.uniform(k_motion, (2,), minval=-1.0, maxval=1.0)
        v = (v + 1) / 2 * noise.max_speed
        w = w * noise.max_turn_rate
        yaw_back = pose[2] - w * dt
        prev = jnp.stack(
            [
                pose[0] - v * dt * jnp.cos((pose[2] + yaw_back) / 2),
                pose[1] - v * dt * jnp.sin((pose[2] + yaw_back) / 2),
                yaw_back,
            ]
        )
        look_one = appearance.sample_look(k_look, town, road, look) if realistic else flat
        shot = render_frame(
            town, look_one, pose, k_frame, camera, road, prev if realistic else None
        )
        return (
            (shot.rgb, shot.label, pose, m.astype(jnp.int32)) if poses else (shot.rgb, shot.label)
        )

    def sample(key: jax.Array, num: int):
        keys = jax.random.split(key, num)
        return jax.lax.map(one, keys, batch_size=min(batch, num))

    return jax.jit(sample, static_argnums=1)


def render_labelled_frames(
    key: jax.Array,
    maps: Sequence[str | TileMap],
    num: int,
    resolution: str | int | tuple[int, int] = "480p",
    realistic: bool = True,
    **kwargs,
) -> tuple[jax.Array, jax.Array]:
    """(rgb uint8 (num, H, W, 3), label int32 (num, H, W)) of ``num`` frames at random on-road
    poses of ``maps`` (see ``frame_sampler`` for the other arguments)."""
    return frame_sampler(maps, resolution, realistic, **kwargs)(key, num)
