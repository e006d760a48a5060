"""Where a trained indoor O4A loses the building: h, the graph and p+ against the simulator's truth.

``o4a indoor-nav --stage probe`` runs this after ``heads`` (resumed from ``--out``: nothing
retrains when the run is complete) and writes ``seed_S/probe.json``; minutes on CPU instead of
an evaluation's, and each number points at one stage of the pipeline:

- h: d_h of consecutive observations (what the siamese loss pulls within m+), of revisits
  (two trajectories within ``REVISIT_M`` metres and ``REVISIT_DEG`` degrees of heading) and of
  random pairs of a scene. Loop closures need revisits near consecutive pairs and far from
  random ones: ``revisit_ratio`` = median revisit d_h / median consecutive d_h (1 is ideal).
- the graph: loop closures, their precision (the share joining poses within ``REVISIT_M`` /
  45 degrees), the rank correlation of graph distances d_G(v -> goal) with the true geodesic
  distance to random goal vertices, the share of vertex pairs d_G cannot join, and d_G's
  local sign (below).
- the oracle graph (:func:`oracle_graph`): the same samples joined where one action really
  leads from one pose to the other, one unit per edge. Its d_G local sign is what a perfect
  f-dagger could give on this much data: with too few samples per scene even it is near
  chance, and no h or f-dagger can make up for the data.
- p+: its rank correlation with the true geodesic distance to random goals, and its local sign
  agreement: on recorded moves that change the true distance by more than 0.1 m, how often
  p+ moves the same way (ties count half: 0.5 is chance). Greedy navigation needs it near 1.

Ground truth (poses, the scene's free cells) is read here only; nothing of it reaches training.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from o4a_jax import graph as graph_lib
from o4a_jax import pipeline
from sims.indoor import Scene, geodesic_fields

REVISIT_M = 0.5
REVISIT_DEG = 30.0
CLOSURE_DEG = 45.0
# The oracle graph joins s -> t where an action from s's pose lands this near t's.
ORACLE_M = 0.2
ORACLE_DEG = 10.0
# The thesis's robot (sims.indoor.robot.default_robot_params): FORWARD 0.25 m, ROTATE 15 deg.
FORWARD_M = 0.25
TURN_DEG = 15.0


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (average ranks for ties); nan for fewer than 2 values."""
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    if a.size != b.size:
        raise ValueError(f"spearman: {a.size} values against {b.size}")
    if a.size < 2:
        return float("nan")

    def ranks(x):
        order = np.argsort(x, kind="stable")
        r = np.empty(x.size)
        r[order] = np.arange(x.size)
        _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
        sums = np.bincount(inverse, weights=r)
        return (sums / counts)[inverse]

    ra, rb = ranks(a), ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denom = np.sqrt((ra**2).sum() * (rb**2).sum())
    return float((ra * rb).sum() / denom) if denom > 0 else float("nan")


def yaw_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| wrapped to [0, pi]."""
    return np.abs((a - b + np.pi) % (2 * np.pi) - np.pi)


def local_sign_agreement(pred: np.ndarray, true: np.ndarray, traj: np.ndarray, min_change=0.1):
    """Share of consecutive samples of one trajectory where ``pred`` changes the way ``true``
    does, over the moves changing ``true`` by more than ``min_change`` and where ``pred`` is
    finite at both ends; a move ``pred`` does not change at all counts half (a greedy choice
    between the two is a coin toss). (share, moves)."""
    a, b = np.arange(len(true) - 1), np.arange(1, len(true))
    ok = (traj[a] == traj[b]) & np.isfinite(true[a]) & np.isfinite(true[b])
    ok &= np.isfinite(pred[a]) & np.isfinite(pred[b])
    with np.errstate(invalid="ignore"):  # inf - inf where ok is already False
        ok &= np.abs(true[b] - true[a]) > min_change
        dp, dt = np.sign(pred[b] - pred[a]), np.sign(true[b] - true[a])
    score = np.where(dp == 0, 0.5, (dp == dt).astype(float))
    n = int(ok.sum())
    return (float(score[ok].mean()) if n else float("nan")), n


def pooled_local_sign(preds, trues, traj) -> tuple[float, int]:
    """:func:`local_sign_agreement` of several (pred, true) pairs over the same samples, pooled
    by move count; (share, moves)."""
    signs, moves = 0.0, 0
    for pred, true in zip(preds, trues, strict=True):
        share, n = local_sign_agreement(pred, true, traj)
        if n:
            signs, moves = signs + share * n, moves + n
    return (signs / moves if moves else float("nan")), moves


def scene_cells(scene: Scene, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) grid cells (row, col) of world points and whether each is a free cell."""
    plan = scene.plan
    col_row = np.floor((xy - np.asarray(plan.origin)) / plan.resolution).astype(int)
    rc = col_row[:, ::-1]
    h, w = scene.occupied.shape
    inside = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
    rc = np.clip(rc, 0, [h - 1, w - 1])
    return rc, inside & ~scene.occupied[rc[:, 0], rc[:, 1]]


def probe_localisation(
    codes, pose, traj, rng, queries: int = 1000, block: int = 256, dtype=np.float64
) -> dict:
    """Whether h localises: for random samples, the sample of another trajectory nearest in
    d_h, and how far its pose is. ``localisation_right``: within REVISIT_M and REVISIT_DEG
    (the revisit test); ``localisation_fine``: within ORACLE_M and ORACLE_DEG, the oracle
    graph's resolution, at which ``pose_graph_descent`` navigates; ``localisation_over_2m``:
    more than 2 m away (a wormhole for any nearest-vertex lookup);
    ``localisation_error_median``: metres. ``codes`` may be any features (N, ...), flattened
    and compared in ``dtype``."""
    q = rng.choice(len(codes), min(queries, len(codes)), replace=False)
    codes = np.asarray(codes).reshape(len(codes), -1).astype(dtype)
    sq = np.sum(np.square(codes), axis=1)
    nearest = np.empty(len(q), np.int64)
    for start in range(0, len(q), block):
        rows = q[start : start + block]
        d = sq[rows][:, None] + sq[None] - 2.0 * codes[rows] @ codes.T  # squared d_h
        d[traj[rows][:, None] == traj[None]] = np.inf  # other trajectories only
        nearest[start : start + block] = d.argmin(1)
    err = np.linalg.norm(pose[q, :2] - pose[nearest, :2], axis=1)
    turn = yaw_gap(pose[q, 2], pose[nearest, 2])
    right = (err < REVISIT_M) & (turn < np.radians(REVISIT_DEG))
    fine = (err < ORACLE_M) & (turn < np.radians(ORACLE_DEG))
    return {
        "localisation_right": float(right.mean()),
        "localisation_fine": float(fine.mean()),
        "localisation_over_2m": float((err > 2.0).mean()),
        "localisation_error_median": float(np.median(err)),
    }


def localisation_rng(seed: int, world: int) -> np.random.Generator:
    """The localisation test's query draw for world ``world``: its own stream, so the other
    probe rows' draws stay as they were, and h's codes and the raw images answer the same
    queries."""
    return np.random.default_rng([seed, world, 4])


def pixel_localisation(obs, pose, traj, seed: int, world: int) -> dict:
    """:func:`probe_localisation` on the raw images ``obs`` (N, K, H, W, 3), keys prefixed
    ``pixels_``, with the queries ``--stage probe`` draws for world ``world`` (so the raw
    images and h's codes answer the same ones): does h localise better than its input?"""
    rng = localisation_rng(seed, world)
    found = probe_localisation(obs, pose, traj, rng, dtype=np.float32)
    return {f"pixels_{k}": v for k, v in found.items()}


def consecutive_median(features: np.ndarray, traj: np.ndarray) -> float:
    """Median distance between the features (N, n) of consecutive samples of a trajectory
    (one action apart); nan without any."""
    nxt = np.flatnonzero(traj[:-1] == traj[1:])
    if not nxt.size:
        return float("nan")
    return float(np.median(np.linalg.norm(features[nxt] - features[nxt + 1], axis=1)))


def probe_codes(codes, pose, traj, rng, pairs: int = 100_000) -> dict:
    """The h rows: d_h of consecutive samples, revisits and random pairs of one scene."""
    i, j = rng.integers(0, len(codes), (2, pairs))
    d_h = np.linalg.norm(codes[i] - codes[j], axis=1)
    apart = np.linalg.norm(pose[i, :2] - pose[j, :2], axis=1)
    revisit = (apart < REVISIT_M) & (yaw_gap(pose[i, 2], pose[j, 2]) < np.radians(REVISIT_DEG))
    revisit &= traj[i] != traj[j]
    med = consecutive_median(codes, traj)
    rev = float(np.median(d_h[revisit])) if revisit.any() else float("nan")
    return {
        "dh_consecutive_median": med,
        "dh_revisit_median": rev,
        "dh_random_median": float(np.median(d_h)),
        "revisit_ratio": rev / med if med > 0 else float("nan"),
        "revisit_pairs": int(revisit.sum()),
        "dh_euclid_spearman": spearman(d_h, apart),
    }


def oracle_graph(
    pose: np.ndarray,
    traj: np.ndarray,
    forward_m: float = FORWARD_M,
    turn_deg: float = TURN_DEG,
    tol_m: float = ORACLE_M,
    tol_deg: float = ORACLE_DEG,
) -> graph_lib.Graph:
    """The graph a perfect f-dagger would build on these samples: the recorded transitions
    plus s -> t wherever FORWARD or a rotation from pose s lands within ``tol_m`` and
    ``tol_deg`` of pose t; one vertex per sample, one unit per edge (d_h of one action)."""
    n = len(pose)
    link = np.flatnonzero(traj[:-1] == traj[1:])
    srcs, dsts = [link], [link + 1]

    def feature(p):  # position and heading, scaled so the heading tolerance fits the radius
        scale = tol_m / np.radians(tol_deg)
        return np.c_[p[:, :2], scale * np.cos(p[:, 2]), scale * np.sin(p[:, 2])]

    tree = cKDTree(feature(pose))
    for dx, dyaw in ((forward_m, 0.0), (0.0, np.radians(turn_deg)), (0.0, -np.radians(turn_deg))):
        q = pose.astype(np.float64).copy()
        q[:, 0] += dx * np.cos(q[:, 2])
        q[:, 1] += dx * np.sin(q[:, 2])
        q[:, 2] += dyaw
        hits = tree.query_ball_point(feature(q), np.sqrt(2.0) * tol_m)
        s = np.repeat(np.arange(n), [len(h) for h in hits])
        t = np.concatenate([np.asarray(h, np.int64) for h in hits]) if n else s
        ok = (s != t) & (np.linalg.norm(pose[t, :2] - q[s, :2], axis=1) < tol_m)
        ok &= yaw_gap(pose[t, 2], q[s, 2]) < np.radians(tol_deg)
        srcs.append(s[ok])
        dsts.append(t[ok])
    key = np.unique(np.concatenate(srcs).astype(np.int64) * n + np.concatenate(dsts))
    src, dst = key // n, key % n
    chain = np.isin(key, link.astype(np.int64) * n + link + 1)
    index = np.arange(n, dtype=np.int32)
    return graph_lib.Graph(
        codes=np.zeros((n, 1), np.float32),
        node_of_sample=index,
        first_sample=index,
        src=src.astype(np.int32),
        dst=dst.astype(np.int32),
        weight=np.ones(len(key), np.float32),
        action=np.zeros(len(key), np.int32),
        is_chain=chain,
        observed_action=np.zeros(len(key), np.int32),
    )


def probe_graph(g: graph_lib.Graph, pose, traj, scene: Scene, rng, sources: int = 16) -> dict:
    """The graph rows for a scene's graph over its samples (``pose``, ``traj`` per sample;
    vertex v shows sample ``g.first_sample[v]``). ``graph_local_sign`` is p+'s local sign
    test applied to the graph distances p+ is fitted to, d_G(sample -> goal), toward random
    goal vertices."""
    vpose = pose[g.first_sample]
    closure = ~g.is_chain
    apart = np.linalg.norm(vpose[g.src, :2] - vpose[g.dst, :2], axis=1)
    good = (apart < REVISIT_M) & (
        yaw_gap(vpose[g.src, 2], vpose[g.dst, 2]) < np.radians(CLOSURE_DEG)
    )
    rc, free = scene_cells(scene, vpose[:, :2])
    cand = np.flatnonzero(free)
    src = rng.choice(cand, min(sources, cand.size), replace=False)
    d_graph = graph_lib.shortest_paths_to(g, src)  # (goal, v): d_G(v -> goal)
    fields = geodesic_fields(~scene.occupied, rc[src], scene.plan.resolution)
    d_true = fields[:, rc[:, 0], rc[:, 1]]
    ok = np.isfinite(d_graph) & np.isfinite(d_true) & free[None]
    s_rc, s_free = scene_cells(scene, pose[:, :2])
    sample_true = np.where(s_free[None], fields[:, s_rc[:, 0], s_rc[:, 1]], np.inf)
    local_sign, _ = pooled_local_sign(d_graph[:, g.node_of_sample], sample_true, traj)
    return {
        "vertices": int(g.num_nodes),
        "closures": int(closure.sum()),
        "closure_precision": float(good[closure].mean()) if closure.any() else float("nan"),
        "graph_geodesic_spearman": spearman(d_graph[ok], d_true[ok]),
        "graph_unreachable": float((~np.isfinite(d_graph)).mean()),
        "graph_local_sign": local_sign,
    }


def radius_sweep(
    g: graph_lib.Graph, pose, traj, scene: Scene, seed: int, radii=(0.5, 0.7)
) -> list[dict]:
    """The learned graph with only its loop closures of d_h <= r (each of ``radii``, in the
    graph's own d_h units): closures, precision, wrong closures joining poses over 2 m apart,
    d_G's Spearman and local sign. Tells whether a tighter radius (fewer wormholes) or more
    closures (a sparser graph loses its local order too) is what the graph lacks."""
    rows = []
    for r in radii:
        keep = g.is_chain | (g.weight <= r)
        sub = dataclasses.replace(
            g,
            src=g.src[keep],
            dst=g.dst[keep],
            weight=g.weight[keep],
            action=g.action[keep],
            is_chain=g.is_chain[keep],
            observed_action=g.observed_action[keep],
        )
        row = probe_graph(sub, pose, traj, scene, np.random.default_rng([seed, 2]))
        vpose = pose[g.first_sample]
        closure = ~sub.is_chain
        apart = np.linalg.norm(vpose[sub.src[closure], :2] - vpose[sub.dst[closure], :2], axis=1)
        rows.append(
            {
                "radius": float(r),
                "closures": row["closures"],
                "closure_precision": row["closure_precision"],
                "closures_over_2m": float((apart > 2.0).mean()) if apart.size else float("nan"),
                "graph_geodesic_spearman": row["graph_geodesic_spearman"],
                "graph_local_sign": row["graph_local_sign"],
            }
        )
    return rows


def probe_geodesic(p_plus, codes, pose, traj, scene: Scene, rng, goals: int = 16) -> dict:
    """The p+ rows; ``p_plus(codes (N, n), goal (n,)) -> (N,)`` is the scene's regressor."""
    rc, free = scene_cells(scene, pose[:, :2])
    cand = np.flatnonzero(free)
    goal_idx = rng.choice(cand, min(goals, cand.size), replace=False)
    fields = geodesic_fields(~scene.occupied, rc[goal_idx], scene.plan.resolution)
    true = np.where(free[None], fields[:, rc[:, 0], rc[:, 1]], np.inf)
    pred = np.stack([np.asarray(p_plus(codes, codes[goal])).ravel() for goal in goal_idx])
    ok = np.isfinite(true)
    local_sign, moves = pooled_local_sign(pred, true, traj)
    return {
        "geodesic_spearman": spearman(pred[ok], true[ok]),
        "geodesic_local_sign": local_sign,
        "geodesic_moves": moves,
    }


def probe_fit(p_plus, g: graph_lib.Graph, traj, rng, goals: int = 16) -> dict:
    """p+ against the targets it is fitted to: d_G(v -> goal) toward random goal vertices, on
    every sample (``traj`` per sample; codes are the graph's). ``p_plus_graph_spearman``: rank
    correlation; ``p_plus_graph_local_sign``: :func:`local_sign_agreement` with d_G as the
    truth. Far below the graph's own local sign: the regressor loses what the graph has."""
    goal = rng.choice(g.num_nodes, min(goals, g.num_nodes), replace=False)
    d_graph = graph_lib.shortest_paths_to(g, goal)[:, g.node_of_sample]
    codes = g.codes[g.node_of_sample]
    pred = np.stack([np.asarray(p_plus(codes, g.codes[v])).ravel() for v in goal])
    ok = np.isfinite(d_graph)
    share, _ = pooled_local_sign(pred, d_graph, traj)
    return {
        "p_plus_graph_spearman": spearman(pred[ok], d_graph[ok]),
        "p_plus_graph_local_sign": share,
    }


def probe_dynamics(f, codes, action, traj, moves=(1, 2, 3)) -> dict:
    """f on the recorded transitions x_t -a_t-> x_t+1 whose action is one of ``moves``
    (FORWARD, ROTATE_LEFT, ROTATE_RIGHT); ``f(codes (N, n), actions (N,)) -> (N, n)``.

    ``dynamics_residual_ratio``: median ||f(x_t, a_t) - x_t+1|| over median ||x_t - x_t+1||
    (1: no better than predicting no move). ``dynamics_cosine``: the median cosine between f's
    displacement f(x_t, a_t) - x_t and the step x_t+1 - x_t; ``dynamics_length_ratio``: the
    median of their lengths' ratio (a squared-error fit shrinks its displacement toward the
    predictable part of the step: cosine and length both below 1, with a residual left however
    the guess is scaled). ``dynamics_action_accuracy``: the share where
    f(x_t, a_t) lands strictly nearer x_t+1 than f(x_t, a) of every other move a; Algorithm 1 tells
    actions apart only through f, so this bounds how often its choice can be right.
    """
    i = np.flatnonzero((traj[:-1] == traj[1:]) & np.isin(action[:-1], moves))
    keys = ("residual_ratio", "action_accuracy", "cosine", "length_ratio")
    if not i.size:
        return {f"dynamics_{k}": float("nan") for k in keys}
    x, y = codes[i], codes[i + 1]
    # f's guess for every move, (len(moves), N, n): the own action's guess is one of them
    guess = np.stack([np.asarray(f(x, np.full(i.size, a, np.int32))) for a in moves])
    dist = np.linalg.norm(guess - y, axis=2)
    row, col = np.searchsorted(moves, action[i]), np.arange(i.size)
    move, step, eps = guess[row, col] - x, y - x, 1e-12
    m_len, s_len = np.linalg.norm(move, axis=1), np.linalg.norm(step, axis=1)
    own = dist[row, col]
    others = dist.copy()
    others[row, col] = np.inf
    return {
        "dynamics_residual_ratio": float(np.median(own) / np.median(np.linalg.norm(x - y, axis=1))),
        "dynamics_action_accuracy": float(np.mean(own < others.min(0))),  # ties are misses
        "dynamics_cosine": float(np.median((move * step).sum(1) / np.maximum(m_len * s_len, eps))),
        "dynamics_length_ratio": float(np.median(m_len / np.maximum(s_len, eps))),
    }


def dynamics_fn(dynamics, params):
    """``f(codes (N, n), actions (N,)) -> (N, n)`` of forward-dynamics network ``dynamics`` with
    ``params``, vmapped and jitted: :func:`probe_dynamics`'s argument."""
    f_batch = jax.jit(jax.vmap(dynamics.apply, in_axes=(None, 0, 0)))
    variables = {"params": params}

    def f(x, a):
        return f_batch(variables, jnp.asarray(x), jnp.asarray(a))

    return f


def probe_model(model, dataset, scenes: list[Scene], seed: int, pairs: int = 100_000) -> list:
    """One row per scene: :func:`probe_codes`, :func:`probe_graph`, :func:`probe_dynamics` and
    :func:`probe_geodesic` of a trained ``pipeline.O4AModel`` on its own exploration
    ``dataset`` (grouped by world)."""
    backbone, _, dynamics, geodesic = model.networks()
    codes_all = pipeline.encode(backbone, model.backbone, dataset.obs, model.config.encode_batch)
    p_plus = jax.jit(jax.vmap(geodesic.apply, in_axes=(None, 0, None)))
    f = dynamics_fn(dynamics, model.dynamics)
    rows = []
    for w, scene in enumerate(scenes):
        name = scene.plan.name
        sel = np.flatnonzero(dataset.world == w)
        codes, pose, traj = codes_all[sel], dataset.pose[sel], dataset.traj[sel]
        rng = np.random.default_rng([seed, w])
        variables = {"params": model.geodesic[name]}
        row = {"scene": name, "seed": seed, **probe_codes(codes, pose, traj, rng, pairs)}
        row.update(probe_localisation(codes, pose, traj, localisation_rng(seed, w)))
        row.update(pixel_localisation(dataset.obs[sel], pose, traj, seed, w))
        if name in model.graphs:
            g = model.graphs[name]
            row.update(probe_graph(g, pose, traj, scene, rng))
            radius = model.config.closure_radius
            if radius is not None:
                radii = tuple(q * radius for q in (0.5, 0.7))
                row["radius_sweep"] = radius_sweep(g, pose, traj, scene, seed, radii)
        oracle_rng = np.random.default_rng([seed, w, 1])  # leaves the rows above as they were
        oracle = probe_graph(oracle_graph(pose, traj), pose, traj, scene, oracle_rng)
        row["oracle_closures"] = oracle["closures"]
        row["oracle_graph_geodesic_spearman"] = oracle["graph_geodesic_spearman"]
        row["oracle_graph_local_sign"] = oracle["graph_local_sign"]

        def scene_p_plus(x, g, variables=variables):
            return np.asarray(p_plus(variables, jnp.asarray(x), jnp.asarray(g)))

        if name in model.graphs:
            fit_rng = np.random.default_rng([seed, w, 3])
            row.update(probe_fit(scene_p_plus, model.graphs[name], traj, fit_rng))
        row.update(probe_dynamics(f, codes, dataset.action[sel], traj))
        row.update(probe_geodesic(scene_p_plus, codes, pose, traj, scene, rng))
        rows.append(row)
    return rows


COLUMNS = (
    ("revisit_ratio", "revisit / consecutive d_h"),
    ("localisation_right", "h localises"),
    ("localisation_fine", "h localises at 0.2 m / 10 deg"),
    ("pixels_localisation_fine", "pixels localise at 0.2 m / 10 deg"),
    ("closures", "closures"),
    ("closure_precision", "closure precision"),
    ("graph_geodesic_spearman", "d_G vs geodesic (Spearman)"),
    ("graph_local_sign", "d_G local sign"),
    ("oracle_graph_local_sign", "oracle d_G local sign"),
    ("geodesic_spearman", "p+ vs geodesic (Spearman)"),
    ("p_plus_graph_local_sign", "p+ local sign vs d_G"),
    ("geodesic_local_sign", "p+ local sign"),
    ("dynamics_action_accuracy", "f action accuracy"),
    ("dynamics_residual_ratio", "f residual / step"),
    ("dynamics_cosine", "f move vs step (cosine)"),
    ("dynamics_length_ratio", "f move / step length"),
)


def radius_table(rows: list[dict]) -> str:
    """Markdown: the :func:`radius_sweep` of every (seed, scene) that has one ("" if none)."""
    lines = [
        f"| {r['seed']} | {r['scene']} | {s['radius']:.2f} | {s['closures']:,} "
        f"| {s['closure_precision']:.3f} | {s['closures_over_2m']:.3f} "
        f"| {s['graph_geodesic_spearman']:.3f} | {s['graph_local_sign']:.3f} |\n"
        for r in rows
        for s in r.get("radius_sweep", ())
    ]
    if not lines:
        return ""
    head = (
        "| seed | scene | closures with d_h <= | closures | precision | over 2 m apart "
        "| d_G vs geodesic (Spearman) | d_G local sign |\n|---|---|---:|---:|---:|---:|---:|---:|\n"
    )
    return head + "".join(lines)


def probe_table(rows: list[dict]) -> str:
    """Markdown: one line per (seed, scene)."""
    head = "| seed | scene | " + " | ".join(t for _, t in COLUMNS) + " |\n"
    head += "|---|---|" + "---:|" * len(COLUMNS) + "\n"

    def fmt(v):
        return f"{v:.3f}" if isinstance(v, float) else str(v)

    return head + "".join(
        f"| {r['seed']} | {r['scene']} | "
        + " | ".join(fmt(r.get(k, "")) for k, _ in COLUMNS)
        + " |\n"
        for r in rows
    )
