"""The indoor local backbone of the thesis (4.3.2.2, Fig. A.1): ResNet-18 per camera, 1-D fusion.

Each of the K camera images (96x96 in the thesis) goes through the same ResNet-18 trunk (no
pretraining; batch norm; global average pooling), giving K feature vectors of 512. The thesis fuses
the front and back codes "by 5 1-D convolutions"; our reading: the K vectors are the K channels of a
1-D signal along the feature axis, and five 1-D convolutions (kernel 3, stride 2 from the second on)
mix the cameras and shorten the signal before a linear layer maps it to the code (256 in the
authors' code, ``code_dim`` here). Convolutions can run in bfloat16 (``compute_dtype``) with float32
parameters and float32 codes; batch norm is functional (``batch_stats`` in, new ones out).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from o4a_jax.nets.common import Network
from o4a_jax.nets.conv import check_conv_options, conv_module


@dataclasses.dataclass(frozen=True)
class ResNetConfig:
    """Sizes of the ResNet backbone.

    Attributes:
      stage_widths: channels of the four residual stages (ResNet-18: 64, 128, 256, 512).
      blocks_per_stage: basic blocks per stage (ResNet-18: 2 each).
      stem_width: channels of the 7x7 stride-2 stem convolution.
      fusion_channels: channels of the five 1-D fusion convolutions (the last is the fused
        signal's width per position).
      code_dim: n, the size of the codes x = h(o).
      compute_dtype: "float32" or "bfloat16" for convolutions and batch norm outputs.
      bn_momentum: batch-norm running-average momentum.
      conv_impl: how the 2-D convolutions run, as in ``BackboneConfig``: "xla" (``nn.Conv``,
        the default: at the indoor quick preset's size im2col measured 0.74x its CPU speed,
        ``experiments/results/conv_bench_cpu.md``), "im2col" (:class:`o4a_jax.nets.conv.Conv`,
        the same parameters and values, an im2col weight gradient) or "auto" (im2col on CPU,
        xla elsewhere, decided when the network is traced).
      conv_input_grad: the im2col path's input gradient, "xla" or "col2im".
    """

    stage_widths: tuple[int, ...] = (64, 128, 256, 512)
    blocks_per_stage: tuple[int, ...] = (2, 2, 2, 2)
    stem_width: int = 64
    fusion_channels: tuple[int, ...] = (32, 32, 32, 16, 8)
    code_dim: int = 256
    compute_dtype: str = "float32"
    bn_momentum: float = 0.9
    conv_impl: str = "xla"
    conv_input_grad: str = "xla"

    def __post_init__(self):
        check_conv_options("ResNetConfig", self.conv_impl, self.conv_input_grad)
        if len(self.stage_widths) != len(self.blocks_per_stage):
            raise ValueError(
                f"ResNetConfig: {len(self.stage_widths)} stage widths but "
                f"{len(self.blocks_per_stage)} block counts"
            )
        if self.code_dim < 1 or not self.fusion_channels:
            raise ValueError("ResNetConfig needs a positive code_dim and fusion channels")


def _conv2d_factory(conv_impl: str, input_grad: str, dtype):
    """``(features, k, stride, name) -> module``: a bias-free k x k 'SAME' convolution."""
    conv = conv_module(conv_impl, input_grad)
    return lambda w, k, s, name: conv(w, (k, k), strides=s, use_bias=False, dtype=dtype, name=name)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with batch norm and a projected shortcut when the shape changes."""

    width: int
    stride: int
    dtype: jnp.dtype
    momentum: float
    conv_impl: str = "xla"
    conv_input_grad: str = "xla"

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        def bn(name, scale_init=nn.initializers.ones):
            return nn.BatchNorm(
                use_running_average=not train,
                momentum=self.momentum,
                dtype=self.dtype,
                scale_init=scale_init,
                name=name,
            )

        conv = _conv2d_factory(self.conv_impl, self.conv_input_grad, self.dtype)
        y = nn.relu(bn("bn_1")(conv(self.width, 3, self.stride, "conv_1")(x)))
        # Zero-initialised last scale: each block starts as the identity (Goyal et al. 2017).
        y = bn("bn_2", nn.initializers.zeros)(conv(self.width, 3, 1, "conv_2")(y))
        if x.shape[-1] != self.width or self.stride != 1:
            x = bn("bn_proj")(conv(self.width, 1, self.stride, "conv_proj")(x))
        return nn.relu(x + y)


class ResNetBackbone(nn.Module):
    """h: (B, K, H, W, 3) uint8 -> (B, code_dim) float32, a shared trunk per camera."""

    config: ResNetConfig

    @nn.compact
    def __call__(self, obs: jax.Array, train: bool = False) -> jax.Array:
        cfg = self.config
        if obs.ndim != 5 or obs.shape[-1] != 3:
            raise ValueError(f"backbone expects (B, K, H, W, 3) observations, got {obs.shape}")
        if obs.dtype != jnp.uint8:
            raise TypeError(f"backbone expects uint8 observations, got {obs.dtype}")
        dtype = jnp.dtype(cfg.compute_dtype)
        b, k = obs.shape[:2]
        x = obs.reshape((b * k,) + obs.shape[2:]).astype(dtype) / 255.0 - 0.5
        x = _conv2d_factory(cfg.conv_impl, cfg.conv_input_grad, dtype)(
            cfg.stem_width, 7, 2, "stem"
        )(x)
        x = nn.BatchNorm(
            use_running_average=not train, momentum=cfg.bn_momentum, dtype=dtype, name="stem_bn"
        )(x)
        x = nn.max_pool(nn.relu(x), (3, 3), strides=(2, 2), padding="SAME")
        for i, (width, blocks) in enumerate(
            zip(cfg.stage_widths, cfg.blocks_per_stage, strict=True)
        ):
            for j in range(blocks):
                stride = 2 if (i > 0 and j == 0) else 1
                x = BasicBlock(
                    width,
                    stride,
                    dtype,
                    cfg.bn_momentum,
                    cfg.conv_impl,
                    cfg.conv_input_grad,
                    name=f"stage{i}_{j}",
                )(x, train)
        feats = jnp.mean(x, axis=(1, 2)).astype(jnp.float32)  # (B*K, F)
        signal = feats.reshape(b, k, -1).transpose(0, 2, 1)  # (B, F, K): cameras as channels
        return CameraFusion(cfg.fusion_channels, cfg.code_dim, name="fusion")(signal)


class CameraFusion(nn.Module):
    """(B, F, K) per-camera features -> (B, code_dim): five 1-D convolutions, then linear."""

    channels: Sequence[int]
    code_dim: int

    @nn.compact
    def __call__(self, signal: jax.Array) -> jax.Array:
        y = signal
        for i, c in enumerate(self.channels):
            y = nn.Conv(c, (3,), strides=(1 if i == 0 else 2,), name=f"conv1d_{i}")(y)
            y = nn.relu(y)
        return nn.Dense(self.code_dim, name="code")(y.reshape(y.shape[0], -1))


def make_resnet_backbone(config: ResNetConfig, obs_shape: tuple[int, ...]) -> Network:
    """The ResNet backbone as ``(init, apply)`` with the conv backbone's signature.

    Args:
      config: sizes.
      obs_shape: (K, H, W, 3) of one observation.

    Returns:
      ``init(key) -> {"params", "batch_stats"}``; ``apply(variables, obs (B, K, H, W, 3) uint8,
      train=False)`` -> codes (B, n), or ``(codes, new_batch_stats)`` when ``train=True``.
    """
    module = ResNetBackbone(config)

    def init(key: jax.Array):
        return module.init(key, jnp.zeros((2, *obs_shape), jnp.uint8), train=False)

    def apply(variables, obs: jax.Array, train: bool = False):
        if train:
            codes, updates = module.apply(variables, obs, train=True, mutable=["batch_stats"])
            return codes, updates["batch_stats"]
        return module.apply(variables, obs, train=False)

    return Network(init=init, apply=apply)
