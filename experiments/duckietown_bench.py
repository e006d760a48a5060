"""Rendering throughput of Duckiebot camera frames with per-pixel labels (480p by default).

One command does everything (compile, warm-up, timing) and merges its rows into
``experiments/results/duckietown_render_bench.{json,md}`` (rows of other devices are kept):

    python -m experiments.duckietown_bench --device-label auto --batch 1,4 --res 480p
    python -m experiments.duckietown_bench --device-label auto --batch 1,16,64,256 --res 480p

Each row renders ``vmap(env.camera)`` (RGB + class map) of ``batch`` robots at distinct lane
poses of ``--map`` (loop_obstacles: road texture and on-road objects) inside one jitted
``fori_loop`` that moves the robots along their lanes every frame; compile time is measured
apart (ahead-of-time ``lower().compile()``), steady state is the best of ``--repeats`` runs.
Expected: a 2-core CPU renders a few 480p frames/s; an H100 thousands. Rows stop being
started after ``--budget-s`` seconds (default 240, under 5 minutes in all).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from experiments.provenance import device_name, git_commit
from experiments.provenance import write_text_atomic as _write_atomic

RESULTS = Path(__file__).resolve().parent / "results" / "duckietown_render_bench"


def bench_row(env, batch: int, target_s: float, repeats: int) -> dict:
    from sims.duckietown import lane_pose

    geo = env.lanes
    world, params = env.world, env.params
    progress = (jnp.arange(batch) + 0.5) * geo.num_tiles / batch
    direction = jnp.where(jnp.arange(batch) % 2 == 0, 1.0, -1.0)

    def run(progress, num_frames):
        def body(i, carry):
            progress, checksum = carry
            poses = jax.vmap(lambda p, d: lane_pose(geo, p, d))(progress, direction)
            frames = jax.vmap(lambda pose: world.camera_at(pose, 0, params))(poses)
            checksum = checksum + jnp.sum(frames.label) + jnp.sum(frames.rgb[..., 0])
            return progress + 0.01, checksum

        return jax.lax.fori_loop(0, num_frames, body, (progress, jnp.int32(0)))

    t0 = time.perf_counter()
    compiled = jax.jit(run, static_argnums=1).lower(progress, 1).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(progress))
    per_call = max(time.perf_counter() - t0, 1e-6)
    loops = int(min(200, max(1, math.ceil(target_s / per_call))))
    timed = jax.jit(run, static_argnums=1).lower(progress, loops).compile()
    jax.block_until_ready(timed(progress))
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(timed(progress))
        best = min(best, time.perf_counter() - t0)
    cfg = env.duck_config
    return {
        "batch": batch,
        "resolution": f"{cfg.height}p",
        "height": cfg.height,
        "width": cfg.width,
        "frames_per_s": round(batch * loops / best, 2),
        "ms_per_frame": round(1000 * best / (batch * loops), 3),
        "compile_s": round(compile_s, 2),
        "frames_timed": batch * loops,
        "labels": True,
        "scene_geoms": int(params.scenes.geoms.pos.shape[1]),
    }


def markdown(rows: list[dict]) -> str:
    lines = [
        "# Duckietown rendering benchmark",
        "",
        "Frames/s of `vmap(DuckietownEnv.camera_at)`: RGB + per-pixel class map of the Duckiebot",
        "camera (4:3, VFOV 75 deg) on loop_obstacles (textured road + on-road objects), poses",
        "moving along the lanes every frame. Compile time measured separately (AOT).",
        "",
        "| device | res | batch | frames/s | ms/frame | compile s | command |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['device']} | {r['height']}x{r['width']} | {r['batch']} | {r['frames_per_s']} "
            f"| {r['ms_per_frame']} | {r['compile_s']} | `{r['command']}` |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device-label", default="auto", help="'auto' or a name for the rows")
    p.add_argument("--batch", default="1,4", help="comma-separated numbers of cameras")
    p.add_argument("--res", default="480p", help="comma-separated 240p / 480p / 960p / heights")
    p.add_argument("--map", default="loop_obstacles")
    p.add_argument("--target-s", type=float, default=3.0, help="seconds per timed run")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--budget-s", type=float, default=240.0)
    p.add_argument("--out", default=str(RESULTS), help="results path without suffix")
    args = p.parse_args(argv)

    from sims.duckietown import DuckietownConfig, DuckietownEnv, image_size

    device = device_name(args.device_label)
    command = "python -m experiments.duckietown_bench " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    commit = git_commit(Path(__file__).resolve().parents[1])
    out = Path(args.out)
    old = (
        json.loads(out.with_suffix(".json").read_text())["rows"]
        if out.with_suffix(".json").is_file()
        else []
    )
    rows = [r for r in old if r["device"] != device]
    start = time.perf_counter()
    for res in args.res.split(","):
        height, width = image_size(res)
        env = DuckietownEnv(args.map, DuckietownConfig(height=height, width=width))
        for batch in (int(b) for b in args.batch.split(",")):
            if time.perf_counter() - start > args.budget_s:
                print(f"budget of {args.budget_s} s spent; skipping {res} batch {batch}")
                continue
            row = bench_row(env, batch, args.target_s, args.repeats)
            row.update(device=device, command=command, git_commit=commit, map=args.map)
            rows.append(row)
            print(json.dumps(row), flush=True)
    _write_atomic(out.with_suffix(".json"), json.dumps({"rows": rows}, indent=2) + "\n")
    _write_atomic(out.with_suffix(".md"), markdown(rows))
    print(f"wrote {out}.json / .md ({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
