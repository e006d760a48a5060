"""The ``o4a duckieformer`` command end to end on the tiny preset: every stage, the documented
result keys, resuming, committing; and the depth sweep's heads against single-depth models."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import cli, configs
from experiments import duckieformer as df
from o4a_jax.duckieformer import segmentation as seg
from o4a_jax.nets import vit as vit_lib


def test_cli_runs_every_stage_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setattr(df, "RESULTS", tmp_path / "results")  # keep the repo's results clean
    out = tmp_path / "run"
    argv = ["duckieformer", "all", "--preset", "tiny", "--out", str(out), "--quiet"]
    assert cli.main(argv) == 0
    exp = configs.duckieformer_tiny()
    # DINO's teacher backbone, in files of at most 16 MiB, loads as the ViT's params
    backbone = df.load_params(out / "pretrain" / "backbone")
    assert set(backbone) >= {"patch_embed", "pos_embed", "cls_token", "block_0", "norm"}
    pre = json.loads((out / "pretrain" / "pretrain.json").read_text())
    assert pre["steps"] == exp.dino.num_steps and np.isfinite(pre["loss"])
    rows = json.loads((out / "segmentation.json").read_text())["rows"]
    keys = {"model", "pretraining", "resolution", "params", "miou", "macc", "cpu_im_s",
            "gpu_im_s", "gpu_mem_gb", "device", "seed"}  # fmt: skip
    assert rows and all(keys <= set(r) for r in rows)
    assert {r["model"] for r in rows} == {"vit1"} and rows[0]["pretraining"] == "dino"
    assert all(0 <= r["miou"] <= 1 and 0 <= r["macc"] <= 1 and r["cpu_im_s"] > 0 for r in rows)
    drive = json.loads((out / "drive.json").read_text())["rows"]
    assert [r["controller"] for r in drive] == ["vit1_24p"]
    assert {"controller", "task", "map", "loops", "minor", "major"} <= set(drive[0])
    curve = json.loads((out / "curve.json").read_text())["rows"]
    assert [r["labelled"] for r in curve] == [3, 6] and curve[1].get("reused")
    sweep = json.loads((out / "depth_sweep.json").read_text())["rows"]
    assert {(r["pretraining"], r["augment"], r["finetune"]) for r in sweep} == {
        ("dino", False, False), ("dino", True, False), ("none", False, False),
        ("none", True, False), ("dino", True, True),
    }  # fmt: skip
    # a second run finds everything done and changes nothing
    before = (out / "segmentation.json").read_text()
    assert cli.main(argv[:1] + ["train"] + argv[2:]) == 0
    assert json.loads((out / "train" / "train.json").read_text())["rows"][0]["seed"] == 0
    assert cli.main(argv[:1] + ["eval"] + argv[2:]) == 0
    new = json.loads((out / "segmentation.json").read_text())["rows"]
    assert [r["miou"] for r in new] == [r["miou"] for r in json.loads(before)["rows"]]
    # commit merges the run's rows into the results folder
    assert cli.main(argv[:1] + ["commit"] + argv[2:]) == 0
    for kind in ("segmentation", "drive", "curve", "depth_sweep"):
        assert (tmp_path / "results" / f"duckieformer_{kind}.json").is_file()
    committed = json.loads((tmp_path / "results" / "duckieformer_segmentation.json").read_text())
    assert all(r["command"] == "o4a duckieformer eval --preset tiny" for r in committed["rows"])
    md = (tmp_path / "results" / "duckieformer_segmentation.md").read_text()
    assert "`o4a duckieformer eval --preset tiny` at" in md  # the table names its source
    assert cli.main(argv[:1] + ["train", "--only", "vit9_dino"] + argv[2:]) == 2


def test_depth_sweep_heads_equal_single_depth_models():
    vit = vit_lib.ViTConfig.named("vit_nano8", pos_grid=(2, 2), query_chunk=1024)
    cfg = seg.SegmenterConfig(vit=vit, num_classes=3)
    sweep = seg.make_depth_sweep(cfg)
    params = sweep.init(jax.random.key(0))["params"]
    images = jax.random.randint(jax.random.key(1), (2, 16, 24, 3), 0, 256).astype(jnp.uint8)
    logits = jax.jit(sweep.apply)({"params": params}, images)
    assert logits.shape == (2, 2, 2, 3, 3)  # (depth, batch, rows, cols, classes)
    for b in (1, 2):
        single = seg.make_segmenter(
            seg.SegmenterConfig(vit=dataclasses.replace(vit, blocks=b), num_classes=3)
        )
        p = {
            "backbone": vit_lib.truncate(params["backbone"], b),
            "head": jax.tree.map(lambda x, b=b: x[b - 1], params["head"]),
        }
        np.testing.assert_allclose(
            jax.jit(single.apply)({"params": p}, images), logits[b - 1], atol=1e-5
        )
    with pytest.raises(ValueError, match="probes a ViT"):
        seg.make_depth_sweep(seg.SegmenterConfig(backbone="cnn"))


def test_realistic_option_renders_the_realistic_looks_for_training_and_driving(monkeypatch):
    from experiments import duckieformer_world as world
    from experiments import duckietown as dt

    key = jax.random.key(3)
    flat, real = (
        world.render_road_frames(
            ("small_loop",), 4, (24, 32), key, world.PoseSampling(batch=4, realistic=r)
        )
        for r in (False, True)
    )
    np.testing.assert_array_equal(flat["pose"], real["pose"])  # same poses, other looks

    def spread(frames):  # colour spread inside each class: flat colours have (almost) none
        rgb, label = frames["rgb"].astype(np.float32), frames["label"]
        return np.mean([rgb[label == c].std(0).mean() for c in np.unique(label)])

    assert spread(real) > 2 * spread(flat)

    seen = []

    def fake_table(tmaps, routes, groups, config, steps):
        seen.extend(groups)
        return [(groups[0], 0, [{"loops": 0, "minor": 0, "major": 0}])], 0.0, 0.0, 1, 0.0

    monkeypatch.setattr(dt, "run_table", fake_table)
    for realistic in (False, True):
        for segment in ("oracle", lambda rgb: jnp.zeros((3, 4), jnp.int32)):
            spec = world.DriveSpec("small_loop", max_steps=2, realistic=realistic)
            world.drive(spec, (24, 32), segment)
            assert seen[-1].camera.realistic == realistic
            assert seen[-1].camera.lens == ("duckiebot" if realistic else "pinhole")
