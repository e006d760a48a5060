"""What the ray caster sees: padded geoms grouped by type, world-aligned colour maps, lights.

The geometry is read from a MuJoCo model and its data (``geom_xpos``, ``geom_xmat``,
``geom_size``, ``geom_rgba``), so the renderer and the physics never disagree about where a wall
is. Appearance that MuJoCo's model cannot hold (a second colour, a procedural pattern, a lookup
into a world-aligned colour map, a class label) comes in per-geom side arrays.

Geom type codes are MuJoCo's ``mjtGeom`` values. The geoms are sorted by type and the layout
(type, start, stop) is static, so scenes with the same padded layout can be stacked and vmapped.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

PLANE, SPHERE, CAPSULE, CYLINDER, BOX = 0, 2, 3, 5, 6
SUPPORTED_TYPES = (PLANE, SPHERE, CAPSULE, CYLINDER, BOX)
TYPE_NAMES = {
    PLANE: "plane",
    SPHERE: "sphere",
    CAPSULE: "capsule",
    CYLINDER: "cylinder",
    BOX: "box",
}

# Procedural patterns, mixing ``rgb`` and ``rgb2`` by a function of the hit point (metres).
PATTERN_NONE = 0  # plain colour
PATTERN_CHECKER = 1  # 3-D checker of period ``pattern_scale``
PATTERN_HBANDS = 2  # horizontal bands of height ``pattern_scale``
PATTERN_VSTRIPES = 3  # vertical stripes of width ``pattern_scale`` (along x + y)
PATTERN_WAINSCOT = 4  # ``rgb2`` below height ``pattern_scale``, ``rgb`` above
NUM_PATTERNS = 5


@struct.dataclass
class Geoms:
    """The renderable geoms of one scene, sorted by type.

    Attributes:
      pos: (G, 3) centre in world coordinates, metres.
      mat: (G, 3, 3) rotation, local to world (MuJoCo's ``geom_xmat`` reshaped).
      size: (G, 3) MuJoCo's ``geom_size`` (half extents for boxes; radius, half height ...).
      rgb: (G, 3) float32 in [0, 1], main colour.
      rgb2: (G, 3) float32 in [0, 1], second colour of the pattern.
      pattern: (G,) int32 pattern code (``PATTERN_*``).
      pattern_scale: (G,) float32 pattern period, metres.
      texture: (G,) int32 index into ``WorldMaps.rgbp``, or -1 for the geom's own colours.
      visible: (G,) bool; invisible geoms (padding) are never hit.
      label: (G,) int32 class id for segmentation.
      model_id: (G,) int32 the geom's id in the MuJoCo model (for oracles), -1 for none.
      layout: static ((type, start, stop), ...) slices of the type groups.
    """

    pos: jax.Array  # (G, 3)
    mat: jax.Array  # (G, 3, 3)
    size: jax.Array  # (G, 3)
    rgb: jax.Array  # (G, 3)
    rgb2: jax.Array  # (G, 3)
    pattern: jax.Array  # (G,)
    pattern_scale: jax.Array  # (G,)
    texture: jax.Array  # (G,)
    visible: jax.Array  # (G,)
    label: jax.Array  # (G,)
    model_id: jax.Array  # (G,)
    layout: tuple[tuple[int, int, int], ...] = struct.field(pytree_node=False, default=())

    @property
    def num_geoms(self) -> int:
        return int(self.pos.shape[-2])


@struct.dataclass
class WorldMaps:
    """World-aligned colour maps in the xy plane, sampled at hit points (nearest cell).

    A wall geom that samples its map slightly in front of the hit point (back along the ray) takes
    the colour of the room it faces, so one merged wall box can be painted differently on its
    two sides.

    Attributes:
      rgbp: (M, Hm, Wm, 4) uint8 colour and pattern code per cell; row 0 at ``origin`` y.
      origin: (2,) float32 world (x, y) of the corner of cell (0, 0), metres.
      cell: () float32 cell size, metres.
      offset: () float32 how far back along the ray maps are sampled, metres.
      label: optional (M, Hm, Wm) int32 class label per cell; where it is >= 0 it replaces the
        geom's label for pixels that see a textured geom (painted road lines), None for none.
    """

    rgbp: jax.Array  # (M, Hm, Wm, 4)
    origin: jax.Array  # (2,)
    cell: jax.Array  # ()
    offset: jax.Array  # ()
    label: jax.Array | None = None  # (M, Hm, Wm)


@struct.dataclass
class Lighting:
    """Directional lights with Lambert shading.

    Attributes:
      direction: (L, 3) unit vectors along which the light travels (world frame).
      diffuse: (L, 3) colour and intensity of each light.
      ambient: (3,) ambient light.
    """

    direction: jax.Array  # (L, 3)
    diffuse: jax.Array  # (L, 3)
    ambient: jax.Array  # (3,)


@struct.dataclass
class RenderScene:
    """Everything the renderer reads: geoms, optional world maps, lights."""

    geoms: Geoms
    maps: WorldMaps
    lighting: Lighting


def default_lighting() -> Lighting:
    """Two lights from above (a key light and a fill light of another direction) and ambient."""
    direction = np.array([[0.6, 0.35, -0.7], [-0.5, -0.7, -0.5]], np.float32)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return Lighting(
        direction=jnp.asarray(direction),
        diffuse=jnp.asarray(np.array([[0.5, 0.5, 0.47], [0.3, 0.3, 0.33]], np.float32)),
        ambient=jnp.asarray(np.full(3, 0.45, np.float32)),
    )


def empty_maps() -> WorldMaps:
    """A single 1x1 map, for scenes whose geoms use only their own colours."""
    return WorldMaps(
        rgbp=jnp.zeros((1, 1, 1, 4), jnp.uint8),
        origin=jnp.zeros(2, jnp.float32),
        cell=jnp.float32(1.0),
        offset=jnp.float32(0.0),
    )


def geom_layout(geom_type: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, tuple]:
    """Orders ``ids`` by type and returns (sorted ids, static layout)."""
    types = np.asarray(geom_type)[ids]
    bad = sorted({int(t) for t in types} - set(SUPPORTED_TYPES))
    if bad:
        raise ValueError(
            f"geom types {bad} are not supported by the renderer "
            f"(supported: {[TYPE_NAMES[t] for t in SUPPORTED_TYPES]})"
        )
    order = np.argsort(types, kind="stable")
    ids, types = np.asarray(ids)[order], types[order]
    layout = []
    for t in SUPPORTED_TYPES:
        (where,) = np.nonzero(types == t)
        if where.size:
            layout.append((int(t), int(where[0]), int(where[-1]) + 1))
    return ids, tuple(layout)


def geoms_from_model(
    model,
    data,
    ids: Sequence[int] | np.ndarray,
    *,
    rgb2: np.ndarray | None = None,
    pattern: np.ndarray | None = None,
    pattern_scale: np.ndarray | None = None,
    texture: np.ndarray | None = None,
    label: np.ndarray | None = None,
) -> Geoms:
    """Gathers geoms ``ids`` from an MJX (or MuJoCo) model and data.

    Args:
      model: ``mjx.Model`` or ``mujoco.MjModel``; ``geom_type`` must be static (numpy).
      data: ``mjx.Data`` or ``mujoco.MjData`` after kinematics (``geom_xpos``, ``geom_xmat``).
      ids: the model geom ids to render (static).
      rgb2, pattern, pattern_scale, texture, label: optional per-model-geom side arrays
        (ngeom, ...) of appearance; defaults are plain colours, no texture, label = geom id.

    Returns:
      The geoms sorted by type. Geoms with alpha 0 are invisible, as in ``mjx.ray``.
    """
    ids, layout = geom_layout(np.asarray(model.geom_type), np.asarray(ids, np.int64))
    ngeom = int(np.asarray(model.geom_type).shape[0])
    xnp = jnp if isinstance(data.geom_xpos, jax.Array) else np
    rgba = xnp.asarray(model.geom_rgba)[ids]

    def side(arr, default, dtype):
        if arr is None:
            return jnp.asarray(np.broadcast_to(default, (len(ids),) + np.shape(default)), dtype)
        arr = np.asarray(arr)
        if arr.shape[0] != ngeom:
            raise ValueError(f"appearance array has {arr.shape[0]} rows, the model {ngeom} geoms")
        return jnp.asarray(arr[ids], dtype)

    return Geoms(
        pos=jnp.asarray(xnp.asarray(data.geom_xpos)[ids], jnp.float32),
        mat=jnp.asarray(xnp.asarray(data.geom_xmat)[ids].reshape(-1, 3, 3), jnp.float32),
        size=jnp.asarray(xnp.asarray(model.geom_size)[ids], jnp.float32),
        rgb=jnp.asarray(rgba[:, :3], jnp.float32),
        rgb2=side(rgb2, 0.0, jnp.float32) if rgb2 is not None else jnp.asarray(rgba[:, :3] * 0.8),
        pattern=side(pattern, 0, jnp.int32),
        pattern_scale=side(pattern_scale, 1.0, jnp.float32),
        texture=side(texture, -1, jnp.int32),
        visible=jnp.asarray(rgba[:, 3] > 0),
        label=side(label, 0, jnp.int32) if label is not None else jnp.asarray(ids, jnp.int32),
        model_id=jnp.asarray(ids, jnp.int32),
        layout=layout,
    )
