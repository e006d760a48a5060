"""Every option the README credits with an effect is read by the code: each test flips one."""

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np
import optax

from o4a_jax import graph as graph_lib
from o4a_jax import losses, pipeline, train
from o4a_jax.nets import (
    BackboneConfig,
    HeadsConfig,
    make_backbone,
    make_geodesic_regressor,
    make_locomotion_head,
)

OBS_SHAPE = (1, 16, 16, 3)


def _local_setup(**local):
    backbone = make_backbone(
        BackboneConfig(channels=(4, 4), strides=(2, 2), hidden=(8,), code_dim=4), OBS_SHAPE
    )
    head = make_locomotion_head(HeadsConfig((8,)), 4, 10)
    rng = np.random.default_rng(0)
    n = 40
    obs = rng.integers(0, 255, (n, *OBS_SHAPE), dtype=np.uint8)
    has_next = np.r_[np.ones(19, bool), False, np.ones(19, bool), False]
    data = train.make_local_data(obs, rng.integers(1, 9, n), np.zeros(n, int), has_next)
    cfg = train.LocalConfig(batch_size=8, **local)
    state = train.init_local_state(backbone, head, optax.sgd(0.1), jax.random.key(0))
    return backbone, head, cfg, state, data


def _local_metrics(**local):
    backbone, head, cfg, state, data = _local_setup(**local)

    @jax.jit
    def loss(params, stats, data):
        return train.local_loss(
            backbone, head, cfg, 9, params, stats, data, jax.random.key(1), True
        )

    return loss(state.params, state.batch_stats, data)[1][1]


def test_stop_on_self_adds_the_self_pair_term():
    on, off = _local_metrics(stop_on_self=True), _local_metrics(stop_on_self=False)
    assert float(on["siamese"]) == float(off["siamese"])  # same batch, same codes
    assert float(on["locomotion_ce"]) != float(off["locomotion_ce"])


def test_locomotion_weight_scales_the_head_loss():
    a, b = _local_metrics(locomotion_weight=1.0), _local_metrics(locomotion_weight=3.0)
    np.testing.assert_allclose(
        float(b["loss"]) - float(a["loss"]), 2.0 * float(a["locomotion_ce"]), rtol=1e-5
    )


def test_local_forward_weight_adds_a_forward_term_that_reaches_h():
    from o4a_jax.nets import make_forward_dynamics

    backbone, head, _, _, data = _local_setup()
    forward = make_forward_dynamics(HeadsConfig(dynamics_hidden=(8,)), 4, 9)
    state = train.init_local_state(backbone, head, optax.sgd(0.1), jax.random.key(0), forward)
    key = jax.random.key(1)

    def run(weight):
        cfg = train.LocalConfig(batch_size=8, forward_weight=weight)
        grad_fn = jax.jit(
            jax.grad(
                lambda p: train.local_loss(
                    backbone,
                    head,
                    cfg,
                    9,
                    p,
                    state.batch_stats,
                    data,
                    key,
                    True,
                    forward=forward,
                ),
                has_aux=True,
            )
        )
        return grad_fn(state.params)

    g0, (_, m0) = run(0.0)
    g1, (_, m1) = run(2.0)
    assert "forward_sq" not in m0 and float(m1["forward_sq"]) > 0
    np.testing.assert_allclose(
        float(m1["loss"]) - float(m0["loss"]), 2.0 * float(m1["forward_sq"]), rtol=1e-5
    )
    assert float(m1["siamese"]) == float(m0["siamese"])  # same batch, same codes
    # the term trains g and moves h's gradient (the squared error reaches the backbone)
    assert not np.allclose(jax.tree.leaves(g0["forward"])[0], jax.tree.leaves(g1["forward"])[0])
    assert any(
        not np.allclose(a, b)
        for a, b in zip(
            jax.tree.leaves(g0["backbone"]), jax.tree.leaves(g1["backbone"]), strict=True
        )
    )
    cfg = train.LocalConfig(batch_size=8, forward_weight=1.0)
    try:
        train.local_loss(backbone, head, cfg, 9, state.params, state.batch_stats, data, key, True)
    except ValueError as e:
        assert "forward" in str(e)
    else:
        raise AssertionError("the forward term without its model must be refused")
    try:
        train.LocalConfig(forward_weight=-1.0)
    except ValueError as e:
        assert "forward_weight" in str(e)
    else:
        raise AssertionError("a negative forward weight must be refused")


def test_margins_enter_the_siamese_loss():
    a = _local_metrics(margin_pos=1.0, margin_neg=2.0)
    b = _local_metrics(margin_pos=1.0, margin_neg=10.0)
    assert float(b["siamese"]) > float(a["siamese"])  # negatives now sit inside the margin


def test_pair_features_change_what_the_pair_heads_see():
    x_s, x_t = jnp.arange(4.0), jnp.arange(4.0)[::-1]
    widths = {}
    for mode in ("concat", "difference"):
        heads = HeadsConfig((8,), (8,), (8,), pair_features=mode)
        for name, net in (
            ("locomotion", make_locomotion_head(heads, 4, 10)),
            ("geodesic", make_geodesic_regressor(heads, 4)),
        ):
            params = net.init(jax.random.key(0))
            kernel = params["params"]["mlp"]["dense_0"]["kernel"]
            widths[(mode, name)] = kernel.shape[0]
            assert np.isfinite(np.asarray(net.apply(params, x_s, x_t))).all()
    assert widths[("concat", "locomotion")] == 8 and widths[("difference", "locomotion")] == 16
    assert widths[("concat", "geodesic")] == 8 and widths[("difference", "geodesic")] == 16


def test_compute_dtype_runs_the_convolutions_in_bfloat16():
    obs = jnp.asarray(np.random.default_rng(1).integers(0, 255, (2, *OBS_SHAPE)), jnp.uint8)
    outs = {}
    for dtype in ("float32", "bfloat16"):
        cfg = BackboneConfig(channels=(4,), strides=(2,), hidden=(8,), code_dim=4)
        net = make_backbone(dataclasses.replace(cfg, compute_dtype=dtype), OBS_SHAPE)
        variables = net.init(jax.random.key(0))
        jaxpr = str(jax.make_jaxpr(lambda v, o, net=net: net.apply(v, o))(variables, obs))
        outs[dtype] = (net.apply(variables, obs), "bf16" in jaxpr)
    assert not outs["float32"][1] and outs["bfloat16"][1]
    assert outs["bfloat16"][0].dtype == jnp.float32  # codes stay float32
    assert not np.array_equal(outs["float32"][0], outs["bfloat16"][0])


def test_bn_momentum_sets_the_running_average():
    obs = jnp.asarray(np.random.default_rng(2).integers(0, 255, (8, *OBS_SHAPE)), jnp.uint8)
    means = []
    for momentum in (0.9, 0.5):
        cfg = BackboneConfig(channels=(4,), strides=(2,), hidden=(8,), code_dim=4)
        net = make_backbone(dataclasses.replace(cfg, bn_momentum=momentum), OBS_SHAPE)
        variables = net.init(jax.random.key(0))
        _, stats = net.apply(variables, obs, train=True)
        means.append(np.asarray(stats["bn_0"]["mean"]))
    # Running mean starts at 0: after one update it is (1 - momentum) x batch mean.
    np.testing.assert_allclose(means[1], means[0] * 5.0, rtol=1e-4, atol=1e-6)


def _two_node_graph():
    codes = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], np.float32)
    return graph_lib.Graph(
        codes=codes,
        node_of_sample=np.arange(3, dtype=np.int32),
        first_sample=np.arange(3, dtype=np.int32),
        src=np.array([0, 1, 0], np.int32),
        dst=np.array([1, 2, 2], np.int32),
        weight=np.ones(3, np.float32),
        action=np.array([3, 4, 5], np.int32),  # f-dagger's labels
        is_chain=np.array([True, True, False]),
        observed_action=np.array([7, 8, -1], np.int32),  # the recorded ones
    )


def test_dynamics_edges_chain_keeps_recorded_transitions_and_their_actions():
    g = _two_node_graph()
    every = pipeline.edge_data([g], "all")
    chain = pipeline.edge_data([g], "chain")
    np.testing.assert_array_equal(every.action, [3, 4, 5])
    np.testing.assert_array_equal(chain.action, [7, 8])
    np.testing.assert_array_equal(chain.dst, g.codes[[1, 2]])


def test_dynamics_shift_noise_and_geodesic_input_noise_act():
    from o4a_jax.nets import make_forward_dynamics

    net = make_forward_dynamics(HeadsConfig(dynamics_hidden=(8,)), 2, 9)
    g = _two_node_graph()
    edges = pipeline.edge_data([g], "all")
    losses = []
    for noise in (0.0, 1.0):
        step = train.make_dynamics_step(net, 4, optax.sgd(0.0), shift_noise=noise)
        state = train.init_params_state(net, optax.sgd(0.0), jax.random.key(0))
        losses.append(float(step(state, edges, jax.random.key(1))[1]["loss"]))
    assert losses[0] != losses[1]
    reg = make_geodesic_regressor(HeadsConfig(geodesic_hidden=(8,)), 2)
    data = pipeline._geodesic_data([g], 8, jax.random.key(0))
    one = jax.tree.map(lambda x: x[0], data)
    out = []
    for noise in (0.0, 0.5):
        step = train.make_geodesic_step(reg, train.GeodesicConfig(4, noise), optax.sgd(0.0))
        state = train.init_params_state(reg, optax.sgd(0.0), jax.random.key(0))
        out.append(float(step(state, one, jax.random.key(2))[1]["loss"]))
    assert out[0] != out[1]


def test_graph_max_goals_caps_the_goals_not_the_vertices():
    g = _two_node_graph()
    full = pipeline._geodesic_data([g], 8, jax.random.key(0))
    assert full.dist.shape == (1, 3, 3)
    np.testing.assert_array_equal(full.dist[0], graph_lib.shortest_paths(g).T)  # d_G(v -> goal)
    capped = pipeline._geodesic_data([g], 2, jax.random.key(0))
    assert capped.dist.shape == (1, 2, 3) and int(capped.num_goals[0]) == 2
    assert int(capped.num_nodes[0]) == 3  # every vertex is still a first argument


class _ScaledDistance:
    """A stand-in regressor p+(x, g) = w (g - x) on 1-D codes: exact on a corridor when w = 1."""

    def apply(self, variables, x, g):
        return variables["params"]["w"] * (g[0] - x[0])


def _corridor_data():
    # 0 -> 1 -> ... -> 5 with unit codes: d_G(u -> g) - d_G(u + 1 -> g) = 1 wherever both exist
    codes = np.arange(6, dtype=np.float32)[:, None]
    g = dataclasses.replace(
        _two_node_graph(),
        codes=codes,
        node_of_sample=np.arange(6, dtype=np.int32),
        first_sample=np.arange(6, dtype=np.int32),
        src=np.arange(5, dtype=np.int32),
        dst=np.arange(1, 6, dtype=np.int32),
        weight=np.ones(5, np.float32),
        action=np.ones(5, np.int32),
        is_chain=np.ones(5, bool),
        observed_action=np.ones(5, np.int32),
    )
    return jax.tree.map(lambda x: x[0], pipeline._geodesic_data([g], 8, jax.random.key(0)))


def test_geodesic_edge_weight_adds_the_edge_term():
    data = _corridor_data()
    state = train.TrainState(jnp.int32(0), {"w": jnp.float32(3.0)}, optax.sgd(0.0).init({}), {})
    metrics = {}
    for weight in (0.0, 0.5):
        cfg = train.GeodesicConfig(batch_size=64, input_noise=0.0, edge_weight=weight)
        step = train.make_geodesic_step(_ScaledDistance(), cfg, optax.sgd(0.0))
        metrics[weight] = step(state, data, jax.random.key(1))[1]
    assert "edge_loss" not in metrics[0.0]
    # every sampled pair with both ends reaching the goal: predicted difference w = 3, true 1
    assert float(metrics[0.5]["edge_loss"]) == 4.0
    np.testing.assert_allclose(
        metrics[0.5]["loss"], metrics[0.5]["point_loss"] + 0.5 * 4.0, rtol=1e-6
    )
    exact = train.TrainState(jnp.int32(0), {"w": jnp.float32(1.0)}, optax.sgd(0.0).init({}), {})
    cfg = train.GeodesicConfig(batch_size=64, input_noise=0.0, edge_weight=1.0)
    out = train.make_geodesic_step(_ScaledDistance(), cfg, optax.sgd(0.0))(
        exact, data, jax.random.key(1)
    )[1]
    assert float(out["edge_loss"]) == 0.0 and float(out["point_loss"]) == 0.0


class _ShiftDynamics:
    """A stand-in f(x, a) = x + a on 1-D codes: on the corridor, action 1 guesses the next
    vertex's code exactly and action 0 guesses the vertex itself."""

    def apply(self, variables, x, a):
        return x + a


def test_edge_guesses_apply_f_to_each_edge_source_and_action():
    g = _two_node_graph()  # codes (3, 2), actions 3, 4, 5 on edges 0->1, 1->2, 0->2
    f = _ShiftDynamics()
    guesses = pipeline.edge_guesses(f, None, g, batch=2)  # two batches
    np.testing.assert_allclose(guesses, g.codes[g.src] + g.action[:, None])
    # 3 edges pad to 4; a graph of 4 edges then reuses that compiled shape
    np.testing.assert_allclose(pipeline.edge_guesses(f, None, g, batch=4), guesses)
    compiled = pipeline._guess_batch._cache_size()
    four = dataclasses.replace(
        g, src=np.r_[g.src, 1], dst=np.r_[g.dst, 2], action=np.r_[g.action, 6].astype(np.int32)
    )
    np.testing.assert_allclose(
        pipeline.edge_guesses(f, None, four, batch=4), four.codes[four.src] + four.action[:, None]
    )
    assert pipeline._guess_batch._cache_size() == compiled


def test_geodesic_guess_weight_fits_p_plus_on_f_guesses_of_the_edge_ends():
    data = _corridor_data()  # codes 0..5, edges u -> u + 1
    state = train.TrainState(jnp.int32(0), {"w": jnp.float32(1.0)}, optax.sgd(0.0).init({}), {})

    def guess_loss(action):
        guesses = np.asarray(data.codes[data.edge_src]) + action  # f(x_u, a) = x_u + a
        with_guess = dataclasses.replace(data, edge_guess=jnp.asarray(guesses))
        cfg = train.GeodesicConfig(batch_size=64, input_noise=0.0, guess_weight=2.0)
        out = train.make_geodesic_step(_ScaledDistance(), cfg, optax.sgd(0.0))(
            state, with_guess, jax.random.key(1)
        )[1]
        np.testing.assert_allclose(out["loss"], out["point_loss"] + 2.0 * out["guess_loss"])
        return float(out["guess_loss"])

    # p+ = g - x is exact on the codes; f's guess of v scores as v when it is v's code ...
    assert guess_loss(1.0) == 0.0
    # ... and one unit off (squared error 1) when f guesses u instead of v
    assert guess_loss(0.0) == 1.0
    cfg = train.GeodesicConfig(batch_size=8, guess_weight=1.0)
    step = train.make_geodesic_step(_ScaledDistance(), cfg, optax.sgd(0.0))
    try:
        step(state, data, jax.random.key(1))  # no guesses in the data
    except ValueError as e:
        assert "guesses" in str(e)
    else:
        raise AssertionError("the guess term without f's guesses must be refused")


def test_fit_geodesic_guess_term_needs_f_and_enters_the_fingerprint():
    g = _two_node_graph()
    cfg = dataclasses.replace(pipeline.O4AConfig(), geodesic=train.GeodesicConfig(guess_weight=1.0))
    try:
        pipeline.fit_geodesic(cfg, {"w": g}, jax.random.key(0))
    except ValueError as e:
        assert "dynamics" in str(e)
    else:
        raise AssertionError("the guess term without f must be refused")
    off = pipeline.geodesic_inputs(pipeline.O4AConfig(), "graph")
    on = pipeline.geodesic_inputs(cfg, "graph")
    longer_f = dataclasses.replace(
        cfg, dynamics_fit=dataclasses.replace(cfg.dynamics_fit, num_steps=7)
    )
    assert len({off, on, pipeline.geodesic_inputs(longer_f, "graph")}) == 3
    # with the term off, f's schedule is not p+'s input
    off_longer_f = dataclasses.replace(longer_f, geodesic=train.GeodesicConfig())
    assert pipeline.geodesic_inputs(off_longer_f, "graph") == off


def test_geodesic_config_rejects_a_negative_edge_or_guess_weight():
    for name in ("edge_weight", "guess_weight"):
        try:
            train.GeodesicConfig(**{name: -1.0})
        except ValueError as e:
            assert name in str(e)
        else:
            raise AssertionError(f"a negative {name} must be refused")


def test_o4a_config_rejects_unknown_edges():
    try:
        dataclasses.replace(pipeline.O4AConfig(), dynamics_edges="some")
    except ValueError as e:
        assert "dynamics_edges" in str(e)
    else:
        raise AssertionError("an unknown dynamics_edges value must be refused")


def _graph_kwargs_of_world_graph(monkeypatch, *filters) -> dict:
    """The keyword arguments pipeline.world_graph hands build_graph for these filters."""
    seen = {}

    def spy(*args, **kwargs):
        seen.update(kwargs)
        raise RuntimeError("stop")

    monkeypatch.setattr(graph_lib, "build_graph", spy)
    ds = types.SimpleNamespace(
        obs=np.zeros((3, *OBS_SHAPE), np.uint8),
        transitions=lambda: np.array([True, True, False]),
        action=np.zeros(3, np.int32),
    )
    backbone = make_backbone(
        BackboneConfig(channels=(4,), strides=(2,), hidden=(8,), code_dim=4), OBS_SHAPE
    )
    variables = backbone.init(jax.random.key(0))
    try:
        pipeline.world_graph(ds, backbone, variables, None, None, 9, 4, *filters)
    except RuntimeError:
        pass
    return seen


def test_closure_max_distance_resolves_margin_and_reaches_the_graph(monkeypatch):
    cfg = pipeline.O4AConfig(
        local=train.LocalConfig(margin_pos=0.7, margin_neg=2.0), closure_max_distance="margin"
    )
    assert cfg.closure_radius == 0.7
    assert dataclasses.replace(cfg, closure_max_distance=None).closure_radius is None
    seen = _graph_kwargs_of_world_graph(monkeypatch, cfg.closure_radius)
    assert seen["closure_max_distance"] == 0.7
    for bad in (0.0, -1.0, "wide"):
        try:
            dataclasses.replace(cfg, closure_max_distance=bad)
        except ValueError as e:
            assert "closure_max_distance" in str(e)
        else:
            raise AssertionError(f"closure_max_distance={bad!r} must be refused")


def test_dynamics_on_navigated_adds_the_navigated_worlds_to_fs_data():
    cfg = pipeline.O4AConfig()
    assert pipeline.dynamics_training_worlds(cfg, ["a", "b"], ["t", "a"]) == ["a", "b"]
    on = dataclasses.replace(cfg, dynamics_on_navigated=True)
    assert pipeline.dynamics_training_worlds(on, ["a", "b"], ["t", "a"]) == ["a", "b", "t"]


def test_closures_per_action_reaches_the_graph(monkeypatch):
    cfg = pipeline.O4AConfig(closures_per_action=1)
    seen = _graph_kwargs_of_world_graph(monkeypatch, None, cfg.closures_per_action)
    assert seen["closures_per_action"] == 1
    for bad in (0, 1.5):
        try:
            dataclasses.replace(cfg, closures_per_action=bad)
        except ValueError as e:
            assert "closures_per_action" in str(e)
        else:
            raise AssertionError(f"closures_per_action={bad!r} must be refused")


def test_local_restarts_continue_the_start_with_the_lowest_val_loss():
    backbone, head, local_cfg, _, data = _local_setup()
    opt = optax.sgd(0.01)
    step = train.make_local_step(backbone, head, local_cfg, 9, opt)
    cfg = pipeline.O4AConfig(
        local=local_cfg,
        local_fit=train.FitConfig(8, 2, 2, 0),
        local_restarts=3,
        local_restart_steps=2,
    )

    def eval_fn(state):  # any function of the parameters: restarts differ by their init
        leaves = jax.tree.leaves(state.params["head"])
        return {"val_loss": float(sum(jnp.sum(jnp.abs(x)) for x in leaves))}

    reported = []
    best = pipeline.best_local_start(
        cfg,
        backbone,
        head,
        opt,
        step,
        data,
        jax.random.key(0),
        eval_fn,
        lambda s, m: reported.append(m["local/restart_val_loss"]),
    )
    assert len(reported) == 3 and len(set(reported)) == 3  # three different starts
    assert int(best.step) == 2
    assert eval_fn(best)["val_loss"] == min(reported)
    try:
        dataclasses.replace(cfg, local_restart_steps=3)
    except ValueError as e:
        assert "local_restart_steps" in str(e)
    else:
        raise AssertionError("restart steps that are not a multiple of the chunk must be refused")


def test_a_stage_with_only_its_inputs_record_has_no_checkpoints(tmp_path):
    # the local stage writes inputs.json before its first step: a fresh run with restarts
    # must not read that record as a run to resume (and skip the restarts)
    stage = tmp_path / "local"
    assert not pipeline.has_stage_checkpoints(stage)
    pipeline.check_stage_inputs(stage, "abc")
    assert (stage / "inputs.json").is_file() and not pipeline.has_stage_checkpoints(stage)
    (stage / "100").mkdir()
    assert pipeline.has_stage_checkpoints(stage)


def test_dynamics_fingerprint_names_the_retrieval_term_only_when_it_is_on():
    off = pipeline.O4AConfig()
    assert pipeline.dynamics_inputs(off, "g") == "g"  # earlier checkpoints still resume
    on = dataclasses.replace(off, dynamics_retrieval=train.RetrievalConfig(weight=1.0))
    hotter = dataclasses.replace(
        off, dynamics_retrieval=train.RetrievalConfig(weight=1.0, temperature=2.0)
    )
    prints = {pipeline.dynamics_inputs(c, "g") for c in (off, on, hotter)}
    assert len(prints) == 3


def test_negatives_in_batch_add_the_next_anchors_positives_to_the_siamese_set():
    backbone, head, cfg, state, data = _local_setup(negatives_in_batch=3)
    key = jax.random.key(1)
    metrics = jax.jit(
        lambda p, s, d: train.local_loss(backbone, head, cfg, 9, p, s, d, key, True)[1][1]
    )
    on = metrics(state.params, state.batch_stats, data)
    plain = _local_metrics()
    # the same batch and images: f-dagger's pairs and the drawn negatives are as before
    for k in ("locomotion_ce", "action_acc", "not_connected_acc", "d_pos", "d_neg"):
        assert float(on[k]) == float(plain[k]), k
    # the siamese term by hand: anchor i's set N is its drawn negatives, then the positives of
    # anchors i+1, i+2, i+3 (mod B)
    anchor, pos, neg = train.sample_local_batch(data, key, cfg)
    idx = jnp.concatenate([anchor, pos, neg.reshape(-1)])
    codes, _ = backbone.apply(
        {"params": state.params["backbone"], "batch_stats": state.batch_stats},
        data.obs[idx],
        train=True,
    )
    b, m = neg.shape
    x_t, x_pos, x_neg = codes[:b], codes[b : 2 * b], codes[2 * b :].reshape(b, m, -1)
    want = []
    for i in range(b):
        others = jnp.stack([x_pos[(i + r) % b] for r in (1, 2, 3)])
        n_set = jnp.concatenate([x_neg[i], others])
        want.append(losses.siamese_loss(x_t[i], x_pos[i], n_set, 1.0, 2.0))
    np.testing.assert_allclose(float(on["siamese"]), float(np.mean(want)), rtol=1e-5)
    assert float(on["siamese"]) != float(plain["siamese"])
    for bad in (-1, 8):
        try:
            train.LocalConfig(batch_size=8, negatives_in_batch=bad)
        except ValueError as e:
            assert "negatives_in_batch" in str(e)
        else:
            raise AssertionError(f"negatives_in_batch={bad} must be refused")
    # runs recorded before the option resume: h's input record leaves it out at 0
    assert "negatives_in_batch" not in pipeline._local_record(train.LocalConfig())
    assert pipeline._local_record(cfg)["negatives_in_batch"] == 3
