"""The ``o4a duckieformer`` commands: thesis chapter 3 (Tables 3.1-3.3, Fig. 3.4) end to end.

o4a duckieformer pretrain --preset quick --out runs/df   # DINO on rendered frames
o4a duckieformer train    --preset quick --out runs/df   # heads (+ fine-tuning), curve, sweep
o4a duckieformer eval     --preset quick --out runs/df   # test mIoU / mAcc, images/s
o4a duckieformer drive    --preset quick --out runs/df   # closed-loop laps (Tables 3.2 / 3.3)
o4a duckieformer bench    --preset paper --out runs/df   # images/s of every model (Table 3.1)
o4a duckieformer all      --preset quick --out runs/df   # the four stages in turn

Each stage reads what the previous wrote under ``--out`` and skips work already done (rendered
data, the pretrained backbone, each trained model), so a killed run resumes. Outputs:
``data/*.npz`` (rendered frames with exact labels), ``pretrain/backbone-*.safetensors`` (the
DINO teacher's ViT, in files of at most 16 MiB), ``train/<model>_s<seed>-*.safetensors``,
``train.json``, ``curve.json``, ``depth_sweep.json``, ``segmentation.json``,
``drive.json``, ``bench.json`` and their ``.md`` tables, ``metrics.jsonl``.
``--commit-results`` merges the rows into ``experiments/results/duckieformer_*.json``.
Glue only: learning in ``o4a_jax``, the world in :mod:`experiments.duckieformer_world`.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import time
import zlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import configs
from experiments import duckieformer_world as world
from experiments.provenance import device_name, git_commit
from o4a_jax import dino as dino_lib
from o4a_jax.checkpoint import (
    Checkpointer,
    has_params,
    load_params,
    save_params,
    write_json_atomic,
    write_text_atomic,
)
from o4a_jax.duckieformer import segmentation as seg
from o4a_jax.nets import vit as vit_lib
from o4a_jax.train import fit

RESULTS = Path(__file__).resolve().parent / "results"
# ---------------------------------------------------------------------------------------------
# Data.


def _keys(exp):
    k = jax.random.key(exp.seed)
    names = ("unlabelled", "train", "val", "test", "pretrain", "fit")
    return {n: jax.random.fold_in(k, i) for i, n in enumerate(names)}


def frames(exp, out: Path, split: str, num: int, hw) -> dict[str, np.ndarray]:
    """Rendered frames of a split at ``hw``, cached in ``out/data`` (same poses at every hw)."""
    meta = {
        "maps": list(exp.maps),
        "num": num,
        "poses": dataclasses.asdict(exp.poses),
        "seed": exp.seed,
        "split": split,
        "hw": list(hw),
    }
    path = out / "data" / f"{split}_{hw[0]}x{hw[1]}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            if json.loads(str(z["meta"])) == meta:
                return {k: z[k] for k in ("rgb", "label", "pose", "map")}
    data = world.render_road_frames(exp.maps, num, tuple(hw), _keys(exp)[split], exp.poses)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, meta=json.dumps(meta), **data)
    tmp.replace(path)
    return data


def seg_data(exp, out, split, hw, num=None) -> seg.SegData:
    n_train, n_val, n_test = exp.labelled
    if split == "train":
        pool = max([n_train, *exp.curve_sizes])
        d = frames(exp, out, split, pool, hw)  # one pool: every size shares its compile
        return seg.make_seg_data(d["rgb"], d["label"], num or n_train)
    d = frames(exp, out, split, n_val if split == "val" else n_test, hw)
    return seg.make_seg_data(d["rgb"], d["label"])


# ---------------------------------------------------------------------------------------------
# Progress.


class Progress:
    """``progress_fn(step, metrics)``: a line per report (unless quiet) and a JSONL log."""

    def __init__(self, path: Path, quiet: bool = False):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.file = path.open("a")
        self.quiet = quiet
        self.deadline: float | None = None

    def __call__(self, step: int, metrics: dict) -> None:
        self.file.write(json.dumps({"step": step, **metrics}) + "\n")
        self.file.flush()
        if not self.quiet:
            shown = ", ".join(
                f"{k.split('/')[-1]} {v:.4g}" for k, v in metrics.items() if k != "step"
            )
            print(f"  {next(iter(metrics)).split('/')[0]} step {step}: {shown}", flush=True)
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise TimeBudgetReached(step)


class TimeBudgetReached(Exception):
    """Raised by the progress function when a stage's time budget is spent."""


def _record(exp, preset: str, stage: str, t0: float) -> dict:
    return {
        "stage": stage,
        "preset": preset,
        "device": device_name(),
        "git_commit": git_commit(),
        "command": f"o4a duckieformer {stage} --preset {preset}",
        "wall_s": round(time.perf_counter() - t0, 1),
    }


# ---------------------------------------------------------------------------------------------
# Stages.


def pretrain(exp, out: Path, preset: str, progress: Progress) -> dict:
    """DINO on the unlabelled frames; writes ``pretrain/backbone-*.safetensors``."""
    prefix = out / "pretrain" / "backbone"
    summary_path = out / "pretrain" / "pretrain.json"
    if has_params(prefix) and summary_path.is_file():
        print(f"pretrain: done already ({prefix}-*.safetensors)")
        return json.loads(summary_path.read_text())
    t0 = time.perf_counter()
    d = frames(exp, out, "unlabelled", exp.unlabelled, exp.train_hw)
    keys = _keys(exp)
    state = dino_lib.init_dino_state(exp.dino, keys["pretrain"])
    step = dino_lib.make_dino_step(exp.dino)
    ckpt_dir = out / "pretrain" / "ckpt"
    progress.deadline = t0 + exp.pretrain_budget_s if exp.pretrain_budget_s else None
    stopped = None
    try:
        res = fit(
            "dino",
            state,
            step,
            jnp.asarray(d["rgb"]),
            keys["fit"],
            exp.dino_fit,
            checkpoint_dir=str(ckpt_dir),
            progress_fn=progress,
        )
        state, history = res.state, res.history
    except TimeBudgetReached as e:
        stopped = e.args[0]
        ckpt = Checkpointer(ckpt_dir)
        if ckpt.latest_step() is None:
            raise RuntimeError("the time budget ran out before the first checkpoint") from e
        target = {
            "state": state,
            "best": {"params": state.params, "batch_stats": {}},
            "best_val": jnp.float32(0),
        }
        state = ckpt.restore(target)["state"]
        ckpt.close()
        history = []
    finally:
        progress.deadline = None
    save_params(prefix, dino_lib.teacher_backbone(state), exp.dino.vit.dtype)
    last = history[-1] if history else {}
    summary = {
        **_record(exp, preset, "pretrain", t0),
        "steps": int(state.step),
        "stopped_by_budget_at": stopped,
        "loss": last.get("dino/loss"),
        "teacher_entropy": last.get("dino/teacher_entropy"),
        "frames": int(d["rgb"].shape[0]),
        "params": vit_lib.count_params(state.teacher["backbone"]),
        "config": dataclasses.asdict(exp.dino),
    }
    write_json_atomic(summary_path, summary)
    print(
        f"pretrain: {summary['steps']} DINO steps in {summary['wall_s']} s, loss "
        f"{summary['loss']}, teacher entropy {summary['teacher_entropy']}"
    )
    return summary


def _backbone_init(exp, out, model: configs.DuckieFormerModel):
    if model.pretraining == "none":
        return None
    prefix = out / "pretrain" / "backbone"
    if not has_params(prefix):
        raise FileNotFoundError(f"{prefix}-*.safetensors missing: run `o4a duckieformer pretrain`")
    return vit_lib.truncate(load_params(prefix), model.segmenter.vit.num_blocks)


def train_one(
    exp, out, model, seed, train_data, val_data, progress, augment=True, finetune=None, net=None
):
    """Head (Adam) then, if the model says so (or ``finetune``), fine-tuning (AdamW); the best
    balanced validation accuracy of each phase is kept; ``net`` replaces the model's
    segmenter (the depth sweep's heads). Returns (params, record)."""
    net = net or seg.make_segmenter(model.segmenter)
    val = seg.make_segmentation_eval(net, val_data, model.segmenter.num_classes)
    key = jax.random.fold_in(jax.random.key(seed), zlib.crc32(model.tag.encode()) % 2**31)
    k_head, k_fit, k_ft, k_fit2 = jax.random.split(key, 4)
    backbone = _backbone_init(exp, out, model)
    aug = exp.augment if augment else None
    head_cfg = dataclasses.replace(exp.head, augment=aug)
    state = seg.init_segmentation_state(
        net, head_cfg, k_head, None if backbone is None else {"backbone": backbone}
    )
    name = f"{model.tag}_s{seed}"
    res = fit(
        f"{name}_head",
        state,
        seg.make_segmentation_step(net, head_cfg),
        train_data,
        k_fit,
        exp.head_fit,
        eval_fn=val,
        progress_fn=progress,
    )
    params, record = res.best["params"], {"head_val_macc": 1 - res.best_val}
    if model.finetune if finetune is None else finetune:
        ft_cfg = dataclasses.replace(exp.finetune, augment=aug)
        state = seg.init_segmentation_state(net, ft_cfg, k_ft, params)
        res = fit(
            f"{name}_finetune",
            state,
            seg.make_segmentation_step(net, ft_cfg),
            train_data,
            k_fit2,
            exp.finetune_fit,
            eval_fn=val,
            progress_fn=progress,
        )
        if 1 - res.best_val >= record["head_val_macc"]:
            params = res.best["params"]
        record["finetune_val_macc"] = 1 - res.best_val
    return params, record


def test_scores(model, params, data: seg.SegData) -> dict:
    net = seg.make_segmenter(model.segmenter)
    cm = np.asarray(seg.make_confusion(net, model.segmenter.num_classes)(params, data))
    return seg.segmentation_scores(cm)


def model_seeds(exp, model) -> tuple[int, ...]:
    return exp.seeds if model.seeds is None else model.seeds


TRAIN_PARTS = ("models", "curve", "sweep", "sweep_finetune")


def train(exp, out: Path, preset: str, progress: Progress, only=None, parts=TRAIN_PARTS):
    """Every model x seed (skipping those already saved), then the curve and the sweep."""
    t0 = time.perf_counter()
    train_data = seg_data(exp, out, "train", exp.train_hw)
    val_data = seg_data(exp, out, "val", exp.train_hw)
    rows_path = out / "train" / "train.json"
    rows = json.loads(rows_path.read_text())["rows"] if rows_path.is_file() else []
    for model in exp.models if "models" in parts else ():
        if only and model.tag not in only:
            continue
        for seed in model_seeds(exp, model):
            prefix = out / "train" / f"{model.tag}_s{seed}"
            if has_params(prefix):
                continue
            t1 = time.perf_counter()
            params, record = train_one(exp, out, model, seed, train_data, val_data, progress)
            save_params(prefix, params)
            rows = [r for r in rows if (r["tag"], r["seed"]) != (model.tag, seed)]
            rows.append(
                {
                    "tag": model.tag,
                    "seed": seed,
                    **record,
                    "wall_s": round(time.perf_counter() - t1, 1),
                }
            )
            write_json_atomic(rows_path, {**_record(exp, preset, "train", t0), "rows": rows})
            print(f"train: {model.tag} seed {seed}: {record}")
    if exp.curve_sizes and "curve" in parts:
        curve(exp, out, preset, progress)
    if (exp.depth_sweep and "sweep" in parts) or (exp.sweep_finetune and "sweep_finetune" in parts):
        depth_sweep(exp, out, preset, progress, parts)
    return rows


def curve(exp, out, preset, progress) -> list[dict]:
    """mIoU / mAcc on the test split against the number of labelled training frames."""
    path = out / "curve.json"
    done = json.loads(path.read_text())["rows"] if path.is_file() else []
    model = exp.models[0]
    seed = model_seeds(exp, model)[0]
    val_data = seg_data(exp, out, "val", exp.train_hw)
    test_data = seg_data(exp, out, "test", exp.train_hw)
    t0 = time.perf_counter()
    for n in exp.curve_sizes:
        if any(r["labelled"] == n for r in done):
            continue
        saved = out / "train" / f"{model.tag}_s{seed}"
        if n == exp.labelled[0] and has_params(saved):  # the same run as the model's own
            params, record = load_params(saved), {"reused": saved.name}
        else:
            data = seg_data(exp, out, "train", exp.train_hw, num=n)
            params, record = train_one(exp, out, model, seed, data, val_data, progress)
        scores = test_scores(model, params, test_data)
        done.append(
            {
                "model": model.segmenter.name,
                "pretraining": model.pretraining,
                "labelled": n,
                "seed": seed,
                "miou": scores["miou"],
                "macc": scores["macc"],
                "resolution": _res(exp.train_hw),
                "device": device_name(),
                "preset": preset,
                **record,
            }
        )
        write_json_atomic(path, {**_record(exp, preset, "train", t0), "rows": done})
        print(f"curve: {n} labelled frames: mIoU {scores['miou']:.3f} mAcc {scores['macc']:.3f}")
    write_text_atomic(path.with_suffix(".md"), curve_table(done))
    return done


def curve_table(rows: list[dict]) -> str:
    """mIoU / mAcc against the number of labelled training frames."""
    lines = [
        "| model | pretraining | input | labelled frames | mIoU | mAcc | device |",
        "|---|---|---|---:|---:|---:|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["device"], r["model"], r["labelled"])):
        lines.append(
            f"| {r['model']} | {r['pretraining']} | {r['resolution']} | {r['labelled']} | "
            f"{r['miou']:.3f} | {r['macc']:.3f} | {r['device']} |"
        )
    return "\n".join(lines) + "\n"


def depth_sweep(exp, out, preset, progress, parts=TRAIN_PARTS) -> list[dict]:
    """Fig. 3.4: patch heads on the first b blocks, b in ``depth_sweep``, with and without
    augmentations, DINO and random init (all depths' heads trained in one run per setting:
    :func:`o4a_jax.duckieformer.segmentation.make_depth_sweep`); then fine-tuned b-block
    models (with augmentations, DINO) for b in ``sweep_finetune``."""
    path = out / "depth_sweep.json"
    done = json.loads(path.read_text())["rows"] if path.is_file() else []
    train_data = seg_data(exp, out, "train", exp.train_hw)
    val_data = seg_data(exp, out, "val", exp.train_hw)
    test_data = seg_data(exp, out, "test", exp.train_hw)
    deepest = max(exp.depth_sweep or (1,))
    cfg = seg.SegmenterConfig(vit=dataclasses.replace(exp.dino.vit, blocks=deepest))
    net = seg.make_depth_sweep(cfg)
    confusion = seg.make_confusion(net, cfg.num_classes)
    t0 = time.perf_counter()

    def have(b, pretraining, augment, finetune, seed):
        key = (b, pretraining, augment, finetune, seed)
        return any(
            (r["blocks"], r["pretraining"], r["augment"], r["finetune"], r["seed"]) == key
            for r in done
        )

    def save():
        write_json_atomic(path, {**_record(exp, preset, "train", t0), "rows": done})

    for pretraining in ("dino", "none") if exp.depth_sweep and "sweep" in parts else ():
        model = configs.DuckieFormerModel(cfg, pretraining, finetune=False)
        for augment in (False, True):
            for seed in exp.seeds:
                if all(have(b, pretraining, augment, False, seed) for b in exp.depth_sweep):
                    continue
                params, record = train_one(
                    exp,
                    out,
                    model,
                    seed,
                    train_data,
                    val_data,
                    progress,
                    augment,
                    finetune=False,
                    net=net,
                )
                cms = np.asarray(confusion(params, test_data))
                for b in exp.depth_sweep:
                    scores = seg.segmentation_scores(cms[b - 1])
                    done.append(
                        {
                            "blocks": b,
                            "pretraining": pretraining,
                            "augment": augment,
                            "finetune": False,
                            "seed": seed,
                            "miou": scores["miou"],
                            "macc": scores["macc"],
                            "device": device_name(),
                            "preset": preset,
                        }
                    )
                save()
    for b in exp.sweep_finetune if "sweep_finetune" in parts else ():
        model = configs.DuckieFormerModel(
            seg.SegmenterConfig(vit=dataclasses.replace(exp.dino.vit, blocks=b)), "dino"
        )
        for seed in exp.seeds:
            if have(b, "dino", True, True, seed):
                continue
            params, record = train_one(exp, out, model, seed, train_data, val_data, progress)
            scores = test_scores(model, params, test_data)
            done.append(
                {
                    "blocks": b,
                    "pretraining": "dino",
                    "augment": True,
                    "finetune": True,
                    "seed": seed,
                    "miou": scores["miou"],
                    "macc": scores["macc"],
                    "device": device_name(),
                    "preset": preset,
                }
            )
            save()
    write_text_atomic(path.with_suffix(".md"), sweep_table(done))
    return done


def sweep_table(rows: list[dict]) -> str:
    """Fig. 3.4 as a table: mean +- std over seeds per (blocks, init, augment, fine-tuned)."""
    lines = [
        "| blocks | init | augment | fine-tuned | mIoU | mAcc | seeds | device |",
        "|---:|---|---|---|---|---|---:|---|",
    ]
    fields = ("blocks", "pretraining", "augment", "finetune", "device")
    for key in sorted({tuple(r[f] for f in fields) for r in rows}):
        sel = [r for r in rows if tuple(r[f] for f in fields) == key]
        lines.append(
            f"| {key[0]} | {key[1]} | {'yes' if key[2] else 'no'} | "
            f"{'yes' if key[3] else 'no'} | {_mean_std(sel, 'miou')} | "
            f"{_mean_std(sel, 'macc')} | {len(sel)} | {key[4]} |"
        )
    return "\n".join(lines) + "\n"


def _res(hw) -> str:
    return f"{hw[0]}x{hw[1]}"


def _mean_std(rows, key) -> str:
    v = np.asarray([r[key] for r in rows], np.float64)
    return f"{v.mean():.3f} ± {v.std():.3f}" if len(v) > 1 else f"{v.mean():.3f}"


def throughput(model, params, hw, batch: int, dtype: str, min_time_s: float = 1.0) -> dict:
    """Images/s of the segmenter (patch classes) at ``hw``, and its memory at batch 1 (GB).

    On a GPU the ViT runs in ``dtype`` with cuDNN's fused attention; on CPU in float32 with the
    chunked attention."""
    cfg = model.segmenter
    on_gpu = jax.default_backend() == "gpu"
    if on_gpu:
        vit = dataclasses.replace(
            cfg.vit,
            dtype=dtype,
            attention="fused",
            fused_implementation="cudnn" if dtype != "float32" else None,
        )
        cfg = dataclasses.replace(cfg, vit=vit, cnn=dataclasses.replace(cfg.cnn, dtype=dtype))
    net = seg.make_segmenter(cfg)
    f = jax.jit(lambda p, x: seg.predict_patches(net, p, x))
    x = jax.random.randint(jax.random.key(0), (batch, *hw, 3), 0, 256).astype(jnp.uint8)
    t0 = time.perf_counter()
    compiled = f.lower(params, x).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(params, x))
    n, t0 = 0, time.perf_counter()
    while n == 0 or time.perf_counter() - t0 < min_time_s:
        jax.block_until_ready(compiled(params, x))
        n += 1
    rate = batch * n / (time.perf_counter() - t0)
    mem = None
    if on_gpu:
        one = f.lower(params, x[:1]).compile().memory_analysis()
        mem = (one.argument_size_in_bytes + one.output_size_in_bytes + one.temp_size_in_bytes) / 1e9
    return {"im_s": rate, "mem_gb": mem, "batch": batch, "compile_s": compile_s}


def _speed_columns(speed) -> dict:
    on_gpu = jax.default_backend() == "gpu"
    return {
        "cpu_im_s": None if on_gpu else round(speed["im_s"], 2),
        "gpu_im_s": round(speed["im_s"], 1) if on_gpu else None,
        "gpu_mem_gb": None if speed["mem_gb"] is None else round(speed["mem_gb"], 3),
    }


def evaluate(exp, out: Path, preset: str) -> list[dict]:
    """Test mIoU / mAcc of every trained model x seed at every ``eval_hws``, with images/s."""
    t0 = time.perf_counter()
    rows = []
    for model in exp.models:
        seeds = [
            s for s in model_seeds(exp, model) if has_params(out / "train" / f"{model.tag}_s{s}")
        ]
        if not seeds:
            print(f"eval: {model.tag} is not trained (run `o4a duckieformer train`); skipped")
            continue
        for hw in exp.eval_hws:
            test_data = seg_data(exp, out, "test", hw)
            speed = None
            for seed in seeds:
                params = load_params(out / "train" / f"{model.tag}_s{seed}")
                if speed is None:
                    speed = throughput(model, params, hw, exp.bench_batch, exp.bench_dtype)
                scores = test_scores(model, params, test_data)
                rows.append(
                    {
                        "model": model.segmenter.name,
                        "pretraining": model.pretraining,
                        "resolution": _res(hw),
                        "patches": (hw[0] // 8) * (hw[1] // 8),
                        "params": vit_lib.count_params(params),
                        "miou": scores["miou"],
                        "macc": scores["macc"],
                        **_speed_columns(speed),
                        "device": device_name(),
                        "seed": seed,
                        "preset": preset,
                        "iou_per_class": scores["iou_per_class"],
                    }
                )
            sel = rows[-len(seeds) :]
            print(
                f"eval: {model.tag} {_res(hw)}: mIoU {_mean_std(sel, 'miou')}, "
                f"mAcc {_mean_std(sel, 'macc')}, {speed['im_s']:.1f} images/s"
            )
    record = {**_record(exp, preset, "eval", t0), "rows": rows}
    write_json_atomic(out / "segmentation.json", record)
    write_text_atomic(out / "segmentation.md", segmentation_table(rows))
    return rows


def segmentation_table(rows: list[dict]) -> str:
    """Table 3.1's layout, mean ± std over seeds."""
    lines = [
        "| model | pretraining | params | input | patches | CPU im/s | GPU im/s | GPU GB | mIoU "
        "| mAcc | seeds | device |",
        "|---|---|---:|---|---:|---:|---:|---:|---|---|---:|---|",
    ]
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["model"], r["pretraining"], r["resolution"], r["device"]), []).append(
            r
        )
    for (model, pre, res, device), sel in groups.items():
        r = sel[0]

        def fmt(v):
            return "-" if v is None else f"{v:g}"

        lines.append(
            f"| {model} | {pre} | {r['params'] / 1e6:.2f}M | {res} | {r['patches']} | "
            f"{fmt(r['cpu_im_s'])} | {fmt(r['gpu_im_s'])} | {fmt(r['gpu_mem_gb'])} | "
            f"{_mean_std(sel, 'miou')} | {_mean_std(sel, 'macc')} | {len(sel)} | {device} |"
        )
    return "\n".join(lines) + "\n"


def bench(exp, out: Path, preset: str) -> list[dict]:
    """Images/s of every model at ``bench_hws`` (random weights: speed does not depend on them)."""
    t0 = time.perf_counter()
    rows, seen = [], set()
    for model in exp.models:
        if repr(model.segmenter) in seen:  # e.g. the same ViT with and without pretraining
            continue
        seen.add(repr(model.segmenter))
        params = seg.make_segmenter(model.segmenter).init(jax.random.key(0))["params"]
        batches = exp.bench_batches or (exp.bench_batch,) * len(exp.bench_hws)
        for hw, batch in zip(exp.bench_hws, batches, strict=True):
            speed = throughput(model, params, hw, batch, exp.bench_dtype, 2.0)
            rows.append(
                {
                    "model": model.segmenter.name,
                    "resolution": _res(hw),
                    "patches": (hw[0] // 8) * (hw[1] // 8),
                    "params": vit_lib.count_params(params),
                    **_speed_columns(speed),
                    "batch": speed["batch"],
                    "compile_s": round(speed["compile_s"], 1),
                    "dtype": exp.bench_dtype if jax.default_backend() == "gpu" else "float32",
                    "device": device_name(),
                    "preset": preset,
                }
            )
            print(f"bench: {model.segmenter.name} {_res(hw)}: {speed['im_s']:.1f} images/s")
    write_json_atomic(out / "bench.json", {**_record(exp, preset, "bench", t0), "rows": rows})
    return rows


def drive(exp, out: Path, preset: str) -> list[dict]:
    """Closed-loop laps with the learned segmenters, the oracle mask and the HSV baseline, the
    camera seeing the looks the segmenters were trained on (``exp.poses.realistic``)."""
    t0 = time.perf_counter()
    rows = []
    images = "realistic" if exp.poses.realistic else "flat"
    for spec in exp.drives:
        spec = dataclasses.replace(spec, realistic=exp.poses.realistic)
        runs = [
            (f"{exp.model(tag).segmenter.name}_{hw[0]}p", tag, hw) for tag, hw in exp.drive_models
        ]
        hws = sorted({hw for _, _, hw in runs}) or [exp.train_hw]
        for baseline in exp.drive_baselines:
            if baseline == "hsv" and spec.task != "lane_following":
                continue  # the classic stack follows lanes only
            runs += [(f"{baseline}_{hw[0]}p", baseline, hw) for hw in hws]
        for name, tag, hw in runs:
            t1 = time.perf_counter()
            if tag in ("oracle", "hsv"):
                segment = tag
            else:
                model = exp.model(tag)
                params = load_params(out / "train" / f"{tag}_s{model_seeds(exp, model)[0]}")
                net = seg.make_segmenter(model.segmenter)

                def segment(rgb, net=net, params=params):
                    return seg.predict_patches(net, params, rgb[None])[0]

            result = world.drive(spec, hw, segment)
            rows.append(
                {
                    "controller": name,
                    **result,
                    "images": images,
                    "device": device_name(),
                    "preset": preset,
                    "wall_s": round(time.perf_counter() - t1, 1),
                }
            )
            print(
                f"drive: {name} {spec.map} {spec.task}: {result['loops']} loops, "
                f"{result['minor']} minor, {result['major']} major"
            )
    write_json_atomic(out / "drive.json", {**_record(exp, preset, "drive", t0), "rows": rows})
    write_text_atomic(out / "drive.md", drive_table(rows))
    return rows


def drive_table(rows: list[dict]) -> str:
    """Tables 3.2 / 3.3's layout."""
    lines = [
        "| controller | task | map | loops | minor | major | device |",
        "|---|---|---|---:|---:|---:|---|",
    ]
    lines += [
        f"| {r['controller']} | {r['task']} | {r['map']} | {r['loops']:g} | {r['minor']} | "
        f"{r['major']} | {r['device']} |"
        for r in rows
    ]
    return "\n".join(lines) + "\n"


# kind -> (the row fields that identify a row, the markdown table)
RESULT_KINDS = {
    "segmentation": (
        ("model", "pretraining", "resolution", "seed", "device", "preset"),
        lambda rows: segmentation_table(rows),
    ),
    "drive": (("controller", "task", "map", "device", "preset"), lambda rows: drive_table(rows)),
    "bench": (
        ("model", "resolution", "device", "batch", "dtype", "preset"),
        lambda rows: bench_table(rows),
    ),
    "curve": (
        ("model", "pretraining", "labelled", "seed", "resolution", "device", "preset"),
        lambda rows: curve_table(rows),
    ),
    "depth_sweep": (
        ("blocks", "pretraining", "augment", "finetune", "seed", "device", "preset"),
        lambda rows: sweep_table(rows),
    ),
}


def commit(out: Path, kinds=tuple(RESULT_KINDS)) -> list[Path]:
    """Merges ``out/<kind>.json`` rows into ``experiments/results/duckieformer_<kind>.json``
    (a row with the same identifying fields is replaced) and rewrites its ``.md`` table."""
    written = []
    for kind in kinds:
        src = out / f"{kind}.json"
        if not src.is_file():
            continue
        record = json.loads(src.read_text())
        source = {k: record[k] for k in ("command", "git_commit") if k in record}
        key, table = RESULT_KINDS[kind]
        # Last row of a key wins, inside the new file as against the committed one.
        fresh = {tuple(r.get(k) for k in key): {**r, **source} for r in record["rows"]}
        rows = list(fresh.values())
        path = RESULTS / f"duckieformer_{kind}.json"
        old = json.loads(path.read_text())["rows"] if path.is_file() else []
        merged = [r for r in old if tuple(r.get(k) for k in key) not in fresh] + rows
        write_json_atomic(path, {"rows": merged})
        md = path.with_suffix(".md")
        write_text_atomic(md, _preamble(md, kind) + table(merged) + _sources(merged))
        print(f"recorded {len(rows)} rows in {path}")
        written.append(path)
    return written


def _preamble(md: Path, kind: str) -> str:
    """The text above the table of a committed results page (its title and notes, written by
    hand), kept when the table is rewritten; a title for a new page."""
    if md.is_file():
        lines = md.read_text().splitlines(keepends=True)
        head = list(itertools.takewhile(lambda ln: not ln.startswith("|"), lines))
        if head:
            return "".join(head)
    return f"# Duckie-Former: {kind}\n\n"


def _sources(rows: list[dict]) -> str:
    """The commands, commits and devices behind a results table's rows (rows committed before
    ``commit`` recorded them name none)."""
    seen = dict.fromkeys(
        (r["command"], r["git_commit"], r.get("device", "?")) for r in rows if r.get("command")
    )
    if not seen:
        return ""
    lines = [f"- `{c}` at {(g or 'unknown')[:7]} on {d}" for c, g, d in seen]
    return "\nRows produced by:\n\n" + "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Command line.

STAGES = ("pretrain", "train", "eval", "drive", "bench", "all", "commit")
STAGE_RESULTS = {
    "pretrain": (),
    "train": ("curve", "depth_sweep"),
    "eval": ("segmentation",),
    "drive": ("drive",),
    "bench": ("bench",),
    "commit": tuple(RESULT_KINDS),
}


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "duckieformer",
        help="Duckie-Former (chapter 3): DINO ViT, patch segmentation, driving",
        description="Pretrain, train, evaluate and drive Duckie-Former; see the module doc.",
    )
    p.add_argument("stage", choices=STAGES)
    p.add_argument("--preset", choices=sorted(configs.DUCKIEFORMER_PRESETS), default="quick")
    p.add_argument("--out", type=Path, required=True, help="run folder (shared by the stages)")
    p.add_argument("--only", nargs="*", help="train / eval only these model tags (vit1_dino ...)")
    p.add_argument("--seeds", type=int, nargs="*", help="override the preset's seeds")
    p.add_argument(
        "--parts",
        nargs="*",
        choices=TRAIN_PARTS,
        default=TRAIN_PARTS,
        help="what train runs: the models, the labelled-frames curve, the depth sweep",
    )
    p.add_argument("--drive-maps", nargs="*", help="drive only the preset's runs on these maps")
    p.add_argument("--quiet", action="store_true", help="no per-chunk progress lines")
    p.add_argument(
        "--xla-cache", help="compilation cache folder (default OUT/xla_cache; none: off)"
    )
    p.add_argument(
        "--commit-results",
        action="store_true",
        help="merge rows into experiments/results/duckieformer_*.json",
    )
    p.set_defaults(func=main)


@contextlib.contextmanager
def xla_cache(path: Path | None):
    """JAX's persistent compilation cache in ``path`` for the duration (None: off).

    The stages rebuild the same jitted steps for every seed and model of one shape; with the
    cache on, each is compiled once and then loaded, even within one process. The previous
    settings are restored afterwards."""
    if path is None:
        yield
        return
    from jax.experimental.compilation_cache import compilation_cache as cc

    names = (
        "jax_compilation_cache_dir",
        "jax_persistent_cache_min_compile_time_secs",
        "jax_persistent_cache_min_entry_size_bytes",
    )
    before = {n: getattr(jax.config, n) for n in names}
    for n, v in zip(names, (str(path), 1.0, 0), strict=True):  # only compiles worth a file
        jax.config.update(n, v)
    cc.reset_cache()
    try:
        yield
    finally:
        for n, v in before.items():
            jax.config.update(n, v)
        cc.reset_cache()


def main(args: argparse.Namespace) -> int:
    cache = None if args.xla_cache == "none" else Path(args.xla_cache or args.out / "xla_cache")
    with xla_cache(cache):
        return run(args)


def run(args: argparse.Namespace) -> int:
    exp = configs.DUCKIEFORMER_PRESETS[args.preset]()
    if args.only:
        unknown = [t for t in args.only if t not in [m.tag for m in exp.models]]
        if unknown:
            raise ValueError(
                f"unknown model tags {unknown} (preset: {[m.tag for m in exp.models]})"
            )
        exp = dataclasses.replace(
            exp,
            models=tuple(m for m in exp.models if m.tag in args.only),
            drive_models=tuple(d for d in exp.drive_models if d[0] in args.only),
        )
    if args.seeds:  # for every model, those with seeds of their own too
        models = tuple(dataclasses.replace(m, seeds=None) for m in exp.models)
        exp = dataclasses.replace(exp, seeds=tuple(args.seeds), models=models)
    if args.drive_maps:
        drives = tuple(d for d in exp.drives if d.map in args.drive_maps)
        if not drives:
            raise ValueError(f"no drive of the preset is on {args.drive_maps}")
        exp = dataclasses.replace(exp, drives=drives)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    progress = Progress(out / "metrics.jsonl", quiet=args.quiet)
    stages = ("pretrain", "train", "eval", "drive") if args.stage == "all" else (args.stage,)
    t0 = time.perf_counter()
    for stage in stages:
        t1 = time.perf_counter()
        if stage == "pretrain":
            if any(m.pretraining == "dino" for m in exp.models) or exp.depth_sweep:
                pretrain(exp, out, args.preset, progress)
        elif stage == "train":
            train(exp, out, args.preset, progress, only=args.only, parts=args.parts)
        elif stage == "eval":
            print(segmentation_table(evaluate(exp, out, args.preset)))
        elif stage == "drive":
            print(drive_table(drive(exp, out, args.preset)))
        elif stage == "bench":
            print(bench_table(bench(exp, out, args.preset)))
        if args.commit_results or stage == "commit":
            commit(out, STAGE_RESULTS[stage])
        print(f"{stage}: {time.perf_counter() - t1:.0f} s")
    if len(stages) > 1:
        print(f"all stages: {time.perf_counter() - t0:.0f} s; outputs in {out}")
    progress.file.close()
    return 0


def bench_table(rows: list[dict]) -> str:
    lines = [
        "| model | input | params | batch | dtype | CPU im/s | GPU im/s | GPU GB (batch 1) "
        "| device |",
        "|---|---|---:|---:|---|---:|---:|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['model']} | {r['resolution']} | {r['params'] / 1e6:.2f}M | "
            f"{r['batch']} | {r['dtype']} | {r['cpu_im_s'] or '-'} | "
            f"{r['gpu_im_s'] or '-'} | {r['gpu_mem_gb'] or '-'} | {r['device']} |"
        )
    return "\n".join(lines) + "\n"
