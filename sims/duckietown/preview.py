"""Pictures for people: an orthographic top view of a town with a route's lane and turns drawn
on it, the robot as a marker, label maps in colour, images side by side."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from sims.duckietown.labels import label_colours
from sims.duckietown.road import ROAD, RoadSpec, paint_at
from sims.duckietown.routes import LaneWidths, Move, build_route, route_pose
from sims.render.raycast import cast_rays, hit_normals

__all__ = ["compose_views", "draw_robot", "draw_route", "label_colours", "top_view"]


def top_view(town, tmap, pixels_per_tile: int = 48, road: RoadSpec = ROAD) -> np.ndarray:
    """(rows x ppt, cols x ppt, 3) uint8 orthographic view from above (north up): the painted
    road in its flat colours and the objects' tops, lit from above."""
    rows, cols = tmap.shape
    size = tmap.tile_size
    h, w = rows * pixels_per_tile, cols * pixels_per_tile
    xs = (np.arange(w) + 0.5) / pixels_per_tile * size
    ys = (rows - (np.arange(h) + 0.5) / pixels_per_tile) * size
    xx, yy = np.meshgrid(xs, ys)
    xy = jnp.asarray(np.stack([xx, yy], -1).reshape(-1, 2), jnp.float32)

    @jax.jit
    def shade(town, xy):
        paint, _, _ = paint_at(town.grid, town.tags, xy, town.tile_size, road)
        floor = jnp.asarray(road.palette())[paint]
        origins = jnp.concatenate([xy, jnp.full((xy.shape[0], 1), 5.0)], -1)
        down = jnp.asarray([[0.0, 0.0, -1.0]])

        def one(origin):
            hits = cast_rays(town.geoms, origin, down, 10.0)
            normal = hit_normals(town.geoms, hits, origin, down)[0]
            idx = jnp.maximum(hits.index[0], 0)
            light = 0.55 + 0.45 * jnp.abs(normal[2])
            return hits.index[0] >= 0, town.geoms.rgb[idx] * light

        hit, rgb = jax.vmap(one)(origins)
        return jnp.where(hit[:, None], rgb, floor)

    img = np.asarray(shade(town, xy)).reshape(h, w, 3)
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


def _to_pixels(tmap, pixels_per_tile, xy):
    rows = tmap.shape[0]
    scale = pixels_per_tile / tmap.tile_size
    return xy[..., 0] * scale, (rows * tmap.tile_size - xy[..., 1]) * scale


def draw_route(
    image: np.ndarray,
    tmap,
    moves: Sequence[Move],
    pixels_per_tile: int = 48,
    colour=(230, 40, 200),
    road: RoadSpec = ROAD,
) -> np.ndarray:
    """The route's lane centre as a line with an arrow every step, and its turn at each
    intersection (L / S / R) written in the tile."""
    from PIL import Image, ImageDraw

    route = build_route(tmap, moves, road=road)
    geo = LaneWidths.of(tmap.tile_size, road)
    progress = jnp.linspace(0.0, len(moves), 16 * len(moves) + 1)
    poses = np.asarray(jax.vmap(lambda p: route_pose(route, p, geo))(progress))
    px, py = _to_pixels(tmap, pixels_per_tile, poses[:, :2])
    pil = Image.fromarray(image)
    draw = ImageDraw.Draw(pil)
    width = max(2, pixels_per_tile // 16)
    draw.line(list(zip(px.tolist(), py.tolist(), strict=True)), fill=colour, width=width)
    for k in range(len(moves)):
        i = 16 * k + 8
        x, y, yaw = px[i], py[i], poses[i, 2]
        dx, dy = np.cos(yaw), -np.sin(yaw)
        a = pixels_per_tile / 6
        tip = (x + dx * a / 2, y + dy * a / 2)
        left = (x - dx * a / 2 - dy * a / 2, y - dy * a / 2 + dx * a / 2)
        right = (x - dx * a / 2 + dy * a / 2, y - dy * a / 2 - dx * a / 2)
        draw.polygon([tip, left, right], fill=colour)
    from sims.duckietown.maps import INTERSECTION_KINDS

    for m in moves:
        if tmap.kinds[m.row][m.col] in INTERSECTION_KINDS:
            x, y = (m.col + 0.5) * pixels_per_tile, (m.row + 0.5) * pixels_per_tile
            letter = "LSR"[1 - m.turn]
            off = pixels_per_tile / 5
            pos = (x - m.entry[0] * off - 4, y + m.entry[1] * off - 6)
            draw.rectangle([pos[0] - 2, pos[1] - 1, pos[0] + 9, pos[1] + 13], fill=(255, 255, 255))
            draw.text(pos, letter, fill=colour)
    return np.asarray(pil)


def draw_robot(image: np.ndarray, tmap, pose, pixels_per_tile: int = 48) -> np.ndarray:
    """The robot as a blue disc with a red heading line."""
    img = image.copy()
    h, w = img.shape[:2]
    scale = pixels_per_tile / tmap.tile_size
    x, y, yaw = (float(v) for v in pose[:3])
    pc, pr = _to_pixels(tmap, pixels_per_tile, np.array([x, y]))
    rr, cc = np.mgrid[0:h, 0:w]
    img[(rr - pr) ** 2 + (cc - pc) ** 2 <= (0.06 * scale) ** 2] = (40, 70, 210)
    for t in np.linspace(0, 0.12 * scale, 24):
        r_, c_ = int(round(pr - t * np.sin(yaw))), int(round(pc + t * np.cos(yaw)))
        if 0 <= r_ < h and 0 <= c_ < w:
            img[max(r_ - 1, 0) : r_ + 2, max(c_ - 1, 0) : c_ + 2] = (230, 50, 30)
    return img


def compose_views(*images: np.ndarray, gap: int = 6) -> np.ndarray:
    """Images side by side on white, top-aligned."""
    height = max(i.shape[0] for i in images)
    width = sum(i.shape[1] for i in images) + gap * (len(images) - 1)
    canvas = np.full((height, width, 3), 255, np.uint8)
    x = 0
    for img in images:
        canvas[: img.shape[0], x : x + img.shape[1]] = img
        x += img.shape[1] + gap
    return canvas
