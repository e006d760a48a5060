"""Networks as pure ``(init, apply)`` pairs (see :class:`o4a_jax.nets.common.Network`)."""

from o4a_jax.nets.backbone import BackboneConfig, ConvBackbone, make_backbone
from o4a_jax.nets.common import MLP, Network
from o4a_jax.nets.conv import resolve_conv_impl
from o4a_jax.nets.heads import (
    ForwardDynamics,
    GeodesicRegressor,
    HeadsConfig,
    LocomotionHead,
    make_forward_dynamics,
    make_geodesic_regressor,
    make_locomotion_head,
    make_reach_head,
)
from o4a_jax.nets.resnet import ResNetBackbone, ResNetConfig, make_resnet_backbone

__all__ = [
    "MLP",
    "BackboneConfig",
    "ConvBackbone",
    "ForwardDynamics",
    "GeodesicRegressor",
    "HeadsConfig",
    "LocomotionHead",
    "Network",
    "ResNetBackbone",
    "ResNetConfig",
    "make_backbone",
    "make_forward_dynamics",
    "make_geodesic_regressor",
    "make_locomotion_head",
    "make_reach_head",
    "make_resnet_backbone",
    "resolve_conv_impl",
]
