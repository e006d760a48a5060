"""The physics layer: contacts through MJX's public API, against MJX's own contact list."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sims import physics
from sims.indoor import FORWARD, STOP, Goal, RobotSpec, Start, robot_xml
from tests.world_cases import BATCH, STEPS, batched, indoor, rollout

pytestmark = pytest.mark.usefixtures("allow_rank_promotion")  # MJX promotes ranks


def test_in_contact_agrees_with_mjx_contacts():
    """``in_contact`` (public ``qfrc_constraint``) against the penetration depths MJX keeps in
    the private ``Data._impl.contact`` of the data after each action (its last physics step):
    if that field moves, this test says so."""
    world, params = indoor()
    poses = jnp.asarray(
        [[4.5, 1.75, 0.0], [3.5, 2.1, -np.pi / 2], [1.5, 1.75, 0.0], [5.0, 2.5, 0.4]]
    )
    goal = Goal(
        scene=jnp.zeros(BATCH, jnp.int32), index=jnp.zeros(BATCH, jnp.int32), yaw=jnp.zeros(BATCH)
    )
    actions = jnp.full((BATCH, STEPS), FORWARD).at[2].set(STOP)
    states = rollout(world)(Start(pose=poses, goal=goal), goal, actions, batched(params)).states
    impl = getattr(states.data, "_impl", None)
    contact = getattr(impl, "contact", None)
    if contact is None or not hasattr(contact, "dist"):
        raise AssertionError(
            "MJX moved its contact list (Data._impl.contact.dist): re-check "
            "sims.physics.in_contact against the new location"
        )
    force = np.asarray(jax.vmap(jax.vmap(physics.in_contact))(states.data))  # (B, T)
    depth = np.asarray(contact.dist).min(-1)
    # a pushing contact is a penetrating one (the slot model has no other constraint)
    np.testing.assert_array_equal(force, depth < 0)
    assert force[0].any() and force[1].any() and not force[2].any()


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
