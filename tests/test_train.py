import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from o4a_jax import train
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
