"""Exploration data as the thesis's code collects it, generated on the device.

Each trajectory starts at a random free pose and follows the shortest path to a chain of random
goals (the geodesic field's steepest descent, with a random action instead of the follower's
one with probability ``noise``), calling STOP at each goal; ``policy="random"`` gives pure
random walks instead. Every step records both camera images before the action, the action and
the pose, in the dataset format of ``o4a_jax.data``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from o4a_jax import data as o4a_data
from sims.indoor.env import ACTION_NAMES, FORWARD, ROTATE_LEFT, ROTATE_RIGHT, STOP, IndoorEnv
from sims.indoor.geodesic import descent_direction, distance_field, lookup

POLICIES = ("goal", "random")


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
    """Settings of the exploration data (static).

    Attributes:
      num_trajectories: trajectories per scene (the thesis: 60).
      steps: samples per trajectory (the thesis: 500).
      policy: "goal" (noisy shortest-path follower) or "random" (random walk).
      goals_per_trajectory: length of the goal chain of a "goal" trajectory.
      min_goal_distance: straight-line distance between consecutive goals, metres (a goal
        farther than the scene allows falls back to any free cell).
      goal_radius: the follower calls STOP within this geodesic distance of its goal, metres.
      noise: probability of a random move instead of the follower's action.
      forward_prob: probability of FORWARD in a random move (else a rotation).
      val_fraction: share of trajectories (the last ones) marked as validation.
      batch: trajectories rendered per device call (bounds device memory).
    """

    num_trajectories: int = 60
    steps: int = 500
    policy: str = "goal"
    goals_per_trajectory: int = 8
    min_goal_distance: float = 3.0
    goal_radius: float = 0.5
    noise: float = 0.1
    forward_prob: float = 0.6
    val_fraction: float = 0.1
    batch: int = 16

    def __post_init__(self):
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {self.policy!r}")
        if self.num_trajectories < 1 or self.steps < 1 or self.batch < 1:
            raise ValueError("num_trajectories, steps and batch must be positive")


def _random_move(key, free_actions, forward_prob):
    k_kind, k_side = jax.random.split(key)
    turn = jnp.where(jax.random.bernoulli(k_side), ROTATE_LEFT, ROTATE_RIGHT)
    forward = jax.random.bernoulli(k_kind, forward_prob) & free_actions[FORWARD]
    return jnp.where(forward, FORWARD, turn).astype(jnp.int32)


def _sample_goals(key, sp, first_xy, count, min_dist):
    """(count, 2) goal cells (row, col) chained at least ``min_dist`` apart (when possible)."""
    hg, wg = sp.free.shape
    rr, cc = jnp.meshgrid(jnp.arange(hg), jnp.arange(wg), indexing="ij")
    centres = sp.origin + (jnp.stack([cc, rr], -1).astype(jnp.float32) + 0.5) * sp.cell

    def pick(prev_xy, k):
        far = jnp.linalg.norm(centres - prev_xy, axis=-1) >= min_dist
        ok = sp.free & far
        ok = jnp.where(jnp.any(ok), ok, sp.free)
        g = jax.random.categorical(k, jnp.where(ok.ravel(), 0.0, -jnp.inf))
        rc = jnp.stack([g // wg, g % wg]).astype(jnp.int32)
        return centres[rc[0], rc[1]], rc

    _, cells = jax.lax.scan(pick, first_xy, jax.random.split(key, count))
    return cells


def make_rollout(env: IndoorEnv, config: ExploreConfig):
    """A pure ``rollout(key, params) -> (obs (S, K, H, W, 3), action (S,), pose (S, 3))``."""
    turn_tol = 0.5

    def rollout(key, params):
        k_reset, k_goals, k_steps = jax.random.split(key, 3)
        state = env.reset(k_reset, params)
        sp = params.scene
        start_xy = state.pipeline_state.data.qpos[:2]
        goal_cells = _sample_goals(
            k_goals, sp, start_xy, config.goals_per_trajectory, config.min_goal_distance
        )
        if config.policy == "goal":
            fields = jax.vmap(lambda rc: distance_field(sp.free, rc, sp.cell))(goal_cells)
        else:
            fields = jnp.zeros((1, 1, 1), jnp.float32)

        def policy(ps, goal_index, key):
            k_noise, k_move = jax.random.split(key)
            random_move = _random_move(k_move, ps.free_actions, config.forward_prob)
            if config.policy == "random":
                return random_move, goal_index
            qpos = ps.data.qpos
            gi = jnp.minimum(goal_index, config.goals_per_trajectory - 1)
            field = fields[gi]
            dist = lookup(field, sp.origin, sp.cell, qpos[:2])
            heading = descent_direction(field, sp.origin, sp.cell, qpos[:2])
            err = jnp.mod(heading - qpos[2] + jnp.pi, 2 * jnp.pi) - jnp.pi
            half_turn = ps.params.robot.turn_rad * turn_tol
            follow = jnp.where(
                err > half_turn, ROTATE_LEFT, jnp.where(err < -half_turn, ROTATE_RIGHT, FORWARD)
            )
            arrived = dist <= config.goal_radius
            follow = jnp.where(arrived, STOP, follow)
            noisy = jax.random.bernoulli(k_noise, config.noise) & ~arrived
            exhausted = goal_index >= config.goals_per_trajectory
            action = jnp.where(noisy | exhausted | ~jnp.isfinite(dist), random_move, follow)
            return action.astype(jnp.int32), goal_index + (action == STOP)

        def body(carry, key):
            state, goal_index = carry
            ps = state.pipeline_state
            action, goal_index = policy(ps, goal_index, key)
            record = (state.obs, action, ps.data.qpos)
            # STOP ends an episode in the env; exploration keeps going toward the next goal
            state = env.step(state, action).replace(done=jnp.float32(0.0))
            return (state, goal_index), record

        _, (obs, action, pose) = jax.lax.scan(
            body, (state, jnp.int32(0)), jax.random.split(k_steps, config.steps)
        )
        return obs, action, pose

    return rollout


@functools.lru_cache(maxsize=8)
def _jitted_rollout(env: IndoorEnv, config: ExploreConfig):
    """One compiled batch rollout per (env, config): repeated calls do not recompile."""
    return jax.jit(jax.vmap(make_rollout(env, config), in_axes=(0, None)))


def explore(
    key: jax.Array,
    env: IndoorEnv,
    config: ExploreConfig = ExploreConfig(),
    scene: int = 0,
    params=None,
) -> o4a_data.Dataset:
    """Exploration data of one scene as a Dataset (``world_names`` = (scene name,)).

    The result depends only on ``key`` and the settings, not on ``config.batch``.
    """
    if not env.config.render:
        raise ValueError("explore needs an env that renders (IndoorConfig.render=True)")
    params = env.default_params(scene) if params is None else params
    rollout = _jitted_rollout(env, config)
    keys = jax.random.split(key, config.num_trajectories)
    parts = []
    for start in range(0, config.num_trajectories, config.batch):
        parts.append(jax.device_get(rollout(keys[start : start + config.batch], params)))
    obs, action, pose = (np.concatenate([p[i] for p in parts]) for i in range(3))
    t, s = action.shape
    n_val = int(round(config.val_fraction * t))
    split = np.zeros((t, s), np.uint8)
    split[t - n_val :] = 1
    return o4a_data.Dataset(
        obs=obs.reshape((t * s,) + obs.shape[2:]),
        action=action.reshape(-1).astype(np.int32),
        traj=np.repeat(np.arange(t, dtype=np.int32), s),
        step=np.tile(np.arange(s, dtype=np.int32), t),
        world=np.zeros(t * s, np.int32),
        pose=pose.reshape(-1, 3).astype(np.float32),
        split=split.reshape(-1),
        action_names=ACTION_NAMES,
        world_names=(env.scenes[scene].name,),
    )


def write_exploration(
    path: str | os.PathLike, ds: o4a_data.Dataset, env: IndoorEnv, config: ExploreConfig, seed: int
):
    """Saves ``ds`` with the generator's settings in the manifest."""
    c = env.config
    meta = {
        "generator": "sims.indoor.explore",
        "seed": seed,
        "explore": dataclasses.asdict(config),
        "image": [c.image.height, c.image.width],
        "hfov_deg": c.image.hfov_deg,
        "cameras": list(c.cameras),
        "forward_m": float(env.default_params().robot.forward_m),
        "turn_deg": math.degrees(float(env.default_params().robot.turn_rad)),
        "scene": env.scenes[0].name,
    }
    return o4a_data.save(path, ds, **meta)
