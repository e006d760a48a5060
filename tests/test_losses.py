import jax
import jax.numpy as jnp
import numpy as np

from o4a_jax import losses


def test_siamese_loss_by_hand():
    x = jnp.array([0.0, 0.0])
    pos = jnp.array([3.0, 4.0])  # d = 5
    negs = jnp.array([[1.0, 0.0], [0.0, 10.0]])  # d = 1 (inside m-), d = 10 (outside)
    loss = losses.siamese_loss(x, pos, negs, margin_pos=1.0, margin_neg=2.0)
    expected = (1.0 - 5.0) ** 2 + ((2.0 - 1.0) ** 2 + 0.0) / 2
    np.testing.assert_allclose(loss, expected, rtol=1e-6)


def test_identical_codes_have_finite_gradients():
    x = jnp.ones(4)
    g = jax.grad(lambda a: losses.siamese_loss(a, x, x[None], 1.0, 2.0))(x)
    assert np.isfinite(np.asarray(g)).all()


def test_classification_and_regression_losses():
    logits = jnp.log(jnp.array([0.25, 0.75]))
    np.testing.assert_allclose(losses.classification_loss(logits, 1), -np.log(0.75), rtol=1e-6)
    np.testing.assert_allclose(losses.dynamics_loss(jnp.ones(4), jnp.zeros(4)), 1.0)
    np.testing.assert_allclose(losses.geodesic_loss(jnp.float32(3.0), jnp.float32(1.0)), 4.0)


def test_retrieval_loss_by_hand():
    pred = jnp.array([0.0, 0.0])
    cands = jnp.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    assert float(losses.retrieval_loss(pred, cands, 0, 1.0)) < 1e-6  # the target is the guess
    np.testing.assert_allclose(losses.retrieval_loss(pred, cands, 1, 1.0), 100.0, rtol=1e-4)
    ring = jnp.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])  # all equally near: log C
    np.testing.assert_allclose(losses.retrieval_loss(pred, ring, 2, 0.5), np.log(3), rtol=1e-6)


def test_masked_mean_averages_only_where_the_mask_holds():
    values = jnp.array([1.0, 3.0, jnp.inf, 5.0])  # a masked-out sample may be inf
    mask = jnp.array([True, True, False, False])
    assert float(losses.masked_mean(values, mask)) == 2.0
    assert float(losses.masked_mean(values, jnp.zeros(4, bool))) == 0.0  # no sample: 0, not NaN
