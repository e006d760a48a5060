"""Data-parallel scaling of the local-backbone training step over 1, 2, 4, 8 devices.

Weak scaling: every device keeps ``--per-device-batch`` anchors (the thesis's maze batch, 256, by
default), so N devices train on N times the batch. Throughput is images/s through h (anchors,
positives and negatives); efficiency = throughput(N) / (N x throughput(1)). Compile time is
measured apart from the timed steps. Rows go to ``experiments/results/scaling.{json,md}``.

    python -m experiments.scaling_bench --devices 1,2,4,8
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from experiments.provenance import device_name, git_commit, result_paths, write_text_atomic
from o4a_jax import sharding, train
from o4a_jax.checkpoint import write_json_atomic
from o4a_jax.nets import BackboneConfig, HeadsConfig, make_backbone, make_locomotion_head

RESULTS = Path(__file__).parent / "results" / "scaling"


def measure(num_devices: int, per_device_batch: int, steps: int, image: int, dtype: str) -> dict:
    mesh = sharding.make_mesh(num_devices)
    rng = np.random.default_rng(0)
    n = 8192
    obs = rng.integers(0, 255, (n, 1, image, image, 3), dtype=np.uint8)
    has_next = np.ones(n, bool)
    has_next[499::500] = False
    data = train.make_local_data(obs, rng.integers(1, 9, n), np.zeros(n, np.int32), has_next)
    backbone = make_backbone(BackboneConfig(compute_dtype=dtype), (1, image, image, 3))
    head = make_locomotion_head(HeadsConfig(), 32, 10)
    cfg = train.LocalConfig(batch_size=per_device_batch * num_devices, negatives_temporal=1)
    opt = train.OptimConfig().make(steps)
    step = train.make_local_step(backbone, head, cfg, 9, opt, mesh)
    state = train.init_local_state(backbone, head, opt, jax.random.key(0))
    fit_cfg = train.FitConfig(steps, steps, 0, 0, scan=True)
    t0 = time.perf_counter()
    train.fit("warm", state, step, data, jax.random.key(1), train.FitConfig(1, 1, 0, 0, scan=True),
              mesh=mesh)  # fmt: skip
    compile_s = time.perf_counter() - t0
    state = train.init_local_state(backbone, head, opt, jax.random.key(0))
    train.fit("warm", state, step, data, jax.random.key(1), fit_cfg, mesh=mesh)  # compiles length
    state = train.init_local_state(backbone, head, opt, jax.random.key(0))
    t0 = time.perf_counter()
    res = train.fit("timed", state, step, data, jax.random.key(2), fit_cfg, mesh=mesh)
    jax.block_until_ready(res.state.params)
    wall = time.perf_counter() - t0
    images = steps * cfg.batch_size * (2 + cfg.negatives_per_anchor)
    return {
        "devices": num_devices,
        "device": device_name(),
        "workload": f"maze local step, {image}px, {per_device_batch} anchors/device, {dtype}",
        "throughput": images / wall,
        "steps_per_s": steps / wall,
        "compile_s": compile_s,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--devices", default="1,2,4,8")
    p.add_argument("--per-device-batch", type=int, default=256)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--image", type=int, default=64)
    p.add_argument("--dtype", default="bfloat16")
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    counts = [int(c) for c in args.devices.split(",") if int(c) <= jax.device_count()]
    rows = []
    for n in counts:
        rows.append(measure(n, args.per_device_batch, args.steps, args.image, args.dtype))
        base = rows[0]["throughput"] / rows[0]["devices"]
        rows[-1]["efficiency"] = rows[-1]["throughput"] / (rows[-1]["devices"] * base)
        print(json.dumps(rows[-1]), flush=True)
    command = "python -m experiments.scaling_bench " + " ".join(argv or [])
    write_json_atomic(result_paths(args.out)[0],
                      {"command": command, "git_commit": git_commit(), "rows": rows})  # fmt: skip
    lines = ["| devices | device | workload | images/s | efficiency |", "|---|---|---|---|---|"]
    lines += [
        f"| {r['devices']} | {r['device']} | {r['workload']} | {r['throughput']:,.0f} | "
        f"{r['efficiency']:.2f} |"
        for r in rows
    ]
    write_text_atomic(
        result_paths(args.out)[1], f"# Scaling\n\n`{command}`\n\n" + "\n".join(lines) + "\n"
    )
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
