"""Duckie-Former's coarse segmentation (thesis 3.2.1, 3.3.1): one class per 8x8 patch.

A backbone (the ViT truncated to b blocks, or a CNN baseline of Table 3.1) gives a feature per
patch; the patch head, an MLP D -> 200 -> 100 -> K, classifies each one (Eq. 3.2.1). Training
targets are the pixel label maps downscaled to the patch grid by nearest neighbour
(:func:`o4a_jax.duckieformer.controller.patch_labels`); metrics are at patch level: mIoU (mean
per-class Jaccard index over the classes present in the targets or the predictions) and mAcc
(balanced accuracy: mean per-class recall over the classes present in the targets), both from
one confusion matrix over a whole split, as scikit-learn's ``jaccard_score(average="macro")``
and ``balanced_accuracy_score`` compute them.

Training (3.3.1.2): the head alone with Adam (1e-3; the backbone frozen and not
differentiated), or everything with AdamW (1e-4, fine-tuning), with or without the
augmentations of :mod:`o4a_jax.augment`; :func:`make_segmentation_eval` scores the validation
split so :func:`o4a_jax.train.fit` keeps the parameters of the best balanced accuracy.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from o4a_jax import augment as aug
from o4a_jax import losses
from o4a_jax.duckieformer.controller import patch_labels
from o4a_jax.nets.common import MLP, Network
from o4a_jax.nets.patch_cnn import PatchCNNConfig, make_patch_cnn
from o4a_jax.nets.vit import ViTConfig, make_vit
from o4a_jax.train import TrainState

PATCH = 8
BACKBONES = ("vit", "cnn")


@dataclasses.dataclass(frozen=True)
class SegmenterConfig:
    """A backbone and the patch head.

    Attributes:
      backbone: "vit" (``vit``, truncated by ``vit.blocks``) or "cnn" (``cnn``).
      vit: the ViT (default: ViT-S/8 truncated to 1 block).
      cnn: the CNN baseline ("cnn24" or "cnn32t").
      head_hidden: hidden widths of the patch head (thesis: 200, 100).
      num_classes: K (default: the 7 classes of the Duckietown world,
        ``sims.duckietown.labels.CLASS_NAMES``; the agents know no simulator, a test checks
        the two agree).
    """

    backbone: str = "vit"
    vit: ViTConfig = ViTConfig(blocks=1)
    cnn: PatchCNNConfig = PatchCNNConfig()
    head_hidden: tuple[int, ...] = (200, 100)
    num_classes: int = 7

    def __post_init__(self):
        if self.backbone not in BACKBONES:
            raise ValueError(f"SegmenterConfig.backbone must be one of {BACKBONES}")
        if self.backbone == "vit" and self.vit.patch != PATCH:
            raise ValueError(f"the segmenter's grid is {PATCH}x{PATCH} patches")
        if self.num_classes < 2:
            raise ValueError("SegmenterConfig.num_classes must be >= 2")

    @property
    def name(self) -> str:
        """ "vit{b}" for a b-block ViT, else the CNN's name (results' ``model`` column)."""
        return f"vit{self.vit.num_blocks}" if self.backbone == "vit" else self.cnn.name

    @property
    def features(self) -> int:
        return self.vit.width if self.backbone == "vit" else self.cnn.features


def make_segmenter(config: SegmenterConfig) -> Network:
    """The segmenter as ``(init, apply)``.

    Returns:
      ``init(key) -> {"params": {"backbone", "head"}}``;
      ``apply(variables, images (B, H, W, 3), return_attention=False, train_backbone=True)``
      -> logits (B, H // 8, W // 8, K), or (logits, attention (B, heads, H // 8, W // 8)) with
      ``return_attention`` (ViT only). ``train_backbone=False`` stops gradients at the
      features, so a head-only step never differentiates the backbone.
    """
    if config.backbone == "vit":
        backbone = make_vit(config.vit)
    else:
        backbone = make_patch_cnn(config.cnn)
    head = MLP((*config.head_hidden, config.num_classes))

    def init(key: jax.Array):
        k_b, k_h = jax.random.split(key)
        head_params = head.init(k_h, jnp.zeros((1, config.features)))["params"]
        return {"params": {"backbone": backbone.init(k_b)["params"], "head": head_params}}

    def apply(variables, images, return_attention: bool = False, train_backbone: bool = True):
        params = variables["params"]
        attention = None
        if config.backbone == "vit":
            out = backbone.apply({"params": params["backbone"]}, images, return_attention)
            feats, attention = out.patches, out.attention
        else:
            if return_attention:
                raise ValueError("attention maps exist for the ViT backbone only")
            feats = backbone.apply({"params": params["backbone"]}, images)
        if not train_backbone:
            feats = jax.lax.stop_gradient(feats)
        logits = head.apply({"params": params["head"]}, feats)
        return (logits, attention) if return_attention else logits

    return Network(init=init, apply=apply)


def make_depth_sweep(config: SegmenterConfig) -> Network:
    """Fig. 3.4's probe: one patch head per depth b = 1..L of the ViT (L = its blocks), all
    trained at once on one forward pass (each head sees only its own block's features, frozen;
    the heads are independent, so this equals L separate head-only runs).

    Returns:
      ``init(key) -> {"params": {"backbone", "head"}}`` (head params stacked over depth);
      ``apply(variables, images, train_backbone=False)`` -> logits (L, B, H // 8, W // 8, K).
    """
    if config.backbone != "vit":
        raise ValueError("the depth sweep probes a ViT")
    depth = config.vit.num_blocks
    backbone = make_vit(config.vit)
    heads = nn.vmap(
        MLP,
        variable_axes={"params": 0},
        split_rngs={"params": True},
        in_axes=0,
        out_axes=0,
        axis_size=depth,
    )((*config.head_hidden, config.num_classes))

    def init(key: jax.Array):
        k_b, k_h = jax.random.split(key)
        head_params = heads.init(k_h, jnp.zeros((depth, 1, config.features)))["params"]
        return {"params": {"backbone": backbone.init(k_b)["params"], "head": head_params}}

    def apply(variables, images, return_attention: bool = False, train_backbone: bool = False):
        if return_attention:
            raise ValueError("the depth sweep returns no attention maps")
        params = variables["params"]
        feats = backbone.apply({"params": params["backbone"]}, images, return_intermediate=True)
        feats = feats.intermediate
        if not train_backbone:
            feats = jax.lax.stop_gradient(feats)
        return heads.apply({"params": params["head"]}, feats)

    return Network(init=init, apply=apply)


# ---------------------------------------------------------------------------------------------
# Targets, loss and metrics at patch level.


def patch_targets(labels: jax.Array, patch: int = PATCH) -> jax.Array:
    """(B, H, W) pixel labels -> (B, H // patch, W // patch) by nearest neighbour."""
    return jax.vmap(lambda lab: patch_labels(lab, patch))(labels)


def patch_cross_entropy(logits: jax.Array, targets: jax.Array) -> jax.Array:
    """Mean cross-entropy over patches with a label (targets < 0 are ignored).

    Args:
      logits: (..., K), or (L, ..., K) for L heads at once (the mean over heads).
      targets: (...) int class ids, -1 for none.
    """
    targets = jnp.broadcast_to(targets, logits.shape[:-1])
    valid = targets >= 0
    ce = optax.softmax_cross_entropy_with_integer_labels(logits, jnp.maximum(targets, 0))
    return losses.masked_mean(ce, valid)


def confusion_matrix(pred: jax.Array, target: jax.Array, num_classes: int) -> jax.Array:
    """(K, K) int32 counts, rows = target class, columns = predicted; targets < 0 ignored."""
    valid = (target >= 0) & (target < num_classes)
    idx = jnp.where(valid, target * num_classes + pred, num_classes * num_classes)
    counts = jnp.bincount(idx.reshape(-1), length=num_classes * num_classes + 1)
    return counts[:-1].reshape(num_classes, num_classes).astype(jnp.int32)


def per_class_iou(cm: np.ndarray) -> np.ndarray:
    """(K,) IoU = TP / (TP + FP + FN); NaN for a class absent from targets and predictions."""
    cm = np.asarray(cm, np.float64)
    tp = np.diag(cm)
    union = cm.sum(0) + cm.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / union, np.nan)


def mean_iou(cm: np.ndarray) -> float:
    """mIoU over the classes present in the targets or the predictions."""
    return float(np.nanmean(per_class_iou(cm)))


def balanced_accuracy(cm: np.ndarray) -> float:
    """mAcc: mean recall over the classes present in the targets."""
    cm = np.asarray(cm, np.float64)
    support = cm.sum(1)
    present = support > 0
    if not present.any():
        raise ValueError("no labelled patch: balanced accuracy is undefined")
    return float(np.mean(np.diag(cm)[present] / support[present]))


# ---------------------------------------------------------------------------------------------
# Training.


@struct.dataclass
class SegData:
    """Labelled frames.

    Attributes:
      images: (N, H, W, 3) uint8.
      labels: (N, H, W) int32 pixel classes (-1: unlabelled).
      count: () int32, training samples only the first ``count`` frames (so training sets of
        several sizes drawn from one pool share one compiled step).
    """

    images: jax.Array
    labels: jax.Array
    count: jax.Array


def make_seg_data(images, labels, count: int | None = None) -> SegData:
    """SegData from arrays, with the shapes and dtypes checked; ``count`` (default all) of the
    frames are used for training."""
    images, labels = np.asarray(images), np.asarray(labels)
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise ValueError(f"images must be (N, H, W, 3) uint8, got {images.shape} {images.dtype}")
    if labels.shape != images.shape[:3]:
        raise ValueError(f"labels {labels.shape} must be (N, H, W) = {images.shape[:3]}")
    count = len(images) if count is None else count
    if not 1 <= count <= len(images):
        raise ValueError(f"count must be in 1..{len(images)} (the frames given), got {count}")
    return SegData(jnp.asarray(images), jnp.asarray(labels, jnp.int32), jnp.int32(count))


@dataclasses.dataclass(frozen=True)
class SegTrainConfig:
    """One training phase of thesis 3.3.1.2.

    Attributes:
      finetune: False: the head only, with Adam (backbone frozen); True: all parameters,
        with AdamW.
      learning_rate: thesis: 1e-3 (head), 1e-4 (fine-tuning).
      weight_decay: AdamW's decoupled weight decay (fine-tuning only; PyTorch's default).
      batch_size: images per step (thesis: 1).
      augment: augmentations of each training image, or None.
    """

    finetune: bool = False
    learning_rate: float = 1e-3
    weight_decay: float = 0.01
    batch_size: int = 1
    augment: aug.AugmentConfig | None = None

    @staticmethod
    def head_only(augment: aug.AugmentConfig | None = None, **kw) -> SegTrainConfig:
        return SegTrainConfig(False, kw.pop("learning_rate", 1e-3), augment=augment, **kw)

    @staticmethod
    def fine_tuning(augment: aug.AugmentConfig | None = None, **kw) -> SegTrainConfig:
        return SegTrainConfig(True, kw.pop("learning_rate", 1e-4), augment=augment, **kw)

    def optimizer(self) -> optax.GradientTransformation:
        """Adam on the head (backbone updates zero), or AdamW on everything."""
        if self.finetune:
            return optax.adamw(self.learning_rate, weight_decay=self.weight_decay)
        return optax.multi_transform(
            {"train": optax.adam(self.learning_rate), "frozen": optax.set_to_zero()},
            {"backbone": "frozen", "head": "train"},
        )


def init_segmentation_state(
    segmenter: Network, config: SegTrainConfig, key: jax.Array, params=None
) -> TrainState:
    """A TrainState at step 0: fresh parameters, or ``params`` ({"backbone", "head"}; a
    pretrained backbone with a fresh head, or a head-trained model to fine-tune)."""
    fresh = segmenter.init(key)["params"]
    params = fresh if params is None else {**fresh, **params}
    opt = config.optimizer()
    return TrainState(jnp.int32(0), params, opt.init(params), {})


def _batch(data: SegData, key, config: SegTrainConfig):
    """(images (B, H, W, 3), pixel labels (B, H, W)) sampled and augmented."""
    k_idx, k_aug = jax.random.split(key)
    idx = jax.random.randint(k_idx, (config.batch_size,), 0, data.count)
    images, labels = data.images[idx], data.labels[idx]
    if config.augment is not None:
        keys = jax.random.split(k_aug, config.batch_size)
        images, labels = jax.vmap(aug.augment, in_axes=(0, 0, 0, None))(
            keys, images, labels, config.augment
        )
    return images, labels


def make_segmentation_step(segmenter: Network, config: SegTrainConfig):
    """``step(state, data: SegData, key) -> (state, {"loss", "acc"})`` for :func:`fit`."""
    optimizer = config.optimizer()

    def loss_fn(params, images, targets):
        logits = segmenter.apply({"params": params}, images, train_backbone=config.finetune)
        loss = patch_cross_entropy(logits, targets)
        targets = jnp.broadcast_to(targets, logits.shape[:-1])
        valid = targets >= 0
        acc = jnp.sum((jnp.argmax(logits, -1) == targets) & valid) / jnp.maximum(valid.sum(), 1)
        return loss, acc

    def step(state: TrainState, data: SegData, key: jax.Array):
        images, labels = _batch(data, key, config)
        targets = patch_targets(labels)
        (loss, acc), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state.params, images, targets
        )
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return TrainState(state.step + 1, params, opt_state, state.batch_stats), {
            "loss": loss,
            "acc": acc,
        }

    return step


def make_confusion(segmenter: Network, num_classes: int, batch_size: int = 8):
    """A jitted ``confusion(params, data: SegData) -> (K, K)`` over all of ``data``, in
    batches of ``batch_size`` images (padded with unlabelled frames); (L, K, K) for a
    :func:`make_depth_sweep` segmenter."""

    @jax.jit
    def confusion(params, data: SegData):
        n = data.images.shape[0]
        pad = -n % batch_size
        images = jnp.pad(data.images, ((0, pad), (0, 0), (0, 0), (0, 0)))
        labels = jnp.pad(data.labels, ((0, pad), (0, 0), (0, 0)), constant_values=-1)
        shape = (-1, batch_size)
        images = images.reshape(shape + images.shape[1:])
        labels = labels.reshape(shape + labels.shape[1:])

        def one(batch):
            imgs, labs = batch
            pred = jnp.argmax(segmenter.apply({"params": params}, imgs), -1)
            targets = patch_targets(labs)
            if pred.ndim == targets.ndim + 1:  # one prediction per depth
                return jax.vmap(lambda p: confusion_matrix(p, targets, num_classes))(pred)
            return confusion_matrix(pred, targets, num_classes)

        return jax.lax.map(one, (images, labels)).sum(0)

    return confusion


def segmentation_scores(cm) -> dict[str, float | list[float]]:
    """{"miou", "macc", "iou_per_class"} of a confusion matrix (NaN: class absent)."""
    return {
        "miou": mean_iou(cm),
        "macc": balanced_accuracy(cm),
        "iou_per_class": [float(x) for x in per_class_iou(cm)],
    }


def make_segmentation_eval(segmenter: Network, data: SegData, num_classes: int, batch_size=8):
    """``eval_fn(state) -> {"val_loss": 1 - mAcc, "val_macc", "val_miou"}`` for :func:`fit`
    (which keeps the lowest val_loss: the best balanced validation accuracy). For a depth
    sweep: the means over depths, and ``val_macc_b{b}`` per depth."""
    confusion = make_confusion(segmenter, num_classes, batch_size)

    def eval_fn(state: TrainState):
        cms = np.asarray(confusion(state.params, data))
        cms = cms.reshape((-1, num_classes, num_classes))
        maccs = [balanced_accuracy(cm) for cm in cms]
        out = {
            "val_loss": 1.0 - float(np.mean(maccs)),
            "val_macc": float(np.mean(maccs)),
            "val_miou": float(np.mean([mean_iou(cm) for cm in cms])),
        }
        if len(cms) > 1:
            out.update({f"val_macc_b{b + 1}": m for b, m in enumerate(maccs)})
        return out

    return eval_fn


def predict_patches(segmenter: Network, params, images: jax.Array) -> jax.Array:
    """(B, h, w) predicted classes of (B, H, W, 3) images."""
    return jnp.argmax(segmenter.apply({"params": params}, images), -1)
