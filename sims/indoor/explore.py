"""Exploration data as the thesis's code collects it, generated on the device.

Each trajectory starts at a random free pose of its scene and follows the shortest path to a
chain of random pool goals (each at least ``min_goal_distance`` away, straight line; the
follower descends the goal's shared geodesic field and takes a random action instead with
probability ``noise``), calling STOP at each goal and then heading for the next;
``policy="random"`` gives pure random walks instead. Every step records the camera images
before the action, the action and the pose, in the dataset format of ``o4a_jax.data``.
Trajectories are spread over the scenes of the stack (trajectory i in scene i mod S) and any
number of them run at once (``batch``, vmapped on the device).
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
from sims.indoor import episodes
from sims.indoor.env import IndoorParams, IndoorWorld
from sims.indoor.robot import ACTION_NAMES, FORWARD, ROTATE_LEFT, ROTATE_RIGHT, STOP

POLICIES = ("goal", "random")


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
    """Settings of the exploration data (static).

    Attributes:
      num_trajectories: trajectories in all (the thesis: 60 per scene).
      steps: samples per trajectory (the thesis: 500).
      policy: "goal" (noisy shortest-path follower) or "random" (random walk).
      goals_per_trajectory: length of the goal chain of a "goal" trajectory (random moves
        after the last goal).
      min_goal_distance: straight-line distance of a new goal from the robot, metres (when
        the scene has no pool goal that far, any pool goal).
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


def make_rollout(world: IndoorWorld, config: ExploreConfig):
    """A pure ``rollout(key, params, scene) -> (obs (T, K, H, W, 3), action (T,), pose (T, 3))``
    of one trajectory of ``config.steps`` samples in scene ``scene`` (() int32)."""
    turn_tol = 0.5

    def rollout(key, params: IndoorParams, scene):
        k_reset, k_goal, k_steps = jax.random.split(key, 3)
        state = world.reset_in(k_reset, params, scene)
        sc = params.scenes
        origin, cell = sc.origin[scene], sc.cell[scene]

        def new_goal(key, xy):
            return episodes.next_goal(
                key, sc.goals, scene, origin, cell, xy, config.min_goal_distance
            )

        def policy(state, goal, count, key):
            k_noise, k_move, k_next = jax.random.split(key, 3)
            random_move = _random_move(k_move, state.free, config.forward_prob)
            if config.policy == "random":
                return random_move, goal, count
            qpos = state.data.qpos
            dist = episodes.distance(sc.goals.field, goal, origin, cell, qpos[:2])
            heading = episodes.descent(sc.goals.field, goal, origin, cell, qpos[:2])
            err = jnp.mod(heading - qpos[2] + jnp.pi, 2 * jnp.pi) - jnp.pi
            half_turn = params.robot.turn_rad * turn_tol
            follow = jnp.where(
                err > half_turn, ROTATE_LEFT, jnp.where(err < -half_turn, ROTATE_RIGHT, FORWARD)
            )
            arrived = dist <= config.goal_radius
            follow = jnp.where(arrived, STOP, follow)
            noisy = jax.random.bernoulli(k_noise, config.noise) & ~arrived
            exhausted = count >= config.goals_per_trajectory
            action = jnp.where(noisy | exhausted | ~jnp.isfinite(dist), random_move, follow)
            stop = action == STOP
            goal = jax.tree.map(
                lambda a, b: jnp.where(stop, a, b), new_goal(k_next, qpos[:2]), goal
            )
            return action.astype(jnp.int32), goal, count + stop

        def body(carry, key):
            state, goal, count = carry
            action, goal, count = policy(state, goal, count, key)
            record = (world.observe(state, params), action, state.data.qpos)
            # STOP is one more sample; exploration goes on toward the next goal
            state = world.step(None, state, action, params)
            return (state, goal, count), record

        goal = new_goal(k_goal, state.data.qpos[:2])
        carry = (state, goal, jnp.int32(0))
        _, (obs, action, pose) = jax.lax.scan(body, carry, jax.random.split(k_steps, config.steps))
        return obs, action, pose

    return rollout


@functools.lru_cache(maxsize=8)
def _jitted_rollout(world: IndoorWorld, config: ExploreConfig):
    """One compiled batch rollout per (world, config): repeated calls do not recompile."""
    return jax.jit(jax.vmap(make_rollout(world, config), in_axes=(0, None, 0)))


def explore(
    key: jax.Array,
    world: IndoorWorld,
    params: IndoorParams,
    config: ExploreConfig = ExploreConfig(),
    scene_names: tuple[str, ...] | None = None,
) -> o4a_data.Dataset:
    """Exploration data of every scene of the stack as one Dataset.

    Trajectory i runs in scene i mod S (``world`` = that index, ``world_names`` =
    ``scene_names``, default ``scene_<i>``). The result depends only on ``key`` and the
    settings, not on ``config.batch``.
    """
    num_scenes = params.scenes.num_scenes
    names = scene_names or tuple(f"scene_{i}" for i in range(num_scenes))
    if len(names) != num_scenes:
        raise ValueError(f"{len(names)} scene names for {num_scenes} scenes")
    rollout = _jitted_rollout(world, config)
    total = config.num_trajectories
    # the last batch is padded to a full one (one compile), its extra trajectories dropped
    padded = -(-total // config.batch) * config.batch
    keys = jax.random.split(key, total)
    keys = keys[np.arange(padded) % total]
    scene_of = np.arange(padded, dtype=np.int32) % num_scenes
    parts = []
    for start in range(0, padded, config.batch):
        sl = slice(start, start + config.batch)
        parts.append(jax.device_get(rollout(keys[sl], params, jnp.asarray(scene_of[sl]))))
    obs, action, pose = (np.concatenate([p[i] for p in parts])[:total] for i in range(3))
    scene_of = scene_of[:total]
    t, s = action.shape
    n_val = int(round(config.val_fraction * t))
    split = np.zeros((t, s), np.uint8)
    split[t - n_val :] = 1
    return o4a_data.Dataset(
        obs=obs.reshape((t * s,) + obs.shape[2:]),
        action=action.reshape(-1).astype(np.int32),
        traj=np.repeat(np.arange(t, dtype=np.int32), s),
        step=np.tile(np.arange(s, dtype=np.int32), t),
        world=np.repeat(scene_of, s),
        pose=pose.reshape(-1, 3).astype(np.float32),
        split=split.reshape(-1),
        action_names=ACTION_NAMES,
        world_names=tuple(names),
    )


def write_exploration(
    path: str | os.PathLike,
    ds: o4a_data.Dataset,
    world: IndoorWorld,
    params: IndoorParams,
    config: ExploreConfig,
    seed: int,
):
    """Saves ``ds`` with the generator's settings in the manifest."""
    c = world.config
    meta = {
        "generator": "sims.indoor.explore",
        "seed": seed,
        "explore": dataclasses.asdict(config),
        "image": [c.image.height, c.image.width],
        "hfov_deg": c.image.hfov_deg,
        "cameras": list(c.cameras),
        "forward_m": float(params.robot.forward_m),
        "turn_deg": math.degrees(float(params.robot.turn_rad)),
        "scenes": list(ds.world_names),
    }
    return o4a_data.save(path, ds, **meta)
