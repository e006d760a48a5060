"""Pictures for people: a top view of a Duckietown scene, label maps in colour, side by side."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from sims.render import RenderConfig, look_at
from sims.render import render as render_camera

# background, yellow, white, duckiebot, sign, duckie, obstacle
LABEL_COLOURS = np.array(
    [
        [0, 0, 0],
        [255, 215, 0],
        [255, 255, 255],
        [200, 0, 200],
        [230, 30, 30],
        [0, 190, 255],
        [255, 128, 0],
    ],
    np.uint8,
)


def label_colours(label: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 colours of a class map (H, W)."""
    return LABEL_COLOURS[np.clip(np.asarray(label), 0, len(LABEL_COLOURS) - 1)]


def top_view(env, state, pose=None, pixels_per_tile: int = 48) -> np.ndarray:
    """(H', W', 3) uint8 view from high above the map's centre (north up), robot as a marker."""
    width, height = env.town.tmap.extent
    cols, rows = int(width / env.town.tmap.tile_size), int(height / env.town.tmap.tile_size)
    w_px, h_px = cols * pixels_per_tile, rows * pixels_per_tile
    # a narrow field of view from far away: nearly orthographic
    hfov = 10.0
    dist = (width / 2) / np.tan(np.radians(hfov / 2))
    eye = np.array([width / 2, height / 2, dist])
    mat = look_at(eye, [width / 2, height / 2, 0.0], up=(0.0, 1.0, 0.0))
    config = RenderConfig(height=h_px, width=w_px, hfov_deg=hfov, max_dist=2 * dist)
    img = np.asarray(
        render_camera(
            env.render_scene(state), jnp.asarray(eye, jnp.float32), jnp.asarray(mat), config
        ).rgb
    ).copy()
    if pose is not None:
        scale = pixels_per_tile / env.town.tmap.tile_size
        x, y, yaw = (float(v) for v in pose[:3])
        rr, cc = np.mgrid[0:h_px, 0:w_px]
        pr, pc = (height - y) * scale, x * scale
        img[(rr - pr) ** 2 + (cc - pc) ** 2 <= (0.06 * scale) ** 2] = (40, 70, 210)
        for t in np.linspace(0, 0.12 * scale, 24):
            r_, c_ = int(round(pr - t * np.sin(yaw))), int(round(pc + t * np.cos(yaw)))
            if 0 <= r_ < h_px and 0 <= c_ < w_px:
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
