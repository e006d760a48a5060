"""Where an indoor preset's local step (h + f-dagger, one batch) spends its time, against its floor.

The paper preset's local stage is the protocol's longest: 5,000 steps of 512 anchors with their
positives and negatives through both cameras (5,120 images), 57.8 ms a step on an H200
(``indoor_paper_local_gpu.md``). This times, for one preset's networks and batch, each piece of
the step as its own jitted program, on random images (the step's cost does not depend on their
content):

- ``step``: the whole train step (``train.make_local_step``, the preset's augmentations);
- ``step_no_augment``: the same step without them;
- ``augment``: the augmentations alone on the step's images;
- ``backbone_fwd``: h forward alone (train-mode batch norm) on the step's images.

Each row has its compile time (lowering and compiling, measured apart) and the median of
``--steps`` timed calls after one warm-up. FLOPs are counted from the traced programs
(:func:`jaxpr_flops`: every convolution and matmul, two FLOPs a multiply-add, forward and
backward, h, the heads and the forward term), the same on every device. XLA's own counts
(``xla_flops``, kept in the rows) are not used: on a GPU they leave out the convolutions, which
run as cuDNN calls (31.7 GFLOP for h's forward at the paper preset on an H200, about a
hundredth of the traced count), and on the CPU the backward pass of the custom convolution
(``o4a_jax.nets.conv``). The step's floor is its traced FLOPs over the device's dense bfloat16
peak, where the device is one of ``PEAK_TFLOPS``'s (NVIDIA's datasheet figures). Writes
``OUT.json`` and ``OUT.md``.

    python -m experiments.local_step_bench --preset paper --out experiments/results/local_step_gpu
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np
from jax._src.interpreters import partial_eval as pe  # dce_jaxpr: no public form

from experiments import configs
from experiments.provenance import cpu_model, device_name, git_commit, result_paths
from o4a_jax import pipeline, train
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from sims.indoor import ACTION_NAMES

# dense bfloat16 tensor-core peaks, TFLOP/s (NVIDIA H100 / H200 SXM datasheets)
PEAK_TFLOPS = {"H100": 989.0, "H200": 989.0}
SAMPLES = 8192  # random samples the batches are drawn from


def peak_tflops(device: str) -> float | None:
    """The dense bfloat16 peak of a device named ``device``, or None if not listed."""
    return next((v for k, v in PEAK_TFLOPS.items() if k in device), None)


def jaxpr_flops(jaxpr) -> float:
    """FLOPs of the convolutions and matmuls of a (closed) jaxpr, two a multiply-add, its
    sub-programs included: a ``scan`` body counts ``length`` times, a ``cond`` its costliest
    branch, a ``while`` body once (its trip count is data). Elementwise work is left out."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    total = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        out = eqn.outvars[0].aval.shape if eqn.outvars else ()
        if name == "conv_general_dilated":
            kernel = eqn.invars[1].aval.shape
            spec = eqn.params["dimension_numbers"].rhs_spec  # (out, in, spatial...)
            taps = math.prod(kernel[d] for d in spec[2:])
            total += 2.0 * math.prod(out) * kernel[spec[1]] * taps  # in: per feature group
        elif name == "dot_general":
            (contract, _), _ = eqn.params["dimension_numbers"]
            lhs = eqn.invars[0].aval.shape
            total += 2.0 * math.prod(out) * math.prod(lhs[d] for d in contract)
        subs = [
            v
            for value in eqn.params.values()
            for v in (value if isinstance(value, list | tuple) else [value])
            if hasattr(v, "eqns") or hasattr(getattr(v, "jaxpr", None), "eqns")
        ]
        if name == "cond":
            total += max((jaxpr_flops(b) for b in subs), default=0.0)
        else:
            reps = eqn.params.get("length", 1) if name == "scan" else 1
            total += reps * sum(jaxpr_flops(b) for b in subs)
    return total


def traced_flops(fn, *args) -> float:
    """:func:`jaxpr_flops` of ``fn`` traced on ``args`` (nothing compiled or run), once JAX's
    dead-code elimination has dropped what no output needs, as XLA does (the primal pass a
    ``jax.vjp`` of the input gradient traces again, say)."""
    closed = jax.make_jaxpr(fn)(*args)
    live, _ = pe.dce_jaxpr(closed.jaxpr, [True] * len(closed.jaxpr.outvars))
    return jaxpr_flops(live)


def timed(fn, args, steps: int) -> dict:
    """Compile ``fn`` (jitted) for ``args``, call it once, then time ``steps`` calls."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    xla_flops = float((cost or {}).get("flops", float("nan")))  # XLA's count
    jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    ms = 1e3 * statistics.median(times)
    return {
        "compile_s": compile_s,
        "ms": ms,
        "xla_flops": xla_flops,
        "flops": traced_flops(fn, *args),
    }


def bench(preset: str, steps: int, batch: int | None = None, flops_only: bool = False) -> dict:
    """Rows for ``preset``'s networks and local batch (``batch`` anchors, if given); with
    ``flops_only`` the pieces are traced and counted, not compiled or timed (a device's count
    of a preset too big to run here)."""
    exp = configs.INDOOR_PRESETS[preset]()
    cfg = exp.o4a
    local = cfg.local if batch is None else dataclasses.replace(cfg.local, batch_size=batch)
    image = exp.world.image
    obs_shape = (len(exp.world.cameras), image.height, image.width, 3)
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (SAMPLES, *obs_shape), dtype=np.uint8)
    has_next = np.ones(SAMPLES, bool)
    has_next[exp.explore.steps - 1 :: exp.explore.steps] = False
    actions = rng.integers(1, len(ACTION_NAMES), SAMPLES).astype(np.int32)
    world = np.repeat(np.arange(2, dtype=np.int32), SAMPLES // 2)
    data = jax.device_put(train.make_local_data(obs, actions, world, has_next))
    num_actions = len(ACTION_NAMES)
    backbone, head, dynamics, _ = pipeline.o4a_networks(cfg, obs_shape, num_actions)
    forward = dynamics if local.forward_weight > 0 else None
    opt = cfg.optim.make(cfg.local_fit.num_steps)
    key = jax.random.key(0)
    state = train.init_local_state(backbone, head, opt, key, forward)
    per_anchor = 2 + local.negatives_per_anchor  # the anchor, its positive and its negatives
    images = local.batch_size * per_anchor * len(exp.world.cameras)
    idx = rng.integers(0, SAMPLES, local.batch_size * per_anchor)
    batch_obs = jax.device_put(obs[idx])
    variables = {"params": state.params["backbone"], "batch_stats": state.batch_stats}

    def step_fn(config):
        # the new state is returned: with the metrics alone, the gradients and the update would
        # be dead code, which XLA drops (the forward and the loss would be all that is timed)
        return train.make_local_step(backbone, head, config, num_actions, opt, None, forward)

    def fwd(v, o):
        return backbone.apply(v, o, train=True)[0]

    pieces = {
        "step": (step_fn(local), (state, data, key)),
        "step_no_augment": (step_fn(dataclasses.replace(local, augment=None)), (state, data, key)),
        "backbone_fwd": (fwd, (variables, batch_obs)),
    }
    if local.augment is not None:
        aug = local.augment
        pieces["augment"] = (lambda k, o: train.augment_observations(k, o, aug), (key, batch_obs))
    device = device_name()
    peak = peak_tflops(device)
    if flops_only:
        return {
            "preset": preset,
            "batch_size": local.batch_size,
            "images": images,
            "flops": {name: traced_flops(fn, *args) for name, (fn, args) in pieces.items()},
            "git_commit": git_commit(),
        }
    rows = [{"piece": name, **timed(fn, args, steps)} for name, (fn, args) in pieces.items()]
    for r in rows:
        r["images_per_s"] = images / (r["ms"] * 1e-3)
    fwd_flops = next(r["flops"] for r in rows if r["piece"] == "backbone_fwd")
    step_flops, step_ms = rows[0]["flops"], rows[0]["ms"]
    floor_ms = 1e3 * step_flops / (peak * 1e12) if peak else float("nan")
    return {
        "preset": preset,
        "batch_size": local.batch_size,
        "images": images,
        "image": [image.height, image.width],
        "compute_dtype": cfg.backbone.compute_dtype,
        "steps": steps,
        "device": device,
        "cpu": cpu_model(),
        "peak_bf16_tflops": peak,
        "backbone_fwd_gflop": fwd_flops / 1e9,
        "step_gflop": step_flops / 1e9,
        "step_floor_ms": floor_ms,
        "step_tflops_per_s": step_flops / (step_ms * 1e-3) / 1e12,
        "git_commit": git_commit(),
        "rows": rows,
    }


def table(record: dict) -> str:
    head = (
        f"# Local step of the indoor {record['preset']} preset, piece by piece\n\n"
        f"{record['device']} ({record['cpu']}), commit {record['git_commit']}: batch "
        f"{record['batch_size']} anchors, {record['images']} images of "
        f"{record['image'][0]}x{record['image'][1]} px, compute {record['compute_dtype']}, "
        f"median of {record['steps']} calls after a warm-up.\n\n"
        "| piece | ms | compile s | images/s |\n|---|---:|---:|---:|\n"
    )
    lines = [
        f"| {r['piece']} | {r['ms']:.2f} | {r['compile_s']:.1f} | {r['images_per_s']:,.0f} |"
        for r in record["rows"]
    ]
    tail = (
        f"\nFLOPs counted from the traced programs (convolutions and matmuls): h's forward "
        f"{record['backbone_fwd_gflop']:,.4g} GFLOP, the step {record['step_gflop']:,.4g} GFLOP. "
        f"The step runs at {record['step_tflops_per_s']:.1f} TFLOP/s; its floor at the dense "
        f"bfloat16 peak ({record['peak_bf16_tflops']} TFLOP/s) is "
        f"{record['step_floor_ms']:.2f} ms.\n"
    )
    return head + "\n".join(lines) + "\n" + tail


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="quick", choices=sorted(configs.INDOOR_PRESETS))
    p.add_argument("--steps", type=int, default=20, help="timed calls a piece")
    p.add_argument("--batch", type=int, default=None, help="anchors (default: the preset's)")
    p.add_argument("--out", type=Path, default=Path("runs/local_step_bench"))
    p.add_argument(
        "--flops-only", action="store_true", help="count the pieces' FLOPs; time nothing"
    )
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error(f"--steps must be >= 1, got {args.steps}")
    if args.flops_only:
        counted = bench(args.preset, args.steps, args.batch, flops_only=True)
        print(json.dumps(counted, indent=1))
        return 0
    record = bench(args.preset, args.steps, args.batch)
    record["command"] = "python -m experiments.local_step_bench " + " ".join(argv)
    json_path, md_path = result_paths(args.out)
    write_json_atomic(json_path, record)
    write_text_atomic(md_path, table(record))
    print(table(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
