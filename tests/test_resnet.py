"""The indoor ResNet backbone: shapes, camera fusion, functional batch norm, bf16 compute."""

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax.nets import ResNetConfig, make_backbone

TINY = ResNetConfig(
    stage_widths=(4, 8), blocks_per_stage=(1, 1), stem_width=4, fusion_channels=(4, 2),
    code_dim=6,
)  # fmt: skip


def _obs(seed, b=3, k=2, s=24):
    return jnp.asarray(np.random.default_rng(seed).integers(0, 255, (b, k, s, s, 3)), jnp.uint8)


@functools.lru_cache
def _net(cfg=TINY):
    net = make_backbone(cfg, (2, 24, 24, 3))
    apply = jax.jit(net.apply, static_argnames="train")
    return net, apply


@functools.lru_cache
def _variables(seed):
    return jax.jit(_net()[0].init)(jax.random.key(seed))


def test_codes_shape_dtype_and_batch_norm_state():
    net, apply = _net()
    variables = _variables(0)
    obs = _obs(0)
    codes = apply(variables, obs)
    chex.assert_shape(codes, (3, 6))
    assert codes.dtype == jnp.float32 and np.isfinite(np.asarray(codes)).all()
    codes_t, stats = apply(variables, obs, train=True)
    chex.assert_trees_all_equal_shapes(stats, variables["batch_stats"])
    assert not np.allclose(stats["stem_bn"]["mean"], variables["batch_stats"]["stem_bn"]["mean"])
    assert not np.allclose(codes_t, codes)  # batch statistics, not the running ones


def test_cameras_are_fused_in_order():
    net, apply = _net()
    variables = _variables(0)
    obs = _obs(1)
    swapped = obs[:, ::-1]
    a, b = apply(variables, obs), apply(variables, swapped)
    assert not np.allclose(a, b)  # front and back are different channels, not a bag
    # One example does not depend on the others of the batch in eval mode.
    np.testing.assert_allclose(apply(variables, obs[:1])[0], a[0], rtol=1e-5, atol=1e-6)


def test_bfloat16_compute_keeps_float32_params_and_codes():
    cfg = dataclasses.replace(TINY, compute_dtype="bfloat16")
    net, apply = _net(cfg)
    variables = _variables(0)  # the same parameter tree as the float32 network's
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(variables["params"]))
    jaxpr = str(jax.make_jaxpr(lambda v, o: net.apply(v, o))(variables, _obs(2)))
    assert "bf16" not in str(jax.make_jaxpr(lambda v, o: _net()[0].apply(v, o))(variables, _obs(2)))
    assert "bf16" in jaxpr
    codes = apply(variables, _obs(2))
    assert codes.dtype == jnp.float32
    ref = _net()[1](variables, _obs(2))
    np.testing.assert_allclose(codes, ref, rtol=0.1, atol=0.05)


def test_resnet18_at_the_thesis_size():
    net = make_backbone(ResNetConfig(), (2, 96, 96, 3))
    shapes = jax.eval_shape(net.init, jax.random.key(0))
    n = sum(np.prod(x.shape) for x in jax.tree.leaves(shapes["params"]))
    assert 11.0e6 < n < 11.5e6  # ResNet-18's 11.2M trunk parameters, plus the small fusion
    out = jax.eval_shape(net.apply, shapes, jax.ShapeDtypeStruct((4, 2, 96, 96, 3), jnp.uint8))
    assert out.shape == (4, 256)


def test_bad_inputs_are_named():
    net, _ = _net()
    variables = _variables(0)
    with pytest.raises(TypeError, match="uint8"):
        net.apply(variables, _obs(0).astype(jnp.float32))
    with pytest.raises(ValueError, match=r"\(B, K, H, W, 3\)"):
        net.apply(variables, _obs(0)[:, 0])
    with pytest.raises(ValueError, match="stage widths"):
        ResNetConfig(stage_widths=(4,), blocks_per_stage=(1, 1))


@pytest.mark.parametrize("input_grad", ["xla", "col2im"])
def test_im2col_convolutions_give_the_stock_values_and_gradients(input_grad):
    obs = _obs(4)
    stock = make_backbone(dataclasses.replace(TINY, conv_impl="xla"), (2, 24, 24, 3))
    ours = make_backbone(
        dataclasses.replace(TINY, conv_impl="im2col", conv_input_grad=input_grad), (2, 24, 24, 3)
    )
    variables = stock.init(jax.random.key(0))
    # one parameter tree for both paths, so checkpoints load in either
    chex.assert_trees_all_equal_shapes(variables, ours.init(jax.random.key(0)))
    # away from the initialisation (its zero last-BN scales block the blocks' kernel gradients)
    leaves, treedef = jax.tree.flatten(variables["params"])
    keys = jax.random.split(jax.random.key(1), len(leaves))
    noisy = [p + 0.3 * jax.random.normal(k, p.shape) for p, k in zip(leaves, keys, strict=True)]
    variables = {**variables, "params": jax.tree.unflatten(treedef, noisy)}

    def loss(net, params):
        codes, stats = net.apply({**variables, "params": params}, obs, train=True)
        return jnp.sum(jnp.sin(codes)), stats

    (l0, s0), g0 = jax.jit(jax.value_and_grad(functools.partial(loss, stock), has_aux=True))(
        variables["params"]
    )
    (l1, s1), g1 = jax.jit(jax.value_and_grad(functools.partial(loss, ours), has_aux=True))(
        variables["params"]
    )

    # the switch acts: the im2col path's backward is built of matmuls the stock one lacks
    def matmuls(net):
        grad = jax.grad(lambda p: loss(net, p)[0])
        return str(jax.make_jaxpr(grad)(variables["params"])).count("dot_general")

    assert matmuls(ours) > matmuls(stock)
    np.testing.assert_allclose(l1, l0, rtol=1e-5)
    chex.assert_trees_all_close(s1, s0, rtol=1e-5, atol=1e-6)
    chex.assert_trees_all_close(g1, g0, rtol=1e-4, atol=1e-5)
    for name in ("stem", "stage0_0", "stage1_0"):  # every convolution's kernel has a gradient
        kernels = [
            v for k, v in jax.tree_util.tree_leaves_with_path(g0[name]) if "kernel" in str(k)
        ]
        assert kernels and all(float(jnp.abs(v).sum()) > 0 for v in kernels)


def test_conv_impl_is_validated():
    with pytest.raises(ValueError, match="conv_impl must be one of"):
        ResNetConfig(conv_impl="fft")
