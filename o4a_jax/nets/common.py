"""Shared pieces of the networks."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import flax.linen as nn
import jax


class Network(NamedTuple):
    """A network as two pure functions, in the manner of brax's ``FeedForwardNetwork``.

    ``init(key) -> variables`` builds the parameters (a pytree; ``{"params": ...}`` plus
    ``"batch_stats"`` for networks with batch norm); ``apply(variables, *inputs, ...)`` runs it.
    """

    init: Callable[..., Any]
    apply: Callable[..., Any]


class MLP(nn.Module):
    """Dense layers with ReLU between them (not after the last).

    Attributes:
      features: output width of each layer; ``len(features)`` linear layers in all.
      residual: add a skip connection around every hidden layer whose width is unchanged.
    """

    features: Sequence[int]
    residual: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.features):
            if i == len(self.features) - 1:
                self.sow("intermediates", "last_hidden", x)
            y = nn.Dense(width, name=f"dense_{i}")(x)
            if i < len(self.features) - 1:
                y = nn.relu(y)
                if self.residual and y.shape[-1] == x.shape[-1] and i > 0:
                    y = y + x
            x = y
        return x
