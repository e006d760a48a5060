"""A picture of a scene for people: the top-down map with the robot, and its camera views."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from sims.indoor.scene import MAP_FLOOR, Scene


def top_down(scene: Scene, pose=None, goal=None, pixels_per_cell: int = 3) -> np.ndarray:
    """(H', W', 3) uint8 map, north up: floors in their colours, walls dark, furniture tinted,
    the robot (a disc with a heading line) at ``pose`` (x, y, yaw) and the goal as a cross."""
    plan = scene.plan
    img = (scene.maps[MAP_FLOOR, ..., :3].astype(np.float32) * 0.5 + 110).astype(np.uint8)
    img[~plan.free] = (40, 40, 45)
    furniture = scene.occupied & plan.free
    img[furniture] = (150, 90, 60)
    k = max(1, int(pixels_per_cell))
    img = np.repeat(np.repeat(img, k, 0), k, 1)
    res = plan.resolution / k

    def to_px(x, y):
        return (y - plan.origin[1]) / res, (x - plan.origin[0]) / res

    h, w = img.shape[:2]
    rr, cc = np.mgrid[0:h, 0:w]
    if goal is not None:
        gr, gc = to_px(float(goal[0]), float(goal[1]))
        arm = max(2.0, 0.25 / res)
        cross = ((np.abs(rr - gr) < 1.5) & (np.abs(cc - gc) < arm)) | (
            (np.abs(cc - gc) < 1.5) & (np.abs(rr - gr) < arm)
        )
        img[cross] = (30, 170, 60)
    if pose is not None:
        x, y, yaw = (float(v) for v in pose[:3])
        pr, pc = to_px(x, y)
        radius = 0.2 / res
        img[(rr - pr) ** 2 + (cc - pc) ** 2 <= radius**2] = (40, 70, 210)
        for t in np.linspace(0, 2.2 * radius, int(4 * radius) + 2):
            r_, c_ = int(round(pr + t * math.sin(yaw))), int(round(pc + t * math.cos(yaw)))
            if 0 <= r_ < h and 0 <= c_ < w:
                img[max(r_ - 1, 0) : r_ + 2, max(c_ - 1, 0) : c_ + 2] = (230, 50, 30)
    return img[::-1].copy()  # row 0 is south in the plan, north on screen


def compose(
    map_img: np.ndarray, views: np.ndarray, view_scale: int = 2, gap: int = 6
) -> np.ndarray:
    """Map on the left, the camera views (K, H, W, 3) stacked on the right."""
    views = np.asarray(views)
    tiles = [np.repeat(np.repeat(v, view_scale, 0), view_scale, 1) for v in views]
    col_w = max(t.shape[1] for t in tiles)
    col_h = sum(t.shape[0] for t in tiles) + gap * (len(tiles) - 1)
    height = max(map_img.shape[0], col_h)
    canvas = np.full((height, map_img.shape[1] + gap + col_w, 3), 255, np.uint8)
    canvas[: map_img.shape[0], : map_img.shape[1]] = map_img
    y = 0
    for t in tiles:
        canvas[y : y + t.shape[0], map_img.shape[1] + gap : map_img.shape[1] + gap + t.shape[1]] = t
        y += t.shape[0] + gap
    return canvas


def save_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Writes an RGB uint8 image atomically."""
    from PIL import Image

    from o4a_jax.checkpoint import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        Image.fromarray(np.asarray(image, np.uint8)).save(tmp, format="PNG")
    return path
