import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax import metrics, navigate
from o4a_jax.navigate import NavigationConfig, O4AAgent, O4AParams
from o4a_jax.nets import (
    BackboneConfig,
    HeadsConfig,
    make_backbone,
    make_forward_dynamics,
    make_geodesic_regressor,
)
from sims.maze import env, layout

MAZE = "#######\n#.....#\n#.###.#\n#.....#\n#######\n"


def decode_cell(p, obs):
    agent = (obs[0] == jnp.asarray(env.AGENT_RGB, jnp.uint8).reshape(1, 1, 3)).all(-1)
    return p.pixel_cell.reshape(-1)[jnp.argmax(agent.reshape(-1))]


@dataclasses.dataclass(frozen=True)
class OracleAgent:
    """Reads its cell off the image and follows the BFS oracle; stops at the goal.

    Its "parameters" are the maze's params (it cheats, by design: the evaluator's oracle test).
    """

    world: env.MazeWorld
    stop_after: int | None = None  # stop unconditionally after this many steps

    def init(self, p, goal_obs, key):
        return {"goal": decode_cell(p, goal_obs), "t": jnp.int32(0)}

    def act(self, p, state, obs, free):
        here = decode_cell(p, obs)
        targets, _ = jax.vmap(self.world.target, in_axes=(None, 0, None))(here, jnp.arange(9), p)
        togo = jnp.where(free, p.dist[targets, state["goal"]], env.UNREACHABLE)
        togo = togo.at[env.STOP].set(env.UNREACHABLE)
        action = jnp.where(here == state["goal"], env.STOP, jnp.argmin(togo))
        if self.stop_after is not None:
            action = jnp.where(state["t"] >= self.stop_after, env.STOP, action)
        return action.astype(jnp.int32), {"goal": state["goal"], "t": state["t"] + 1}


def maze():
    return env.make_maze(layout.parse(MAZE, name="loop"), image_size=14)


def test_oracle_agent_is_perfect():
    w, p = maze()
    starts, goals = w.sample_episodes(jax.random.key(0), 32, p)
    rec = navigate.evaluate(w, p, OracleAgent(w), p, starts, goals, jax.random.key(1), 50)
    m = metrics.summarize(rec)
    assert m["sr"] == 1.0 and m["ssr"] == 1.0 and m["spl"] == 1.0 and m["cft"] == 1.0
    np.testing.assert_array_equal(rec.path_length, rec.shortest)
    np.testing.assert_array_equal(rec.steps, rec.shortest + 1)  # the moves, then STOP


def test_step_cap_and_early_stop():
    w, p = maze()
    starts, goals = w.sample_episodes(jax.random.key(0), 16, p, min_distance=3)
    agent = OracleAgent(w, stop_after=1)
    rec = navigate.evaluate(w, p, agent, p, starts, goals, jax.random.key(1), 50)
    m = metrics.summarize(rec)
    assert m["sr"] == 0.0 and m["stop_rate"] == 1.0 and (np.asarray(rec.steps) == 2).all()
    rec = navigate.evaluate(w, p, OracleAgent(w), p, starts, goals, jax.random.key(1), 2)
    assert not np.asarray(rec.stopped).any() and (np.asarray(rec.steps) == 2).all()


@dataclasses.dataclass(frozen=True)
class NeverStops:
    """Follows the oracle but never calls STOP itself (moves on at the goal)."""

    world: env.MazeWorld

    def init(self, p, goal_obs, key):
        return OracleAgent(self.world).init(p, goal_obs, key)

    def act(self, p, state, obs, free):
        action, state = OracleAgent(self.world).act(p, state, obs, free)
        first_free = jnp.argmax(free.at[env.STOP].set(False))
        return jnp.where(action == env.STOP, first_free, action).astype(jnp.int32), state


def test_oracle_stop_ends_episodes_at_the_goal():
    w, p = maze()
    starts, goals = w.sample_episodes(jax.random.key(0), 16, p, min_distance=2)
    plain = navigate.evaluate(w, p, NeverStops(w), p, starts, goals, jax.random.key(1), 30)
    assert metrics.summarize(plain)["sr"] == 0.0  # it walks through the goal without stopping
    assert metrics.summarize(plain)["ssr"] == 1.0
    rec = navigate.evaluate(
        w, p, NeverStops(w), p, starts, goals, jax.random.key(1), 30, oracle_stop=True
    )
    m = metrics.summarize(rec)
    assert m["sr"] == 1.0 and m["spl"] == 1.0


def tiny_o4a(w):
    n = 4
    backbone = make_backbone(
        BackboneConfig(channels=(4,), strides=(2,), hidden=(8,), code_dim=n), (1, 14, 14, 3)
    )
    heads = HeadsConfig((8,), (8,), (8, 8))
    dynamics = make_forward_dynamics(heads, n, 9)
    geodesic = make_geodesic_regressor(heads, n)
    k1, k2, k3 = jax.random.split(jax.random.key(0), 3)
    params = O4AParams(backbone.init(k1), dynamics.init(k2)["params"], geodesic.init(k3)["params"])
    return backbone, dynamics, geodesic, params


def test_o4a_agent_respects_free_actions_and_stop_threshold():
    w, p = maze()
    backbone, dynamics, geodesic, params = tiny_o4a(w)
    agent = O4AAgent(backbone, dynamics, geodesic, NavigationConfig(stop_threshold=0.0), 9, 4)
    obs = w.observe(w.reset_to(8), p)
    state = agent.init(params, w.goal_observation(jnp.int32(10), p), jax.random.key(0))
    free = jnp.zeros(9, bool).at[5].set(True)
    action, state = agent.act(params, state, obs, free)
    assert int(action) == 5  # the only free move wins despite the potential
    assert int(state.buffer.valid.sum()) == 1
    # At the goal (same image, d_h = 0 < threshold) the agent calls STOP.
    agent = dataclasses.replace(agent, config=NavigationConfig(stop_threshold=0.5))
    state = agent.init(params, obs, jax.random.key(0))
    action, _ = agent.act(params, state, obs, free)
    assert int(action) == env.STOP


def at_cell_8(w, p):
    """The tiny O4A agent (default settings) at cell 8 with goal cell 10, every action free:
    (agent, params, obs, goal image, free actions)."""
    backbone, dynamics, geodesic, params = tiny_o4a(w)
    obs = w.observe(w.reset_to(8), p)
    goal = w.goal_observation(jnp.int32(10), p)
    agent = O4AAgent(backbone, dynamics, geodesic, NavigationConfig(), 9, 4)
    return agent, params, obs, goal, jnp.ones(9, bool)


def test_geodesic_stop_test_reads_p_plus_not_d_h():
    w, p = maze()
    agent, params, obs, goal, free = at_cell_8(w, p)
    state = agent.init(params, goal, jax.random.key(0))
    x = agent.encode(params, obs)
    d_h = float(agent.goal_distance(params, state, x))
    geo = dataclasses.replace(agent, config=NavigationConfig(stop_on="geodesic"))
    d_p = float(geo.goal_distance(params, state, x))
    want = float(agent.geodesic.apply({"params": params.geodesic}, x, state.x_goal))
    assert d_p == want and d_p != d_h  # p+'s estimate, not the codes' distance
    # a threshold between the two distances: one test stops, the other moves on
    mid = (d_h + d_p) / 2
    for test, stops in [("local", d_h < mid), ("geodesic", d_p < mid)]:
        cfg = NavigationConfig(stop_threshold=mid, stop_on=test)
        a = dataclasses.replace(agent, config=cfg)
        action, _ = a.act(params, a.init(params, goal, jax.random.key(0)), obs, free)
        assert (int(action) == env.STOP) == stops
    with pytest.raises(ValueError, match="stop_on"):
        NavigationConfig(stop_on="pose")


def test_settings_in_params_override_the_config_in_one_compile():
    w, p = maze()
    agent, params, obs, goal, free = at_cell_8(w, p)
    # a visited buffer, so that m_r moves the potentials
    state = agent.init(params, goal, jax.random.key(0))
    for o in (w.observe(w.reset_to(i), p) for i in (7, 8, 9)):
        state = agent.visit(state, agent.encode(params, o))
    x = agent.encode(params, obs)
    d = float(agent.goal_distance(params, state, x))

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(params):
        return agent.candidate_potentials(params, state, x), agent.act(params, state, obs, free)

    for radius, threshold in [(1.0, d - 0.1), (3.0, d + 0.1)]:
        cfg = NavigationConfig(repulsor_radius=radius, stop_threshold=threshold)
        static = dataclasses.replace(agent, config=cfg)
        want_p = static.candidate_potentials(params, state, x)
        want_a, _ = static.act(params, state, obs, free)
        got_p, (got_a, _) = run(params.replace(settings=navigate.NavigationSettings.of(cfg)))
        np.testing.assert_allclose(got_p, want_p, rtol=1e-6)
        assert int(got_a) == int(want_a)
        assert (int(got_a) == env.STOP) == (threshold > d)  # the traced threshold decides
    p_1 = run(params.replace(settings=navigate.NavigationSettings.of(NavigationConfig())))[0]
    three = navigate.NavigationSettings(jnp.float32(3.0), jnp.float32(0.5))
    p_3 = run(params.replace(settings=three))[0]
    assert not np.allclose(p_1, p_3)  # the traced radius reaches the repulsors


def test_evaluate_jits_once_per_shape():
    w, p = maze()
    backbone, dynamics, geodesic, params = tiny_o4a(w)
    agent = O4AAgent(backbone, dynamics, geodesic, NavigationConfig(), 9, 4)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(p, params, s, g, k):
        return navigate.evaluate(w, p, agent, params, s, g, k, 5)

    for i in range(3):
        s, g = w.sample_episodes(jax.random.key(i), 8, p)
        rec = run(p, params, s, g, jax.random.key(i))
        assert np.isfinite(np.asarray(rec.path_length)).all()


def test_reach_stop_test_reads_the_reach_head():
    from o4a_jax.nets import make_reach_head

    w, p = maze()
    backbone, dynamics, geodesic, params = tiny_o4a(w)
    reach = make_reach_head(HeadsConfig((8,), (8,), (8, 8)), 4)
    params = params.replace(reach=reach.init(jax.random.key(5))["params"])
    obs = w.observe(w.reset_to(8), p)
    goal = w.goal_observation(jnp.int32(10), p)
    free = jnp.ones(9, bool)
    with pytest.raises(ValueError, match="reach head"):
        O4AAgent(backbone, dynamics, geodesic, NavigationConfig(stop_on="reach"), 9, 4)
    agent = O4AAgent(
        backbone, dynamics, geodesic, NavigationConfig(stop_on="reach"), 9, 4, 0, reach
    )
    state = agent.init(params, goal, jax.random.key(0))
    x = agent.encode(params, obs)
    d_r = float(agent.goal_distance(params, state, x))
    logit = reach.apply({"params": params.reach}, x, state.x_goal)[0]
    assert d_r == pytest.approx(1.0 - float(jax.nn.sigmoid(logit)))
    for mid, stops in [(d_r + 1e-3, True), (d_r - 1e-3, False)]:
        a = dataclasses.replace(agent, config=NavigationConfig(stop_threshold=mid, stop_on="reach"))
        action, _ = a.act(params, a.init(params, goal, jax.random.key(0)), obs, free)
        assert (int(action) == env.STOP) == stops


def test_scan_turns_in_place_near_the_goal_then_cools_down():
    w, p = maze()
    backbone, dynamics, geodesic, params = tiny_o4a(w)
    obs = w.observe(w.reset_to(8), p)
    free = jnp.ones(9, bool)
    base = O4AAgent(backbone, dynamics, geodesic, NavigationConfig(), 9, 4)
    state = base.init(params, obs, jax.random.key(0))  # the goal is the current view: d_h 0
    with pytest.raises(ValueError, match="scan_action"):
        dataclasses.replace(base, config=NavigationConfig(scan_threshold=1.0))
    with pytest.raises(ValueError, match="scan_steps >= 1"):
        NavigationConfig(scan_threshold=1.0, scan_steps=0)
    turn = 3
    # below the scan threshold but not the STOP threshold: three turns, then the descent
    cfg = NavigationConfig(stop_threshold=0.0, scan_threshold=1.0, scan_steps=3, scan_cooldown=2)
    agent = dataclasses.replace(base, config=cfg, scan_action=turn)
    plain = dataclasses.replace(base, config=dataclasses.replace(cfg, scan_threshold=0.0))
    descent = int(plain.act(params, state, obs, free)[0])
    assert descent != turn  # the potential's own move differs from the turn here
    actions = []
    for _ in range(7):
        a, state = agent.act(params, state, obs, free)
        actions.append(int(a))
    # 3 turns, 2 cooldown steps of descent, then a new scan
    assert actions == [turn] * 3 + [descent] * 2 + [turn] * 2
    # STOP wins over a scan
    stop = dataclasses.replace(agent, config=dataclasses.replace(cfg, stop_threshold=0.5))
    a, s = stop.act(params, stop.init(params, obs, jax.random.key(0)), obs, free)
    assert int(a) == env.STOP and int(s.scan_left) == 0


def test_stop_patience_waits_for_a_run_of_stop_tests():
    w, p = maze()
    backbone, dynamics, geodesic, params = tiny_o4a(w)
    obs, far = (w.observe(w.reset_to(c), p) for c in (8, 12))
    free = jnp.ones(9, bool)
    probe = O4AAgent(backbone, dynamics, geodesic, NavigationConfig(), 9, 4)
    d_far = float(
        probe.goal_distance(params, probe.init(params, obs, None), probe.encode(params, far))
    )
    assert d_far > 0
    # the goal is the view ``obs`` (d_h 0): the test holds there and not at ``far``
    cfg = NavigationConfig(stop_threshold=d_far / 2, stop_patience=3)
    agent = dataclasses.replace(probe, config=cfg)
    state = agent.init(params, obs, None)
    views = [obs, obs, far, obs, obs, obs]
    stops = []
    for view in views:
        a, state = agent.act(params, state, view, free)
        stops.append(int(a) == env.STOP)
    assert stops == [False, False, False, False, False, True]  # the far view restarts the run
    with pytest.raises(ValueError, match="stop_patience"):
        NavigationConfig(stop_patience=0)


def test_goal_reversed_stops_where_the_goal_is_seen_facing_the_other_way():
    w, p = maze()
    n = 4
    backbone = make_backbone(
        BackboneConfig(channels=(4,), strides=(2,), hidden=(8,), code_dim=n), (2, 14, 14, 3)
    )
    _, dynamics, geodesic, params = tiny_o4a(w)
    params = params.replace(backbone=backbone.init(jax.random.key(1)))
    # two "cameras" showing different views; the goal is the same pair in reverse order
    front, back = (w.observe(w.reset_to(c), p)[0] for c in (8, 12))
    obs, goal = jnp.stack([front, back]), jnp.stack([back, front])
    free = jnp.ones(9, bool)
    plain = O4AAgent(backbone, dynamics, geodesic, NavigationConfig(), 9, n)
    state = plain.init(params, goal, None)
    d = float(plain.goal_distance(params, state, plain.encode(params, obs)))
    assert d > 1e-3  # the codes of the two camera orders differ
    for reversed_, stops in [(False, False), (True, True)]:
        cfg = NavigationConfig(stop_threshold=d / 10, goal_reversed=reversed_)
        agent = dataclasses.replace(plain, config=cfg)
        state = agent.init(params, goal, None)
        assert (state.x_goal_reversed is not None) == reversed_
        action, _ = agent.act(params, state, obs, free)
        assert (int(action) == env.STOP) == stops


def test_trace_keeps_every_step_of_the_episodes_evaluate_runs():
    from o4a_jax.baselines.random_agent import RandomAgent

    w, p = maze()
    starts, goals = w.sample_episodes(jax.random.key(0), 6, p, min_distance=2)
    key, cap = jax.random.key(3), 12
    # a stochastic agent whose episodes end at different steps (or not at all)
    agent = RandomAgent(stop_action=env.STOP)
    rec = navigate.evaluate(w, p, agent, None, starts, goals, key, cap, oracle_stop=True)
    tr = navigate.trace(w, p, agent, None, starts, goals, key, cap, oracle_stop=True, keep_obs=True)
    for field in ("success", "soft_success", "steps", "stopped", "collisions", "shortest"):
        np.testing.assert_array_equal(getattr(tr.record, field), getattr(rec, field))
    np.testing.assert_allclose(tr.record.path_length, rec.path_length, rtol=1e-6)
    steps = np.asarray(rec.steps)
    assert len(set(steps.tolist())) > 1  # the episodes end apart: the freeze is exercised
    assert tr.pose.shape[:2] == (cap + 1, 6) and tr.action.shape == (cap, 6)
    assert tr.obs.shape[:2] == (cap, 6) and tr.goal_obs.shape == tr.obs.shape[1:]
    np.testing.assert_array_equal(np.asarray(tr.active).sum(0), steps)
    start_pose = jax.vmap(w.pose, in_axes=(0, None))(
        jax.vmap(w.reset_to, in_axes=(0, None))(starts, p), p
    )
    np.testing.assert_array_equal(tr.pose[0], start_pose)
    pose = np.asarray(tr.pose)
    for i, n in enumerate(steps):  # an ended episode keeps its last pose
        assert (pose[n:, i] == pose[n, i]).all()
    # its first observation is the start's image, and the goal images are the world's
    np.testing.assert_array_equal(
        tr.obs[0],
        jax.vmap(w.observe, in_axes=(0, None))(
            jax.vmap(w.reset_to, in_axes=(0, None))(starts, p), p
        ),
    )
    assert navigate.trace(w, p, agent, None, starts, goals, key, cap).obs is None


def test_replay_stop_gives_the_records_of_the_stop_tests_evaluate_runs():
    w, p = maze()
    backbone, dynamics, geodesic, params = tiny_o4a(w)
    starts, goals = w.sample_episodes(jax.random.key(0), 16, p, min_distance=2)
    key, cap = jax.random.key(3), 30

    def agent(**cfg):
        return O4AAgent(backbone, dynamics, geodesic, NavigationConfig(**cfg), 9, 4)

    never = agent(stop_threshold=0.0)  # d_h > 0: the test never holds
    tr = navigate.trace(w, p, never, params, starts, goals, key, cap, keep_obs=True)
    x = jax.vmap(jax.vmap(never.encode, in_axes=(None, 0)), in_axes=(None, 0))(params, tr.obs)
    x_goal = jax.vmap(never.encode, in_axes=(None, 0))(params, tr.goal_obs)
    d = np.asarray(jnp.linalg.norm(x - x_goal[None], axis=-1))  # (T, E) d_h to the goal

    def same(a, b):
        for field in ("success", "soft_success", "steps", "stopped", "collisions", "shortest"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        np.testing.assert_allclose(a.path_length, b.path_length, rtol=1e-6)
        np.testing.assert_allclose(a.final_distance, b.final_distance, rtol=1e-6)

    for patience, share in ((1, 0.2), (3, 0.6)):
        threshold = float(np.quantile(d, share))
        online = navigate.evaluate(
            w, p, agent(stop_threshold=threshold, stop_patience=patience), params,
            starts, goals, key, cap,
        )  # fmt: skip
        replayed = navigate.replay_stop(tr, navigate.held_for(jnp.asarray(d < threshold), patience))
        same(replayed, online)
        steps = np.asarray(online.steps)[np.asarray(online.stopped)]
        assert len(set(steps.tolist())) > 1  # the episodes stop at different steps
    # the simulator's STOP: the first step inside the goal region, as oracle_stop
    online = navigate.evaluate(w, p, never, params, starts, goals, key, cap, oracle_stop=True)
    assert 0 < metrics.summarize(online)["sr"] < 1
    same(navigate.replay_stop(tr, tr.at_goal), online)
    # many stop tests at once: a leading axis of ``fires`` under vmap
    many = jnp.stack([tr.at_goal, jnp.asarray(d < np.quantile(d, 0.2))])
    both = jax.jit(jax.vmap(navigate.replay_stop, in_axes=(None, 0)))(tr, many)
    for i in range(2):
        one = navigate.replay_stop(tr, many[i])
        same(jax.tree.map(lambda v, i=i: v[i], both), one)
    stopped = navigate.trace(w, p, never, params, starts, goals, key, cap, oracle_stop=True)
    with pytest.raises(ValueError, match="never called STOP"):
        navigate.replay_stop(stopped, tr.at_goal)
