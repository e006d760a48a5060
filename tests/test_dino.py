"""DINO: the loss against the paper's pseudo-code, the schedules, and one step checked field by
field (finite, EMA teacher, centre update, frozen last layer, no retracing)."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax import dino
from o4a_jax.nets.vit import ViTConfig

CFG = dino.DinoConfig(
    vit=ViTConfig.named("vit_nano8", depth=1, pos_grid=(2, 2), query_chunk=1024),
    out_dim=32,
    hidden_dim=32,
    bottleneck_dim=16,
    global_size=16,
    local_size=8,
    num_local=1,
    batch_size=4,
    num_steps=10,
    warmup_steps=2,
    warmup_teacher_temp=0.02,
    teacher_temp=0.05,
    warmup_teacher_temp_steps=4,
    freeze_last_layer_steps=1,
)


def test_loss_matches_the_pseudocode():
    rng = np.random.default_rng(0)
    student = rng.normal(size=(4, 3, 8))  # 2 global + 2 local crops, batch 3, K = 8
    teacher = rng.normal(size=(2, 3, 8))
    center = rng.normal(size=8) * 0.1
    loss, batch_center = dino.dino_loss(
        jnp.asarray(student), jnp.asarray(teacher), jnp.asarray(center), 0.04, 0.1
    )

    def softmax(x):
        e = np.exp(x - x.max(-1, keepdims=True))
        return e / e.sum(-1, keepdims=True)

    total, terms = 0.0, 0
    for iq in range(2):  # Algorithm 1 of Caron et al. 2021, every pair of different crops
        q = softmax((teacher[iq] - center) / 0.04)
        for v in range(4):
            if v == iq:
                continue
            total += np.mean(np.sum(-q * np.log(softmax(student[v] / 0.1)), -1))
            terms += 1
    assert float(loss) == pytest.approx(total / terms, rel=1e-5)
    np.testing.assert_allclose(batch_center, teacher.mean((0, 1)), rtol=1e-5)


def test_schedules():
    steps = jnp.arange(11)
    lr = np.asarray(dino.learning_rate(CFG, steps))
    peak = CFG.learning_rate * CFG.batch_size / 256
    assert lr[1] == pytest.approx(peak) and lr[0] == pytest.approx(peak / 2)
    assert lr[-1] == pytest.approx(CFG.min_learning_rate, rel=1e-3)
    assert (np.diff(lr[2:]) <= 1e-12).all()
    m = np.asarray(dino.teacher_momentum(CFG, steps))
    assert m[0] == pytest.approx(0.996) and m[-1] == pytest.approx(1.0)
    t = np.asarray(dino.teacher_temperature(CFG, steps))
    np.testing.assert_allclose(t[[0, 2, 4, 8]], [0.02, 0.035, 0.05, 0.05], rtol=1e-5)
    wd = np.asarray(dino.weight_decay(CFG, steps))
    assert wd[0] == pytest.approx(0.04) and wd[-1] == pytest.approx(0.4)


def test_clip_per_tensor():
    grads = {"a": jnp.full((4,), 3.0), "b": jnp.array([0.1, 0.0])}
    clipped = dino.clip_per_tensor(grads, 3.0)
    assert float(jnp.linalg.norm(clipped["a"])) == pytest.approx(3.0, rel=1e-5)
    np.testing.assert_allclose(clipped["b"], grads["b"])


def test_step_ema_centre_and_frozen_last_layer():
    frames = jax.random.randint(jax.random.key(1), (8, 24, 32, 3), 0, 256).astype(jnp.uint8)
    state = dino.init_dino_state(CFG, jax.random.key(0))
    chex.assert_trees_all_equal(state.params, state.teacher)
    step = jax.jit(chex.assert_max_traces(dino.make_dino_step(CFG), n=1))
    key = jax.random.key(2)
    new, metrics = step(state, frames, key)
    chex.assert_tree_all_finite((new, metrics))
    assert int(new.step) == 1
    m = float(dino.teacher_momentum(CFG, 0))
    expect = jax.tree.map(lambda t, s: m * t + (1 - m) * s, state.teacher, new.params)
    chex.assert_trees_all_close(new.teacher, expect, atol=1e-7)
    assert not np.allclose(
        new.params["backbone"]["cls_token"], state.params["backbone"]["cls_token"]
    )
    # the last layer is frozen for the first step: no gradient and no weight decay
    np.testing.assert_array_equal(new.params["head"]["last_v"], state.params["head"]["last_v"])

    # the centre: an EMA of the teacher's mean output on the step's own global crops
    @jax.jit
    def expected_center(state):
        k_idx, k_crop = jax.random.split(key)
        idx = jax.random.randint(k_idx, (CFG.batch_size,), 0, frames.shape[0])
        globals_, _ = jax.vmap(dino.multi_crop, in_axes=(0, 0, None))(
            jax.random.split(k_crop, CFG.batch_size), frames[idx], CFG
        )
        out = dino.make_dino_network(CFG).apply(
            {"params": state.teacher}, globals_.reshape(-1, 16, 16, 3)
        )
        return 0.9 * state.center + 0.1 * out.mean(0)

    np.testing.assert_allclose(new.center, expected_center(state), rtol=1e-4, atol=1e-6)
    # more steps: no retrace, finite, and the last layer now learns
    later = new
    for i in range(2):
        later, metrics = step(later, frames, jax.random.fold_in(key, i))
    assert int(later.step) == 3 and np.isfinite(float(metrics["loss"]))
    assert not np.array_equal(later.params["head"]["last_v"], new.params["head"]["last_v"])


def test_multi_crop_shapes_and_config_errors():
    image = jax.random.randint(jax.random.key(0), (24, 32, 3), 0, 256).astype(jnp.uint8)
    g, loc = jax.jit(dino.multi_crop, static_argnums=2)(jax.random.key(1), image, CFG)
    chex.assert_shape(g, (2, 16, 16, 3))
    chex.assert_shape(loc, (1, 8, 8, 3))
    assert float(g.min()) >= 0.0 and float(g.max()) <= 1.0
    assert not np.allclose(g[0], g[1])
    with pytest.raises(ValueError, match="multiples of the patch"):
        dataclasses.replace(CFG, global_size=20)
