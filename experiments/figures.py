"""Fig. 4.4: the training graphs over the mazes, and the PCA of p+'s last hidden layer."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

MAX_EDGES_DRAWN = 20_000


def _save(fig, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)


def _node_poses(graph, ds) -> np.ndarray:
    """(U, 2) (row, col) of each vertex, from ground truth (plots only)."""
    return ds.pose[graph.first_sample, :2]


def draw_closures(ax, g, xy: np.ndarray, rng: np.random.Generator) -> None:
    """``g``'s loop closures (its chain edges left out; at most ``MAX_EDGES_DRAWN``, drawn at
    random) as lines between its vertices' positions ``xy`` (U, 2)."""
    edges = np.flatnonzero(~g.is_chain)
    if len(edges) > MAX_EDGES_DRAWN:
        edges = rng.choice(edges, MAX_EDGES_DRAWN, replace=False)
    segs = np.stack([xy[g.src[edges]], xy[g.dst[edges]]], 1)
    ax.add_collection(LineCollection(segs, colors="tab:blue", linewidths=0.3, alpha=0.3))


def principal_components(feats: np.ndarray, k: int = 2) -> np.ndarray:
    """(U, k) the rows of ``feats`` (U, width) on its first ``k`` principal axes."""
    feats = feats - feats.mean(0)
    _, _, vt = np.linalg.svd(feats, full_matrices=False)
    return feats @ vt[:k].T


def graph_figure(model, worlds: dict, datasets: list, path: Path) -> None:
    """One panel per navigated maze: vertices at their true cells, loop closures as lines."""
    names = list(model.geodesic)
    by_name = {ds.world_names[0]: ds for ds in datasets}
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 4), squeeze=False)
    rng = np.random.default_rng(0)
    for ax, name in zip(axes[0], names, strict=True):
        g, ds, w = model.graphs[name], by_name[name], worlds[name]
        rc = _node_poses(g, ds)
        ax.imshow(np.asarray(w.walls), cmap="Greys", vmin=0, vmax=1.5, origin="upper")
        jitter = rng.uniform(-0.25, 0.25, rc.shape)  # vertices of one cell would overlap
        xy = rc[:, ::-1] + jitter
        draw_closures(ax, g, xy, rng)
        ax.scatter(xy[:, 0], xy[:, 1], c=rc.sum(1), cmap="viridis", s=6, zorder=3)
        ax.set_title(f"{name}: {g.num_nodes} vertices, {g.num_edges} edges")
        ax.set_xticks([])
        ax.set_yticks([])
    _save(fig, path)


def last_hidden(model, name: str, codes: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(U, width) activations of p+'s last hidden layer for (x_i, reference)."""
    _, _, _, regressor = model.networks()
    params = {"params": model.geodesic[name]}

    @jax.jit
    def one(x):
        _, state = regressor.apply(params, x, jnp.asarray(reference), mutable=["intermediates"])
        return state["intermediates"]["mlp"]["last_hidden"][0]

    return np.asarray(jax.vmap(one)(jnp.asarray(codes)))


def pca_figure(model, worlds: dict, datasets: list, path: Path) -> None:
    """First two principal components of p+'s last hidden layer, coloured by x + y.

    The layer sees a pair (x_i, x_ref); x_ref is the mean code of the maze, so the plot shows
    how p+ lays out each vertex on its own.
    """
    names = list(model.geodesic)
    by_name = {ds.world_names[0]: ds for ds in datasets}
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 4), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        g, ds = model.graphs[name], by_name[name]
        pc = principal_components(last_hidden(model, name, g.codes, g.codes.mean(0)))
        rc = _node_poses(g, ds)
        ax.scatter(pc[:, 0], pc[:, 1], c=rc.sum(1), cmap="viridis", s=6)
        ax.set_title(f"{name}: PCA of p+ last layer")
        ax.set_xticks([])
        ax.set_yticks([])
    _save(fig, path)
