"""One protocol for the maze, indoor and Duckietown worlds (``sims/world.py``)."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sims.world import EvaluationWorld, World
from tests.world_cases import BATCH, STEPS, WORLDS, batched, rollout, scene_case

pytestmark = pytest.mark.usefixtures("allow_rank_promotion")  # MJX promotes ranks

# A world's state must stay a few KB: no scene, no image, no field per environment.
MAX_STATE_BYTES = 8 * 1024


@pytest.mark.parametrize("name", list(WORLDS))
def test_world_contract(name):
    world, _ = WORLDS[name]()
    assert isinstance(world, World) and isinstance(world, EvaluationWorld)
    assert world.action_names[world.stop_action] == "STOP"
    hash(world)  # static: usable as a jit static argument
    num_actions = len(world.action_names)
    chex.clear_trace_counter()
    run = rollout(world)  # traced at most once (chex.assert_max_traces) for both scenes
    views = []
    for scene in (0, 1):
        params, (starts, goals) = scene_case(name, scene, jax.random.key(scene))
        actions = jax.random.randint(jax.random.key(7 + scene), (BATCH, STEPS), 0, num_actions)
        out = run(starts, goals, actions, batched(params))
        states, obs, goal_obs, dist = (
            out.states,
            out.obs,
            out.goal_obs,
            out.geodesic,
        )
        assert obs.dtype == jnp.uint8 and obs.shape[:2] == (BATCH, world.num_cameras)
        assert obs.ndim == 5 and obs.shape[-1] == 3
        assert goal_obs.shape == obs.shape and goal_obs.dtype == jnp.uint8
        pose = jax.vmap(jax.vmap(world.pose, (0, None)), (0, None))(states, params)
        chex.assert_shape(pose, (BATCH, STEPS, 3))
        assert np.isfinite(np.asarray(pose)).all()
        free = jax.vmap(jax.vmap(world.free_actions, (0, None)), (0, None))(states, params)
        assert free.shape == (BATCH, STEPS, num_actions) and free.dtype == jnp.bool_
        assert np.asarray(free[..., world.stop_action]).all()
        hits = np.asarray(jax.vmap(jax.vmap(world.collisions))(states))
        assert (hits >= 0).all() and (np.diff(hits, axis=1) >= 0).all()
        assert np.isfinite(np.asarray(dist)).all() and (np.asarray(dist) >= 0).all()
        views.append(np.asarray(obs))
    assert not np.array_equal(views[0], views[1]), "two scenes should look different"


@pytest.mark.parametrize("name", list(WORLDS))
def test_reset_is_deterministic_per_key_and_small(name):
    world, _ = WORLDS[name]()
    params, (starts, goals) = scene_case(name, 0, jax.random.key(0))
    actions = jnp.zeros((BATCH, STEPS), jnp.int32)
    run = rollout(world)  # the compile of the contract test
    keys = jax.random.split(jax.random.key(3), BATCH)
    a = run(starts, goals, actions, batched(params), keys).reset
    b = run(starts, goals, actions, batched(params), keys).reset
    chex.assert_trees_all_equal(a, b)
    c = run(starts, goals, actions, batched(params), jax.random.split(jax.random.key(4), BATCH))
    pose = jax.vmap(world.pose, (0, None))
    assert not np.array_equal(np.asarray(pose(a, params)), np.asarray(pose(c.reset, params)))
    one = jax.tree.map(lambda x: x[0], a)
    size = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(one))
    assert size <= MAX_STATE_BYTES, f"{name}: {size} bytes of state per environment"
