"""CPU time of the on-device augmentation pipeline, against its earlier formulation.

``o4a_jax.augment`` blurs with banded reflect-border matrices and rotates the hue with
per-channel multiply-adds; until 4332950 it blurred with shifted copies of a reflect-padded
image and rotated the hue with a (HW, 3) x (3, 3) dot, which XLA's CPU backend fused with the
warp and jitter before them and recomputed per tap. Both pipelines run here, jitted and vmapped,
timed in turns in one process (median of ``--repeats``), at the batch of one indoor quick local
step and of one Duckie-Former quick step. Results: ``experiments/results/augment_bench_cpu.
{json,md}``.

    python -m experiments.augment_bench [--repeats 15]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np

from experiments.configs import INDOOR_AUGMENT, duckieformer_quick
from experiments.provenance import device_name, git_commit
from o4a_jax import augment as aug
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic

RESULTS = Path(__file__).resolve().parent / "results"


def blur_shifted(image, u, sigma=(0.1, 2.0), p=0.5, kernel_size=None):
    """The earlier blur: shifted copies of the reflect-padded image, one pass per axis."""
    size = kernel_size or 2 * int(np.ceil(3 * sigma[1])) + 1
    img = aug.to_float(image)
    s = sigma[0] + (sigma[1] - sigma[0]) * u[1]
    t = jnp.arange(size, dtype=jnp.float32) - size // 2
    g = jnp.exp(-0.5 * jnp.square(t / s))
    g = g / g.sum()
    r, (h, w) = size // 2, img.shape[:2]
    x = jnp.pad(img, ((r, r), (0, 0), (0, 0)), mode="reflect")
    x = sum(g[i] * x[i : i + h] for i in range(size))
    x = jnp.pad(x, ((0, 0), (r, r), (0, 0)), mode="reflect")
    x = sum(g[i] * x[:, i : i + w] for i in range(size))
    return aug.from_float(jnp.where(u[0] < p, x, img), image.dtype)


def hue_dot(img, shift):
    """The earlier hue rotation: one (HW, 3) x (3, 3) dot."""
    a = 2 * jnp.pi * shift
    m0, m1, m2 = (jnp.asarray(b) for b in aug._HUE_BASIS)
    m = m0 + jnp.cos(a) * m1 + jnp.sin(a) * m2
    return jnp.clip(jnp.einsum("hwc,dc->hwd", img, m), 0, 1)


def pipeline(config, earlier: bool):
    """Jitted ``(key, images (N, H, W, 3) uint8) -> augmented images``; ``earlier``: traced
    with the earlier blur and hue in place of today's."""

    def run(key, images):
        keys = jax.random.split(key, images.shape[0])
        return jax.vmap(lambda k, im: aug.augment(k, im, None, config)[0])(keys, images)

    if not earlier:
        return jax.jit(run)
    jitted = jax.jit(run)

    def traced_with_earlier(key, images):
        with (
            mock.patch.object(aug, "blur", blur_shifted),
            mock.patch.object(aug, "adjust_hue", hue_dot),
        ):
            return jitted(key, images)

    return traced_with_earlier


CASES = (
    ("indoor quick local step", "indoor", (320, 32, 32, 3)),
    ("Duckie-Former quick step", "duckieformer", (8, 96, 128, 3)),
)


def measure(repeats: int) -> list[dict]:
    configs = {"indoor": INDOOR_AUGMENT, "duckieformer": duckieformer_quick().augment}
    rows = []
    for label, which, shape in CASES:
        images = jnp.asarray(np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8))
        key = jax.random.key(0)
        fns = {name: pipeline(configs[which], name == "earlier") for name in ("earlier", "now")}
        compile_s, times = {}, {name: [] for name in fns}
        for name, fn in fns.items():  # the first call compiles (and traces with the patch)
            t0 = time.perf_counter()
            fn(key, images).block_until_ready()
            compile_s[name] = time.perf_counter() - t0
        outs = {name: np.asarray(fn(key, images)) for name, fn in fns.items()}
        for r in range(repeats):
            for name, fn in fns.items():
                t0 = time.perf_counter()
                fn(jax.random.fold_in(key, r), images).block_until_ready()
                times[name].append(time.perf_counter() - t0)
        med = {name: float(np.median(v)) * 1e3 for name, v in times.items()}
        diff = np.abs(outs["earlier"].astype(int) - outs["now"].astype(int))
        rows.append(
            {
                "case": label,
                "images": list(shape),
                "earlier_ms": round(med["earlier"], 2),
                "now_ms": round(med["now"], 2),
                "speedup": round(med["earlier"] / med["now"], 2),
                "compile_s": {k: round(v, 2) for k, v in compile_s.items()},
                "max_pixel_difference": int(diff.max()),
            }
        )
    return rows


def markdown(record: dict) -> str:
    md = "# Augmentation pipeline on CPU: today's blur and hue against the earlier ones\n\n"
    md += f"`{record['command']}`, {record['device']}, commit {record['git_commit']}; "
    md += f"jitted and vmapped, median of {record['repeats']} calls, timed in turns.\n\n"
    md += "| case | images | earlier ms | now ms | speedup | max pixel difference (uint8) |\n"
    md += "|---|---|---:|---:|---:|---:|\n"
    for r in record["rows"]:
        shape = "x".join(map(str, r["images"]))
        md += (
            f"| {r['case']} | {shape} | {r['earlier_ms']} | {r['now_ms']} | {r['speedup']}x | "
            f"{r['max_pixel_difference']} |\n"
        )
    return md


def cpu_model() -> str:
    """The CPU's model name (Linux), else the platform's processor string."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    record = {
        "command": f"python -m experiments.augment_bench --repeats {args.repeats}",
        "device": f"{device_name()}, {cpu_model()}",
        "git_commit": git_commit(),
        "repeats": args.repeats,
        "rows": measure(args.repeats),
    }
    out = Path(args.out)
    write_json_atomic(out / "augment_bench_cpu.json", record)
    write_text_atomic(out / "augment_bench_cpu.md", markdown(record))
    print(markdown(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
