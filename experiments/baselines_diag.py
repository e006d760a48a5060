"""How well SPTM's R and ViNG's T tell near from far on unseen mazes, against true distances.

``python -m experiments.baselines_diag RUN_DIR/seed_0`` loads (or, where its checkpoints are
missing, trains with the quick preset's settings) SPTM and ViNG on that seed's exploration
data, scores 4,000 random sample pairs of a validation and a test maze, and prints the scores'
percentiles for pairs <= 2 king moves apart (near) and >= 8 apart (far), and the share of
(near, far) pairs whose near score is the higher (R: near should score higher, AUC -> 1; T: a
distance, near should score lower, share -> 0).
"""

from __future__ import annotations

import collections
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments import baseline_methods, configs
from o4a_jax import baselines
from o4a_jax import data as data_lib
from sims.maze import layout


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


def main(argv: list[str]) -> int:
    run = argv[0] if argv else "runs/maze_baselines/seed_0"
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
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
