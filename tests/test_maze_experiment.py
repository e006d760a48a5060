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
            "--out", str(out), "--no-progress", "--seeds", "0"]  # fmt: skip
    assert cli.main(argv) == 2  # a missing layout file is a clean error, not a traceback
    argv[argv.index(str(mazes["pillar"]) + "_")] = "omaze"
    assert cli.main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    rows = results["rows"]
    per_seed = [r for r in rows if r["seed"] == 0]
    assert [r["maze"] for r in per_seed] == ["open_b", "omaze", "mean"]
    assert {(r["maze"], r["seed"]) for r in rows if isinstance(r["seed"], str)} == {
        (m, s) for m in ("open_b", "omaze", "mean") for s in ("mean", "std")
    }
    for r in rows:
        assert {"maze", "method", "seed", "sr", "ssr", "spl", "episodes"} <= set(r)
        assert r["method"] == "o4a"
        if r["seed"] != "std":
            assert 0.0 <= r["spl"] <= r["sr"] <= r["ssr"] <= 1.0
    assert results["device"] and results["command"].startswith("o4a maze")
    assert (out / "results.md").stat().st_size > 0
    for name in ("graph.png", "pca.png", "metrics.jsonl"):
        assert (out / "seed_0" / name).stat().st_size > 0
    # A second run in the same folder resumes every stage instead of retraining.
    assert cli.main(argv) == 0
    log = (out / "seed_0" / "metrics.jsonl").read_text()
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
    ckpt = out / "seed_0" / "checkpoints" / "local"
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
    log = (out / "seed_0" / "metrics.jsonl").read_text()
    lines = [json.loads(line) for line in log.splitlines()]
    resumed = [line["local/resumed_from"] for line in lines if "local/resumed_from" in line]
    assert resumed and resumed[-1] >= 40  # progress before the kill was kept
    assert json.loads((out / "results.json").read_text())["rows"][0]["maze"] == "open_b"


def test_a_run_stopped_between_seeds_keeps_the_finished_seeds(tmp_path, mazes, monkeypatch):
    real = maze_exp.run_seed

    class TimeLimit(Exception):
        pass

    def run_seed(exp, *args, **kwargs):
        if exp.seed == 1:
            raise TimeLimit  # as a device command's time limit would stop it
        return real(exp, *args, **kwargs)

    monkeypatch.setattr(maze_exp, "run_seed", run_seed)
    out = tmp_path / "run"
    with pytest.raises(TimeLimit):
        maze_exp.run(configs.maze_tiny(), [mazes["open_a"]], [], [mazes["open_b"]], out,
                     show_progress=False, seeds=[0, 1])  # fmt: skip
    record = json.loads((out / "results.json").read_text())
    assert record["seeds"] == [0] and record["complete"] is False
    assert {r["seed"] for r in record["rows"]} == {0, "mean", "std"}
    assert (out / "results.md").read_text().startswith("Partial: seeds [0] of [0, 1]")


def test_seed_aggregates_are_mean_and_std_over_seeds():
    rows = []
    for seed, (a, b) in enumerate([(1.0, 0.5), (0.8, 0.7)]):
        for maze, sr in (("x", a), ("y", b)):
            rows.append({"maze": maze, "method": "o4a", "seed": seed, "sr": sr, "ssr": sr,
                         "spl": sr / 2, "mean_steps": 3.0, "episodes": 10})  # fmt: skip
    out = maze_exp.aggregate(rows)
    get = {(r["maze"], r["seed"]): r for r in out}
    assert get[("mean", 0)]["sr"] == pytest.approx(0.75) and get[("mean", 1)]["sr"] == 0.75
    assert get[("x", "mean")]["sr"] == pytest.approx(0.9)
    assert get[("x", "std")]["sr"] == pytest.approx(0.1)
    assert get[("mean", "std")]["sr"] == pytest.approx(0.0)
    assert get[("y", "mean")]["episodes"] == 20 and get[("y", "mean")]["seeds"] == 2
    assert "0.900 ± 0.100" in maze_exp.results_table(out, "t")


def _run_record(seed, srs, config=None):
    rows = [{"maze": m, "method": "o4a", "seed": seed, "sr": sr, "ssr": sr, "spl": sr / 2,
             "mean_steps": 3.0, "episodes": 10}
            for m, sr in zip("xy", srs, strict=True)]  # fmt: skip
    return {"experiment": "maze", "preset": "paper", "command": f"o4a maze --seeds {seed}",
            "device": "gpu", "git_commit": "abc1234", "seeds": [seed], "wall_clock_s": 5.0,
            "timings_s": {f"seed_{seed}": {"local_s": 1.0}}, "config": config or {"a": 1},
            "split": {"test": ["x", "y"]}, "rows": maze_exp.aggregate(rows)}  # fmt: skip


def test_runs_of_one_seed_each_merge_into_one_table(tmp_path):
    for seed, srs in ((0, (1.0, 0.5)), (1, (0.8, 0.7))):
        (tmp_path / f"s{seed}").mkdir()
        (tmp_path / f"s{seed}" / "results.json").write_text(json.dumps(_run_record(seed, srs)))
    out = tmp_path / "merged" / "maze"
    argv = ["maze-merge", str(tmp_path / "s0"), str(tmp_path / "s1"), "--out", str(out)]
    assert cli.main(argv) == 0
    merged = json.loads(out.with_suffix(".json").read_text())
    get = {(r["maze"], r["seed"]): r for r in merged["rows"]}
    assert get[("x", "mean")]["sr"] == pytest.approx(0.9)
    assert get[("x", "std")]["sr"] == pytest.approx(0.1)
    assert get[("mean", 1)]["sr"] == pytest.approx(0.75) and get[("y", "mean")]["seeds"] == 2
    assert merged["seeds"] == [0, 1] and set(merged["timings_s"]) == {"seed_0", "seed_1"}
    assert "0.900 ± 0.100" in out.with_suffix(".md").read_text()
    with pytest.raises(ValueError, match="seed appears"):
        maze_exp.merge_runs([tmp_path / "s0", tmp_path / "s0"], out)
    (tmp_path / "s2").mkdir()
    (tmp_path / "s2" / "results.json").write_text(json.dumps(_run_record(2, (1, 1), {"a": 2})))
    with pytest.raises(ValueError, match="differ in 'config'"):
        maze_exp.merge_runs([tmp_path / "s0", tmp_path / "s2"], out)
    assert cli.main(["maze-merge", str(tmp_path / "nowhere"), "--out", str(out)]) == 2


@pytest.mark.slow
def test_o4a_learns_to_navigate_a_small_maze(tmp_path, mazes):
    """Trains on two small mazes and navigates an unseen copy: well above a random walk's SR."""
    exp = configs.maze_learning_test()
    out = tmp_path / "learn"
    rows = maze_exp.run(exp, [mazes["open_a"], mazes["pillar"]], [], [mazes["open_b"]], out,
                        show_progress=False)  # fmt: skip
    assert rows[0]["sr"] >= 0.6 and rows[0]["seed"] == exp.seed, rows[0]


@pytest.mark.parametrize(
    "registry",
    [
        "MAZE_PRESETS",
        "BASELINE_PRESETS",
        "DUCKIEFORMER_PRESETS",
        "INDOOR_PRESETS",
        "INDOOR_BASELINE_PRESETS",
    ],
)
def test_every_preset_passes_its_own_validation(registry):
    # The GPU presets never run in CI, so a validation rule that one of them breaks (the paper
    # preset's single start against the restart-chunk rule) is caught only here.
    for name, make in getattr(configs, registry).items():
        assert make() is not None, f"{registry}[{name!r}]"
