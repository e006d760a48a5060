"""The Duckietown world's per-pixel classes: what every camera pixel sees, by id.

The classes are those of the Duckie-Former segmentation dataset (thesis 3.3.1.1) that a
simulator can produce: the real dataset's "hand" has no simulated counterpart, and cones,
barriers, trees, houses, vehicles and other road-side objects are "obstacle". Controllers do not
import these ids: ``experiments/`` maps a controller's per-class weights onto ``CLASS_NAMES``.
"""

from __future__ import annotations

import numpy as np

CLASS_NAMES = ("background", "yellow", "white", "duckiebot", "sign", "duckie", "obstacle")
BACKGROUND, YELLOW, WHITE, DUCKIEBOT, SIGN, DUCKIE, OBSTACLE = range(len(CLASS_NAMES))
NUM_CLASSES = len(CLASS_NAMES)

# preview colours of the classes (uint8 RGB), index = class id
LABEL_COLOURS = np.array(
    [
        [0, 0, 0],  # background
        [255, 215, 0],  # yellow line
        [255, 255, 255],  # white line
        [200, 0, 200],  # duckiebot
        [230, 30, 30],  # sign
        [0, 190, 255],  # duckie
        [255, 128, 0],  # obstacle
    ],
    np.uint8,
)


def class_id(name: str) -> int:
    """The id of a class name (raises ValueError naming the known classes)."""
    if name not in CLASS_NAMES:
        raise ValueError(f"unknown class {name!r} (one of {CLASS_NAMES})")
    return CLASS_NAMES.index(name)


def label_colours(label: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 preview colours of a class map (H, W)."""
    return LABEL_COLOURS[np.clip(np.asarray(label), 0, NUM_CLASSES - 1)]
