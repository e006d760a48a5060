"""CPU training speed of the maze backbone: the stock convolution path against im2col.

Forward + backward images/s of h (a loss on the codes, its gradient with respect to all
parameters, batch norm in train mode) at the thesis's size (6 convolutions, 32-128 channels,
float32) and at the quick preset's size (8-32 channels, the image count of one local step:
(2 + negatives) x anchors), with ``conv_impl="xla"`` and ``"im2col"`` interleaved in one process
(several repeats, the median; compilation timed apart). Beside them: the stock path's forward
alone, and its backward pass with the convolution kernels' gradients left out (a bound on
what any faster weight gradient can give). Then each convolution layer of the thesis-size
backbone alone (forward, input gradient, weight gradient, both paths); then one training step
inside a 10-step ``lax.scan`` against a Python loop of jitted steps, both paths; optionally a
PyTorch version of the same network run by another interpreter (``--torch-python``).

Every time has a CPU-time twin (process CPU seconds per call), which other users' load
inflates far less than wall time. Results go to ``experiments/results/conv_bench_cpu.{json,md}``.

    python -m experiments.conv_bench [--repeats 5] [--torch-python /path/to/python]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments.configs import indoor_quick, maze_paper, maze_quick
from experiments.provenance import cpu_model, git_commit, result_paths, write_text_atomic
from o4a_jax.checkpoint import write_json_atomic
from o4a_jax.nets import BackboneConfig, make_backbone
from o4a_jax.nets.conv import conv2d, conv2d_reference, resolve_conv_impl

RESULTS = Path(__file__).parent / "results" / "conv_bench_cpu"
IMPLS = ("xla", "im2col")
# (label, conv_impl, conv_input_grad) of the backbone variants timed
VARIANTS = (
    ("xla", "xla", "xla"),
    ("im2col", "im2col", "xla"),
    ("im2col_col2im", "im2col", "col2im"),
)


def commit() -> str | None:
    """The checked-out commit; through git itself where .git is a worktree's pointer file."""
    found = git_commit()
    if found is None:
        try:
            found = subprocess.run(
                ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                cwd=Path(__file__).parent,
            ).stdout.strip()  # fmt: skip
        except (OSError, subprocess.CalledProcessError):
            return None
    return found


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def timed(fn, *args) -> tuple[float, float]:
    """(wall s, process CPU s) of one blocking call."""
    wall, cpu = time.perf_counter(), time.process_time()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - wall, time.process_time() - cpu


def interleaved(fns: dict, args: dict, repeats: int) -> dict[str, dict]:
    """Compiles each fn, then times them in turns; per name: compile_s and medians."""
    out = {}
    for name, fn in fns.items():
        wall, _ = timed(fn, *args[name])  # compiles
        out[name] = {"compile_s": round(wall, 2), "wall": [], "cpu": []}
    for _ in range(repeats):
        for name, fn in fns.items():
            wall, cpu = timed(fn, *args[name])
            out[name]["wall"].append(wall)
            out[name]["cpu"].append(cpu)
    for rec in out.values():
        rec["wall_s"] = float(np.median(rec.pop("wall")))
        rec["cpu_s"] = float(np.median(rec.pop("cpu")))
    return out


def _observations(images: int, size: int, cameras: int = 1) -> jax.Array:
    rng = np.random.default_rng(0)
    return jnp.asarray(rng.integers(0, 256, (images, cameras, size, size, 3)), jnp.uint8)


def _train_fns(config, obs: jax.Array, bounds: bool = True) -> tuple[dict, dict]:
    """Jitted programs over (variables, obs): fwd+bwd per path, plus (``bounds``, for the maze
    backbone's flat parameter tree) the stock path's forward alone and its backward without
    the kernels' gradients."""
    fns, args = {}, {}
    for impl, conv_impl, input_grad in VARIANTS:
        config = dataclasses.replace(config, conv_impl=conv_impl, conv_input_grad=input_grad)
        net = make_backbone(config, obs.shape[1:])
        variables = net.init(jax.random.key(0))

        def loss(params, stats, obs, net=net):
            codes, stats = net.apply({"params": params, "batch_stats": stats}, obs, train=True)
            return jnp.mean(jnp.square(codes)), stats

        fns[impl] = jax.jit(jax.grad(loss, has_aux=True))
        args[impl] = (variables["params"], variables["batch_stats"], obs)
        if impl == "xla" and bounds:
            fns["xla_forward"] = jax.jit(loss)
            args["xla_forward"] = args[impl]

            def no_kernel_grads(params, stats, obs, loss=loss):
                kernels = {k: v["kernel"] for k, v in params.items() if k.startswith("conv_")}
                rest = {
                    k: {n: p for n, p in v.items() if not (k.startswith("conv_") and n == "kernel")}
                    for k, v in params.items()
                }

                def partial_loss(rest):
                    full = {k: dict(v) for k, v in rest.items()}
                    for k, kernel in kernels.items():
                        full[k]["kernel"] = jax.lax.stop_gradient(kernel)
                    return loss(full, stats, obs)

                return jax.grad(partial_loss, has_aux=True)(rest)

            fns["xla_no_kernel_grads"] = jax.jit(no_kernel_grads)
            args["xla_no_kernel_grads"] = args[impl]
    return fns, args


def backbone_rows(
    name: str, config, images: int, repeats: int, size: int = 64, cameras: int = 1
) -> list[dict]:
    obs = _observations(images, size, cameras)
    fns, args = _train_fns(config, obs, bounds=isinstance(config, BackboneConfig))
    res = interleaved(fns, args, repeats)
    rows = []
    for variant, rec in res.items():
        rows.append(
            {
                "size": name,
                "images": images,
                "image_size": size,
                "variant": variant,
                "images_per_s": round(images / rec["wall_s"], 1),
                "wall_s": round(rec["wall_s"], 4),
                "cpu_s": round(rec["cpu_s"], 4),
                "compile_s": rec["compile_s"],
                "speedup_vs_xla": round(res["xla"]["wall_s"] / rec["wall_s"], 2),
                "cpu_speedup_vs_xla": round(res["xla"]["cpu_s"] / rec["cpu_s"], 2),
            }
        )
    return rows


def layer_rows(config: BackboneConfig, images: int, repeats: int) -> list[dict]:
    """Each convolution of the backbone alone: forward, input and weight gradient, both paths."""
    rows = []
    h = 64
    cin = 3
    rng = np.random.default_rng(1)
    for i, (cout, s) in enumerate(zip(config.channels, config.strides, strict=True)):
        ho = -(-h // s)
        x = jnp.asarray(rng.standard_normal((images, h, h, cin), np.float32))
        k = jnp.asarray(rng.standard_normal((3, 3, cin, cout), np.float32) / np.sqrt(9 * cin))
        g = jnp.asarray(rng.standard_normal((images, ho, ho, cout), np.float32))
        fns, args = {}, {}
        for impl, conv in (
            ("xla", conv2d_reference),
            ("im2col", conv2d),
            ("col2im", functools.partial(conv2d, input_grad="col2im")),
        ):

            def fwd(x, k, conv=conv, s=s):
                return conv(x, k, (s, s))

            def input_grad(x, k, g, fwd=fwd):
                return jax.vjp(lambda x: fwd(x, k), x)[1](g)[0]

            def weight_grad(x, k, g, fwd=fwd):
                return jax.vjp(lambda k: fwd(x, k), k)[1](g)[0]

            parts = (
                ("forward", fwd, (x, k)),
                ("input_grad", input_grad, (x, k, g)),
                ("weight_grad", weight_grad, (x, k, g)),
            )
            for part, fn, a in parts if impl != "col2im" else parts[1:2]:
                fns[f"{impl}/{part}"] = jax.jit(fn)
                args[f"{impl}/{part}"] = a
        res = interleaved(fns, args, repeats)
        for key, rec in res.items():
            impl, part = key.split("/")
            rows.append(
                {
                    "layer": f"conv_{i}",
                    "shape": f"{images}x{h}x{h}x{cin} -> {cout}, stride {s}",
                    "impl": impl,
                    "part": part,
                    "wall_ms": round(1e3 * rec["wall_s"], 1),
                    "cpu_ms": round(1e3 * rec["cpu_s"], 1),
                }
            )
        h, cin = ho, cout
    return rows


def floor_rows(name: str, config: BackboneConfig, images: int, size: int, repeats: int) -> dict:
    """The matmul floor of one training step's convolutions: for each layer, XLA's own matmuls
    of the im2col shapes (forward (N.Ho.Wo, 9.Cin) x (9.Cin, Cout), input gradient (N.Ho.Wo,
    Cout) x (Cout, 9.Cin), weight gradient (9.Cin, N.Ho.Wo) x (N.Ho.Wo, Cout); none for the first
    layer's input) on operands already in memory. No im2col copy, batch norm, activation,
    dense layer or optimizer is in it, so no convolution path built of XLA:CPU's matmuls can
    train a step in less CPU time."""
    rng = np.random.default_rng(2)
    fns, args, flops = {}, {}, {}
    h, cin = size, 3
    for i, (cout, s) in enumerate(zip(config.channels, config.strides, strict=True)):
        ho = -(-h // s)
        m, k = images * ho * ho, 9 * cin
        a = jnp.asarray(rng.standard_normal((m, k), np.float32))
        b = jnp.asarray(rng.standard_normal((k, cout), np.float32))
        g = jnp.asarray(rng.standard_normal((m, cout), np.float32))
        parts = {
            "forward": (lambda a, b: a @ b, (a, b)),
            "weight_grad": (lambda a, g: jax.lax.dot_general(a, g, (((0,), (0,)), ((), ()))),
                            (a, g)),
            "input_grad": (lambda g, b: jax.lax.dot_general(g, b, (((1,), (1,)), ((), ()))),
                           (g, b)),
        }  # fmt: skip
        for part, (fn, a_) in parts.items():
            if part == "input_grad" and i == 0:
                continue  # the images need no gradient
            fns[f"conv_{i}/{part}"], args[f"conv_{i}/{part}"] = jax.jit(fn), a_
            flops[f"conv_{i}/{part}"] = 2 * m * k * cout
        h, cin = ho, cout
    res = interleaved(fns, args, repeats)
    cpu = sum(r["cpu_s"] for r in res.values())
    total = sum(flops.values())
    return {
        "size": name,
        "images": images,
        "image_size": size,
        "conv_flop_per_step": total,
        "conv_gflop_per_step": round(total / 1e9, 2),
        "floor_cpu_s": round(cpu, 4),
        "floor_wall_s": round(sum(r["wall_s"] for r in res.values()), 4),
        "matmul_gflop_per_cpu_s": round(total / cpu / 1e9, 1),
    }


def scan_rows(config: BackboneConfig, images: int, steps: int, size: int = 64) -> list[dict]:
    """One SGD step of the backbone, in a ``steps``-long lax.scan vs a Python loop of jits."""
    obs = _observations(images, size)
    rows = []
    for impl, conv_impl, input_grad in VARIANTS:
        config = dataclasses.replace(config, conv_impl=conv_impl, conv_input_grad=input_grad)
        net = make_backbone(config, obs.shape[1:])
        variables = net.init(jax.random.key(0))

        def step(v, _, net=net):
            def loss(params):
                codes, stats = net.apply(
                    {"params": params, "batch_stats": v["batch_stats"]}, obs, train=True
                )
                return jnp.mean(jnp.square(codes)), stats

            grads, stats = jax.grad(loss, has_aux=True)(v["params"])
            params = jax.tree.map(lambda p, g: p - 1e-3 * g, v["params"], grads)
            return {"params": params, "batch_stats": stats}, None

        one = jax.jit(lambda v, step=step: step(v, None)[0])
        scan = jax.jit(lambda v, step=step: jax.lax.scan(step, v, None, length=steps)[0])

        def loop(v, one=one):
            for _ in range(steps):
                v = one(v)
            return v

        for mode, fn in (("python_loop", loop), ("lax_scan", scan)):
            compile_wall, _ = timed(fn, variables)
            wall, cpu = timed(fn, variables)
            rows.append(
                {
                    "impl": impl,
                    "mode": mode,
                    "steps": steps,
                    "images": images,
                    "s_per_step": round(wall / steps, 4),
                    "cpu_s_per_step": round(cpu / steps, 4),
                    "first_call_s": round(compile_wall, 2),
                }
            )
    return rows


TORCH_SCRIPT = r"""
import json, sys, time
import torch
from torch import nn
channels, strides, hidden, code_dim, batch, repeats = json.loads(sys.argv[1])
torch.set_num_threads(int(sys.argv[2]))
layers, cin, h = [], 3, 64
for c, s in zip(channels, strides):
    layers += [nn.Conv2d(cin, c, 3, stride=s, padding=1), nn.BatchNorm2d(c), nn.ReLU()]
    cin, h = c, -(-h // s)
mlp, width = [], cin * h * h
for i, w in enumerate(list(hidden) + [code_dim]):
    mlp.append(nn.Linear(width, w))
    if i < len(hidden):
        mlp.append(nn.ReLU())
    width = w
net = nn.Sequential(*layers, nn.Flatten(), *mlp).train()
obs = torch.randint(0, 256, (batch, 3, 64, 64), dtype=torch.uint8)
def step():
    net.zero_grad(set_to_none=True)
    codes = net(obs.float() / 255.0 - 0.5)
    codes.square().mean().backward()
step()
walls, cpus = [], []
for _ in range(repeats):
    w, c = time.perf_counter(), time.process_time()
    step()
    walls.append(time.perf_counter() - w); cpus.append(time.process_time() - c)
walls.sort(); cpus.sort()
print(json.dumps({"torch": torch.__version__, "threads": torch.get_num_threads(),
                  "wall_s": walls[len(walls) // 2], "cpu_s": cpus[len(cpus) // 2]}))
"""


def torch_row(python: str, name: str, config: BackboneConfig, images: int, repeats: int):
    """The same network (NCHW, padding 1) in PyTorch, run by ``python``; None if unavailable."""
    spec = json.dumps(
        [list(config.channels), list(config.strides), list(config.hidden), config.code_dim,
         images, repeats]
    )  # fmt: skip
    try:
        out = subprocess.run(
            [python, "-c", TORCH_SCRIPT, spec, str(os.cpu_count())],
            capture_output=True,
            text=True,
            timeout=900,
        )
    except (OSError, subprocess.TimeoutExpired) as e:
        print(f"PyTorch reference skipped: {e}", file=sys.stderr)
        return None
    if out.returncode != 0:
        print(f"PyTorch reference skipped: {out.stderr.strip()[-300:]}", file=sys.stderr)
        return None
    rec = json.loads(out.stdout.strip().splitlines()[-1])
    return {
        "size": name,
        "images": images,
        "variant": f"pytorch {rec['torch']} ({rec['threads']} threads)",
        "images_per_s": round(images / rec["wall_s"], 1),
        "wall_s": round(rec["wall_s"], 4),
        "cpu_s": round(rec["cpu_s"], 4),
    }


def local_step_samples(local) -> int:
    """Observations through h in one local step of ``local`` (a LocalConfig): (2 + negatives)
    x anchors."""
    return (2 + local.negatives_per_anchor) * local.batch_size


def quick_images() -> int:
    """Images through h in one quick-preset local step."""
    return local_step_samples(maze_quick().o4a.local)


def markdown(result: dict) -> str:
    m = result["machine"]
    lines = [
        "# Maze backbone training speed on CPU: stock convolutions vs im2col weight gradients",
        "",
        f"CPU: {m['cpu_model']}, {m['cores']} cores; jax {m['jax']}; commit {result['commit']}; "
        f"`{result['command']}`.",
        f"Load average (1, 5, 15 min) before: {m['load_before']}, after: {m['load_after']}"
        + (
            " - **measured under load** (other users' processes were running): read the ratios "
            "within this run and the CPU-time columns, not the absolute wall times."
            if m["under_load"]
            else "."
        ),
        "",
        "## Forward + backward of h (loss on the codes, gradient for all parameters, BN in train "
        "mode)",
        "",
        "Median of the repeats; `cpu s` is process CPU time per step (all threads). "
        "`xla_forward`: the stock forward pass alone; `xla_no_kernel_grads`: the stock backward "
        "pass without the convolution kernels' gradients (a ceiling for any weight-gradient fix).",
        "",
        "| size | images | px | variant | images/s | wall s | cpu s | compile s | speedup "
        "| cpu speedup |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["backbone"]:
        lines.append(
            f"| {r['size']} | {r['images']} | {r.get('image_size', 64)} | {r['variant']} | "
            f"{r['images_per_s']} | "
            f"{r['wall_s']} | {r['cpu_s']} | {r.get('compile_s', '')} | "
            f"{r.get('speedup_vs_xla', '')} | {r.get('cpu_speedup_vs_xla', '')} |"
        )
    lines += [
        "",
        "## Each convolution alone (thesis size), milliseconds per call (wall / cpu)",
        "",
        "`im2col` keeps XLA's forward and input gradient (the same ops as `xla`: their columns "
        "differ by noise only); `col2im dx` is the all-matmul input gradient "
        "(`conv_input_grad='col2im'`).",
        "",
        "| layer | shape | xla fwd | xla dx | xla dW | im2col fwd | im2col dx | im2col dW "
        "| col2im dx |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    by_layer: dict[str, dict] = {}
    for r in result["layers"]:
        by_layer.setdefault(r["layer"], {"shape": r["shape"]})[f"{r['impl']}/{r['part']}"] = r
    for layer, rec in by_layer.items():
        keys = [f"{i}/{p}" for i in IMPLS for p in ("forward", "input_grad", "weight_grad")]
        cells = [f"{rec[k]['wall_ms']} / {rec[k]['cpu_ms']}" for k in [*keys, "col2im/input_grad"]]
        lines.append(f"| {layer} | {rec['shape']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Worst layer (largest stock forward + backward): {result['worst_layer']}.",
        "",
        "## A training step inside lax.scan vs a Python loop of jitted steps",
        "",
        "| impl | mode | steps | images | s/step | cpu s/step | first call s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in result["scan"]:
        lines.append(
            f"| {r['impl']} | {r['mode']} | {r['steps']} | {r['images']} | {r['s_per_step']} | "
            f"{r['cpu_s_per_step']} | {r['first_call_s']} |"
        )
    if result.get("floor"):
        lines += [
            "",
            "## The floor: XLA:CPU's matmuls on the im2col shapes",
            "",
            "Per training step, the three matmuls of every convolution (forward, input gradient, "
            "weight gradient; operands already in memory, nothing else of the step) timed one "
            "by one, CPU seconds summed: no path built of XLA:CPU's matmuls trains a step in "
            "less. `max speedup` = the stock step's CPU time over that floor; the 3x target "
            "needs the whole step within `3x target`.",
            "",
            "| size | images | px | conv GFLOP | matmul GFLOP per cpu s | floor cpu s "
            "| stock cpu s | 3x target cpu s | ours (best) cpu s | max speedup |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in result["floor"]:
            lines.append(
                f"| {r['size']} | {r['images']} | {r['image_size']} | {r['conv_gflop_per_step']} "
                f"| {r['matmul_gflop_per_cpu_s']} | {r['floor_cpu_s']} | {r['stock_cpu_s']} | "
                f"{r['target_3x_cpu_s']} | {r['best_cpu_s']} | {r['max_speedup']} |"
            )
    if result.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {n}" for n in result["notes"]]
    return "\n".join(lines) + "\n"


NOTES = [
    "conv_impl='auto' resolves to "
    "'im2col' on the CPU backend and 'xla' elsewhere (o4a_jax.nets.conv.resolve_conv_impl).",
    "The forward pass and the input gradient of the im2col path are XLA's own (they were the "
    "fastest measured here in a Python loop of jitted steps); only the weight gradient is "
    "replaced, so the forward time and the `xla_no_kernel_grads` row bound what this path can "
    "reach.",
    "`im2col_col2im` (conv_input_grad='col2im') also replaces the input gradient by a matmul "
    "and strided adds, leaving no convolution in the backward pass: slower per step in a Python "
    "loop at the thesis size, but the variant that stays fast inside lax.scan.",
]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scan-steps", type=int, default=10)
    parser.add_argument("--torch-python", default=None, help="an interpreter with torch")
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    if jax.default_backend() != "cpu":
        print(f"note: default backend is {jax.default_backend()}; this benchmark is for CPUs")
    load_before = load_average()
    paper = dataclasses.replace(maze_paper().o4a.backbone, compute_dtype="float32")
    quick = maze_quick().o4a.backbone
    quick_size = maze_quick().image_size
    backbone, torch_rows, floor = [], [], []
    for name, config, images, size in (
        ("thesis", paper, 128, 64),
        ("thesis", paper, 256, 64),
        ("quick", quick, quick_images(), quick_size),
    ):
        print(f"backbone {name}, {images} images of {size} px ...", flush=True)
        rows = backbone_rows(name, config, images, args.repeats, size)
        backbone += rows
        row = floor_rows(name, config, images, size, args.repeats)
        stock = next(r["cpu_s"] for r in rows if r["variant"] == "xla")
        best = min(r["cpu_s"] for r in rows if not r["variant"].startswith("xla"))
        floor.append(
            {
                **row,
                "stock_cpu_s": stock,
                "best_cpu_s": best,
                "target_3x_cpu_s": round(stock / 3, 4),
                "max_speedup": round(stock / row["floor_cpu_s"], 2),
            }
        )
        if args.torch_python and size == 64:  # the PyTorch twin takes 64 px images
            row = torch_row(args.torch_python, name, config, images, args.repeats)
            if row is not None:
                torch_rows.append(row)
    backbone += torch_rows
    indoor = indoor_quick()
    samples = local_step_samples(indoor.o4a.local)
    size, cameras = indoor.world.image.height, len(indoor.world.cameras)
    print(f"indoor ResNet, {samples} samples x {cameras} cameras of {size} px ...", flush=True)
    backbone += backbone_rows(
        "indoor_quick", indoor.o4a.backbone, samples, args.repeats, size, cameras
    )
    print("layers ...", flush=True)
    layers = layer_rows(paper, 128, args.repeats)
    totals: dict[str, float] = {}
    for r in layers:
        if r["impl"] == "xla":
            totals[r["layer"]] = totals.get(r["layer"], 0.0) + r["cpu_ms"]
    print("scan vs loop ...", flush=True)
    scan = scan_rows(quick, quick_images(), args.scan_steps, quick_size)
    load_after = load_average()
    cores = os.cpu_count() or 1
    result = {
        "command": "python -m experiments.conv_bench " + " ".join(argv or sys.argv[1:]),
        "commit": commit(),
        "machine": {
            "cpu_model": cpu_model(),
            "cores": cores,
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "auto_resolves_to": resolve_conv_impl("auto"),
            "load_before": load_before,
            "load_after": load_after,
            "under_load": max(load_before[0], load_after[0]) > 0.5,
        },
        "backbone": backbone,
        "layers": layers,
        "worst_layer": max(totals, key=totals.get),
        "scan": scan,
        "floor": floor,
        "notes": NOTES,
    }
    out = Path(args.out)
    json_path, md_path = result_paths(out)
    write_json_atomic(json_path, result)
    write_text_atomic(md_path, markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
