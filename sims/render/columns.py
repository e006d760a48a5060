"""A ray caster specialised to scenes of vertical prisms seen by horizontal cameras.

Indoor scenes are floor plans extruded into walls: every geom is a vertical prism (a box turned
only about z, or an upright cylinder) between a floor plane and a ceiling plane. For a camera
whose up axis is the world's z (no pitch, no roll) all pixels of one image column share one ray
in the xy plane, so the 2-D footprint intersections are computed once per column and each pixel
only solves a 1-D height test. Walls stand from the floor to a common top, so the first wall
along a column's 2-D ray is the only wall any pixel of that column can see: walls cost O(walls)
per column, furniture and other objects O(objects) per pixel.

The hits are those of the general caster (``cast_rays``) on the same geoms, index for index (see
``tests/test_render.py``); points and normals come out of the 2-D geometry directly, and
:func:`render_columns` shades them with the general renderer's ``shade_surface``, so the
images agree with ``render`` up to float rounding. Everything is elementwise over (rows,
columns, prisms) and reduced over prisms, so XLA fuses a camera into a few kernels.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sims.render.camera import Frame, RenderConfig, frame_from_colour, shade_surface
from sims.render.geoms import BOX, CYLINDER, PLANE, Geoms, RenderScene
from sims.render.raycast import RayHits

_EPS = 1e-12


@struct.dataclass
class Prisms:
    """Vertical prisms: boxes turned about z and upright cylinders, padded to a fixed count.

    Attributes:
      centre: (N, 2) footprint centre, metres.
      half: (N, 2) half extents along the box's own x and y; (radius, radius) for cylinders.
      axis: (N, 2) (cos yaw, sin yaw) of the box's x axis.
      z: (N, 2) bottom and top heights, metres.
      round: (N,) bool, cylinder (else box).
      index: (N,) int32 the geom's index in the ``Geoms`` order; -1 for padding (never hit).
    """

    centre: jax.Array  # (N, 2)
    half: jax.Array  # (N, 2)
    axis: jax.Array  # (N, 2)
    z: jax.Array  # (N, 2)
    round: jax.Array  # (N,)
    index: jax.Array  # (N,)

    @property
    def count(self) -> int:
        return int(self.index.shape[-1])


@struct.dataclass
class PrismScene:
    """A scene of vertical prisms between a floor and a ceiling.

    Attributes:
      walls: prisms standing from ``floor_z`` to ``wall_top``; the first along a column hides
        every wall behind it.
      objects: every other prism (furniture, road objects).
      floor: () int32 the floor plane's index in ``Geoms`` (-1: none); seen from above.
      floor_z: () its height, metres.
      ceiling: () int32 the ceiling plane's index (-1: none); seen from below.
      ceiling_z: () its height, metres.
      wall_top: () height of the wall tops, metres.
    """

    walls: Prisms
    objects: Prisms
    floor: jax.Array  # ()
    floor_z: jax.Array  # ()
    ceiling: jax.Array  # ()
    ceiling_z: jax.Array  # ()
    wall_top: jax.Array  # ()


def _safe(x):
    return jnp.where(jnp.abs(x) < _EPS, jnp.where(x < 0, -_EPS, _EPS), x)


def footprint_span(p: Prisms, origin: jax.Array, dirs: jax.Array):
    """Where 2-D rays cross the prisms' footprints.

    Args:
      p: N prisms.
      origin: (2,) ray origin in the xy plane, metres.
      dirs: (R, 2) ray directions (any length: the span is in units of it).

    Returns:
      (enter, leave): (R, N) ray parameters of entry and exit (enter > leave: missed; padding
      prisms never cross).
    """
    rel = origin[None] - p.centre  # (N, 2)
    c, s = p.axis[:, 0], p.axis[:, 1]
    # box frame: x' = c x + s y, y' = -s x + c y
    ox, oy = c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]  # (N,)
    dx = dirs[:, None, 0] * c[None] + dirs[:, None, 1] * s[None]  # (R, N)
    dy = -dirs[:, None, 0] * s[None] + dirs[:, None, 1] * c[None]
    hx, hy = p.half[None, :, 0], p.half[None, :, 1]
    sx, sy = _safe(dx), _safe(dy)
    tx1, tx2 = (-hx - ox[None]) / sx, (hx - ox[None]) / sx
    ty1, ty2 = (-hy - oy[None]) / sy, (hy - oy[None]) / sy
    box_in = jnp.maximum(jnp.minimum(tx1, tx2), jnp.minimum(ty1, ty2))
    box_out = jnp.minimum(jnp.maximum(tx1, tx2), jnp.maximum(ty1, ty2))
    # circle of radius hx: |o + t d|^2 = r^2
    a = dx * dx + dy * dy
    b = dx * ox[None] + dy * oy[None]
    cc = ox[None] ** 2 + oy[None] ** 2 - hx**2
    det = b * b - a * cc
    root = jnp.sqrt(jnp.maximum(det, 0.0))
    a = _safe(a)
    round_ok = det >= 1e-15
    cyl_in = jnp.where(round_ok, (-b - root) / a, jnp.inf)
    cyl_out = jnp.where(round_ok, (-b + root) / a, -jnp.inf)
    is_round = p.round[None]
    enter = jnp.where(is_round, cyl_in, box_in)
    leave = jnp.where(is_round, cyl_out, box_out)
    valid = (p.index >= 0)[None]
    return jnp.where(valid, enter, jnp.inf), jnp.where(valid, leave, -jnp.inf)


def _first(enter, leave):
    """Ray parameter of the first surface: the entry, or the exit for a ray starting inside."""
    hit = (enter <= leave) & (leave >= 0)
    return jnp.where(hit, jnp.where(enter >= 0, enter, leave), jnp.inf)


def _closest(t: jax.Array, index: jax.Array, axis: int):
    """(min t, its index) along ``axis``; ties go to the lower index, as in ``cast_rays``."""
    index = jnp.broadcast_to(index, t.shape)
    fill = jnp.iinfo(jnp.int32).max

    def pick(x, y):
        take_y = (y[0] < x[0]) | ((y[0] == x[0]) & (y[1] < x[1]))
        return jnp.where(take_y, y[0], x[0]), jnp.where(take_y, y[1], x[1])

    return jax.lax.reduce((t, index), (jnp.float32(jnp.inf), jnp.int32(fill)), pick, (axis,))


def _nearer(t1, i1, t2, i2):
    take2 = (t2 < t1) | ((t2 == t1) & (i2 < i1))
    return jnp.where(take2, t2, t1), jnp.where(take2, i2, i1)


def _height_span(z: jax.Array, height: jax.Array, slope: jax.Array):
    """(R, N) ray-parameter interval where a ray z(t) = height + slope t is inside [z0, z1]."""
    lo = (z[None, :, 0] - height) / _safe(slope)
    hi = (z[None, :, 1] - height) / _safe(slope)
    flat = jnp.abs(slope) < 1e-15
    inside = (z[None, :, 0] <= height) & (height <= z[None, :, 1])
    enter = jnp.where(flat, jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(lo, hi))
    leave = jnp.where(flat, jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(lo, hi))
    return enter, leave


def column_directions(config: RenderConfig) -> tuple[np.ndarray, np.ndarray]:
    """(u (W,), v (H,)): tangents of each column's and row's angle (camera ray (u, v, -1))."""
    tan_x = math.tan(math.radians(config.hfov_deg) / 2)
    tan_y = tan_x * config.height / config.width
    u = (2 * (np.arange(config.width) + 0.5) / config.width - 1) * tan_x
    v = (1 - 2 * (np.arange(config.height) + 0.5) / config.height) * tan_y
    return u.astype(np.float32), v.astype(np.float32)


def horizontal_camera(pos: jax.Array, yaw: jax.Array) -> jax.Array:
    """(3, 3) rotation of a camera looking along ``yaw`` with the world's z as its up axis
    (columns: camera x right, y up, z backward, as MuJoCo's cameras)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    del pos
    return jnp.stack(
        [jnp.stack([s, -c, zero]), jnp.stack([zero, zero, one]), jnp.stack([-c, -s, zero])], axis=1
    )


class ColumnHits(NamedTuple):
    """What a horizontal camera's pixels hit, row-major (R = H * W), ready for shading.

    Attributes:
      dist: (R,) distance along each pixel's unit ray, metres (inf: none).
      index: (R,) geom index in ``Geoms`` order (-1: none).
      point: (R, 3) hit points, metres.
      normal: (R, 3) unit surface normals facing the camera.
      dirs: (R, 3) unit ray directions.
    """

    dist: jax.Array
    index: jax.Array
    point: jax.Array
    normal: jax.Array
    dirs: jax.Array

    @property
    def hits(self) -> RayHits:
        return RayHits(self.dist, self.index)


def _side_normal(p: Prisms, origin: jax.Array, dirs: jax.Array, t: jax.Array) -> jax.Array:
    """(..., 2) unit normals of footprints ``p`` (leaves (..., )) where rays (..., 2) from
    ``origin`` (2,) cross them at ``t`` (...): a box's face by the hit point's largest
    normalised coordinate, as ``hit_normals``; a circle's radius."""
    t = jnp.where(jnp.isfinite(t), t, 0.0)
    origin = origin.reshape((1,) * (dirs.ndim - 1) + (2,))
    rel = origin + t[..., None] * dirs - p.centre
    c, s = p.axis[..., 0], p.axis[..., 1]
    qx, qy = c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]
    on_x = jnp.abs(qx) / jnp.maximum(p.half[..., 0], 1e-9) >= jnp.abs(qy) / jnp.maximum(
        p.half[..., 1], 1e-9
    )
    lx, ly = jnp.where(on_x, jnp.sign(qx), 0.0), jnp.where(on_x, 0.0, jnp.sign(qy))
    box = jnp.stack([c * lx - s * ly, s * lx + c * ly], -1)
    radius = jnp.maximum(jnp.linalg.norm(rel, axis=-1, keepdims=True), 1e-9)
    return jnp.where(p.round[..., None], rel / radius, box)


def _gather(p: Prisms, k: jax.Array) -> Prisms:
    return jax.tree.map(lambda a: a[jnp.maximum(k, 0)], p)


def cast_columns(
    ps: PrismScene, cam_pos: jax.Array, yaw: jax.Array, config: RenderConfig
) -> ColumnHits:
    """The closest hits of a horizontal camera's pixels (like ``cast_rays`` on the camera's
    rays), with their points and normals.

    Args:
      ps: the scene.
      cam_pos: (3,) camera position, metres (below the wall tops, above the floor).
      yaw: () viewing direction about z, radians.
      config: image size, field of view and ``max_dist``.
    """
    u, v = (jnp.asarray(a) for a in column_directions(config))
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    # a pixel's ray is (e_x, e_y, v) per unit of the camera's depth t (columns share e)
    e = jnp.stack([c + u * s, s - u * c], -1)  # (W, 2)
    o2, h = cam_pos[:2], cam_pos[2]
    shape = (config.height, config.width)
    vv = jnp.broadcast_to(v[:, None], shape)
    up = jnp.where(vv > 0, -1.0, 1.0)  # the normal of a horizontal face seen by this pixel

    # walls: the first one along each column, its face normal per column
    w_enter, w_leave = footprint_span(ps.walls, o2, e)  # (W, Nw)
    t_wall, i_wall = _closest(_first(w_enter, w_leave), ps.walls.index[None], axis=1)  # (W,)
    k_wall = jnp.argmax(ps.walls.index[None] == i_wall[:, None], axis=1)
    n_wall = _side_normal(_gather(ps.walls, k_wall), o2, e, t_wall)  # (W, 2)
    z_wall = h + t_wall[None, :] * vv
    wall_seen = jnp.isfinite(t_wall)[None] & (z_wall >= ps.floor_z) & (z_wall <= ps.wall_top)
    t = jnp.where(wall_seen, t_wall[None], jnp.inf)
    idx = jnp.where(wall_seen, i_wall[None], -1)
    nx = jnp.broadcast_to(n_wall[None, :, 0], shape)
    ny = jnp.broadcast_to(n_wall[None, :, 1], shape)
    nz = jnp.zeros(shape)

    # floor and ceiling planes (seen from their front side only, like mjx.ray)
    t_floor = jnp.where((vv <= -1e-15) & (ps.floor >= 0), (ps.floor_z - h) / _safe(vv), jnp.inf)
    t_floor = jnp.where(t_floor >= 0, t_floor, jnp.inf)
    t_ceil = jnp.where((vv >= 1e-15) & (ps.ceiling >= 0), (ps.ceiling_z - h) / _safe(vv), jnp.inf)
    t_ceil = jnp.where(t_ceil >= 0, t_ceil, jnp.inf)
    for t_plane, i_plane in ((t_floor, ps.floor), (t_ceil, ps.ceiling)):
        i_plane = jnp.where(jnp.isfinite(t_plane), i_plane, -1)
        closer = (t_plane < t) | ((t_plane == t) & (i_plane < idx))
        t, idx = jnp.where(closer, t_plane, t), jnp.where(closer, i_plane, idx)
        nx, ny, nz = (
            jnp.where(closer, 0.0, nx),
            jnp.where(closer, 0.0, ny),
            jnp.where(closer, up, nz),
        )

    # objects: the 2-D span per column, the height span per pixel
    if ps.objects.count:
        o_enter, o_leave = footprint_span(ps.objects, o2, e)  # (W, No)
        side = _side_normal(
            jax.tree.map(lambda a: a[None], ps.objects), o2, e[:, None], o_enter
        )  # (W, No, 2)
        z_enter, z_leave = _height_span(ps.objects.z, h, v[:, None])  # (H, No)
        enter = jnp.maximum(o_enter[None], z_enter[:, None])  # (H, W, No)
        leave = jnp.minimum(o_leave[None], z_leave[:, None])
        t_obj = _first(enter, leave)
        through_top = z_enter[:, None] > o_enter[None]  # entered through a horizontal face
        index = jnp.broadcast_to(ps.objects.index[None, None], t_obj.shape)
        zero = jnp.zeros(t_obj.shape)
        onx = jnp.where(through_top, 0.0, side[None, ..., 0] + zero)
        ony = jnp.where(through_top, 0.0, side[None, ..., 1] + zero)
        onz = jnp.where(through_top, up[..., None], 0.0)

        def pick(a, b):
            take_b = (b[0] < a[0]) | ((b[0] == a[0]) & (b[1] < a[1]))
            return tuple(jnp.where(take_b, y, x) for x, y in zip(a, b, strict=True))

        inf, none = jnp.float32(jnp.inf), jnp.int32(jnp.iinfo(jnp.int32).max)
        zeros = (jnp.float32(0),) * 3
        t_o, i_o, ox, oy, oz = jax.lax.reduce(
            (t_obj, index, onx, ony, onz), (inf, none) + zeros, pick, (2,)
        )
        i_o = jnp.where(jnp.isfinite(t_o), i_o, -1)
        closer = (t_o < t) | ((t_o == t) & (i_o < idx))
        t, idx = jnp.where(closer, t_o, t), jnp.where(closer, i_o, idx)
        nx, ny, nz = jnp.where(closer, ox, nx), jnp.where(closer, oy, ny), jnp.where(closer, oz, nz)

    # distance along the unit ray: the depth parameter times |(u, v, -1)|
    norm = jnp.sqrt(1.0 + u[None, :] ** 2 + vv**2)
    dist = t * norm
    hit = (idx >= 0) & (dist <= config.max_dist)
    t = jnp.where(hit, t, 0.0)
    ex, ey = jnp.broadcast_to(e[None, :, 0], shape), jnp.broadcast_to(e[None, :, 1], shape)
    point = jnp.stack([o2[0] + t * ex, o2[1] + t * ey, h + t * vv], -1)
    dirs = jnp.stack([ex, ey, vv], -1) / norm[..., None]
    flat = lambda a: a.reshape((-1,) + a.shape[2:])  # noqa: E731
    return ColumnHits(
        dist=flat(jnp.where(hit, dist, jnp.inf)),
        index=flat(jnp.where(hit, idx, -1)),
        point=flat(point),
        normal=flat(jnp.stack([nx, ny, nz], -1)),
        dirs=flat(dirs),
    )


def render_columns(
    scene: RenderScene, ps: PrismScene, cam_pos: jax.Array, yaw: jax.Array, config: RenderConfig
) -> Frame:
    """Renders one horizontal camera with the general renderer's shading.

    Args:
      scene: the geoms' appearance, maps and lights.
      ps: the same geoms as prisms (``prism_scene``).
      cam_pos: (3,) camera position, metres; yaw: () heading, radians.
      config: static image settings.
    """
    cam_pos = jnp.asarray(cam_pos, jnp.float32)
    ch = cast_columns(ps, cam_pos, yaw, config)
    dist = jnp.where(ch.index >= 0, ch.dist, 0.0)
    probe = cam_pos[None, :2] + (dist - scene.maps.offset)[:, None] * ch.dirs[:, :2]
    colour = shade_surface(scene, ch.index, ch.point, probe, ch.normal, config.background)
    return frame_from_colour(scene, ch.hits, colour, probe, config)


def cast_horizontal(ps: PrismScene, origin: jax.Array, dirs: jax.Array) -> RayHits:
    """Closest hits of horizontal rays from ``origin`` (3,) along unit ``dirs`` (R, 2): a range
    sensor. Planes are never hit by horizontal rays."""
    o2, h = origin[:2], origin[2]
    w_enter, w_leave = footprint_span(ps.walls, o2, dirs)
    wall_ok = (ps.floor_z <= h) & (h <= ps.wall_top)
    t_wall = jnp.where(wall_ok, _first(w_enter, w_leave), jnp.inf)
    t, idx = _closest(t_wall, ps.walls.index[None], axis=1)
    if ps.objects.count:
        o_enter, o_leave = footprint_span(ps.objects, o2, dirs)
        at_height = (ps.objects.z[:, 0] <= h) & (h <= ps.objects.z[:, 1])
        t_obj = jnp.where(at_height[None], _first(o_enter, o_leave), jnp.inf)
        t_obj, i_obj = _closest(t_obj, ps.objects.index[None], axis=1)
        t, idx = _nearer(t, idx, t_obj, i_obj)
    hit = jnp.isfinite(t)
    return RayHits(jnp.where(hit, t, jnp.inf), jnp.where(hit, idx, -1))


def prism_scene(geoms: Geoms, walls: np.ndarray, pad_walls: int = 0, pad_objects: int = 0):
    """The prisms of ``geoms`` (host arrays), ready for :func:`cast_columns`.

    Args:
      geoms: the scene's geoms; boxes must be turned about z only, cylinders upright, and
        planes horizontal (a floor facing up, at most one ceiling facing down).
      walls: (G,) bool, which geoms are walls (boxes from the floor to one common top).
      pad_walls, pad_objects: pad the prism arrays to at least these counts.

    Raises:
      ValueError: naming the geom that is not a vertical prism, or walls of unequal heights.
    """
    types = np.full(geoms.num_geoms, -1)
    for kind, start, stop in geoms.layout:
        types[start:stop] = kind
    pos, mat, size = (np.asarray(a, np.float64) for a in (geoms.pos, geoms.mat, geoms.size))
    visible = np.asarray(geoms.visible)
    walls = np.asarray(walls, bool)
    floor = ceiling = -1
    floor_z = ceiling_z = 0.0
    rows = {True: [], False: []}
    for g in range(geoms.num_geoms):
        if not visible[g]:
            continue
        up = mat[g][:, 2]
        if types[g] == PLANE:
            if up[2] > 1 - 1e-6 and floor < 0:
                floor, floor_z = g, pos[g, 2]
            elif up[2] < -1 + 1e-6 and ceiling < 0:
                ceiling, ceiling_z = g, pos[g, 2]
            else:
                raise ValueError(f"geom {g}: only one floor and one ceiling plane are supported")
            continue
        if types[g] not in (BOX, CYLINDER) or up[2] < 1 - 1e-6:
            raise ValueError(f"geom {g} (type {types[g]}) is not a vertical box or cylinder")
        x_axis = mat[g][:2, 0]
        if types[g] == BOX:
            half, hz = size[g, :2], size[g, 2]
        else:
            half, hz = np.array([size[g, 0], size[g, 0]]), size[g, 1]
        rows[bool(walls[g])].append(
            (pos[g, :2], half, x_axis, (pos[g, 2] - hz, pos[g, 2] + hz), types[g] == CYLINDER, g)
        )
    wall_z = np.array([r[3] for r in rows[True]]).reshape(-1, 2)
    if len(wall_z) and (np.ptp(wall_z[:, 1]) > 1e-5 or (wall_z[:, 0] > floor_z + 1e-5).any()):
        raise ValueError("walls must all stand on the floor and share one top height")
    wall_top = float(wall_z[:, 1].max()) if len(wall_z) else float(floor_z)

    def pack(items, pad):
        n = max(len(items), pad, 1)
        out = {
            "centre": np.zeros((n, 2), np.float32),
            "half": np.zeros((n, 2), np.float32),
            "axis": np.tile(np.array([[1.0, 0.0]], np.float32), (n, 1)),
            "z": np.tile(np.array([[0.0, -1.0]], np.float32), (n, 1)),
            "round": np.zeros(n, bool),
            "index": np.full(n, -1, np.int32),
        }
        for k, (centre, half, axis, z, is_round, g) in enumerate(items):
            out["centre"][k], out["half"][k], out["axis"][k] = centre, half, axis
            out["z"][k], out["round"][k], out["index"][k] = z, is_round, g
        return Prisms(**{k: jnp.asarray(v) for k, v in out.items()})

    return PrismScene(
        walls=pack(rows[True], pad_walls),
        objects=pack(rows[False], pad_objects),
        floor=jnp.int32(floor),
        floor_z=jnp.float32(floor_z),
        ceiling=jnp.int32(ceiling),
        ceiling_z=jnp.float32(ceiling_z),
        wall_top=jnp.float32(wall_top),
    )
