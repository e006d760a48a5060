"""Tiny worlds of the three simulators, built and compiled once per test session.

Each builder returns ``(world, params)`` for a stack of two scenes of different sizes; the
rollout compiles ``reset_to`` then ``step`` over a fixed (B, T) batch of actions once per world,
so the protocol tests and the world's own tests share one MJX compile.
"""

from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp

from sims.duckietown import DuckietownConfig, make_duckietown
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


@functools.cache
def duckietown():
    world, params, _ = make_duckietown(
        ["small_loop", "loop_obstacles"], DuckietownConfig(height=9, width=12)
    )
    return world, params


@functools.cache
def maze():
    layouts = [layout.parse(text, name=f"maze{i}") for i, text in enumerate(MAZES)]
    world = maze_env.MazeWorld(5, 7, image_size=8)
    params = jax.tree.map(lambda *x: jnp.stack(x), *[world.params(lay) for lay in layouts])
    return world, params


WORLDS = {"maze": maze, "indoor": indoor, "duckietown": duckietown}


def scene_case(name: str, scene: int, key: jax.Array, num: int = BATCH):
    """(params, starts (num,)) of episodes in scene ``scene``: the maze's params are one maze
    (a sweep over mazes is a vmap over params), the MJX worlds' the whole stack (the scene is
    in the start)."""
    world, params = WORLDS[name]()
    if name == "maze":
        params = jax.tree.map(lambda x: x[scene], params)
        return params, world.sample_episodes(key, num, params, min_distance=1)[0]
    return params, world.sample_episodes(key, num, params, scenes=[scene])[0]


def batched(params, num: int = BATCH):
    """``params`` repeated on a leading (num,) axis (the rollout vmaps over params)."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (num,) + x.shape), params)


@functools.cache
def rollout(world):
    """``jit(run)(starts (B, ...), actions (B, T), params (B, ...)) -> (first (B,), states
    (B, T), obs (B, K, H, W, 3))``: ``reset_to`` then ``step``, one episode per row, each with
    its own params (a sweep over scenes and physics is this one vmap); traced once for any
    scene of the stack."""

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(starts, actions, params):
        def one(start, acts, p):
            first = world.reset_to(start, p)

            def body(s, a):
                s = world.step(None, s, a, p)
                return s, s

            last, states = jax.lax.scan(body, first, acts)
            return first, states, world.observe(last, p)

        return jax.vmap(one)(starts, actions, params)

    return run
