"""A Vision Transformer with DINO's conventions, published as an ``(init, apply)`` pair.

ViT-S/8 (Dosovitskiy et al. 2021; Caron et al. 2021) by default: 8x8 patches, 384 dimensions,
6 heads, 12 pre-norm blocks (LayerNorm eps 1e-6, exact GELU, MLP ratio 4), a CLS token and
learned position embeddings. Parameter names follow the official PyTorch model one to one (see
:mod:`o4a_jax.nets.vit_weights`), so the public DINO weights load into it.

- Any input size: the position embeddings are stored on ``pos_grid`` (DINO's 28x28 for 224 px)
  and interpolated bicubically, as DINO's ``interpolate_pos_encoding`` does, to the input's
  patch grid, so the same weights run at 240p, 480p and 960p (30x40, 60x80, 120x160 patches for
  4:3 frames).
- Truncation: ``blocks`` runs the first b blocks of a ``depth``-block model (thesis 3.3.1.2).
- Attention maps: ``return_attention=True`` returns the CLS-to-patch attention of the last block
  run, per head (thesis Fig. 3.6).
- Memory: ``attention="chunked"`` processes queries in blocks of ``query_chunk`` (a stable
  softmax over all keys per block, recomputed in the backward pass), so 960p frames (19,200
  tokens) need O(chunk x tokens) memory per head instead of O(tokens^2); ``"fused"`` calls
  ``jax.nn.dot_product_attention`` (``fused_implementation="cudnn"``: the cuDNN flash kernel on
  NVIDIA GPUs); ``"plain"`` is the textbook softmax, kept as the oracle.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from o4a_jax.nets.common import Network

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
ATTENTION = ("chunked", "plain", "fused")

# Named sizes: (width, depth, heads). "vit_nano8" is for tests.
VARIANTS = {
    "vit_s8": (384, 12, 6),
    "vit_ti8": (192, 12, 3),
    "vit_nano8": (32, 2, 2),
}


@dataclasses.dataclass(frozen=True)
class ViTConfig:
    """Sizes and kernels of a ViT (hashable: a static argument).

    Attributes:
      width: token dimension D.
      depth: blocks of the architecture (12 for ViT-S/8).
      num_heads: attention heads (D must divide evenly).
      mlp_ratio: hidden width of each block's MLP, as a multiple of D.
      patch: patch size p, pixels.
      pos_grid: (rows, cols) of the stored position embeddings (DINO: 28x28, from 224 px).
      blocks: truncation: run only the first ``blocks`` blocks (None: all ``depth``); only
        those blocks have parameters.
      final_norm: apply the last LayerNorm to the output tokens (DINO's ``norm``, which its
        ``get_intermediate_layers`` applies at every depth).
      ln_eps: LayerNorm epsilon.
      attention: "chunked", "plain" or "fused" (see the module docstring).
      query_chunk: queries per block of the chunked attention.
      fused_implementation: ``jax.nn.dot_product_attention``'s implementation for "fused":
        None (XLA picks), "xla" or "cudnn" (GPU only; inputs cast to bfloat16).
      dtype: compute dtype of the matrix products ("float32" or "bfloat16"); parameters,
        LayerNorm statistics, softmax and the residual stream stay float32.
    """

    width: int = 384
    depth: int = 12
    num_heads: int = 6
    mlp_ratio: float = 4.0
    patch: int = 8
    pos_grid: tuple[int, int] = (28, 28)
    blocks: int | None = None
    final_norm: bool = True
    ln_eps: float = 1e-6
    attention: str = "chunked"
    query_chunk: int = 512
    fused_implementation: str | None = None
    dtype: str = "float32"

    def __post_init__(self):
        if self.width % self.num_heads:
            raise ValueError(f"ViTConfig: width {self.width} not divisible by {self.num_heads}")
        if self.blocks is not None and not 1 <= self.blocks <= self.depth:
            raise ValueError(f"ViTConfig: blocks must be in 1..{self.depth}, got {self.blocks}")
        if self.attention not in ATTENTION:
            raise ValueError(f"ViTConfig.attention must be in {ATTENTION}, got {self.attention}")
        if self.fused_implementation not in (None, "xla", "cudnn"):
            raise ValueError(f"unknown fused_implementation {self.fused_implementation!r}")
        if self.query_chunk < 1 or self.patch < 1 or min(self.pos_grid) < 1:
            raise ValueError(f"ViTConfig: query_chunk, patch, pos_grid must be positive: {self}")
        if self.dtype not in ("float32", "bfloat16"):
            raise ValueError(f"ViTConfig.dtype must be float32 or bfloat16, got {self.dtype}")

    @property
    def num_blocks(self) -> int:
        """Blocks actually run (the truncation)."""
        return self.depth if self.blocks is None else self.blocks

    @property
    def mlp_dim(self) -> int:
        return int(round(self.width * self.mlp_ratio))

    @staticmethod
    def named(name: str, **overrides) -> ViTConfig:
        """A config by variant name ("vit_s8", "vit_ti8", "vit_nano8"), fields overridable."""
        if name not in VARIANTS:
            raise ValueError(f"unknown ViT variant {name!r} (one of {sorted(VARIANTS)})")
        width, depth, heads = VARIANTS[name]
        return ViTConfig(**{"width": width, "depth": depth, "num_heads": heads, **overrides})


class ViTOutput(NamedTuple):
    """What the ViT returns for a batch of B images on a (gh, gw) patch grid.

    Attributes:
      cls: (B, D) the CLS token.
      patches: (B, gh, gw, D) patch tokens.
      attention: (B, heads, gh, gw) CLS-to-patch attention of the last block run (the softmax
        row of the CLS query, its own key left out), or None unless requested.
      intermediate: (L, B, gh, gw, D) the patch tokens after each of the L blocks run (with
        the final norm, as DINO's ``get_intermediate_layers``), or None unless requested.
    """

    cls: jax.Array
    patches: jax.Array
    attention: jax.Array | None
    intermediate: jax.Array | None = None


# ---------------------------------------------------------------------------------------------
# Position embeddings at any grid: DINO's bicubic interpolation.

# DINO's interpolate_pos_encoding adds 0.1 to the target grid before forming the scale factor
# (to dodge floating-point floor errors in PyTorch's output-size computation); that scale then
# also sets PyTorch's sampling positions, so we use it too.
DINO_SCALE_OFFSET = 0.1
_CUBIC_A = -0.75  # PyTorch's bicubic kernel constant


def bicubic_matrix(n_in: int, n_out: int, offset: float = DINO_SCALE_OFFSET) -> np.ndarray:
    """(n_out, n_in) weights of PyTorch's 1-D bicubic resampling (align_corners=False).

    Output index i samples the input at ``(i + 0.5) * n_in / (n_out + offset) - 0.5`` with the
    cubic convolution kernel (A = -0.75), indices clamped to the border, as
    ``torch.nn.functional.interpolate(mode="bicubic", scale_factor=(n_out + offset) / n_in)``.
    """
    scale = n_in / (n_out + offset)
    real = scale * (np.arange(n_out) + 0.5) - 0.5
    base = np.floor(real)
    t = real - base

    def near(x):  # |x| <= 1
        return ((_CUBIC_A + 2) * x - (_CUBIC_A + 3)) * x * x + 1

    def far(x):  # 1 < |x| < 2
        return ((_CUBIC_A * x - 5 * _CUBIC_A) * x + 8 * _CUBIC_A) * x - 4 * _CUBIC_A

    weights = np.stack([far(t + 1), near(t), near(1 - t), far(2 - t)], axis=1)
    m = np.zeros((n_out, n_in), np.float64)
    for j in range(4):
        idx = np.clip(base.astype(np.int64) - 1 + j, 0, n_in - 1)
        np.add.at(m, (np.arange(n_out), idx), weights[:, j])
    return m.astype(np.float32)


def interpolate_pos_embed(
    pos: jax.Array, src_grid: tuple[int, int], dst_grid: tuple[int, int]
) -> jax.Array:
    """Resamples patch position embeddings from ``src_grid`` to ``dst_grid``.

    Args:
      pos: (src_rows * src_cols, D) patch embeddings (no CLS), row-major.
      src_grid, dst_grid: (rows, cols).

    Returns:
      (dst_rows * dst_cols, D); ``pos`` itself when the grids are equal (as DINO).

    DINO passes the width ratio as the scale of the rows' axis, which for non-square inputs
    lays the interpolated grid out transposed; we scale rows by rows and columns by columns.
    """
    if tuple(src_grid) == tuple(dst_grid):
        return pos
    (hs, ws), (hd, wd) = src_grid, dst_grid
    if pos.shape[0] != hs * ws:
        raise ValueError(f"{pos.shape[0]} position embeddings do not fill a {hs}x{ws} grid")
    grid = pos.reshape(hs, ws, -1).astype(jnp.float32)
    mh, mw = jnp.asarray(bicubic_matrix(hs, hd)), jnp.asarray(bicubic_matrix(ws, wd))
    out = jnp.einsum("ij,jkd,lk->ild", mh, grid, mw, precision=jax.lax.Precision.HIGHEST)
    return out.reshape(hd * wd, -1).astype(pos.dtype)


# ---------------------------------------------------------------------------------------------
# Attention kernels on (B, T, heads, head_dim) queries, keys and values.


def plain_attention(q: jax.Array, k: jax.Array, v: jax.Array) -> jax.Array:
    """softmax(q k^T / sqrt(d)) v over all T x T pairs at once (the oracle).

    Args:
      q, k, v: (B, T, H, d).

    Returns:
      (B, T, H, d).
    """
    s = jnp.einsum("bqhd,bkhd->bhqk", q, k, preferred_element_type=jnp.float32)
    p = jax.nn.softmax(s * q.shape[-1] ** -0.5, axis=-1)
    return jnp.einsum("bhqk,bkhd->bqhd", p.astype(v.dtype), v)


def chunked_attention(q: jax.Array, k: jax.Array, v: jax.Array, chunk: int) -> jax.Array:
    """The same softmax attention, ``chunk`` queries at a time.

    Each block's scores (B, H, chunk, T) get a max-subtracted softmax over all keys, so the
    result equals :func:`plain_attention` while holding one block of scores at a time; the
    block is rematerialised in the backward pass, so training memory stays O(chunk x T) too.

    Args:
      q, k, v: (B, T, H, d).
      chunk: queries per block.

    Returns:
      (B, T, H, d).
    """
    b, t, h, d = q.shape
    if t <= chunk:
        return plain_attention(q, k, v)
    n = -(-t // chunk)
    q = jnp.pad(q, ((0, 0), (0, n * chunk - t), (0, 0), (0, 0)))
    q = jnp.moveaxis(q.reshape(b, n, chunk, h, d), 1, 0)  # (n, B, chunk, H, d)

    @jax.checkpoint
    def block(qc):
        return plain_attention(qc, k, v)

    out = jax.lax.map(block, q)  # (n, B, chunk, H, d)
    return jnp.moveaxis(out, 0, 1).reshape(b, n * chunk, h, d)[:, :t]


def fused_attention(q, k, v, implementation: str | None) -> jax.Array:
    """``jax.nn.dot_product_attention`` (cuDNN's fused kernel for ``"cudnn"``, in bfloat16)."""
    dtype = q.dtype
    if implementation == "cudnn" and dtype not in (jnp.bfloat16, jnp.float16):
        q, k, v = (x.astype(jnp.bfloat16) for x in (q, k, v))
    return jax.nn.dot_product_attention(q, k, v, implementation=implementation).astype(dtype)


def cls_attention(q: jax.Array, k: jax.Array) -> jax.Array:
    """(B, H, T - 1) the CLS query's attention over the patch keys (token 0 is CLS)."""
    s = jnp.einsum("bhd,bkhd->bhk", q[:, 0], k, preferred_element_type=jnp.float32)
    return jax.nn.softmax(s * q.shape[-1] ** -0.5, axis=-1)[..., 1:]


# ---------------------------------------------------------------------------------------------
# The modules.

_trunc = nn.initializers.truncated_normal(0.02)


def _dense(features: int, dtype, name: str) -> nn.Dense:
    return nn.Dense(features, dtype=dtype, kernel_init=_trunc, name=name)


class Block(nn.Module):
    """One pre-norm transformer block: x + attn(norm1(x)), then + mlp(norm2(x))."""

    config: ViTConfig

    @nn.compact
    def __call__(self, x: jax.Array, return_attention: bool = False):
        """(B, T, D) tokens -> ((B, T, D), (B, H, T - 1) CLS attention or None)."""
        c = self.config
        dtype = jnp.dtype(c.dtype)
        b, t, width = x.shape
        heads = c.num_heads
        y = nn.LayerNorm(epsilon=c.ln_eps, dtype=dtype, name="norm1")(x)
        # PyTorch's qkv layout: (3, heads, head_dim) along the output features
        qkv = _dense(3 * width, dtype, "qkv")(y).reshape(b, t, 3, heads, width // heads)
        q, k, v = qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2]
        if c.attention == "plain":
            o = plain_attention(q, k, v)
        elif c.attention == "chunked":
            o = chunked_attention(q, k, v, c.query_chunk)
        else:
            o = fused_attention(q, k, v, c.fused_implementation)
        x = x + _dense(width, dtype, "proj")(o.reshape(b, t, width))
        y = nn.LayerNorm(epsilon=c.ln_eps, dtype=dtype, name="norm2")(x)
        y = nn.gelu(_dense(c.mlp_dim, dtype, "fc1")(y), approximate=False)
        x = x + _dense(width, dtype, "fc2")(y)
        return x.astype(jnp.float32), cls_attention(q, k) if return_attention else None


def normalize_images(images: jax.Array) -> jax.Array:
    """(B, H, W, 3) uint8 (0..255) or float (0..1) -> ImageNet-normalised float32."""
    if images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"expected (B, H, W, 3) images, got shape {images.shape}")
    if images.dtype == jnp.uint8:
        x = images.astype(jnp.float32) / 255.0
    elif jnp.issubdtype(images.dtype, jnp.floating):
        x = images.astype(jnp.float32)
    else:
        raise TypeError(f"images must be uint8 or float, got {images.dtype}")
    mean = jnp.asarray(IMAGENET_MEAN).reshape(1, 1, 1, 3)
    return (x - mean) / jnp.asarray(IMAGENET_STD).reshape(1, 1, 1, 3)


class ViT(nn.Module):
    """(B, H, W, 3) images -> :class:`ViTOutput` on the (H // p, W // p) patch grid."""

    config: ViTConfig

    @nn.compact
    def __call__(
        self, images: jax.Array, return_attention: bool = False, return_intermediate: bool = False
    ) -> ViTOutput:
        c = self.config
        dtype = jnp.dtype(c.dtype)
        x = normalize_images(images)
        if x.shape[1] < c.patch or x.shape[2] < c.patch:
            raise ValueError(f"images {x.shape[1:3]} smaller than one {c.patch}px patch")
        x = nn.Conv(
            c.width,
            (c.patch, c.patch),
            strides=(c.patch, c.patch),
            padding="VALID",
            dtype=dtype,
            kernel_init=_trunc,
            name="patch_embed",
        )(x.astype(dtype))
        b, gh, gw, width = x.shape
        cls = self.param("cls_token", _trunc, (width,))
        pos = self.param("pos_embed", _trunc, (1 + c.pos_grid[0] * c.pos_grid[1], width))
        patch_pos = interpolate_pos_embed(pos[1:], c.pos_grid, (gh, gw))
        tokens = jnp.concatenate(
            [
                jnp.broadcast_to(cls + pos[0], (b, 1, width)),
                x.reshape(b, gh * gw, width).astype(jnp.float32) + patch_pos[None],
            ],
            axis=1,
        )
        attention = None
        norm = nn.LayerNorm(epsilon=c.ln_eps, name="norm") if c.final_norm else (lambda t: t)
        layers = []
        for i in range(c.num_blocks):
            last = i == c.num_blocks - 1
            tokens, attn = Block(c, name=f"block_{i}")(tokens, return_attention and last)
            if attn is not None:
                attention = attn.reshape(b, c.num_heads, gh, gw)
            if return_intermediate:
                layers.append(norm(tokens)[:, 1:].reshape(b, gh, gw, width))
        tokens = norm(tokens)
        intermediate = jnp.stack(layers) if return_intermediate else None
        patches = tokens[:, 1:].reshape(b, gh, gw, width)
        return ViTOutput(tokens[:, 0], patches, attention, intermediate)


def make_vit(config: ViTConfig = ViTConfig()) -> Network:
    """The ViT as ``(init, apply)``.

    Returns:
      ``init(key) -> {"params": ...}`` (built at the native ``pos_grid`` size);
      ``apply(variables, images (B, H, W, 3) uint8 or [0, 1] float, return_attention=False,
      return_intermediate=False)`` -> :class:`ViTOutput`. Any H, W >= p: pixels past the last
      full patch are dropped.
    """
    module = ViT(config)

    @jax.jit  # one compile instead of an eager dispatch per operation
    def init(key: jax.Array):
        h, w = config.pos_grid[0] * config.patch, config.pos_grid[1] * config.patch
        return module.init(key, jnp.zeros((1, h, w, 3), jnp.uint8))

    def apply(
        variables, images: jax.Array, return_attention=False, return_intermediate=False
    ) -> ViTOutput:
        return module.apply(variables, images, return_attention, return_intermediate)

    return Network(init=init, apply=apply)


def truncate(params, blocks: int):
    """The parameters of the first ``blocks`` blocks (plus embeddings and final norm)."""
    present = sorted(int(k.split("_")[1]) for k in params if k.startswith("block_"))
    if blocks < 1 or blocks > len(present):
        raise ValueError(f"cannot truncate {len(present)} blocks to {blocks}")
    return {k: v for k, v in params.items() if not k.startswith("block_") or int(k[6:]) < blocks}


def count_params(tree) -> int:
    """Number of scalars in a pytree of arrays."""
    return int(sum(math.prod(np.shape(x)) for x in jax.tree.leaves(tree)))
