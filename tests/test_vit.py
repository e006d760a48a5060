"""The ViT: shapes at any size, position-embedding interpolation, truncation, attention kernels
against the plain softmax oracle, attention maps, and the DINO weights loader against a numpy
forward pass of the raw state dict."""

import dataclasses
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax.nets import vit, vit_weights
from o4a_jax.nets.vit import ViTConfig, make_vit

NANO = ViTConfig.named("vit_nano8", pos_grid=(2, 2), query_chunk=4)


@pytest.fixture(scope="module")
def nano():
    return make_vit(NANO).init(jax.random.key(0))


def jitted(config):
    net = make_vit(config)
    return net._replace(apply=jax.jit(net.apply, static_argnames="return_attention"))


def images(key, shape):
    return jax.random.randint(jax.random.key(key), shape, 0, 256).astype(jnp.uint8)


def test_named_variants_and_bad_configs():
    s8 = ViTConfig.named("vit_s8")
    assert (s8.width, s8.depth, s8.num_heads, s8.patch, s8.mlp_dim) == (384, 12, 6, 8, 1536)
    assert ViTConfig.named("vit_ti8").width == 192 and ViTConfig.named("vit_ti8").num_heads == 3
    with pytest.raises(ValueError, match="unknown ViT variant"):
        ViTConfig.named("vit_b16")
    with pytest.raises(ValueError, match="divisible"):
        ViTConfig(width=30, num_heads=4)
    with pytest.raises(ValueError, match="blocks"):
        ViTConfig(depth=2, blocks=3)
    with pytest.raises(ValueError, match="attention"):
        ViTConfig(attention="flash")


def test_vit_s8_parameter_count_matches_the_thesis():
    # Table 3.1: 2.2M (1 block) and 5.8M (3 blocks) parameters with the head, 21.7M in all
    shapes = jax.eval_shape(make_vit(ViTConfig()).init, jax.random.key(0))
    assert vit.count_params(shapes) == pytest.approx(21.67e6, rel=0.01)
    one = jax.eval_shape(make_vit(ViTConfig(blocks=1)).init, jax.random.key(0))
    assert vit.count_params(one) == pytest.approx(2.15e6, rel=0.02)


@pytest.mark.parametrize("shape, grid", [((16, 16), (2, 2)), ((20, 30), (2, 3))])
def test_any_input_size(nano, shape, grid):
    net = jitted(NANO)
    out = net.apply(nano, images(1, (2, *shape, 3)), return_attention=True)
    chex.assert_shape(out.cls, (2, 32))
    chex.assert_shape(out.patches, (2, *grid, 32))
    chex.assert_shape(out.attention, (2, 2, *grid))
    chex.assert_tree_all_finite(out)
    # softmax over CLS + patches: the patch part is positive and sums below one
    total = np.asarray(out.attention.sum((2, 3)))
    assert (np.asarray(out.attention) > 0).all() and (total < 1).all() and (total > 0.3).all()
    again = net.apply(nano, images(1, (2, *shape, 3)))
    np.testing.assert_array_equal(out.patches, again.patches)
    assert again.attention is None
    # uint8 and [0, 1] floats are the same input
    u8 = images(1, (2, *shape, 3))
    np.testing.assert_allclose(
        vit.normalize_images(u8), vit.normalize_images(u8.astype(jnp.float32) / 255), atol=1e-6
    )


def test_bad_inputs_are_named(nano):
    net = make_vit(NANO)
    with pytest.raises(ValueError, match=r"\(B, H, W, 3\)"):
        net.apply(nano, jnp.zeros((16, 16, 3), jnp.uint8))
    with pytest.raises(ValueError, match="smaller than one"):
        net.apply(nano, jnp.zeros((1, 4, 16, 3), jnp.uint8))
    with pytest.raises(TypeError, match="uint8 or float"):
        net.apply(nano, jnp.zeros((1, 16, 16, 3), jnp.int32))


def test_pos_embed_interpolation():
    pos = jax.random.normal(jax.random.key(0), (4 * 4, 5))
    # identity at the native grid (DINO short-circuits there too)
    assert vit.interpolate_pos_embed(pos, (4, 4), (4, 4)) is pos
    out = vit.interpolate_pos_embed(pos, (4, 4), (6, 8))
    chex.assert_shape(out, (48, 5))
    # the bicubic kernel keeps constants and reproduces a linear ramp away from the borders
    const = vit.interpolate_pos_embed(jnp.full((16, 1), 3.0), (4, 4), (7, 9))
    np.testing.assert_allclose(const, 3.0, rtol=1e-5)
    n_in, n_out = 12, 30
    m = vit.bicubic_matrix(n_in, n_out)
    np.testing.assert_allclose(m.sum(1), 1.0, atol=1e-6)

    def keys(x, a=-0.75):  # the cubic convolution kernel as a function of distance
        x = abs(x)
        if x <= 1:
            return (a + 2) * x**3 - (a + 3) * x**2 + 1
        return a * x**3 - 5 * a * x**2 + 8 * a * x - 4 * a if x < 2 else 0.0

    ref = np.zeros((n_out, n_in))
    for i in range(n_out):
        src = (i + 0.5) * n_in / (n_out + vit.DINO_SCALE_OFFSET) - 0.5
        for j in range(int(np.floor(src)) - 1, int(np.floor(src)) + 3):
            ref[i, min(max(j, 0), n_in - 1)] += keys(src - j)
    np.testing.assert_allclose(m, ref, atol=1e-6)
    # PyTorch's coefficients at a quarter-texel offset (worked by hand from its kernel)
    quarter = vit.bicubic_matrix(8, 16, offset=0.0)[4]  # samples the input at 1.75
    np.testing.assert_allclose(
        quarter[:4], [-0.03515625, 0.26171875, 0.87890625, -0.10546875], atol=1e-6
    )
    with pytest.raises(ValueError, match="do not fill"):
        vit.interpolate_pos_embed(pos, (3, 3), (4, 4))


def test_truncation(nano):
    x = images(2, (1, 16, 24, 3))
    one = dataclasses.replace(NANO, blocks=1)
    full = jitted(NANO).apply(nano, x).patches
    cut = jitted(one).apply(nano, x).patches  # a 1-block config ignores block_1's params
    params = vit.truncate(nano["params"], 1)
    assert "block_1" not in params and "block_0" in params
    cut2 = jitted(one).apply({"params": params}, x).patches
    np.testing.assert_array_equal(cut, cut2)
    assert not np.allclose(cut, full)
    assert set(make_vit(one).init(jax.random.key(0))["params"]) == set(params)
    with pytest.raises(ValueError, match="truncate"):
        vit.truncate(params, 2)


def test_chunked_attention_equals_plain_softmax():
    k1, k2, k3 = jax.random.split(jax.random.key(3), 3)
    shape = (2, 37, 3, 8)  # 37 tokens: chunks of 8 leave a padded last block
    q, k, v = (4 * jax.random.normal(kk, shape) for kk in (k1, k2, k3))

    def naive(q, k, v):  # one (batch, head) at a time, the textbook formula
        out = np.zeros(shape, np.float64)
        for b in range(shape[0]):
            for h in range(shape[2]):
                s = np.asarray(q[b, :, h], np.float64) @ np.asarray(k[b, :, h], np.float64).T
                s = s / math.sqrt(shape[3])
                p = np.exp(s - s.max(1, keepdims=True))
                out[b, :, h] = (p / p.sum(1, keepdims=True)) @ np.asarray(v[b, :, h])
        return out

    ref = naive(q, k, v)
    chunked = lambda q, k, v: vit.chunked_attention(q, k, v, 8)  # noqa: E731
    fused = lambda q, k, v: vit.fused_attention(q, k, v, "xla")  # noqa: E731
    for f in (vit.plain_attention, chunked, fused):
        np.testing.assert_allclose(jax.jit(f)(q, k, v), ref, atol=1e-4)

    def grads(f):
        return jax.jit(jax.grad(lambda *a: jnp.sum(jnp.sin(f(*a))), argnums=(0, 1, 2)))(q, k, v)

    chex.assert_trees_all_close(grads(vit.plain_attention), grads(chunked), atol=1e-4)


def test_chunked_attention_needs_less_memory():
    q = jnp.zeros((1, 4096, 2, 16))

    def temp_bytes(f):
        return jax.jit(f).lower(q).compile().memory_analysis().temp_size_in_bytes

    plain = temp_bytes(lambda q: vit.plain_attention(q, q, q))
    chunked = temp_bytes(lambda q: vit.chunked_attention(q, q, q, 256))
    assert plain >= 2 * 4096**2 * 4  # the full (heads, T, T) float32 scores
    assert chunked < plain / 8


@pytest.mark.parametrize("attention", ["plain", "fused"])
def test_model_attention_kernels_agree(nano, attention):
    x = images(4, (2, 32, 40, 3))  # 20 patches + CLS: 6 chunks of 4 queries
    ref = jitted(NANO).apply(nano, x, return_attention=True)
    cfg = dataclasses.replace(NANO, attention=attention, fused_implementation="xla")
    other = jitted(cfg).apply(nano, x, return_attention=True)
    chex.assert_trees_all_close(ref, other, atol=2e-5)


# ---------------------------------------------------------------------------------------------
# The weights loader.

LOADER_CFG = ViTConfig(width=16, depth=3, num_heads=2, pos_grid=(3, 3))


def random_state_dict(config: ViTConfig, seed=0):
    rng = np.random.default_rng(seed)
    shapes = vit_weights.expected_shapes(config, config.pos_grid[0] * config.pos_grid[1])
    sd = {k: rng.normal(size=s).astype(np.float32) * 0.3 for k, s in shapes.items()}
    for k in sd:
        if k.endswith("norm1.weight") or k.endswith("norm2.weight") or k == "norm.weight":
            sd[k] = 1.0 + sd[k]
    return sd


def numpy_vit(sd, image_u8, heads, blocks, eps=1e-6):
    """The official PyTorch forward pass, written out in numpy (NCHW conv, (out, in) linears)."""
    from scipy.special import erf

    x = image_u8.astype(np.float64) / 255.0
    x = (x - np.array(vit.IMAGENET_MEAN)) / np.array(vit.IMAGENET_STD)
    w = sd["patch_embed.proj.weight"].astype(np.float64)  # (D, 3, p, p)
    d, _, p, _ = w.shape
    h, wd = x.shape[0] // p, x.shape[1] // p
    patches = x[: h * p, : wd * p].reshape(h, p, wd, p, 3).transpose(0, 2, 4, 1, 3)  # h w c u v
    emb = np.einsum("ijcuv,dcuv->ijd", patches, w) + sd["patch_embed.proj.bias"]
    t = np.concatenate([sd["cls_token"][0], emb.reshape(h * wd, d)], 0) + sd["pos_embed"][0]

    def ln(x, name):
        mu, var = x.mean(-1, keepdims=True), x.var(-1, keepdims=True)
        return (x - mu) / np.sqrt(var + eps) * sd[name + ".weight"] + sd[name + ".bias"]

    def linear(x, name):
        return x @ sd[name + ".weight"].T + sd[name + ".bias"]

    n = t.shape[0]
    for i in range(blocks):
        b = f"blocks.{i}."
        qkv = linear(ln(t, b + "norm1"), b + "attn.qkv").reshape(n, 3, heads, d // heads)
        q, k, v = qkv.transpose(1, 2, 0, 3)  # each (heads, n, dh)
        s = q @ k.transpose(0, 2, 1) * (d // heads) ** -0.5
        a = np.exp(s - s.max(-1, keepdims=True))
        a /= a.sum(-1, keepdims=True)
        t = t + linear((a @ v).transpose(1, 0, 2).reshape(n, d), b + "attn.proj")
        y = linear(ln(t, b + "norm2"), b + "mlp.fc1")
        t = t + linear(0.5 * y * (1 + erf(y / np.sqrt(2))), b + "mlp.fc2")
    return ln(t, "norm")


@pytest.mark.parametrize("fmt", ["safetensors", "npz"])
def test_loader_round_trip_and_numpy_reference(tmp_path, fmt):
    sd = random_state_dict(LOADER_CFG)
    path = tmp_path / f"dino.{fmt}"
    if fmt == "npz":
        np.savez(path, **sd)
    else:
        vit_weights.write_safetensors(path, sd)
    back = vit_weights.read_state_dict(path)
    assert set(back) == set(sd)
    for k in sd:
        np.testing.assert_array_equal(back[k], sd[k])
    variables = vit_weights.load_dino_vit(path, LOADER_CFG)
    again = vit_weights.state_dict_from_params(variables["params"], LOADER_CFG)
    for k in sd:
        np.testing.assert_array_equal(again[k], sd[k])
    # truncated to 1 block: our forward pass equals the PyTorch-layout numpy one
    one = dataclasses.replace(LOADER_CFG, blocks=1)
    image = np.asarray(images(7, (1, 24, 24, 3)))
    ours = jitted(one).apply(vit_weights.load_dino_vit(path, one), image)
    ref = numpy_vit(sd, image[0], heads=2, blocks=1)
    np.testing.assert_allclose(ours.cls[0], ref[0], atol=2e-4)
    np.testing.assert_allclose(ours.patches[0].reshape(9, 16), ref[1:], atol=2e-4)


def test_loader_reads_bf16_and_strips_training_prefixes(tmp_path):
    import ml_dtypes

    sd = random_state_dict(LOADER_CFG)
    teacher = {f"backbone.{k}": v.astype(ml_dtypes.bfloat16) for k, v in sd.items()}
    teacher["head.mlp.0.weight"] = np.zeros((4, 16), ml_dtypes.bfloat16)
    vit_weights.write_safetensors(tmp_path / "t.safetensors", teacher)
    params = vit_weights.load_dino_vit(tmp_path / "t.safetensors", LOADER_CFG)["params"]
    np.testing.assert_allclose(
        params["block_2"]["fc1"]["kernel"], sd["blocks.2.mlp.fc1.weight"].T, rtol=1e-2, atol=1e-2
    )


def test_loader_errors_name_the_problem(tmp_path):
    sd = random_state_dict(LOADER_CFG)
    bad = dict(sd)
    del bad["blocks.1.attn.proj.bias"]
    bad["blocks.0.mlp.fc1.weight"] = bad["blocks.0.mlp.fc1.weight"][:, :8]
    bad["decoder.weight"] = np.zeros(3, np.float32)
    with pytest.raises(vit_weights.WeightsError) as err:
        vit_weights.params_from_state_dict(bad, LOADER_CFG)
    msg = str(err.value)
    assert "blocks.1.attn.proj.bias" in msg and "blocks.0.mlp.fc1.weight" in msg
    assert "decoder.weight" in msg
    with pytest.raises(vit_weights.WeightsError, match="pos_grid"):
        vit_weights.params_from_state_dict(sd, dataclasses.replace(LOADER_CFG, pos_grid=(4, 4)))
    # blocks past the truncation are fine
    vit_weights.params_from_state_dict(sd, dataclasses.replace(LOADER_CFG, blocks=2))
    with pytest.raises(FileNotFoundError):
        vit_weights.read_state_dict(tmp_path / "absent.npz")
    (tmp_path / "w.pth").write_bytes(b"x")
    with pytest.raises(vit_weights.WeightsError, match="convert"):
        vit_weights.read_state_dict(tmp_path / "w.pth")
    (tmp_path / "broken.safetensors").write_bytes(b"\xff" * 8 + b"{}")
    with pytest.raises(vit_weights.WeightsError, match="header"):
        vit_weights.read_state_dict(tmp_path / "broken.safetensors")
