"""``o4a indoor-nav`` (Table 4.3 indoors): the tiny preset end to end through its stages, the
baselines GC-BC, SPTM and ViNG from an export with their validation sweeps, the table's
aggregation against numpy, the scene list, map errors, the augmentation hook."""

import dataclasses
import functools
import json
import math
import shutil

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from experiments import (
    baseline_methods,
    cli,
    configs,
    indoor_dtype,
    indoor_figures,
    indoor_nav_sweep,
    indoor_oracle,
    indoor_rank,
    indoor_stop_replay,
)
from experiments import indoor_o4a as nav
from experiments import indoor_probe as probe
from o4a_jax import checkpoint as ckpt_lib
from o4a_jax import data as data_lib
from o4a_jax import graph as graph_lib
from o4a_jax import navigate as nav_lib
from o4a_jax import pipeline, train, view_warp
from o4a_jax.augment import AugmentConfig
from o4a_jax.nets import HeadsConfig, ResNetConfig, make_backbone, make_locomotion_head
from sims.indoor import (
    ACTION_NAMES,
    FORWARD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    STOP,
    load_scene,
    make_indoor,
)
from sims.maze import env as maze_env
from sims.maze import explore as maze_explore
from sims.maze import layout

MAZE = "#######\n#.....#\n#.#.#.#\n#.....#\n#######\n"

pytestmark = pytest.mark.usefixtures("allow_rank_promotion")  # MJX promotes ranks


def test_tiny_preset_end_to_end_and_eval_from_the_export(tmp_path):
    out = tmp_path / "run"
    base = ["indoor-nav", "--preset", "tiny", "--out", str(out), "--seeds", "0", "--no-progress"]
    assert cli.main(base + ["--stage", "all"]) == 0
    record = json.loads((out / "results.json").read_text())
    exp = configs.indoor_tiny()
    rows = record["rows"]
    keys = {"method", "scene", "difficulty", "seed", "sr", "ssr", "spl", "cft", "dtg", "episodes"}
    assert all(keys <= set(r) for r in rows)
    per = [r for r in rows if isinstance(r["seed"], int) and r["scene"] != "mean"]
    per = [r for r in per if r["difficulty"] != "mean"]
    assert {r["method"] for r in per} == {"o4a", "random"}
    assert {r["scene"] for r in per} == set(exp.scenes)
    # the tiny preset's scenes are 71-74 m^2: every bin has pairs, each the preset's episodes
    assert {r["difficulty"] for r in per} == {"easy", "medium", "hard", "very_hard"}
    assert len(per) == 2 * 2 * 4 and all(r["episodes"] == exp.episodes for r in per)
    assert all(0 <= r[k] <= 1 for r in per for k in ("sr", "ssr", "spl", "cft"))
    assert all(r["sr"] <= r["ssr"] + 1e-9 for r in per)
    mean = [r for r in rows if r["scene"] == "mean" and r["seed"] == "mean"]
    assert {(r["method"], r["difficulty"]) for r in mean} == {
        (m, d) for m in ("o4a", "random") for d in ("easy", "medium", "hard", "very_hard", "mean")
    }
    assert {r["seed"] for r in rows} == {0, "mean", "std"}
    assert "| o4a |" in (out / "results.md").read_text()
    seed_dir = out / "seed_0"
    files = [p for p in (seed_dir / "model").iterdir()]
    assert files and all(p.stat().st_size <= 16 * 2**20 for p in files)
    exported = nav.load_model(
        seed_dir / "model", exp.o4a, list(exp.scenes), nav.scene_inputs(exp.scene)
    )
    # an export is refused for scenes built otherwise (here: with wall features)
    decor = nav.scene_inputs(dataclasses.replace(exp.scene, wall_decor=0.5))
    assert decor == {"wall_decor": 0.5} and nav.scene_inputs(exp.scene) is None
    with pytest.raises(pipeline.StaleCheckpointError, match="scenes built with"):
        nav.load_model(seed_dir / "model", exp.o4a, list(exp.scenes), decor)
    assert exported.reach is not None  # the tiny preset trains the reach head: it travels too
    assert exported.agent(nav_lib.NavigationConfig(stop_on="reach")).reach is not None
    # an eval call finds the exported model: no data, no training, the same O4A rows
    before = json.loads((seed_dir / "eval_o4a.json").read_text())["rows"]
    (seed_dir / "train_all.json").unlink()
    assert cli.main(base + ["--stage", "eval", "--methods", "o4a"]) == 0
    assert not (seed_dir / "train_eval.json").exists()
    after = json.loads((seed_dir / "eval_o4a.json").read_text())["rows"]
    assert [(r["sr"], r["spl"], r["dtg"]) for r in after] == [
        (r["sr"], r["spl"], r["dtg"]) for r in before
    ]
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert {r["method"] for r in rows} == {"o4a", "random"}  # random's rows were kept
    # the probe resumes the finished run (nothing retrains) and measures every scene
    logged = (seed_dir / "metrics.jsonl").read_text().splitlines()
    assert cli.main(base + ["--stage", "probe"]) == 0
    probed = json.loads((out / "probe.json").read_text())
    assert "local_s" in probed["timings"]["seed_0"]
    new_lines = (seed_dir / "metrics.jsonl").read_text().splitlines()[len(logged) :]
    keys = {k for line in new_lines for k in json.loads(line) if k not in ("step", "time_s")}
    resumed = {k.split("/")[0] for k in keys if k.endswith("/resumed_from")}
    assert resumed == {"local", "dynamics", "geodesic", "reach"}  # every network restored ...
    assert all(
        k.endswith(("/resumed_from", "/from_handoff")) or k.startswith("graph/") for k in keys
    )  # ... none trained (h and f-dagger from the local stage's hand-off)
    assert [r["scene"] for r in probed["rows"]] == list(exp.scenes)
    for r in probed["rows"]:
        assert r["vertices"] > 0 and 0 <= r["graph_unreachable"] <= 1
        assert 0 <= r["graph_local_sign"] <= 1
        assert r["dh_consecutive_median"] > 0 and r["geodesic_moves"] > 0
        assert -1 <= r["geodesic_spearman"] <= 1 and 0 <= r["geodesic_local_sign"] <= 1
        assert 0 <= r["dynamics_action_accuracy"] <= 1 and r["dynamics_residual_ratio"] >= 0
        assert 0 <= r["localisation_fine"] <= r["localisation_right"] <= 1  # fine is stricter
        assert 0 <= r["pixels_localisation_fine"] <= r["pixels_localisation_right"] <= 1
        fit = r["p_plus_graph_local_sign"]  # nan where a tiny graph joins no recorded move
        assert np.isnan(fit) or 0 <= fit <= 1
        assert -1 <= r["p_plus_graph_spearman"] <= 1
        assert "radius_sweep" not in r  # the preset keeps every closure: nothing to sweep
    assert "| 0 | office_3 |" in (out / "probe.md").read_text()
    # the oracle graph's p+ beside the run's own, on the same episodes: only p+ trains
    methods = [
        "o4a",
        "f_graph_descent",  # code_graph_rows; its rendered twin differs by the lookahead alone
    ]
    argv = ["--preset", "tiny", "--out", str(out), "--seeds", "0", "--methods", *methods]
    assert indoor_oracle.main(argv) == 0
    oracle = json.loads((out / "oracle.json").read_text())
    own = [r for r in oracle["rows"] if r["method"] == "o4a"]
    assert [(r["sr"], r["spl"], r["dtg"]) for r in own] == [
        (r["sr"], r["spl"], r["dtg"]) for r in after
    ]  # the run's own O4A, as its eval stage measured it
    assert [r["method"] for r in oracle["rows"]] == [m for m in methods for _ in own]
    assert [r["scene"] for r in oracle["scenes"]] == list(exp.scenes)
    for r in oracle["scenes"]:
        assert r["oracle_closures"] > 0 and 0 <= r["oracle_graph_local_sign"] <= 1
        assert 0 <= r["geodesic_local_sign"] <= 1
    assert (seed_dir / "checkpoints" / "geodesic_oracle").is_dir()
    # Fig. 4.5 / 4.7 from the trained run (every stage resumed): the traced episodes are the
    # eval stage's, with its outcomes
    argv = ["--preset", "tiny", "--out", str(out), "--episodes", str(exp.episodes)]
    assert indoor_figures.main(argv) == 0
    for name in ("trajectories.png", "graph.png", "pca.png", "episode.gif"):
        assert (seed_dir / "figures" / name).stat().st_size > 0
    traced = json.loads((out / "figures.json").read_text())["seeds"]["seed_0"]["episodes"]
    assert {(r["scene"], r["difficulty"]): r["sr"] for r in after} == {
        (scene, b): np.mean(o["success"])
        for scene, by_bin in traced.items()
        for b, o in by_bin.items()
    }  # every episode of the eval stage, traced step by step, ends as it measured
    # one-step agreement: resumes the oracle p+ above (a --p-plus refit takes the same path),
    # fits p+ over the poses and refits one f with the retrieval term
    argv = ["--preset", "tiny", "--out", str(out), "--samples", "8", "--f", "retrieval=1"]
    assert indoor_rank.main(argv) == 0
    rank = json.loads((out / "rank.json").read_text())
    assert "fit_oracle_s" in rank["timings"]["seed_0"]
    assert [r["scene"] for r in rank["rows"]] == list(exp.scenes)
    scorers = {"table_h_rendered", "p+_oracle_f[retrieval=1]", "p+_oracle_pose_true_pose"}
    for r in rank["rows"]:
        assert scorers <= set(r) and 0 <= r["chance"] <= 1
        assert all(0 <= v <= 1 for k, v in r.items() if k.startswith(("table", "p+")))
        stop = {"stop_auc_d_h", "stop_auc_p+_oracle", "stop_auc_p+_oracle_pose", "stop_auc_reach"}
        stop |= {"stop_auc_aligned_reach", "stop_tpr_aligned_d_h", "stop_aligned_share"}
        assert stop <= set(r) and 0 <= r["stop_near_share"] <= 1
        assert all(np.isnan(v) or 0 <= v <= 1 for k, v in r.items() if k.startswith("stop_"))
    assert (seed_dir / "checkpoints" / "dynamics_retrieval-1").is_dir()
    # Algorithm 1's settings on the export, on validation episodes; with the oracle's STOP
    # every episode that reaches the goal succeeds; --pick passes over oracle_stop (it calls
    # no STOP of its own), so the run's settings go to the test episodes: the eval stage's rows;
    # the oracle-STOP setting goes there too, as a bound, and so does the perfect forward model
    # (h of the rendered next views), whose own STOP is not O4A's to pick
    argv = ["--preset", "tiny", "--out", str(out), "--pick", "--nav", "oracle_stop=1"]
    argv += ["rendered=1,oracle_stop=1", "warp=2,oracle_stop=1"]
    assert indoor_nav_sweep.main(argv) == 0
    swept = json.loads((out / "nav_sweep.json").read_text())
    assert swept["picked"] == {"seed_0": ""}
    rows = swept["rows"]
    oracle_stop = [r for r in rows if r["method"] == "o4a[oracle_stop=1]"]
    assert [r["split"] for r in oracle_stop] == ["validation"] * len(after) + ["test"] * len(after)
    assert all(r["sr"] == r["ssr"] for r in oracle_stop)
    test = [r for r in rows if r["split"] == "test"]
    rendered, warp = "o4a[rendered=1,oracle_stop=1]", "o4a[warp=2,oracle_stop=1]"
    assert {r["method"] for r in test} == {"o4a", "o4a[oracle_stop=1]", rendered, warp, "random"}
    assert all(r["sr"] == r["ssr"] for r in test if r["method"] in (rendered, warp))
    own = [r for r in test if r["method"] == "o4a"]
    assert [(r["sr"], r["spl"], r["dtg"]) for r in own] == [
        (r["sr"], r["spl"], r["dtg"]) for r in after
    ]
    # the stop tests replayed on one never-stopping rollout a bin give the sweep's rows: the
    # run's settings, the oracle's STOP and Random on the same validation episodes
    argv = ["--preset", "tiny", "--out", str(out), "--stop", "stop=1e9", "stop=0.5,patience=2"]
    assert indoor_stop_replay.main(argv) == 0
    replayed = json.loads((out / "stop_replay.json").read_text())["rows"]
    keys = ("sr", "ssr", "spl", "soft_spl", "cft", "dtg", "mean_steps", "stop_rate")

    def by_bin(rows, method, split="validation"):
        return {
            (r["scene"], r["difficulty"]): [r[k] for k in keys]
            for r in rows
            if r["method"] == method and r["split"] == split
        }

    for mine, theirs in [("o4a", "o4a"), ("oracle", "o4a[oracle_stop=1]"), ("random", "random")]:
        got, want = by_bin(replayed, mine), by_bin(rows, theirs)
        assert got.keys() == want.keys()
        for b in want:
            np.testing.assert_allclose(got[b], want[b], rtol=1e-6, err_msg=f"{mine} {b}")
    always = [r for r in replayed if r["method"] == "o4a[stop=1e9]"]  # STOP at the first step
    assert always and all(r["mean_steps"] == 1 and r["stop_rate"] == 1 for r in always)
    # the warp agent's trajectories replayed: the oracle's STOP on them is the sweep's warp row
    # (test episodes here, as the sweep's bound rows)
    argv = ["--preset", "tiny", "--out", str(out), "--nav", "warp=2", "--test-episodes"]
    assert indoor_stop_replay.main(argv + ["--stop", "stop=1e9"]) == 0
    replayed = json.loads((out / "stop_replay.json").read_text())["rows"]
    assert {r["split"] for r in replayed} == {"test"}
    got, want = by_bin(replayed, "oracle", "test"), by_bin(rows, warp, "test")
    assert got.keys() == want.keys() and got
    for b in want:
        np.testing.assert_allclose(got[b], want[b], rtol=1e-6, err_msg=f"warp oracle {b}")


def test_probe_metrics_tell_truth_from_noise():
    rng = np.random.default_rng(0)
    x = rng.normal(size=500)
    assert probe.spearman(x, 3 * x + 1) == pytest.approx(1.0)
    assert probe.spearman(x, -np.exp(x)) == pytest.approx(-1.0)
    assert abs(probe.spearman(x, rng.normal(size=500))) < 0.15
    assert probe.spearman([1, 1, 2], [1, 2, 3]) == pytest.approx(
        np.corrcoef([1.5, 1.5, 3], [1, 2, 3])[0, 1]
    )
    # a walk along a line: a predictor that follows it agrees on every move, noise on half
    true = np.abs(np.cumsum(rng.choice([-0.3, 0.3], 400)))
    traj = np.repeat([0, 1], 200)
    share, n = probe.local_sign_agreement(2 * true + 5, true, traj)
    assert share == 1.0 and 0 < n <= 398  # the move between the trajectories is not counted
    share, _ = probe.local_sign_agreement(rng.normal(size=400), true, traj)
    assert 0.35 < share < 0.65
    # codes are the poses: revisits sit at d_h ~0, far below consecutive steps of 1 m
    pose = np.zeros((400, 3))
    pose[:200, 0] = np.arange(200.0)
    pose[200:, 0] = np.arange(200.0) + 0.01  # the second trajectory retraces the first
    codes = pose[:, :2] * 4.0
    rows = probe.probe_codes(codes, pose, traj, rng, pairs=200_000)
    assert rows["dh_consecutive_median"] == pytest.approx(4.0)
    assert rows["revisit_pairs"] > 0 and rows["revisit_ratio"] < 0.1
    assert rows["dh_euclid_spearman"] > 0.99
    with pytest.raises(ValueError, match="values"):
        probe.spearman([1, 2], [1, 2, 3])
    # a predictor that never moves is a coin toss on every move, not a miss
    share, _ = probe.local_sign_agreement(np.zeros(400), true, traj)
    assert share == 0.5


def test_probe_fit_scores_p_plus_against_its_own_targets():
    # one corridor, walked forward: codes name the vertices, d_G is 8 - position
    pose = np.c_[np.arange(9) * 0.25, np.zeros(9), np.zeros(9)]
    g = probe.oracle_graph(pose, np.zeros(9, np.int32))
    g = dataclasses.replace(g, codes=np.arange(9, dtype=np.float32)[:, None])
    table = graph_lib.shortest_paths_to(g, np.arange(9))  # (goal, v): d_G(v -> goal)

    def exact(x, goal):
        return table[int(goal[0]), x[:, 0].astype(int)]

    rng = np.random.default_rng(0)
    row = probe.probe_fit(exact, g, np.zeros(9, np.int32), rng, goals=9)
    assert row["p_plus_graph_spearman"] == pytest.approx(1.0)
    assert row["p_plus_graph_local_sign"] == 1.0
    wrong = probe.probe_fit(lambda x, goal: x[:, 0], g, np.zeros(9, np.int32), rng, goals=9)
    assert wrong["p_plus_graph_local_sign"] == 0.0  # rises where d_G falls


def test_probe_dynamics_tells_a_model_of_the_moves_from_none():
    rng = np.random.default_rng(0)
    step = {1: np.array([1.0, 0.0]), 2: np.array([0.0, 1.0]), 3: np.array([0.0, -1.0])}
    action = rng.choice([1, 2, 3], 200).astype(np.int32)
    codes = np.cumsum([step[int(a)] for a in action], axis=0)
    codes = np.r_[np.zeros((1, 2)), codes[:-1]]  # codes[t + 1] = codes[t] + step[action[t]]
    traj = np.zeros(200, np.int32)
    table = np.stack([np.zeros(2), step[1], step[2], step[3]])

    def exact(x, a):
        return x + table[a]

    right = probe.probe_dynamics(exact, codes, action, traj)
    assert right == {
        "dynamics_residual_ratio": 0.0,
        "dynamics_action_accuracy": 1.0,
        "dynamics_cosine": 1.0,
        "dynamics_length_ratio": 1.0,
    }
    still = probe.probe_dynamics(lambda x, a: x, codes, action, traj)
    assert still["dynamics_residual_ratio"] == 1.0 and still["dynamics_action_accuracy"] == 0.0
    assert still["dynamics_length_ratio"] == 0.0
    # a squared-error fit's shrinkage: half of each step, the right way
    half = probe.probe_dynamics(lambda x, a: x + 0.5 * table[a], codes, action, traj)
    assert half["dynamics_cosine"] == 1.0 and half["dynamics_length_ratio"] == 0.5
    assert half["dynamics_residual_ratio"] == 0.5 and half["dynamics_action_accuracy"] == 1.0


def test_oracle_graph_joins_what_one_action_reaches():
    # two passes along a corridor, the second 0.05 m and 3 degrees off the first
    steps = np.arange(9) * 0.25
    a = np.c_[steps, np.zeros(9), np.zeros(9)]
    b = np.c_[steps, np.full(9, 0.05), np.full(9, np.radians(3.0))]
    pose, traj = np.r_[a, b], np.repeat([0, 1], 9)
    g = probe.oracle_graph(pose, traj)
    edges = set(zip(g.src.tolist(), g.dst.tolist(), strict=True))
    chain = {(i, i + 1) for i in range(8)} | {(9 + i, 10 + i) for i in range(8)}
    across = {(i, 10 + i) for i in range(8)} | {(9 + i, i + 1) for i in range(8)}
    assert edges == chain | across  # FORWARD lands on the other pass's next pose; no rotation
    assert g.is_chain.sum() == len(chain) and (g.weight == 1).all()
    # d_G toward the corridor's end
    d = graph_lib.shortest_paths_to(g, np.array([8]))[0]
    np.testing.assert_array_equal(d[:9], 8 - np.arange(9))
    assert d[9] == 8 and np.isinf(d[17])  # b's last pose leads nowhere


def untrained_model(exp: configs.IndoorNavExperiment) -> pipeline.O4AModel:
    """An untrained O4A of ``exp``'s networks (one p+ for every scene), for tests that need
    its interfaces, not its skill."""
    image = exp.world.image
    obs_shape = (len(exp.world.cameras), image.height, image.width, 3)
    model = pipeline.O4AModel(exp.o4a, len(ACTION_NAMES), obs_shape, *[None] * 3, {}, {}, {}, [])
    backbone, locomotion, dynamics, geodesic = model.networks()
    ks = jax.random.split(jax.random.key(5), 4)
    model.backbone = backbone.init(ks[0])
    model.locomotion = locomotion.init(ks[1])["params"]
    model.dynamics = dynamics.init(ks[2])["params"]
    model.geodesic = dict.fromkeys(exp.scenes, geodesic.init(ks[3])["params"])
    return model


def untrained_export(folder, exp: configs.IndoorNavExperiment) -> None:
    """An untrained O4A's export: the baselines' glue needs its interfaces, not its skill."""
    nav.export_model(untrained_model(exp), folder, nav.scene_inputs(exp.scene))


def test_dtype_probe_counts_the_moves_rounding_changes(tmp_path):
    exp = configs.indoor_tiny()
    untrained_export(tmp_path / "model", exp)
    model = nav.load_model(tmp_path / "model", exp.o4a, list(exp.scenes))
    scene = exp.scenes[0]
    codes = np.random.default_rng(0).normal(size=(64, exp.o4a.backbone.code_dim))
    codes = codes.astype(np.float32)
    row = indoor_dtype.move_agreement(model, scene, codes, 50, np.random.default_rng(1))
    assert row["pairs"] == 50 and 0.0 <= row["move_agreement"] <= 1.0
    assert row["median_abs_change"] > 0  # float32 weights: rounding moves P
    # networks already in bfloat16 (as the paper preset trains them) lose nothing more
    model.dynamics = pipeline.round_to("bfloat16", model.dynamics)
    model.geodesic = {scene: pipeline.round_to("bfloat16", model.geodesic[scene])}
    row = indoor_dtype.move_agreement(model, scene, codes, 50, np.random.default_rng(1))
    assert row["move_agreement"] == 1.0 and row["median_abs_change"] == 0.0


def test_tiny_baselines_end_to_end_tuned_on_validation_episodes(tmp_path):
    # from an export, as on a fresh device: the data are regenerated, the baselines trained
    out, seed_dir = tmp_path / "run", tmp_path / "run" / "seed_0"
    untrained_export(seed_dir / "model", configs.indoor_tiny())
    base = ["indoor-nav", "--preset", "tiny", "--out", str(out), "--seeds", "0", "--no-progress"]
    methods = ("gcbc", "sptm", "ving")
    # --set baselines.*: the preset's baselines with SPTM's memory thinned to every 2nd sample
    stride = ["--set", "baselines.sptm.graph.memory_stride=2"]
    assert cli.main(base + ["--stage", "eval", "--methods", *methods, *stride]) == 0
    assert not (seed_dir / "train_eval.json").exists()  # O4A came from the export
    exp, cfg = configs.indoor_tiny(), configs.indoor_baselines_tiny()
    bins = ("easy", "medium", "hard", "very_hard")
    rows = json.loads((out / "results.json").read_text())["rows"]
    keys = {"method", "scene", "difficulty", "seed", "sr", "ssr", "spl", "cft", "dtg", "episodes"}
    assert all(keys <= set(r) for r in rows)
    per = [r for r in rows if isinstance(r["seed"], int) and r["scene"] != "mean"]
    per = [r for r in per if r["difficulty"] != "mean"]
    assert sorted((r["method"], r["scene"], r["difficulty"]) for r in per) == sorted(
        (m, s, d) for m in methods for s in exp.scenes for d in bins
    )
    assert len({frozenset(r) for r in per}) == 1  # one row layout, O4A's (bin_rows)
    assert all(r["episodes"] == exp.episodes for r in per)
    assert all(0 <= r[k] <= 1 for r in per for k in ("sr", "ssr", "spl", "cft"))
    assert all(r["sr"] <= r["ssr"] + 1e-9 and np.isfinite(r["dtg"]) for r in per)
    swept = {
        "gcbc": ("greedy", cfg.gcbc_greedy),
        "sptm": ("stop_threshold", cfg.sptm_stop_thresholds),
        "ving": ("stop_threshold", cfg.ving_stop_thresholds),
    }
    records = {m: json.loads((seed_dir / f"eval_{m}.json").read_text()) for m in methods}
    for method, (name, values) in swept.items():
        sweep = records[method]["sweep"]
        assert [s[name] for s in sweep] == list(values)
        validation = [r for s in sweep for r in s["validation"]]
        assert validation and all(r["episodes"] == cfg.sweep_episodes for r in validation)
        best = max(sweep, key=lambda s: (s["mean"]["sr"], s["mean"]["spl"]))  # first of ties
        assert records[method]["tuned"] == {name: best[name]}
        assert (seed_dir / "checkpoints" / method).is_dir()
    samples = exp.explore.num_trajectories // 2 * exp.explore.steps  # one scene's own data
    assert {s: g["nodes"] for s, g in records["sptm"]["graphs"].items()} == dict.fromkeys(
        exp.scenes, samples // 2
    )
    assert records["sptm"]["config"]["sptm"]["graph"]["memory_stride"] == 2
    assert set(records["ving"]["graphs"]) == set(exp.scenes)
    assert all(1 <= g["nodes"] <= samples for g in records["ving"]["graphs"].values())
    # the validation episodes are other draws than the test episodes (O4A's)
    scenes, _ = nav.load_scenes(list(exp.scenes), [], exp.map_resolution)
    world, params = make_indoor(scenes, exp.world)
    k_eval = jax.random.split(jax.random.key(0), 3)[2]

    def starts(key, count):
        by_bin = nav.episodes_by_bin(
            world, params, exp, 0, jax.random.fold_in(jax.random.split(key)[0], 0), count
        )
        return {tuple(np.asarray(p).round(4)) for s, _ in by_bin.values() for p in s.pose}

    val = starts(jax.random.fold_in(k_eval, nav.VALIDATION_FOLD), cfg.sweep_episodes)
    assert val and not val & starts(k_eval, exp.episodes)
    log = [json.loads(line) for line in (seed_dir / "baseline_metrics.jsonl").open()]
    # every method trained, and SPTM's and ViNG's shared waypoint policy beside them
    assert {k.split("/")[0] for r in log for k in r if k != "step"} == {*methods, "waypoint_policy"}
    assert set(json.loads((out / "results.json").read_text())["tuned"]) == set(methods)
    assert "Chosen on validation episodes" in (out / "results.md").read_text()
    with pytest.raises(ValueError, match="no indoor baseline preset"):
        nav.run(exp, list(exp.scenes), [], tmp_path / "x", preset="custom", methods=("sptm",))
    # a baselines item that would change nothing, or names no field, is refused by name
    with pytest.raises(ValueError, match="no learned baseline among the methods"):
        nav.baselines_override("tiny", ["baselines.sptm.graph.memory_stride=2"], ("o4a",))
    with pytest.raises(ValueError, match="has no field 'nope'"):
        nav.baselines_override("tiny", ["baselines.nope=1"], ("sptm",))


def test_tune_picks_the_best_validation_sr_then_spl_first_of_ties():
    scores = {0.5: (0.2, 0.1), 0.7: (0.6, 0.2), 0.9: (0.6, 0.3), 0.97: (0.6, 0.3)}
    seen = []

    def validate(values):
        seen.append(values)
        sr, spl = scores[values["stop_threshold"]]
        return [{"sr": sr + d, "spl": spl} for d in (-0.1, 0.1)]  # mean: (sr, spl)

    sweep = [{"stop_threshold": t} for t in scores]
    tuned, records = baseline_methods.tune(sweep, validate, per="validation")
    assert tuned == {"stop_threshold": 0.9} and seen == sweep
    assert [r["mean"]["sr"] for r in records] == pytest.approx([0.2, 0.6, 0.6, 0.6])
    assert all(len(r["validation"]) == 2 for r in records)
    assert baseline_methods.tune([], validate, per="validation") == ({}, [])


def test_pipeline_stops_after_the_requested_stage_and_resumes(tmp_path):
    exp = configs.maze_tiny()
    world, params = maze_env.make_maze(layout.parse(MAZE, name="m"), exp.image_size)
    ds = maze_explore.explore(world, params, jax.random.key(0), exp.explore, name="m")
    key = jax.random.key(1)
    run = functools.partial(pipeline.run, ds, {"m": "train"}, exp.o4a, key, tmp_path, ["m"])
    local = run(until="local")
    assert local.dynamics is None and local.geodesic == {} and local.graphs == {}
    assert (tmp_path / "local").is_dir() and not (tmp_path / "dynamics").exists()
    history = []
    full = run(until="geodesic", progress_fn=lambda step, m: history.append(m))
    assert "local/from_handoff" in history[0]  # h and f-dagger were not trained again
    assert set(full.geodesic) == {"m"} and full.dynamics is not None
    chex.assert_trees_all_equal(full.backbone, local.backbone)
    # on a fresh machine with the hand-off alone (no orbax checkpoints): the same h, not
    # retrained; a longer schedule ignores it
    moved = tmp_path / "moved"
    (moved / "local").mkdir(parents=True)
    for f in (tmp_path / "local").glob(f"{pipeline.HANDOFF}*"):
        shutil.copy(f, moved / "local" / f.name)
    history = []
    carried = pipeline.run(
        ds, {"m": "train"}, exp.o4a, key, moved, ["m"], until="local",
        progress_fn=lambda step, m: history.append(m),
    )  # fmt: skip
    assert "local/from_handoff" in history[0]
    chex.assert_trees_all_equal(carried.backbone, local.backbone)
    chex.assert_trees_all_equal(carried.locomotion, local.locomotion)
    steps = exp.o4a.local_fit.num_steps + 2
    longer = dataclasses.replace(
        exp.o4a, local_fit=dataclasses.replace(exp.o4a.local_fit, num_steps=steps)
    )
    assert pipeline.load_local_handoff(moved / "local", "x", steps - 2) is None  # other inputs
    history = []
    pipeline.run(
        ds, {"m": "train"}, longer, key, moved, ["m"], until="local",
        progress_fn=lambda step, m: history.append((step, m)),
    )  # fmt: skip
    assert any(step == steps and "local/loss" in m for step, m in history)  # trained
    assert not any("local/from_handoff" in m for _, m in history)
    # bfloat16 hand-off: half the bytes, and the run goes on with h rounded to it, and with
    # f and p+ rounded as they are trained; the export then stores every network losslessly
    half = dataclasses.replace(exp.o4a, handoff_dtype="bfloat16")
    rounded = pipeline.run(
        ds, {"m": "train"}, half, key, tmp_path / "bf16", ["m"], until="geodesic"
    )  # fmt: skip
    size = lambda d, p: sum(f.stat().st_size for f in d.glob(f"{p}-*"))  # noqa: E731
    assert size(tmp_path / "bf16" / "local", "handoff") < 0.6 * size(tmp_path / "local", "handoff")
    to_bf16 = lambda v: np.asarray(jnp.asarray(v, jnp.bfloat16), np.float32)  # noqa: E731
    chex.assert_trees_all_equal(rounded.backbone, jax.tree.map(to_bf16, local.backbone))
    for tree in (rounded.dynamics, rounded.geodesic):
        chex.assert_trees_all_equal(tree, jax.tree.map(to_bf16, tree))
    nav.export_model(full, tmp_path / "export32")
    nav.export_model(rounded, tmp_path / "export16")
    assert size(tmp_path / "export16", "o4a") < 0.6 * size(tmp_path / "export32", "o4a")
    loaded = nav.load_model(tmp_path / "export16", half, ["m"])
    for name in ("backbone", "locomotion", "dynamics", "geodesic"):
        chex.assert_trees_all_equal(getattr(loaded, name), getattr(rounded, name))
    with pytest.raises(ValueError, match="handoff_dtype"):
        dataclasses.replace(exp.o4a, handoff_dtype="float16")
    with pytest.raises(ValueError, match="until"):
        run(until="graphs")
    # data made otherwise (the caller's record of it, e.g. the scenes' appearance) is refused;
    # no record is what runs from before it wrote
    with pytest.raises(pipeline.StaleCheckpointError, match="/local: its checkpoints"):
        run(until="local", data_inputs={"wall_decor": 0.5})
    # h and f-dagger under another objective (the forward term adds g to their params) or
    # from another key are refused by name, before a params tree mismatch could say it
    for o4a, k in (
        (
            dataclasses.replace(exp.o4a, local=dataclasses.replace(exp.o4a.local, margin_neg=3.0)),
            key,
        ),
        (
            dataclasses.replace(
                exp.o4a, local=dataclasses.replace(exp.o4a.local, forward_weight=1.0)
            ),
            key,
        ),
        (exp.o4a, jax.random.key(2)),
    ):
        with pytest.raises(pipeline.StaleCheckpointError, match="/local: its checkpoints"):
            pipeline.run(ds, {"m": "train"}, o4a, k, tmp_path, ["m"], until="local")
    # the reach stop test without the reach head is refused before any work; the head trains
    # after p+ and refuses to resume under another objective
    by_reach = dataclasses.replace(exp.o4a.navigation, stop_on="reach")
    with pytest.raises(ValueError, match="reach head"):
        pipeline.run(ds, {"m": "train"}, dataclasses.replace(exp.o4a, navigation=by_reach), key)
    reach = train.ReachConfig(num_steps=2, batch_size=4, chunk_size=2)
    with_r = pipeline.run(
        ds, {"m": "train"}, dataclasses.replace(exp.o4a, reach=reach), key, tmp_path, ["m"]
    )
    assert with_r.reach is not None and full.reach is None
    other = dataclasses.replace(reach, window=1)
    with pytest.raises(pipeline.StaleCheckpointError, match="reach"):
        pipeline.run(ds, {"m": "train"}, dataclasses.replace(exp.o4a, reach=other), key, tmp_path)
    assert len(list((tmp_path / "geodesic").glob("*"))) > 1  # checkpoints + inputs.json
    # p+ with another objective is refused too; a longer p+ schedule resumes
    edge = dataclasses.replace(
        exp.o4a, geodesic=dataclasses.replace(exp.o4a.geodesic, edge_weight=1.0)
    )
    with pytest.raises(pipeline.StaleCheckpointError, match="geodesic"):
        pipeline.run(ds, {"m": "train"}, edge, key, tmp_path, ["m"])
    longer = dataclasses.replace(exp.o4a.geodesic_fit, num_steps=exp.o4a.geodesic_fit.num_steps + 2)
    history = []
    pipeline.run(
        ds,
        {"m": "train"},
        dataclasses.replace(exp.o4a, geodesic_fit=longer),
        key,
        tmp_path,
        ["m"],
        progress_fn=lambda step, m: history.append(m),
    )
    assert any("geodesic/resumed_from" in m for m in history)
    # other graph settings, then h trained further: f and p+ fitted to the old graphs or codes
    # are refused by name, not resumed beside the new ones
    for o4a in (
        dataclasses.replace(exp.o4a, closures_per_action=1),
        dataclasses.replace(exp.o4a, local_fit=dataclasses.replace(exp.o4a.local_fit, num_steps=6)),
    ):
        with pytest.raises(pipeline.StaleCheckpointError, match="dynamics"):
            pipeline.run(ds, {"m": "train"}, o4a, key, tmp_path, ["m"])
    assert pipeline.inputs_fingerprint({"a": np.ones(2)}, k=1) != pipeline.inputs_fingerprint(
        {"a": np.ones(2)}, k=2
    )


def test_local_slices_train_one_slice_a_call_and_match_one_process(tmp_path):
    exp = configs.maze_tiny()
    world, params = maze_env.make_maze(layout.parse(MAZE, name="m"), exp.image_size)
    ds = maze_explore.explore(world, params, jax.random.key(0), exp.explore, name="m")
    key = jax.random.key(1)
    total = exp.o4a.local_fit.num_steps
    sliced = dataclasses.replace(exp.o4a, local_slices=2, handoff_dtype="bfloat16")

    def run(o4a, workdir, until):
        history = []
        model = pipeline.run(
            ds, {"m": "train"}, o4a, key, workdir, ["m"], until=until,
            progress_fn=lambda step, m: history.append((step, m)),
        )  # fmt: skip
        return model, history

    def handoff_steps(workdir):
        return json.loads((workdir / "local" / f"{pipeline.HANDOFF}.json").read_text())["num_steps"]

    # --stage local: one slice a call; the next call, on a fresh machine with the hand-off
    # alone, trains the second slice from it
    first, history = run(sliced, tmp_path / "a", "local")
    assert handoff_steps(tmp_path / "a") == total // 2
    assert max(step for step, m in history if "local/loss" in m) == total // 2
    moved = tmp_path / "moved" / "local"
    moved.mkdir(parents=True)
    for f in (tmp_path / "a" / "local").glob(f"{pipeline.HANDOFF}*"):
        shutil.copy(f, moved / f.name)
    second, history = run(sliced, moved.parent, "local")
    trained = [step for step, m in history if "local/loss" in m]
    assert min(trained) > total // 2 and max(trained) == total  # the second slice only
    assert handoff_steps(moved.parent) == total
    _, history = run(sliced, moved.parent, "local")  # finished: read, not trained
    assert "local/from_handoff" in history[0][1]
    assert not any("local/loss" in m for _, m in history)
    # one process trains both slices before the graphs: the same h and f-dagger
    whole, _ = run(sliced, tmp_path / "b", "dynamics")
    chex.assert_trees_all_equal(whole.backbone, second.backbone)
    chex.assert_trees_all_equal(whole.locomotion, second.locomotion)
    assert handoff_steps(tmp_path / "b") == total
    # the slices are not one run: the second starts from the first's hand-off with a fresh
    # Adam that warms up, so both the split and the warmup change h
    once, _ = run(dataclasses.replace(exp.o4a, handoff_dtype="bfloat16"), None, "local")
    cold, _ = run(dataclasses.replace(sliced, local_slice_warmup=0), None, "local")
    assert not np.array_equal(*(jax.tree.leaves(m.backbone)[0] for m in (once, whole)))
    assert not np.array_equal(*(jax.tree.leaves(m.backbone)[0] for m in (cold, first)))
    # another slicing of a sliced stage is refused by name; so are settings a slice cannot carry
    with pytest.raises(pipeline.StaleCheckpointError, match="/local: its hand-off"):
        run(dataclasses.replace(sliced, local_slices=4), moved.parent, "local")
    with pytest.raises(ValueError, match="multiple of local_slices"):
        run(dataclasses.replace(sliced, local_slices=3), None, "local")
    with pytest.raises(ValueError, match="local_restarts 1"):
        run(dataclasses.replace(sliced, local_restarts=2), None, "local")
    with pytest.raises(ValueError, match="local_slices must be >= 1"):
        dataclasses.replace(sliced, local_slices=0)


def test_local_slices_carry_the_forward_model_in_the_handoff(tmp_path):
    # with the forward term (LocalConfig.forward_weight) its model g trains with h: a later
    # slice goes on training the g of the hand-off, so two calls equal one process
    exp = configs.maze_tiny()
    world, params = maze_env.make_maze(layout.parse(MAZE, name="m"), exp.image_size)
    ds = maze_explore.explore(world, params, jax.random.key(0), exp.explore, name="m")
    key = jax.random.key(1)
    local = dataclasses.replace(exp.o4a.local, forward_weight=1.0)
    sliced = dataclasses.replace(exp.o4a, local=local, local_slices=2, handoff_dtype="bfloat16")

    def run(workdir, until="local", o4a=sliced):
        return pipeline.run(ds, {"m": "train"}, o4a, key, workdir, ["m"], until=until)

    run(tmp_path / "a")  # the first slice
    first = ckpt_lib.load_params(tmp_path / "a" / "local" / pipeline.HANDOFF)
    assert set(first) == {"backbone", "head", "forward"}
    moved = tmp_path / "moved" / "local"
    moved.mkdir(parents=True)
    for f in (tmp_path / "a" / "local").glob(f"{pipeline.HANDOFF}*"):
        shutil.copy(f, moved / f.name)
    second = run(moved.parent)  # a fresh machine, the hand-off alone
    whole = run(tmp_path / "b", "dynamics")  # both slices in one process, before the graphs
    assert (
        json.loads((tmp_path / "b" / "local" / f"{pipeline.HANDOFF}.json").read_text())["num_steps"]
        == exp.o4a.local_fit.num_steps
    )
    chex.assert_trees_all_equal(whole.backbone, second.backbone)
    chex.assert_trees_all_equal(whole.locomotion, second.locomotion)
    last = [
        ckpt_lib.load_params(d / "local" / pipeline.HANDOFF) for d in (moved.parent, tmp_path / "b")
    ]
    chex.assert_trees_all_equal(last[0]["forward"], last[1]["forward"])
    # the second slice trained g on: it is no longer the first slice's
    assert not np.array_equal(
        jax.tree.leaves(first["forward"])[0], jax.tree.leaves(last[0]["forward"])[0]
    )
    # a hand-off without g (written by a stage without the term) is refused by name: here
    # the first slice's files with g taken out, under the same record
    bare = tmp_path / "bare" / "local"
    bare.mkdir(parents=True)
    shutil.copy(tmp_path / "a" / "local" / f"{pipeline.HANDOFF}.json", bare)
    ckpt_lib.save_params(
        bare / pipeline.HANDOFF, {k: first[k] for k in ("backbone", "head")}, "bfloat16"
    )
    with pytest.raises(pipeline.StaleCheckpointError, match="no forward model g"):
        run(bare.parent)


def test_bad_maps_give_clear_errors(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: missing.pgm\nresolution: 0.05\norigin: [0, 0]\n")
    argv = ["indoor-nav", "--preset", "tiny", "--out", str(tmp_path / "o"), "--seeds", "0"]
    assert cli.main(argv + ["--scenes", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "origin" in err
    assert cli.main(argv + ["--test-scenes", str(tmp_path / "none.yaml")]) == 2
    assert "no such map file" in capsys.readouterr().err
    with pytest.raises(ValueError, match="crop"):
        nav.parse_scene_spec("map.yaml@1,2,3")
    assert nav.parse_scene_spec("map.yaml@0,0,8.5,9") == ("map.yaml", (0.0, 0.0, 8.5, 9.0))
    with pytest.raises(ValueError, match="twice"):
        nav.load_scenes(["office_3"], ["office_3"], 0.1)


def test_real_floor_plan_crop_is_a_scene(shared_data):
    path = shared_data / "floorplans" / "brsu_c069" / "map.yaml"
    scenes, roles = nav.load_scenes(["office_3"], [f"{path}@0,0,8,8"], 0.1)
    assert roles == {"office_3": "train", "brsu_c069@0.0,0.0,8.0,8.0": "test"}
    assert scenes[1].plan.name == "brsu_c069@0.0,0.0,8.0,8.0" and scenes[1].plan.free.any()


def test_goal_reversed_needs_cameras_facing_opposite_ways_in_pairs():
    exp = configs.indoor_tiny()
    nav_cfg = dataclasses.replace(exp.o4a.navigation, goal_reversed=True)
    o4a = dataclasses.replace(exp.o4a, navigation=nav_cfg)
    dataclasses.replace(exp, o4a=o4a)  # front and back: fine
    world = dataclasses.replace(exp.world, cameras=("front", "left", "right", "back"))
    dataclasses.replace(exp, o4a=o4a, world=world)
    for cams in [("front",), ("front", "left")]:
        with pytest.raises(ValueError, match="goal_reversed"):
            dataclasses.replace(exp, o4a=o4a, world=dataclasses.replace(exp.world, cameras=cams))


def test_config_scenes_span_the_thesis_areas():
    exp = configs.indoor_paper()
    assert exp.scenes == configs.INDOOR_SCENES + configs.INDOOR_REAL_SCENES
    assert len(set(configs.INDOOR_SCENES)) == 8 and len(set(exp.scenes)) == 10
    assert exp.explore.num_trajectories == 60 * len(exp.scenes)  # 30,000 observations a scene
    areas = [load_scene(s).plan.free_area() for s in exp.scenes]
    assert all(67 <= a <= 121 for a in areas) and max(areas) - min(areas) > 40
    nav_cfg = exp.o4a.navigation  # Table 4.2
    assert (nav_cfg.buffer_size, nav_cfg.repulsor_radius, nav_cfg.stop_threshold) == (500, 2.5, 3.5)
    assert (exp.o4a.local.margin_pos, exp.o4a.local.margin_neg) == (1.0, 10.0)
    with pytest.raises(ValueError, match="methods"):
        dataclasses.replace(exp, methods=("bogus",))


def test_aggregate_against_numpy():
    rng = np.random.default_rng(0)
    rows = []
    for seed in (0, 1, 2):
        for method in ("o4a", "random"):
            for scene in ("a", "b"):
                for diff in ("easy", "hard"):
                    vals = rng.uniform(size=4)
                    rows.append(
                        {
                            "method": method,
                            "scene": scene,
                            "difficulty": diff,
                            "seed": seed,
                            "sr": vals[0],
                            "ssr": vals[1],
                            "spl": vals[2],
                            "cft": vals[3],
                            "episodes": 5,
                        }  # fmt: skip
                    )
    out = nav.aggregate(rows)
    get = {(r["method"], r["scene"], r["difficulty"], r["seed"]): r for r in out}

    def sr(method, scene, diff, seed):
        return get[(method, scene, diff, seed)]["sr"]

    for seed in (0, 1, 2):
        # scene "mean" averages scenes; difficulty "mean" averages bins
        assert np.isclose(
            sr("o4a", "mean", "easy", seed), np.mean([sr("o4a", s, "easy", seed) for s in "ab"])
        )
        assert np.isclose(
            sr("o4a", "a", "mean", seed),
            np.mean([sr("o4a", "a", d, seed) for d in ("easy", "hard")]),
        )
        grand = np.mean([sr("o4a", s, d, seed) for s in "ab" for d in ("easy", "hard")])
        assert np.isclose(sr("o4a", "mean", "mean", seed), grand)
    seeds = [sr("random", "b", "hard", s) for s in (0, 1, 2)]
    assert np.isclose(sr("random", "b", "hard", "mean"), np.mean(seeds))
    assert np.isclose(sr("random", "b", "hard", "std"), np.std(seeds))
    assert get[("o4a", "mean", "mean", "mean")]["seeds"] == 3
    assert get[("o4a", "a", "easy", 0)]["episodes"] == 5
    assert get[("o4a", "mean", "easy", 0)]["episodes"] == 10
    table = nav.results_table(out, ["easy", "hard"], "t")
    assert "| o4a | " in table and "Scene a:" in table and "±" in table


def test_augmentations_act_in_the_local_step_only_when_asked():
    obs = jax.random.randint(jax.random.key(0), (3, 2, 12, 12, 3), 0, 256).astype(jnp.uint8)
    with pytest.raises(ValueError, match="flip"):
        train.LocalConfig(augment=AugmentConfig())  # mirrors swap the rotations
    backbone = make_backbone(ResNetConfig((4,), (1,), 4, (4,), 4), (2, 12, 12, 3))
    head = make_locomotion_head(HeadsConfig((8,), (8,), (8,)), 4, 5)
    data = train.make_local_data(
        np.asarray(jnp.tile(obs, (4, 1, 1, 1, 1))),
        np.zeros(12),
        np.zeros(12),
        np.arange(12) % 6 < 5,
    )
    state = train.init_local_state(backbone, head, optax.adam(1e-3), jax.random.key(2))

    def loss(config, training):
        fn = jax.jit(
            lambda p, s, d, k: train.local_loss(backbone, head, config, 4, p, s, d, k, training)[0]
        )
        return float(fn(state.params, state.batch_stats, data, jax.random.key(3)))

    plain = train.LocalConfig(batch_size=4)
    augmented = dataclasses.replace(plain, augment=configs.INDOOR_AUGMENT)
    assert loss(augmented, False) == loss(plain, False)  # evaluation never augments
    assert loss(augmented, True) != loss(plain, True)


def test_set_overrides_preset_fields_and_names_bad_ones(tmp_path, capsys):
    exp = configs.override(configs.indoor_tiny(), "o4a.local.margin_neg=2.5")
    exp = configs.override(exp, "o4a.closure_max_distance=margin")
    exp = configs.override(exp, "o4a.local.temporal_offsets=[3, 4]")
    assert exp.o4a.local.margin_neg == 2.5 and exp.o4a.closure_max_distance == "margin"
    assert exp.o4a.local.temporal_offsets == (3, 4)
    assert configs.override(exp, "o4a.local.augment=null").o4a.local.augment is None
    with pytest.raises(ValueError, match="no field 'margin_nag'.*margin_neg"):
        configs.override(exp, "o4a.local.margin_nag=2")
    with pytest.raises(ValueError, match="margin_pos < margin_neg"):  # the config's own check
        configs.override(exp, "o4a.local.margin_neg=0.5")
    with pytest.raises(ValueError, match="FIELD.PATH=VALUE"):
        configs.override(exp, "o4a.local.margin_neg")
    # one assignment at a time, in either order: the stop test before the head it needs
    reach = configs.override(exp, "o4a.reach.num_steps=0")  # no head, as in the other presets
    reach = configs.override(reach, "o4a.navigation.stop_on=reach")
    reach = configs.override(reach, "o4a.reach.num_steps=5")
    assert (reach.o4a.navigation.stop_on, reach.o4a.reach.num_steps) == ("reach", 5)
    # on the command line: the local stage runs the overridden step count
    out = tmp_path / "run"
    base = ["indoor-nav", "--preset", "tiny", "--out", str(out), "--seeds", "0", "--no-progress"]
    assert cli.main(base + ["--stage", "local", "--set", "o4a.local_fit.num_steps=4"]) == 0
    log = [json.loads(line) for line in open(out / "seed_0" / "metrics.jsonl")]
    assert max(r["step"] for r in log) == 4  # the preset's own is 2
    times = [r["time_s"] for r in log]  # wall seconds since the run began: its step rate
    assert times == sorted(times) and times[0] >= 0
    assert cli.main(base + ["--stage", "local", "--set", "o4a.nope=1"]) == 2
    assert "has no field 'nope'" in capsys.readouterr().err


def test_oracle_density_rows_on_the_tiny_preset(tmp_path):
    from experiments import indoor_density

    out = tmp_path / "density"
    argv = ["--preset", "tiny", "--trajectories", "2", "4", "--out", str(out)]
    assert indoor_density.main(argv) == 0
    rows = json.loads(out.with_suffix(".json").read_text())["rows"]
    assert [(r["trajectories"], r["scene"]) for r in rows] == [
        (n, s) for n in (2, 4) for s in configs.indoor_tiny().scenes
    ]
    # twice the trajectories, twice the samples of each scene (12 steps each)
    assert [r["samples"] for r in rows] == [12, 12, 24, 24]
    assert "| 4 | apartment_3 | 24 |" in out.with_suffix(".md").read_text()
    assert json.loads(out.with_suffix(".json").read_text())["descent_rows"] == []
    # --descent: pose_graph_descent on each count's oracle table, every scene and bin
    assert (
        indoor_density.main(
            ["--preset", "tiny", "--trajectories", "4", "--descent", "--out", str(out)]
        )
        == 0
    )
    exp = configs.indoor_tiny()
    bins = [b for b, _, _ in exp.bins]
    descent = json.loads(out.with_suffix(".json").read_text())["descent_rows"]
    assert sorted((r["trajectories"], r["scene"], r["difficulty"]) for r in descent) == sorted(
        (4, s, b) for s in exp.scenes for b in bins
    )
    assert all(r["method"] == "pose_graph_descent" for r in descent)
    assert all(r["episodes"] == exp.episodes and 0 <= r["sr"] <= r["ssr"] <= 1 for r in descent)
    assert "| 4 | " in out.with_suffix(".md").read_text().split("oracle STOP")[-1]
    # --pixels: the raw images' localisation per scene, and descent localised by them, here on
    # scenes with wall features (any preset field through --set)
    argv = ["--preset", "tiny", "--trajectories", "4", "--descent", "--pixels", "--out"]
    decor = tmp_path / "decor0.5"
    assert indoor_density.main(argv + [str(decor), "--set", "scene.wall_decor=0.5"]) == 0
    record = json.loads((tmp_path / "decor0.5.json").read_text())  # the dotted name is kept
    assert record["set"] == ["scene.wall_decor=0.5"]
    keys = ("localisation_right", "localisation_fine", "localisation_over_2m")
    assert all(0 <= r[f"pixels_{k}"] <= 1 for r in record["rows"] for k in keys)
    methods = sorted({r["method"] for r in record["descent_rows"]})
    assert methods == ["pixel_graph_descent", "pose_graph_descent"]
    assert "the raw images |" in (tmp_path / "decor0.5.md").read_text()
    with pytest.raises(ValueError, match="empty"):
        indoor_density.main(["--preset", "tiny", "--trajectories", "1", "--out", str(out)])


def test_radius_sweep_drops_the_wormholes_a_tighter_radius_excludes():
    scene = load_scene("office_3")
    # two passes along the longest free row of the scene, the second 0.05 m off the first
    rows = (~scene.occupied).sum(1)
    r = int(np.argmax(rows))
    cols = np.flatnonzero(~scene.occupied[r])
    plan = scene.plan
    xs = plan.origin[0] + (cols[: len(cols) // 3 * 3 : 3] + 0.5) * plan.resolution  # 0.3 m apart
    y = plan.origin[1] + (r + 0.5) * plan.resolution
    a = np.c_[xs, np.full(len(xs), y), np.zeros(len(xs))]
    b = a + [0.0, 0.01, 0.0]
    pose, traj = np.r_[a, b], np.repeat([0, 1], len(xs))
    n = len(xs)
    g = probe.oracle_graph(pose, traj, forward_m=0.3)
    assert (~g.is_chain).any()
    g = dataclasses.replace(g, weight=np.where(g.is_chain, 1.0, 0.3).astype(np.float32))
    # wormholes from the first pass's start to the second pass's far end, at d_h 0.9
    worm_src, worm_dst = np.arange(3), 2 * n - 1 - np.arange(3)
    g = dataclasses.replace(
        g,
        src=np.r_[g.src, worm_src].astype(np.int32),
        dst=np.r_[g.dst, worm_dst].astype(np.int32),
        weight=np.r_[g.weight, np.full(3, 0.9)].astype(np.float32),
        action=np.r_[g.action, np.zeros(3)].astype(np.int32),
        is_chain=np.r_[g.is_chain, np.zeros(3, bool)],
        observed_action=np.r_[g.observed_action, np.zeros(3)].astype(np.int32),
    )
    tight, loose = probe.radius_sweep(g, pose, traj, scene, seed=0, radii=(0.5, 1.0))
    assert tight["closures_over_2m"] == 0 and tight["closure_precision"] == 1.0
    assert loose["closures"] == tight["closures"] + 3 and loose["closures_over_2m"] > 0
    table = probe.radius_table([{"seed": 0, "scene": "office_3", "radius_sweep": [tight, loose]}])
    assert table.count("| 0 | office_3 |") == 2 and probe.radius_table([{"seed": 0}]) == ""


def test_lookup_geodesic_reads_the_table_at_the_nearest_vertices():
    # corridor 0 -> 1 -> ... -> 8, codes on a line: the table is d_G(u -> v) = v - u (v >= u)
    pose = np.c_[np.arange(9) * 0.25, np.zeros(9), np.zeros(9)]
    g = probe.oracle_graph(pose, np.zeros(9, np.int32))
    g = dataclasses.replace(g, codes=np.arange(9, dtype=np.float32)[:, None])
    params = indoor_oracle.lookup_params(g, np.random.default_rng(0))
    lookup = indoor_oracle.LookupGeodesic()

    def p_plus(x_s, x_t):
        return float(lookup.apply({"params": params}, jnp.array([x_s]), jnp.array([x_t])))

    assert p_plus(2.2, 6.9) == 5.0  # nearest vertices 2 and 7
    assert p_plus(0.0, 8.0) == 8.0
    assert p_plus(5.0, 1.0) == 17.0  # no way back: twice the longest path, plus one
    few = indoor_oracle.lookup_params(g, np.random.default_rng(0), max_vertices=4)
    assert few["codes"].shape == (4, 1) and few["table"].shape == (4, 4)


def test_pixel_features_and_the_matmul_lookup_read_the_same_vertices():
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (5, 2, 3, 4, 3), dtype=np.uint8)  # (N, K, H, W, 3)
    x = indoor_oracle.PixelFeatures().apply(None, jnp.asarray(images))
    assert x.shape == (5, 2 * 3 * 4 * 3) and x.dtype == jnp.float32
    np.testing.assert_allclose(x[1], images[1].reshape(-1) / 255.0, rtol=1e-6)
    codes = jnp.asarray(rng.normal(size=(40, 72)), jnp.float32)
    params = {"params": {"codes": codes, "table": jnp.arange(1600.0).reshape(40, 40)}}
    queries = codes[rng.integers(0, 40, 30)] + 0.05 * jnp.asarray(rng.normal(size=(30, 72)))
    plain, matmul = indoor_oracle.LookupGeodesic(), indoor_oracle.LookupGeodesic(by_matmul=True)
    for lookup in (plain, matmul):
        got = jax.vmap(lookup.apply, in_axes=(None, 0, 0))(params, queries, queries[::-1])
        near = np.argmin(((np.asarray(codes)[None] - np.asarray(queries)[:, None]) ** 2).sum(-1), 1)
        np.testing.assert_array_equal(got, 40.0 * near + near[::-1])


def test_probe_localisation_tells_a_metric_code_from_noise():
    rng = np.random.default_rng(0)
    pose = np.c_[rng.uniform(0, 10, (600, 2)), rng.uniform(-np.pi, np.pi, 600)]
    traj = np.repeat(np.arange(6), 100)
    exact = np.c_[pose[:, :2], 0.1 * np.cos(pose[:, 2]), 0.1 * np.sin(pose[:, 2])]
    right = probe.probe_localisation(exact, pose, traj, np.random.default_rng(1), queries=200)
    noise = probe.probe_localisation(
        rng.normal(size=(600, 4)), pose, traj, np.random.default_rng(1), queries=200
    )
    assert right["localisation_error_median"] < 0.5 < noise["localisation_error_median"]
    assert right["localisation_over_2m"] == 0.0 < noise["localisation_over_2m"]
    assert right["localisation_right"] > noise["localisation_right"]
    # the fine test (0.2 m, 10 degrees) tells a code of position and heading from one of
    # position alone: C sits between A and B, nearest both in position, 22-25 degrees off
    a = np.c_[rng.uniform(0, 10, (200, 2)), rng.uniform(-np.pi, np.pi, 200)]
    pose = np.r_[a, a + [0.05, 0, np.radians(3)], a + [0.025, 0, np.radians(25)]]
    traj = np.repeat(np.arange(3), 200)
    both = np.c_[pose[:, :2], np.cos(pose[:, 2]), np.sin(pose[:, 2])]
    fine = {
        name: probe.probe_localisation(c, pose, traj, np.random.default_rng(2), queries=300)
        for name, c in (("both", both), ("position", pose[:, :2]))
    }
    assert min(f["localisation_right"] for f in fine.values()) > 0.95
    assert fine["position"]["localisation_fine"] < 0.05 < 0.6 < fine["both"]["localisation_fine"]
    # features of any shape (images: (N, K, H, W, 3)) are flattened, here in float32
    shaped = probe.probe_localisation(
        both.reshape(600, 2, 2), pose, traj, np.random.default_rng(2), 300, dtype=np.float32
    )
    assert shaped == fine["both"]


def test_geodesic_descent_reaches_the_goals_of_a_tiny_scene():
    # no network: greedy descent of the true geodesic with the robot's actions and A_free
    exp = dataclasses.replace(configs.indoor_tiny(), episodes=4, max_steps=60)
    exp = dataclasses.replace(exp, bins=exp.bins[:1])  # easy: 1.5-3 m
    scenes, _ = nav.load_scenes(list(exp.scenes)[:1], [], exp.map_resolution)
    world, params = make_indoor(scenes, exp.world)
    names = [s.name for s in scenes]
    rows = indoor_oracle.descent_rows(world, params, names, exp, jax.random.key(0))
    assert {r["difficulty"] for r in rows} == {"easy"}
    assert all(r["method"] == "geodesic_descent" and r["sr"] >= 0.75 for r in rows)


def test_pose_graph_descent_localises_by_the_poses_after_each_action():
    exp = configs.indoor_tiny()
    scenes, _ = nav.load_scenes(list(exp.scenes)[:1], [], exp.map_resolution)
    world, params = make_indoor(scenes, exp.world)
    look = indoor_oracle.PoseLookahead(world)
    start, _ = world.sample_episodes(jax.random.key(0), 1, params, scenes=[0])
    start = jax.tree.map(lambda v: v[0], start)

    @jax.jit
    def seen_and_stepped(start):
        state = look.reset_to(start, params)
        stepped = jax.vmap(lambda a: world.step(None, state.env, a, params).data.qpos[:3])
        actions = jnp.arange(len(ACTION_NAMES))
        return (
            look.observe(state, params),
            stepped(actions),
            look.goal_observation(start.goal, params),
        )

    seen, stepped, goal = seen_and_stepped(start)  # (A, 3): the pose after each action
    np.testing.assert_allclose(seen, stepped, atol=1e-5)
    np.testing.assert_allclose(seen[STOP], start.pose, atol=1e-5)  # STOP stays
    np.testing.assert_allclose(goal, world.goal_pose(start.goal, params), atol=1e-6)
    # the features make the oracle graph's tolerances (0.2 m, 10 degrees) equally far
    feats = indoor_oracle.PoseFeatures()
    x = feats.apply(None, jnp.array([[1.0, 2.0, 0.3], [1.2, 2.0, 0.3]]))
    turned = feats.apply(None, jnp.array([1.0, 2.0, 0.3 + np.radians(10.0)]))
    np.testing.assert_allclose(x[0, :2], [1.0, 2.0])
    np.testing.assert_allclose(
        jnp.linalg.norm(turned - x[0]), jnp.linalg.norm(x[1] - x[0]), rtol=2e-3
    )
    # the agent never stops by itself, whatever the run's threshold: the oracle STOPs
    loose = dataclasses.replace(exp.o4a.navigation, stop_threshold=100.0)
    agent = indoor_oracle.pose_graph_agent(
        dataclasses.replace(exp, o4a=dataclasses.replace(exp.o4a, navigation=loose)), world
    )
    poses = jnp.array([[1.0, 2.0, 0.3], [1.3, 2.0, 0.3], [1.0, 2.3, 0.3], [1.0, 2.0, 0.6]])
    table = {"codes": feats.apply(None, poses), "table": jnp.arange(16.0).reshape(4, 4)}
    params = nav_lib.O4AParams(backbone={}, dynamics={}, geodesic=table)
    state = agent.init(params, poses[0], None)  # the goal is where the robot stands
    action, _ = agent.act(params, state, poses, jnp.ones(4, bool))  # poses after each action
    assert int(action) != STOP  # at the goal pose itself


def test_successor_views_are_the_views_after_each_action():
    exp = configs.indoor_tiny()
    scenes, _ = nav.load_scenes(list(exp.scenes)[:1], [], exp.map_resolution)
    world, params = make_indoor(scenes, exp.world)
    start, _ = world.sample_episodes(jax.random.key(0), 3, params, scenes=[0])
    views = indoor_oracle.successor_views(world, params, np.asarray(start.pose), 0, batch=2)

    @jax.jit
    def after(start, a):  # the evaluator's way: reset, step, observe
        state = world.reset_to(start, params)
        return world.observe(world.step(None, state, a, params), params)

    actions = jnp.arange(len(ACTION_NAMES))
    seen = jax.vmap(lambda s: jax.vmap(lambda a: after(s, a))(actions))(start)
    assert views.shape == seen.shape and views.shape[:2] == (3, len(ACTION_NAMES))
    np.testing.assert_array_equal(views, np.asarray(seen))
    look = indoor_oracle.RenderedLookahead(world)  # what RenderedO4A compares
    rendered = jax.jit(jax.vmap(lambda s: look.observe(look.reset_to(s, params), params)))(start)
    np.testing.assert_array_equal(np.asarray(rendered), views)


def test_rendered_agent_is_algorithm_1_on_h_of_the_views_after_each_action():
    exp = configs.indoor_tiny()
    model = untrained_model(exp)
    patient = dataclasses.replace(
        exp.o4a.navigation, stop_threshold=1e9, stop_patience=2
    )  # always near: STOP on the second step
    agent = model.agent(navigation=patient, stop_action=STOP)
    params = model.agent_params(exp.scenes[0])
    rng = np.random.default_rng(0)
    views = rng.integers(0, 256, (len(ACTION_NAMES), *model.obs_shape), dtype=np.uint8)
    free = jnp.array([True, False, True, True])
    state = agent.init(params, views[STOP], None)
    # O4A's step is act_on with f's guesses; the rendered agent's, with h of the views
    x = agent.encode(params, views[STOP])
    a_f, s_f = agent.act(params, state, views[STOP], free)
    b_f, t_f = agent.act_on(params, state, x, agent.next_codes(params, x), free)
    assert int(a_f) == int(b_f) and int(s_f.near_count) == int(t_f.near_count) == 1
    rendered = indoor_oracle.RenderedO4A(agent)
    a_r, s_r = rendered.act(params, state, views, free)
    codes = agent.backbone.apply(params.backbone, views)
    p = agent.potentials(params, agent.visit(state, codes[STOP]), codes)
    assert int(a_r) == int(agent.best_move(p, free)) != STOP  # patience: not yet
    np.testing.assert_allclose(s_r.buffer.codes[0], codes[STOP], rtol=1e-5, atol=1e-6)
    a_r, _ = rendered.act(params, s_r, views, free)
    assert int(a_r) == STOP  # the second near step: the stop test's patience holds


def test_warp_agent_is_algorithm_1_on_h_of_the_warped_views():
    exp = configs.indoor_tiny()
    scenes, _ = nav.load_scenes(list(exp.scenes)[:1], [], exp.map_resolution)
    world, world_params = make_indoor(scenes, exp.world)
    warp = nav.warp_config(world, world_params, depth=2.0)
    turn = float(world_params.robot.turn_rad)
    assert warp.motions[STOP] == (0.0, 0.0) and warp.motions[FORWARD] == (0.25, 0.0)
    assert warp.motions[ROTATE_LEFT] == (0.0, turn) == (0.0, -warp.motions[ROTATE_RIGHT][1])
    assert warp.camera_yaws == (0.0, math.pi) and warp.hfov_deg == exp.world.image.hfov_deg
    model = untrained_model(exp)
    agent = model.agent(navigation=exp.o4a.navigation, stop_action=STOP)
    params = model.agent_params(exp.scenes[0])
    obs = np.random.default_rng(0).integers(0, 256, model.obs_shape, dtype=np.uint8)
    free = jnp.array([True, True, False, True])
    state = agent.init(params, obs, None)
    a_w, s_w = view_warp.WarpAgent(agent, warp).act(params, state, obs, free)
    views = view_warp.next_views(jnp.asarray(obs), warp).at[STOP].set(obs)
    codes = agent.backbone.apply(params.backbone, views)
    a, s = agent.act_on(params, state, codes[STOP], codes, free)
    assert int(a_w) == int(a)
    np.testing.assert_allclose(s_w.buffer.codes[0], s.buffer.codes[0], rtol=1e-5, atol=1e-6)


def test_o4a_warp_rows_are_the_warp_agent_at_the_experiments_depth():
    exp = dataclasses.replace(configs.indoor_tiny(), warp_depth=3.0, methods=("o4a", "o4a_warp"))
    default = {f.name: f.default for f in dataclasses.fields(configs.IndoorNavExperiment)}
    assert default["methods"] == configs.TABLE_4_3_METHODS  # the thesis's rows, not o4a_warp
    assert configs.INDOOR_METHODS[: len(default["methods"])] == default["methods"]  # keys kept
    with pytest.raises(ValueError, match="warp_depth"):
        dataclasses.replace(exp, warp_depth=0.0)
    names = list(exp.scenes)[:1]
    scenes, _ = nav.load_scenes(names, [], exp.map_resolution)
    world, params = make_indoor(scenes, exp.world)
    model = untrained_model(exp)
    with pytest.raises(ValueError, match="warp config"):
        nav.agent_for("o4a_warp", model)
    warp = nav.warp_config(world, params, exp.warp_depth)
    agent, oracle_stop = nav.agent_for("o4a_warp", model, warp)
    assert isinstance(agent, view_warp.WarpAgent) and agent.warp.depth == 3.0 and not oracle_stop
    assert agent.agent.config == model.config.navigation  # O4A's own settings, its own STOP
    # the eval's rows are the warp agent's at exp.warp_depth on the same episodes and keys
    key = jax.random.key(3)
    rows = nav.evaluate_method("o4a_warp", model, world, params, names, exp, key)
    evaluate = nav_lib.make_evaluate(world, agent, exp.max_steps)
    want = nav.bin_rows("o4a_warp", evaluate, model.agent_params, world, params, names, exp, key)
    keys = ("sr", "spl", "dtg", "mean_steps", "stop_rate", "cft")
    assert [r["difficulty"] for r in rows] == [r["difficulty"] for r in want] and rows
    assert [[r[k] for k in keys] for r in rows] == [[r[k] for k in keys] for r in want]


def test_successor_dynamics_fits_f_to_every_moves_rendered_successor(tmp_path, monkeypatch):
    exp = configs.indoor_tiny()
    _, _, names, world, params = indoor_oracle.run_world(exp)
    k_data, k_fit = jax.random.split(jax.random.key(0))
    # a dataset of free poses in both scenes, with arbitrary images (f's sources are h of them)
    n = 6
    pose = np.concatenate(
        [
            np.asarray(
                world.sample_episodes(jax.random.fold_in(k_data, w), n, params, scenes=[w])[0].pose
            )
            for w in range(len(names))
        ]
    )
    model = untrained_model(exp)
    obs_shape = model.obs_shape
    rng = np.random.default_rng(0)
    dataset = data_lib.Dataset(
        obs=rng.integers(0, 256, (len(pose), *obs_shape), dtype=np.uint8),
        action=np.zeros(len(pose), np.int32),
        traj=np.repeat(np.arange(len(names), dtype=np.int32), n),
        step=np.tile(np.arange(n, dtype=np.int32), len(names)),
        world=np.repeat(np.arange(len(names), dtype=np.int32), n),
        pose=pose.astype(np.float32),
        split=np.zeros(len(pose), np.uint8),
        action_names=ACTION_NAMES,
        world_names=tuple(names),
    )
    backbone = model.networks()[0]
    fitted = []
    real_fit = pipeline.fit_dynamics

    def spy(cfg, edges, *args, **kwargs):
        fitted.append(edges)
        return real_fit(cfg, edges, *args, **kwargs)

    monkeypatch.setattr(indoor_oracle.pipeline, "fit_dynamics", spy)
    folder = tmp_path / "successors"
    per_scene = 3
    args = (model, world, params, dataset, names, exp, k_fit, folder)
    f_params = indoor_oracle.successor_dynamics(*args, per_scene)
    edges = fitted[0]
    moves = len(ACTION_NAMES) - 1  # FORWARD and both rotations, not STOP
    assert edges.src.shape[0] == len(names) * moves * per_scene
    assert set(np.unique(np.asarray(edges.action))) == set(range(1, len(ACTION_NAMES)))
    # each edge's target is h of the view the simulator renders after that move
    sel = np.sort(
        np.random.default_rng([exp.seed, 0, 6]).choice(
            np.flatnonzero(dataset.world == 0), per_scene, replace=False
        )
    )
    views = indoor_oracle.successor_views(world, params, dataset.pose[sel], 0)
    h = functools.partial(pipeline.encode, backbone, model.backbone, batch=exp.o4a.encode_batch)
    np.testing.assert_allclose(np.asarray(edges.src[:per_scene]), h(dataset.obs[sel]), atol=1e-5)
    for i, a in enumerate(range(1, len(ACTION_NAMES))):
        got = np.asarray(edges.dst[i * per_scene : (i + 1) * per_scene])
        np.testing.assert_allclose(got, h(views[:, a]), atol=1e-5)
        assert (np.asarray(edges.action[i * per_scene : (i + 1) * per_scene]) == a).all()
    chex.assert_trees_all_equal_shapes(f_params, model.networks()[2].init(k_fit)["params"])
    # the same call resumes its checkpoint; other samples in the same folder are refused
    again = indoor_oracle.successor_dynamics(*args, per_scene)
    chex.assert_trees_all_close(again, f_params)
    with pytest.raises(pipeline.StaleCheckpointError):
        indoor_oracle.successor_dynamics(*args, per_scene + 1)


def test_rank_agreement_counts_informative_states_and_specs_name_bad_keys():
    reference = np.array([[1.0, 2.0, 2.0], [3.0, 3.0, 3.0], [2.0, 1.0, 1.0]])  # row 1: no info
    scores = np.array([[0.0, 1.0, 1.0], [0.0, 1.0, 2.0], [0.0, 1.0, 2.0]])  # picks move 0 each
    share, chance = indoor_rank.agreement(reference, scores)
    assert share == 0.5 and chance == (1 / 3 + 2 / 3) / 2
    assert indoor_rank.parse_spec("edge_weight=10,steps=200") == {"edge_weight": 10, "steps": 200}
    near = np.array([True, False, True, False])
    assert indoor_rank.auc_below(near, np.array([0.0, 2.0, 1.0, 3.0])) == 1.0  # a clean cut
    assert indoor_rank.auc_below(near, np.array([3.0, 0.0, 2.0, 1.0])) == 0.0  # backwards
    assert indoor_rank.auc_below(near, np.array([0.0, 1.0, 1.0, 2.0])) == 0.875  # a tie: 3.5 of 4
    assert indoor_rank.auc_below(near, np.ones(4)) == 0.5  # ties: no threshold separates
    assert np.isnan(indoor_rank.auc_below(np.zeros(4, bool), np.arange(4.0)))
    with pytest.raises(ValueError, match="bad --f item 'lr=1'"):
        indoor_rank.parse_spec("lr=1", indoor_rank.F_SPEC_KEYS, "--f")
    o4a = configs.indoor_tiny().o4a
    cfg = indoor_rank.f_spec_config(o4a, {"retrieval": 2, "width": 32})
    assert cfg.dynamics_retrieval.weight == 2 and cfg.heads.dynamics_hidden[0] == 32
    cfg = indoor_rank.spec_config(o4a, {"width": 8, "depth": 1, "steps": 7, "edge_weight": 3})
    assert cfg.heads.geodesic_hidden == (8,) and cfg.geodesic_fit.num_steps == 7
    assert cfg.geodesic.edge_weight == 3 and cfg.geodesic.batch_size == o4a.geodesic.batch_size


def test_nav_specs_replace_the_runs_settings_and_name_bad_values(tmp_path):
    nav = configs.indoor_tiny().o4a.navigation
    spec = indoor_rank.parse_spec("radius=2,stop=1.5,buffer=40", indoor_nav_sweep.NAV_KEYS, "--nav")
    got, oracle_stop = indoor_nav_sweep.nav_settings(nav, spec)
    assert (got.repulsor_radius, got.stop_threshold, got.buffer_size) == (2.0, 1.5, 40)
    assert got.use_repulsors == nav.use_repulsors and not oracle_stop
    got, oracle_stop = indoor_nav_sweep.nav_settings(nav, {"oracle_stop": 1.0, "repulsors": 0.0})
    assert oracle_stop and got.stop_threshold == 0.0 and not got.use_repulsors
    got, _ = indoor_nav_sweep.nav_settings(nav, {"geodesic_stop": 1.0, "stop": 4.0})
    assert (got.stop_on, got.stop_threshold) == ("geodesic", 4.0)
    assert indoor_nav_sweep.nav_settings(got, {"geodesic_stop": 0.0})[0].stop_on == "local"
    got, _ = indoor_nav_sweep.nav_settings(nav, {"reach_stop": 1.0, "stop": 0.3})
    assert (got.stop_on, got.stop_threshold) == ("reach", 0.3)
    assert indoor_nav_sweep.nav_settings(got, {"reach_stop": 0.0})[0].stop_on == "local"
    for bad, match in [
        ({"geodesic_stop": 1.0, "reach_stop": 1.0}, "pick one"),
        ({"oracle_stop": 1.0, "stop": 1.0}, "drop its stop"),
        ({"repulsors": 2.0}, "switch"),
        ({"rendered": 0.5}, "switch"),
        ({"warp": -1.0}, "depth in metres"),
        ({"warp": 2.0, "rendered": 1.0}, "two forward models"),
        ({"buffer": 2.5}, "whole number"),
        ({"radius": 0.0}, "radius"),
    ]:
        with pytest.raises(ValueError, match=match):
            indoor_nav_sweep.nav_settings(nav, bad)
    with pytest.raises(ValueError, match="bad --nav item"):
        indoor_rank.parse_spec("m_r=2", indoor_nav_sweep.NAV_KEYS, "--nav")
    with pytest.raises(FileNotFoundError, match="no exported run"):
        indoor_nav_sweep.sweep_run(configs.indoor_tiny(), tmp_path, [])
    with pytest.raises(ValueError, match="drop --test-episodes"):
        indoor_nav_sweep.sweep_run(configs.indoor_tiny(), tmp_path, [], True, True)


def test_stop_replay_refuses_what_it_cannot_replay(tmp_path):
    exp = configs.indoor_tiny()
    scanning = configs.override(exp, "o4a.navigation.scan_threshold=1.0")
    with pytest.raises(ValueError, match="scan"):
        indoor_stop_replay.replay_run(scanning, tmp_path, "", [], False, 4.0)
    with pytest.raises(ValueError, match="--stop"):
        indoor_stop_replay.replay_run(exp, tmp_path, "", ["radius=2"], False, 4.0)  # motion
    with pytest.raises(FileNotFoundError, match="no exported run"):
        indoor_stop_replay.replay_run(exp, tmp_path, "radius=2", ["stop=1"], False, 4.0)
