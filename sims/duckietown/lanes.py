"""A loop map's two lanes for the MJX world (``env.py``), in terms of ``routes``.

``lane_geometry`` gives the outer (counter-clockwise) and inner (clockwise) routes of a map
without intersections; ``lane_pose(geo, progress, direction, lateral)`` puts a robot on one,
with ``progress`` measured along the outer lane in tiles (the inner lane's tile ``k`` is the
outer lane's ``n - 1 - k``), ``direction`` +1 for the outer lane and -1 for the inner one. Maps
with intersections have routes instead (``routes.default_routes``) and raise MapError here.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from sims.duckietown.maps import MapError, TileMap
from sims.duckietown.road import RoadSpec
from sims.duckietown.routes import LaneWidths, Route, build_route, default_routes, route_pose


@struct.dataclass
class LaneGeometry:
    """The two lanes of a loop.

    Attributes:
      outer, inner: the routes (inner = outer reversed).
      widths: the lane widths.
      num_tiles: tiles of the loop (static).
      tile_size: metres (static).
    """

    outer: Route
    inner: Route
    widths: LaneWidths
    num_tiles: int = struct.field(pytree_node=False, default=0)
    tile_size: float = struct.field(pytree_node=False, default=0.585)


def lane_geometry(tmap: TileMap, road: RoadSpec | None = None) -> LaneGeometry:
    """The loop's lanes (raises MapError for maps with intersections or without a loop)."""
    road = road or RoadSpec()
    if tmap.has_intersections:
        raise MapError(
            f"{tmap.name}: has intersections; its lanes are routes (routes.default_routes)"
        )
    lanes = default_routes(tmap)
    outer = build_route(tmap, lanes["outer"], road=road)
    inner = build_route(tmap, lanes["inner"], road=road)
    return LaneGeometry(
        outer=outer,
        inner=inner,
        widths=LaneWidths.of(tmap.tile_size, road),
        num_tiles=len(lanes["outer"]),
        tile_size=tmap.tile_size,
    )


def lane_pose(
    geo: LaneGeometry, progress: jax.Array, direction: jax.Array, lateral: jax.Array = 0.0
) -> jax.Array:
    """(3,) pose (x, y, yaw) on a lane centre at outer-lane position ``progress`` (tiles),
    ``direction`` +1 (outer) / -1 (inner), ``lateral`` metres left of the lane centre."""
    n = geo.num_tiles
    p = jnp.mod(jnp.asarray(progress, jnp.float32), n)
    outer = route_pose(geo.outer, p, geo.widths, lateral)
    inner = route_pose(geo.inner, n - p, geo.widths, lateral)
    return jnp.where(jnp.asarray(direction) > 0, outer, inner)
