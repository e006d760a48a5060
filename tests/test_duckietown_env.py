"""The MJX Duckietown world (``env.py``) on the scenes, textures and lanes of this package."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sims.duckietown import DuckietownConfig, DuckietownEnv
from sims.duckietown.labels import WHITE, YELLOW


@pytest.fixture(autouse=True)
def _mjx_allows_rank_promotion():
    # MJX's own kinematics (mjx/_src/smooth.py) rely on rank promotion
    with jax.numpy_rank_promotion("allow"):
        yield


def test_mjx_world_draws_the_lanes_it_is_put_on():
    env = DuckietownEnv("small_loop", DuckietownConfig(height=24, width=32))
    world, params = env.world, env.params

    @jax.jit
    def frame(progress):
        state = env.lane_start(progress, 1.0)
        return world.camera(state, params), world.pose(state, params)

    shot, qpos = frame(jnp.float32(1.5))
    label = np.asarray(shot.label)
    assert shot.rgb.shape == (24, 32, 3) and shot.rgb.dtype == jnp.uint8
    cols_yellow = np.nonzero((label == YELLOW).any(0))[0]
    cols_white = np.nonzero((label == WHITE).any(0))[0]
    assert cols_yellow.size and cols_white.size and cols_yellow.mean() < 16 < cols_white.mean()
    rgb = np.asarray(shot.rgb).astype(int)
    assert (rgb[label == WHITE].min(1) > 150).all()
    # the textured floor agrees with the lane the robot was put on
    row, col = env.town.tmap.tile_of(float(qpos[0]), float(qpos[1]))
    assert env.town.tmap.kinds[row][col] in ("straight", "curve_left")
