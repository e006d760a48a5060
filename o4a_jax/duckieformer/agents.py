"""Driving agents for closed-loop lane following and obstacle avoidance.

Each agent is a pair of pure functions of one robot, ``init(params) -> state`` and
``act(params, state, observation) -> ((2,) (v m/s, omega rad/s), state)`` (the Agent contract of
DESIGN.md), vmapped by whoever runs it; ``params`` is a pytree (a ``SteeringConfig`` for the
potential-field agents, so a stack of configs is a parameter sweep in one program; None for the
HSV stack, whose settings are static). The agents know no simulator: an ``Observation`` is a
camera image and, for privileged (oracle) agents, a class mask in the class order of
``SteeringConfig.class_weights``.

- ``mask_agent``: Duckie-Former's potential-field controller (Eq. 3.2.2) on a given class mask
  (the world's exact labels: the oracle-mask upper bound of a learned segmenter);
- ``segmentation_agent``: the same controller on a segmentation model's output for the image;
- ``hsv_agent``: the classic Duckietown stack, HSV line detection + histogram lane filter + PD.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from o4a_jax.duckieformer.controller import SteeringConfig, command, patch_labels
from o4a_jax.duckieformer.lane_filter import LaneFilterConfig, init_belief, lane_following_step


class Observation(NamedTuple):
    """What an agent sees at one control step.

    Attributes:
      rgb: (H, W, 3) uint8 camera image.
      mask: (h, w) int32 class ids (privileged: only oracle agents read it).
    """

    rgb: jax.Array
    mask: jax.Array


class DriveAgent(NamedTuple):
    """A closed-loop driving agent (see the module docstring).

    Attributes:
      init: (params) -> agent state.
      act: (params, state, Observation) -> ((2,) command (v, omega), state).
    """

    init: Callable[[Any], Any]
    act: Callable[[Any, Any, Observation], tuple[jax.Array, Any]]


def mask_agent(patch: int = 1) -> DriveAgent:
    """Eq. 3.2.2 (params: a ``SteeringConfig``) on the observation's class mask, first reduced
    to ``patch`` x ``patch`` nearest-neighbour patches (1: the mask is already per patch)."""

    def act(steering: SteeringConfig, omega, obs: Observation):
        mask = patch_labels(obs.mask, patch) if patch > 1 else obs.mask
        action = command(omega, mask, steering)
        return action, action[1]

    return DriveAgent(init=lambda steering: jnp.float32(0.0), act=act)


def segmentation_agent(segment: Callable[[Any, jax.Array], jax.Array]) -> DriveAgent:
    """Eq. 3.2.2 on a segmentation model's output. params: (model params, SteeringConfig);
    ``segment(model_params, rgb)`` gives (h, w) class ids or (h, w, K) class probabilities."""

    def act(params, omega, obs: Observation):
        model_params, steering = params
        action = command(omega, segment(model_params, obs.rgb), steering)
        return action, action[1]

    return DriveAgent(init=lambda params: jnp.float32(0.0), act=act)


def hsv_agent(config: LaneFilterConfig | None = None) -> DriveAgent:
    """HSV line detection, histogram lane filter over (d, phi), PD on the belief's mode
    (params: unused, the settings are ``config``; None: the defaults)."""
    config = config or LaneFilterConfig()

    def act(params, belief, obs: Observation):
        action, belief, _ = lane_following_step(belief, obs.rgb, config)
        return action, belief

    return DriveAgent(init=lambda params: init_belief(config), act=act)
