"""The local backbone h: observations -> low-dimensional codes.

The maze backbone of the thesis (4.3.1.2): 6 convolutions with batch norm and ReLU, then 3 linear
layers. With K cameras, every camera goes through the same convolutions and their features are
concatenated before the linear layers (the fusion the thesis does with 1-D convolutions).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from o4a_jax.nets.common import MLP, Network
from o4a_jax.nets.conv import check_conv_options, conv_module
from o4a_jax.nets.resnet import ResNetConfig, make_resnet_backbone


@dataclasses.dataclass(frozen=True)
class BackboneConfig:
    """Sizes of the convolutional backbone.

    Attributes:
      channels: output channels of each 3x3 convolution.
      strides: stride of each convolution (same length as ``channels``).
      hidden: widths of the linear layers before the code layer.
      code_dim: n, the size of the codes x = h(o).
      compute_dtype: dtype of the convolutions ("float32" or "bfloat16"); codes are float32.
      conv_impl: how the convolutions run: "xla" (``nn.Conv``), "im2col"
        (:class:`o4a_jax.nets.conv.Conv`: the same parameters and values, a faster weight
        gradient on CPU) or "auto" (see :func:`resolve_conv_impl`, decided when the network
        is traced). Parameter trees are the same for all three.
      conv_input_grad: the im2col path's input gradient, "xla" (fastest in a Python loop of
        jitted steps, as o4a_jax.train runs on CPU) or "col2im" (all matmuls: fast inside
        ``lax.scan`` on CPU too, where XLA's backward convolutions are many times slower).
      bn_momentum: batch-norm running-average momentum (0.9 settles in tens of steps, so short
        CPU runs evaluate with statistics that match training).
    """

    channels: tuple[int, ...] = (32, 32, 64, 64, 128, 128)
    strides: tuple[int, ...] = (2, 1, 2, 1, 2, 1)
    hidden: tuple[int, ...] = (256, 256)
    code_dim: int = 32
    compute_dtype: str = "float32"
    bn_momentum: float = 0.9
    conv_impl: str = "auto"
    conv_input_grad: str = "xla"

    def __post_init__(self):
        if len(self.channels) != len(self.strides):
            raise ValueError(
                f"BackboneConfig: {len(self.channels)} channels but {len(self.strides)} strides"
            )
        if self.code_dim < 1:
            raise ValueError(f"BackboneConfig: code_dim must be positive, got {self.code_dim}")
        check_conv_options("BackboneConfig", self.conv_impl, self.conv_input_grad)


class ConvBackbone(nn.Module):
    """h: (B, K, H, W, 3) uint8 -> (B, code_dim) float32.

    ``conv_impl`` and ``conv_input_grad`` as in :class:`BackboneConfig`; "auto" is resolved
    at trace time.
    """

    channels: Sequence[int]
    strides: Sequence[int]
    hidden: Sequence[int]
    code_dim: int
    dtype: jnp.dtype = jnp.float32
    bn_momentum: float = 0.9
    conv_impl: str = "auto"
    conv_input_grad: str = "xla"

    @nn.compact
    def __call__(self, obs: jax.Array, train: bool = False) -> jax.Array:
        if obs.ndim != 5 or obs.shape[-1] != 3:
            raise ValueError(f"backbone expects (B, K, H, W, 3) observations, got {obs.shape}")
        if obs.dtype != jnp.uint8:
            raise TypeError(f"backbone expects uint8 observations, got {obs.dtype}")
        conv = conv_module(self.conv_impl, self.conv_input_grad)
        b, k = obs.shape[:2]
        x = obs.reshape((b * k,) + obs.shape[2:]).astype(self.dtype) / 255.0 - 0.5
        for i, (c, s) in enumerate(zip(self.channels, self.strides, strict=True)):
            x = conv(c, (3, 3), strides=s, dtype=self.dtype, name=f"conv_{i}")(x)
            x = nn.BatchNorm(
                use_running_average=not train,
                momentum=self.bn_momentum,
                dtype=self.dtype,
                name=f"bn_{i}",
            )(x)
            x = nn.relu(x)
        x = x.reshape(b, -1).astype(jnp.float32)
        return MLP((*self.hidden, self.code_dim), name="mlp")(x)


def make_backbone(config: BackboneConfig | ResNetConfig, obs_shape: tuple[int, ...]) -> Network:
    """The backbone as ``(init, apply)``: the conv backbone, or ResNet-18 for a ResNetConfig.

    Args:
      config: sizes (:class:`BackboneConfig` or :class:`o4a_jax.nets.resnet.ResNetConfig`).
      obs_shape: (K, H, W, 3) of one observation.

    Returns:
      ``init(key) -> {"params", "batch_stats"}``;
      ``apply(variables, obs (B, K, H, W, 3) uint8, train=False)`` -> codes (B, n), or
      ``(codes, new_batch_stats)`` when ``train=True``.
    """
    if isinstance(config, ResNetConfig):
        return make_resnet_backbone(config, obs_shape)
    if not isinstance(config, BackboneConfig):
        raise TypeError(f"make_backbone needs a BackboneConfig or ResNetConfig, got {config!r}")
    module = ConvBackbone(
        channels=config.channels,
        strides=config.strides,
        hidden=config.hidden,
        code_dim=config.code_dim,
        dtype=jnp.dtype(config.compute_dtype),
        bn_momentum=config.bn_momentum,
        conv_impl=config.conv_impl,
        conv_input_grad=config.conv_input_grad,
    )

    def init(key: jax.Array):
        return module.init(key, jnp.zeros((2, *obs_shape), jnp.uint8), train=False)

    def apply(variables, obs: jax.Array, train: bool = False):
        if train:
            codes, updates = module.apply(variables, obs, train=True, mutable=["batch_stats"])
            return codes, updates["batch_stats"]
        return module.apply(variables, obs, train=False)

    return Network(init=init, apply=apply)
