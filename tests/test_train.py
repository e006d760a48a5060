import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from o4a_jax import train
from o4a_jax.checkpoint import CheckpointMismatchError
from o4a_jax.nets import HeadsConfig, make_forward_dynamics


def setup(lr=1e-2):
    net = make_forward_dynamics(HeadsConfig(dynamics_hidden=(16,)), 3, 2)
    opt = optax.adam(lr)
    k = jax.random.key(0)
    src = jax.random.normal(k, (64, 3))
    edges = train.EdgeData(src, jnp.arange(64, dtype=jnp.int32) % 2, src * 0.5 + 1.0)
    state = train.init_params_state(net, opt, jax.random.key(1))
    return net, opt, edges, state, train.make_dynamics_step(net, 16, opt)


def test_fit_learns_and_reports():
    _, _, edges, state, step = setup()
    seen = []
    res = train.fit(
        "dyn",
        state,
        step,
        edges,
        jax.random.key(2),
        train.FitConfig(200, 50, 0, 0),
        progress_fn=lambda s, m: seen.append(s),
    )
    assert seen == [50, 100, 150, 200]
    assert res.history[-1]["dyn/loss"] < 0.2 * res.history[0]["dyn/loss"]
    assert int(res.state.step) == 200


@pytest.mark.parametrize("scan", [True, False])
def test_killed_run_resumes_without_losing_progress(tmp_path, scan):
    _, _, edges, state, step = setup()
    cfg = train.FitConfig(60, 10, 0, 20, scan=scan)
    full = train.fit("dyn", state, step, edges, jax.random.key(3), cfg)

    class Killed(Exception):
        pass

    def kill_at_30(s, m):
        if s == 30:
            raise Killed

    _, _, _, state, _ = setup()
    with pytest.raises(Killed):
        train.fit(
            "dyn",
            state,
            step,
            edges,
            jax.random.key(3),
            cfg,
            checkpoint_dir=str(tmp_path),
            progress_fn=kill_at_30,
        )
    resumed_from = []
    _, _, _, state, _ = setup()
    res = train.fit(
        "dyn",
        state,
        step,
        edges,
        jax.random.key(3),
        cfg,
        checkpoint_dir=str(tmp_path),
        progress_fn=lambda s, m: resumed_from.append(m.get("dyn/resumed_from")),
    )
    assert resumed_from[0] == 20.0  # the last checkpoint before the kill
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7),
        res.state.params,
        full.state.params,
    )


def test_resuming_another_width_names_the_checkpoint(tmp_path):
    _, opt, edges, state, step = setup()
    cfg = train.FitConfig(4, 2, 0, 2)
    train.fit("dyn", state, step, edges, jax.random.key(2), cfg, checkpoint_dir=str(tmp_path))
    wide = make_forward_dynamics(HeadsConfig(dynamics_hidden=(32,)), 3, 2)
    other = train.init_params_state(wide, opt, jax.random.key(1))
    with pytest.raises(CheckpointMismatchError, match="another network.*fresh folder"):
        train.fit(
            "dyn",
            other,
            train.make_dynamics_step(wide, 16, opt),
            edges,
            jax.random.key(2),
            cfg,
            checkpoint_dir=str(tmp_path),
        )


def test_non_finite_loss_stops_with_a_clear_error():
    _, _, edges, state, step = setup()
    bad = train.EdgeData(edges.src, edges.action, edges.dst.at[0].set(jnp.nan).at[1:].set(jnp.nan))
    with pytest.raises(train.NonFiniteLossError, match="dyn: dyn/loss became non-finite at step"):
        train.fit("dyn", state, step, bad, jax.random.key(0), train.FitConfig(20, 10, 0, 0))


def test_fit_config_validation():
    with pytest.raises(ValueError, match="multiple of chunk_size"):
        train.FitConfig(100, 30, 50, 0)
    with pytest.raises(ValueError, match="margin_pos < margin_neg"):
        train.LocalConfig(margin_pos=2.0, margin_neg=1.0)


def _three_trajectories():
    # world 0: trajectories of 10 and 3 samples; world 1: one of 8. has_next marks successors.
    lengths, worlds = [10, 3, 8], [0, 0, 1]
    has_next = np.concatenate([np.r_[np.ones(n - 1, bool), False] for n in lengths])
    world = np.concatenate([np.full(n, w) for n, w in zip(lengths, worlds, strict=True)])
    traj = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)])
    obs = np.zeros((len(world), 1, 4, 4, 3), np.uint8)
    data = train.make_local_data(obs, np.zeros(len(world), np.int32), world, has_next)
    return data, traj, world


def test_temporal_negatives_stay_in_their_trajectory_at_the_offsets():
    data, traj, world = _three_trajectories()
    cfg = train.LocalConfig(
        batch_size=512,
        negatives_same_world=1,
        negatives_any_world=1,
        negatives_temporal=3,
        temporal_offsets=(2, 4),
    )
    anchor, pos, neg = jax.jit(train.sample_local_batch, static_argnums=2)(
        data, jax.random.key(0), cfg
    )
    anchor, pos, neg = map(np.asarray, (anchor, pos, neg))
    assert neg.shape == (512, 5) == (512, cfg.negatives_per_anchor)
    np.testing.assert_array_equal(pos, anchor + 1)
    assert (traj[pos] == traj[anchor]).all()  # anchors always have a recorded successor
    assert (world[neg[:, 0]] == world[anchor]).all()  # the same-world column
    temporal = neg[:, 2:]
    short = traj[anchor] == 1  # 3 samples: no offset of 2..4 fits both ways from every anchor
    gap = np.abs(temporal - anchor[:, None])
    fits = traj[temporal] == traj[anchor][:, None]
    long = ~short
    assert fits[long].all() and ((gap[long] >= 2) & (gap[long] <= 4)).all()
    # Both directions are drawn, and every offset of the range appears.
    signed = (temporal - anchor[:, None])[long]
    assert (signed > 0).any() and (signed < 0).any()
    assert set(np.abs(signed).ravel()) == {2, 3, 4}
    # In the 3-sample trajectory (samples 10..12, anchors 10 and 11) only 10 -> 12 fits; any
    # other draw falls back to a sample of the anchor's world, never of the other world.
    inside = fits & short[:, None] & (gap >= 2)
    from_ten = np.broadcast_to(anchor[:, None] == 10, inside.shape)
    assert from_ten[inside].all() and (temporal[inside] == 12).all()
    assert inside.any() and (~inside & short[:, None]).any()
    assert (world[temporal[short]] == 0).all()


def test_temporal_negatives_are_read_from_the_config():
    data, _, _ = _three_trajectories()
    base = train.LocalConfig(batch_size=8, negatives_same_world=1, negatives_any_world=0)
    for k in (0, 2):
        cfg = train.LocalConfig(**{**base.__dict__, "negatives_temporal": k})
        _, _, neg = train.sample_local_batch(data, jax.random.key(1), cfg)
        assert neg.shape == (8, 1 + k) == (8, cfg.negatives_per_anchor)


def test_retrieval_term_keeps_the_plain_step_at_weight_zero_and_trains_when_on():
    net, opt, edges, state, plain = setup()
    off = train.make_dynamics_step(net, 16, opt, retrieval=train.RetrievalConfig(weight=0.0))
    key = jax.random.key(3)
    a, b = plain(state, edges, key)[1], off(state, edges, key)[1]
    assert float(a["loss"]) == float(b["loss"]) and "retrieval_loss" not in b  # same batches
    on = train.make_dynamics_step(
        net, 16, opt, retrieval=train.RetrievalConfig(weight=1.0, temperature=0.1, negatives=8)
    )
    first = on(state, edges, key)[1]
    assert float(first["loss"]) > float(first["mse_loss"])  # the term is added
    res = train.fit("dyn", state, on, edges, jax.random.key(4), train.FitConfig(300, 100, 0, 0))
    assert res.history[-1]["dyn/retrieval_loss"] < 0.5 * res.history[0]["dyn/retrieval_loss"]
    with pytest.raises(ValueError, match="temperature > 0"):
        train.RetrievalConfig(temperature=0.0)


def test_reach_batch_draws_positives_in_the_window_and_negatives_at_the_offsets():
    data, traj, world = _three_trajectories()
    cfg = train.ReachConfig(
        batch_size=512,
        window=2,
        negative_offsets=(3, 5),
        negatives_temporal=2,
        negatives_same_world=1,
    )
    anchor, pos, neg = map(
        np.asarray,
        jax.jit(train.sample_reach_batch, static_argnums=2)(data, jax.random.key(0), cfg),
    )
    assert neg.shape == (512, 3)
    assert (traj[pos] == traj[anchor]).all() and (np.abs(pos - anchor) <= 2).all()
    assert set(np.unique(pos - anchor)) == {-2, -1, 0, 1, 2}  # both ways, 0 included
    # anchors 0..4 of the 10-sample trajectory always fit an offset after them (no fallback)
    fits = (traj[anchor] == 0) & (anchor <= 4)
    gap = np.abs(neg[fits, :2] - anchor[fits, None])
    assert fits.sum() > 100 and ((gap >= 3) & (gap <= 5)).all()
    assert (traj[neg[fits, :2]] == 0).all()
    assert (world[neg] == world[anchor][:, None]).all()  # never another world
    with pytest.raises(ValueError, match="window < min"):
        train.ReachConfig(window=4, negative_offsets=(4, 8))
    with pytest.raises(ValueError, match="at least one negative"):
        train.ReachConfig(negatives_temporal=0, negatives_same_world=0)


def test_reach_head_learns_to_tell_near_from_far_in_time():
    # Codes that move along a line with time: r must learn "within the window" from time alone.
    from o4a_jax.nets import make_reach_head

    n, length = 2, 200
    t = np.arange(4 * length) % length
    codes = np.stack([np.cos(t / 15.0), np.sin(t / 15.0)], -1).astype(np.float32) * (
        t[:, None] / 40
    )
    has_next = (np.arange(4 * length) % length) != length - 1
    data = train.make_local_data(codes, np.zeros(len(t), np.int32), np.zeros(len(t), int), has_next)
    cfg = train.ReachConfig(num_steps=600, batch_size=128, window=3, negative_offsets=(8, 30))
    head = make_reach_head(HeadsConfig(locomotion_hidden=(32, 32)), n)
    opt = optax.adam(3e-3)
    res = train.fit(
        "reach",
        train.init_params_state(head, opt, jax.random.key(0)),
        train.make_reach_step(head, cfg, opt),
        data,
        jax.random.key(1),
        cfg.fit,
    )
    assert cfg.fit.num_steps == 600 and cfg.fit.save_every == cfg.chunk_size
    last = res.history[-1]
    assert last["reach/loss"] < 0.7 * res.history[0]["reach/loss"]
    logit = jax.vmap(lambda s, u: head.apply({"params": res.state.params}, s, u)[0])
    i = np.arange(20, 180)
    near = np.asarray(logit(codes[i], codes[i + 2]))
    far = np.asarray(logit(codes[i], codes[i + 15]))
    # a wide margin: the ordering, not a float-exact value
    assert (near > far).mean() > 0.9


def test_local_step_bench_times_every_piece_of_the_tiny_step(tmp_path):
    from experiments import configs, local_step_bench

    out = tmp_path / "bench"
    assert local_step_bench.main(["--preset", "tiny", "--steps", "1", "--out", str(out)]) == 0
    record = json.loads(out.with_suffix(".json").read_text())
    local = configs.indoor_tiny().o4a.local
    assert record["images"] == local.batch_size * (2 + local.negatives_per_anchor) * 2  # 2 cameras
    pieces = [r["piece"] for r in record["rows"]]
    assert pieces == ["step", "step_no_augment", "backbone_fwd", "augment"]
    assert all(r["ms"] > 0 and r["compile_s"] > 0 for r in record["rows"])
    assert record["backbone_fwd_gflop"] > 0 and record["peak_bf16_tflops"] is None  # a CPU
    # h's forward and backward (about twice the forward) on the same images, and the heads
    assert record["step_gflop"] > 2.5 * record["backbone_fwd_gflop"]
    counted = local_step_bench.bench("tiny", 1, flops_only=True)["flops"]
    assert counted == {r["piece"]: r["flops"] for r in record["rows"]}  # traced, not timed
    assert "| step |" in out.with_suffix(".md").read_text()
    assert local_step_bench.peak_tflops("NVIDIA H100 80GB HBM3") == 989.0


def test_traced_flops_count_convolutions_and_matmuls_forward_and_backward():
    from experiments.local_step_bench import traced_flops
    from o4a_jax.nets.conv import conv2d

    x, w = jnp.ones((4, 16, 16, 8)), jnp.ones((3, 3, 8, 12))
    conv = 2.0 * 4 * 16 * 16 * 12 * 8 * 9  # two FLOPs a multiply-add

    def stock(x, w):
        return jax.lax.conv_general_dilated(
            x, w, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")
        )

    assert traced_flops(stock, x, w) == conv
    assert traced_flops(lambda x, w: conv2d(x, w, (1, 1)), x, w) == conv  # the custom one
    # value and both gradients: the forward, the input gradient and the im2col weight gradient
    loss = jax.value_and_grad(lambda x, w: conv2d(x, w, (1, 1)).sum(), argnums=(0, 1))
    assert traced_flops(loss, x, w) == 3 * conv
    a, b = jnp.ones((6, 5)), jnp.ones((5, 7))
    assert traced_flops(lambda a, b: a @ b, a, b) == 2.0 * 6 * 5 * 7

    def scanned(a, b):
        return jax.lax.scan(lambda c, _: (c, c @ b), a, None, length=3)[1]

    assert traced_flops(scanned, a, b) == 3 * 2.0 * 6 * 5 * 7
    assert traced_flops(lambda a, b: (a @ b, 0.0)[1], a, b) == 0.0  # dead code is not counted
