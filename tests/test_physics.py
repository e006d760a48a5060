"""The physics layer: contacts through MJX's public API, against MJX's own contact list."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sims import physics
from sims.indoor import RobotSpec, robot_xml

pytestmark = pytest.mark.usefixtures("allow_rank_promotion")  # MJX promotes ranks


def test_in_contact_agrees_with_mjx_contacts():
    """``in_contact`` (public ``qfrc_constraint``) against the penetration depths MJX keeps in
    the private ``Data._impl.contact``: if that field moves, this test says so."""
    spec = RobotSpec()
    _, model = physics.load_model(robot_xml(spec, box_slots=1, cylinder_slots=1))
    # a wall whose face is at x = 1.0 in slot 0; the capsule slot stays parked
    wall = physics.with_geoms(
        model,
        np.array([0]),
        jnp.array([[1.1, 0.0, 1.0]]),
        jnp.array([[0.1, 2.0, 1.0]]),
        jnp.array([[1.0, 0.0, 0.0, 0.0]]),
    )
    data = physics.init_data(wall, jnp.array([0.5, 0.0, 0.0]))

    def substep(d, _):
        d, touched = physics.step(wall, d, jnp.array([1.5, 0.0, 0.0]), 1)
        impl = getattr(d, "_impl", None)
        contact = getattr(impl, "contact", None)
        if contact is None or not hasattr(contact, "dist"):
            raise AssertionError(
                "MJX moved its contact list (Data._impl.contact.dist): re-check "
                "sims.physics.in_contact against the new location"
            )
        return d, (touched, jnp.min(contact.dist), d.qpos[0])

    _, (touched, depth, x) = jax.jit(lambda d: jax.lax.scan(substep, d, None, length=12))(data)
    touched, depth, x = np.asarray(touched), np.asarray(depth), np.asarray(x)
    assert not touched[0] and touched[-1], (touched, x)
    # a pushing contact is a penetrating one (the slot model has no other constraint)
    np.testing.assert_array_equal(touched, depth < 0)
    assert 1.0 - spec.radius - 0.05 < x[-1] < 1.0 - spec.radius + 0.05


def test_with_geoms_sets_slots_and_bounds():
    _, model = physics.load_model(robot_xml(RobotSpec(), box_slots=2, cylinder_slots=0))
    moved = physics.with_geoms(
        model,
        np.array([1]),
        jnp.array([[3.0, 4.0, 0.5]]),
        jnp.array([[0.3, 0.4, 0.0]]),
        jnp.array([[1.0, 0.0, 0.0, 0.0]]),
    )
    np.testing.assert_allclose(np.asarray(moved.geom_pos[1]), [3.0, 4.0, 0.5])
    np.testing.assert_allclose(float(moved.geom_rbound[1]), 0.5, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(moved.geom_pos[0]), np.asarray(model.geom_pos[0]))
