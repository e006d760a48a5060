"""The device jobs walk their stages on a CPU: each call resumes from what the last returned."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER_JOB = ROOT / "experiments" / "jobs" / "indoor_paper_gpu.sh"


@pytest.mark.skipif(shutil.which("bash") is None, reason="the device jobs are bash scripts")
def test_paper_job_stages_resume_from_what_each_call_returns(tmp_path):
    # python3 is this interpreter; every stage works in a fresh folder of its own, as a fresh
    # device would, with only the files the previous call returned
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"
    cache = str(tmp_path / "xla_cache")  # the calls share compiled programs, as on one device
    base = dict(
        os.environ, PRESET="tiny", SEED="0", LIMIT="400", PATH=path, JAX_COMPILATION_CACHE_DIR=cache
    )

    def stage(name: str, tag: str = "", **extra: str) -> Path:
        out, work = tmp_path / f"{name}{tag}", tmp_path / f"work_{name}{tag}"
        env = dict(base, STAGE=name, OUT=str(out), WORK=str(work), **extra)
        proc = subprocess.run(
            ["bash", str(PAPER_JOB)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900
        )
        log = (out / "log.txt").read_text() if (out / "log.txt").exists() else ""
        assert proc.returncode == 0, proc.stdout + proc.stderr + log[-3000:]
        assert f"stage={name} rc=0" in (out / "card.txt").read_text(), log[-3000:]
        return out

    # the local stage in two slices, one call each; the second goes on from the first's hand-off
    sliced = "o4a.local_slices=2 o4a.local_fit.num_steps=4"
    first = stage("local", "_1", X=sliced)
    names = {p.name for p in first.iterdir()}
    assert {"handoff.json", "inputs.json", "train_local.json"} <= names
    assert any(n.startswith("handoff-") for n in names) and len(names) <= 8  # what comes back
    assert json.loads((first / "handoff.json").read_text())["num_steps"] == 2
    local = stage("local", "_2", FROM=str(first), X=sliced)
    log = [json.loads(line) for line in (local / "metrics.jsonl").read_text().splitlines()]
    assert {r["step"] for r in log if "local/loss" in r} == {4}  # the second slice alone
    assert json.loads((local / "handoff.json").read_text())["num_steps"] == 4
    heads = stage("heads", FROM=str(local), X=sliced)
    log = [json.loads(line) for line in (heads / "metrics.jsonl").read_text().splitlines()]
    assert any("local/from_handoff" in r for r in log)  # h and f-dagger were not trained again
    assert (heads / "model.json").is_file() and any(heads.glob("o4a-*.safetensors"))
    assert len(list(heads.iterdir())) <= 8
    evaluated = stage("eval", FROM=str(heads), METHODS="o4a", X=sliced)
    rows = json.loads((evaluated / "results.json").read_text())["rows"]
    assert rows and {r["method"] for r in rows} == {"o4a"}
    assert not (evaluated / "train_eval.json").exists()  # from the export: nothing trained
    swept = stage(
        "sweep", FROM=str(heads), TOOL_ARGS="--test-episodes --nav oracle_stop=1", X=sliced
    )
    record = json.loads((swept / "nav_sweep.json").read_text())
    assert {r["method"] for r in record["rows"]} == {"o4a", "o4a[oracle_stop=1]", "random"}
    assert {r["split"] for r in record["rows"]} == {"test"}
    assert record["command"].endswith(f"--set {sliced}")
    replayed = stage("replay", FROM=str(heads), TOOL_ARGS="--nav warp=2 --stop stop=3", X=sliced)
    record = json.loads((replayed / "stop_replay.json").read_text())
    assert {r["method"] for r in record["rows"]} == {"o4a", "o4a[stop=3]", "oracle", "random"}
    assert {r["split"] for r in record["rows"]} == {"validation"}
    # the bins done so far, written after each: what a call cut short would return instead
    partial = json.loads(
        (tmp_path / "work_replay" / "seed_0" / "stop_replay.partial.json").read_text()
    )
    assert partial["rows"] == [r for r in record["rows"] if r["method"] != "random"]
    with pytest.raises(AssertionError, match="STAGE must be"):
        stage("probe")
