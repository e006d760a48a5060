"""Algorithm 1's free settings on a trained indoor run: O4A's rows per navigation SPEC.

Algorithm 1 has three numbers the networks do not set: the repulsor radius m_r, the STOP
threshold on d_h and the visited buffer |B| (Table 4.2: 2.5, 3.5 and 500 in the units of its
m- 10). Their right values depend on the scale of h's codes, so a run trained with other margins
needs its own. For the run exported in ``--out`` (``o4a indoor-nav ... --stage all`` or
``heads``, same preset and ``--set``) this evaluates O4A with the run's settings and once per
``--nav SPEC``, on the same episodes and keys; nothing trains and no data is regenerated.

The episodes are the baselines' validation episodes (``indoor_o4a.VALIDATION_FOLD``, drawn apart
from the test episodes) unless ``--test-episodes``: a setting chosen here and reported on the
test episodes is not chosen on them. ``--pick`` does that: the setting of best mean validation
SR (then SPL) among those that call their own STOP with O4A's own f (not ``oracle_stop``, not
``rendered``) is evaluated on the test episodes as well, beside Random's, as the baselines' free
values are tuned; so is every ``oracle_stop`` or ``rendered`` SPEC, which chooses nothing: what
the potential reaches on the test episodes whatever the stop test (or f), so a gap between the
splits can be told from the stop test's.

    python -m experiments.indoor_nav_sweep --preset quick --out runs/indoor_quick --seeds 0 \\
        --nav radius=2 radius=2,stop=1.5 oracle_stop=1 --set ...   # the run's own --set

SPEC: comma-separated ``key=value`` of ``radius`` (m_r), ``stop`` (the STOP threshold),
``buffer`` (|B|), ``repulsors`` and ``attractor`` (0 drops the term: the ablations),
``geodesic_stop`` (1: STOP when p+(x, x_goal), in graph steps, is below ``stop``, instead of
d_h: ``NavigationConfig.stop_on``), ``reach_stop`` (1: STOP when the reach head's
1 - sigmoid(r(x, x_goal)) is below ``stop``; the run needs ``o4a.reach.num_steps`` > 0) and
``scan`` and ``scan_steps`` (``NavigationConfig.scan_threshold`` / ``scan_steps``: turn in
place to test every heading for STOP when the stop test's distance is below ``scan``),
``patience`` (``NavigationConfig.stop_patience``: STOP once the test has held at that many
consecutive steps), ``reversed`` (1: ``NavigationConfig.goal_reversed``, the stop test also
against the goal image with its cameras swapped, the goal's place facing the other way),
``rendered`` (1: f replaced by h of the views the simulator renders after each action,
``indoor_oracle.RenderedO4A``: a perfect forward model, everything else the run's; with
``oracle_stop=1`` what h and p+ reach whatever f and the stop test), ``warp`` (a depth D in
metres, 0 off: f replaced by h of the current views warped by each action's camera motion,
``view_warp.WarpAgent`` at depth D: no training, no simulator, so O4A's
own and pickable) and
``oracle_stop`` (1: the simulator ends an episode
within the success distance, as for Random, and O4A's own STOP is never called, its threshold 0
never undercut: what the potential reaches whatever the stop test). Writes
``OUT/nav_sweep.json`` and ``OUT/nav_sweep.md``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax

from experiments import configs
from experiments.baseline_methods import tune
from experiments.indoor_o4a import (
    VALIDATION_FOLD,
    bin_rows,
    evaluate_method,
    load_model,
    scene_inputs,
    warp_config,
)
from experiments.indoor_oracle import (
    RenderedLookahead,
    RenderedO4A,
    oracle_table,
    run_world,
    tool_experiment,
    tool_parser,
    tool_record,
)
from experiments.indoor_rank import parse_spec
from experiments.provenance import git_commit
from o4a_jax import navigate, view_warp
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from sims.indoor import ROTATE_LEFT, STOP

NAV_KEYS = (
    "radius",
    "stop",
    "buffer",
    "repulsors",
    "attractor",
    "geodesic_stop",
    "reach_stop",
    "oracle_stop",
    "scan",
    "scan_steps",
    "patience",
    "reversed",
    "rendered",
    "warp",
)


def nav_settings(
    nav: navigate.NavigationConfig, spec: dict[str, float]
) -> tuple[navigate.NavigationConfig, bool]:
    """(the run's navigation settings with a SPEC's fields replaced, whether the oracle stops)."""
    switches = (  # rendered (and warp's depth) are read by sweep_run: which world and agent
        "repulsors", "attractor", "geodesic_stop", "reach_stop", "oracle_stop", "reversed",
        "rendered",
    )  # fmt: skip
    for key in switches:
        if spec.get(key, 0.0) not in (0.0, 1.0):
            raise ValueError(f"--nav {key} is a switch: 0 or 1, got {spec[key]}")
    if spec.get("buffer", 1.0) < 1 or spec.get("buffer", 1.0) != int(spec.get("buffer", 1.0)):
        raise ValueError(f"--nav buffer must be a whole number >= 1, got {spec['buffer']}")
    if spec.get("radius", 1.0) <= 0:
        raise ValueError(f"--nav radius must be > 0, got {spec['radius']}")
    if spec.get("warp", 0.0) < 0:
        raise ValueError(f"--nav warp is a depth in metres (0: off), got {spec['warp']}")
    if spec.get("warp") and spec.get("rendered"):
        raise ValueError("--nav warp= and rendered=1 are two forward models: pick one")
    if spec.get("geodesic_stop") and spec.get("reach_stop"):
        raise ValueError("--nav geodesic_stop=1 and reach_stop=1 are two stop tests: pick one")
    stop_on = nav.stop_on
    for key, test in (("geodesic_stop", "geodesic"), ("reach_stop", "reach")):
        if key in spec:
            stop_on = test if spec[key] else "local"
    oracle_stop = bool(spec.get("oracle_stop", 0.0))
    if oracle_stop and "stop" in spec:
        raise ValueError("--nav oracle_stop=1 never calls O4A's own STOP: drop its stop=")
    nav = dataclasses.replace(
        nav,
        repulsor_radius=spec.get("radius", nav.repulsor_radius),
        stop_threshold=0.0 if oracle_stop else spec.get("stop", nav.stop_threshold),
        buffer_size=int(spec.get("buffer", nav.buffer_size)),
        use_repulsors=bool(spec.get("repulsors", nav.use_repulsors)),
        use_attractor=bool(spec.get("attractor", nav.use_attractor)),
        stop_on=stop_on,
        scan_threshold=spec.get("scan", nav.scan_threshold),
        scan_steps=int(spec.get("scan_steps", nav.scan_steps)),
        stop_patience=int(spec.get("patience", nav.stop_patience)),
        goal_reversed=bool(spec.get("reversed", nav.goal_reversed)),
    )
    return nav, oracle_stop


def method_name(spec: str) -> str:
    """The rows' method of a SPEC: ``o4a[SPEC]``, or ``o4a`` for the run's settings (``""``)."""
    return f"o4a[{spec}]" if spec else "o4a"


def sweep_run(
    exp: configs.IndoorNavExperiment,
    out: Path,
    specs: list[str],
    test_episodes: bool = False,
    pick: bool = False,
) -> dict:
    """One seed (``exp.seed``) of the run exported in ``out`` (its ``seed_S`` folder): O4A's
    rows with the run's settings (method ``o4a``), per SPEC (``o4a[SPEC]``) and Random's, each
    row's ``split`` naming its episodes. With ``pick``, the setting of best mean validation SR
    (then SPL; the first of ties) among those that call their own STOP is evaluated on the test
    episodes too (``split`` ``"test"``, beside Random's and every oracle-STOP SPEC's), and
    returned as ``picked``."""
    if pick and test_episodes:
        raise ValueError("--pick chooses on the validation episodes: drop --test-episodes")
    parsed = [(s, parse_spec(s, NAV_KEYS, "--nav")) for s in specs]  # fail before any work
    # tag -> (navigation settings, whether the oracle stops, f's replacement: "" (none),
    # "rendered" (the simulator's next views) or the warp's depth in metres)
    settings = {"": (exp.o4a.navigation, False, "")}
    for s, d in parsed:
        forward = "rendered" if d.get("rendered") else d.get("warp", 0.0) or ""
        settings[s] = (*nav_settings(exp.o4a.navigation, d), forward)
    exported = out / "model"
    if not (exported / "model.json").is_file():
        raise FileNotFoundError(
            f"{exported}/model.json: no exported run here; train it first with "
            "`o4a indoor-nav --stage all` (or heads) and the same preset and --set"
        )
    _, _, names, world, params = run_world(exp)
    model = load_model(exported, exp.o4a, names, scene_inputs(exp.scene))
    k_eval = jax.random.split(jax.random.key(exp.seed), 3)[2]  # the run's evaluation key
    timings = {}
    evaluators = {}  # settings that differ only in m_r and the stop threshold share a compile

    def evaluator(nav: navigate.NavigationConfig, oracle_stop: bool, forward: str | float):
        shape = dataclasses.replace(nav, repulsor_radius=0.0, stop_threshold=0.0)
        if (shape, oracle_stop, forward) not in evaluators:
            agent = model.agent(navigation=shape, stop_action=STOP, scan_action=ROTATE_LEFT)
            sim = world
            if forward == "rendered":  # a perfect forward model: h of the views after each action
                sim, agent = RenderedLookahead(world), RenderedO4A(agent)
            elif forward:  # the current views warped by each action's camera motion
                agent = view_warp.WarpAgent(agent, warp_config(world, params, forward))
            evaluators[shape, oracle_stop, forward] = navigate.make_evaluate(
                sim, agent, exp.max_steps, oracle_stop=oracle_stop
            )
        return evaluators[shape, oracle_stop, forward]

    def rows_of(tag: str | None, split: str) -> list[dict]:  # tag None: Random
        key = k_eval if split == "test" else jax.random.fold_in(k_eval, VALIDATION_FOLD)
        t0 = time.perf_counter()
        if tag is None:  # for scale: Random, oracle STOP, the same episodes
            method, rows = "random", evaluate_method("random", None, world, params, names, exp, key)
        else:
            method, (nav, oracle_stop, forward) = method_name(tag), settings[tag]
            values = navigate.NavigationSettings.of(nav)

            def params_for(name):
                return model.agent_params(name).replace(settings=values)

            evaluate = evaluator(nav, oracle_stop, forward)
            rows = bin_rows(method, evaluate, params_for, world, params, names, exp, key)
        timings[f"eval_{method}_{split}_s"] = time.perf_counter() - t0
        return [dict(r, split=split) for r in rows]

    split = "test" if test_episodes else "validation"
    rows = [r for tag in [*settings, None] for r in rows_of(tag, split)]
    picked = None
    if pick:
        # a bound calls no STOP of its own, or reads the simulator's views: not O4A's to pick
        bounds = [t for t, (_, stop, forward) in settings.items() if stop or forward == "rendered"]
        own_stop = [{"spec": t} for t in settings if t not in bounds]
        chosen, _ = tune(
            own_stop, lambda v: [r for r in rows if r["method"] == method_name(v["spec"])], "val"
        )
        picked = chosen["spec"]
        rows += [r for tag in [picked, *bounds, None] for r in rows_of(tag, "test")]
    return {"rows": rows, "timings_s": timings, "picked": picked}


def main(argv: list[str] | None = None) -> int:
    p = tool_parser(__doc__)
    p.add_argument("--episodes", type=int, help="episodes per bin per scene (preset's default)")
    p.add_argument("--nav", nargs="+", default=[], metavar="SPEC", help="settings (see top)")
    p.add_argument(
        "--test-episodes", action="store_true", help="the test episodes, not the validation ones"
    )
    p.add_argument(
        "--pick",
        action="store_true",
        help="evaluate the best validation setting (own STOP) on the test episodes too",
    )
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    exp = tool_experiment(args)
    if args.episodes is not None:
        exp = dataclasses.replace(exp, episodes=args.episodes)
    rows, timings, picked = [], {}, {}
    commit = git_commit()
    for seed in args.seeds:
        result = sweep_run(
            dataclasses.replace(exp, seed=seed),
            args.out / f"seed_{seed}",
            args.nav,
            args.test_episodes,
            args.pick,
        )
        rows += result["rows"]
        timings[f"seed_{seed}"] = result["timings_s"]
        picked[f"seed_{seed}"] = result["picked"]
    episodes = "test" if args.test_episodes else "validation"
    record = tool_record(
        "indoor_nav_sweep", argv, args, commit, rows=rows, timings=timings, episodes=episodes,
        picked=picked if args.pick else None,
    )  # fmt: skip
    command = record["command"]
    write_json_atomic(args.out / "nav_sweep.json", record)
    bins = [b for b, _, _ in exp.bins]
    text = (
        f"# O4A per navigation setting ({args.preset} preset)\n\n"
        f"`{command}` at commit {commit}, {record['device']} ({record['cpu']}).\n\n"
        "`o4a`: the run's settings; `o4a[SPEC]`: with SPEC's fields replaced (see "
        "`experiments/indoor_nav_sweep.py`); `random`: Random with the oracle's STOP, for scale. "
        "Same model, episodes and keys.\n\n"
        f"{episodes.capitalize()} episodes:\n\n"
        + oracle_table([r for r in rows if r["split"] == episodes], bins)
    )
    if args.pick:
        chosen = ", ".join(f"{k}: `{v or 'the run'}`" for k, v in picked.items())
        text += (
            "\nTest episodes, the setting of best mean validation SR (then SPL) among those "
            f"calling their own STOP ({chosen}), and the oracle-STOP settings:\n\n"
            + oracle_table([r for r in rows if r["split"] == "test"], bins)
        )
    write_text_atomic(args.out / "nav_sweep.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
