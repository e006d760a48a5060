"""Ray casting against planes, boxes, spheres, capsules and cylinders, for many rays at once.

The intersection tests follow MuJoCo's (``mjx.ray`` and ``mj_ray``): rays hit planes from the
front only and within their rendered size (size <= 0 means infinite), and a ray starting inside
a solid hits its far side. Each test is written elementwise over a (rays, geoms) grid so that
XLA fuses it into the min-reduction over geoms: nothing of size rays x geoms is materialised.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sims.render.geoms import BOX, CAPSULE, CYLINDER, PLANE, SPHERE, Geoms

_EPS = 1e-12


class RayHits(NamedTuple):
    """Closest hits of a set of rays.

    Attributes:
      dist: (R,) float32 distance along each ray in units of its direction's length (inf: none).
      index: (R,) int32 index of the hit geom in ``Geoms`` order, -1 for none.
    """

    dist: jax.Array
    index: jax.Array


def _safe(x: jax.Array) -> jax.Array:
    return jnp.where(jnp.abs(x) < _EPS, jnp.where(x < 0, -_EPS, _EPS), x)


def _to_local(origin, dirs, pos, mat):
    """Ray origins (n, 3) and directions (R, n, 3) in the frames of n geoms (elementwise)."""
    rel = origin[None, :] - pos  # (n, 3)
    o_local = jnp.sum(rel[:, :, None] * mat, axis=1)  # (n, 3): mat^T rel
    d_local = (
        dirs[:, None, 0:1] * mat[None, :, 0, :]
        + dirs[:, None, 1:2] * mat[None, :, 1, :]
        + dirs[:, None, 2:3] * mat[None, :, 2, :]
    )  # (R, n, 3)
    return o_local[None], d_local


def _quadratic_first(a, b, c):
    """Smallest non-negative root of a t^2 + 2 b t + c = 0, else inf."""
    det = b * b - a * c
    root = jnp.sqrt(jnp.maximum(det, 0.0))
    a = _safe(a)
    t0, t1 = (-b - root) / a, (-b + root) / a
    ok = det >= 1e-15
    t0 = jnp.where(ok & (t0 >= 0), t0, jnp.inf)
    t1 = jnp.where(ok & (t1 >= 0), t1, jnp.inf)
    return t0, t1


def _plane(o, d, size):
    t = -o[..., 2] / _safe(d[..., 2])
    px, py = o[..., 0] + t * d[..., 0], o[..., 1] + t * d[..., 1]
    ok = (d[..., 2] <= -1e-15) & (t >= 0)
    ok &= (size[..., 0] <= 0) | (jnp.abs(px) <= size[..., 0])
    ok &= (size[..., 1] <= 0) | (jnp.abs(py) <= size[..., 1])
    return jnp.where(ok, t, jnp.inf)


def _box(o, d, size):
    dd = _safe(d)
    t1 = (-size - o) / dd
    t2 = (size - o) / dd
    t_near = jnp.max(jnp.minimum(t1, t2), axis=-1)
    t_far = jnp.min(jnp.maximum(t1, t2), axis=-1)
    t = jnp.where(t_near >= 0, t_near, t_far)
    return jnp.where((t_near <= t_far) & (t_far >= 0), t, jnp.inf)


def _sphere(o, d, size):
    a = jnp.sum(d * d, axis=-1)
    b = jnp.sum(d * o, axis=-1)
    c = jnp.sum(o * o, axis=-1) - size[..., 0] ** 2
    t0, t1 = _quadratic_first(a, b, c)
    return jnp.where(jnp.isinf(t0), t1, t0)


def _side(o, d, radius, half):
    """The round side of a cylinder or capsule, between its flat ends."""
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = d[..., 0] * o[..., 0] + d[..., 1] * o[..., 1]
    c = o[..., 0] ** 2 + o[..., 1] ** 2 - radius**2
    t0, t1 = _quadratic_first(a, b, c)
    t = jnp.where(jnp.isinf(t0), t1, t0)
    return jnp.where(jnp.abs(o[..., 2] + t * d[..., 2]) <= half, t, jnp.inf)


def _cylinder(o, d, size):
    radius, half = size[..., 0], size[..., 1]
    t = _side(o, d, radius, half)
    for sign in (1.0, -1.0):
        tc = (sign * half - o[..., 2]) / _safe(d[..., 2])
        px, py = o[..., 0] + tc * d[..., 0], o[..., 1] + tc * d[..., 1]
        ok = (tc >= 0) & (px * px + py * py <= radius**2) & (jnp.abs(d[..., 2]) > 1e-15)
        t = jnp.minimum(t, jnp.where(ok, tc, jnp.inf))
    return t


def _capsule(o, d, size):
    radius, half = size[..., 0], size[..., 1]
    t = _side(o, d, radius, half)
    a = jnp.sum(d * d, axis=-1)
    for sign in (1.0, -1.0):
        oc = o.at[..., 2].add(-sign * half)
        b = jnp.sum(d * oc, axis=-1)
        c = jnp.sum(oc * oc, axis=-1) - radius**2
        for tc in _quadratic_first(a, b, c):
            z = o[..., 2] + tc * d[..., 2]
            ok = jnp.where(sign > 0, z >= half, z <= -half)
            t = jnp.minimum(t, jnp.where(ok, tc, jnp.inf))
    return t


_TESTS = {PLANE: _plane, BOX: _box, SPHERE: _sphere, CYLINDER: _cylinder, CAPSULE: _capsule}


def _min_and_index(t: jax.Array, offset: int) -> tuple[jax.Array, jax.Array]:
    """Row-wise (min, argmin + offset) of t (R, n) as one variadic reduction (fusible)."""
    idx = jax.lax.broadcasted_iota(jnp.int32, t.shape, 1) + offset

    def pick(a, b):
        take_b = (b[0] < a[0]) | ((b[0] == a[0]) & (b[1] < a[1]))
        return jnp.where(take_b, b[0], a[0]), jnp.where(take_b, b[1], a[1])

    return jax.lax.reduce((t, idx), (jnp.float32(jnp.inf), jnp.int32(-1)), pick, dimensions=(1,))


def group_distances(geoms: Geoms, kind: int, start: int, stop: int, origin, dirs) -> jax.Array:
    """(R, n) distances from one origin along ``dirs`` to the geoms ``start:stop`` of one type."""
    sl = slice(start, stop)
    pos, mat, size = geoms.pos[sl], geoms.mat[sl], geoms.size[sl]
    if kind == SPHERE:  # rotation-invariant: skip the frame change
        o, d = (
            (origin[None, :] - pos)[None],
            jnp.broadcast_to(dirs[:, None, :], dirs.shape[:1] + pos.shape),
        )
    else:
        o, d = _to_local(origin, dirs, pos, mat)
    t = _TESTS[kind](o, d, size[None])
    return jnp.where(geoms.visible[sl][None], t, jnp.inf)


def cast_rays(
    geoms: Geoms, origin: jax.Array, dirs: jax.Array, max_dist: float | jax.Array = jnp.inf
) -> RayHits:
    """Closest hits of rays from one origin.

    Args:
      geoms: the scene's geoms.
      origin: (3,) ray origin, metres.
      dirs: (R, 3) ray directions (unit vectors give distances in metres).
      max_dist: hits farther than this are dropped.

    Returns:
      RayHits with (R,) distances (inf when nothing is hit) and geom indices (-1).
    """
    origin = jnp.asarray(origin, jnp.float32)
    dirs = jnp.asarray(dirs, jnp.float32)
    if origin.shape != (3,) or dirs.ndim != 2 or dirs.shape[-1] != 3:
        raise ValueError(f"origin must be (3,), dirs (R, 3); got {origin.shape}, {dirs.shape}")
    best = jnp.full(dirs.shape[:1], jnp.inf, jnp.float32)
    best_idx = jnp.full(dirs.shape[:1], -1, jnp.int32)
    for kind, start, stop in geoms.layout:
        t, idx = _min_and_index(group_distances(geoms, kind, start, stop, origin, dirs), start)
        closer = t < best
        best, best_idx = jnp.where(closer, t, best), jnp.where(closer, idx, best_idx)
    hit = best <= max_dist
    return RayHits(jnp.where(hit, best, jnp.inf), jnp.where(hit, best_idx, -1))


def type_codes(geoms: Geoms) -> np.ndarray:
    """(G,) static geom type per index, from the layout."""
    types = np.full(geoms.num_geoms, -1, np.int32)
    for kind, start, stop in geoms.layout:
        types[start:stop] = kind
    return types


def hit_normals(geoms: Geoms, hits: RayHits, origin: jax.Array, dirs: jax.Array) -> jax.Array:
    """(R, 3) world-frame unit surface normals at the hits (arbitrary where nothing is hit)."""
    idx = jnp.maximum(hits.index, 0)
    kind = jnp.asarray(type_codes(geoms))[idx]
    pos, mat, size = geoms.pos[idx], geoms.mat[idx], geoms.size[idx]  # (R, 3), (R, 3, 3), (R, 3)
    dist = jnp.where(jnp.isfinite(hits.dist), hits.dist, 0.0)
    point = origin[None] + dist[:, None] * dirs
    p = jnp.sum((point - pos)[:, :, None] * mat, axis=1)  # local hit point: mat^T (x - pos)
    ez = jnp.array([0.0, 0.0, 1.0])
    # box: the face whose normalised coordinate is largest
    ratio = jnp.abs(p) / jnp.maximum(size, 1e-9)
    face = jnp.argmax(ratio, axis=-1)
    n_box = jax.nn.one_hot(face, 3) * jnp.sign(jnp.take_along_axis(p, face[:, None], 1))
    n_sphere = p
    radial = p * jnp.array([[1.0, 1.0, 0.0]])
    r_xy = jnp.linalg.norm(p[:, :2], axis=-1)
    on_side = jnp.abs(r_xy - size[:, 0]) < jnp.abs(jnp.abs(p[:, 2]) - size[:, 1])
    n_cyl = jnp.where(on_side[:, None], radial, ez[None] * jnp.sign(p[:, 2:3]))
    tip = p - ez[None] * jnp.clip(p[:, 2:3], -size[:, 1:2], size[:, 1:2])
    n_local = jnp.select(
        [
            kind[:, None] == PLANE,
            kind[:, None] == BOX,
            kind[:, None] == SPHERE,
            kind[:, None] == CYLINDER,
        ],
        [jnp.broadcast_to(ez[None], p.shape), n_box, n_sphere, n_cyl],
        tip,
    )
    n_local = n_local / jnp.maximum(jnp.linalg.norm(n_local, axis=-1, keepdims=True), 1e-9)
    return jnp.sum(mat * n_local[:, None, :], axis=-1)  # mat @ n_local, elementwise
