"""The im2col convolution against the stock lax.conv_general_dilated, values and gradients."""

import dataclasses
import functools

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax.nets import BackboneConfig, make_backbone
from o4a_jax.nets.conv import (
    Conv,
    conv2d,
    conv2d_reference,
    im2col,
    resolve_conv_impl,
    same_padding,
)


def _inputs(seed, n, h, w, cin, cout, kernel, dtype):
    """Random x (n, h, w, cin), kernel (kernel, kernel, cin, cout), and the generator.

    numpy draws them (and, from the generator, the cotangent), so that no jax.random program
    has to be compiled: the tests stay fast.
    """
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, h, w, cin), np.float32)
    k = rng.standard_normal((kernel, kernel, cin, cout), np.float32) / np.sqrt(kernel**2 * cin)
    return jnp.asarray(x, dtype), jnp.asarray(k, dtype), rng


@functools.partial(jax.jit, static_argnums=0)
def _all_vjps(strides, x, k, g):
    """(y, dx, dk) of the stock conv, then of ours with each input gradient, in one program."""
    fns = [conv2d_reference] + [
        functools.partial(conv2d, input_grad=method) for method in ("xla", "col2im")
    ]
    out = []
    for fn in fns:
        y, vjp = jax.vjp(lambda x, k, fn=fn: fn(x, k, strides), x, k)
        out.append((y, *vjp(g)))
    return out


def _compare(case, dtype):
    n, h, w, cin, cout, kernel, stride = case
    x, k, rng = _inputs(sum(case), n, h, w, cin, cout, kernel, dtype)
    ho, wo = -(-h // stride), -(-w // stride)
    g = jnp.asarray(rng.standard_normal((n, ho, wo, cout), np.float32), dtype)
    return _all_vjps((stride, stride), x, k, g), (n, ho, wo, cout)


def _close(actual, desired, rel):
    """|actual - desired| <= rel * max|desired| elementwise (a scale-aware tolerance)."""
    actual, desired = np.asarray(actual, np.float32), np.asarray(desired, np.float32)
    scale = np.max(np.abs(desired))
    assert scale > 0
    np.testing.assert_allclose(actual, desired, rtol=0, atol=rel * scale)


def _close_trees(actual, desired, rel):
    """Leafwise |actual - desired| <= rel * (the largest |entry| of the whole desired tree).

    One scale for the tree: some leaves are zero up to rounding (a conv bias before train-mode
    batch norm has no gradient), so a per-leaf relative test would compare rounding noise.
    """
    scale = max(float(np.max(np.abs(np.asarray(x, np.float32)))) for x in jax.tree.leaves(desired))
    assert scale > 0
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(
            np.asarray(a, np.float32), np.asarray(b, np.float32), rtol=0, atol=rel * scale
        ),
        actual,
        desired,
    )


# (n, h, w, cin, cout, kernel, stride): odd and even sizes, thin and wide channels (cin below
# and above the per-tap threshold), strides 1 and 2, kernels 2, 3 and 5.
CASES = [
    (2, 9, 9, 3, 8, 3, 1),
    (2, 8, 8, 3, 8, 3, 2),
    (2, 7, 10, 16, 12, 3, 2),
    (3, 10, 7, 8, 16, 3, 1),
    (2, 6, 6, 32, 24, 3, 1),
    (2, 6, 6, 8, 4, 2, 1),
    (2, 7, 7, 9, 5, 5, 2),
]


@pytest.mark.parametrize("case", CASES)
def test_float32_values_and_gradients_match_the_stock_conv(case):
    (stock, *ours), y_shape = _compare(case, jnp.float32)
    assert stock[0].shape == y_shape
    for variant in ours:
        for a, b in zip(variant, stock, strict=True):
            assert a.shape == b.shape and a.dtype == b.dtype == jnp.float32
            _close(a, b, 1e-5)


@pytest.mark.parametrize("case", [CASES[2], CASES[3]])
def test_bfloat16_matches_the_stock_conv_at_bf16_tolerance(case):
    (stock, *ours), _ = _compare(case, jnp.bfloat16)
    for variant in ours:
        for a, b in zip(variant, stock, strict=True):
            assert a.dtype == b.dtype == jnp.bfloat16
            _close(a, b, 2e-2)  # a few bf16 ulps (2^-8) of the largest entry


def test_same_padding_is_lax_rule():
    for size in range(1, 12):
        for kernel in range(1, 6):
            for stride in (1, 2, 3):
                out, (lo, hi) = same_padding(size, kernel, stride)
                ((lax_lo, lax_hi),) = jax.lax.padtype_to_pads((size,), (kernel,), (stride,), "SAME")
                assert (out, lo, hi) == (-(-size // stride), lax_lo, lax_hi)


def test_im2col_times_kernel_is_the_convolution():
    x, k, _ = _inputs(2, 2, 7, 6, 5, 4, 3, jnp.float32)
    patches = im2col(x, (3, 3), (2, 2))
    assert patches.shape == (2, 4, 3, 45)
    _close(patches @ k.reshape(-1, 4), conv2d_reference(x, k, (2, 2)), 1e-5)


def test_bad_inputs_are_named():
    x, k, _ = _inputs(3, 2, 6, 6, 4, 8, 3, jnp.float32)
    with pytest.raises(ValueError, match="NHWC"):
        conv2d(x[0], k, (1, 1))
    with pytest.raises(ValueError, match="HWIO"):
        conv2d(x, k[:, :, :3], (1, 1))
    with pytest.raises(TypeError, match="bfloat16"):
        conv2d(x, k.astype(jnp.bfloat16), (1, 1))
    with pytest.raises(ValueError, match="strides"):
        conv2d(x, k, (0, 1))
    with pytest.raises(ValueError, match="input_grad"):
        conv2d(x, k, (1, 1), input_grad="fft")


def _random_like(tree, seed, low=-1.0):
    """Fresh random values in [low, 1] (never all zeros) shaped like ``tree``'s leaves."""
    rng = np.random.default_rng(seed)
    return jax.tree.map(
        lambda a: jnp.asarray(rng.uniform(low, 1.0, a.shape).astype(np.float32), a.dtype), tree
    )


def test_module_has_nn_conv_parameters_and_values():
    x = jnp.asarray(np.random.default_rng(4).standard_normal((2, 9, 9, 5), np.float32))
    stock, ours = nn.Conv(7, (3, 3), strides=2), Conv(7, (3, 3), strides=2)
    # same names, shapes, dtypes and initial values from the same key
    chex.assert_trees_all_equal(stock.init(jax.random.key(5), x), ours.init(jax.random.key(5), x))
    params = _random_like(jax.eval_shape(stock.init, jax.random.key(5), x), 5)
    for dtype in (jnp.float32, jnp.bfloat16):
        y_stock, y_ours = jax.jit(
            lambda p, x, d=dtype: (
                stock.clone(dtype=d).apply(p, x),
                ours.clone(dtype=d).apply(p, x),
            )
        )(params, x)
        assert y_ours.dtype == y_stock.dtype == dtype
        _close(y_ours, y_stock, 1e-5 if dtype == jnp.float32 else 2e-2)


def test_resolve_conv_impl():
    assert resolve_conv_impl("auto", "cpu") == "im2col"
    assert resolve_conv_impl("auto", "gpu") == "xla"
    assert resolve_conv_impl("auto", "tpu") == "xla"
    assert resolve_conv_impl("xla", "cpu") == "xla"
    assert resolve_conv_impl("im2col", "gpu") == "im2col"
    assert resolve_conv_impl("auto") == resolve_conv_impl("auto", jax.default_backend())
    with pytest.raises(ValueError, match="conv_impl"):
        resolve_conv_impl("winograd")
    with pytest.raises(ValueError, match="conv_impl"):
        BackboneConfig(conv_impl="cudnn")
    with pytest.raises(ValueError, match="conv_input_grad"):
        BackboneConfig(conv_input_grad="xla_conv")


_SMALL = BackboneConfig(channels=(8, 16, 16), strides=(2, 1, 2), hidden=(32,), code_dim=8)


def _backbone_step(conv_impl, variables, obs, input_grad="xla"):
    """Codes, new batch stats and parameter gradients of a train-mode loss; and the HLO."""
    config = dataclasses.replace(_SMALL, conv_impl=conv_impl, conv_input_grad=input_grad)
    net = make_backbone(config, obs.shape[1:])

    def loss(params):
        codes, stats = net.apply({**variables, "params": params}, obs, train=True)
        return jnp.sum(jnp.sin(codes)), (codes, stats)

    compiled = jax.jit(jax.grad(loss, has_aux=True)).lower(variables["params"]).compile()
    grads, (codes, stats) = compiled(variables["params"])
    return grads, codes, stats, compiled.as_text(), net


def test_backbone_im2col_matches_xla_from_the_same_parameters():
    rng = np.random.default_rng(6)
    obs = jnp.asarray(rng.integers(0, 256, (6, 1, 16, 16, 3)), jnp.uint8)
    nets = {
        impl: make_backbone(dataclasses.replace(_SMALL, conv_impl=impl), (1, 16, 16, 3))
        for impl in ("xla", "im2col")
    }
    shapes = {impl: jax.eval_shape(net.init, jax.random.key(7)) for impl, net in nets.items()}
    chex.assert_trees_all_equal_shapes_and_dtypes(shapes["xla"], shapes["im2col"])
    assert jax.tree.structure(shapes["xla"]) == jax.tree.structure(shapes["im2col"])
    # parameters (biases and batch-norm scales included) random, running variances positive
    variables = {
        "params": _random_like(shapes["xla"]["params"], 7),
        "batch_stats": _random_like(shapes["xla"]["batch_stats"], 8, low=0.5),
    }
    g_xla, c_xla, s_xla, hlo_xla, net_xla = _backbone_step("xla", variables, obs)
    g_ours, c_ours, s_ours, hlo_ours, net_ours = _backbone_step("im2col", variables, obs)
    g_col, c_col, s_col, hlo_col, _ = _backbone_step("im2col", variables, obs, "col2im")
    # The options act (counted in the optimised programs): the stock step has 3 forward, 2
    # input-gradient (the first layer's is not needed) and 3 weight-gradient convolutions; ours
    # makes the weight gradients matmuls, and col2im the input gradients too.
    n_conv = [hlo.count(" convolution(") for hlo in (hlo_xla, hlo_ours, hlo_col)]
    assert n_conv == [8, 5, 3], n_conv
    assert hlo_ours.count(" dot(") > hlo_xla.count(" dot(")
    for codes, stats, grads in ((c_ours, s_ours, g_ours), (c_col, s_col, g_col)):
        _close(codes, c_xla, 1e-5)
        jax.tree.map(lambda a, b: _close(a, b, 1e-5), stats, s_xla)
        _close_trees(grads, g_xla, 1e-5)
    evaluate = jax.jit(lambda v, o: (net_xla.apply(v, o), net_ours.apply(v, o)))
    _close(*evaluate(variables, obs)[::-1], 1e-5)


def test_conv_bench_floor_counts_the_three_matmuls_of_every_layer():
    from experiments import conv_bench

    config = BackboneConfig(channels=(4, 8), strides=(4, 2), hidden=(8,), code_dim=4)
    row = conv_bench.floor_rows("tiny", config, images=2, size=16, repeats=1)
    # layer 0: 16 px / 4 -> 4x4 outputs, forward + weight gradient only (images need no grad)
    first = 2 * (2 * 4 * 4) * (9 * 3) * 4
    # layer 1: 4 px / 2 -> 2x2 outputs, all three matmuls
    second = 2 * (2 * 2 * 2) * (9 * 4) * 8
    assert row["conv_flop_per_step"] == 2 * first + 3 * second
    assert {"floor_cpu_s", "matmul_gflop_per_cpu_s"} <= set(row)
