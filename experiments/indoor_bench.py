"""Benchmark of the MJX indoor world: physics alone, rendering alone and the full step.

One command does everything (compile, warm-up, timing) and merges its rows into
``experiments/results/indoor_sim_bench.{json,md}`` (rows of other devices are kept; the files
are rewritten after every row, so a run cut short keeps what it measured):

    python -m experiments.indoor_bench --device-label auto \\
        --envs 1,16,256,1024,4096,16384 --res 96,64 --parts full,physics,render

Parts, each ``vmap``-ed over ``num_envs`` environments inside one jitted ``fori_loop`` of random
actions (STOP excluded so the robots keep moving) on a procedural apartment:

- ``physics``: ``IndoorWorld.physics_step`` (contact slots + MJX substeps), no sensors, no
  cameras (the resolution column is 0);
- ``render``: ``observe`` (front + back cameras) at poses turned every iteration, no physics;
- ``full``: ``step`` (physics, 16-ray range sensor, A_free) then ``observe``.

Compile time is measured apart (ahead-of-time ``lower().compile()``, one compile per row: the
step count is an argument of the loop); steady state is the best of ``--repeats`` timed runs of
about ``--seconds`` each. ``bytes_per_env`` is the world state of one environment;
``device_bytes_per_env`` the compiled program's arguments, outputs and temporaries divided by
the environments (XLA's memory analysis); ``flops_per_env_step`` and
``bytes_accessed_per_env_step`` come from XLA's cost analysis of one step's HLO (before fusion:
an upper bound on the bytes a fused GPU program moves; MJX's solver loops are counted once).
Rows run in the order the target needs (full 96 px first, sizes ascending within a part); a row
whose expected cost would overrun ``--budget-s`` is skipped and the results written so far stay.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from experiments.provenance import cpu_model, device_name, git_commit, result_paths
from experiments.provenance import write_text_atomic as _write_atomic

RESULTS = Path(__file__).resolve().parent / "results" / "indoor_sim_bench"
PARTS = ("full", "physics", "render")
# the H100's limits the floor is computed against
H100_FP32_FLOPS = 60e12  # non-tensor-core fp32, FLOP/s (SXM: 67 TFLOP/s peak)
H100_BANDWIDTH = 3.0e12  # HBM3, bytes/s (SXM: 3.35 TB/s peak)


def make_world(scene_name: str, res: int):
    from sims.indoor import IndoorConfig, load_scene, make_indoor
    from sims.render import RenderConfig

    config = IndoorConfig(image=RenderConfig(height=res, width=res, hfov_deg=90.0, max_dist=60.0))
    scene = load_scene(scene_name)
    world, params = make_indoor(scene, config)
    return scene, world, params


def initial_states(world, params, num_envs: int):
    """``num_envs`` states at distinct random starts (one compiled reset for any count)."""
    keys = jax.random.split(jax.random.key(0), num_envs)
    return jax.block_until_ready(jax.jit(jax.vmap(world.reset, (0, None)))(keys, params))


def program(world, part: str, num_envs: int):
    """``run(carry, key, params, num_steps) -> carry`` of one part."""
    from sims.indoor import ROTATE_RIGHT

    step = jax.vmap(world.step, (None, 0, 0, None))
    physics = jax.vmap(world.physics_step, (None, 0, 0, None))
    observe = jax.vmap(world.observe, (0, None))

    def body(carry, key, params):
        state, obs = carry
        actions = jax.random.randint(key, (num_envs,), 1, ROTATE_RIGHT + 1)  # no STOP
        if part == "physics":
            return physics(None, state, actions, params), obs
        if part == "render":
            qpos = state.data.qpos.at[:, 2].add(0.05)  # turn the cameras: new images each time
            state = state.replace(data=state.data.replace(qpos=qpos))
            return state, observe(state, params)
        state = step(None, state, actions, params)
        return state, observe(state, params)

    def run(carry, key, params, num_steps):
        def loop(i, c):
            return body(c, jax.random.fold_in(key, i), params)

        return jax.lax.fori_loop(0, num_steps, loop, carry)

    return body, run


def bench_row(
    world, params, states, part: str, num_envs: int, seconds: float, repeats: int, analyse: bool
):
    cfg = world.config
    cams = len(cfg.cameras)
    obs0 = jnp.zeros((num_envs,) + (cams, cfg.image.height, cfg.image.width, 3), jnp.uint8)
    if part == "physics":
        obs0 = jnp.zeros((num_envs, 1), jnp.uint8)
    carry = (states, obs0)
    body, run = program(world, part, num_envs)
    key = jax.random.key(1)
    cost = {}
    if analyse:  # XLA's cost analysis of one compiled (fused) step
        cost = jax.jit(body).lower(carry, key, params).compile().cost_analysis() or {}
        cost = cost[0] if isinstance(cost, list | tuple) else cost
    # one compile: the step count is an argument of the loop
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(carry, key, params, 1).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    t0 = time.perf_counter()
    carry = jax.block_until_ready(compiled(carry, key, params, 2))  # warm-up, sizes the run
    per_step = max((time.perf_counter() - t0) / 2, 1e-6)
    num_steps = int(min(1000, max(3, math.ceil(seconds / per_step))))
    best = math.inf
    for r in range(repeats):
        t0 = time.perf_counter()
        carry = jax.block_until_ready(compiled(carry, jax.random.key(2 + r), params, num_steps))
        best = min(best, time.perf_counter() - t0)
    rate = num_envs * num_steps / best
    device_bytes = None
    if mem is not None:
        device_bytes = (
            mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
        )
    flops = float(cost.get("flops", 0.0))
    accessed = float(cost.get("bytes accessed", 0.0))
    floor_rate = num_envs / max(flops / H100_FP32_FLOPS, accessed / H100_BANDWIDTH, 1e-30)
    analysed = {
        "flops_per_env_step": round(flops / num_envs, 1),
        "bytes_accessed_per_env_step": round(accessed / num_envs, 1),
        "h100_floor_env_steps_per_s": round(floor_rate, 1),
    }
    state = carry[0]
    return {
        "part": part,
        "num_envs": num_envs,
        "resolution": 0 if part == "physics" else cfg.image.height,
        "cameras": 0 if part == "physics" else cams,
        "env_steps_per_s": round(rate, 1),
        "images_per_s": 0.0 if part == "physics" else round(rate * cams, 1),
        "bytes_per_env": world.state_bytes(params),
        "device_bytes_per_env": None if device_bytes is None else int(device_bytes / num_envs),
        "compile_s": round(compile_s, 2),
        "steps_timed": num_steps,
        "seconds_timed": round(best, 3),
        **(analysed if analyse else {}),
        "substeps": cfg.substeps,
        "contact_slots": [world.robot.box_slots, world.robot.cylinder_slots],
        "range_rays": cfg.num_range_rays,
        "renderer": cfg.renderer,
        "mean_collisions": round(float(jnp.mean(state.collisions)), 2),
    }


def markdown(rows: list[dict]) -> str:
    lines = [
        "# Indoor simulator benchmark",
        "",
        "`python -m experiments.indoor_bench`: env-steps/s of the MJX indoor world on a",
        "procedural apartment (apartment_0: 29 wall boxes, 4 furniture boxes, a round table).",
        "`physics`: contact slots + MJX substeps (3: 2 driving, 1 settling), no sensors;",
        "`render`: front + back RGB cameras (column caster); `full`: physics, 16-ray range",
        "sensor, A_free and both cameras. Compile time measured apart (AOT). `state B` is one",
        "environment's world state; `device B/env` the compiled program's arguments, outputs",
        "and temporaries per environment (XLA memory analysis). Before this design (commit",
        "f18a829: scenes in the state, a batched MJX model) the H100 ran 45,294 full env-steps/s",
        "at 4,096 environments and 96 px, and 16,384 environments ran out of memory.",
        "",
        "| device | part | envs | res | env-steps/s | images/s | state B | device B/env "
        "| compile s | cpu | load |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in rows:
        dev_b = r.get("device_bytes_per_env")
        lines.append(
            f"| {r['device']} | {r['part']} | {r['num_envs']} | {r['resolution']} | "
            f"{r['env_steps_per_s']:,.0f} | {r['images_per_s']:,.0f} | {r['bytes_per_env']} | "
            f"{'-' if dev_b is None else f'{dev_b:,}'} | {r['compile_s']:.1f} | "
            f"{r.get('cpu', '')} | {r.get('load_avg', '')} |"
        )
    lines += [
        "",
        "## The floor: what one env-step costs against an H100",
        "",
        "XLA's cost analysis of one compiled step (per environment, at the first batch of at",
        "least 256 environments; MJX's solver loops counted once, so physics is undercounted) and",
        f"the rate the H100's limits would allow ({H100_FP32_FLOPS / 1e12:.0f} TFLOP/s fp32",
        f"non-tensor, {H100_BANDWIDTH / 1e12:.0f} TB/s): max(FLOPs / peak, bytes / bandwidth).",
        "",
        "| device | part | res | envs | FLOP / env-step | bytes / env-step | floor env-steps/s "
        "| measured | share of floor |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    best = {}
    for r in rows:
        key = (r["device"], r["part"], r["resolution"])
        if "flops_per_env_step" in r:
            best[key] = r
    for key in sorted(best):
        r = best[key]
        floor = r.get("h100_floor_env_steps_per_s") or 0.0
        share = r["env_steps_per_s"] / floor if floor else 0.0
        lines.append(
            f"| {r['device']} | {r['part']} | {r['resolution']} | {r['num_envs']} | "
            f"{r.get('flops_per_env_step', 0):,.0f} | "
            f"{r.get('bytes_accessed_per_env_step', 0):,.0f} | {floor:,.0f} | "
            f"{r['env_steps_per_s']:,.0f} | {share:.1%} |"
        )
    lines += [
        "",
        "Per env-step at 96 px the cameras cast 2 x 96 x 96 = 18,432 pixel rays but only",
        "2 x 96 = 192 column rays in the plane: each column meets the walls once (a 2-D slab",
        "test per wall box, ~25 FLOP), each pixel solves a height test per piece of furniture",
        "(~25 FLOP each) and is shaded (texture lookup, pattern, two lights, ~200 FLOP). XLA",
        "counts ~10 MFLOP per env-step (~560 FLOP a pixel): a compute floor of ~6 M env-steps/s",
        "on an H100. What bounds a camera is the bytes it moves: 55 KB of images per env-step",
        "at the least (~55 M env-steps/s at 3 TB/s), ~5.6 MB as XLA fuses it for the CPU",
        "(~0.5 M env-steps/s: per-pixel intermediates in memory); XLA's GPU fusion keeps more",
        "of them in registers, so the GPU rows' cost analysis is the number to read. The",
        "physics is 3 MJX steps of a 3-DoF robot against a few contact slots (5 box and 1",
        "capsule slot on apartment_0: sphere-box and sphere-capsule tests, a Newton solve with",
        "4 iterations): some 20-40 kFLOP, but hundreds of small kernels per step, each reading",
        "and writing parts of the 2.7 KB MJX data, so kernel count and memory round trips bound",
        "it, not FLOPs; a scratch MJX planar robot ran 1.55 M physics steps/s at 8,192 envs",
        "(REFERENCE.md), about 0.5 M actions/s at 3 steps each: on the GPU the physics is the",
        "part that bounds the full step, on the CPU the cameras are.",
        "",
        "CPU rows: the shared 2-core development machine (AMD EPYC), measured under load",
        "(the load column: up to six engineers at once), so they compare only within a run.",
        "Commands:",
        "",
    ]
    lines += sorted({f"    {r['command']}" for r in rows})
    return "\n".join(lines) + "\n"


def write(out: Path, rows: list[dict], old: list[dict], meta: dict) -> None:
    keys = {(r["device"], r["part"], r["num_envs"], r["resolution"]) for r in rows}
    merged = [
        r
        for r in old
        if "part" in r and (r["device"], r["part"], r["num_envs"], r["resolution"]) not in keys
    ] + rows
    merged.sort(key=lambda r: (r["device"], r["part"], r["resolution"], r["num_envs"]))
    doc = {"benchmark": "indoor_sim", "rows": merged, **meta}
    json_path, md_path = result_paths(out)
    _write_atomic(json_path, json.dumps(doc, indent=1) + "\n")
    _write_atomic(md_path, markdown(merged))


def plan(parts, resolutions, envs):
    """(part, res, num_envs) in the order the target needs: full at the largest resolution
    first, then physics (any resolution), then the rest; sizes ascending within each."""
    order = []
    res_desc = sorted(resolutions, reverse=True)
    for part in sorted(parts, key=PARTS.index):
        part_res = res_desc[:1] if part == "physics" else res_desc
        for res in part_res:
            order.append((part, res))
    first = [o for o in order if o[0] == "full" and o[1] == res_desc[0]]
    rest = [o for o in order if o not in first]
    rest.sort(key=lambda o: (o[0] != "physics", -o[1], PARTS.index(o[0])))
    return [(p, r, n) for p, r in first + rest for n in sorted(envs)]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device-label", default="auto", help="device name for the rows")
    parser.add_argument("--envs", default="1,16,256", help="comma-separated env counts")
    parser.add_argument("--res", default="64,96", help="comma-separated square image sizes")
    parser.add_argument("--parts", default="full,physics,render", help="of " + ",".join(PARTS))
    parser.add_argument("--scene", default="apartment_0", help="scene name or map YAML")
    parser.add_argument("--seconds", type=float, default=2.0, help="target length of a timed run")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--budget-s", type=float, default=450.0, help="start no row past this")
    parser.add_argument("--skip-done", action="store_true", help="skip rows already written")
    parser.add_argument("--commit", default=None, help="git commit (default: read from .git)")
    parser.add_argument("--out", default=str(RESULTS), help="output path without suffix")
    args = parser.parse_args(argv)

    started = time.perf_counter()
    device = device_name(args.device_label)
    command = "python -m experiments.indoor_bench " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    commit = args.commit or git_commit(Path(__file__).resolve().parents[1])
    parts = [p for p in args.parts.split(",") if p]
    bad = [p for p in parts if p not in PARTS]
    if bad:
        parser.error(f"unknown parts {bad} (of {PARTS})")
    envs = [int(v) for v in args.envs.split(",")]
    resolutions = [int(v) for v in args.res.split(",")]
    out = Path(args.out)
    json_path, md_path = result_paths(out)
    old = json.loads(json_path.read_text()).get("rows", []) if json_path.is_file() else []
    done = {(r["device"], r.get("part"), r["num_envs"], r["resolution"]) for r in old}
    meta = {"device": device, "cpu": cpu_model(), "commit": commit}
    rows: list[dict] = []
    worlds: dict[int, tuple] = {}
    states: dict[str, object] = {}
    cost_of: dict[str, float] = {}  # the last row's total seconds per part
    analysed: set[tuple[str, int]] = set()  # (part, res) with a cost analysis
    print(f"{'part':<8} {'envs':>6} {'res':>4} {'env-steps/s':>12} {'images/s':>12} {'compile':>8}")
    for part, res, n in plan(parts, resolutions, envs):
        row_res = 0 if part == "physics" else res
        if args.skip_done and (device, part, n, row_res) in done:
            continue
        elapsed = time.perf_counter() - started
        expect = 1.5 * cost_of.get(part, 0.0)
        if elapsed + expect > args.budget_s:
            print(f"budget of {args.budget_s:.0f} s: skipping {part} {res} px, {n} envs")
            continue
        t_row = time.perf_counter()
        try:
            if res not in worlds:
                worlds[res] = make_world(args.scene, res)
            scene, world, params = worlds[res]
            if "all" not in states:  # one reset of the most environments, sliced for fewer
                states["all"] = initial_states(world, params, max(envs))
            batch = jax.tree.map(lambda x, n=n: x[:n], states["all"])
            analyse = (part, res) not in analysed and (n >= 256 or n == max(envs))
            row = bench_row(world, params, batch, part, n, args.seconds, args.repeats, analyse)
            analysed |= {(part, res)} if analyse else set()
        except Exception as e:  # a failed row (e.g. out of memory) must not lose the rest
            print(f"{part} {res} px, {n} envs failed: {type(e).__name__}: {str(e)[:300]}")
            continue
        cost_of[part] = time.perf_counter() - t_row
        row.update(
            device=device,
            scene=scene.name,
            command=command,
            commit=commit,
            cpu=cpu_model(),
            load_avg=round(os.getloadavg()[0], 2),
            date=time.strftime("%Y-%m-%d %H:%M:%S"),
        )
        rows.append(row)
        write(out, rows, old, {**meta, "wall_s": round(time.perf_counter() - started, 1)})
        print(
            f"{part:<8} {n:>6} {row['resolution']:>4} {row['env_steps_per_s']:>12,.0f} "
            f"{row['images_per_s']:>12,.0f} {row['compile_s']:>7.1f}s",
            flush=True,
        )
    write(out, rows, old, {**meta, "wall_s": round(time.perf_counter() - started, 1)})
    print(f"wrote {json_path} and {md_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
