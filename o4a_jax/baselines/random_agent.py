"""The Random baseline (thesis 4.3.2.3): uniform over the collision-free moves, oracle STOP.

It never calls STOP itself: run it with ``navigate.evaluate(..., oracle_stop=True)``, which
turns its action into STOP when the world says the goal is reached.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RandomState:
    key: jax.Array  # the episode's key, split every step


@dataclasses.dataclass(frozen=True)
class RandomAgent:
    """Uniform over the free actions other than STOP (STOP only if nothing else is free)."""

    stop_action: int = 0

    def init(self, params, goal_obs: jax.Array, key: jax.Array) -> RandomState:
        del params, goal_obs
        return RandomState(key=key)

    def act(self, params, state: RandomState, obs: jax.Array, free_actions: jax.Array):
        del params, obs
        k_action, k_next = jax.random.split(state.key)
        moves = free_actions & (jnp.arange(free_actions.shape[0]) != self.stop_action)
        choice = jax.random.categorical(k_action, jnp.where(moves, 0.0, -jnp.inf))
        action = jnp.where(moves.any(), choice, self.stop_action).astype(jnp.int32)
        return action, RandomState(key=k_next)
