"""Exploration data: deterministic for a key, in the documented format, round-trips to O4A."""

import jax
import numpy as np
import pytest

from o4a_jax import data as o4a_data
from sims.indoor import ACTION_NAMES, STOP, ExploreConfig, explore, write_exploration
from tests.world_cases import indoor

pytestmark = pytest.mark.usefixtures("allow_rank_promotion")  # MJX promotes ranks


def test_exploration_is_deterministic_and_well_formed(tmp_path):
    world, params = indoor()
    config = ExploreConfig(
        num_trajectories=4, steps=24, batch=2, min_goal_distance=1.5, val_fraction=0.25
    )
    names = ("room", "l")
    a = explore(jax.random.key(0), world, params, config, names)
    b = explore(jax.random.key(0), world, params, config, names)
    c = explore(jax.random.key(1), world, params, config, names)
    for field in ("obs", "action", "pose"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.pose, c.pose)
    assert a.obs.shape == (96, 2, 12, 12, 3) and a.action_names == ACTION_NAMES
    assert a.transitions().sum() == 4 * 23
    assert (a.split[a.traj == 3] == 1).all() and (a.split[a.traj < 3] == 0).all()
    np.testing.assert_array_equal(np.unique(a.world), [0, 1])  # both scenes of the stack
    assert a.world_names == names
    assert (a.action == STOP).sum() >= 1, "the follower should reach some goals"
    # consecutive poses move by at most one action
    step = np.linalg.norm(np.diff(a.pose[:, :2], axis=0), axis=1)[a.transitions()[:-1]]
    assert step.max() <= 0.25 + 1e-4
    path = write_exploration(tmp_path / "ds", a, world, params, config, seed=0)
    loaded = o4a_data.load(path)
    np.testing.assert_array_equal(loaded.obs, a.obs)
    out = o4a_data.export_o4a(
        loaded.select(loaded.traj < 2), tmp_path / "o4a", camera_dirs=("images", "images_back")
    )
    back = o4a_data.import_o4a(out / "room", ACTION_NAMES, camera_dirs=("images", "images_back"))
    np.testing.assert_array_equal(back.obs, a.obs[(a.traj < 2) & (a.world == 0)])
