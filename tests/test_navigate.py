import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np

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


def decode_cell(world, obs):
    agent = (obs[0] == jnp.asarray(env.AGENT_RGB, jnp.uint8).reshape(1, 1, 3)).all(-1)
    return world.pixel_cell.reshape(-1)[jnp.argmax(agent.reshape(-1))]


@dataclasses.dataclass(frozen=True)
class OracleAgent:
    """Reads its cell off the image and follows the BFS oracle; stops at the goal."""

    stop_after: int | None = None  # stop unconditionally after this many steps

    def init(self, world, goal_obs, key):
        return {"goal": decode_cell(world, goal_obs), "t": jnp.int32(0)}

    def act(self, world, state, obs, free):
        here = decode_cell(world, obs)
        targets, _ = jax.vmap(world._target, in_axes=(None, 0))(here, jnp.arange(9))
        togo = jnp.where(free, world.dist[targets, state["goal"]], env.UNREACHABLE)
        togo = togo.at[env.STOP].set(env.UNREACHABLE)
        action = jnp.where(here == state["goal"], env.STOP, jnp.argmin(togo))
        if self.stop_after is not None:
            action = jnp.where(state["t"] >= self.stop_after, env.STOP, action)
        return action.astype(jnp.int32), {"goal": state["goal"], "t": state["t"] + 1}


def world():
    return env.MazeWorld.from_layout(layout.parse(MAZE, name="loop"), image_size=14)


def test_oracle_agent_is_perfect():
    w = world()
    starts, goals = w.sample_episodes(jax.random.key(0), 32)
    rec = navigate.evaluate(w, OracleAgent(), w, starts, goals, jax.random.key(1), 50)
    m = metrics.summarize(rec)
    assert m["sr"] == 1.0 and m["ssr"] == 1.0 and m["spl"] == 1.0 and m["cft"] == 1.0
    np.testing.assert_array_equal(rec.path_length, rec.shortest)
    np.testing.assert_array_equal(rec.steps, rec.shortest + 1)  # the moves, then STOP


def test_step_cap_and_early_stop():
    w = world()
    starts, goals = w.sample_episodes(jax.random.key(0), 16, min_steps=3)
    rec = navigate.evaluate(w, OracleAgent(stop_after=1), w, starts, goals, jax.random.key(1), 50)
    m = metrics.summarize(rec)
    assert m["sr"] == 0.0 and m["stop_rate"] == 1.0 and (np.asarray(rec.steps) == 2).all()
    rec = navigate.evaluate(w, OracleAgent(), w, starts, goals, jax.random.key(1), 2)
    assert not np.asarray(rec.stopped).any() and (np.asarray(rec.steps) == 2).all()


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
    w = world()
    backbone, dynamics, geodesic, params = tiny_o4a(w)
    agent = O4AAgent(backbone, dynamics, geodesic, NavigationConfig(stop_threshold=0.0), 9, 4)
    obs = w.observe(w.reset_to(8))
    state = agent.init(params, w.goal_observation(jnp.int32(10)), jax.random.key(0))
    free = jnp.zeros(9, bool).at[5].set(True)
    action, state = agent.act(params, state, obs, free)
    assert int(action) == 5  # the only free move wins despite the potential
    assert int(state.buffer.valid.sum()) == 1
    # At the goal (same image, d_h = 0 < threshold) the agent calls STOP.
    agent = dataclasses.replace(agent, config=NavigationConfig(stop_threshold=0.5))
    state = agent.init(params, obs, jax.random.key(0))
    action, _ = agent.act(params, state, obs, free)
    assert int(action) == env.STOP


def test_evaluate_jits_once_per_shape():
    w = world()
    backbone, dynamics, geodesic, params = tiny_o4a(w)
    agent = O4AAgent(backbone, dynamics, geodesic, NavigationConfig(), 9, 4)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(w, params, s, g, k):
        return navigate.evaluate(w, agent, params, s, g, k, 5)

    for i in range(3):
        s, g = w.sample_episodes(jax.random.key(i), 8)
        rec = run(w, params, s, g, jax.random.key(i))
        assert np.isfinite(np.asarray(rec.path_length)).all()
