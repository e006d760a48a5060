"""Augmentations: labels move with the image, photometric changes leave them, dtypes survive."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax import augment as aug

H, W = 16, 24


def blocks():
    """A label map of 4 big blocks and an image whose colour encodes each block's label."""
    labels = np.zeros((H, W), np.int32)
    labels[: H // 2, W // 2 :] = 1
    labels[H // 2 :, : W // 3] = 2
    labels[H // 2 :, W // 3 :] = 3
    palette = np.array([[250, 10, 10], [10, 250, 10], [10, 10, 250], [250, 250, 10]], np.uint8)
    return jnp.asarray(palette[labels]), jnp.asarray(labels), palette


def test_flip_moves_image_and_labels_together():
    image, labels, _ = blocks()
    flipped, flipped_labels = aug.random_flip(jax.random.key(0), image, labels, p=1.0)
    np.testing.assert_array_equal(flipped, image[:, ::-1])
    np.testing.assert_array_equal(flipped_labels, labels[:, ::-1])
    # the whole pipeline with only its mirror on: one warp, exact at pixel centres
    only_flip = aug.AugmentConfig(
        crop_scale=(1.0, 1.0), crop_ratio=(1.0, 1.0), flip=1.0, max_shift=0.0, scale=(1.0, 1.0),
        max_rotation_deg=0.0, jitter_p=0.0, blur_p=0.0,
    )  # fmt: skip
    out, out_labels = jax.jit(aug.augment, static_argnums=3)(
        jax.random.key(1), image, labels, only_flip
    )
    np.testing.assert_array_equal(out, image[:, ::-1])
    np.testing.assert_array_equal(out_labels, labels[:, ::-1])


def test_geometric_augmentations_keep_labels_on_their_pixels():
    image, labels, palette = blocks()
    config = aug.AugmentConfig(jitter_p=0.0, blur_p=0.0, max_rotation_deg=20.0, max_shift=0.15)
    run = jax.jit(jax.vmap(aug.augment, in_axes=(0, None, None, None)), static_argnums=3)
    out, out_labels = run(jax.random.split(jax.random.key(2), 8), image, labels, config)
    out, out_labels = np.asarray(out), np.asarray(out_labels)
    assert out.dtype == np.uint8 and out_labels.dtype == np.int32
    # the colour at each labelled pixel is (up to bilinear blending at block edges) its label's
    nearest = np.argmin(
        np.abs(out[..., None, :].astype(int) - palette.astype(int)).sum(-1), axis=-1
    )
    valid = out_labels >= 0
    assert (nearest[valid] == out_labels[valid]).mean() > 0.93
    assert (out_labels == aug.LABEL_FILL).any()  # rotations and shifts uncover some pixels
    assert not all(np.array_equal(out_labels[0], o) for o in out_labels[1:])  # draws differ


def test_crop_box_is_inside_and_in_range():
    boxes = jax.vmap(lambda k: aug.sample_crop_box(k, (H, W), (0.2, 0.6)))(
        jax.random.split(jax.random.key(3), 64)
    )
    top, left, h, w = np.asarray(boxes).T
    assert (top >= 0).all() and (left >= 0).all()
    assert (top + h <= H + 1e-4).all() and (left + w <= W + 1e-4).all()
    area = h * w / (H * W)
    assert (area >= 0.2 - 1e-4).all() and (area <= 0.6 + 1e-4).all()
    assert ((w / h >= 3 / 4 - 1e-4) & (w / h <= 4 / 3 + 1e-4)).all()


def test_shift_and_photometric_ops():
    image, labels, _ = blocks()
    u = jnp.array([0.0, 0.9, 0.1, 0.5, 0.5])  # applied; brightness up, contrast down

    @jax.jit  # one compile for all of them
    def ops(image, labels):
        return {
            "shift": aug.random_shift(jax.random.key(4), image, 3, labels),
            "jitter": aug.jitter(image, u),
            "no_jitter": aug.jitter(image, u.at[0].set(0.95)),  # p = 0.8
            "gray": aug.grayscale(image, jnp.bool_(True)),
            "flat_blur": aug.blur(jnp.full((H, W, 3), 0.3), jnp.array([0.0, 0.7])),
            "blur": aug.blur(image, jnp.array([0.0, 0.9])),
            "solar": aug.solarize(jnp.array([[[0.2, 0.7, 1.0]]]), True),
        }

    out = jax.tree.map(np.asarray, ops(image, labels))
    shifted, shifted_labels = out["shift"]
    assert shifted.dtype == np.uint8 and shifted.shape == image.shape
    # a whole-pixel shift: some offset (dy, dx) in [-3, 3] maps the labels exactly
    padded = np.pad(np.asarray(labels), 3, mode="edge")
    assert any(
        np.array_equal(padded[dy : dy + H, dx : dx + W], shifted_labels)
        for dy in range(7)
        for dx in range(7)
    )
    assert out["jitter"].dtype == np.uint8 and not np.array_equal(out["jitter"], image)
    np.testing.assert_array_equal(out["no_jitter"], image)
    gray = out["gray"]
    assert (gray[..., 0] == gray[..., 1]).all() and (gray[..., 1] == gray[..., 2]).all()
    np.testing.assert_allclose(out["flat_blur"], 0.3, atol=1e-6)
    edges = np.abs(np.diff(np.asarray(image, float), axis=1)).max()
    assert np.abs(np.diff(out["blur"].astype(float), axis=1)).max() < edges
    np.testing.assert_allclose(out["solar"], [[[0.2, 0.3, 0.0]]], atol=1e-6)
    with pytest.raises(ValueError, match="one"):
        aug.to_float(jnp.zeros((2, H, W, 3)))
    with pytest.raises(ValueError, match="labels"):
        aug.warp(image, jnp.eye(3), (H, W), labels[:-1])


@pytest.mark.parametrize("hw", [(16, 24), (5, 3)])  # (5, 3): the kernel reaches past both edges
def test_blur_and_hue_match_their_numpy_definitions(hw):
    rng = np.random.default_rng(0)
    image = rng.random((*hw, 3)).astype(np.float32)
    sigma, u = (0.1, 2.0), 0.6
    s = sigma[0] + (sigma[1] - sigma[0]) * u
    size = 2 * int(np.ceil(3 * sigma[1])) + 1
    g = np.exp(-0.5 * ((np.arange(size) - size // 2) / s) ** 2)
    g /= g.sum()
    r = size // 2
    ref = image
    for axis in (0, 1):  # a separable Gaussian over numpy's reflected borders
        pad = [(0, 0)] * 3
        pad[axis] = (r, r)
        x = np.pad(ref, pad, mode="reflect")
        n = ref.shape[axis]
        ref = sum(g[i] * np.take(x, np.arange(i, i + n), axis=axis) for i in range(size))
    out = aug.blur(jnp.asarray(image), jnp.array([0.0, u]), sigma)
    np.testing.assert_allclose(np.asarray(out), np.clip(ref, 0, 1), atol=1e-6)
    # hue: the YIQ rotation as a 3 x 3 matrix on every pixel
    a = 2 * np.pi * 0.07
    m = sum(c * b for c, b in zip((1.0, np.cos(a), np.sin(a)), aug._HUE_BASIS, strict=True))
    np.testing.assert_allclose(
        np.asarray(aug.adjust_hue(jnp.asarray(image), 0.07)),
        np.clip(image @ m.T, 0, 1),
        atol=1e-6,
    )


def test_augment_bench_compares_the_same_pipeline_in_both_formulations():
    from experiments import augment_bench
    from experiments.configs import INDOOR_AUGMENT

    images = jnp.asarray(np.random.default_rng(1).integers(0, 256, (6, 16, 20, 3), np.uint8))
    config = dataclasses.replace(INDOOR_AUGMENT, jitter_p=1.0, blur_p=1.0)
    key = jax.random.key(3)
    earlier = np.asarray(augment_bench.pipeline(config, earlier=True)(key, images), int)
    now = np.asarray(augment_bench.pipeline(config, earlier=False)(key, images), int)
    assert np.abs(earlier - now).max() <= 1  # float reordering, rounded to uint8
    assert not np.array_equal(now, np.asarray(images, int))  # the pipeline did act
    # and the earlier one really traced the shifted-copy blur (reflect pads reverse slices)
    programs = {
        e: str(jax.make_jaxpr(augment_bench.pipeline(config, earlier=e))(key, images))
        for e in (True, False)
    }
    assert " rev[" in programs[True] and " rev[" not in programs[False]
