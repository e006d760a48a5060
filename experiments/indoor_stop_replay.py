"""O4A's STOP replayed: every stop setting of ``--stop`` scored on one rollout per bin.

Algorithm 1 moves the same way whatever its stop test until the test first fires: the STOP
threshold, the test itself (d_h, p+ or the reach head), ``stop_patience`` and ``goal_reversed``
change nothing before that step. So an episode in which O4A never calls STOP holds the outcome
of every such setting: it stops at the first step where the setting's test holds (for
``patience`` steps in a row), a success when the robot is then within the success distance
(``navigate.replay_stop``; exact, ``tests/test_navigate.py``). For the run exported in ``--out``
(``o4a indoor-nav ... --stage all`` or ``heads``, same preset and ``--set``) this rolls O4A out
once per bin with the run's motion settings, ``--nav`` replacing m_r (``radius``), |B|
(``buffer``), dropping a term (``repulsors``, ``attractor``) or f's guesses (``warp=D``: the
warp agent, ``view_warp.WarpAgent`` at depth D, as ``o4a_warp``), its own STOP never called, keeps
every step's images, and scores each ``--stop SPEC`` on them; one rollout instead of one per
setting, which is what a sweep of stop tests costs with ``experiments.indoor_nav_sweep`` (whose
rows for the same settings these equal). A scan (``scan_threshold``) turns the robot, so it is
not replayable: sweep it with ``indoor_nav_sweep``.

SPEC: comma-separated ``key=value`` of ``stop`` (the threshold), ``patience``, ``geodesic_stop``
/ ``reach_stop`` (1: the test reads p+ / the reach head instead of d_h) and ``reversed`` (1: also
against the goal image with its cameras swapped), as ``indoor_nav_sweep``'s ``--nav``. Rows
``o4a[SPEC]`` (``o4a`` for the run's own stop settings), ``oracle``: the simulator's STOP on the
same trajectories (their first step inside the success distance: what any stop test reaches
here), and ``random`` (Random with the oracle's STOP, as in Table 4.3, for scale). Beside
them, the run's own stop test profiled on the same steps (``stop_profile``): quantiles of its
distance inside the success distance by the heading's difference from the goal's, and outside
it by the geodesic distance to the goal, which shows where no threshold separates the two. The
episodes are the validation episodes unless ``--test-episodes``. Every image of a bin is kept
(episodes x max_steps observations; the tool refuses more than ``--max-gb``): a tool for the
CPU presets, or for ``--episodes`` a bin on the paper preset.

    python -m experiments.indoor_stop_replay --preset quick --out runs/indoor_quick --seeds 0 \\
        --stop stop=3 stop=3.5,patience=2 stop=3.5,reversed=1 --set ...   # the run's --set

Writes ``OUT/stop_replay.json`` and ``OUT/stop_replay.md``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments.indoor_nav_sweep import method_name, nav_settings
from experiments.indoor_o4a import (
    VALIDATION_FOLD,
    bin_episodes,
    evaluate_method,
    load_model,
    scene_inputs,
    warp_config,
)
from experiments.indoor_oracle import (
    oracle_table,
    run_world,
    tool_experiment,
    tool_parser,
    tool_record,
)
from experiments.indoor_rank import parse_spec
from experiments.provenance import git_commit
from o4a_jax import metrics, navigate, pipeline, view_warp
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from sims.indoor import ROTATE_LEFT, STOP

PARTIAL = "stop_replay.partial.json"  # in the seed's folder: the rows of the bins done so far
MOTION_KEYS = ("radius", "buffer", "repulsors", "attractor", "warp")
STOP_KEYS = ("stop", "patience", "geodesic_stop", "reach_stop", "reversed")


def stop_distances(agent: navigate.O4AAgent, params, codes, goal_obs, key) -> jax.Array:
    """(T, E) the stop test's distance (``agent.goal_distance``) from every step's code
    ``codes`` (T, E, n) to its episode's goal, the agent's state built as :func:`navigate.evaluate`
    builds it from the goal images (E, ...) and ``key``."""
    states, _ = navigate.init_agents(agent, params, goal_obs, key)
    per_episode = jax.vmap(agent.goal_distance, in_axes=(None, 0, 0))  # (E,) states and codes
    return jax.vmap(per_episode, in_axes=(None, None, 0))(params, states, codes)


def replay_rows(
    tr: navigate.Trace,
    codes: np.ndarray,
    settings: dict[str, navigate.NavigationConfig],
    model: pipeline.O4AModel,
    params: navigate.O4AParams,
    key: jax.Array,
) -> tuple[dict[str, dict], np.ndarray]:
    """(method -> metrics of every stop setting (``o4a[SPEC]``) and of the oracle's STOP on
    one bin's never-stopping trace ``tr`` and its codes (T, E, n), (T, E) the run's own stop
    test's distance (the ``""`` setting's))."""
    out = {"oracle": metrics.summarize(navigate.replay_stop(tr, tr.at_goal))}
    distances = {}  # settings that differ only in threshold and patience share a distance
    for tag, nav in settings.items():
        test = (nav.stop_on, nav.goal_reversed)
        if test not in distances:
            agent = model.agent(navigation=nav, stop_action=STOP, scan_action=ROTATE_LEFT)
            distances[test] = stop_distances(agent, params, jnp.asarray(codes), tr.goal_obs, key)
        fires = navigate.held_for(distances[test] < nav.stop_threshold, nav.stop_patience)
        out[method_name(tag)] = metrics.summarize(navigate.replay_stop(tr, fires))
    base = settings[""]
    return out, np.asarray(distances[(base.stop_on, base.goal_reversed)])


HEADING_EDGES = (0.0, 15.0, 45.0, 90.0, 135.0, 180.0)  # degrees, inside the success distance
GEODESIC_EDGES = (1.0, 2.0, 3.0, 5.0, np.inf)  # metres, outside it
PROFILE_QUANTILES = (0.01, 0.05, 0.1, 0.5)
PROFILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in PROFILE_QUANTILES)  # the rows' fields


def profile_classes(tr: navigate.Trace, goal_yaw: np.ndarray) -> np.ndarray:
    """(T, E) int: each active step's class for :func:`stop_profile` (-1: inactive or beyond
    every edge). First inside the success distance (``tr.at_goal``), by the heading's
    absolute difference from the goal's (``HEADING_EDGES``: 0..4); then outside it, by the
    geodesic distance to the goal (``GEODESIC_EDGES``; a step inside 1 m but outside the success
    distance falls in no class)."""
    yaw = np.asarray(tr.pose)[:-1, :, 2]  # the pose each step's code was seen at
    diff = np.degrees(np.abs((yaw - goal_yaw[None] + np.pi) % (2 * np.pi) - np.pi))
    at = np.asarray(tr.at_goal)
    num_heading = len(HEADING_EDGES) - 1
    heading = np.clip(np.searchsorted(HEADING_EDGES, diff, side="right") - 1, 0, num_heading - 1)
    far = np.searchsorted(GEODESIC_EDGES, np.asarray(tr.distance), side="right") - 1
    far = np.where((far >= 0) & (far < len(GEODESIC_EDGES) - 1), num_heading + far, -1)
    return np.where(np.asarray(tr.active), np.where(at, heading, far), -1)


def profile_labels() -> list[str]:
    """:func:`profile_classes`'s classes, in order."""
    head = HEADING_EDGES
    pairs = zip(head[:-1], head[1:], strict=True)
    inside = [f"at goal, heading off {a:.0f}-{b:.0f} deg" for a, b in pairs]
    geo = GEODESIC_EDGES
    outside = [f"{a:g}-{b:g} m from goal" for a, b in zip(geo[:-1], geo[1:], strict=True)]
    return inside + [o.replace("-inf m", "+ m") for o in outside]


def stop_profile(distances: list[np.ndarray], classes: list[np.ndarray]) -> list[dict]:
    """Rows (class, steps, episodes, quantiles of the stop test's distance) over every bin's
    ``distances`` and ``classes`` (T, E) (:func:`profile_classes`), steps pooled (a robot that
    stays where it is, blocked by a wall, repeats its step: ``episodes`` counts the episodes
    with a step in the class)."""
    d = np.concatenate([x.ravel() for x in distances])
    c = np.concatenate([x.ravel() for x in classes])
    rows = []
    for i, label in enumerate(profile_labels()):
        mine = d[c == i]
        episodes = sum(int(np.any(x == i, axis=0).sum()) for x in classes)
        row = {"class": label, "steps": int(mine.size), "episodes": episodes}
        for q, name in zip(PROFILE_QUANTILES, PROFILE_KEYS, strict=True):
            row[name] = float(np.quantile(mine, q)) if mine.size else None
        rows.append(row)
    return rows


def profile_table(profile: list[dict]) -> str:
    """Markdown of :func:`stop_profile`'s rows."""
    qs = PROFILE_KEYS
    head = "| steps where | steps | episodes | " + " | ".join(qs) + " |"
    lines = [head, "|---|---:|---:|" + "---:|" * len(qs)]
    for r in profile:
        cells = ["–" if r[q] is None else f"{r[q]:.2f}" for q in qs]
        lines.append(
            f"| {r['class']} | {r['steps']:,} | {r['episodes']:,} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines) + "\n"


def replay_run(
    exp, out: Path, motion: str, stops: list[str], test_episodes: bool, max_gb: float
) -> dict:
    """One seed (``exp.seed``) of the run exported in ``out`` (its ``seed_S`` folder): rows
    (scene, difficulty) of every stop setting, the oracle's STOP and Random."""
    motion_spec = parse_spec(motion, MOTION_KEYS, "--nav") if motion else {}
    parsed = [(s, parse_spec(s, STOP_KEYS, "--stop")) for s in stops]  # fail before any work
    base, _ = nav_settings(exp.o4a.navigation, motion_spec)
    if base.scan_threshold > 0:
        raise ValueError(
            "the run's navigation scans (scan_threshold > 0), which turns the robot: its "
            "trajectories depend on the stop test, so they cannot be replayed; use "
            "experiments.indoor_nav_sweep"
        )
    settings = {"": base}
    settings.update({s: nav_settings(base, spec)[0] for s, spec in parsed})
    mover = dataclasses.replace(base, stop_threshold=0.0, stop_patience=1)  # never STOP
    exported = out / "model"
    if not (exported / "model.json").is_file():
        raise FileNotFoundError(
            f"{exported}/model.json: no exported run here; train it first with "
            "`o4a indoor-nav --stage all` (or heads) and the same preset and --set"
        )
    _, _, names, world, params = run_world(exp)
    model = load_model(exported, exp.o4a, names, scene_inputs(exp.scene))
    if any(nav.stop_on == "reach" for nav in settings.values()) and model.reach is None:
        raise ValueError("--stop reach_stop=1 needs the run's reach head: o4a.reach.num_steps > 0")
    image = exp.world.image
    gb = exp.episodes * exp.max_steps * len(exp.world.cameras) * image.height * image.width * 3e-9
    if gb > max_gb:
        raise ValueError(
            f"one bin's images take {gb:.1f} GB ({exp.episodes} episodes x {exp.max_steps} "
            f"steps), over --max-gb {max_gb}: pass fewer --episodes"
        )
    agent = model.agent(navigation=mover, stop_action=STOP, scan_action=ROTATE_LEFT)
    mover_agent = agent  # what moves the robot: O4A, or the warp agent on its codes
    if motion_spec.get("warp"):
        mover_agent = view_warp.WarpAgent(agent, warp_config(world, params, motion_spec["warp"]))
    backbone = model.networks()[0]
    k_eval = jax.random.split(jax.random.key(exp.seed), 3)[2]  # the run's evaluation key
    split = "test" if test_episodes else "validation"
    key = k_eval if test_episodes else jax.random.fold_in(k_eval, VALIDATION_FOLD)
    rows, timings = [], {"rollout_s": 0.0, "replay_s": 0.0}
    own, classes = [], []  # the run's own stop test's distances and their steps' classes
    for s, name in enumerate(names):
        agent_params = model.agent_params(name).replace(
            settings=navigate.NavigationSettings.of(mover)
        )
        for difficulty, starts, goals, k in bin_episodes(world, params, exp, s, key):
            t0 = time.perf_counter()
            tr = jax.device_get(
                navigate.trace_jit(
                    world=world,
                    world_params=params,
                    agent=mover_agent,
                    params=agent_params,
                    starts=starts,
                    goals=goals,
                    key=k,
                    max_steps=exp.max_steps,
                    keep_obs=True,
                )
            )
            obs = np.asarray(tr.obs)
            flat = obs.reshape(-1, *obs.shape[2:])
            codes = pipeline.encode(backbone, model.backbone, flat, exp.o4a.encode_batch)
            t1 = time.perf_counter()
            timings["rollout_s"] += t1 - t0
            tr = tr.replace(obs=None)
            found, distance = replay_rows(
                tr, codes.reshape(*obs.shape[:2], -1), settings, model, agent_params, k
            )
            own.append(distance)
            classes.append(profile_classes(tr, np.asarray(goals.yaw)))  # the goal images' yaw
            timings["replay_s"] += time.perf_counter() - t1
            for method, m in found.items():
                rows.append(
                    dict(m, method=method, scene=name, difficulty=difficulty, seed=exp.seed,
                         split=split)
                )  # fmt: skip
            # a call cut short (a device job's time limit) still leaves the bins done so far
            write_json_atomic(out / PARTIAL, {"rows": rows, "timings_s": timings})
            print(
                f"seed {exp.seed} {name} {difficulty}: {time.perf_counter() - t0:.1f} s "
                f"({len(starts.pose)} episodes)",
                flush=True,
            )
    t0 = time.perf_counter()
    random_rows = evaluate_method("random", None, world, params, names, exp, key)
    timings["eval_random_s"] = time.perf_counter() - t0
    rows += [dict(r, split=split) for r in random_rows]
    return {"rows": rows, "timings_s": timings, "profile": stop_profile(own, classes)}


def main(argv: list[str] | None = None) -> int:
    p = tool_parser(__doc__)
    p.add_argument("--episodes", type=int, help="episodes per bin per scene (preset's default)")
    p.add_argument("--nav", default="", metavar="SPEC", help="motion settings (see top)")
    p.add_argument("--stop", nargs="+", default=[], metavar="SPEC", help="stop settings (see top)")
    p.add_argument(
        "--test-episodes", action="store_true", help="the test episodes, not the validation ones"
    )
    p.add_argument("--max-gb", type=float, default=4.0, help="refuse bins whose images take more")
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    exp = tool_experiment(args)
    if args.episodes is not None:
        exp = dataclasses.replace(exp, episodes=args.episodes)
    rows, timings, profiles = [], {}, {}
    commit = git_commit()
    for seed in args.seeds:
        result = replay_run(
            dataclasses.replace(exp, seed=seed),
            args.out / f"seed_{seed}",
            args.nav,
            args.stop,
            args.test_episodes,
            args.max_gb,
        )
        rows += result["rows"]
        timings[f"seed_{seed}"] = result["timings_s"]
        profiles[f"seed_{seed}"] = result["profile"]
    episodes = "test" if args.test_episodes else "validation"
    record = tool_record(
        "indoor_stop_replay",
        argv,
        args,
        commit,
        rows=rows,
        timings=timings,
        episodes=episodes,
        profile=profiles,
    )
    command = record["command"]
    write_json_atomic(args.out / "stop_replay.json", record)
    bins = [b for b, _, _ in exp.bins]
    text = (
        f"# O4A's stop tests replayed ({args.preset} preset)\n\n"
        f"`{command}` at commit {commit}, {record['device']} ({record['cpu']}).\n\n"
        "One rollout a bin in which O4A never calls STOP; `o4a[SPEC]`: the run's stop settings "
        "with SPEC's replaced, stopping at the first step its test fires (see "
        "`experiments/indoor_stop_replay.py`); `oracle`: the simulator's STOP on the same "
        "trajectories; `random`: Random with the oracle's STOP, for scale.\n\n"
        f"{episodes.capitalize()} episodes:\n\n" + oracle_table(rows, bins)
    )
    for seed, profile in profiles.items():
        text += (
            f"\nThe run's own stop test's distance on these steps ({seed}, every bin; the "
            "heading's difference from the goal's inside the success distance, the geodesic "
            "distance outside it):\n\n" + profile_table(profile)
        )
    write_text_atomic(args.out / "stop_replay.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
