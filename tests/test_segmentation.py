"""Patch segmentation: metrics against hand-computed values, the segmenters' grids, head-only
training that leaves the backbone alone, fine-tuning that does not, and learning."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax.duckieformer import segmentation as seg
from o4a_jax.nets.patch_cnn import PatchCNNConfig, make_patch_cnn
from o4a_jax.nets.vit import ViTConfig
from o4a_jax.train import FitConfig, fit

NANO = ViTConfig.named("vit_nano8", depth=1, pos_grid=(2, 2), query_chunk=1024)


def test_metrics_against_hand_computed_values():
    target = jnp.array([[0, 0, 1, 1], [2, 2, 2, -1]])
    pred = jnp.array([[0, 1, 1, 1], [2, 0, 2, 3]])
    cm = np.asarray(seg.confusion_matrix(pred, target, 4))
    expect = np.zeros((4, 4), int)
    for t, p in [(0, 0), (0, 1), (1, 1), (1, 1), (2, 2), (2, 0), (2, 2)]:  # -1 is ignored
        expect[t, p] += 1
    np.testing.assert_array_equal(cm, expect)
    # IoU: class 0: 1 / (2 + 2 - 1) = 1/3; class 1: 2 / (2 + 3 - 2) = 2/3; class 2: 2 / 3;
    # class 3 is in neither targets nor (unignored) predictions: left out
    iou = seg.per_class_iou(cm)
    np.testing.assert_allclose(iou[:3], [1 / 3, 2 / 3, 2 / 3])
    assert np.isnan(iou[3])
    assert seg.mean_iou(cm) == pytest.approx(5 / 9)
    # balanced accuracy: recalls 1/2, 2/2, 2/3 over the classes present in the targets
    assert seg.balanced_accuracy(cm) == pytest.approx((0.5 + 1 + 2 / 3) / 3)
    # a class predicted but absent from the targets counts in the mIoU (IoU 0), not in mAcc
    cm2 = np.array([[3, 1], [0, 0]])
    assert seg.mean_iou(cm2) == pytest.approx(0.75 / 2)
    assert seg.balanced_accuracy(cm2) == pytest.approx(0.75)
    with pytest.raises(ValueError, match="undefined"):
        seg.balanced_accuracy(np.zeros((2, 2)))


def test_patch_targets_and_loss_ignore_unlabelled():
    labels = jnp.arange(16 * 24).reshape(1, 16, 24) % 7
    targets = seg.patch_targets(labels)
    chex.assert_shape(targets, (1, 2, 3))
    np.testing.assert_array_equal(targets[0], labels[0, ::8, ::8])  # the top-left pixel
    logits = jnp.zeros((2, 3, 7)).at[..., 1].set(5.0)
    t = jnp.array([[1, 1, -1], [-1, -1, -1]])
    ce = seg.patch_cross_entropy(logits, t)
    assert float(ce) == pytest.approx(float(-jax.nn.log_softmax(logits[0, 0])[1]), rel=1e-5)


@pytest.mark.parametrize("name", ["cnn24", "cnn32t"])
def test_cnn_baselines_land_on_the_patch_grid(name):
    net = make_patch_cnn(PatchCNNConfig(name, width=8, groups=4))
    variables = jax.eval_shape(net.init, jax.random.key(0))
    for shape in ((32, 24), (40, 56)):
        out = jax.eval_shape(net.apply, variables, jnp.zeros((1, *shape, 3), jnp.uint8))
        assert out.shape == (1, shape[0] // 8, shape[1] // 8, 64)
    with pytest.raises(ValueError, match="unknown CNN"):
        PatchCNNConfig("cnn50")


def test_cnn_parameter_counts_match_table_3_1():
    def count(name):
        cfg = seg.SegmenterConfig(backbone="cnn", cnn=PatchCNNConfig(name))
        shapes = jax.eval_shape(seg.make_segmenter(cfg).init, jax.random.key(0))
        return sum(int(np.prod(x.shape)) for x in jax.tree.leaves(shapes))

    assert count("cnn24") == pytest.approx(1.6e6, rel=0.05)  # the thesis: 1.6M
    assert 5.5e6 < count("cnn32t") < 7.5e6  # the thesis: 7.1M


def blocks_data(n=12, seed=0):
    """Frames whose 8x8 patches are coloured by class: a trivially learnable task."""
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 3, (n, 2, 3)).repeat(8, 1).repeat(8, 2)
    palette = np.array([[200, 30, 30], [30, 200, 30], [30, 30, 200]], np.uint8)
    images = palette[labels] + rng.integers(0, 20, (n, 16, 24, 3)).astype(np.uint8)
    return seg.make_seg_data(images, labels)


def test_head_only_keeps_the_backbone_fit_keeps_the_best_and_finetuning_moves_it():
    net = seg.make_segmenter(seg.SegmenterConfig(vit=NANO, num_classes=3))
    data = blocks_data()
    head_cfg = seg.SegTrainConfig.head_only(learning_rate=3e-2, batch_size=4)
    state = seg.init_segmentation_state(net, head_cfg, jax.random.key(0))
    initial = jax.tree.map(jnp.copy, state)  # fit donates the state's buffers
    val = seg.make_segmentation_eval(net, data, 3)
    step = chex.assert_max_traces(seg.make_segmentation_step(net, head_cfg), n=1)
    res = fit("seg", state, step, data, jax.random.key(1), FitConfig(20, 5, 5, 0), eval_fn=val)
    chex.assert_trees_all_equal(res.state.params["backbone"], initial.params["backbone"])
    head0, head1 = initial.params["head"], res.state.params["head"]
    assert not np.allclose(head0["dense_0"]["kernel"], head1["dense_0"]["kernel"])
    maccs = [h["seg/val_macc"] for h in res.history]
    assert res.best_val == pytest.approx(1 - max(maccs))
    assert val(initial.replace(params=res.best["params"]))["val_macc"] == pytest.approx(max(maccs))
    assert max(maccs) > val(initial)["val_macc"] + 0.2  # it learned the colours
    ft_cfg = seg.SegTrainConfig.fine_tuning(batch_size=4)
    s2 = seg.init_segmentation_state(net, ft_cfg, jax.random.key(1), res.best["params"])
    chex.assert_trees_all_equal(s2.params, res.best["params"])  # starts from the given model
    # (the trained head fits this toy task exactly, zero gradient: fine-tune the initial one)
    s0 = seg.init_segmentation_state(net, ft_cfg, jax.random.key(1), initial.params)
    s3, _ = jax.jit(seg.make_segmentation_step(net, ft_cfg))(s0, data, jax.random.key(0))
    w0 = initial.params["backbone"]["block_0"]["fc1"]["kernel"]
    moved = np.abs(s3.params["backbone"]["block_0"]["fc1"]["kernel"] - w0)
    assert moved.max() > 0.5 * ft_cfg.learning_rate  # Adam's first step: about lr per weight


def test_seg_data_errors():
    with pytest.raises(ValueError, match="count"):
        seg.make_seg_data(np.zeros((2, 8, 8, 3), np.uint8), np.zeros((2, 8, 8)), count=3)
    with pytest.raises(ValueError, match="uint8"):
        seg.make_seg_data(np.zeros((2, 8, 8, 3)), np.zeros((2, 8, 8)))
    with pytest.raises(ValueError, match="labels"):
        seg.make_seg_data(np.zeros((2, 8, 8, 3), np.uint8), np.zeros((2, 8, 9)))
