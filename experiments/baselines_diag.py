"""How well SPTM's R and ViNG's T tell near from far on unseen mazes, against true distances.

``python -m experiments.baselines_diag RUN_DIR/seed_0`` loads (or, where its checkpoints are
missing, trains with the quick preset's settings) SPTM and ViNG on that seed's exploration
data, scores 4,000 random sample pairs of a validation and a test maze, and prints the scores'
percentiles for pairs <= 2 king moves apart (near) and >= 8 apart (far), and the share of
(near, far) pairs whose near score is the higher (R: near should score higher, AUC -> 1; T: a
distance, near should score lower, share -> 0).

``--agents MAZE`` then takes both agents apart on one maze (default omaze): the waypoint
policy's moves against the true distances, each graph's edges and planned paths in true steps,
and 100 episodes three ways: never stopping by itself with the oracle's STOP (how often the
agent reaches the goal cell at all), then its own STOP at several thresholds.
"""

from __future__ import annotations

import argparse
import collections
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments import baseline_methods, configs
from o4a_jax import baselines, metrics, navigate
from o4a_jax import data as data_lib
from o4a_jax.baselines import common, gcbc
from sims.maze import env, layout


def king_distances(cells: np.ndarray, source: tuple[int, int]) -> dict:
    """Moves (8-connected) from ``source`` to every cell of ``cells`` through ``cells``."""
    free = {tuple(c) for c in cells}
    dist, queue = {source: 0}, collections.deque([source])
    while queue:
        c = queue.popleft()
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                n = (c[0] + dx, c[1] + dy)
                if n in free and n not in dist:
                    dist[n] = dist[c] + 1
                    queue.append(n)
    return dist


def agents(run, datasets, dataset, roles, maze: str) -> None:
    """Prints where SPTM and ViNG lose on ``maze`` (see the module docstring)."""
    exp, cfg = configs.maze_quick(), configs.baselines_quick()
    o4a = exp.o4a
    policy = baseline_methods.waypoint_policy(  # resumes the run's finished policy
        cfg, o4a, dataset, roles, f"{run}/checkpoints", None, jax.random.key(0)
    )
    world, wparams = env.make_maze(layout.load_shipped(maze), exp.image_size)
    dist = np.asarray(wparams.dist)
    ds = datasets[maze]
    cell = ds.pose[:, 0].astype(int) * world.cols + ds.pose[:, 1].astype(int)
    data = common.trajectory_data(ds, None, with_images=False)
    for k in (1, 3, cfg.waypoint_offset):
        a, g = gcbc.sample_hindsight_goals(data, jax.random.key(k), 2000, k)
        codes = policy.model.encode(policy.params, data.obs[jnp.concatenate([a, g])])
        logits = jax.vmap(policy.model.pair, in_axes=(None, 0, 0))(
            policy.params["head"], codes[:2000], codes[2000:]
        )
        move = env.MOVES[np.asarray(jnp.argmax(logits, -1))]
        ca, cg = cell[np.asarray(a)], cell[np.asarray(g)]
        row = np.clip(ca // world.cols + move[:, 0], 0, world.rows - 1)
        col = np.clip(ca % world.cols + move[:, 1], 0, world.cols - 1)
        closer = dist[row * world.cols + col, cg] < dist[ca, cg]
        print(
            f"waypoint policy, goals <= {k} steps ahead: its move gets closer {closer.mean():.3f}"
        )
    starts, goals = world.sample_episodes(jax.random.key(5), 100, wparams)
    sweeps = {"sptm": ((1.01,), (0.9, 0.95, 0.97)), "ving": ((-1.0,), (0.5, 1.0, 2.0))}
    for method, train_fn in (("sptm", baselines.train_sptm), ("ving", baselines.train_ving)):
        conf = baseline_methods.with_capacity(getattr(cfg, method), o4a)
        trained = train_fn(dataset, roles, conf, jax.random.key(0), f"{run}/checkpoints")
        wg = trained.world_graph(ds, policy.model, policy.params)
        g, nodes = wg.graph, cell[wg.graph.node_sample]
        steps = dist[nodes[g.src], nodes[g.dst]]
        ratios = []
        for a, b in np.random.default_rng(0).integers(0, g.num_nodes, (300, 2)):
            x, length = a, 0
            while x != b and wg.next_hop[b, x] != x:
                length, x = length + dist[nodes[x], nodes[wg.next_hop[b, x]]], wg.next_hop[b, x]
            if x == b and dist[nodes[a], nodes[b]] > 0:
                ratios.append(length / dist[nodes[a], nodes[b]])
        print(
            f"{method} on {maze}: {g.num_nodes} vertices, {g.num_edges} edges; edges' true steps "
            f"median {np.median(steps):.0f}, >= 5: {np.mean(steps >= 5):.3f}; planned paths' "
            f"true length / shortest: median {np.median(ratios):.2f}, 90th pct "
            f"{np.percentile(ratios, 90):.2f} ({len(ratios)} of 300 pairs connected)"
        )
        agent = trained.agent(policy.model, stop_action=env.STOP)
        never, own = sweeps[method]
        for threshold, oracle in [(t, True) for t in never] + [(t, False) for t in own]:
            fn = navigate.make_evaluate(world, agent, exp.max_steps, oracle_stop=oracle)
            params = trained.agent_params(wg, policy.params, threshold)
            s = metrics.summarize(fn(wparams, params, starts, goals, jax.random.key(6)))
            how = "oracle STOP only" if oracle else f"own STOP at {threshold}"
            print(
                f"  {how}: SR {s['sr']:.3f}, SSR {s['ssr']:.3f}, SPL {s['spl']:.3f}, "
                f"final distance {s['dtg']:.2f} cells, {s['mean_steps']:.0f} steps"
            )


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.baselines_diag", description=__doc__)
    p.add_argument("run", nargs="?", default="runs/maze_baselines/seed_0", help="a seed folder")
    p.add_argument("--agents", nargs="?", const="omaze", metavar="MAZE")
    args = p.parse_args(argv)
    run = args.run
    split = layout.official_split()
    names = split["train"] + split["val"] + split["test"]
    roles = {n: r for r in ("train", "val", "test") for n in split[r]}
    datasets = {n: data_lib.load(f"{run}/data/{n}") for n in names}
    o4a, cfg = configs.maze_quick().o4a, configs.baselines_quick()
    dataset = data_lib.concatenate([datasets[n] for n in names])
    train = {"sptm": baselines.train_sptm, "ving": baselines.train_ving}
    for method, fit in train.items():
        config = baseline_methods.with_capacity(getattr(cfg, method), o4a)
        trained = fit(dataset, roles, config, jax.random.key(0), f"{run}/checkpoints")
        score = trained.score_fn()
        for maze in (split["val"][0], split["test"][0]):
            ds = datasets[maze]
            cells = ds.pose[:, :2].astype(int)
            codes = trained.model.encode(trained.params, jnp.asarray(ds.obs))
            i, j = np.random.default_rng(0).integers(0, len(ds.obs), (2, 4000))
            head = trained.params["head"]
            s = np.asarray(jax.vmap(score, in_axes=(None, 0, 0))(head, codes[i], codes[j]))
            cache: dict = {}
            d = np.array(
                [
                    cache.setdefault(tuple(cells[a]), king_distances(cells, tuple(cells[a]))).get(
                        tuple(cells[b]), 99
                    )
                    for a, b in zip(i, j, strict=True)
                ]
            )
            near, far = d <= 2, d >= 8
            share = float((s[near][:, None] > s[far][None, :]).mean())
            print(
                f"{method} {maze}: near {np.round(np.percentile(s[near], [10, 50, 90]), 2)}, "
                f"far {np.round(np.percentile(s[far], [10, 50, 90]), 2)}, "
                f"P(near scores higher) {share:.3f} ({near.sum()} near, {far.sum()} far pairs)"
            )
    if args.agents is not None:
        agents(run, datasets, dataset, roles, args.agents)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
