"""The training objectives of One-4-All, each for one example (vmap for batches)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

# Inside sqrt so identical codes (the same image seen twice) have a finite gradient.
_DIST_EPS = 1e-12


def local_distance(x_s: jax.Array, x_t: jax.Array) -> jax.Array:
    """d_h (Eq. 4.2.1): the Euclidean distance between codes; broadcasts over leading axes."""
    return jnp.sqrt(jnp.sum(jnp.square(x_s - x_t), axis=-1) + _DIST_EPS)


def siamese_loss(
    x_t: jax.Array,
    x_next: jax.Array,
    negatives: jax.Array,
    margin_pos: float,
    margin_neg: float,
) -> jax.Array:
    """The time-contrastive siamese loss of Eq. 4.2.2 for one anchor.

    Args:
      x_t: (n,) code of the anchor o_t.
      x_next: (n,) code of o_{t+1}, the positive.
      negatives: (M, n) codes of random other observations (the set N).
      margin_pos: m+, the distance positives are pulled to.
      margin_neg: m-, the distance negatives are pushed beyond (m+ < m-).

    Returns:
      () the loss.
    """
    pos = jnp.square(margin_pos - local_distance(x_t, x_next))
    neg = jnp.mean(jnp.square(jax.nn.relu(margin_neg - local_distance(x_t[None], negatives))))
    return pos + neg


def classification_loss(logits: jax.Array, label: jax.Array) -> jax.Array:
    """Cross-entropy of (C,) logits against an integer label; trains f-dagger."""
    return optax.softmax_cross_entropy_with_integer_labels(logits, label)


def dynamics_loss(predicted: jax.Array, target: jax.Array) -> jax.Array:
    """Squared error of a predicted next code (n,) against the edge's end (n,); trains f."""
    return jnp.mean(jnp.square(predicted - target))


def retrieval_loss(
    predicted: jax.Array, candidates: jax.Array, target: jax.Array, temperature: float
) -> jax.Array:
    """Cross-entropy of picking row ``target`` of ``candidates`` (C, n) by nearness to a
    predicted next code (n,): softmax over -||predicted - c||^2 / temperature. Where the
    squared error of :func:`dynamics_loss` is met by the mean of the possible next codes (a
    point between vertices), this asks that the guess be nearer its true next code than the
    other candidates, which is what a lookup of the guess (a nearest vertex) needs."""
    d2 = jnp.sum(jnp.square(candidates - predicted[None]), axis=-1)
    return optax.softmax_cross_entropy_with_integer_labels(-d2 / temperature, target)


def masked_mean(values: jax.Array, mask: jax.Array) -> jax.Array:
    """The mean of ``values`` where ``mask`` holds (0 where it holds nowhere): the batch mean
    of a loss whose samples may have no target (an unreachable goal's infinite d_G, say)."""
    return jnp.sum(jnp.where(mask, values, 0.0)) / jnp.maximum(jnp.sum(mask), 1)


def geodesic_loss(predicted: jax.Array, shortest_path: jax.Array) -> jax.Array:
    """Eq. 4.2.3: squared error of p+ against the graph's shortest-path length d_G."""
    return jnp.square(predicted - shortest_path)
