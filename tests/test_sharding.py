"""1 device and 8 (fake CPU) devices must agree: a training step and an evaluation sweep."""

import jax
import numpy as np
import optax
import pytest

from o4a_jax import navigate, sharding, train
from o4a_jax.checkpoint import Checkpointer
from o4a_jax.navigate import NavigationConfig, O4AAgent, O4AParams
from o4a_jax.nets import (
    BackboneConfig,
    HeadsConfig,
    make_backbone,
    make_forward_dynamics,
    make_geodesic_regressor,
    make_locomotion_head,
)
from sims.maze import env, explore, layout

# float32 reductions split over devices reorder sums; params are O(0.1-1) after 3 steps.
TOL = dict(rtol=1e-3, atol=1e-4)

needs_8 = pytest.mark.skipif(jax.device_count() < 8, reason="needs 8 (fake) devices")


def small_setup():
    world = env.MazeWorld.from_layout(layout.load("hmaze"), image_size=32)
    ds = explore.explore(world, jax.random.key(0), explore.ExploreConfig(2, 40))
    backbone = make_backbone(
        BackboneConfig(channels=(4, 8), strides=(2, 2), hidden=(16,), code_dim=8), (1, 32, 32, 3)
    )
    head = make_locomotion_head(HeadsConfig((16,)), 8, 10)
    data = train.make_local_data(ds.obs, ds.action, ds.world, ds.transitions())
    return world, backbone, head, data


@needs_8
def test_local_training_agrees_on_1_and_8_devices():
    _, backbone, head, data = small_setup()
    cfg = train.LocalConfig(batch_size=16, negatives_temporal=1)
    # SGD, not Adam: Adam's first steps divide near-zero gradients (conv biases before batch
    # norm) by their own magnitude, so reduction-order noise would dominate the comparison.
    opt = optax.sgd(0.05)
    results = []
    for n in (1, 8):
        mesh = sharding.make_mesh(n)
        step = train.make_local_step(backbone, head, cfg, 9, opt, mesh)
        state = train.init_local_state(backbone, head, opt, jax.random.key(1))
        res = train.fit(
            "local", state, step, data, jax.random.key(2), train.FitConfig(3, 3, 0, 0), mesh=mesh
        )
        leaf = jax.tree.leaves(res.state.params)[0]
        assert len(leaf.sharding.device_set) == n  # replicated over the whole mesh
        results.append(res)
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a, b, **TOL),
        results[0].state.params,
        results[1].state.params,
    )
    np.testing.assert_allclose(
        results[0].history[-1]["local/loss"], results[1].history[-1]["local/loss"], **TOL
    )


@needs_8
def test_evaluation_sweep_agrees_on_1_and_8_devices():
    world, backbone, _, _ = small_setup()
    heads = HeadsConfig((16,), (16,), (16, 16))
    dynamics = make_forward_dynamics(heads, 8, 9)
    geodesic = make_geodesic_regressor(heads, 8)
    k = jax.random.split(jax.random.key(3), 3)
    params = O4AParams(
        backbone.init(k[0]), dynamics.init(k[1])["params"], geodesic.init(k[2])["params"]
    )
    agent = O4AAgent(backbone, dynamics, geodesic, NavigationConfig(stop_threshold=0.05), 9, 8)
    starts, goals = world.sample_episodes(jax.random.key(4), 32)
    records = []
    for n in (1, 8):
        run = navigate.make_evaluate(agent, 12, sharding.make_mesh(n))
        records.append(run(world, params, starts, goals, jax.random.key(5)))
    assert len(records[1].path_length.sharding.device_set) == 8
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, **TOL), *records)
    with pytest.raises(ValueError, match="multiple of the 8 devices"):
        navigate.make_evaluate(agent, 12, sharding.make_mesh(8))(
            world, params, starts[:5], goals[:5], jax.random.key(5)
        )


@needs_8
def test_sharded_state_checkpoint_roundtrip(tmp_path):
    _, backbone, head, _ = small_setup()
    mesh = sharding.make_mesh(8)
    opt = train.OptimConfig().make(1)
    state = sharding.put_replicated(
        train.init_local_state(backbone, head, opt, jax.random.key(0)), mesh
    )
    ckpt = Checkpointer(tmp_path, save_every=1)
    ckpt.save(1, state)
    back = ckpt.restore(state)
    leaf = jax.tree.leaves(back.params)[0]
    assert len(leaf.sharding.device_set) == 8
    jax.tree.map(np.testing.assert_array_equal, back, state)
    ckpt.close()


@needs_8
def test_mesh_validation():
    with pytest.raises(ValueError, match="asked for 9 devices, 8 are available"):
        sharding.make_mesh(jax.device_count() + 1)
    with pytest.raises(ValueError, match="batch = 10 must be a multiple of the 8 devices"):
        sharding.check_divisible(10, sharding.make_mesh(8), "batch")
