"""The World contract of DESIGN.md as a typing Protocol (no simulator is imported here)."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax


@runtime_checkable
class World(Protocol):
    """What every world offers; all functions are pure and vmappable.

    ``reset(key, params) -> state``; ``step(state, action) -> state``; ``observe(state) ->
    uint8[K, H, W, 3]``; ``free_actions(state) -> bool[A]``; ``action_names``; and, for
    evaluation only, ``geodesic(state, goal) -> metres or steps``.
    """

    @property
    def action_names(self) -> tuple[str, ...]: ...

    def reset(self, key: jax.Array, params: Any = None) -> Any: ...

    def step(self, state: Any, action: jax.Array) -> Any: ...

    def observe(self, state: Any) -> jax.Array: ...

    def free_actions(self, state: Any) -> jax.Array: ...

    def geodesic(self, state: Any, goal: jax.Array) -> jax.Array: ...


@runtime_checkable
class EvaluationWorld(World, Protocol):
    """What ``o4a_jax.navigate.evaluate`` needs on top of :class:`World` (the maze has it all).

    Episodes are given as (start, goal) in the world's own encoding (cells for the maze).
    """

    stop_action: int

    def reset_to(self, start: jax.Array) -> Any: ...

    def goal_observation(self, goal: jax.Array) -> jax.Array: ...

    def at_goal(self, state: Any, goal: jax.Array) -> jax.Array: ...

    def travelled(self, state: Any, next_state: Any) -> jax.Array: ...
