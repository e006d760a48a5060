"""Benchmark of the MJX indoor simulator: env-steps/s with physics, two cameras and range sensing.

One command does everything (compile, warm-up, timing) and appends its rows to
``experiments/results/indoor_sim_bench.{json,md}`` (rows of other devices are kept):

    python -m experiments.indoor_bench --device-label auto \
        --envs 1,16,256,1024,4096,16384 --res 64,96

Each row times ``vmap(env.step)`` inside one jitted ``fori_loop`` of random actions (STOP
excluded so episodes keep going) on a procedural apartment; compile time is measured apart
(ahead-of-time ``lower().compile()``), steady state is the best of ``--repeats`` timed runs.
Expected: an H100 reaches >= 200,000 env-steps/s at 96x96 with 16,384 environments; a 2-core
CPU a few hundred. Rows stop being started once ``--budget-s`` seconds have passed.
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

RESULTS = Path(__file__).resolve().parent / "results" / "indoor_sim_bench"


def make_env(scene, res: int):
    from sims.indoor import IndoorConfig, IndoorEnv
    from sims.render import RenderConfig

    config = IndoorConfig(
        image=RenderConfig(height=res, width=res, hfov_deg=90.0, max_dist=60.0),
        goal_field=False,
        episode_length=10**9,
    )
    env = IndoorEnv(scene, config)
    # 16 distinct start poses, tiled to any number of environments (one reset compile per env)
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    starts = jax.block_until_ready(
        reset(jax.random.split(jax.random.key(0), 16), env.default_params())
    )
    return env, starts


def bench_row(env, starts, num_envs: int, steps_target_s: float, repeats: int) -> dict:
    from sims.indoor import ROTATE_RIGHT

    config = env.config
    reps = -(-num_envs // 16)
    state = jax.tree.map(lambda x: jnp.concatenate([x] * reps)[:num_envs], starts)
    # distinct keys per environment (the tiled keys would repeat every 16)
    ps = state.pipeline_state
    state = state.replace(
        pipeline_state=ps.replace(key=jax.random.split(jax.random.key(9), num_envs))
    )
    jax.block_until_ready(state)

    def run(state, key, num_steps):
        def body(i, carry):
            s, k = carry
            k, sub = jax.random.split(k)
            actions = jax.random.randint(sub, (num_envs,), 1, ROTATE_RIGHT + 1)  # no STOP
            return jax.vmap(env.step)(s, actions), k

        return jax.lax.fori_loop(0, num_steps, body, (state, key))[0]

    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(state, jax.random.key(1), 1).compile()
    compile_s = time.perf_counter() - t0
    # warm-up, then size the timed run to about steps_target_s
    t0 = time.perf_counter()
    state = jax.block_until_ready(compiled(state, jax.random.key(2), 2))
    per_step = max((time.perf_counter() - t0) / 2, 1e-6)
    num_steps = int(min(1000, max(3, math.ceil(steps_target_s / per_step))))
    best = math.inf
    for r in range(repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(compiled(state, jax.random.key(3 + r), num_steps))
        best = min(best, time.perf_counter() - t0)
    collisions = float(jnp.mean(state.pipeline_state.collisions))
    rate = num_envs * num_steps / best
    cams = len(config.cameras)
    return {
        "num_envs": num_envs,
        "resolution": config.image.height,
        "cameras": cams,
        "env_steps_per_s": round(rate, 1),
        "images_per_s": round(rate * cams, 1),
        "compile_s": round(compile_s, 2),
        "steps_timed": num_steps,
        "range_rays": config.num_range_rays,
        "substeps": config.substeps,
        "scene_boxes": int(len(env.scenes[0].boxes)),
        "mean_collisions": round(collisions, 2),
    }


def markdown(rows: list[dict]) -> str:
    lines = [
        "# Indoor simulator benchmark",
        "",
        "Env-steps/s of `vmap(IndoorEnv.step)` with MJX physics, front + back RGB cameras and a",
        "16-ray range sensor (procedural apartment). Compile time measured separately.",
        "",
        "| device | envs | res | cameras | env-steps/s | images/s | compile s | command |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['device']} | {r['num_envs']} | {r['resolution']} | {r['cameras']} | "
            f"{r['env_steps_per_s']:,.0f} | {r['images_per_s']:,.0f} | {r['compile_s']:.1f} | "
            f"`{r['command']}` |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device-label", default="auto", help="device name for the rows")
    parser.add_argument("--envs", default="1,16,256", help="comma-separated env counts")
    parser.add_argument("--res", default="64,96", help="comma-separated square image sizes")
    parser.add_argument("--scene", default="apartment_0", help="scene name or map YAML")
    parser.add_argument("--seconds", type=float, default=2.0, help="target length of a timed run")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--budget-s", type=float, default=450.0, help="start no row after this")
    parser.add_argument("--out", default=str(RESULTS), help="output path without suffix")
    args = parser.parse_args(argv)

    from sims.indoor import load_scene

    started = time.perf_counter()
    device = device_name(args.device_label)
    command = "python -m experiments.indoor_bench " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    commit = git_commit(Path(__file__).resolve().parents[1])
    scene = load_scene(args.scene)
    envs = [int(v) for v in args.envs.split(",")]
    resolutions = [int(v) for v in args.res.split(",")]
    out = Path(args.out)
    json_path = out.with_suffix(".json")
    old = json.loads(json_path.read_text()).get("rows", []) if json_path.is_file() else []
    rows = []
    print(f"{'device':<28} {'envs':>6} {'res':>4} {'steps/s':>12} {'images/s':>12} {'compile':>8}")
    # the target configuration (largest images, most environments) first, so that a run cut by
    # the budget still measures it
    for res in sorted(resolutions, reverse=True):
        env = starts = None
        for n in sorted(envs, reverse=True):
            if time.perf_counter() - started > args.budget_s:
                print(f"budget of {args.budget_s} s spent: skipping res {res}, {n} envs")
                continue
            try:
                if env is None:
                    env, starts = make_env(scene, res)
                row = bench_row(env, starts, n, args.seconds, args.repeats)
            except Exception as e:  # a row that fails (e.g. out of memory) must not lose the rest
                print(f"res {res}, {n} envs failed: {type(e).__name__}: {str(e)[:300]}")
                continue
            row.update(
                device=device,
                scene=scene.name,
                command=command,
                commit=commit,
                date=time.strftime("%Y-%m-%d %H:%M:%S"),
            )
            rows.append(row)
            print(
                f"{device[:28]:<28} {n:>6} {res:>4} {row['env_steps_per_s']:>12,.0f} "
                f"{row['images_per_s']:>12,.0f} {row['compile_s']:>7.1f}s",
                flush=True,
            )
    keys = {(r["device"], r["num_envs"], r["resolution"]) for r in rows}
    merged = [r for r in old if (r["device"], r["num_envs"], r["resolution"]) not in keys] + rows
    merged.sort(key=lambda r: (r["device"], r["resolution"], r["num_envs"]))
    doc = {
        "benchmark": "indoor_sim",
        "rows": merged,
        "command": command,
        "commit": commit,
        "device": device,
        "wall_s": round(time.perf_counter() - started, 1),
    }
    _write_atomic(json_path, json.dumps(doc, indent=1) + "\n")
    _write_atomic(out.with_suffix(".md"), markdown(merged))
    print(f"wrote {json_path} and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
