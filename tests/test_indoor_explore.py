"""Exploration data: deterministic for a key, in the documented format, round-trips to O4A."""

import jax
import numpy as np
import pytest

from o4a_jax import data as o4a_data
from sims.indoor import (
    ACTION_NAMES,
    STOP,
    ExploreConfig,
    IndoorConfig,
    IndoorEnv,
    build_scene,
    explore,
    parse_text_grid,
    write_exploration,
)
from sims.render import RenderConfig

pytestmark = pytest.mark.usefixtures("allow_rank_promotion")  # MJX promotes ranks

GRID = """
############
#....#.....#
#....#.....#
#..........#
#....#.....#
############
"""


@pytest.fixture(scope="module")
def env():
    scene = build_scene(parse_text_grid(GRID, 0.5, name="two_rooms"))
    return IndoorEnv(
        scene, IndoorConfig(image=RenderConfig(height=8, width=8, max_dist=30.0), num_range_rays=4)
    )


def test_exploration_is_deterministic_and_well_formed(env, tmp_path):
    config = ExploreConfig(
        num_trajectories=4, steps=30, batch=2, min_goal_distance=2.0, val_fraction=0.25
    )
    a = explore(jax.random.key(0), env, config)
    b = explore(jax.random.key(0), env, config)
    c = explore(jax.random.key(1), env, config)
    for field in ("obs", "action", "pose"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.pose, c.pose)
    assert a.obs.shape == (120, 2, 8, 8, 3) and a.action_names == ACTION_NAMES
    assert a.transitions().sum() == 4 * 29
    assert (a.split[a.traj == 3] == 1).all() and (a.split[a.traj < 3] == 0).all()
    assert (a.action == STOP).sum() >= 1, "the follower should reach some goals"
    # consecutive poses move by at most one action
    step = np.linalg.norm(np.diff(a.pose[:, :2], axis=0), axis=1)[a.transitions()[:-1]]
    assert step.max() <= 0.25 + 1e-4
    path = write_exploration(tmp_path / "ds", a, env, config, seed=0)
    loaded = o4a_data.load(path)
    np.testing.assert_array_equal(loaded.obs, a.obs)
    out = o4a_data.export_o4a(
        loaded.select(loaded.traj < 2), tmp_path / "o4a", camera_dirs=("images", "images_back")
    )
    back = o4a_data.import_o4a(
        out / "two_rooms", ACTION_NAMES, camera_dirs=("images", "images_back")
    )
    np.testing.assert_array_equal(back.obs, a.obs[a.traj < 2])
    np.testing.assert_array_equal(back.action, a.action[a.traj < 2])
