import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax import metrics
from o4a_jax import potential as pot


def test_ring_buffer_overwrites_oldest():
    b = pot.empty_buffer(3, 2)
    for i in range(5):
        b = pot.push(b, jnp.full(2, float(i)))
    assert sorted(np.asarray(b.codes)[:, 0].tolist()) == [2.0, 3.0, 4.0]
    assert bool(b.valid.all()) and int(b.head) == 2


def test_potential_terms():
    b = pot.push(pot.push(pot.empty_buffer(4, 2), jnp.array([0.0, 0.0])), jnp.array([3.0, 0.0]))

    def geo(x, g):
        return jnp.sum(jnp.abs(x - g))

    x, goal = jnp.array([0.5, 0.0]), jnp.array([2.0, 2.0])
    # p+ = 1.5 + 2 = 3.5; repulsors: max(0, 1 - 0.5) = 0.5 and max(0, 1 - 2.5) = 0.
    np.testing.assert_allclose(pot.potential(geo, x, goal, b, 1.0), 4.0, rtol=1e-6)
    np.testing.assert_allclose(pot.potential(geo, x, goal, b, 1.0, use_repulsors=False), 3.5)
    np.testing.assert_allclose(
        pot.potential(geo, x, goal, b, 1.0, use_attractor=False), 0.5, rtol=1e-6
    )


def record(success, soft, path, shortest, final=None, collisions=None):
    n = len(success)
    return metrics.EpisodeRecord(
        success=np.array(success, bool),
        soft_success=np.array(soft, bool),
        path_length=np.array(path, np.float32),
        shortest=np.array(shortest, np.float32),
        final_distance=np.array(final if final is not None else [0.0] * n, np.float32),
        collisions=np.array(collisions if collisions is not None else [0] * n, np.int32),
        steps=np.array(path, np.int32),
        stopped=np.array(success, bool),
    )


def test_metrics_by_hand():
    r = record(
        success=[1, 1, 0, 0],
        soft=[1, 1, 1, 0],
        path=[10, 4, 7, 250],
        shortest=[5, 4, 3, 6],
        final=[0, 0, 1, 6],
        collisions=[0, 2, 0, 0],
    )
    m = metrics.summarize(r)
    assert m["sr"] == 0.5 and m["ssr"] == 0.75 and m["cft"] == 0.75
    np.testing.assert_allclose(m["spl"], (5 / 10 + 4 / 4) / 4)
    np.testing.assert_allclose(m["dtg"], 7 / 4)
    # Soft SPL: progress (1, 1, 1 - 1/3, 0) times efficiency (0.5, 1, 3/7, 6/250).
    np.testing.assert_allclose(m["soft_spl"], (0.5 + 1 + (2 / 3) * (3 / 7) + 0) / 4, rtol=1e-6)


def test_start_at_goal_and_never_stopping():
    m = metrics.summarize(record(success=[1], soft=[1], path=[0], shortest=[0]))
    assert m["spl"] == 1.0 and m["sr"] == 1.0
    # Starts at the goal but wanders off and never stops: soft success only, SPL 0.
    m = metrics.summarize(record(success=[0], soft=[1], path=[250], shortest=[0], final=[4]))
    assert m["sr"] == 0.0 and m["ssr"] == 1.0 and m["spl"] == 0.0


def test_impossible_records_are_rejected():
    with pytest.raises(ValueError, match="shorter than the geodesic"):
        metrics.summarize(record(success=[1], soft=[1], path=[3], shortest=[5]))
    with pytest.raises(ValueError, match="non-finite"):
        metrics.summarize(record(success=[0], soft=[0], path=[3], shortest=[np.inf]))
    with pytest.raises(ValueError, match="no episode"):
        metrics.summarize(record(success=[], soft=[], path=[], shortest=[]))
