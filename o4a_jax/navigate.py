"""Navigation: the O4A agent (Algorithm 1) and one evaluator for any agent in any world.

An agent is ``init(params, goal_obs, key) -> agent_state`` and
``act(params, agent_state, obs, free_actions) -> (action, agent_state)``, both for one episode.
A world follows ``sims/world.py``'s ``EvaluationWorld`` contract (duck-typed here: the library
imports no simulator): a static object whose methods take the world's ``params`` last, namely
``reset_to``, ``goal_observation``, ``observe``, ``free_actions``, ``step``, ``collisions``,
``at_goal``, ``geodesic``, ``travelled`` and ``stop_action``. :func:`evaluate` vmaps episodes and
runs their steps in one ``lax.while_loop`` capped at ``max_steps``; STOP ends an episode.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import jax
import jax.numpy as jnp
from flax import struct

from o4a_jax import potential as pot
from o4a_jax import sharding as shard_lib
from o4a_jax.losses import local_distance
from o4a_jax.metrics import EpisodeRecord
from o4a_jax.nets import Network


class Agent(Protocol):
    def init(self, params: Any, goal_obs: jax.Array, key: jax.Array) -> Any: ...

    def act(
        self, params: Any, state: Any, obs: jax.Array, free_actions: jax.Array
    ) -> tuple[jax.Array, Any]: ...


STOP_TESTS = ("local", "geodesic", "reach")  # NavigationConfig.stop_on


@dataclasses.dataclass(frozen=True)
class NavigationConfig:
    """Algorithm 1's settings; the thesis's maze values are the defaults (4.3.1.2).

    Attributes:
      buffer_size: |B|, visited codes kept for the repulsors.
      repulsor_radius: m_r of Eq. 4.2.4.
      stop_threshold: call STOP when the stop test's distance to the goal is below this.
      stop_on: the stop test's distance: ``"local"``, d_h(x, x_goal) (Algorithm 1), or
        ``"geodesic"``, p+(x, x_goal) in p+'s units (graph steps): the attractor's own estimate,
        for codes whose d_h says little about the distance between poses; or ``"reach"``,
        1 - sigmoid(r(x, x_goal)), the reach head's probability that the goal is NOT within
        a few steps (``train.ReachConfig``; an addition of ours): a threshold of 0.5 stops
        where r finds the goal more likely near than not.
      use_attractor: include p+ (False: the "O4A w/o p+" ablation).
      use_repulsors: include the p- terms (False: the "O4A w/o p-" ablation).
      blocked_penalty: added to the potential of actions outside A_free (authors' code: 1e4).
      scan_threshold: when the stop test's distance falls below this (a looser bound than
        ``stop_threshold``), turn in place for ``scan_steps`` steps (the agent's
        ``scan_action``), testing for STOP at every heading, before descending P again. Two
        90-degree cameras see half the circle: a goal image taken facing elsewhere is not
        recognised from where the robot stands until it turns (an addition of ours, not in
        Algorithm 1). 0: no scan (the thesis).
      scan_steps: turns per scan (24 of 15 degrees: a full circle).
      scan_cooldown: steps after a scan before another may start.
      stop_patience: call STOP only once the stop test has held at this many consecutive
        steps (the agent moving, or turning in a scan, in between); 1: at the first (Algorithm
        1). A test that fires on a few far states one at a time (visual aliases) then has to
        fire on a run of them (an addition of ours).
      goal_reversed: the stop test's distance is the smaller of the goal image's and of the
        goal image with its cameras in reverse order. For a front and a back camera that is the
        goal's place seen facing the other way: a goal headed opposite to the robot is then
        recognised where it stands, and a scan of half a circle tests every heading (an
        addition of ours). Only for observations whose cameras face opposite ways in pairs
        (the indoor world's front and back); False: the goal image alone (the thesis).
    """

    buffer_size: int = 20
    repulsor_radius: float = 1.0
    stop_threshold: float = 0.5
    use_attractor: bool = True
    use_repulsors: bool = True
    blocked_penalty: float = 1e4
    stop_on: str = "local"
    scan_threshold: float = 0.0
    scan_steps: int = 24
    scan_cooldown: int = 20
    stop_patience: int = 1
    goal_reversed: bool = False

    def __post_init__(self):
        if self.stop_on not in STOP_TESTS:
            raise ValueError(f"stop_on must be one of {STOP_TESTS}, got {self.stop_on!r}")
        if self.scan_threshold < 0 or self.scan_steps < 1 or self.scan_cooldown < 0:
            raise ValueError(
                "NavigationConfig needs scan_threshold >= 0, scan_steps >= 1 and "
                f"scan_cooldown >= 0, got {self.scan_threshold}, {self.scan_steps} and "
                f"{self.scan_cooldown}"
            )
        if self.stop_patience < 1:
            raise ValueError(
                f"NavigationConfig.stop_patience must be >= 1, got {self.stop_patience}"
            )


@struct.dataclass
class NavigationSettings:
    """Algorithm 1's numeric settings as data, to override ``NavigationConfig``'s through
    :class:`O4AParams`: one compiled rollout then serves every value (a sweep of m_r or the
    stop threshold recompiles nothing), and a settings axis can be vmapped. Give () float32
    arrays (:meth:`of` builds them): a Python float is weakly typed and traces anew."""

    repulsor_radius: jax.Array
    stop_threshold: jax.Array

    @classmethod
    def of(cls, config: NavigationConfig) -> NavigationSettings:
        return cls(jnp.float32(config.repulsor_radius), jnp.float32(config.stop_threshold))


@struct.dataclass
class O4AParams:
    backbone: Any  # {"params", "batch_stats"} of h
    dynamics: Any  # params of f
    geodesic: Any  # params of p+ for the world being navigated
    reach: Any = None  # params of the reach head r (stop_on="reach"), else None
    # m_r and the stop threshold as data; None: the agent's NavigationConfig's (constants)
    settings: NavigationSettings | None = None


@struct.dataclass
class O4AState:
    x_goal: jax.Array  # (n,) code of the goal image
    buffer: pot.VisitedBuffer
    x_last: jax.Array  # (n,) code of the latest observation (for logging)
    # () turns left in the scan under way, and steps before another scan may start
    scan_left: jax.Array = dataclasses.field(default_factory=lambda: jnp.int32(0))
    cooldown: jax.Array = dataclasses.field(default_factory=lambda: jnp.int32(0))
    near_count: jax.Array = dataclasses.field(default_factory=lambda: jnp.int32(0))  # () held
    # (n,) code of the goal image with its cameras reversed (config.goal_reversed), else None
    x_goal_reversed: jax.Array | None = None


@dataclasses.dataclass(frozen=True)
class O4AAgent:
    """Greedy minimisation of P over the collision-free actions, through forward dynamics f."""

    backbone: Network
    dynamics: Network
    geodesic: Network
    config: NavigationConfig
    num_actions: int
    code_dim: int
    stop_action: int = 0
    reach: Network | None = None  # the reach head r, which stop_on="reach" needs
    scan_action: int | None = None  # the turn a scan makes (config.scan_threshold > 0)

    def __post_init__(self):
        if self.config.stop_on == "reach" and self.reach is None:
            raise ValueError(
                "NavigationConfig.stop_on='reach' needs the agent's reach head r: train it "
                "with o4a.reach.num_steps > 0 (train.ReachConfig)"
            )
        if self.config.scan_threshold > 0 and self.scan_action is None:
            raise ValueError("NavigationConfig.scan_threshold > 0 needs the agent's scan_action")

    def settings(self, params: O4AParams) -> NavigationSettings:
        """m_r and the stop threshold: ``params.settings`` where given, else the config's."""
        if params.settings is not None:
            return params.settings
        cfg = self.config
        return NavigationSettings(cfg.repulsor_radius, cfg.stop_threshold)

    def encode(self, params: O4AParams, obs: jax.Array) -> jax.Array:
        """x = h(o) for one observation (K, H, W, 3)."""
        return self.backbone.apply(params.backbone, obs[None])[0]

    def init(self, params: O4AParams, goal_obs: jax.Array, key: jax.Array) -> O4AState:
        del key  # the agent is deterministic
        x_goal = self.encode(params, goal_obs)
        reversed_ = self.encode(params, goal_obs[::-1]) if self.config.goal_reversed else None
        return O4AState(
            x_goal=x_goal,
            buffer=pot.empty_buffer(self.config.buffer_size, self.code_dim),
            x_last=x_goal,
            x_goal_reversed=reversed_,
        )

    def potentials(self, params: O4AParams, state: O4AState, x_next: jax.Array) -> jax.Array:
        """(A,) P(x_next[a], x_goal, B) of one candidate code per action (A, n)."""
        cfg = self.config

        def p_plus(x_s, x_t):
            return self.geodesic.apply({"params": params.geodesic}, x_s, x_t)

        def one(x_a):
            return pot.potential(
                p_plus,
                x_a,
                state.x_goal,
                state.buffer,
                self.settings(params).repulsor_radius,
                cfg.use_attractor,
                cfg.use_repulsors,
            )

        return jax.vmap(one)(x_next)

    def next_codes(self, params: O4AParams, x: jax.Array) -> jax.Array:
        """(A, n) f(x, a) for every action a (STOP's entry is meaningless)."""
        return jax.vmap(lambda a: self.dynamics.apply({"params": params.dynamics}, x, a))(
            jnp.arange(self.num_actions)
        )

    def candidate_potentials(self, params: O4AParams, state: O4AState, x: jax.Array):
        """(A,) P(f(x, a), x_goal, B) for every action a (STOP's entry is meaningless)."""
        return self.potentials(params, state, self.next_codes(params, x))

    def visit(self, state: O4AState, x: jax.Array) -> O4AState:
        """The state once code ``x`` is observed: x joins the visited buffer B."""
        return state.replace(buffer=pot.push(state.buffer, x), x_last=x)

    def goal_distance(self, params: O4AParams, state: O4AState, x: jax.Array) -> jax.Array:
        """() the stop test's distance from code ``x`` to the goal (``config.stop_on``); with
        ``config.goal_reversed`` the smaller of the goal code's and the reversed goal's."""
        d = self._distance_to(params, x, state.x_goal)
        if self.config.goal_reversed:
            d = jnp.minimum(d, self._distance_to(params, x, state.x_goal_reversed))
        return d

    def _distance_to(self, params: O4AParams, x: jax.Array, x_goal: jax.Array) -> jax.Array:
        if self.config.stop_on == "geodesic":
            return self.geodesic.apply({"params": params.geodesic}, x, x_goal)
        if self.config.stop_on == "reach":
            logit = self.reach.apply({"params": params.reach}, x, x_goal)[0]
            return 1.0 - jax.nn.sigmoid(logit)
        return local_distance(x, x_goal)

    def best_move(self, p: jax.Array, free_actions: jax.Array) -> jax.Array:
        """() the move (not STOP) of least potential ``p`` (A,), actions outside A_free
        penalised by ``config.blocked_penalty``."""
        moves = jnp.arange(self.num_actions) != self.stop_action
        p = p + jnp.where(free_actions, 0.0, self.config.blocked_penalty)
        return jnp.argmin(jnp.where(moves, p, jnp.inf)).astype(jnp.int32)

    def decide(
        self,
        state: O4AState,
        d: jax.Array,
        p: jax.Array,
        free_actions: jax.Array,
        threshold: float | jax.Array,
    ):
        """(action, state) from the goal distance ``d`` (:meth:`goal_distance`) and the
        actions' potentials ``p``: STOP once ``d`` has been below ``threshold`` (the stop
        threshold of :meth:`settings`) at ``config.stop_patience`` consecutive steps (this one
        included; 1: Algorithm 1's test, STOP at the first step below it), else the move of
        least P."""
        count = jnp.where(d < threshold, state.near_count + 1, 0)
        count = count.astype(jnp.int32)
        stop = count >= self.config.stop_patience
        action = jnp.where(stop, jnp.int32(self.stop_action), self.best_move(p, free_actions))
        return action, state.replace(near_count=count)

    def scan(self, state: O4AState, d: jax.Array, action: jax.Array):
        """(action, state) once ``config.scan_threshold``'s scan has had its say: a scan starts
        when the goal distance ``d`` is below the scan threshold (and STOP was not chosen:
        STOP wins) with none under way or cooling down, and turns ``scan_steps`` times."""
        cfg = self.config
        stopping = action == self.stop_action
        close = d < cfg.scan_threshold
        start = (state.scan_left == 0) & (state.cooldown == 0) & close & ~stopping
        left = jnp.where(start, jnp.int32(cfg.scan_steps), state.scan_left)
        turning = (left > 0) & ~stopping
        left_next = jnp.where(turning, left - 1, 0)
        cooldown = jnp.where(
            turning & (left_next == 0),
            jnp.int32(cfg.scan_cooldown),
            jnp.maximum(state.cooldown - 1, 0),
        )
        action = jnp.where(turning, jnp.int32(self.scan_action), action)
        return action, state.replace(scan_left=left_next, cooldown=cooldown)

    def act(self, params: O4AParams, state: O4AState, obs: jax.Array, free_actions: jax.Array):
        x = self.encode(params, obs)
        return self.act_on(params, state, x, self.next_codes(params, x), free_actions)

    def act_on_views(
        self, params: O4AParams, state: O4AState, views: jax.Array, free_actions: jax.Array
    ):
        """(action, state) of Algorithm 1 on h of one view set per action, ``views`` (A, ...obs):
        the guessed (``view_warp.WarpAgent``) or rendered next views, STOP's the current ones;
        in place of f's guesses, h's codes of the views (:meth:`act_on`)."""
        codes = self.backbone.apply(params.backbone, views)  # (A, n)
        return self.act_on(params, state, codes[self.stop_action], codes, free_actions)

    def act_on(
        self,
        params: O4AParams,
        state: O4AState,
        x: jax.Array,
        x_next: jax.Array,
        free_actions: jax.Array,
    ):
        """(action, state) of Algorithm 1 at code ``x`` with the actions' next codes ``x_next``
        (A, n): f's guesses in :meth:`act`; a diagnostic may pass h of the true next views."""
        state = self.visit(state, x)
        p = self.potentials(params, state, x_next)
        d = self.goal_distance(params, state, x)  # once a step: the STOP test and the scan's
        action, state = self.decide(state, d, p, free_actions, self.settings(params).stop_threshold)
        if self.config.scan_threshold > 0:
            action, state = self.scan(state, d, action)
        return action, state


@struct.dataclass
class _Loop:
    t: jax.Array  # () int32
    env: Any  # world states (E, ...)
    agent: Any  # agent states (E, ...)
    done: jax.Array  # (E,) bool
    success: jax.Array  # (E,) bool
    soft: jax.Array  # (E,) bool
    path: jax.Array  # (E,) float32
    steps: jax.Array  # (E,) int32


def init_agents(agent, params, goal_obs, key):
    """(the agents' states, the world's key) of :func:`evaluate`'s episodes from their goal
    images ``goal_obs`` (E, ...) and the evaluation key: the one split of ``key`` that
    :func:`evaluate` and any replay of its episodes share."""
    k_agent, k_world = jax.random.split(key)
    keys = jax.random.split(k_agent, jax.tree.leaves(goal_obs)[0].shape[0])
    return jax.vmap(agent.init, in_axes=(None, 0, 0))(params, goal_obs, keys), k_world


def _start(world, world_params, agent, params, starts, goals, key):
    """(loop state, the world's key, goal images) of :func:`evaluate`'s episodes at step 0."""
    num = jax.tree.leaves(starts)[0].shape[0]
    env = jax.vmap(world.reset_to, in_axes=(0, None))(starts, world_params)
    goal_obs = jax.vmap(world.goal_observation, in_axes=(0, None))(goals, world_params)
    agent_state, k_world = init_agents(agent, params, goal_obs, key)
    soft0 = jax.vmap(world.at_goal, in_axes=(0, 0, None))(env, goals, world_params)
    loop = _Loop(
        t=jnp.int32(0),
        env=env,
        agent=agent_state,
        done=jnp.zeros(num, bool),
        success=jnp.zeros(num, bool),
        soft=soft0,
        path=jnp.zeros(num, jnp.float32),
        steps=jnp.zeros(num, jnp.int32),
    )
    return loop, k_world, goal_obs


def _step(world, world_params, agent, params, goals, k_world, oracle_stop, s: _Loop):
    """(next loop state, actions, observations) of one step of every episode; an episode that
    has ended keeps its state."""
    num = s.done.shape[0]
    at_goal = jax.vmap(world.at_goal, in_axes=(0, 0, None))
    obs = jax.vmap(world.observe, in_axes=(0, None))(s.env, world_params)
    free = jax.vmap(world.free_actions, in_axes=(0, None))(s.env, world_params)
    action, agent_next = jax.vmap(agent.act, in_axes=(None, 0, 0, 0))(params, s.agent, obs, free)
    here = at_goal(s.env, goals, world_params)
    if oracle_stop:
        action = jnp.where(here, jnp.int32(world.stop_action), action)
    stop = action == world.stop_action
    step_keys = jax.random.split(jax.random.fold_in(k_world, s.t), num)
    env_next = jax.vmap(world.step, in_axes=(0, 0, 0, None))(step_keys, s.env, action, world_params)
    active = ~s.done
    there = at_goal(env_next, goals, world_params)
    moved = jax.vmap(world.travelled, in_axes=(0, 0, None))(s.env, env_next, world_params)

    def keep(new, old):
        mask = active.reshape(active.shape + (1,) * (new.ndim - 1))
        return jnp.where(mask, new, old)

    s_next = _Loop(
        t=s.t + 1,
        env=jax.tree.map(keep, env_next, s.env),
        agent=jax.tree.map(keep, agent_next, s.agent),
        done=s.done | stop,
        success=s.success | (active & stop & here),
        soft=s.soft | (active & there),
        path=s.path + jnp.where(active, moved, 0.0),
        steps=s.steps + active.astype(jnp.int32),
    )
    return s_next, action, obs


def evaluate(
    world: Any,
    world_params: Any,
    agent: Agent,
    params: Any,
    starts: Any,
    goals: Any,
    key: jax.Array,
    max_steps: int,
    oracle_stop: bool = False,
) -> EpisodeRecord:
    """Runs one episode per (start, goal), all at once; returns their records.

    Args:
      world: the world (static; see the module docstring); ``world_params`` its arrays.
      agent: any agent; ``params`` are its parameters.
      starts, goals: episode starts and goals in the world's own encoding, pytrees with a
        leading episode axis (E, ...).
      key: split into one key per episode for ``agent.init`` (stochastic agents keep theirs
        in their state) and folded with the step count for the world's ``step``.
      max_steps: the step cap; an episode without STOP by then fails.
      oracle_stop: replace the agent's action by STOP whenever the world says the goal is
        reached (the "oracle stopping" of the thesis's Random and GC-BC baselines, Table 4.3).

    Jit this function with ``world``, ``agent`` and ``max_steps`` static (see
    :func:`make_evaluate`).
    """
    loop, k_world, _ = _start(world, world_params, agent, params, starts, goals, key)

    def cond(s: _Loop):
        return (s.t < max_steps) & ~jnp.all(s.done)

    def body(s: _Loop):
        return _step(world, world_params, agent, params, goals, k_world, oracle_stop, s)[0]

    s = jax.lax.while_loop(cond, body, loop)
    return _record(world, world_params, loop.env, goals, s)


def _record(world, world_params, env0, goals, s: _Loop) -> EpisodeRecord:
    geodesic = jax.vmap(world.geodesic, in_axes=(0, 0, None))
    return EpisodeRecord(
        success=s.success,
        soft_success=s.soft,
        path_length=s.path,
        shortest=geodesic(env0, goals, world_params),
        final_distance=geodesic(s.env, goals, world_params),
        collisions=jax.vmap(world.collisions)(s.env),
        steps=s.steps,
        stopped=s.done,
    )


@struct.dataclass
class Trace:
    """:func:`trace`'s episodes step by step (E episodes, T = max_steps).

    Attributes:
      record: what :func:`evaluate` returns for the same episodes.
      pose: (T + 1, E, ...) ``world.pose`` before the first step and after each (ground truth,
        for plots; an ended episode keeps its last pose).
      action: (T, E) int32, the action chosen at each step.
      active: (T, E) bool, whether the episode was still running at that step.
      obs: (T, E, ...) what the agent saw at each step (``keep_obs``; else None).
      goal_obs: (E, ...) the goal images.
      at_goal: (T, E) bool, ``world.at_goal`` when each step began (where a STOP then
        would have succeeded).
      distance: (T, E) float32, ``world.geodesic`` to the goal when each step began.
      moved: (T, E) float32, ``world.travelled`` by each step (0 once the episode ended).
      collisions: (T, E) int32, ``world.collisions`` when each step began.
    """

    record: EpisodeRecord
    pose: jax.Array
    action: jax.Array
    active: jax.Array
    obs: Any
    goal_obs: jax.Array
    at_goal: jax.Array
    distance: jax.Array
    moved: jax.Array
    collisions: jax.Array


def trace(
    world: Any,
    world_params: Any,
    agent: Agent,
    params: Any,
    starts: Any,
    goals: Any,
    key: jax.Array,
    max_steps: int,
    oracle_stop: bool = False,
    keep_obs: bool = False,
) -> Trace:
    """:func:`evaluate`'s episodes (same arguments, keys and outcome) with every step kept,
    for figures: a ``lax.scan`` of ``max_steps`` steps, so it costs what the slowest episode
    would (a few episodes, not a bin of a thousand). ``world`` also needs ``pose(state,
    params)``. Jit with ``world``, ``agent``, ``max_steps``, ``oracle_stop`` and ``keep_obs``
    static."""
    loop, k_world, goal_obs = _start(world, world_params, agent, params, starts, goals, key)
    pose = jax.vmap(world.pose, in_axes=(0, None))
    at_goal = jax.vmap(world.at_goal, in_axes=(0, 0, None))
    geodesic = jax.vmap(world.geodesic, in_axes=(0, 0, None))

    def body(s: _Loop, _):
        active = ~s.done
        s_next, action, obs = _step(
            world, world_params, agent, params, goals, k_world, oracle_stop, s
        )
        kept = obs if keep_obs else None
        when = (
            at_goal(s.env, goals, world_params),
            geodesic(s.env, goals, world_params),
            s_next.path - s.path,
            jax.vmap(world.collisions)(s.env),
        )
        return s_next, (pose(s_next.env, world_params), action, active, kept, when)

    s, (poses, actions, active, obs, when) = jax.lax.scan(body, loop, None, length=max_steps)
    poses = jnp.concatenate([pose(loop.env, world_params)[None], poses])
    record = _record(world, world_params, loop.env, goals, s)
    return Trace(record, poses, actions, active, obs, goal_obs, *when)


#: :func:`trace` jitted, its world, agent, step cap and switches static (figures and the stop
#: replay share its compiled programs)
trace_jit = jax.jit(
    trace, static_argnames=("world", "agent", "max_steps", "oracle_stop", "keep_obs")
)


def held_for(test: jax.Array, patience: int) -> jax.Array:
    """(T, E) bool: ``test`` (T, E) has held at this step and the ``patience - 1`` before it, the
    firing of a stop test under ``NavigationConfig.stop_patience`` (for :func:`replay_stop`)."""

    def run(count, now):
        count = jnp.where(now, count + 1, 0)
        return count, count >= patience

    return jax.lax.scan(run, jnp.zeros(test.shape[1:], jnp.int32), test)[1]


def replay_stop(tr: Trace, fires: jax.Array) -> EpisodeRecord:
    """The records :func:`evaluate` gives when the agent calls STOP at the first step where
    ``fires`` (T, E) bool holds, from the trace ``tr`` of the same episodes (same agent
    parameters, keys and step cap) in which it never called STOP.

    Exact when the agent moves the same way until its STOP, whatever the stop test: true of
    :class:`O4AAgent`'s stop threshold, ``stop_on``, ``stop_patience`` and ``goal_reversed``,
    not of a scan (``scan_threshold`` turns the robot). Then one rollout scores any number of
    stop tests: what ``fires`` says at step t is the test on the observation of that step
    (``tr.obs``). The world's STOP must leave the robot where it is (STOP moves nothing).
    Jittable; vmap over a leading settings axis of ``fires``.

    Raises:
      ValueError: the trace has an episode that stopped (a concrete trace only).
    """
    if not isinstance(tr.record.stopped, jax.core.Tracer) and bool(jnp.any(tr.record.stopped)):
        raise ValueError(
            "replay_stop needs a trace in which the agent never called STOP (stop threshold 0, "
            "no oracle STOP); this one stopped in some episodes"
        )
    r = tr.record
    steps = jnp.arange(fires.shape[0])[:, None]
    fires = fires & tr.active
    stopped = jnp.any(fires, axis=0)
    t = jnp.argmax(fires, axis=0)  # the first step that fires (0 where none does)

    before, upto = steps < t[None], steps <= t[None]

    def at(v):
        return jnp.take_along_axis(v, t[None], axis=0)[0]

    return EpisodeRecord(
        success=stopped & at(tr.at_goal),
        # the goal region was entered by the step that stops (the STOP itself moves nothing)
        soft_success=jnp.where(stopped, jnp.any(tr.at_goal & upto, axis=0), r.soft_success),
        path_length=jnp.where(stopped, jnp.sum(tr.moved * before, axis=0), r.path_length),
        shortest=r.shortest,
        final_distance=jnp.where(stopped, at(tr.distance), r.final_distance),
        collisions=jnp.where(stopped, at(tr.collisions), r.collisions),
        steps=jnp.where(stopped, t + 1, r.steps).astype(r.steps.dtype),
        stopped=stopped,
    )


def make_evaluate(
    world: Any,
    agent: Agent,
    max_steps: int,
    mesh: jax.sharding.Mesh | None = None,
    oracle_stop: bool = False,
):
    """``jit(evaluate)`` for one world and agent: ``(world_params, params, starts, goals, key)
    -> records``.

    With a ``mesh`` the episode axis is split over its devices (the number of episodes must be
    a multiple of the device count); the world's and the agent's parameters are replicated.
    """

    def run(world_params, params, starts, goals, key):
        return evaluate(
            world, world_params, agent, params, starts, goals, key, max_steps, oracle_stop
        )

    if mesh is None:
        return jax.jit(run)
    rep, batch = shard_lib.replicated(mesh), shard_lib.batch_sharded(mesh)
    jitted = jax.jit(run, in_shardings=(rep, rep, batch, batch, rep), out_shardings=batch)

    def sharded(world_params, params, starts, goals, key):
        num = jax.tree.leaves(starts)[0].shape[0]
        shard_lib.check_divisible(num, mesh, "the number of episodes")
        return jitted(world_params, params, starts, goals, key)

    return sharded
