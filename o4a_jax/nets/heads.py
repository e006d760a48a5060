"""The heads over codes: locomotion f-dagger, forward dynamics f, geodesic regressor p+, and
the reach head r (an optional stop test, ``train.ReachConfig``).

Each is written for one example (codes of shape (n,)); batches come from ``jax.vmap`` or from
broadcasting leading axes, which Dense layers allow.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from o4a_jax.nets.common import MLP, Network


@dataclasses.dataclass(frozen=True)
class HeadsConfig:
    """Widths of the heads; the thesis's layer counts are the defaults.

    Attributes:
      locomotion_hidden: hidden widths of f-dagger (4 linear layers with the output layer).
      dynamics_hidden: hidden widths of f (4 linear layers).
      geodesic_hidden: hidden widths of p+ (6 linear layers).
      geodesic_residual: skip connections in p+ (the authors' code uses a residual MLP).
      pair_features: what the pair heads (f-dagger, p+) see of (x_s, x_t): ``"concat"`` is
        [x_s, x_t]; ``"difference"`` adds (x_t - x_s) and (x_t - x_s)^2, which the first layer
        could in principle compute itself but which make "how far, in which direction" linear
        and so learnable in hundreds rather than tens of thousands of steps.
    """

    locomotion_hidden: tuple[int, ...] = (256, 256, 256)
    dynamics_hidden: tuple[int, ...] = (256, 256, 256)
    geodesic_hidden: tuple[int, ...] = (256, 256, 256, 256, 256)
    geodesic_residual: bool = True
    pair_features: str = "difference"

    def __post_init__(self):
        if self.pair_features not in PAIR_FEATURES:
            raise ValueError(
                f"HeadsConfig.pair_features must be one of {sorted(PAIR_FEATURES)}, "
                f"got {self.pair_features!r}"
            )


def _concat(x_s, x_t):
    return jnp.concatenate([x_s, x_t], -1)


def _difference(x_s, x_t):
    delta = x_t - x_s
    return jnp.concatenate([x_s, x_t, delta, jnp.square(delta)], -1)


PAIR_FEATURES = {"concat": _concat, "difference": _difference}


class LocomotionHead(nn.Module):
    """f-dagger: (x_s (n,), x_t (n,)) -> logits over actions + NOT_CONNECTED."""

    hidden: tuple[int, ...]
    num_classes: int
    pair_features: str = "difference"

    @nn.compact
    def __call__(self, x_s: jax.Array, x_t: jax.Array) -> jax.Array:
        features = PAIR_FEATURES[self.pair_features](x_s, x_t)
        return MLP((*self.hidden, self.num_classes), name="mlp")(features)


class ForwardDynamics(nn.Module):
    """f: (x (n,), action ()) -> predicted next code (n,), as x plus a learned displacement."""

    hidden: tuple[int, ...]
    num_actions: int

    @nn.compact
    def __call__(self, x: jax.Array, action: jax.Array) -> jax.Array:
        a = jax.nn.one_hot(action, self.num_actions, dtype=x.dtype)
        delta = MLP((*self.hidden, x.shape[-1]), name="mlp")(jnp.concatenate([x, a], -1))
        return x + delta


class GeodesicRegressor(nn.Module):
    """p+: (x_s (n,), x_t (n,)) -> () predicted shortest-path length, positive (ELU + 1)."""

    hidden: tuple[int, ...]
    residual: bool = True
    pair_features: str = "difference"

    @nn.compact
    def __call__(self, x_s: jax.Array, x_t: jax.Array) -> jax.Array:
        features = PAIR_FEATURES[self.pair_features](x_s, x_t)
        y = MLP((*self.hidden, 1), residual=self.residual, name="mlp")(features)
        return nn.elu(y[..., 0]) + 1.0


def make_locomotion_head(config: HeadsConfig, code_dim: int, num_classes: int) -> Network:
    """f-dagger as ``(init(key), apply(variables, x_s, x_t) -> logits)``."""
    module = LocomotionHead(
        hidden=config.locomotion_hidden,
        num_classes=num_classes,
        pair_features=config.pair_features,
    )
    x = jnp.zeros((code_dim,))
    return Network(init=lambda key: module.init(key, x, x), apply=module.apply)


def make_reach_head(config: HeadsConfig, code_dim: int) -> Network:
    """r as ``(init(key), apply(variables, x, x_goal) -> (1,) logit)``: f-dagger's architecture
    (its widths and pair features) with one logit, the log-odds that the goal lies within
    ``ReachConfig.window`` steps."""
    return make_locomotion_head(config, code_dim, 1)


def make_forward_dynamics(config: HeadsConfig, code_dim: int, num_actions: int) -> Network:
    """f as ``(init(key), apply(variables, x, action) -> next code)``."""
    module = ForwardDynamics(hidden=config.dynamics_hidden, num_actions=num_actions)
    return Network(
        init=lambda key: module.init(key, jnp.zeros((code_dim,)), jnp.int32(0)), apply=module.apply
    )


def make_geodesic_regressor(config: HeadsConfig, code_dim: int) -> Network:
    """p+ as ``(init(key), apply(variables, x_s, x_t) -> distance)``.

    ``apply(variables, x_s, x_t, mutable=["intermediates"])`` also returns the last hidden
    layer's activations under ``["intermediates"]["mlp"]["last_hidden"]`` (the thesis's Fig. 4.4
    plots their principal components).
    """
    module = GeodesicRegressor(
        hidden=config.geodesic_hidden,
        residual=config.geodesic_residual,
        pair_features=config.pair_features,
    )
    x = jnp.zeros((code_dim,))
    return Network(init=lambda key: module.init(key, x, x), apply=module.apply)
