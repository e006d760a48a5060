"""Duckie-Former (thesis chapter 3) library code: the potential-field steering controller of
Eq. 3.2.2 over class masks, and the classic Duckietown lane-following baseline (HSV line
detection, a histogram lane filter over (d, phi), a PD controller) in pure JAX."""

from o4a_jax.duckieformer.controller import (
    BACKGROUND,
    CLASS_NAMES,
    DUCKIE,
    DUCKIEBOT,
    NUM_CLASSES,
    OBSTACLE,
    SIGN,
    TASKS,
    WHITE,
    YELLOW,
    SteeringConfig,
    command,
    navigation_mask,
    patch_labels,
    steer,
    steering_signal,
    task_weights,
)

__all__ = [
    "BACKGROUND",
    "CLASS_NAMES",
    "DUCKIE",
    "DUCKIEBOT",
    "NUM_CLASSES",
    "OBSTACLE",
    "SIGN",
    "TASKS",
    "WHITE",
    "YELLOW",
    "SteeringConfig",
    "command",
    "navigation_mask",
    "patch_labels",
    "steer",
    "steering_signal",
    "task_weights",
]
