"""The CNN baselines of thesis Table 3.1: ResNet-50-style stems that end on the ViT's patch grid.

- ``cnn24``: the first 24 layers of a ResNet-50 (the 7x7 stem, max-pool, ``layer1`` and
  ``layer2``: 22 convolutions and 2 projection shortcuts): stride 8, 512 channels, so an
  H x W image gives the same (H // 8, W // 8) grid as the ViT's 8x8 patches.
- ``cnn32t``: 32 layers: ``cnn24`` plus the first two bottlenecks of ``layer3`` (stride 16,
  1024 channels) and a 2x2 transposed convolution back to the stride-8 grid.

Bottlenecks are torchvision's v1.5 (stride on the 3x3). Normalisation is GroupNorm instead of
batch norm, so the thesis's batch of one image trains without batch statistics.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from o4a_jax.nets.common import Network
from o4a_jax.nets.vit import normalize_images

# blocks per ResNet stage used by each baseline; a third stage means the transposed convolution
LAYOUTS = {"cnn24": (3, 4), "cnn32t": (3, 4, 2)}


@dataclasses.dataclass(frozen=True)
class PatchCNNConfig:
    """A baseline by name, with the ResNet-50 widths scaled by ``width / 64``.

    Attributes:
      name: "cnn24" or "cnn32t".
      width: channels of the stem (ResNet-50: 64; stage s has width * 2**s bottleneck channels
        and 4x as many outputs).
      groups: GroupNorm groups (fewer where a layer has fewer channels).
      dtype: compute dtype ("float32" or "bfloat16").
    """

    name: str = "cnn24"
    width: int = 64
    groups: int = 32
    dtype: str = "float32"

    def __post_init__(self):
        if self.name not in LAYOUTS:
            raise ValueError(f"unknown CNN baseline {self.name!r} (one of {sorted(LAYOUTS)})")
        if self.width < 1 or self.groups < 1:
            raise ValueError(f"PatchCNNConfig: width and groups must be positive: {self}")

    @property
    def features(self) -> int:
        """Channels of the output grid."""
        return self.width * 8  # layer2's output (cnn24) and the transposed conv's (cnn32t)


def _norm(channels: int, groups: int, name: str) -> nn.GroupNorm:
    g = groups
    while channels % g:
        g -= 1
    return nn.GroupNorm(num_groups=g, name=name)


class Bottleneck(nn.Module):
    planes: int
    stride: int
    groups: int
    dtype: jnp.dtype

    @nn.compact
    def __call__(self, x):
        out_ch = 4 * self.planes
        y = nn.Conv(self.planes, (1, 1), use_bias=False, dtype=self.dtype, name="conv1")(x)
        y = nn.relu(_norm(self.planes, self.groups, "norm1")(y))
        s = (self.stride, self.stride)
        y = nn.Conv(
            self.planes, (3, 3), s, padding=1, use_bias=False, dtype=self.dtype, name="conv2"
        )(y)
        y = nn.relu(_norm(self.planes, self.groups, "norm2")(y))
        y = nn.Conv(out_ch, (1, 1), use_bias=False, dtype=self.dtype, name="conv3")(y)
        y = _norm(out_ch, self.groups, "norm3")(y)
        if x.shape[-1] != out_ch or self.stride != 1:
            x = nn.Conv(out_ch, (1, 1), s, use_bias=False, dtype=self.dtype, name="down")(x)
            x = _norm(out_ch, self.groups, "down_norm")(x)
        return nn.relu(x + y)


class PatchCNN(nn.Module):
    """(B, H, W, 3) images -> (B, H // 8, W // 8, features) float32."""

    config: PatchCNNConfig

    @nn.compact
    def __call__(self, images: jax.Array) -> jax.Array:
        c = self.config
        dtype = jnp.dtype(c.dtype)
        x = normalize_images(images)
        b, h, w, _ = x.shape
        if h < 8 or w < 8:
            raise ValueError(f"images {(h, w)} smaller than one 8x8 patch")
        x = nn.Conv(c.width, (7, 7), (2, 2), padding=3, use_bias=False, dtype=dtype, name="stem")(
            x.astype(dtype)
        )
        x = nn.relu(_norm(c.width, c.groups, "stem_norm")(x))
        x = nn.max_pool(x, (3, 3), (2, 2), padding=((1, 1), (1, 1)))
        for stage, blocks in enumerate(LAYOUTS[c.name]):
            for i in range(blocks):
                stride = 2 if stage > 0 and i == 0 else 1
                x = Bottleneck(c.width * 2**stage, stride, c.groups, dtype, name=f"s{stage}_{i}")(x)
        if len(LAYOUTS[c.name]) == 3:
            x = nn.ConvTranspose(c.features, (2, 2), (2, 2), dtype=dtype, name="up")(x)
        return x[:, : h // 8, : w // 8].astype(jnp.float32)


def make_patch_cnn(config: PatchCNNConfig = PatchCNNConfig()) -> Network:
    """The baseline as ``(init, apply)``: ``init(key) -> {"params"}``;
    ``apply(variables, images (B, H, W, 3))`` -> (B, H // 8, W // 8, features)."""
    module = PatchCNN(config)

    @jax.jit
    def init(key):
        return module.init(key, jnp.zeros((1, 32, 32, 3), jnp.uint8))

    return Network(init=init, apply=module.apply)
