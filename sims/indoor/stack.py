"""Scenes stacked once into read-only arrays: the scene part of the worlds' params.

:func:`stack_scenes` turns scenes into one :class:`SceneArrays` pytree whose leaves have a
leading scene axis, every scene padded to common shapes (geom slots, prisms, grids, maps,
contact tables, goal tables). Environments keep only a scene index; the world reads the arrays
it needs at that index where it needs them (9 cells of a geodesic field, a few cells of the
occupancy grid, the few prisms of the contact slots), so no environment ever holds a copy of a
grid or a map. The small per-scene geometry (geoms, prisms: tens of numbers per wall) is what a
camera reads whole.

Geometry comes from the scene's MJCF (``mjcf.scene_xml``) compiled by MuJoCo on the host, so the
renderer, the range sensor and the contact slots all use the geoms a MuJoCo viewer shows.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from sims.indoor.episodes import GoalTable, nearest_free_cells, pool_cells
from sims.indoor.geodesic import geodesic_fields, robot_free_space
from sims.indoor.mjcf import FIRST_BOX_GEOM, Layout, RobotSpec, scene_appearance, scene_xml
from sims.indoor.robot import ContactTable, pack_slots, reachable_prisms
from sims.indoor.scene import Scene
from sims.render import Geoms, Lighting, RenderScene, WorldMaps, geoms_from_model
from sims.render.columns import PrismScene, prism_scene


@struct.dataclass
class SceneArrays:
    """The arrays of one scene (of every scene, with a leading axis, once stacked).

    Attributes:
      geoms: (G, ...) the scene's geoms in the renderer's order (by type); texture indices
        count within this scene's maps.
      prisms: the same geoms as vertical prisms (walls, objects) with indices into ``geoms``.
      maps: world maps (M, Hm, Wm, 4) (wall paint and floor indoors; the road on Duckietown).
      occupied: (Hg, Wg) bool walls, unknown space and furniture (padding: True).
      free: (Hg, Wg) bool the robot centre's free space, main component (padding: False).
      origin: (2,) world (x, y) of the grid's corner, metres.
      cell: () grid cell size, metres.
      contacts: the contact table of the physics slots.
      goals: the goal pool and its geodesic fields.
    """

    geoms: Geoms
    prisms: PrismScene
    maps: WorldMaps
    occupied: jax.Array  # (Hg, Wg)
    free: jax.Array  # (Hg, Wg)
    origin: jax.Array  # (2,)
    cell: jax.Array  # ()
    contacts: ContactTable
    goals: GoalTable

    @property
    def num_scenes(self) -> int:
        """S, the leading axis of stacked arrays."""
        return int(self.cell.shape[0])


@dataclasses.dataclass
class Appearance:
    """A scene's own appearance in place of the indoor default (Duckietown's road and labels).

    Per-geom arrays cover the scene's geom slots in model order (``Layout.num_scene_geoms``:
    floor, ceiling, boxes, cylinders); None keeps the default.

    Attributes:
      label, texture, pattern: (n,) int32 class, map index (-1: own colour), pattern code.
      visible: (n,) bool.
      maps: (M, Hm, Wm, 4) uint8 world maps; maps_label: (M, Hm, Wm) int32 or None.
      maps_origin: (2,) corner of map texel (0, 0), metres; maps_cell: texel size, metres;
      maps_offset: how far back along the ray maps are sampled, metres.
    """

    label: np.ndarray | None = None
    texture: np.ndarray | None = None
    pattern: np.ndarray | None = None
    visible: np.ndarray | None = None
    maps: np.ndarray | None = None
    maps_label: np.ndarray | None = None
    maps_origin: tuple[float, float] | None = None
    maps_cell: float | None = None
    maps_offset: float = 0.0


@dataclasses.dataclass(frozen=True)
class StackConfig:
    """How scenes become arrays (static).

    Attributes:
      robot: the robot's build (its radius shrinks the free space; its height bounds contacts).
      grid_shape: pad the grids to this (H, W); None: the largest scene's.
      goal_pool: P, goals per scene with a geodesic field each.
      contact_cell: cell size of the contact tables, metres.
      max_travel: the farthest one action moves the robot, metres (the tables' reach).
      seed: seed of the goal pools (each scene adds its index).
    """

    robot: RobotSpec = RobotSpec()
    grid_shape: tuple[int, int] | None = None
    goal_pool: int = 64
    contact_cell: float = 0.25
    max_travel: float = 0.3
    seed: int = 0

    def __post_init__(self):
        if self.goal_pool < 1 or self.contact_cell <= 0 or self.max_travel <= 0:
            raise ValueError("goal_pool, contact_cell and max_travel must be positive")


def _geoms(scene: Scene, layout: Layout, robot: RobotSpec, look: Appearance | None):
    """(Geoms (numpy-backed), wall mask (G,) in Geoms order) of one scene."""
    mm = mujoco.MjModel.from_xml_string(scene_xml(scene, robot, layout))
    md = mujoco.MjData(mm)
    mujoco.mj_kinematics(mm, md)
    n = layout.num_scene_geoms
    side = scene_appearance(scene, layout)
    if look is not None:
        for key in ("label", "texture", "pattern"):
            if getattr(look, key) is not None:
                side[key] = np.asarray(getattr(look, key), np.int32)
    if look is not None and look.visible is not None:
        mm.geom_rgba[:n, 3] = np.asarray(look.visible, np.float32)

    def full(a, fill):  # side arrays cover the whole model (the robot's geoms too)
        out = np.full((mm.ngeom,) + a.shape[1:], fill, a.dtype)
        out[:n] = a
        return out

    geoms = geoms_from_model(
        mm,
        md,
        np.arange(n),
        rgb2=full(side["rgb2"], 0.0),
        pattern=full(side["pattern"], 0),
        pattern_scale=full(side["pattern_scale"], 1.0),
        texture=full(side["texture"], -1),
        label=full(side["label"], 0),
    )
    order = np.asarray(geoms.model_id)
    walls = (order >= FIRST_BOX_GEOM) & (order < FIRST_BOX_GEOM + scene.num_wall_boxes)
    return geoms, walls


def _pad(a: np.ndarray, shape: Sequence[int], fill) -> np.ndarray:
    out = np.full(tuple(shape), fill, a.dtype)
    out[tuple(slice(0, s) for s in a.shape)] = a
    return out


def stack_scenes(
    scenes: Sequence[Scene],
    config: StackConfig = StackConfig(),
    appearance: Sequence[Appearance] | None = None,
) -> tuple[SceneArrays, tuple[int, int]]:
    """Stacks scenes into one SceneArrays (leading axis S) for one world.

    Returns:
      (arrays, (box slots, cylinder slots)): the slots the physics model needs for the stack.

    Raises:
      ValueError: naming a scene that does not fit ``config.grid_shape`` or has no free space.
    """
    scenes = list(scenes)
    if not scenes:
        raise ValueError("stack_scenes needs at least one scene")
    looks = list(appearance) if appearance is not None else [None] * len(scenes)
    if len(looks) != len(scenes):
        raise ValueError(f"{len(looks)} appearances for {len(scenes)} scenes")
    layout = Layout.fit(scenes)
    grid = config.grid_shape or (
        max(s.plan.shape[0] for s in scenes),
        max(s.plan.shape[1] for s in scenes),
    )
    for s in scenes:
        if s.plan.shape[0] > grid[0] or s.plan.shape[1] > grid[1]:
            raise ValueError(f"{s.name}: grid {s.plan.shape} exceeds the stack's {grid}")
    robot = config.robot
    reach = robot.radius + config.max_travel
    height = 2 * robot.radius
    built = [_geoms(s, layout, robot, look) for s, look in zip(scenes, looks, strict=True)]
    natural = [prism_scene(g, w) for g, w in built]
    pad_walls = max(p.walls.count for p in natural)
    pad_objects = max(p.objects.count for p in natural)
    prisms = [prism_scene(g, w, pad_walls, pad_objects) for g, w in built]
    contact_shape = tuple(
        max(math.ceil(s.plan.shape[i] * s.plan.resolution / config.contact_cell) for s in scenes)
        for i in (0, 1)
    )
    reachable = [
        reachable_prisms(
            p, np.asarray(s.plan.origin), contact_shape, config.contact_cell, reach, height
        )
        for p, s in zip(prisms, scenes, strict=True)
    ]
    box_slots = max(max(map(len, b), default=0) for b, _ in reachable)
    cyl_slots = max(max(map(len, c), default=0) for _, c in reachable)

    items = []
    free_lists = []
    for i, (scene, look) in enumerate(zip(scenes, looks, strict=True)):
        plan = scene.plan
        try:
            free = robot_free_space(plan.free & ~scene.occupied, plan.resolution, robot.radius)
        except ValueError as e:
            raise ValueError(f"{scene.name}: {e}") from None
        free = _pad(free, grid, False)
        free_lists.append(np.flatnonzero(free).astype(np.int32))
        cells = pool_cells(free, config.goal_pool, config.seed + i)
        field = geodesic_fields(free, cells, plan.resolution)
        boxes, cylinders = reachable[i]
        contacts = ContactTable(
            box=pack_slots(boxes, contact_shape, box_slots),
            cylinder=pack_slots(cylinders, contact_shape, cyl_slots),
            origin=np.asarray(plan.origin, np.float32),
            cell=np.float32(config.contact_cell),
        )
        if look is not None and look.maps is not None:
            maps = WorldMaps(
                rgbp=np.asarray(look.maps, np.uint8),
                origin=np.asarray(look.maps_origin, np.float32),
                cell=np.float32(look.maps_cell),
                offset=np.float32(look.maps_offset),
                label=None if look.maps_label is None else np.asarray(look.maps_label, np.int32),
            )
        else:
            maps = WorldMaps(
                rgbp=np.asarray(scene.maps, np.uint8),
                origin=np.asarray(plan.origin, np.float32),
                cell=np.float32(plan.resolution),
                offset=np.float32(0.05),
            )
        items.append(
            dict(
                geoms=built[i][0],
                prisms=prisms[i],
                maps=maps,
                occupied=_pad(scene.occupied, grid, True),
                free=free,
                origin=np.asarray(plan.origin, np.float32),
                cell=np.float32(plan.resolution),
                contacts=contacts,
                field=field,
                cells=cells,
            )
        )
    num_free = max(len(f) for f in free_lists)
    map_shape = tuple(max(it["maps"].rgbp.shape[k] for it in items) for k in range(3))
    labelled = [it["maps"].label is not None for it in items]
    if any(labelled) and not all(labelled):
        raise ValueError("either every scene of a stack has map labels or none has")
    arrays = []
    for it, frees in zip(items, free_lists, strict=True):
        maps = it["maps"]
        maps = maps.replace(
            rgbp=_pad(maps.rgbp, map_shape + (4,), 0),
            label=None if maps.label is None else _pad(maps.label, map_shape, -1),
        )
        arrays.append(
            SceneArrays(
                geoms=it["geoms"],
                prisms=it["prisms"],
                maps=maps,
                occupied=it["occupied"],
                free=it["free"],
                origin=it["origin"],
                cell=it["cell"],
                contacts=it["contacts"],
                goals=GoalTable(
                    cells=it["cells"],
                    field=it["field"],
                    free_cells=np.resize(frees, num_free),
                    num_free=np.int32(len(frees)),
                    nearest_free=nearest_free_cells(it["free"]),
                ),
            )
        )
    stacked = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *arrays)
    return stacked, (box_slots, cyl_slots)


def scene_view(scenes: SceneArrays, scene: jax.Array, lighting: Lighting) -> RenderScene:
    """The general renderer's view of scene ``scene`` of a stack.

    The geoms (small) are read at the scene index; the maps are not copied: every scene's maps
    stay in one (S * M, Hm, Wm, 4) table and the geoms' texture indices are offset into it.
    """
    geoms = jax.tree.map(lambda x: x[scene], scenes.geoms)
    num_maps = scenes.maps.rgbp.shape[1]
    texture = jnp.where(geoms.texture >= 0, geoms.texture + scene * num_maps, -1)
    maps = scenes.maps
    flat = lambda a: None if a is None else a.reshape((-1,) + a.shape[2:])  # noqa: E731
    view = WorldMaps(
        rgbp=flat(maps.rgbp),
        origin=maps.origin[scene],
        cell=maps.cell[scene],
        offset=maps.offset[scene],
        label=flat(maps.label),
    )
    return RenderScene(geoms=geoms.replace(texture=texture), maps=view, lighting=lighting)


def prisms_of(scenes: SceneArrays, scene: jax.Array) -> PrismScene:
    """The prisms of scene ``scene`` of a stack (small: tens of numbers per wall)."""
    return jax.tree.map(lambda x: x[scene], scenes.prisms)
