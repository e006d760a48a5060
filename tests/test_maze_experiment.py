"""The maze experiment end to end: the CLI contract, kill-and-resume, and that O4A learns."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from experiments import cli, configs
from experiments import maze as maze_exp
from o4a_jax.train import FitConfig

OPEN = "########\n#......#\n#......#\n#......#\n#......#\n#......#\n#......#\n########\n"
PILLAR = "########\n#......#\n#......#\n#..##..#\n#..##..#\n#......#\n#......#\n########\n"
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def mazes(tmp_path):
    paths = {}
    for name, text in (("open_a", OPEN), ("pillar", PILLAR), ("open_b", OPEN)):
        paths[name] = tmp_path / f"{name}.txt"
        paths[name].write_text(text)
    return paths


def test_cli_writes_results_with_the_documented_keys(tmp_path, mazes):
    out = tmp_path / "run"
    argv = ["maze", "--preset", "tiny", "--train", str(mazes["open_a"]), "--val",
            str(mazes["pillar"]), "--test", str(mazes["open_b"]), str(mazes["pillar"]) + "_",
            "--out", str(out), "--no-progress"]  # fmt: skip
    assert cli.main(argv) == 2  # a missing layout file is a clean error, not a traceback
    argv[argv.index(str(mazes["pillar"]) + "_")] = "omaze"
    assert cli.main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    rows = results["rows"]
    assert [r["maze"] for r in rows] == ["open_b", "omaze", "mean"]
    for r in rows:
        assert {"maze", "sr", "ssr", "spl", "episodes"} <= set(r)
        assert 0.0 <= r["spl"] <= r["sr"] <= r["ssr"] <= 1.0
    assert results["device"] and results["command"].startswith("o4a maze")
    for name in ("results.md", "graph.png", "pca.png", "metrics.jsonl"):
        assert (out / name).stat().st_size > 0
    # A second run in the same folder resumes every stage instead of retraining.
    assert cli.main(argv) == 0
    log = (out / "metrics.jsonl").read_text()
    assert '"local/resumed_from": 4.0' in log and '"geodesic/resumed_from": 4.0' in log
    again = json.loads((out / "results.json").read_text())["rows"]
    assert [r["sr"] for r in again] == [r["sr"] for r in rows]


def _experiment(local_steps, save_every):
    exp = configs.maze_tiny()
    o4a = dataclasses.replace(
        exp.o4a, local_fit=FitConfig(local_steps, save_every, save_every, save_every)
    )
    return dataclasses.replace(exp, o4a=o4a)


def test_killed_run_resumes_from_its_last_checkpoint(tmp_path, mazes):
    out = tmp_path / "run"
    code = "\n".join(
        [
            f"import sys; sys.path.insert(0, {str(ROOT)!r})",
            "from pathlib import Path",
            "from tests.test_maze_experiment import _experiment",
            "from experiments import maze",
            f"maze.run(_experiment(400, 20), [{str(mazes['open_a'])!r}], [],"
            f" [{str(mazes['open_b'])!r}], Path({str(out)!r}), show_progress=False)",
        ]
    )
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True)
    ckpt = out / "checkpoints" / "local"
    deadline = time.time() + 240
    try:
        while time.time() < deadline:
            steps = [int(p.name) for p in ckpt.glob("[0-9]*") if p.name.isdigit()]
            if steps and max(steps) >= 40:
                break
            assert proc.poll() is None, "the run ended before it could be killed"
            time.sleep(0.2)
        else:
            pytest.fail("no checkpoint appeared in time")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    saved = max(int(p.name) for p in ckpt.glob("[0-9]*") if p.name.isdigit())
    maze_exp.run(_experiment(60, 20) if saved >= 60 else _experiment(saved + 20, 20),
                 [mazes["open_a"]], [], [mazes["open_b"]], out, show_progress=False)  # fmt: skip
    lines = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    resumed = [line["local/resumed_from"] for line in lines if "local/resumed_from" in line]
    assert resumed and resumed[-1] >= 40  # progress before the kill was kept
    assert json.loads((out / "results.json").read_text())["rows"][0]["maze"] == "open_b"


@pytest.mark.slow
def test_o4a_learns_to_navigate_a_small_maze(tmp_path, mazes):
    """Trains on two small mazes and navigates an unseen copy: well above a random walk's SR."""
    exp = configs.maze_learning_test()
    out = tmp_path / "learn"
    rows = maze_exp.run(exp, [mazes["open_a"], mazes["pillar"]], [], [mazes["open_b"]], out,
                        show_progress=False)  # fmt: skip
    assert rows[0]["sr"] >= 0.6, rows[0]
