"""Closed-loop driving: kinematics, collisions, one rollout for many rows, the commands."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.duckietown import driving_group, main
from o4a_jax.duckieformer.agents import DriveAgent
from sims.duckietown.camera import CameraConfig
from sims.duckietown.evaluate import (
    DriveConfig,
    DriveGroup,
    clear_progress,
    integrate,
    make_table,
    summarize,
    touches,
)
from sims.duckietown.maps import MAPS_DIR, load_map
from sims.duckietown.routes import LaneWidths, build_route, default_routes, route_pose
from sims.duckietown.town import build_town


def test_kinematics_are_the_exact_arc():
    pose = jnp.array([0.3, -0.2, 0.4])
    x, y, yaw = 0.3, -0.2, 0.4
    h = 0.05 / 4000
    for _ in range(4000):  # Euler with tiny steps (float64) converges to the arc
        x, y, yaw = x + h * 0.25 * np.cos(yaw), y + h * 0.25 * np.sin(yaw), yaw + h * 2.0
    np.testing.assert_allclose(
        integrate(pose, jnp.array([0.25, 2.0]), 0.05), [x, y, yaw], atol=1e-6
    )
    straight = integrate(pose, jnp.array([0.25, 0.0]), 0.05)
    np.testing.assert_allclose(
        straight[:2], pose[:2] + 0.0125 * jnp.array([jnp.cos(0.4), jnp.sin(0.4)]), atol=1e-7
    )


def test_touching_objects():
    tmap = load_map("loop_obstacles")
    town = build_town(tmap)
    duck = next(o for o in tmap.objects if o.name == "duckie1")
    assert bool(touches(town, jnp.array([duck.x + 0.05, duck.y, 0.0]), (0.18, 0.15)))
    assert not bool(touches(town, jnp.array([duck.x + 0.3, duck.y, 0.0]), (0.18, 0.15)))


def test_a_robot_is_put_back_clear_of_objects():
    tmap = load_map("loop_obstacles")
    town, moves = build_town(tmap), default_routes(tmap)["outer"]
    route, geo = build_route(tmap, moves), LaneWidths.of(tmap.tile_size)
    body = (0.18, 0.15)
    blocked = jax.jit(jax.vmap(lambda p: touches(town, route_pose(route, p, geo), body)))
    grid = np.arange(0.0, len(moves), 0.05, dtype=np.float32)
    first = float(grid[np.argmax(np.asarray(blocked(jnp.asarray(grid))))])  # an object on the lane
    put = jax.jit(clear_progress, static_argnums=(4, 5, 6))
    back = float(put(town, route, geo, jnp.float32(first), body, 9, 0.25))
    assert back > first and not bool(blocked(jnp.asarray([back]))[0])
    assert float(put(town, route, geo, jnp.float32(first), body, 1, 0.25)) == first  # no search
    with pytest.raises(ValueError, match="clear_tries"):
        DriveConfig(clear_tries=0)
    # a start drawn onto an object (seed 2: the second of 4 outer robots, on cone1) moves on
    config = DriveConfig(loops=(1, 0), robots=4, seed=2)
    stander = DriveAgent(init=lambda p: jnp.float32(0.0), act=lambda p, s, o: (jnp.zeros(2), s))
    group = DriveGroup("stand", stander, CameraConfig(24, 32, stride=8, cull=4))
    drive, jobs, _ = make_table([tmap], [{"outer": moves}], [group], config, steps=2)
    starts = jnp.asarray([j.progress for j in jobs[0]], jnp.float32)
    assert bool(jnp.any(blocked(starts)))
    assert int(jnp.sum(jax.jit(drive)(jax.random.key(0))[0].major)) == 0


def _circler():
    """Circles at full speed, whatever it sees: leaves the road."""
    return DriveAgent(
        init=lambda params: jnp.float32(0.0), act=lambda p, s, obs: (jnp.array([0.25, 1.0]), s)
    )


def test_one_rollout_drives_every_group_and_variant():
    tmap = load_map("small_loop")
    routes = [default_routes(tmap)]
    oracle = driving_group("oracle", "lane_following", "240p", cull=4)
    gains = jnp.array([oracle.params.gamma, 0.0])  # the second variant never steers
    sweep = jax.tree.map(lambda a: jnp.broadcast_to(a, (2,) + jnp.shape(a)), oracle.params)
    sweep = sweep.replace(gamma=gains)
    groups = [
        DriveGroup("oracle", oracle.agent, oracle.camera, guide=True, params=sweep, variants=2),
        DriveGroup("circle", _circler(), CameraConfig(24, 32, stride=8), task="obstacle_avoidance"),
    ]
    config = DriveConfig(loops=(1, 1), robots=1, step_margin=1.2)
    drive, jobs, steps = make_table([tmap], routes, groups, config)
    out = jax.jit(drive)(jax.random.key(0))
    tuned = summarize(out[0], jobs[0], routes, ["small_loop"], variant=0)
    blind = summarize(out[0], jobs[0], routes, ["small_loop"], variant=1)
    assert [r["lane"] for r in tuned] == ["outer", "inner"]
    assert all(r["major"] == 0 and r["completed"] == 1 for r in tuned), tuned
    assert sum(r["major"] for r in blind) > 0  # driving straight leaves the loop
    circle = summarize(out[1], jobs[1], routes, ["small_loop"])
    assert sum(r["major"] for r in circle) > 0 and sum(r["minor"] for r in circle) > 0
    assert len(jobs[0]) == 4 and len(jobs[1]) == 2 and steps > 0


def test_the_commands_write_their_files(tmp_path, capsys):
    png = tmp_path / "view.png"
    assert (
        main(["duckietown", "render", "--map", "small_loop", "--out", str(png), "--res", "24"]) == 0
    )
    assert png.stat().st_size > 0 and "lane outer" in capsys.readouterr().out
    out = tmp_path / "drive"
    argv = [
        "duckietown",
        "drive",
        "--map",
        "small_loop",
        "--controller",
        "oracle",
        "--res",
        "96",
        "--robots",
        "1",
        "--steps",
        "30",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    result = json.loads((out / "results.json").read_text())
    row = result["rows"][0]
    assert {"controller", "task", "map", "loops", "minor", "major"} <= set(row)
    assert row["map"] == "small_loop" and result["map"] == "small_loop" and result["steps"] == 30
    assert [lane["lane"] for lane in row["lanes"]] == ["outer", "inner"]
    with pytest.raises(SystemExit):
        main(["duckietown", "drive", "--map", "small_loop", "--controller", "magic", "--out", "x"])


def test_tune_scores_a_grid_and_refuses_evaluation_maps(tmp_path):
    from experiments.duckietown import (
        GRID_WEIGHT,
        OBSTACLE_ROLES,
        STEERING,
        parse_grid,
        stack_candidates,
        steering,
    )
    from o4a_jax.duckieformer.controller import DIVIDER_CLASSES, OBSTACLE_CLASSES
    from sims.duckietown.labels import CLASS_NAMES

    # the tuned preset is each task's tuning record's winner, in every setting the grid searched
    for task in ("lane_following", "obstacle_avoidance"):
        path = MAPS_DIR.parents[2] / f"experiments/results/duckietown_tune_{task}.json"
        record = json.loads(path.read_text())["candidates"][0]
        tuned = steering(task, "tuned")
        for key in parse_grid(json.loads(path.read_text())["grid"]):
            if key.startswith(GRID_WEIGHT):
                value = tuned.class_weights[CLASS_NAMES.index(key[len(GRID_WEIGHT) :])]
            else:
                value = getattr(tuned, key)
            assert value == pytest.approx(record[key]), (task, key)
    assert STEERING["authors"]["lane_following"] == {}
    assert OBSTACLE_ROLES == {"obstacles": OBSTACLE_CLASSES, "divider": DIVIDER_CLASSES}

    assert parse_grid(["gamma=1,2", "memory=0"]) == {"gamma": [1.0, 2.0], "memory": [0.0]}
    for bad in ("speed=1", "obstacles=1", "weight.hand=1"):
        with pytest.raises(ValueError, match="bad --grid entry"):
            parse_grid([bad])
    base = steering("obstacle_avoidance", "tuned")
    keys = ["divider_split", "weight.yellow"]
    stack = stack_candidates(base, keys, [(0.0, 0.0), (1.0, 2.5)])
    yellow = CLASS_NAMES.index("yellow")
    np.testing.assert_allclose(stack.divider_split, [0.0, 1.0])
    np.testing.assert_allclose(stack.class_weights[yellow], [0.0, 2.5])
    np.testing.assert_allclose(stack.class_weights[CLASS_NAMES.index("white")], [1.5, 1.5])
    assert np.shape(stack.obstacles[CLASS_NAMES.index("duckie")]) == (2,)
    copy = tmp_path / "small_loop_copy.yaml"
    copy.write_text((MAPS_DIR / "small_loop.yaml").read_text())
    with pytest.raises(ValueError, match="not for tuning"):
        main(["duckietown", "tune", "--maps", str(copy), "--grid", "gamma=1", "--out", "x"])
    tiny = tmp_path / "tiny_ring.yaml"
    tiny.write_text(
        "tiles:\n- [curve_left/W, curve_left/N]\n- [curve_left/S, curve_left/E]\ntile_size: 0.585\n"
    )
    argv = ["duckietown", "tune", "--maps", str(tiny), "--res", "48", "--robots", "1"]
    argv += ["--steps", "20", "--grid", "gamma=0,4", "--out", str(tmp_path / "t")]
    assert main(argv) == 0
    doc = json.loads((tmp_path / "t" / "tune.json").read_text())
    assert doc["maps"] == ["tiny_ring"] and len(doc["candidates"]) == 2
    assert sorted(c["gamma"] for c in doc["candidates"]) == [0.0, 4.0]
    scores = [c["score"] for c in doc["candidates"]]
    assert scores == sorted(scores)


def test_committed_tables_merge_runs_by_row(tmp_path, monkeypatch):
    from experiments import duckietown as dt

    def row(controller, m, minor):
        lane = {"lane": "outer", "loops": 1.0, "minor": minor, "major": 0}
        keys = dict(task="lane_following", images="flat", resolution="240p", lens="pinhole")
        return {"controller": controller, "map": m, **keys, "lanes": [lane]}

    def meta(cmd):
        return dict(command=cmd, git_commit="c", device="cpu", cpu_model="x", steps=1,
                    wall_s=1.0, cpu_s=1.0, compile_s=1.0, robots_per_lane=1, laps=[1, 1],
                    dt=0.05)  # fmt: skip

    first = dt.merge_runs(None, [row("oracle", "a", 1), row("hsv", "a", 5)], [], meta("one"))
    skip = [{"map": "b", "reason": "b: no closed route"}]
    second = dt.merge_runs(first, [row("hsv", "a", 2)], skip, meta("two"))
    assert [(r["controller"], r["lanes"][0]["minor"], r["run"]) for r in second["rows"]] == [
        ("oracle", 1, 0),
        ("hsv", 2, 1),
    ]
    assert [r["command"] for r in second["runs"]] == ["one", "two"]
    third = dt.merge_runs(second, [row("oracle", "a", 0)], [], meta("three"))
    assert [r["command"] for r in third["runs"]] == ["two", "three"]  # "one" has no row left
    assert third["skipped"] == skip and dt.table_md(third["rows"]).splitlines()[0].endswith("run |")
    assert dt.merge_runs({"rows": [row("x", "a", 9)]}, [], [], meta("new"))["rows"] == []
    # the main table's rows, chosen by controller and images, committed by merging
    monkeypatch.setattr(dt, "RESULTS", tmp_path)
    argv = ["duckietown", "table", "--preset", "main", "--controllers", "oracle", "--images"]
    argv += ["flat", "--res", "48", "--robots", "1", "--steps", "3", "--commit-results"]
    assert main([*argv, "--out", str(tmp_path / "t")]) == 0
    doc = json.loads((tmp_path / "duckietown_drive.json").read_text())
    assert {(r["controller"], r["images"]) for r in doc["rows"]} == {("oracle", "flat")}
    assert {r["map"] for r in doc["rows"]} == {"loop_empty", "small_loop", "loop_obstacles"}
    with pytest.raises(ValueError, match="--controllers"):
        main([*argv[:5], "magic", "--out", str(tmp_path / "u")])


def test_render_benchmark_rows_merge_by_device(tmp_path):
    from experiments import duckietown_bench as bench

    out = tmp_path / "bench"
    gpu = dict(device="gpu x", images="flat", height=24, width=32, batch=9, command="c")
    old = [{"device": "other", "batch": 4}, gpu]
    (tmp_path / "bench.json").write_text(json.dumps({"rows": old}))
    argv = ["--res", "24", "--batch", "2", "--images", "flat", "--repeats", "1", "--cull", "4"]
    assert bench.main([*argv, "--device-label", "cpu test", "--out", str(out)]) == 0
    rows = json.loads((tmp_path / "bench.json").read_text())["rows"]
    assert [r["device"] for r in rows] == ["gpu x", "cpu test"]  # the older layout is dropped
    assert rows[1]["frames_per_s"] > 0 and rows[1]["height"] == 24 and rows[1]["labels"]
    assert "| cpu test |" in (tmp_path / "bench.md").read_text()
