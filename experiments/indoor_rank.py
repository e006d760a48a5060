"""One-step action agreement: which link of O4A's potential picks the right move, state by state.

Algorithm 1 moves by comparing the potential of each action's next state. For a trained run in
``--out`` (``o4a indoor-nav ... --stage all``, same preset and ``--set``), this takes
``--samples`` exploration states a scene and a goal vertex each (a random vertex of the oracle
graph's lookup table, ``indoor_oracle.lookup_params``), renders the state after every move
(FORWARD, ROTATE_LEFT, ROTATE_RIGHT) and asks each scorer which move it prefers:

- the reference: the oracle table's d_G from the vertex nearest the true next pose
  (``PoseFeatures``) to the goal: the choice of ``pose_graph_descent``, which navigates;
- ``table_h_rendered``: the same table, localised by h's codes of the rendered next views
  (``code_graph_descent``'s choice); ``table_f``: by h's codes of f's guesses
  (``f_graph_descent``);
- ``p+{tag}_h_rendered`` / ``p+{tag}_vertex`` / ``p+{tag}_f``: a p+ on h's codes of the rendered
  next views, on the codes of the graph vertices nearest the true next poses (p+'s own training
  inputs) and on f's guesses (O4A's own choice); tag ``""`` is the run's p+ (fitted to the learned
  graph), ``_oracle`` the run's settings refitted to the oracle graph, and every ``--p-plus SPEC``
  one more refit to the oracle graph;
- ``p+_oracle_pose_true_pose``: the run's p+ settings fitted to the oracle graph over the true
  poses' features (``PoseFeatures``) instead of h's codes, scored on the true next poses: what
  p+ orders when its input is smooth in the pose.

Beside the moves, the stop test Algorithm 1 ends an episode with (``stop_*`` columns,
:func:`stop_probe`): whether d_h or a p+ below some threshold tells a goal within the success
distance from one a few metres off.

A scorer agrees on a state when its move's reference value is the least of the three; the rows
count states whose moves differ in reference value, and ``chance`` is what a uniformly random
move gets. No rollout, so minutes on CPU for the quick preset: a quick test of a change to h, f
or p+ before the oracle rows' rollouts.

    python -m experiments.indoor_rank --preset quick --out runs/indoor_quick --seeds 0 \\
        --p-plus edge_weight=10 steps=20000,edge_weight=10 --set ...   # the run's own --set

SPEC: comma-separated ``key=value`` of ``edge_weight``, ``input_noise``, ``batch`` (p+'s
GeodesicConfig), ``steps`` (its fit), ``width`` and ``depth`` (its hidden layers). Each
``--f SPEC`` refits f (from the run's f key, on the run's own training edges: its learned
graphs, edge set and worlds) and adds its ``table_f[SPEC]`` and ``p+..._f[SPEC]`` scorers: keys
``retrieval``, ``temperature``, ``negatives`` (``train.RetrievalConfig``), ``batch``, ``steps``,
``width``, ``depth``. Writes
``OUT/rank.json`` and ``OUT/rank.md``; the refits' checkpoints under
``OUT/seed_S/checkpoints/geodesic_oracle[_SPEC]`` (resumed).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from experiments import indoor_oracle as orc
from experiments import indoor_probe as probe
from experiments.provenance import git_commit
from o4a_jax import pipeline
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from o4a_jax.nets.heads import make_forward_dynamics, make_geodesic_regressor

MOVES = (1, 2, 3)  # FORWARD, ROTATE_LEFT, ROTATE_RIGHT
POSE_TAG = "_oracle_pose"  # p+ fitted to the oracle graph over the true poses' features
POSE_DIM = 4  # (x, y, s cos theta, s sin theta)
STOP_PROBE_M = 3.0  # the stop probe's goals lie within this distance (x, y) of their state
STOP_PROBE_ALIGNED = np.pi / 4  # a near goal is "aligned" when headed within this of the state
SPEC_KEYS = ("edge_weight", "input_noise", "batch", "steps", "width", "depth")
F_SPEC_KEYS = ("retrieval", "temperature", "negatives", "batch", "steps", "width", "depth")


def parse_spec(spec: str, keys: tuple[str, ...] = SPEC_KEYS, flag: str = "--p-plus") -> dict:
    """``"edge_weight=10,steps=20000"`` -> {"edge_weight": 10.0, "steps": 20000.0}."""
    out = {}
    for item in spec.split(","):
        key, sep, value = item.partition("=")
        if not sep or key not in keys:
            raise ValueError(f"bad {flag} item {item!r} in {spec!r}: use KEY=VALUE, KEY of {keys}")
        try:
            out[key] = float(value)
        except ValueError:
            raise ValueError(f"bad {flag} value {value!r} for {key} in {spec!r}") from None
    return out


def f_spec_config(o4a: pipeline.O4AConfig, spec: dict[str, float]) -> pipeline.O4AConfig:
    """The run's O4A settings with a --f spec's f fields replaced."""
    r = o4a.dynamics_retrieval
    retrieval = dataclasses.replace(
        r,
        weight=spec.get("retrieval", r.weight),
        temperature=spec.get("temperature", r.temperature),
        negatives=int(spec.get("negatives", r.negatives)),
    )
    hidden = o4a.heads.dynamics_hidden
    width, depth = int(spec.get("width", hidden[0])), int(spec.get("depth", len(hidden)))
    steps = int(spec.get("steps", o4a.dynamics_fit.num_steps))
    return dataclasses.replace(
        o4a,
        dynamics_retrieval=retrieval,
        dynamics_batch_size=int(spec.get("batch", o4a.dynamics_batch_size)),
        dynamics_fit=dataclasses.replace(o4a.dynamics_fit, num_steps=steps, eval_every=0),
        heads=dataclasses.replace(o4a.heads, dynamics_hidden=(width,) * depth),
    )


def refit_dynamics(cfg, num_actions: int, edges, key, folder: Path, fingerprint: str):
    """f of ``cfg``'s size and objective fitted to ``edges`` (kept at its last step); returns
    (network, params)."""
    dynamics = make_forward_dynamics(cfg.heads, cfg.backbone.code_dim, num_actions)
    pipeline.check_stage_inputs(
        folder,
        pipeline.inputs_fingerprint(
            graph=fingerprint,
            retrieval=dataclasses.asdict(cfg.dynamics_retrieval),
            batch=cfg.dynamics_batch_size,
            hidden=cfg.heads.dynamics_hidden,
        ),
    )
    result = pipeline.fit_dynamics(cfg, edges, num_actions, key, folder, name="dynamics_refit")
    return dynamics, result.state.params


def spec_config(o4a: pipeline.O4AConfig, spec: dict[str, float]) -> pipeline.O4AConfig:
    """The run's O4A settings with a --p-plus spec's p+ fields replaced."""
    geo = o4a.geodesic
    geo = dataclasses.replace(
        geo,
        edge_weight=spec.get("edge_weight", geo.edge_weight),
        input_noise=spec.get("input_noise", geo.input_noise),
        batch_size=int(spec.get("batch", geo.batch_size)),
    )
    hidden = o4a.heads.geodesic_hidden
    width = int(spec.get("width", hidden[0]))
    depth = int(spec.get("depth", len(hidden)))
    fit = dataclasses.replace(
        o4a.geodesic_fit, num_steps=int(spec.get("steps", o4a.geodesic_fit.num_steps))
    )
    return dataclasses.replace(
        o4a,
        geodesic=geo,
        geodesic_fit=fit,
        heads=dataclasses.replace(o4a.heads, geodesic_hidden=(width,) * depth),
    )


def nearest(codes: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Index of the row of ``codes`` (V, n) nearest each ``x`` (..., n)."""
    return np.argmin(np.sum(np.square(codes), -1) - 2.0 * x @ codes.T, axis=-1)


def agreement(reference: np.ndarray, scores: np.ndarray) -> tuple[float, float]:
    """(share of informative states whose least-``scores`` move has the least reference value,
    what a random move gets there); both (N, M)."""
    best = reference.min(1)
    informative = reference.max(1) > best
    pick = reference[np.arange(len(scores)), np.argmin(scores, 1)] <= best
    chance = (reference <= best[:, None]).mean(1)
    return float(pick[informative].mean()), float(chance[informative].mean())


def scene_row(
    exp, w, name, graph, world, params, dataset, model, p_plus, fs, samples, reach=None
) -> dict:
    """One scene's agreements; ``p_plus``: tag -> (jitted batched regressor apply, that scene's
    params); ``fs``: tag -> f (``indoor_probe.dynamics_fn``); ``reach``: (jitted batched r,
    its params) or None."""
    backbone = model.networks()[0]
    sel = np.flatnonzero(dataset.world == w)
    table = orc.lookup_params(graph, np.random.default_rng([exp.seed, w, 5]))
    kept_codes, table = np.asarray(table["codes"]), np.asarray(table["table"])
    pose_features = np.asarray(orc.PoseFeatures().apply(None, jnp.asarray(dataset.pose[sel])))
    kept_pose = pose_features[nearest(graph.codes, kept_codes)]  # the kept vertices' poses
    rng = np.random.default_rng([exp.seed, w, 9])
    src = rng.choice(sel.size, min(samples, sel.size), replace=False)
    goal = rng.integers(0, len(kept_codes), src.size)
    pose_next, views = orc.after_actions(world, params, dataset.pose[sel][src], w, MOVES)
    m = len(MOVES)
    vertex_next = nearest(
        kept_pose, np.asarray(orc.PoseFeatures().apply(None, jnp.asarray(pose_next)))
    )
    reference = table[vertex_next, goal[:, None]]
    flat = views.reshape((-1,) + views.shape[2:])
    h_next = pipeline.encode(backbone, model.backbone, flat, model.config.encode_batch)
    h_next = h_next.reshape(src.size, m, -1)
    x, x_goal = graph.codes[src], kept_codes[goal]
    inputs = {"h_rendered": h_next, "vertex": kept_codes[vertex_next]}
    scores = {"table_h_rendered": table[nearest(kept_codes, h_next), goal[:, None]]}
    residual = {}
    step = np.median(np.linalg.norm(h_next - x[:, None], axis=-1))
    for tag, f in fs.items():
        f_next = np.stack([np.asarray(f(x, np.full(src.size, a, np.int32))) for a in MOVES], 1)
        inputs[f"f{tag}"] = f_next
        scores[f"table_f{tag}"] = table[nearest(kept_codes, f_next), goal[:, None]]
        residual[f"f{tag}_residual_ratio"] = float(
            np.median(np.linalg.norm(f_next - h_next, axis=-1)) / step
        )
    pose_next = np.asarray(orc.PoseFeatures().apply(None, jnp.asarray(pose_next)))
    for tag, (fn, variables) in p_plus.items():
        pose = tag == POSE_TAG
        goals = jnp.asarray(np.repeat(kept_pose[goal] if pose else x_goal, m, 0))
        for kind, codes in {"true_pose": pose_next}.items() if pose else inputs.items():
            v = fn({"params": variables}, jnp.asarray(codes.reshape(-1, codes.shape[-1])), goals)
            scores[f"p+{tag}_{kind}"] = np.asarray(v).reshape(src.size, m)
    row = {"scene": name, "seed": exp.seed, "states": int(src.size)}
    for key, s in scores.items():
        row[key], row["chance"] = agreement(reference, s)
    stop = stop_probe(exp, w, dataset.pose[sel], graph.codes, pose_features, src, p_plus, reach)
    return {**row, **residual, **stop}


def auc_below(near: np.ndarray, score: np.ndarray) -> float:
    """P(a near pair's ``score`` < a far pair's), ties counting half: how well ``score`` below
    some threshold tells ``near`` pairs (bool) from the rest. 0.5: not at all; 1: perfectly."""
    n_near, n_far = int(near.sum()), int((~near).sum())
    if not n_near or not n_far:
        return float("nan")
    ranks = scipy.stats.rankdata(score)
    return float((ranks[~near].sum() - n_far * (n_far + 1) / 2) / (n_near * n_far))


def stop_probe(exp, w, pose, codes, pose_features, src, p_plus, reach=None) -> dict:
    """How well each stop test tells a goal within the success distance from one farther off:
    for each state of ``src`` a goal sample of the scene drawn uniformly among those within
    ``STOP_PROBE_M`` (x, y), ``near`` when within ``success_distance`` (Euclidean, a lower bound
    of the geodesic the evaluator uses); ``stop_auc_*``: :func:`auc_below` of d_h and of each
    p+ (``p_plus`` as :func:`scene_row`'s); ``stop_tpr_d_h`` / ``stop_fpr_d_h``: the shares of
    near / far pairs whose d_h is below the run's STOP threshold. With ``reach`` ((jitted
    batched r, its params)): ``stop_auc_reach`` of 1 - sigmoid(r) and its ``stop_tpr_reach`` /
    ``stop_fpr_reach`` below the run's threshold if it stops on r, else below 0.5.

    A near goal headed more than ``STOP_PROBE_ALIGNED`` away from its state shows other views
    (two 90-degree cameras leave half the circle unseen), which no image test can place;
    ``stop_aligned_share`` is the share of near goals that are aligned, and each
    ``stop_auc_aligned_*`` / ``stop_tpr_aligned_*`` the same test on the aligned near goals
    against all far ones."""
    rng = np.random.default_rng([exp.seed, w, 11])
    xy = pose[:, :2].astype(np.float32)
    dist = np.linalg.norm(xy[src][:, None] - xy[None], axis=-1)  # (S, N)
    goal = np.array([rng.choice(np.flatnonzero(d < STOP_PROBE_M)) for d in dist])
    near = dist[np.arange(src.size), goal] < exp.world.success_distance
    turn = np.angle(np.exp(1j * (pose[goal, 2] - pose[src, 2]).astype(np.float64)))
    aligned = near & (np.abs(turn) < STOP_PROBE_ALIGNED)
    keep = aligned | ~near  # aligned near goals against every far one
    nav = exp.o4a.navigation
    scores = {"d_h": (np.linalg.norm(codes[src] - codes[goal], axis=-1), nav.stop_threshold)}
    for tag, (fn, variables) in p_plus.items():
        feats = pose_features if tag == POSE_TAG else codes
        v = fn({"params": variables}, jnp.asarray(feats[src]), jnp.asarray(feats[goal]))
        scores[f"p+{tag}"] = (np.asarray(v), None)
    if reach is not None:
        fn, variables = reach
        logit = np.asarray(fn({"params": variables}, jnp.asarray(codes[src]), codes[goal]))
        far_odds = 1.0 / (1.0 + np.exp(logit[:, 0]))  # 1 - sigmoid
        scores["reach"] = (far_odds, nav.stop_threshold if nav.stop_on == "reach" else 0.5)
    row = {"stop_near_share": float(near.mean()), "stop_aligned_share": float(aligned[near].mean())}
    for name, (v, cut) in scores.items():
        row[f"stop_auc_{name}"] = auc_below(near, v)
        row[f"stop_auc_aligned_{name}"] = auc_below(aligned[keep], v[keep])
        if cut is not None:
            row[f"stop_tpr_{name}"] = float((v[near] < cut).mean())
            row[f"stop_tpr_aligned_{name}"] = float((v[aligned] < cut).mean())
            row[f"stop_fpr_{name}"] = float((v[~near] < cut).mean())
    return row


def rank_run(exp, out: Path, specs: list[str], samples: int, f_specs: list[str] = ()) -> dict:
    """One seed (``exp.seed``) of the trained run in ``out`` (its ``seed_S`` folder)."""
    parsed = [(s, parse_spec(s)) for s in specs]  # bad specs fail before any work
    f_parsed = [(s, parse_spec(s, F_SPEC_KEYS, "--f")) for s in f_specs]
    timings = {}
    run = orc.load_trained_run(exp, out, timings)
    names, model, graphs, dataset = run.names, run.model, run.graphs, run.dataset
    checkpoints = run.checkpoints
    graph_inputs = orc.oracle_inputs(model, graphs)
    code_dim = exp.o4a.backbone.code_dim
    p_plus = {"": (model.networks()[3], model.geodesic)}
    for tag, spec in [("_oracle", {}), *((f"_oracle[{s}]", d) for s, d in parsed)]:
        cfg = spec_config(exp.o4a, spec)
        safe = tag[8:-1].replace(",", "_").replace("=", "-")
        folder = checkpoints / ("geodesic_oracle" + (f"_{safe}" if spec else ""))
        t0 = time.perf_counter()
        p_plus[tag] = (
            make_geodesic_regressor(cfg.heads, code_dim),
            orc.fit_checked_geodesic(cfg, graphs, graph_inputs, run.k_geo, folder, model),
        )
        timings[f"fit{tag}_s"] = time.perf_counter() - t0
    # the same graph over PoseFeatures of the true poses: p+ on a code that is smooth in pose
    pose_graphs = {
        n: dataclasses.replace(
            graphs[n],
            codes=np.asarray(orc.PoseFeatures().apply(None, dataset.pose[dataset.world == w])),
        )
        for w, n in enumerate(names)
    }
    cfg = dataclasses.replace(  # no f over pose features: no guess term
        exp.o4a,
        backbone=dataclasses.replace(exp.o4a.backbone, code_dim=POSE_DIM),
        geodesic=dataclasses.replace(exp.o4a.geodesic, guess_weight=0.0),
    )
    pose_inputs = pipeline.inputs_fingerprint(features="pose", **orc.oracle_settings(graphs))
    t0 = time.perf_counter()
    p_plus[POSE_TAG] = (
        make_geodesic_regressor(cfg.heads, POSE_DIM),
        orc.fit_checked_geodesic(
            cfg, pose_graphs, pose_inputs, run.k_geo, checkpoints / "geodesic_oracle_pose"
        ),
    )
    timings[f"fit{POSE_TAG}_s"] = time.perf_counter() - t0
    # f refits on the run's own training edges (the learned graphs, f's edge set and worlds)
    fs = {"": (model.networks()[2], model.dynamics)}
    train_worlds = [n for n in names if run.roles[n] == "train"]
    worlds = pipeline.dynamics_training_worlds(exp.o4a, train_worlds, names)
    edges = pipeline.edge_data([model.graphs[n] for n in worlds], exp.o4a.dynamics_edges)
    for spec, values in f_parsed:
        cfg = f_spec_config(exp.o4a, values)
        safe = spec.replace(",", "_").replace("=", "-")
        t0 = time.perf_counter()
        fs[f"[{spec}]"] = refit_dynamics(
            cfg, model.num_actions, edges, run.k_dyn, checkpoints / f"dynamics_{safe}", graph_inputs
        )
        timings[f"fit_f[{spec}]_s"] = time.perf_counter() - t0
    # compiled once for every scene
    applies = {
        tag: jax.jit(jax.vmap(net.apply, in_axes=(None, 0, 0))) for tag, (net, _) in p_plus.items()
    }
    fs = {tag: probe.dynamics_fn(net, f_params) for tag, (net, f_params) in fs.items()}
    reach = None
    if model.reach is not None:
        reach = (jax.jit(jax.vmap(model.reach_network().apply, in_axes=(None, 0, 0))), model.reach)
    rows = []
    for w, name in enumerate(names):
        t0 = time.perf_counter()
        per_scene = {tag: (applies[tag], params_[name]) for tag, (_, params_) in p_plus.items()}
        row = scene_row(
            exp,
            w,
            name,
            graphs[name],
            run.world,
            run.params,
            dataset,
            model,
            per_scene,
            fs,
            samples,
            reach,
        )
        rows.append(row)
        timings[f"score_{name}_s"] = time.perf_counter() - t0
    return {"rows": rows, "timings_s": timings}


def rank_table(rows: list[dict], stop: bool = False) -> str:
    """Scorers as rows, (seed, scene) as columns, their mean last: the agreement columns, or
    with ``stop`` the stop probe's (``stop_*``)."""
    keys = [
        k for k in rows[0] if k not in ("scene", "seed", "states") and k.startswith("stop_") == stop
    ]
    cols = [f"{r['scene']} (seed {r['seed']}, {r['states']} states)" for r in rows]
    text = "| scorer | " + " | ".join(cols) + " | mean |\n|---|" + "---:|" * (len(cols) + 1) + "\n"
    for k in keys:
        values = [r[k] for r in rows]
        text += f"| `{k}` | " + " | ".join(f"{v:.3f}" for v in values)
        text += f" | {np.mean(values):.3f} |\n"
    return text


def main(argv: list[str] | None = None) -> int:
    p = orc.tool_parser(__doc__)
    p.add_argument("--samples", type=int, default=1024, help="states a scene")
    p.add_argument("--p-plus", nargs="*", default=[], metavar="SPEC", help="p+ refits (see top)")
    p.add_argument("--f", nargs="*", default=[], metavar="SPEC", help="f refits (see top)")
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    exp = orc.tool_experiment(args)
    rows, timings = [], {}
    commit = git_commit()
    for seed in args.seeds:
        result = rank_run(
            dataclasses.replace(exp, seed=seed),
            args.out / f"seed_{seed}",
            args.p_plus,
            args.samples,
            args.f,
        )
        rows += result["rows"]
        timings[f"seed_{seed}"] = result["timings_s"]
    record = orc.tool_record("indoor_rank", argv, args, commit, rows=rows, timings=timings)
    command = record["command"]
    write_json_atomic(args.out / "rank.json", record)
    text = (
        f"# One-step action agreement ({args.preset} preset)\n\n`{command}` at commit {commit}, "
        f"{record['device']} ({record['cpu']}).\n\nShare of states (whose moves differ in the "
        "oracle table's d_G from the true next pose) where each scorer picks a move of least "
        "d_G; `chance`: a random move. See `experiments/indoor_rank.py` for the scorers.\n\n"
        + rank_table(rows)
        + "\nThe stop test (see `stop_probe`): for each state a goal sample within "
        f"{STOP_PROBE_M:g} m, near when within the success distance; `stop_auc_*`: the chance "
        "that a near pair's d_h (or p+) is below a far pair's (0.5: no threshold tells them "
        "apart); `stop_tpr_d_h` / `stop_fpr_d_h`: near / far pairs below the run's STOP "
        "threshold.\n\n" + rank_table(rows, stop=True)
    )
    write_text_atomic(args.out / "rank.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
