"""O4A on an oracle graph: what a perfect f-dagger would give a trained h, f and p+.

For a trained run in ``--out`` (``o4a indoor-nav ... --stage all`` or ``heads``, same preset and
``--set``), every scene's learned graph is replaced by the oracle graph over the same samples
(``indoor_probe.oracle_graph``: the recorded transitions plus every pair one action apart by the
simulator's poses, one unit per edge), with h's codes of those samples as its vertices. p+ is
refitted to that graph's d_G with the run's p+ settings and key, and O4A navigates the run's
test episodes (same episodes, same keys) with its own p+ and with the oracle graph's.

Two rows replace p+ by a table (``LookupGeodesic``): d_G between the graph vertices nearest
(in d_h) to p+'s two arguments, for the learned and for the oracle graph. The oracle table is the
potential a perfect regressor of a perfect graph gives wherever h's codes localise. Two more
need no network: greedy descent of the simulator's true geodesic distance after each action
(``GeodesicLookahead``, oracle STOP), without and with repulsors of the visited positions: the
bound on Algorithm 1 itself with these actions and A_free. ``pose_graph_descent`` descends the
oracle table localised by the simulator's poses (``PoseLookahead``, oracle STOP): whether a d_G
of this much data can be descended at all, with h's localisation left out;
``pixel_graph_descent`` localises it by the raw images of the rendered next views instead
(``PixelFeatures``): whether the views hold what h would need; ``code_graph_descent`` by h's
codes of those views, with the same agent and oracle STOP, and ``f_graph_descent`` by h's codes
of f's guesses of them. And two rows
replace f by h of the views the simulator renders after each action (``RenderedLookahead``: a
perfect forward model), and one keeps O4A whole but refits f to every move's rendered
successor of the exploration samples (``o4a_successor_f``: what the simulator could teach f
beyond the recorded moves).

If O4A on the oracle graph navigates, the learned graph is the link to mend; if only the oracle
table does, p+'s fit is; if neither does, h's codes, f or Algorithm 1 are, whatever f-dagger
does. Minutes on CPU for the quick preset.

    python -m experiments.indoor_oracle --preset quick --out runs/indoor_quick --seeds 0 \\
        --set ...   # the run's own overrides

Writes ``OUT/oracle.json`` and ``OUT/oracle.md``; checkpoints of the refitted p+ and f under
``OUT/seed_S/checkpoints/geodesic_oracle`` and ``dynamics_successors`` (resumed).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from experiments import configs
from experiments import indoor_probe as probe
from experiments.indoor_o4a import (
    bin_rows,
    evaluate_method,
    group_by_world,
    load_scenes,
    scene_inputs,
)
from experiments.provenance import cpu_model, device_name, git_commit
from o4a_jax import data as data_lib
from o4a_jax import graph as graph_lib
from o4a_jax import navigate, pipeline, train
from o4a_jax import potential as pot
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from sims.indoor import STOP, Goal, Start, explore, make_indoor

METHODS = (
    "o4a",
    "o4a_oracle_graph",
    "o4a_lookup_graph",
    "o4a_lookup_oracle_graph",
    "o4a_rendered_next",
    "o4a_successor_f",
    "o4a_lookup_oracle_graph_rendered_next",
    "geodesic_descent",
    "geodesic_descent_repulsors",
    "pose_graph_descent",
    "pixel_graph_descent",
    "code_graph_descent",
    "f_graph_descent",
)
DESCENT_REPULSOR_M = 0.5  # m_r in metres for geodesic_descent_repulsors (about 2 actions)
SUCCESSOR_SAMPLES = 4096  # samples a scene whose every move is rendered for o4a_successor_f
LOOKUP_VERTICES = 6144  # vertices of a lookup table (V x V float32: 151 MB at this size)
# pose_graph_descent's pose features (x, y, s cos theta, s sin theta): s makes ORACLE_DEG of
# heading as far as ORACLE_M of position, the oracle graph's own tolerances.
POSE_HEADING_M = probe.ORACLE_M / np.radians(probe.ORACLE_DEG)


@dataclasses.dataclass(frozen=True)
class LookupGeodesic:
    """p+ as a table instead of a network: d_G(nearest vertex of x_s -> nearest vertex of x_t)
    over a subset of a graph's vertices, nearest in d_h. It has p+'s interface
    (``apply({"params": ...}, x_s, x_t)``), so Algorithm 1 runs unchanged: with the oracle
    graph's table it is the potential a perfect regressor of a perfect graph would give at
    the vertex h's codes localise to, and what is left to fail is h's codes, f and the
    descent itself."""

    by_matmul: bool = False  # |c|^2 - 2 c.x: no (V, n) difference per query (wide codes)

    def apply(self, variables, x_s: jax.Array, x_t: jax.Array) -> jax.Array:
        p = variables["params"]

        def nearest(x):
            if self.by_matmul:
                c = p["codes"]
                return jnp.argmin(jnp.sum(jnp.square(c), axis=-1) - 2.0 * (c @ x))
            return jnp.argmin(jnp.sum(jnp.square(p["codes"] - x), axis=-1))

        return p["table"][nearest(x_s), nearest(x_t)]


def lookup_params(g: graph_lib.Graph, rng: np.random.Generator, max_vertices=LOOKUP_VERTICES):
    """``LookupGeodesic``'s params for graph ``g``: up to ``max_vertices`` vertices drawn by
    ``rng``, their codes and d_G between them (unreachable pairs: twice the largest finite
    distance, so the descent prefers any reachable vertex)."""
    keep = np.arange(g.num_nodes)
    if g.num_nodes > max_vertices:
        keep = np.sort(rng.choice(g.num_nodes, max_vertices, replace=False))
    table = graph_lib.shortest_paths_to(g, keep)[:, keep].T  # (from, to)
    finite = np.isfinite(table)
    table = np.where(finite, table, 2.0 * table[finite].max() + 1.0).astype(np.float32)
    return {"codes": jnp.asarray(g.codes[keep]), "table": jnp.asarray(table)}


@struct.dataclass
class _WithGoal:
    env: Any  # the world's state
    goal: Any  # the episode's goal


@dataclasses.dataclass(frozen=True)
class GeodesicLookahead:
    """An indoor world whose observation is, for each action, the true geodesic distance to
    the goal after it and the position it leads to (the state carries the episode's goal):
    what Algorithm 1 would see with a perfect h, f and p+. Evaluation only."""

    world: Any

    @property
    def stop_action(self):
        return self.world.stop_action

    def reset_to(self, start, params):
        return _WithGoal(self.world.reset_to(start, params), start.goal)

    def goal_observation(self, goal, params):
        return jnp.zeros((len(self.world.action_names), 3), jnp.float32)

    def after_each_action(self, s: _WithGoal, params, read):
        """(A, ...) ``read(next state)`` for every action from ``s`` (STOP: ``s`` itself)."""

        def after(a):
            return read(self.world.physics_step(None, s.env, a, params))

        return jax.vmap(after)(jnp.arange(len(self.world.action_names)))

    def observe(self, s: _WithGoal, params):
        def read(nxt):
            return jnp.r_[self.world.geodesic(nxt, s.goal, params), nxt.data.qpos[:2]]

        return self.after_each_action(s, params, read)

    def free_actions(self, s, params):
        return self.world.free_actions(s.env, params)

    def step(self, key, s, action, params):
        return s.replace(env=self.world.step(key, s.env, action, params))

    def collisions(self, s):
        return self.world.collisions(s.env)

    def at_goal(self, s, goal, params):
        return self.world.at_goal(s.env, goal, params)

    def geodesic(self, s, goal, params):
        return self.world.geodesic(s.env, goal, params)

    def travelled(self, s, s_next, params):
        return self.world.travelled(s.env, s_next.env, params)


@dataclasses.dataclass(frozen=True)
class RenderedLookahead(GeodesicLookahead):
    """An indoor world whose observation is the camera images after each action (STOP's: the
    current ones), rendered by the simulator: a perfect forward model in image space, so that
    ``RenderedO4A`` compares h's codes of the true next views where O4A compares f's guesses."""

    def goal_observation(self, goal, params):
        return self.world.goal_observation(goal, params)

    def observe(self, s: _WithGoal, params):
        def read(nxt):
            return self.world.render_pose(nxt.data.qpos, nxt.scene, params)

        return self.after_each_action(s, params, read)


@dataclasses.dataclass(frozen=True)
class RenderedO4A:
    """Algorithm 1 with f replaced by h of the rendered next views (``RenderedLookahead``):
    P(h(o_a), x_goal, B) for each action a; everything else (the stop test, its patience, the
    scan) as ``navigate.O4AAgent.act_on``."""

    agent: navigate.O4AAgent

    def init(self, params, goal_obs, key):
        return self.agent.init(params, goal_obs, key)

    def act(self, params, state, obs, free_actions):  # obs: (A, ...) one view set per action
        return self.agent.act_on_views(params, state, obs, free_actions)


@dataclasses.dataclass(frozen=True)
class PoseFeatures:
    """A stand-in for h that reads the simulator's pose: (..., 3) (x, y, theta) -> (..., 4)
    (x, y, s cos theta, s sin theta), with s = ``POSE_HEADING_M``. It has h's interface
    (``apply(variables, obs)``), so ``RenderedO4A`` on :class:`PoseLookahead` runs Algorithm 1
    on a perfectly localised robot."""

    def apply(self, variables, pose: jax.Array) -> jax.Array:
        del variables
        theta = pose[..., 2:3]
        s = POSE_HEADING_M
        return jnp.concatenate([pose[..., :2], s * jnp.cos(theta), s * jnp.sin(theta)], -1)


@dataclasses.dataclass(frozen=True)
class PixelFeatures:
    """A stand-in for h that is no network: images (..., K, H, W, 3) uint8 -> (..., K H W 3) in
    [0, 1]. With ``RenderedLookahead`` (``pixel_graph_descent``) it asks whether the raw views
    localise the robot on the oracle table where h's codes do not."""

    def apply(self, variables, obs: jax.Array) -> jax.Array:
        del variables
        x = obs.astype(jnp.float32) / 255.0
        return x.reshape(x.shape[:-4] + (-1,))


@dataclasses.dataclass(frozen=True)
class PoseLookahead(GeodesicLookahead):
    """An indoor world whose observation is the pose after each action (STOP's: the current
    one) and whose goal observation is the goal's pose: what :class:`PoseFeatures` reads."""

    def goal_observation(self, goal, params):
        return self.world.goal_pose(goal, params)

    def observe(self, s: _WithGoal, params):
        return self.after_each_action(s, params, lambda nxt: nxt.data.qpos[:3])


@dataclasses.dataclass(frozen=True)
class GeodesicDescent:
    """Algorithm 1 on :class:`GeodesicLookahead`'s observations: the action whose next
    position has the least true geodesic distance plus repulsors (Eq. 4.2.4 in metres, of the
    last ``buffer_size`` positions), blocked actions penalised; STOP left to the oracle."""

    config: navigate.NavigationConfig
    stop_action: int = STOP

    def init(self, params, goal_obs, key):
        del params, key
        return pot.empty_buffer(self.config.buffer_size, 2)

    def act(self, params, buffer, obs, free_actions):
        del params
        geodesic, position = obs[:, 0], obs[:, 1:]
        here = obs[self.stop_action, 1:]  # STOP leaves the robot where it is
        buffer = pot.push(buffer, here)
        p = geodesic
        if self.config.use_repulsors:
            rep = pot.repulsor(position[:, None], buffer.codes[None], self.config.repulsor_radius)
            p = p + jnp.sum(jnp.where(buffer.valid[None], rep, 0.0), axis=1)
        p = p + jnp.where(free_actions, 0.0, self.config.blocked_penalty)
        p = jnp.where(jnp.arange(p.shape[0]) == self.stop_action, jnp.inf, p)
        return jnp.argmin(p).astype(jnp.int32), buffer


def descent_rows(world, params, names, exp, key, repulsor_radius: float | None = None):
    """Rows of :class:`GeodesicDescent` (oracle STOP) on the run's test episodes: whether
    greedy descent with these actions and A_free reaches the goals at all, without repulsors
    (``repulsor_radius`` None: method ``geodesic_descent``) or with them (radius in metres:
    ``geodesic_descent_repulsors``)."""
    nav = dataclasses.replace(
        exp.o4a.navigation,
        repulsor_radius=repulsor_radius or 0.0,
        use_repulsors=repulsor_radius is not None,
    )
    method = "geodesic_descent" if repulsor_radius is None else "geodesic_descent_repulsors"
    evaluate = navigate.make_evaluate(
        GeodesicLookahead(world), GeodesicDescent(nav), exp.max_steps, oracle_stop=True
    )
    return bin_rows(method, evaluate, lambda n: None, world, params, names, exp, key)


@functools.partial(jax.jit, static_argnums=0)
def _after_actions(world, params, pose, scene, actions):
    """Poses (B, A, 3) and views (B, A, K, H, W, 3) after each of ``actions`` from each of
    ``pose`` (B, 3) in ``scene`` (traced: one compile serves every scene of a stack)."""

    def one(p):
        goal = Goal(scene=scene, index=jnp.int32(0), yaw=jnp.float32(0.0))
        state = world.reset_to(Start(pose=p, goal=goal), params)

        def after(a):
            nxt = world.physics_step(None, state, a, params)
            return nxt.data.qpos[:3], world.render_pose(nxt.data.qpos, nxt.scene, params)

        return jax.vmap(after)(actions)

    return jax.vmap(one)(pose)


def after_actions(world, params, pose: np.ndarray, scene: int, actions, batch: int = 256):
    """((N, A, 3) poses, (N, A, K, H, W, 3) uint8 views) after each of ``actions`` (STOP's:
    the pose's own) from each of ``pose`` (N, 3), rendered by the simulator in chunks of
    ``batch`` (the last padded), compiled once per world, actions and batch."""
    actions, scene = jnp.asarray(actions, jnp.int32), jnp.int32(scene)
    poses, views = [], []
    for start in range(0, len(pose), batch):
        chunk = np.asarray(pose[start : start + batch], np.float32)
        pad = np.pad(chunk, ((0, batch - len(chunk)), (0, 0)), mode="edge")
        q, v = _after_actions(world, params, jnp.asarray(pad), scene, actions)
        poses.append(np.asarray(q)[: len(chunk)])
        views.append(np.asarray(v)[: len(chunk)])
    return np.concatenate(poses), np.concatenate(views)


def successor_views(world, params, pose: np.ndarray, scene: int, batch: int = 256):
    """(N, A, K, H, W, 3) uint8: the camera images after each action from each pose (STOP's:
    the pose's own), rendered by the simulator."""
    return after_actions(world, params, pose, scene, np.arange(len(world.action_names)), batch)[1]


def successor_dynamics(model, world, params, dataset, names, exp, key, checkpoint_dir, per_scene):
    """f refitted (fresh, f's own schedule and batch) to every move's rendered successor of
    ``per_scene`` random samples a scene: edges x -> h(o_a) for FORWARD and both rotations
    from each sample's pose, instead of the recorded transitions alone. Returns f's params."""
    backbone = model.networks()[0]
    cfg = model.config
    moves = np.arange(1, len(world.action_names))  # every action but STOP
    src, act, dst = [], [], []
    for w in range(len(names)):
        rng = np.random.default_rng([exp.seed, w, 6])
        sel = np.flatnonzero(dataset.world == w)
        sel = np.sort(rng.choice(sel, min(per_scene, sel.size), replace=False))
        views = successor_views(world, params, dataset.pose[sel], w)  # (N, A, K, H, W, 3)
        x = pipeline.encode(backbone, model.backbone, dataset.obs[sel], cfg.encode_batch)
        for a in moves:
            src.append(x)
            act.append(np.full(len(sel), a, np.int32))
            dst.append(pipeline.encode(backbone, model.backbone, views[:, a], cfg.encode_batch))
    edges = train.EdgeData(
        jnp.asarray(np.concatenate(src)),
        jnp.asarray(np.concatenate(act)),
        jnp.asarray(np.concatenate(dst)),
    )
    inputs = pipeline.inputs_fingerprint(
        model.backbone,
        per_scene=per_scene,
        batch=cfg.dynamics_batch_size,
        shift_noise=cfg.dynamics_shift_noise,
    )
    pipeline.check_stage_inputs(Path(checkpoint_dir), inputs)
    plain = dataclasses.replace(cfg, dynamics_retrieval=train.RetrievalConfig())  # MSE alone
    result = pipeline.fit_dynamics(
        plain, edges, model.num_actions, key, checkpoint_dir, name="dynamics_successors"
    )
    return result.state.params


def lookup_rows(
    method, model, tables, world, params, names, exp, key, rendered: bool = False
) -> list[dict]:
    """Rows of O4A with ``LookupGeodesic`` as p+ (``tables``: scene -> its params); with
    ``rendered``, f replaced by h of the rendered next views (``RenderedO4A``)."""
    agent = dataclasses.replace(model.agent(stop_action=STOP), geodesic=LookupGeodesic())
    if rendered:
        evaluate = navigate.make_evaluate(
            RenderedLookahead(world), RenderedO4A(agent), exp.max_steps
        )
    else:
        evaluate = navigate.make_evaluate(world, agent, exp.max_steps)

    def params_for(name):
        return dataclasses.replace(model.agent_params(name), geodesic=tables[name])

    return bin_rows(method, evaluate, params_for, world, params, names, exp, key)


def pose_graph_agent(
    exp: configs.IndoorNavExperiment,
    world,
    features: Any = PoseFeatures(),
    code_dim: int = 4,
    repulsor_radius: float = DESCENT_REPULSOR_M,
    by_matmul: bool = False,
) -> RenderedO4A:
    """Algorithm 1 over ``features`` (a stand-in for h: :class:`PoseFeatures`,
    :class:`PixelFeatures` or h itself) and a ``LookupGeodesic`` table (``by_matmul`` for wide
    features): the run's navigation settings with repulsors of ``repulsor_radius`` (in the
    features' units) and no STOP of its own (the threshold 0 is never undercut), so that only
    the oracle ends an episode at the goal."""
    nav = dataclasses.replace(
        exp.o4a.navigation, repulsor_radius=repulsor_radius, stop_threshold=0.0
    )
    agent = navigate.O4AAgent(
        backbone=features,
        dynamics=None,  # RenderedO4A reads the next poses or views, not f's guesses
        geodesic=LookupGeodesic(by_matmul=by_matmul),
        config=nav,
        num_actions=len(world.action_names),
        code_dim=code_dim,
        stop_action=STOP,
    )
    return RenderedO4A(agent)


def pose_graph_rows(
    graphs, dataset, world, params, names, exp, key, pixels: bool = False
) -> list[dict]:
    """Rows of ``pose_graph_descent``: Algorithm 1 (repulsors of ``DESCENT_REPULSOR_M`` in pose
    space, A_free, STOP left to the oracle) on the d_G table of ``graphs`` (scene -> the oracle
    graph over that scene's samples of ``dataset``; ``lookup_params``, the same vertices as the
    ``o4a_lookup_oracle_graph`` rows), localised by the true pose after each action instead of
    h's codes of f's guesses. Whether a potential fitted to a graph of this much data can be
    descended greedily at all, whatever h, f and p+ are. No network.

    With ``pixels`` (``pixel_graph_descent``), localised instead by the nearest raw images
    (:class:`PixelFeatures`) of the views rendered after each action, with repulsors of twice
    the median pixel distance of consecutive samples (as 0.5 m is two forward steps)."""
    features = PixelFeatures() if pixels else PoseFeatures()
    tables, steps = {}, []
    for w, name in enumerate(names):
        sel = np.flatnonzero(dataset.world == w)
        if pixels:
            codes = np.asarray(features.apply(None, jnp.asarray(dataset.obs[sel])))
            steps.append(probe.consecutive_median(codes, dataset.traj[sel]))
        else:
            codes = np.asarray(features.apply(None, dataset.pose[sel]))
        g = dataclasses.replace(graphs[name], codes=codes)
        tables[name] = lookup_params(g, np.random.default_rng([exp.seed, w, 5]))
    if pixels:
        lookahead = RenderedLookahead(world)
        radius = 2.0 * float(np.mean(steps))
        agent = pose_graph_agent(exp, world, features, codes.shape[1], radius, by_matmul=True)
    else:
        lookahead, agent = PoseLookahead(world), pose_graph_agent(exp, world)
    evaluate = navigate.make_evaluate(lookahead, agent, exp.max_steps, oracle_stop=True)

    def params_for(name):
        return navigate.O4AParams(backbone={}, dynamics={}, geodesic=tables[name])

    method = "pixel_graph_descent" if pixels else "pose_graph_descent"
    return bin_rows(method, evaluate, params_for, world, params, names, exp, key)


def code_graph_rows(
    model, graphs, dataset, world, params, names, exp, key, rendered: bool = True
) -> list[dict]:
    """Rows of ``code_graph_descent``: ``pose_graph_descent``'s agent and oracle STOP with the
    oracle table localised by h's codes of the views rendered after each action (the tables of
    ``o4a_lookup_oracle_graph``), repulsors of twice the median d_h of consecutive samples:
    beside the pose and pixel rows, how much of the potential h's localisation keeps. Without
    ``rendered`` (``f_graph_descent``), f's guesses replace the rendered views: what f loses."""
    backbone, _, dynamics, _ = model.networks()
    tables, steps = {}, []
    for w, name in enumerate(names):
        g = graphs[name]
        tables[name] = lookup_params(g, np.random.default_rng([exp.seed, w, 5]))
        steps.append(probe.consecutive_median(g.codes, dataset.traj[dataset.world == w]))
    radius = 2.0 * float(np.mean(steps))
    agent = pose_graph_agent(exp, world, backbone, model.config.backbone.code_dim, radius)
    if rendered:
        lookahead = RenderedLookahead(world)
    else:  # O4A's own act over f's guesses, with this row's table, radius and STOP
        lookahead, agent = world, dataclasses.replace(agent.agent, dynamics=dynamics)

    evaluate = navigate.make_evaluate(lookahead, agent, exp.max_steps, oracle_stop=True)

    def params_for(name):
        return dataclasses.replace(model.agent_params(name), geodesic=tables[name])

    method = "code_graph_descent" if rendered else "f_graph_descent"
    return bin_rows(method, evaluate, params_for, world, params, names, exp, key)


def oracle_graphs(
    model: pipeline.O4AModel, dataset: data_lib.Dataset, names: list[str]
) -> dict[str, graph_lib.Graph]:
    """Scene name -> the oracle graph over that scene's samples (``dataset`` grouped by world),
    its vertices carrying h's codes."""
    backbone = model.networks()[0]
    graphs = {}
    for w, name in enumerate(names):
        sel = np.flatnonzero(dataset.world == w)
        g = probe.oracle_graph(dataset.pose[sel], dataset.traj[sel])
        codes = pipeline.encode(
            backbone, model.backbone, dataset.obs[sel], model.config.encode_batch
        )
        graphs[name] = dataclasses.replace(g, codes=codes)
    return graphs


@dataclasses.dataclass(frozen=True)
class TrainedRun:
    """A trained indoor run in ``out`` restored for the oracle tools: its scenes, world,
    exploration data (regenerated from the run's key), model (every stage resumed, nothing
    trains), oracle graphs and the run's keys."""

    scenes: list
    names: list[str]
    roles: dict[str, str]
    world: Any
    params: Any
    dataset: data_lib.Dataset
    model: pipeline.O4AModel
    graphs: dict[str, graph_lib.Graph]
    checkpoints: Path
    k_train: jax.Array
    k_eval: jax.Array

    @property
    def k_dyn(self) -> jax.Array:  # the run's own f key (pipeline.run's split)
        return jax.random.split(self.k_train, 4)[1]

    @property
    def k_geo(self) -> jax.Array:  # the run's own p+ key (pipeline.run's split)
        return jax.random.split(self.k_train, 4)[2]


def run_world(exp: configs.IndoorNavExperiment):
    """(scenes, roles, names, world, params): a run's scenes as ``o4a indoor-nav`` loads them
    (its ``--scenes``, no test scenes) and the indoor world over them."""
    scenes, roles = load_scenes(list(exp.scenes), [], exp.map_resolution, exp.seed, exp.scene)
    world, params = make_indoor(scenes, exp.world)
    return scenes, roles, [s.name for s in scenes], world, params


def check_trained(out: Path) -> None:
    """Raises FileNotFoundError, saying how to train it, unless ``out`` (a ``seed_S`` folder)
    holds a run trained through p+."""
    if not (out / "checkpoints" / "geodesic").is_dir():
        raise FileNotFoundError(
            f"{out / 'checkpoints'}/geodesic: no trained run here; train it first with "
            "`o4a indoor-nav --stage all` (or heads) and the same preset and --set"
        )


def resume_model(exp, out: Path, dataset, roles, names, k_train) -> pipeline.O4AModel:
    """The model trained in ``out`` (a ``seed_S`` folder) from ``dataset``, every stage
    resumed from ``out/checkpoints``: nothing trains, the graphs are rebuilt."""
    return pipeline.run(
        dataset,
        roles,
        exp.o4a,
        k_train,
        workdir=out / "checkpoints",
        geodesic_worlds=names,
        data_inputs=scene_inputs(exp.scene),
    )


def load_trained_run(exp: configs.IndoorNavExperiment, out: Path, timings: dict) -> TrainedRun:
    """Seed ``exp.seed`` of the run trained in ``out`` (its ``seed_S`` folder); records
    ``data_s`` and ``oracle_graphs_s`` in ``timings``."""
    check_trained(out)
    checkpoints = out / "checkpoints"
    scenes, roles, names, world, params = run_world(exp)
    k_data, k_train, k_eval = jax.random.split(jax.random.key(exp.seed), 3)
    t0 = time.perf_counter()
    dataset = group_by_world(explore(k_data, world, params, exp.explore, tuple(names)))
    timings["data_s"] = time.perf_counter() - t0
    model = resume_model(exp, out, dataset, roles, names, k_train)
    t0 = time.perf_counter()
    graphs = oracle_graphs(model, dataset, names)
    timings["oracle_graphs_s"] = time.perf_counter() - t0
    return TrainedRun(
        scenes, names, roles, world, params, dataset, model, graphs, checkpoints, k_train, k_eval
    )


def oracle_settings(graphs: dict[str, graph_lib.Graph]) -> dict:
    """What shapes the oracle graphs beside h: the tolerances and each scene's sample count."""
    return {
        "oracle": {"tol_m": probe.ORACLE_M, "tol_deg": probe.ORACLE_DEG},
        "samples": {n: g.num_nodes for n, g in graphs.items()},
    }


def oracle_inputs(model: pipeline.O4AModel, graphs: dict[str, graph_lib.Graph]) -> str:
    """The fingerprint of the oracle graphs over h's codes (what an oracle p+ is fitted to)."""
    return pipeline.inputs_fingerprint(model.backbone, **oracle_settings(graphs))


def fit_checked_geodesic(
    cfg, graphs, graph_inputs: str, key, folder: Path, model: pipeline.O4AModel | None = None
) -> dict:
    """``pipeline.fit_geodesic`` into ``folder`` (resumed), refusing checkpoints of another
    graph or p+ objective; ``model``'s f gives the guess term its guesses (when it is on)."""
    pipeline.check_stage_inputs(folder, pipeline.geodesic_inputs(cfg, graph_inputs))
    dynamics = (model.networks()[2], model.dynamics) if model is not None else None
    return pipeline.fit_geodesic(cfg, graphs, key, folder, dynamics=dynamics)


def oracle_run(
    exp: configs.IndoorNavExperiment,
    out: Path,
    episodes: int | None = None,
    methods: tuple[str, ...] = METHODS,
    successor_samples: int = SUCCESSOR_SAMPLES,
) -> dict:
    """One seed (``exp.seed``) of a trained run in ``out`` (its ``seed_S`` folder): the rows of
    ``methods`` (of METHODS) per (scene, bin) and per-scene columns of the oracle graph's p+."""
    bad = sorted(set(methods) - set(METHODS))
    if bad:
        raise ValueError(f"unknown methods {bad}; choose among {METHODS}")
    timings = {}
    run = load_trained_run(exp, out, timings)
    names, world, params, dataset, model, graphs = (
        run.names,
        run.world,
        run.params,
        run.dataset,
        run.model,
        run.graphs,
    )
    checkpoints, k_eval = run.checkpoints, run.k_eval
    scenes = run.scenes
    t0 = time.perf_counter()
    geodesic = fit_checked_geodesic(
        exp.o4a,
        graphs,
        oracle_inputs(model, graphs),
        run.k_geo,
        checkpoints / "geodesic_oracle",
        model,
    )
    timings["oracle_geodesic_s"] = time.perf_counter() - t0
    oracle_model = dataclasses.replace(model, geodesic=geodesic)
    if episodes is not None:
        exp = dataclasses.replace(exp, episodes=episodes)

    successor_model = {}

    def agent_rows(method):
        if method in ("o4a", "o4a_oracle_graph"):
            m = model if method == "o4a" else oracle_model
            rows = evaluate_method("o4a", m, world, params, names, exp, k_eval)
            return [dict(r, method=method) for r in rows]
        if method == "o4a_successor_f":
            f_params = successor_dynamics(
                model,
                world,
                params,
                dataset,
                names,
                exp,
                run.k_dyn,
                checkpoints / "dynamics_successors",
                successor_samples,
            )
            successor_model["f"] = dataclasses.replace(model, dynamics=f_params)
            rows = evaluate_method("o4a", successor_model["f"], world, params, names, exp, k_eval)
            return [dict(r, method=method) for r in rows]
        if method == "o4a_rendered_next":
            agent = RenderedO4A(model.agent(stop_action=STOP))
            evaluate = navigate.make_evaluate(RenderedLookahead(world), agent, exp.max_steps)
            return bin_rows(method, evaluate, model.agent_params, world, params, names, exp, k_eval)
        if method.startswith("o4a_lookup"):
            source = model.graphs if method == "o4a_lookup_graph" else graphs
            tables = {
                n: lookup_params(source[n], np.random.default_rng([exp.seed, w, 5]))
                for w, n in enumerate(names)
            }
            render = method.endswith("rendered_next")
            return lookup_rows(method, model, tables, world, params, names, exp, k_eval, render)
        if method in ("code_graph_descent", "f_graph_descent"):
            rendered = method == "code_graph_descent"
            return code_graph_rows(
                model, graphs, dataset, world, params, names, exp, k_eval, rendered
            )
        if method in ("pose_graph_descent", "pixel_graph_descent"):
            pixels = method == "pixel_graph_descent"
            return pose_graph_rows(graphs, dataset, world, params, names, exp, k_eval, pixels)
        radius = DESCENT_REPULSOR_M if method == "geodesic_descent_repulsors" else None
        return descent_rows(world, params, names, exp, k_eval, radius)

    rows = []
    for method in methods:
        t0 = time.perf_counter()
        rows += agent_rows(method)
        timings[f"eval_{method}_s"] = time.perf_counter() - t0
    _, _, dynamics, regressor = model.networks()
    p_plus = jax.jit(jax.vmap(regressor.apply, in_axes=(None, 0, None)))
    dynamics_fns = {
        tag: probe.dynamics_fn(dynamics, m.dynamics)
        for tag, m in (("", model), ("successor_", successor_model.get("f")))
        if m is not None
    }
    scene_rows = []
    for w, scene in enumerate(scenes):
        name = scene.plan.name
        sel = np.flatnonzero(dataset.world == w)
        g, pose, traj = graphs[name], dataset.pose[sel], dataset.traj[sel]
        row = {"scene": name, "seed": exp.seed, "oracle_closures": int((~g.is_chain).sum())}
        row.update(
            {
                f"oracle_{k}": v
                for k, v in probe.probe_graph(
                    g, pose, traj, scene, np.random.default_rng([exp.seed, w, 1])
                ).items()
                if k in ("graph_geodesic_spearman", "graph_local_sign")
            }
        )

        def scene_p_plus(x, goal, variables={"params": geodesic[name]}):  # noqa: B006
            return np.asarray(p_plus(variables, x, goal))

        rng = np.random.default_rng([exp.seed, w, 3])
        row.update(probe.probe_fit(scene_p_plus, g, traj, rng))
        row.update(probe.probe_geodesic(scene_p_plus, g.codes, pose, traj, scene, rng))
        for tag, f in dynamics_fns.items():
            fit = probe.probe_dynamics(f, g.codes, dataset.action[sel], traj)
            row.update({f"{tag}{k}": v for k, v in fit.items()})
        scene_rows.append(row)
    return {"rows": rows, "scenes": scene_rows, "timings_s": timings}


def oracle_table(rows: list[dict], bins: list[str]) -> str:
    """Markdown: SR / SSR / SPL per bin of both methods, averaged over scenes and seeds."""
    head = "| method | " + " | ".join(f"{b} SR / SSR / SPL" for b in bins) + " | CFT |\n"
    head += "|---|" + "---|" * len(bins) + "---:|\n"
    lines = []
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        cells = []
        for b in bins:
            sel = [r for r in mine if r["difficulty"] == b]
            cells.append(
                " / ".join(f"{np.mean([r[k] for r in sel]):.2f}" for k in ("sr", "ssr", "spl"))
            )
        cft = np.mean([r["cft"] for r in mine])
        lines.append(f"| {method} | " + " | ".join(cells) + f" | {cft:.2f} |\n")
    return head + "".join(lines)


def scene_table(rows: list[dict]) -> str:
    head = (
        "| seed | scene | oracle closures | oracle d_G local sign | p+ vs oracle d_G (Spearman) "
        "| p+ local sign vs oracle d_G | p+ vs geodesic (Spearman) | p+ local sign |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|\n"
    )
    return head + "".join(
        f"| {r['seed']} | {r['scene']} | {r['oracle_closures']:,} "
        f"| {r['oracle_graph_local_sign']:.3f} | {r['p_plus_graph_spearman']:.3f} "
        f"| {r['p_plus_graph_local_sign']:.3f} | {r['geodesic_spearman']:.3f} "
        f"| {r['geodesic_local_sign']:.3f} |\n"
        for r in rows
    )


def tool_parser(doc: str) -> argparse.ArgumentParser:
    """The arguments of every tool on a trained indoor run (this one, indoor_rank,
    indoor_nav_sweep): ``--preset``, ``--out``, ``--seeds`` and the run's ``--set``."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("--preset", choices=sorted(configs.INDOOR_PRESETS), default="quick")
    p.add_argument("--out", type=Path, required=True, help="the trained run's --out")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE", help="the run's --set")
    return p


def tool_record(
    tool: str, argv: list[str], args: argparse.Namespace, commit: str, **fields
) -> dict:
    """A tool's JSON record: ``fields`` (rows, timings, ...), then where it ran: the preset, the
    command (``python -m experiments.<tool>`` and ``argv``), the device, the CPU and the
    ``commit`` (``provenance.git_commit()``, read when the caller chooses)."""
    return {
        **fields,
        "preset": args.preset,
        "command": f"python -m experiments.{tool} " + " ".join(argv),
        "device": device_name(),
        "cpu": cpu_model(),
        "git_commit": commit,
    }


def tool_experiment(args: argparse.Namespace) -> configs.IndoorNavExperiment:
    """The run's experiment: ``args.preset`` with the run's ``--set`` applied."""
    exp = configs.INDOOR_PRESETS[args.preset]()
    for assignment in args.set:
        exp = configs.override(exp, assignment)
    return exp


def main(argv: list[str] | None = None) -> int:
    p = tool_parser(__doc__)
    p.add_argument("--episodes", type=int, help="episodes per bin per scene (preset's default)")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    exp = tool_experiment(args)
    rows, scene_rows, timings = [], [], {}
    for seed in args.seeds:
        result = oracle_run(
            dataclasses.replace(exp, seed=seed),
            args.out / f"seed_{seed}",
            args.episodes,
            tuple(args.methods),
        )
        rows += result["rows"]
        scene_rows += result["scenes"]
        timings[f"seed_{seed}"] = result["timings_s"]
    record = tool_record(
        "indoor_oracle", argv, args, git_commit(), rows=rows, scenes=scene_rows, timings=timings
    )
    command = record["command"]
    write_json_atomic(args.out / "oracle.json", record)
    bins = [b for b, _, _ in exp.bins]
    text = (
        f"# O4A on the oracle graph ({args.preset} preset)\n\n`{command}` at commit "
        f"{record['git_commit']}, {record['device']} ({record['cpu']}).\n\n"
        "`o4a`: the run's own p+ (fitted to the learned graph); `o4a_oracle_graph`: p+ refitted "
        "to the oracle graph over the same samples and codes; `o4a_lookup_graph` / "
        "`o4a_lookup_oracle_graph`: p+ replaced by a table of d_G between the nearest vertices "
        f"(in d_h, up to {LOOKUP_VERTICES:,} of them) of the learned / the oracle graph; "
        "`..._rendered_next`: f replaced by h of the views the simulator renders after each "
        "action (a perfect forward model); `o4a_successor_f`: f refitted to every move's rendered "
        f"successor of {SUCCESSOR_SAMPLES:,} samples a scene; `geodesic_descent` (`_repulsors`): "
        "no network, greedy "
        "descent of the true geodesic distance after each action, oracle STOP (with repulsors "
        f"of the visited positions, m_r {DESCENT_REPULSOR_M} m); `pose_graph_descent`: no "
        "network, Algorithm 1 on the oracle graph's d_G table localised by the true pose after "
        "each action (repulsors in pose space, oracle STOP); `pixel_graph_descent`: the same "
        "table localised by the nearest raw images of the rendered next views; "
        "`code_graph_descent`: by h's nearest codes of them; `f_graph_descent`: by h's nearest "
        "codes of f's guesses of them. Same h, f, "
        "episodes and keys."
        "\n\n" + oracle_table(rows, bins) + "\n" + scene_table(scene_rows)
    )
    write_text_atomic(args.out / "oracle.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
