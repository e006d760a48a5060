"""The navigation potential (Eqs. 4.2.4, 4.2.5) and the buffer of visited codes it repels from."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct

from o4a_jax.losses import local_distance

GeodesicFn = Callable[[jax.Array, jax.Array], jax.Array]  # (x_s (n,), x_t (n,)) -> ()


@struct.dataclass
class VisitedBuffer:
    """A fixed-capacity ring buffer B of visited codes (the oldest is overwritten)."""

    codes: jax.Array  # (capacity, n) float32
    valid: jax.Array  # (capacity,) bool
    head: jax.Array  # () int32, the slot the next code goes to


def empty_buffer(capacity: int, code_dim: int) -> VisitedBuffer:
    if capacity < 1:
        raise ValueError(f"the visited buffer needs capacity >= 1, got {capacity}")
    return VisitedBuffer(
        codes=jnp.zeros((capacity, code_dim), jnp.float32),
        valid=jnp.zeros((capacity,), bool),
        head=jnp.int32(0),
    )


def push(buffer: VisitedBuffer, x: jax.Array) -> VisitedBuffer:
    """B <- B u {x}, dropping the oldest code when full."""
    capacity = buffer.codes.shape[0]
    return VisitedBuffer(
        codes=buffer.codes.at[buffer.head].set(x),
        valid=buffer.valid.at[buffer.head].set(True),
        head=(buffer.head + 1) % capacity,
    )


def repulsor(x: jax.Array, x_visited: jax.Array, radius: float) -> jax.Array:
    """p- (Eq. 4.2.4): max(0, m_r - d_h(x, x_visited)); broadcasts over leading axes."""
    return jax.nn.relu(radius - local_distance(x, x_visited))


def potential(
    geodesic_fn: GeodesicFn,
    x: jax.Array,
    x_goal: jax.Array,
    buffer: VisitedBuffer,
    radius: float,
    use_attractor: bool = True,
    use_repulsors: bool = True,
) -> jax.Array:
    """P (Eq. 4.2.5): p+(x, x_goal) + sum over B of p-(x, b), for one code x (n,).

    ``use_attractor`` / ``use_repulsors`` switch off a term (the thesis's ablations).
    """
    total = jnp.float32(0.0)
    if use_attractor:
        total = total + geodesic_fn(x, x_goal)
    if use_repulsors:
        rep = repulsor(x[None], buffer.codes, radius)
        total = total + jnp.sum(jnp.where(buffer.valid, rep, 0.0))
    return total
