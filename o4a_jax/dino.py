"""DINO self-supervised pretraining (Caron et al. 2021) of the ViT, in JAX.

A student and a teacher of the same architecture (ViT + projection head) see different
augmented crops of each image: 2 global crops (the teacher sees only these) and several
small local crops (the student sees all). The student learns to match, for every pair of
different crops, the teacher's output distribution (cross-entropy). The teacher is an
exponential moving average of the student (momentum on a cosine schedule to 1); its outputs
are centred (an EMA of their batch mean, against collapse onto one dimension) and sharpened (a
low temperature, warmed up linearly), against collapse onto the uniform distribution.

:func:`make_dino_step` builds ``step(state, frames, key) -> (state, metrics)`` for
:func:`o4a_jax.train.fit` (resumable orbax checkpoints, non-finite stop): it samples a batch
of frames (N, H, W, 3) uint8 on the device, draws the crops inside the jitted step
(:mod:`o4a_jax.augment`), and applies AdamW (learning rate with linear warmup then cosine
decay, weight decay on a cosine schedule, no decay on biases and norms), DINO's per-tensor
gradient clipping, and the frozen last layer of the first steps.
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
from o4a_jax.nets.common import Network
from o4a_jax.nets.vit import ViTConfig, make_vit


@dataclasses.dataclass(frozen=True)
class DinoConfig:
    """DINO's settings; the defaults are the official ViT-S recipe where it applies.

    Attributes:
      vit: the backbone.
      out_dim: K, the projection head's output dimension (official: 65,536).
      hidden_dim: the head's hidden width.
      bottleneck_dim: width before the weight-normalised last layer.
      head_layers: linear layers before the bottleneck's L2 normalisation.
      norm_last_layer: fix the last layer's weight-norm gain to 1 (more stable).
      global_size: side of the 2 global crops, pixels (official: 224).
      local_size: side of the local crops, pixels (official: 96).
      num_local: local crops per image.
      global_scale, local_scale: area-fraction ranges of the crops.
      batch_size: images per step.
      num_steps: steps of the whole run (the schedules' length).
      learning_rate: peak learning rate at batch 256 (scaled by batch_size / 256).
      min_learning_rate: end of the cosine decay.
      warmup_steps: linear learning-rate warmup.
      weight_decay, weight_decay_end: cosine schedule of AdamW's decay.
      momentum_teacher: the EMA momentum at step 0 (cosine to 1 at the end).
      teacher_temp: teacher temperature after warmup.
      warmup_teacher_temp: teacher temperature at step 0.
      warmup_teacher_temp_steps: steps of the linear temperature warmup.
      student_temp: student temperature.
      center_momentum: EMA momentum of the centre.
      clip_grad: per-tensor gradient-norm clip (0: none).
      freeze_last_layer_steps: the last layer gets no update for this many steps.
    """

    vit: ViTConfig = ViTConfig()
    out_dim: int = 65536
    hidden_dim: int = 2048
    bottleneck_dim: int = 256
    head_layers: int = 3
    norm_last_layer: bool = True
    global_size: int = 224
    local_size: int = 96
    num_local: int = 8
    global_scale: tuple[float, float] = (0.4, 1.0)
    local_scale: tuple[float, float] = (0.05, 0.4)
    batch_size: int = 64
    num_steps: int = 10_000
    learning_rate: float = 5e-4
    min_learning_rate: float = 1e-6
    warmup_steps: int = 500
    weight_decay: float = 0.04
    weight_decay_end: float = 0.4
    momentum_teacher: float = 0.996
    teacher_temp: float = 0.04
    warmup_teacher_temp: float = 0.04
    warmup_teacher_temp_steps: int = 0
    student_temp: float = 0.1
    center_momentum: float = 0.9
    clip_grad: float = 3.0
    freeze_last_layer_steps: int = 0

    def __post_init__(self):
        if self.global_size % self.vit.patch or self.local_size % self.vit.patch:
            raise ValueError(
                f"DinoConfig: crop sizes {self.global_size}, {self.local_size} must be "
                f"multiples of the patch size {self.vit.patch}"
            )
        if self.num_local < 0 or self.batch_size < 1 or self.num_steps < 1:
            raise ValueError("DinoConfig: num_local >= 0, batch_size >= 1, num_steps >= 1")
        if self.head_layers < 1:
            raise ValueError("DinoConfig.head_layers must be >= 1")

    @property
    def peak_learning_rate(self) -> float:
        return self.learning_rate * self.batch_size / 256


# ---------------------------------------------------------------------------------------------
# The projection head.


class DinoHead(nn.Module):
    """CLS (D,) -> K logits: MLP (GELU) -> bottleneck -> L2 normalise -> weight-normed linear."""

    out_dim: int
    hidden_dim: int
    bottleneck_dim: int
    layers: int
    norm_last_layer: bool

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        init = nn.initializers.truncated_normal(0.02)
        widths = [self.hidden_dim] * (self.layers - 1) + [self.bottleneck_dim]
        for i, w in enumerate(widths):
            x = nn.Dense(w, kernel_init=init, name=f"mlp_{i}")(x)
            if i < len(widths) - 1:
                x = nn.gelu(x, approximate=False)
        x = x / jnp.maximum(jnp.linalg.norm(x, axis=-1, keepdims=True), 1e-12)
        v = self.param("last_v", init, (self.bottleneck_dim, self.out_dim))
        g = self.param("last_g", nn.initializers.ones, (self.out_dim,))
        if self.norm_last_layer:
            g = jnp.ones_like(g)
        w = v / jnp.linalg.norm(v, axis=0, keepdims=True) * g[None, :]
        return x @ w


def make_dino_network(config: DinoConfig) -> Network:
    """The student / teacher network as ``(init, apply)``.

    ``init(key) -> {"params": {"backbone", "head"}}``; ``apply(variables, images (B, h, w, 3))
    -> (B, K)`` logits from the CLS token.
    """
    backbone = make_vit(config.vit)
    head = DinoHead(
        config.out_dim,
        config.hidden_dim,
        config.bottleneck_dim,
        config.head_layers,
        config.norm_last_layer,
    )

    def init(key):
        k_b, k_h = jax.random.split(key)
        h = head.init(k_h, jnp.zeros((1, config.vit.width)))["params"]
        return {"params": {"backbone": backbone.init(k_b)["params"], "head": h}}

    def apply(variables, images):
        params = variables["params"]
        cls = backbone.apply({"params": params["backbone"]}, images).cls
        return head.apply({"params": params["head"]}, cls)

    return Network(init, apply)


# ---------------------------------------------------------------------------------------------
# Schedules (functions of the step, traced).


def cosine(step, num_steps: int, start: float, end: float) -> jax.Array:
    """``start`` at step 0 to ``end`` at ``num_steps`` along a half cosine."""
    t = jnp.clip(step / max(num_steps, 1), 0.0, 1.0)
    return end + 0.5 * (start - end) * (1 + jnp.cos(jnp.pi * t))


def learning_rate(config: DinoConfig, step) -> jax.Array:
    """Linear warmup to the peak, then cosine decay to ``min_learning_rate``."""
    peak = config.peak_learning_rate
    warm = peak * (step + 1) / max(config.warmup_steps, 1)
    rest = cosine(step - config.warmup_steps, config.num_steps - config.warmup_steps, peak,
                  config.min_learning_rate)  # fmt: skip
    return jnp.where(step < config.warmup_steps, warm, rest)


def teacher_temperature(config: DinoConfig, step) -> jax.Array:
    """Linear warmup from ``warmup_teacher_temp`` to ``teacher_temp``, then constant."""
    n = config.warmup_teacher_temp_steps
    if n == 0:
        return jnp.float32(config.teacher_temp)
    t = jnp.clip(step / n, 0.0, 1.0)
    return config.warmup_teacher_temp + t * (config.teacher_temp - config.warmup_teacher_temp)


def teacher_momentum(config: DinoConfig, step) -> jax.Array:
    return cosine(step, config.num_steps, config.momentum_teacher, 1.0)


def weight_decay(config: DinoConfig, step) -> jax.Array:
    return cosine(step, config.num_steps, config.weight_decay, config.weight_decay_end)


# ---------------------------------------------------------------------------------------------
# Multi-crop.


VIEW_UNIFORMS = aug.CROP_UNIFORMS + aug.JITTER_UNIFORMS + 5  # flip, gray, blur (2), solarise


def multi_crop(key: jax.Array, image: jax.Array, config: DinoConfig):
    """DINO's crops of ONE image (H, W, 3) uint8: (globals (2, G, G, 3), locals (L, l, l, 3)),
    float32 in [0, 1]. Each crop: random resized crop, flip, colour jitter (p 0.8), grayscale
    (p 0.2); blur p 1.0 / 0.1 on the global crops and 0.5 on the local ones; solarisation
    (p 0.2) on the second global crop."""
    image = aug.to_float(image)
    g, loc = (config.global_size,) * 2, (config.local_size,) * 2

    def view(key, size, scale, blur_p, solar_p):
        u = jax.random.uniform(key, (VIEW_UNIFORMS,))
        cuts = np.cumsum([aug.CROP_UNIFORMS, 1, aug.JITTER_UNIFORMS, 1, 2])
        u_crop, u_flip, u_jit, u_gray, u_blur, u_sol = jnp.split(u, cuts)
        box = aug.crop_box(u_crop, image.shape[:2], scale)
        x, _ = aug.warp(image, aug.crop_matrix(box, size), size)
        x, _ = aug.flip(x, None, u_flip[0] < 0.5)
        x = aug.jitter(x, u_jit, 0.4, 0.4, 0.2, 0.1, p=0.8)
        x = aug.grayscale(x, u_gray[0] < 0.2)
        x = aug.blur(x, u_blur, (0.1, 2.0), p=blur_p)
        return aug.solarize(x, u_sol[0] < solar_p)

    k_glob, k_loc = jax.random.split(key)
    # the two global crops differ only in their blur and solarisation probabilities
    globals_ = jax.vmap(lambda k, b, so: view(k, g, config.global_scale, b, so))(
        jax.random.split(k_glob), jnp.array([1.0, 0.1]), jnp.array([0.0, 0.2])
    )
    local_keys = jax.random.split(k_loc, config.num_local)
    locals_ = jax.vmap(lambda k: view(k, loc, config.local_scale, 0.5, 0.0))(local_keys)
    return globals_, locals_


# ---------------------------------------------------------------------------------------------
# The loss and the step.


def dino_loss(student: jax.Array, teacher: jax.Array, center, teacher_temp, student_temp):
    """DINO's cross-entropy over crop pairs and the teacher's batch centre.

    Args:
      student: (V, B, K) student logits for V crops (the first 2 are the global ones).
      teacher: (2, B, K) teacher logits for the global crops.
      center: (K,) the current centre.
      teacher_temp, student_temp: temperatures.

    Returns:
      (loss, batch centre (K,)): the mean over the 2 x V - 2 pairs of different crops of
      the per-image cross-entropy H(softmax((t - c) / T_t), softmax(s / T_s)), and the mean
      teacher logit over the batch (for the centre's EMA).
    """
    q = jax.nn.softmax((teacher - center[None, None]) / teacher_temp, axis=-1)
    q = jax.lax.stop_gradient(q)
    log_p = jax.nn.log_softmax(student / student_temp, axis=-1)
    ce = -jnp.einsum("tbk,vbk->tvb", q, log_p).mean(-1)  # (2, V)
    pairs = 1.0 - jnp.eye(2, student.shape[0])  # skip a crop against itself
    loss = jnp.sum(ce * pairs) / jnp.sum(pairs)
    return loss, jax.lax.stop_gradient(teacher.mean((0, 1)))


@struct.dataclass
class DinoState:
    """The state of a DINO run (``fit`` reads ``step``, ``params``, ``batch_stats``).

    Attributes:
      step: () int32 steps taken.
      params: the student's {"backbone", "head"}.
      opt_state: AdamW's state.
      batch_stats: {} (no batch norm; kept for fit).
      teacher: the teacher's {"backbone", "head"} (the EMA).
      center: (K,) the EMA of the teacher's mean output.
    """

    step: jax.Array
    params: dict
    opt_state: optax.OptState
    batch_stats: dict
    teacher: dict
    center: jax.Array


def _decay_mask(params):
    """Weight decay on matrices only (DINO exempts biases and norm parameters)."""
    return jax.tree.map(lambda x: x.ndim > 1, params)


def make_optimizer(config: DinoConfig) -> optax.GradientTransformation:
    """AdamW with DINO's learning-rate and weight-decay schedules (functions of the count)."""
    return optax.chain(
        optax.scale_by_adam(),
        optax.add_decayed_weights(lambda n: weight_decay(config, n), mask=_decay_mask),
        optax.scale_by_learning_rate(lambda n: learning_rate(config, n)),
    )


def init_dino_state(config: DinoConfig, key: jax.Array) -> DinoState:
    """Student = teacher at step 0, centre zero."""
    net = make_dino_network(config)
    params = net.init(key)["params"]
    opt = make_optimizer(config)
    teacher = jax.tree.map(jnp.copy, params)
    return DinoState(jnp.int32(0), params, opt.init(params), {}, teacher, jnp.zeros(config.out_dim))


def clip_per_tensor(grads, max_norm: float):
    """DINO's clipping: each tensor's gradient scaled to norm <= ``max_norm``."""
    if not max_norm:
        return grads

    def clip(g):
        norm = jnp.linalg.norm(g.reshape(-1))
        return g * jnp.minimum(1.0, max_norm / (norm + 1e-6))

    return jax.tree.map(clip, grads)


def _freeze_last_layer(tree, frozen):
    head = dict(tree["head"])
    for name in ("last_v", "last_g"):
        head[name] = jnp.where(frozen, 0.0, head[name])
    return {**tree, "head": head}


def make_dino_step(config: DinoConfig):
    """``step(state: DinoState, frames (N, H, W, 3) uint8, key) -> (state, metrics)``.

    Metrics: loss, teacher_entropy (of the sharpened, centred teacher distribution; a
    collapse onto one dimension drives it to 0), lr, momentum.
    """
    net = make_dino_network(config)
    optimizer = make_optimizer(config)
    n_views = 2 + config.num_local

    def forward_student(params, globals_, locals_):
        b = globals_.shape[1]
        out = [net.apply({"params": params}, globals_.reshape((-1,) + globals_.shape[2:]))]
        if config.num_local:
            out.append(net.apply({"params": params}, locals_.reshape((-1,) + locals_.shape[2:])))
        return jnp.concatenate(out).reshape(n_views, b, config.out_dim)

    def step(state: DinoState, frames: jax.Array, key: jax.Array):
        k_idx, k_crop = jax.random.split(key)
        idx = jax.random.randint(k_idx, (config.batch_size,), 0, frames.shape[0])
        crop_keys = jax.random.split(k_crop, config.batch_size)
        globals_, locals_ = jax.vmap(multi_crop, in_axes=(0, 0, None))(
            crop_keys, frames[idx], config
        )
        globals_ = jnp.swapaxes(globals_, 0, 1)  # (2, B, G, G, 3): crops first, like outputs
        locals_ = jnp.swapaxes(locals_, 0, 1)  # (L, B, l, l, 3)
        t_temp = teacher_temperature(config, state.step)
        teacher_out = net.apply(
            {"params": state.teacher}, globals_.reshape((-1,) + globals_.shape[2:])
        ).reshape(2, config.batch_size, config.out_dim)

        def loss_fn(params):
            student_out = forward_student(params, globals_, locals_)
            return dino_loss(student_out, teacher_out, state.center, t_temp, config.student_temp)

        (loss, batch_center), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        grads = clip_per_tensor(grads, config.clip_grad)
        # the first steps leave the last layer alone (no gradient, no decay), as DINO does
        frozen = state.step < config.freeze_last_layer_steps
        grads = _freeze_last_layer(grads, frozen)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        updates = _freeze_last_layer(updates, frozen)
        params = optax.apply_updates(state.params, updates)
        m = teacher_momentum(config, state.step)
        teacher = jax.tree.map(lambda t, s: m * t + (1 - m) * s, state.teacher, params)
        cm = config.center_momentum
        center = state.center * cm + batch_center * (1 - cm)
        q = jax.nn.softmax((teacher_out - state.center[None, None]) / t_temp, axis=-1)
        entropy = -jnp.sum(q * jnp.log(q + 1e-12), -1).mean()
        new = DinoState(state.step + 1, params, opt_state, state.batch_stats, teacher, center)
        metrics = {
            "loss": loss,
            "teacher_entropy": entropy,
            "lr": learning_rate(config, state.step),
            "momentum": m,
        }
        return new, metrics

    return step


def teacher_backbone(state: DinoState) -> dict:
    """The pretrained ViT's params (the teacher's, as DINO releases)."""
    return state.teacher["backbone"]
