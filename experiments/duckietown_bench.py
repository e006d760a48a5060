"""Throughput of labelled Duckiebot camera frames (RGB + per-pixel class), batched on the device.

One command does everything (compile, warm-up, timing) and merges its rows into
``experiments/results/duckietown_render_bench.{json,md}`` (rows of other devices are kept):

    python -m experiments.duckietown_bench --res 240p,480p --batch 1,8 --images flat,realistic
    python -m experiments.duckietown_bench --res 240p,480p,960p --batch 64,256,1024 \\
        --images flat,realistic --max-megapixels 150      # one GPU, under 9 minutes

Each row times ``sims.duckietown.frames.frame_sampler``: a jitted function that draws ``batch``
random on-road poses of ``--maps`` (and, for realistic images, a look per frame: textures,
lights, distractors, the Duckiebot lens, motion blur, sensor noise) and renders them, vmapped
(``lax.map`` over chunks of ``--chunk`` frames bounds the memory). Compile time is measured
apart (ahead-of-time ``lower().compile()``); steady state is the best of ``--repeats`` calls
with fresh keys. Rows whose batch exceeds ``--max-megapixels`` are skipped, rows that run out
of memory are recorded as such, and no row starts after ``--budget-s`` seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

from experiments.provenance import device_name, git_commit, result_paths
from experiments.provenance import write_text_atomic as _write_atomic

RESULTS = Path(__file__).resolve().parent / "results" / "duckietown_render_bench"


def bench_row(maps, resolution, batch: int, realistic: bool, repeats: int, chunk: int, cull: int):
    from sims.duckietown.camera import image_size
    from sims.duckietown.frames import frame_sampler

    height, width = image_size(resolution)
    sample = frame_sampler(maps, (height, width), realistic, batch=min(chunk, batch), cull=cull)
    t0 = time.perf_counter()
    compiled = sample.lower(jax.random.key(0), batch).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(jax.random.key(1)))
    best = float("inf")
    for r in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(jax.random.key(2 + r)))
        best = min(best, time.perf_counter() - t0)
    return {
        "resolution": f"{height}p",
        "height": height,
        "width": width,
        "batch": batch,
        "images": "realistic" if realistic else "flat",
        "lens": "duckiebot" if realistic else "pinhole",
        "frames_per_s": round(batch / best, 2),
        "ms_per_frame": round(1000 * best / batch, 3),
        "compile_s": round(compile_s, 2),
        "labels": True,
    }


def markdown(rows: list[dict]) -> str:
    lines = [
        "# Duckietown rendering benchmark",
        "",
        "Labelled frames/s of `sims.duckietown.frames.frame_sampler`: random on-road poses,",
        "RGB + exact per-pixel class map, batched on the device. Flat: pinhole camera, flat",
        "colours. Realistic: a look drawn per frame (textured asphalt and tile seams, line wear,",
        "lights and shadows, white / yellow distractors and paper scraps), the Duckiebot's",
        "wide-angle lens, motion blur and sensor noise. Compile time measured separately (AOT).",
        "",
        "| device | CPU model | images | res | batch | frames/s | ms/frame | compile s | command |",
        "|---|---|---|---|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        fps = r.get("frames_per_s", r.get("error", ""))
        lines.append(
            f"| {r['device']} | {r.get('cpu_model', '')} | {r['images']} | "
            f"{r['height']}x{r['width']} | {r['batch']} | {fps} | {r.get('ms_per_frame', '')} | "
            f"{r.get('compile_s', '')} | `{r['command']}` |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device-label", default="auto", help="'auto' or a name for the rows")
    p.add_argument("--maps", default="loop_obstacles", help="comma-separated maps to sample")
    p.add_argument("--res", default="240p,480p", help="comma-separated 240p / 480p / 960p")
    p.add_argument("--batch", default="1,8", help="comma-separated frames per call")
    p.add_argument("--images", default="flat,realistic", help="flat and / or realistic")
    p.add_argument("--chunk", type=int, default=64, help="frames rendered at once")
    p.add_argument("--cull", type=int, default=32, help="nearest geoms per type (0: all)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--max-megapixels", type=float, default=40.0, help="skip bigger batches")
    p.add_argument("--budget-s", type=float, default=300.0)
    p.add_argument("--out", default=str(RESULTS), help="results path without suffix")
    args = p.parse_args(argv)

    from experiments.provenance import cpu_model
    from sims.duckietown.camera import image_size

    device = device_name(args.device_label)
    command = "python -m experiments.duckietown_bench " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    commit = git_commit(Path(__file__).resolve().parents[1])
    out = Path(args.out)
    json_path, md_path = result_paths(out)
    old = json.loads(json_path.read_text())["rows"] if json_path.is_file() else []
    # other devices' rows are kept; rows of the older layout (no images column) are dropped
    rows = [r for r in old if r["device"] != device and "images" in r]
    maps = args.maps.split(",")
    start = time.perf_counter()
    for images in args.images.split(","):
        if images not in ("flat", "realistic"):
            raise ValueError(f"--images takes flat and / or realistic, got {images!r}")
        for res in args.res.split(","):
            height, width = image_size(res)
            for batch in (int(b) for b in args.batch.split(",")):
                if batch * height * width / 1e6 > args.max_megapixels:
                    print(f"skipping {images} {res} batch {batch}: over --max-megapixels")
                    continue
                if time.perf_counter() - start > args.budget_s:
                    print(f"budget of {args.budget_s} s spent; skipping {images} {res} {batch}")
                    continue
                meta = {
                    "device": device,
                    "cpu_model": cpu_model(),
                    "command": command,
                    "git_commit": commit,
                    "maps": maps,
                }
                try:
                    row = bench_row(
                        maps,
                        res,
                        batch,
                        images == "realistic",
                        args.repeats,
                        args.chunk,
                        args.cull,
                    )
                except Exception as e:  # out of device memory: recorded, the next row runs
                    if "RESOURCE_EXHAUSTED" not in str(e) and "out of memory" not in str(e):
                        raise
                    row = {
                        "resolution": res,
                        "height": height,
                        "width": width,
                        "batch": batch,
                        "images": images,
                        "error": "out of memory",
                    }
                row.update(meta)
                rows.append(row)
                print(json.dumps(row), flush=True)
    _write_atomic(json_path, json.dumps({"rows": rows}, indent=2) + "\n")
    _write_atomic(md_path, markdown(rows))
    print(f"wrote {out}.json / .md ({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
