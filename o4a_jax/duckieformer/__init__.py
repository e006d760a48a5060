"""Duckie-Former (thesis chapter 3) library code: the potential-field steering controller of
Eq. 3.2.2 over class masks, the classic Duckietown lane-following baseline (HSV line detection,
a histogram lane filter over (d, phi), a PD controller) in pure JAX, and the driving agents
built on them. No simulator is imported: class weights are given per class name and laid out
in the caller's class order (``class_weights``)."""

from o4a_jax.duckieformer.agents import (
    DriveAgent,
    Observation,
    hsv_agent,
    mask_agent,
    segmentation_agent,
)
from o4a_jax.duckieformer.controller import (
    DIVIDER_CLASSES,
    OBSTACLE_CLASSES,
    TASK_WEIGHTS,
    TASKS,
    SteeringConfig,
    class_indicator,
    class_weights,
    command,
    lane_divider,
    navigation_mask,
    obstacle_matrix,
    patch_labels,
    steer,
    steering_matrix,
    steering_signal,
)

__all__ = [
    "DIVIDER_CLASSES",
    "OBSTACLE_CLASSES",
    "TASKS",
    "TASK_WEIGHTS",
    "DriveAgent",
    "Observation",
    "SteeringConfig",
    "class_indicator",
    "class_weights",
    "command",
    "hsv_agent",
    "lane_divider",
    "mask_agent",
    "navigation_mask",
    "obstacle_matrix",
    "patch_labels",
    "segmentation_agent",
    "steer",
    "steering_matrix",
    "steering_signal",
]
