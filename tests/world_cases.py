"""Tiny worlds of the three simulators, built and compiled once per test session.

Each builder returns ``(world, params)`` for a stack of two scenes of different sizes; the
rollout compiles ``reset_to`` then ``step`` over a fixed (B, T) batch of actions once per world,
so the protocol tests and the world's own tests share one MJX compile.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from sims.duckietown import DuckietownConfig, make_duckietown, parse_map
from sims.indoor import IndoorConfig, Obstacle, build_scene, make_indoor, parse_text_grid
from sims.maze import env as maze_env
from sims.maze import layout
from sims.render import RenderConfig

BATCH, STEPS = 4, 8

ROOM = """
############
#..........#
#..........#
#..........#
#..........#
#..........#
############
"""  # 12 x 7 cells of 0.5 m: free x in [0.5, 5.5], y in [0.5, 3.0]; a round table at (3.5, 1.0)

ROOM_L = """
##########
#........#
#...######
#...######
##########
"""

TABLE = Obstacle("cylinder", 3.5, 1.0, 0.3, 0.3, 0.7)

MAZES = (
    "#######\n#.....#\n#.###.#\n#.....#\n#######\n",
    "#######\n#...#.#\n#.#...#\n#...#.#\n#######\n",
)


@functools.cache
def indoor():
    scenes = [
        build_scene(parse_text_grid(ROOM, 0.5, name="room"), [TABLE]),
        build_scene(parse_text_grid(ROOM_L, 0.5, name="l"), seed=1),
    ]
    config = IndoorConfig(
        image=RenderConfig(height=12, width=12, max_dist=30.0), num_range_rays=8, goal_pool=8
    )
    return make_indoor(scenes, config)


# a 2 x 2 tile loop: with small_loop, two maps of different sizes and no objects (the contact
# slots are the indoor tests' business; here the MJX program stays small)
TINY_LOOP = {"tiles": [["curve_left/W", "curve_left/N"], ["curve_left/S", "curve_left/E"]]}


@functools.cache
def duckietown():
    maps = ["small_loop", parse_map(TINY_LOOP, name="tiny_loop")]
    world, params, _ = make_duckietown(maps, DuckietownConfig(height=9, width=12))
    return world, params


@functools.cache
def maze():
    layouts = [layout.parse(text, name=f"maze{i}") for i, text in enumerate(MAZES)]
    world = maze_env.MazeWorld(5, 7, image_size=8)
    params = jax.tree.map(lambda *x: jnp.stack(x), *[world.params(lay) for lay in layouts])
    return world, params


WORLDS = {"maze": maze, "indoor": indoor, "duckietown": duckietown}


def scene_case(name: str, scene: int, key: jax.Array, num: int = BATCH):
    """(params, (starts (num,), goals (num,))) of episodes in scene ``scene``: the maze's
    params are one maze (a sweep over mazes is a vmap over params), the MJX worlds' the whole
    stack (the scene is in the start)."""
    world, params = WORLDS[name]()
    if name == "maze":
        params = jax.tree.map(lambda x: x[scene], params)
        return params, world.sample_episodes(key, num, params, min_distance=1)
    return params, world.sample_episodes(key, num, params, scenes=[scene])


def batched(params, num: int = BATCH):
    """``params`` repeated on a leading (num,) axis (the rollout vmaps over params)."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (num,) + x.shape), params)


@functools.cache
def rollout(world):
    """``jit(run)(keys (B,), starts (B, ...), goals (B, ...), actions (B, T), params (B, ...))
    -> Rollout``: ``reset(key)``, and ``reset_to(start)`` then ``step`` over the actions, one
    episode per row, each with its own params (a sweep over scenes and physics is this one
    vmap); traced once for any scene of the stack. All arguments are cast to fixed dtypes, so
    every caller shares the one compile."""

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(keys, starts, goals, actions, params):
        def one(key, start, goal, acts, p):
            first = world.reset_to(start, p)

            def body(s, a):
                s = world.step(None, s, a, p)
                return s, s

            last, states = jax.lax.scan(body, first, acts)
            return Rollout(
                reset=world.reset(key, p),
                first=first,
                states=states,
                obs=world.observe(last, p),
                goal_obs=world.goal_observation(goal, p),
                geodesic=world.geodesic(first, goal, p),
            )

        return jax.vmap(one)(keys, starts, goals, actions, params)

    def call(starts, goals, actions, params, keys=None):
        keys = jax.random.split(jax.random.key(0), BATCH) if keys is None else keys
        starts, goals = jax.tree.map(_fixed, starts), jax.tree.map(_fixed, goals)
        return run(keys, starts, goals, jnp.asarray(actions, jnp.int32), params)

    return call


def _fixed(x):
    """Strongly typed int32 / float32 copies (weak types would retrace the rollout)."""
    x = jnp.asarray(x)
    return x.astype(jnp.int32 if jnp.issubdtype(x.dtype, jnp.integer) else jnp.float32)


class Rollout(NamedTuple):
    """What the shared rollout returns (leading axis B; T steps)."""

    reset: object  # (B,) world states from reset(key)
    first: object  # (B,) states at the starts
    states: object  # (B, T) states after each action
    obs: jax.Array  # (B, K, H, W, 3) observation after the last action
    goal_obs: jax.Array  # (B, K, H, W, 3)
    geodesic: jax.Array  # (B,) start-goal distance
