"""A Duckietown map as arrays: the tile grid, the floor tags, the objects' geoms and footprints.

``Town`` holds everything the camera and the closed-loop evaluation read, padded to a static
``TownShape`` so that towns of different maps stack along a leading axis (``stack_towns``) and
one compiled program serves them all (vmap over maps). Shapes below are for one town.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sims.duckietown.maps import TileMap
from sims.duckietown.road import floor_tags, tile_grid
from sims.duckietown.scene import Footprints, footprints_of, placed_parts
from sims.render.geoms import BOX, CYLINDER, SPHERE, Geoms

SHAPE_TYPES = {"sphere": SPHERE, "cylinder": CYLINDER, "box": BOX}
TYPE_ORDER = ("sphere", "cylinder", "box")  # the renderer's type order (SUPPORTED_TYPES)


@dataclasses.dataclass(frozen=True)
class TownShape:
    """Static sizes a town is padded to (every field >= 1).

    Attributes:
      grid: (Rg, Cg) tile grid including the one-tile border.
      spheres, cylinders, boxes: geom slots per type.
      footprints: object footprint slots.
      tags: floor tag slots; tags_per_tile: tag indices per tile.
    """

    grid: tuple[int, int]
    spheres: int = 1
    cylinders: int = 1
    boxes: int = 1
    footprints: int = 1
    tags: int = 1
    tags_per_tile: int = 1

    @staticmethod
    def fit(tmaps: Sequence[TileMap]) -> TownShape:
        """The smallest shape that holds every map of ``tmaps``."""
        counts = [_counts(t) for t in tmaps]
        return TownShape(
            grid=(max(t.shape[0] for t in tmaps) + 2, max(t.shape[1] for t in tmaps) + 2),
            **{k: max([1] + [c[k] for c in counts]) for k in counts[0]},
        )


def _counts(tmap: TileMap) -> dict:
    n = {"sphere": 0, "cylinder": 0, "box": 0}
    for obj in tmap.objects:
        for part in placed_parts(obj)[0]:
            n[part.shape] += 1
    grid = (tmap.shape[0] + 2, tmap.shape[1] + 2)
    _, tile_tags = floor_tags(tmap, grid)
    return {
        "spheres": n["sphere"],
        "cylinders": n["cylinder"],
        "boxes": n["box"],
        "footprints": len(footprints_of(tmap).label),
        "tags": sum(o.family == "floor_tag" for o in tmap.objects),
        "tags_per_tile": tile_tags.shape[-1],
    }


@struct.dataclass
class Town:
    """One map's arrays (``[j, i]`` grids: j the row from the south, i the column, + 1 border).

    Attributes:
      kind: (Rg, Cg) int32 tile kind codes (``road.KIND_CODES``).
      heading: (Rg, Cg) int32 orientation (N E S W = 0..3).
      opens: (Rg, Cg, 4) bool road openings towards N, E, S, W.
      tile_size: () float32 metres.
      extent: (2,) float32 map width (x) and height (y), metres.
      tag_pose: (T, 3) floor tag (x, y, yaw); tag_size: (T,) metres; tag_id: (T,) int32.
      tile_tags: (Rg, Cg, K) int32 tag indices per tile, -1 for none.
      geoms: the objects' shapes for the ray caster (padding invisible).
      foot_centre, foot_half: (O, 2) footprints (rounded rectangles), metres.
      foot_yaw, foot_round, foot_height: (O,) radians, metres, metres.
      foot_label: (O,) int32 class; foot_valid: (O,) bool (padding False).
    """

    kind: jax.Array
    heading: jax.Array
    opens: jax.Array
    tile_size: jax.Array
    extent: jax.Array
    tag_pose: jax.Array
    tag_size: jax.Array
    tag_id: jax.Array
    tile_tags: jax.Array
    geoms: Geoms
    foot_centre: jax.Array
    foot_half: jax.Array
    foot_yaw: jax.Array
    foot_round: jax.Array
    foot_height: jax.Array
    foot_label: jax.Array
    foot_valid: jax.Array

    @property
    def grid(self):
        return self.kind, self.heading, self.opens

    @property
    def tags(self):
        return (self.tag_pose, self.tag_size, self.tag_id), self.tile_tags


def _geoms(tmap: TileMap, shape: TownShape) -> Geoms:
    slots = {"sphere": shape.spheres, "cylinder": shape.cylinders, "box": shape.boxes}
    rows = {t: [] for t in TYPE_ORDER}
    for obj in tmap.objects:
        parts, label, _ = placed_parts(obj)
        for p in parts:
            rows[p.shape].append((p, label, obj.yaw))
    pos, mat, size, rgb, rgb2, pattern, scale, visible, label = ([] for _ in range(9))
    layout, start = [], 0
    for t in TYPE_ORDER:
        if len(rows[t]) > slots[t]:
            raise ValueError(f"{tmap.name}: {len(rows[t])} {t}s exceed the shape's {slots[t]}")
        for k in range(slots[t]):
            if k < len(rows[t]):
                p, lab, yaw = rows[t][k]
                c, s = math.cos(yaw), math.sin(yaw)
                pos.append(p.pos)
                mat.append([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                size.append(p.size)
                rgb.append(p.rgb)
                rgb2.append(p.rgb2)
                pattern.append(p.pattern)
                scale.append(p.pattern_scale)
                visible.append(True)
                label.append(lab)
            else:  # padding: tiny, invisible, far below the floor
                pos.append((0.0, 0.0, -100.0))
                mat.append(np.eye(3))
                size.append((1e-3, 1e-3, 1e-3))
                rgb.append((0.0, 0.0, 0.0))
                rgb2.append((0.0, 0.0, 0.0))
                pattern.append(0)
                scale.append(1.0)
                visible.append(False)
                label.append(0)
        layout.append((SHAPE_TYPES[t], start, start + slots[t]))
        start += slots[t]
    f32 = lambda a: jnp.asarray(np.asarray(a, np.float32))  # noqa: E731
    return Geoms(
        pos=f32(pos),
        mat=f32(mat),
        size=f32(size),
        rgb=f32(rgb),
        rgb2=f32(rgb2),
        pattern=jnp.asarray(np.asarray(pattern, np.int32)),
        pattern_scale=f32(scale),
        texture=jnp.full((start,), -1, jnp.int32),
        visible=jnp.asarray(np.asarray(visible, bool)),
        label=jnp.asarray(np.asarray(label, np.int32)),
        model_id=jnp.full((start,), -1, jnp.int32),
        layout=tuple(layout),
    )


def _pad(a: np.ndarray, n: int, fill=0) -> np.ndarray:
    out = np.full((n,) + a.shape[1:], fill, a.dtype)
    out[: len(a)] = a
    return out


def build_town(tmap: TileMap, shape: TownShape | None = None) -> Town:
    """The arrays of ``tmap``, padded to ``shape`` (None: the map's own smallest shape)."""
    shape = shape or TownShape.fit([tmap])
    kind, heading, opens = tile_grid(tmap, shape.grid)
    (tag_pose, tag_size, tag_id), tile_tags = floor_tags(
        tmap, shape.grid, shape.tags, shape.tags_per_tile
    )
    if tile_tags.shape[-1] > shape.tags_per_tile or len(tag_id) > shape.tags:
        raise ValueError(f"{tmap.name}: its floor tags exceed the shape {shape}")
    fp: Footprints = footprints_of(tmap)
    n = shape.footprints
    if len(fp.label) > n:
        raise ValueError(f"{tmap.name}: {len(fp.label)} objects exceed the shape's {n}")
    width, height = tmap.extent
    return Town(
        kind=jnp.asarray(kind),
        heading=jnp.asarray(heading),
        opens=jnp.asarray(opens),
        tile_size=jnp.float32(tmap.tile_size),
        extent=jnp.asarray([width, height], jnp.float32),
        tag_pose=jnp.asarray(tag_pose),
        tag_size=jnp.asarray(tag_size),
        tag_id=jnp.asarray(tag_id),
        tile_tags=jnp.asarray(tile_tags),
        geoms=_geoms(tmap, shape),
        foot_centre=jnp.asarray(_pad(fp.centre, n, 1e4)),
        foot_half=jnp.asarray(_pad(fp.half, n)),
        foot_yaw=jnp.asarray(_pad(fp.yaw, n)),
        foot_round=jnp.asarray(_pad(fp.round, n)),
        foot_height=jnp.asarray(_pad(fp.height, n)),
        foot_label=jnp.asarray(_pad(fp.label, n)),
        foot_valid=jnp.asarray(_pad(np.ones(len(fp.label), bool), n, False)),
    )


def stack_towns(tmaps: Sequence[TileMap]) -> Town:
    """The towns of ``tmaps`` padded to one shape and stacked: every array gets a leading
    (num_maps,) axis."""
    shape = TownShape.fit(tmaps)
    towns = [build_town(t, shape) for t in tmaps]
    return jax.tree.map(lambda *a: jnp.stack(a), *towns)
