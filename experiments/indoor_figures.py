"""Fig. 4.5 / 4.7 for a trained indoor run: trajectories, the training graph, p+'s layout, a GIF.

For the run trained in ``--out`` (``o4a indoor-nav ... --stage all`` or ``heads``, same preset
and ``--set``), every stage is resumed (nothing trains; the exploration data are regenerated from
the seed), and per seed ``seed_S/figures/`` gets:

- ``trajectories.png``: per scene, O4A's paths on the top-down map for the first
  ``--episodes`` test episodes of each difficulty bin, one colour an episode (start: circle,
  goal: cross; at its end a green star for a STOP within the success distance, a red square
  for a STOP elsewhere, nothing when it never stopped), with the run's own settings and stop
  test, as its eval stage measured them;
- ``graph.png``: per scene, the training graph's vertices at their true poses (coloured by
  x + y) and its loop closures (lines; chain edges left out);
- ``pca.png``: per scene, the first two principal components of p+'s last hidden layer over
  the graph's vertices (paired with the scene's mean code), coloured by x + y, as in Fig. 4.7;
- ``episode.gif``: the first easy episode of the first scene: the front camera at each step
  beside the goal's front image, enlarged.

Poses are the simulator's ground truth, drawn for people; no model sees them.

    python -m experiments.indoor_figures --preset quick --out runs/indoor_quick --seeds 0
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from experiments import configs  # noqa: E402
from experiments import indoor_oracle as orc  # noqa: E402
from experiments.figures import draw_closures, last_hidden, principal_components  # noqa: E402
from experiments.indoor_o4a import (  # noqa: E402
    agent_for,
    bin_episodes,
    group_by_world,
)
from experiments.provenance import cpu_model, device_name, git_commit  # noqa: E402
from o4a_jax import navigate  # noqa: E402
from o4a_jax.checkpoint import atomic_path, write_json_atomic  # noqa: E402
from sims.indoor import explore  # noqa: E402
from sims.indoor.preview import top_down  # noqa: E402

GIF_SCALE = 4  # pixels per camera pixel in the GIF
GIF_FRAME_MS = 150


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)


def map_axes(ax, scene) -> None:
    """The scene's top-down map under world (x, y) axes, metres, north up."""
    plan = scene.plan
    rows, cols = plan.free.shape
    x0, y0 = plan.origin
    extent = (x0, x0 + cols * plan.resolution, y0, y0 + rows * plan.resolution)
    ax.imshow(top_down(scene, pixels_per_cell=1), extent=extent, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])


def trace_bins(model, world, params, exp, names, scene: int, key, episodes: int, keep_obs=False):
    """bin name -> (:class:`navigate.Trace`, (E, 2) goal x, y) of O4A (the run's settings) on
    the first ``episodes`` test episodes of each bin of ``scene``: the episodes and keys of the
    eval stage's :func:`~experiments.indoor_o4a.bin_rows`."""
    agent, oracle_stop = agent_for("o4a", model)
    goal_pose = jax.jit(jax.vmap(world.goal_pose, in_axes=(0, None)))
    out = {}
    for difficulty, starts, goals, k in bin_episodes(world, params, exp, scene, key):
        starts, goals = jax.tree.map(lambda v: v[:episodes], (starts, goals))
        tr = navigate.trace_jit(
            world=world,
            world_params=params,
            agent=agent,
            params=model.agent_params(names[scene]),
            starts=starts,
            goals=goals,
            key=k,
            max_steps=exp.max_steps,
            oracle_stop=oracle_stop,
            keep_obs=keep_obs,
        )
        out[difficulty] = (jax.device_get(tr), np.asarray(goal_pose(goals, params))[:, :2])
    return out


OUTCOME_MARKERS = {"success": ("*", "tab:green"), "wrong_stop": ("s", "tab:red"), "no_stop": None}


def outcome(record, i: int) -> str:
    """``success`` (STOP within the success distance), ``wrong_stop`` or ``no_stop``."""
    if bool(record.success[i]):
        return "success"
    return "wrong_stop" if bool(record.stopped[i]) else "no_stop"


def trajectories_figure(traces: list[dict], scenes, path: Path) -> None:
    """One panel per scene: every traced episode in its own colour, its start (circle), goal
    (cross) and path; where it ended, a green star for a STOP within the success distance, a
    red square for a STOP elsewhere, nothing when it never stopped."""
    fig, axes = plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 5), squeeze=False)
    colours = plt.get_cmap("tab10").colors
    for ax, scene, by_bin in zip(axes[0], scenes, traces, strict=True):
        map_axes(ax, scene)
        n = ok = 0
        for tr, goal_xy in by_bin.values():
            steps = np.asarray(tr.record.steps)
            for i in range(steps.shape[0]):
                colour = colours[n % len(colours)]
                xy = np.asarray(tr.pose)[: steps[i] + 1, i, :2]
                ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.2, alpha=0.9)
                ax.plot(xy[0, 0], xy[0, 1], "o", color=colour, ms=5)
                ax.plot(goal_xy[i, 0], goal_xy[i, 1], "x", color=colour, ms=8, mew=2)
                end = OUTCOME_MARKERS[outcome(tr.record, i)]
                if end is not None:
                    ax.plot(xy[-1, 0], xy[-1, 1], end[0], color=end[1], ms=9, mec="k", mew=0.6)
                n += 1
                ok += outcome(tr.record, i) == "success"
        ax.set_title(f"{scene.name}: {ok} of {n} succeed\n({', '.join(by_bin)})")
    _save(fig, path)


def graph_figure(model, scenes, dataset, path: Path) -> None:
    """One panel per scene: vertices at their true (x, y), loop closures as lines."""
    fig, axes = plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 5), squeeze=False)
    rng = np.random.default_rng(0)
    for w, (ax, scene) in enumerate(zip(axes[0], scenes, strict=True)):
        g = model.graphs[scene.name]
        xy = dataset.pose[dataset.world == w][g.first_sample, :2]
        map_axes(ax, scene)
        draw_closures(ax, g, xy, rng)
        ax.scatter(xy[:, 0], xy[:, 1], c=xy.sum(1), cmap="viridis", s=3, zorder=3)
        ax.set_title(f"{scene.name}: {g.num_nodes} vertices, {int((~g.is_chain).sum())} closures")
    _save(fig, path)


def pca_figure(model, scenes, dataset, path: Path) -> None:
    """First two principal components of p+'s last hidden layer, coloured by x + y."""
    fig, axes = plt.subplots(1, len(scenes), figsize=(4 * len(scenes), 4), squeeze=False)
    for w, (ax, scene) in enumerate(zip(axes[0], scenes, strict=True)):
        g = model.graphs[scene.name]
        xy = dataset.pose[dataset.world == w][g.first_sample, :2]
        pc = principal_components(last_hidden(model, scene.name, g.codes, g.codes.mean(0)))
        ax.scatter(pc[:, 0], pc[:, 1], c=xy.sum(1), cmap="viridis", s=4)
        ax.set_title(f"{scene.name}: PCA of p+'s last layer")
        ax.set_xticks([])
        ax.set_yticks([])
    _save(fig, path)


def episode_frames(tr, i: int = 0, camera: int = 0) -> list[np.ndarray]:
    """RGB frames of episode ``i``: its camera at each step it ran, beside the goal image."""
    goal = np.asarray(tr.goal_obs)[i, camera]
    steps = int(np.asarray(tr.record.steps)[i])
    frames = []
    for t in range(max(steps, 1)):
        view = np.asarray(tr.obs)[t, i, camera]
        pair = np.concatenate([view, np.full((view.shape[0], 2, 3), 255, np.uint8), goal], 1)
        frames.append(np.repeat(np.repeat(pair, GIF_SCALE, 0), GIF_SCALE, 1))
    return frames


def save_gif(path: Path, frames: list[np.ndarray]) -> None:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    with atomic_path(path) as tmp:
        images[0].save(
            tmp,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=GIF_FRAME_MS,
            loop=0,
        )


def figures_run(exp: configs.IndoorNavExperiment, out: Path, episodes: int) -> dict:
    """Seed ``exp.seed`` of the run in ``out`` (its ``seed_S`` folder): the four figures."""
    timings = {}
    orc.check_trained(out)
    scenes, roles, names, world, params = orc.run_world(exp)
    k_data, k_train, k_eval = jax.random.split(jax.random.key(exp.seed), 3)
    t0 = time.perf_counter()
    dataset = group_by_world(explore(k_data, world, params, exp.explore, tuple(names)))
    model = orc.resume_model(exp, out, dataset, roles, names, k_train)
    timings["resume_s"] = time.perf_counter() - t0
    folder = out / "figures"
    t0 = time.perf_counter()
    traces = [
        trace_bins(model, world, params, exp, names, s, k_eval, episodes, keep_obs=s == 0)
        for s in range(len(names))
    ]
    timings["trace_s"] = time.perf_counter() - t0
    trajectories_figure(traces, scenes, folder / "trajectories.png")
    graph_figure(model, scenes, dataset, folder / "graph.png")
    pca_figure(model, scenes, dataset, folder / "pca.png")
    first_bin, _ = next(iter(traces[0].values()))
    save_gif(folder / "episode.gif", episode_frames(first_bin))
    outcomes = {
        name: {
            b: {
                "success": np.asarray(t.record.success).tolist(),
                "stopped": np.asarray(t.record.stopped).tolist(),
                "steps": np.asarray(t.record.steps).tolist(),
            }
            for b, (t, _) in by_bin.items()
        }
        for name, by_bin in zip(names, traces, strict=True)
    }
    return {"timings_s": timings, "episodes": outcomes}


def main(argv: list[str] | None = None) -> int:
    p = orc.tool_parser(__doc__)
    p.add_argument("--episodes", type=int, default=2, help="test episodes traced a bin a scene")
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be at least 1, got {args.episodes}")
    exp = orc.tool_experiment(args)
    record = {"seeds": {}}
    for seed in args.seeds:
        seed_exp = dataclasses.replace(exp, seed=seed)
        if args.episodes > seed_exp.episodes:
            p.error(f"--episodes {args.episodes}: the preset has {seed_exp.episodes} a bin")
        record["seeds"][f"seed_{seed}"] = figures_run(
            seed_exp, args.out / f"seed_{seed}", args.episodes
        )
    record.update(
        command="python -m experiments.indoor_figures " + " ".join(argv),
        preset=args.preset,
        device=device_name(),
        cpu=cpu_model(),
        git_commit=git_commit(),
    )
    write_json_atomic(args.out / "figures.json", record)
    for seed in args.seeds:
        folder = args.out / f"seed_{seed}" / "figures"
        print(f"wrote {folder}: trajectories.png, graph.png, pca.png, episode.gif")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
