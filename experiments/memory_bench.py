"""The memory claim, measured: graph memory and planning latency against O4A's p+ as data grows.

SPTM and ViNG keep a graph of the exploration data and query it at every step; O4A (thesis 4.2.3)
navigates with a network, p+, whose size and query cost do not depend on the data. This benchmark
explores one large maze (default: the shipped 51 x 81 ``random_maze``), trains SPTM's retrieval
network and ViNG's distance regressor on its first images (quick-preset sizes), then, for
growing prefixes of the data, builds both graphs and measures:

- ``nodes``, ``edges``: the graph's size;
- ``bytes``: one code per vertex (float32, what a method stores per image) plus the edge list;
- ``table_bytes``: the all-pairs next-hop table the jitted agents carry in the maze evaluation
  (``V^2`` entries of int16/int32; computed, and built only for the goal row here);
- ``query_ms``: the per-step planning query (localisation against every vertex + the waypoint
  along the shortest path), jitted, median over repeats, compilation timed apart (``compile_s``).
  Every vertex is scored, as SPTM and ViNG do with camera images: the exact saving the maze
  evaluation takes for byte-identical images does not apply to real cameras.

O4A's row is p+ (the per-environment memory; h and f are shared): its parameter count and bytes,
and the query over the candidate actions (f then P = p+ + repulsors, with the visited buffer).
p+ and f are evaluated at initialisation: their size and cost do not depend on their weights.

Command: ``python -m experiments.memory_bench`` (writes ``experiments/results/memory_scaling.{json,
md,png}``; about 20 minutes on 2 CPU cores, most of it training the two networks).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import configs
from experiments.provenance import cpu_model, device_name, git_commit, result_paths
from o4a_jax import baselines, pipeline
from o4a_jax import data as data_lib
from o4a_jax import graph as graph_lib
from o4a_jax import potential as pot
from o4a_jax.baselines import common, sptm, ving
from o4a_jax.baselines import topological as topo
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from o4a_jax.navigate import O4AAgent, O4AParams, O4AState
from o4a_jax.nets import make_backbone, make_forward_dynamics, make_geodesic_regressor
from o4a_jax.train import FitConfig
from sims.maze import env, explore, layout


@dataclasses.dataclass(frozen=True)
class MemoryBench:
    """The benchmark's settings.

    Attributes:
      maze: a layout name or file.
      image_size: camera pixels (at least the maze's larger side).
      trajectories, steps: exploration data, ``trajectories x steps`` images in all.
      sizes: the numbers of images the graphs are built from (prefixes of the data).
      train_images: the first images SPTM's and ViNG's networks are trained on.
      train_steps: their training steps (quick-preset sizes and batch).
      repeats: timed planning queries per size (the median is reported).
      seed: the run's seed.
    """

    maze: str = "random_maze"
    image_size: int = 96
    trajectories: int = 40
    steps: int = 1_000
    sizes: tuple[int, ...] = (2_500, 5_000, 10_000, 20_000, 40_000)
    train_images: int = 5_000
    train_steps: int = 1_000
    repeats: int = 30
    seed: int = 0

    def __post_init__(self):
        total = self.trajectories * self.steps
        if max(self.sizes) > total or self.train_images > total:
            raise ValueError(f"sizes and train_images must be at most the {total} images explored")


def explore_in_chunks(world, params, key, trajectories: int, steps: int, chunk: int = 5):
    """One world's dataset from ``trajectories`` walks, rendered ``chunk`` walks at a time."""
    parts = []
    for c, t0 in enumerate(range(0, trajectories, chunk)):
        n = min(chunk, trajectories - t0)
        cfg = explore.ExploreConfig(num_trajectories=n, steps_per_trajectory=steps, val_fraction=0)
        ds = explore.explore(world, params, jax.random.fold_in(key, c), cfg, name="bench")
        parts.append(dataclasses.replace(ds, traj=ds.traj + t0))
    fields = ("obs", "action", "traj", "step", "world", "pose", "split")
    arrays = {k: np.concatenate([getattr(p, k) for p in parts]) for k in fields}
    return data_lib.Dataset(**arrays, action_names=env.ACTION_NAMES, world_names=("bench",))


def _median_ms(fn, args, repeats: int) -> tuple[float, float]:
    """(compile + first call seconds, median milliseconds of later calls)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return compile_s, 1e3 * float(np.median(times))


def _query_arrays(graph: topo.TopologicalGraph, codes: np.ndarray, traj_first: np.ndarray):
    """GraphArrays with one code per vertex (no sharing of identical images) and no table:
    ``plan`` reads the goal's row from the agent state, never the all-pairs table."""
    v = graph.num_nodes
    v_pad = topo.padded_size(v)
    vertex_codes = np.zeros((v_pad, codes.shape[1]), np.float32)
    vertex_codes[:v] = codes[graph.node_image]

    def pad(x, fill):
        out = np.full(v_pad, fill, np.int32)
        out[:v] = x
        return jnp.asarray(out)

    return topo.GraphArrays(
        image_codes=jnp.asarray(vertex_codes),
        image_steer=jnp.zeros((v_pad, 1), jnp.float32),
        image_valid=jnp.asarray(np.arange(v_pad) < v),
        node_image=jnp.arange(v_pad, dtype=jnp.int32),
        node_traj=pad(traj_first[graph.node_sample], -1),
        node_sample=pad(graph.node_sample, -1),
        node_valid=jnp.asarray(np.arange(v_pad) < v),
        next_hop=jnp.zeros((1, v_pad), topo.table_dtype(v_pad)),
    )


def _goal_row(graph: topo.TopologicalGraph, goal: int) -> jnp.ndarray:
    row = topo.goal_next_hops(graph, goal)
    out = np.arange(topo.padded_size(graph.num_nodes), dtype=np.int32)
    out[: len(row)] = row
    return jnp.asarray(out)


def _graph_row(method, n, graph, code_dim, build_s, compile_s, query_ms) -> dict:
    v = graph.num_nodes
    return {
        "method": method,
        "num_images": n,
        "nodes": v,
        "edges": graph.num_edges,
        "bytes": int(v * code_dim * 4 + graph.num_edges * 12),
        "table_bytes": int(v * v * topo.table_dtype(v).itemsize),
        "query_ms": query_ms,
        "compile_s": compile_s,
        "build_s": build_s,
    }


def run(bench: MemoryBench, workdir: Path) -> list[dict]:
    quick = configs.baselines_quick()
    o4a_cfg = configs.maze_quick().o4a
    fit = FitConfig(bench.train_steps, 100, 0, 500)
    world, params = env.make_maze(layout.load(bench.maze), bench.image_size)
    key = jax.random.key(bench.seed)
    k_data, k_sptm, k_ving, k_o4a, k_query = jax.random.split(key, 5)
    t0 = time.perf_counter()
    ds = explore_in_chunks(world, params, k_data, bench.trajectories, bench.steps)
    print(f"explored {len(ds)} images in {time.perf_counter() - t0:.0f} s", flush=True)
    train_ds = ds.select(np.arange(len(ds)) < bench.train_images)
    roles = {"bench": "train"}
    sptm_cfg = dataclasses.replace(quick.sptm, fit=fit)
    ving_cfg = dataclasses.replace(quick.ving, fit=fit)
    t0 = time.perf_counter()
    reach = baselines.train_sptm(train_ds, roles, sptm_cfg, k_sptm, workdir / "checkpoints")
    temporal = baselines.train_ving(train_ds, roles, ving_cfg, k_ving, workdir / "checkpoints")
    train_s = time.perf_counter() - t0
    print(f"trained SPTM and ViNG in {train_s:.0f} s", flush=True)

    first, node_image = graph_lib.unique_observations(ds.obs)
    images = ds.obs[first]
    r_codes = pipeline.encode(reach.model.backbone, reach.params["backbone"], images)
    t_codes = pipeline.encode(temporal.model.backbone, temporal.params["backbone"], images)
    r_scores = topo.pair_scores(reach.score_fn(), reach.params["head"], r_codes, r_codes)
    t_dist = topo.pair_scores(temporal.score_fn(), temporal.params["head"], t_codes, t_codes)
    print(f"{len(images)} distinct images scored pairwise", flush=True)

    sptm_agent = sptm.SPTMAgent(reach.model, None, sptm_cfg.navigation)
    ving_agent = ving.ViNGAgent(temporal.model, None, ving_cfg.max_distance)
    sptm_plan, ving_plan = jax.jit(sptm_agent.plan), jax.jit(ving_agent.plan)

    # O4A: p+ (and f, to predict the candidates' codes) at quick-preset sizes.
    n = o4a_cfg.backbone.code_dim
    dynamics = make_forward_dynamics(o4a_cfg.heads, n, len(env.ACTION_NAMES))
    geodesic = make_geodesic_regressor(o4a_cfg.heads, n)
    k_f, k_p, k_x = jax.random.split(k_o4a, 3)
    o4a_params = O4AParams(
        backbone=None,
        dynamics=dynamics.init(k_f)["params"],
        geodesic=geodesic.init(k_p)["params"],
    )
    backbone = make_backbone(o4a_cfg.backbone, ds.obs.shape[1:])
    o4a = O4AAgent(backbone, dynamics, geodesic, o4a_cfg.navigation, len(env.ACTION_NAMES), n)
    x, x_goal = jax.random.normal(k_x, (2, n))
    buffer = pot.empty_buffer(o4a_cfg.navigation.buffer_size, n)
    for i in range(o4a_cfg.navigation.buffer_size):  # a full buffer of visited codes
        buffer = pot.push(buffer, x + 0.1 * jax.random.normal(jax.random.fold_in(k_x, i), (n,)))
    o4a_state = O4AState(x_goal=x_goal, buffer=buffer, x_last=x)
    o4a_query = jax.jit(o4a.candidate_potentials)
    p_count = sum(int(np.size(a)) for a in jax.tree.leaves(o4a_params.geodesic))

    rows = []
    rng = np.random.default_rng(bench.seed)
    for size in bench.sizes:
        prefix = ds.select(np.arange(len(ds)) < size)
        imgs = node_image[:size]
        traj_first, traj_last = common.trajectory_bounds(prefix.transitions())
        query_sample, goal_sample = (int(v) for v in rng.integers(1, size, 2))

        t0 = time.perf_counter()
        g = sptm.build_memory_graph(r_scores, imgs, traj_first, traj_last, sptm_cfg.graph)
        build_s = time.perf_counter() - t0
        arrays = _query_arrays(g, r_codes, traj_first)
        params_s = sptm.SPTMParams(reach.params, None, arrays, jnp.float32(0.9))
        state = sptm.SPTMState(
            x_goal=jnp.asarray(r_codes[imgs[goal_sample]]),
            next_to_goal=_goal_row(g, goal_sample),
            node=jnp.int32(query_sample - 1),  # the previous localisation: a local search
            waypoint=jnp.int32(0),
        )
        x_r = jnp.asarray(r_codes[imgs[query_sample]])
        compile_s, ms = _median_ms(sptm_plan, (params_s, state, x_r), bench.repeats)
        rows.append(_graph_row("sptm", size, g, r_codes.shape[1], build_s, compile_s, ms))

        t0 = time.perf_counter()
        g = ving.build_graph(t_dist, imgs, traj_last, ving_cfg.graph)
        build_s = time.perf_counter() - t0
        arrays = _query_arrays(g, t_codes, traj_first)
        params_v = ving.ViNGParams(temporal.params, None, arrays, jnp.float32(1.0))
        goal_vertex = int(rng.integers(g.num_nodes))
        state = ving.ViNGState(
            x_goal=jnp.asarray(t_codes[g.node_image[goal_vertex]]),
            goal=jnp.int32(goal_vertex),
            next_to_goal=_goal_row(g, goal_vertex),
            node=jnp.int32(0),
            waypoint=jnp.int32(0),
        )
        x_t = jnp.asarray(t_codes[imgs[query_sample]])
        compile_s, ms = _median_ms(ving_plan, (params_v, state, x_t), bench.repeats)
        rows.append(_graph_row("ving", size, g, t_codes.shape[1], build_s, compile_s, ms))

        compile_s, ms = _median_ms(o4a_query, (o4a_params, o4a_state, x), bench.repeats)
        rows.append(
            {
                "method": "o4a_p+",
                "num_images": size,
                "nodes": None,
                "edges": None,
                "bytes": 4 * p_count,
                "table_bytes": 0,
                "parameters": p_count,
                "query_ms": ms,
                "compile_s": compile_s,
                "build_s": 0.0,
            }
        )
        for r in rows[-3:]:
            print({k: r[k] for k in ("method", "num_images", "nodes", "edges", "bytes",
                                     "query_ms")}, flush=True)  # fmt: skip
    return rows


def table_md(rows: list[dict], header: str) -> str:
    lines = [
        header,
        "",
        "| method | images | nodes | edges | bytes | table bytes | query ms | compile s | build s"
        " |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        nodes = "-" if r["nodes"] is None else f"{r['nodes']:,}"
        edges = "-" if r["edges"] is None else f"{r['edges']:,}"
        lines.append(
            f"| {r['method']} | {r['num_images']:,} | {nodes} | {edges} | {r['bytes']:,} | "
            f"{r['table_bytes']:,} | {r['query_ms']:.2f} | {r['compile_s']:.1f} | "
            f"{r['build_s']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for method, style in (("sptm", "o-"), ("ving", "s-"), ("o4a_p+", "^-")):
        sub = [r for r in rows if r["method"] == method]
        n = [r["num_images"] for r in sub]
        axes[0].plot(n, [r["bytes"] for r in sub], style, label=method)
        axes[1].plot(n, [r["query_ms"] for r in sub], style, label=method)
    for ax, label in zip(axes, ("memory (bytes)", "planning query (ms)"), strict=True):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("exploration images")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("Graph memory and planning latency vs O4A's p+")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.memory_bench", description=__doc__)
    p.add_argument("--maze", default=MemoryBench.maze)
    p.add_argument("--image-size", type=int, default=MemoryBench.image_size)
    p.add_argument("--trajectories", type=int, default=MemoryBench.trajectories)
    p.add_argument("--steps", type=int, default=MemoryBench.steps)
    p.add_argument("--sizes", type=int, nargs="+", default=list(MemoryBench.sizes))
    p.add_argument("--train-images", type=int, default=MemoryBench.train_images)
    p.add_argument("--train-steps", type=int, default=MemoryBench.train_steps)
    p.add_argument("--repeats", type=int, default=MemoryBench.repeats)
    p.add_argument("--workdir", type=Path, default=Path("runs/memory_bench"))
    p.add_argument("--out", type=Path, default=Path("experiments/results/memory_scaling"))
    args = p.parse_args(argv)
    bench = MemoryBench(
        maze=args.maze,
        image_size=args.image_size,
        trajectories=args.trajectories,
        steps=args.steps,
        sizes=tuple(args.sizes),
        train_images=args.train_images,
        train_steps=args.train_steps,
        repeats=args.repeats,
    )
    given = sys.argv[1:] if argv is None else list(argv)
    command = " ".join(["python -m experiments.memory_bench", *given])
    load_start, t0 = os.getloadavg(), time.perf_counter()
    rows = run(bench, args.workdir)
    wall = time.perf_counter() - t0
    record = {
        "benchmark": "graph memory and planning latency vs O4A's p+ (issue 11, item 5)",
        "command": command,
        "git_commit": git_commit(),
        "device": device_name(),
        "cpu_model": cpu_model(),
        "load_average_start": list(load_start),
        "load_average_end": list(os.getloadavg()),
        "wall_clock_s": wall,
        "config": dataclasses.asdict(bench),
        "rows": rows,
    }
    json_path, md_path, png_path = result_paths(args.out, ".json", ".md", ".png")
    write_json_atomic(json_path, record)
    header = (
        f"### Graph memory and planning latency vs O4A's p+ ({bench.maze}, "
        f"{bench.image_size} px, {cpu_model()})\n\n`{command}` at commit {git_commit()}; "
        f"{wall:.0f} s wall clock; 1-minute load average {load_start[0]:.1f} at the start, "
        f"{os.getloadavg()[0]:.1f} at the end (latencies measured under that load)."
    )
    write_text_atomic(md_path, table_md(rows, header))
    plot(rows, png_path)
    print(table_md(rows, header))
    return 0


if __name__ == "__main__":
    sys.exit(main())
