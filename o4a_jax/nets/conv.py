"""2-D convolution with a weight gradient built from shifted slices and matmuls, for XLA:CPU.

XLA's CPU backend runs the forward convolution and its input gradient close to matmul speed, but
computes the filter (weight) gradient as a convolution over the batch with badly laid-out
operands: for the maze backbone it is most of a training step. :func:`conv2d` keeps XLA's
forward pass and (by default) its input gradient, both measured fastest here, and replaces the
weight gradient by matmuls over shifted, strided slices of the padded input ("im2col"):

    dW[dy, dx] = sum_{n, i, j} x_pad[n, s*i + dy, s*j + dx, :] (outer) g[n, i, j, :]

With ``cin >= _TAPS_MIN_CIN`` input channels it is one ``dot_general`` per tap (kh * kw of them,
each contracting a slice (N, Ho, Wo, cin) with g (N, Ho, Wo, cout) over (N, Ho, Wo)); with fewer,
the taps are concatenated into patches (N, Ho, Wo, kh * kw * cin) and contracted in one matmul.

Measured on the 2-core AMD EPYC development machine (CPU milliseconds per call, the minimum of 5,
so that the other users' load does not count; jax 0.10.2, float32, 3x3 kernels), the stock
weight gradient against the variants tried (`experiments/results/conv_bench_cpu.md` has the
benchmark of whole training steps):

    layer (N, H, cin->cout, stride)  forward  input grad  stock wgrad  taps  patches+1 matmul
    128, 64,   3->32,  2                 11        --          60        55         19
    128, 32,  32->32,  1                 82        70         456       172        289
    128, 32,  32->64,  2                 41        53         138        78         91
    128, 16,  64->64,  1                 71        66         246       121        169
    128, 16, 64->128,  2                 32        35          50        43         59
    128,  8, 128->128, 1                 60        59          83        87        113

Also tried and slower: patches laid out (kh*kw*cin, N*Ho*Wo) from a transposed input; the
taps as flat offsets into the padded image (one matmul of 3x-expanded operands); an im2col
forward pass (2-3x slower than XLA's); Winograd F(2x2, 3x3) through autodiff (faster forward at
64-128 channels, slower at 32 and in the backward pass, its transforms running at memory
speed). XLA picks the operand layouts of every matmul here, and would transpose a
(N*Ho*Wo, kh*kw*cin) patch matrix before contracting its long axis: per-tap matmuls avoid that.

The input gradient has two forms (``input_grad``): XLA's transposed convolution ("xla", the
fastest in a Python loop of jitted steps), or "col2im": one matmul g @ kernel^T into
(N, Ho, Wo, kh * kw * cin), then strided adds back into place (1.3-2x slower per call at the
thesis size). XLA:CPU runs backward convolutions inside ``lax.scan`` many times slower than
outside; with "col2im" no convolution is left in the backward pass, and a 10-step scan of the
quick preset's backbone step ran no slower than the Python loop
(`experiments/results/conv_bench_cpu.md`).

Forward-mode differentiation (``jax.jvp``) is not defined through the custom VJP; use the stock
path (``conv_impl="xla"`` in the backbone) for that.

Padding is 'SAME' exactly as ``lax.conv_general_dilated`` (and so ``flax.linen.Conv``) pads:
total ``max((ceil(n / s) - 1) * s + k - n, 0)``, the lower half rounded down. Any kernel size and
stride works. Inputs in bfloat16 are multiplied in bfloat16 and accumulated in float32.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax import lax

_DIMENSION_NUMBERS = ("NHWC", "HWIO", "NHWC")
_TAPS_MIN_CIN = 8  # below this, per-tap matmuls are too thin: one matmul over all patches

Pads = tuple[tuple[int, int], tuple[int, int]]


def same_padding(size: int, kernel: int, stride: int) -> tuple[int, tuple[int, int]]:
    """Output length and (low, high) padding of the 'SAME' rule along one spatial axis."""
    out = -(-size // stride)
    total = max((out - 1) * stride + kernel - size, 0)
    return out, (total // 2, total - total // 2)


def _geometry(x_shape, kernel_shape, strides) -> tuple[tuple[int, int], Pads]:
    (_, h, w, _), (kh, kw) = x_shape, kernel_shape[:2]
    ho, pad_h = same_padding(h, kh, strides[0])
    wo, pad_w = same_padding(w, kw, strides[1])
    return (ho, wo), (pad_h, pad_w)


def _check(x: jax.Array, kernel: jax.Array, strides) -> tuple[int, int]:
    if x.ndim != 4:
        raise ValueError(f"conv2d expects NHWC input (N, H, W, C), got shape {x.shape}")
    if kernel.ndim != 4 or kernel.shape[2] != x.shape[3]:
        raise ValueError(
            f"conv2d expects an HWIO kernel (kh, kw, {x.shape[3]}, cout), got {kernel.shape}"
        )
    if x.dtype != kernel.dtype:
        raise TypeError(f"conv2d: input is {x.dtype} but kernel is {kernel.dtype}")
    strides = tuple(int(s) for s in strides)
    if len(strides) != 2 or min(strides) < 1:
        raise ValueError(f"conv2d expects two positive strides, got {strides}")
    return strides


def conv2d_reference(x: jax.Array, kernel: jax.Array, strides: Sequence[int]) -> jax.Array:
    """The stock op: ``lax.conv_general_dilated`` with 'SAME' padding (and its autodiff).

    Args:
      x: (N, H, W, cin) input.
      kernel: (kh, kw, cin, cout) filters, same dtype as ``x``.
      strides: (sh, sw).

    Returns:
      (N, ceil(H / sh), ceil(W / sw), cout) in ``x.dtype``, exactly as ``nn.Conv`` computes it.
    """
    strides = _check(x, kernel, strides)
    _, pads = _geometry(x.shape, kernel.shape, strides)
    return lax.conv_general_dilated(x, kernel, strides, pads, dimension_numbers=_DIMENSION_NUMBERS)


def _xla_conv(x, kernel, strides):
    _, pads = _geometry(x.shape, kernel.shape, strides)
    y = lax.conv_general_dilated(
        x,
        kernel,
        strides,
        pads,
        dimension_numbers=_DIMENSION_NUMBERS,
        preferred_element_type=jnp.float32,
    )
    return y.astype(x.dtype)


def _tap_slices(x, kernel_shape, strides):
    """The kh * kw shifted, strided slices (N, Ho, Wo, cin) of the padded input, (dy, dx) order."""
    n, _, _, c = x.shape
    kh, kw = kernel_shape[:2]
    (ho, wo), (pad_h, pad_w) = _geometry(x.shape, kernel_shape, strides)
    xp = jnp.pad(x, ((0, 0), pad_h, pad_w, (0, 0)))
    sh, sw = strides
    return [
        lax.slice(
            xp,
            (0, dy, dx, 0),
            (n, dy + (ho - 1) * sh + 1, dx + (wo - 1) * sw + 1, c),
            (1, sh, sw, 1),
        )
        for dy in range(kh)
        for dx in range(kw)
    ]


def im2col(x: jax.Array, kernel_size: Sequence[int], strides: Sequence[int]) -> jax.Array:
    """Patches (N, Ho, Wo, kh * kw * C) of x (N, H, W, C) under 'SAME' padding.

    The last axis is ordered (dy, dx, c), the row-major order of an HWIO kernel's first three
    axes, so ``im2col(x) @ kernel.reshape(-1, cout)`` is the convolution.
    """
    kernel_shape = (*kernel_size, x.shape[-1], 0)
    return jnp.concatenate(_tap_slices(x, kernel_shape, tuple(strides)), axis=-1)


def _weight_grad(x, g, kernel_shape, strides):
    """dL/dkernel (kh, kw, cin, cout) in float32 from the input x and the output cotangent g."""
    kh, kw, cin, cout = kernel_shape
    over_pixels = (((0, 1, 2), (0, 1, 2)), ((), ()))
    if cin >= _TAPS_MIN_CIN:
        taps = [
            lax.dot_general(g, tap, over_pixels, preferred_element_type=jnp.float32)
            for tap in _tap_slices(x, kernel_shape, strides)
        ]  # kh * kw of (cout, cin)
        return jnp.stack(taps).reshape(kh, kw, cout, cin).transpose(0, 1, 3, 2)
    patches = jnp.concatenate(_tap_slices(x, kernel_shape, strides), axis=-1)
    dk = lax.dot_general(patches, g, over_pixels, preferred_element_type=jnp.float32)
    return dk.reshape(kh, kw, cin, cout)


def _col2im_input_grad(g, kernel, x_shape, strides):
    """dL/dx (N, H, W, cin) as one matmul into patches, then kh * kw strided adds.

    cols = g @ kernel^T holds each output pixel's contribution to its kh x kw window; each tap's
    slice goes back to its place with an interior-padded ``lax.pad`` (stride - 1 zeros between
    pixels), and the padded border is cut off.
    """
    kh, kw, cin, cout = kernel.shape
    n, h, w, _ = x_shape
    (ho, wo), (pad_h, pad_w) = _geometry(x_shape, kernel.shape, strides)
    cols = lax.dot_general(
        g, kernel.reshape(kh * kw * cin, cout), (((3,), (1,)), ((), ())),
        preferred_element_type=jnp.float32,
    ).reshape(n, ho, wo, kh, kw, cin)  # fmt: skip
    hp, wp = h + sum(pad_h), w + sum(pad_w)
    sh, sw = strides
    zero = jnp.zeros((), cols.dtype)
    dx = None
    for dy in range(kh):
        for dx_ in range(kw):
            rows = (dy, hp - dy - (ho - 1) * sh - 1, sh - 1)
            columns = (dx_, wp - dx_ - (wo - 1) * sw - 1, sw - 1)
            piece = lax.pad(cols[:, :, :, dy, dx_], zero, ((0, 0, 0), rows, columns, (0, 0, 0)))
            dx = piece if dx is None else dx + piece
    return dx[:, pad_h[0] : pad_h[0] + h, pad_w[0] : pad_w[0] + w]


INPUT_GRADS = ("xla", "col2im")


CONV_IMPLS = ("auto", "xla", "im2col")


def resolve_conv_impl(conv_impl: str, backend: str | None = None) -> str:
    """The convolution path a backbone uses: "xla" (stock ``nn.Conv``) or "im2col".

    "auto" picks "im2col" on the CPU backend, where XLA's filter gradient is slow
    (experiments/results/conv_bench_cpu.md), and "xla" on every other backend.

    Args:
      conv_impl: "auto", "xla" or "im2col".
      backend: the platform deciding "auto"; ``jax.default_backend()`` when None.
    """
    if conv_impl not in CONV_IMPLS:
        raise ValueError(f"conv_impl must be one of {CONV_IMPLS}, got {conv_impl!r}")
    if conv_impl != "auto":
        return conv_impl
    backend = jax.default_backend() if backend is None else backend
    return "im2col" if backend == "cpu" else "xla"


def check_conv_options(owner: str, conv_impl: str, input_grad: str) -> None:
    """Raises a ValueError naming ``owner`` (a config class) for an unknown conv_impl or
    conv_input_grad."""
    if conv_impl not in CONV_IMPLS:
        raise ValueError(f"{owner}: conv_impl must be one of {CONV_IMPLS}, got {conv_impl!r}")
    if input_grad not in INPUT_GRADS:
        raise ValueError(
            f"{owner}: conv_input_grad must be one of {INPUT_GRADS}, got {input_grad!r}"
        )


def conv_module(conv_impl: str, input_grad: str = "xla"):
    """The 2-D convolution module ``conv_impl`` names (resolved at call time, so call it while
    tracing): ``flax.linen.Conv``, or :class:`Conv` with ``input_grad``; both take
    ``(features, kernel_size, strides=..., ...)`` and build the same parameters."""
    if resolve_conv_impl(conv_impl) == "xla":
        return nn.Conv
    return functools.partial(Conv, input_grad=input_grad)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _conv2d(x, kernel, strides, input_grad):
    return _xla_conv(x, kernel, strides)


def _conv2d_fwd(x, kernel, strides, input_grad):
    return _xla_conv(x, kernel, strides), (x, kernel)


def _conv2d_bwd(strides, input_grad, residuals, g):
    x, kernel = residuals
    if input_grad == "col2im":
        dx = _col2im_input_grad(g, kernel, x.shape, strides).astype(x.dtype)
    else:
        _, input_vjp = jax.vjp(lambda x: _xla_conv(x, kernel, strides), x)
        (dx,) = input_vjp(g)
    dk = _weight_grad(x, g, kernel.shape, strides)
    return dx, dk.astype(kernel.dtype)


_conv2d.defvjp(_conv2d_fwd, _conv2d_bwd)


def conv2d(
    x: jax.Array, kernel: jax.Array, strides: Sequence[int], input_grad: str = "xla"
) -> jax.Array:
    """'SAME' convolution, values as :func:`conv2d_reference`, weight gradient by im2col.

    Args:
      x: (N, H, W, cin) input (float32 or bfloat16).
      kernel: (kh, kw, cin, cout) filters, same dtype as ``x``.
      strides: (sh, sw).
      input_grad: how dL/dx is computed: "xla" (XLA's transposed convolution, the fastest in
        a Python loop of jitted steps) or "col2im" (a matmul and strided adds: a little slower
        there, but the only form that stays fast inside ``lax.scan`` on XLA:CPU, where XLA's
        backward convolutions slow down many times over).

    Returns:
      (N, ceil(H / sh), ceil(W / sw), cout) in ``x.dtype``.
    """
    strides = _check(x, kernel, strides)
    if input_grad not in INPUT_GRADS:
        raise ValueError(f"conv2d: input_grad must be one of {INPUT_GRADS}, got {input_grad!r}")
    return _conv2d(x, kernel, strides, input_grad)


class Conv(nn.Module):
    """A drop-in for ``flax.linen.Conv`` (padding 'SAME') that trains through :func:`conv2d`.

    Same parameters (``kernel`` (kh, kw, cin, features), ``bias`` (features,)), initialisers,
    dtype promotion and values as ``nn.Conv``, so checkpoints of either load in the other.

    Attributes:
      features: output channels.
      kernel_size: (kh, kw).
      strides: an int or (sh, sw).
      use_bias: add a learned bias.
      dtype: the compute dtype (None: promote the input's and parameters' dtypes).
      param_dtype: the parameters' dtype.
      kernel_init, bias_init: initialisers, ``nn.Conv``'s by default.
      input_grad: "xla" or "col2im", as in :func:`conv2d`.
    """

    features: int
    kernel_size: Sequence[int]
    strides: int | Sequence[int] = 1
    use_bias: bool = True
    dtype: jnp.dtype | None = None
    param_dtype: jnp.dtype = jnp.float32
    kernel_init: nn.initializers.Initializer = nn.linear.default_kernel_init
    bias_init: nn.initializers.Initializer = nn.initializers.zeros_init()
    input_grad: str = "xla"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """x (N, H, W, cin) -> (N, ceil(H / sh), ceil(W / sw), features)."""
        if x.ndim != 4:
            raise ValueError(f"Conv expects NHWC input (N, H, W, C), got shape {x.shape}")
        strides = (self.strides,) * 2 if isinstance(self.strides, int) else tuple(self.strides)
        kernel_shape = (*self.kernel_size, x.shape[-1], self.features)
        kernel = self.param("kernel", self.kernel_init, kernel_shape, self.param_dtype)
        bias = (
            self.param("bias", self.bias_init, (self.features,), self.param_dtype)
            if self.use_bias
            else None
        )
        x, kernel, bias = nn.dtypes.promote_dtype(x, kernel, bias, dtype=self.dtype)
        y = conv2d(x, kernel, strides, self.input_grad)
        return y if bias is None else y + bias.reshape(1, 1, 1, -1)
