"""The ``o4a duckietown`` commands: look at any map, drive closed-loop laps, run whole tables.

    o4a duckietown render --map udem1 --out udem1.png [--realistic] [--lens duckiebot]
    o4a duckietown drive --map small_loop --controller oracle --task lane_following --out DIR
    o4a duckietown table --preset main --out DIR [--commit-results]
    o4a duckietown table --preset all_maps --out DIR [--commit-results]
    o4a duckietown tune --task lane_following --out DIR

``--map`` takes a shipped map name, a name from the folders of ``O4A_DUCKIETOWN_MAPS`` (point it
at duckietown-world's ``data/gd1/maps`` for the official collection) or a path to any map YAML.
``drive`` writes ``DIR/results.json``: one row per map (controller, task, map, images, loops,
minor, major, and the per-lane rows) in the layout of Tables 3.2 / 3.3. ``table`` drives every
row of a preset (controllers x maps x lanes x flat / realistic images) as one vmapped rollout and
records its wall-clock and CPU time. This module only maps the world's classes and cameras onto
the agents of ``o4a_jax.duckieformer``; the algorithms live there and in ``sims/duckietown``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
CONTROLLERS = ("oracle", "oracle_pixels", "hsv")
TASKS = ("lane_following", "obstacle_avoidance")

# Eq. 3.2.2 settings. "authors": the authors' ROS node (REFERENCE.md). "tuned": chosen by
# ``o4a duckietown tune`` on TUNE_MAPS, none of them an evaluation map or a copy of one
# (experiments/results/duckietown_tune_{task}.{json,md} record the search, its maps, scores and
# command; each task's setting here is its record's winner). Obstacle avoidance's also names
# the obstacle classes and the lane divider's cue (the yellow line), which its V matrix needs
# (o4a_jax/duckieformer/controller.py); a yellow weight of 1.5 keeps the robot in a lane.
OBSTACLE_ROLES = {
    "obstacles": ("duckiebot", "sign", "duckie", "obstacle"),
    "divider": ("yellow",),
}
STEERING = {
    "authors": {"lane_following": {}, "obstacle_avoidance": {}},
    "tuned": {
        "lane_following": {"gamma": 10.0},
        "obstacle_avoidance": {
            "gamma": 16.0,
            "divider_split": 1.0,
            "obstacle_band": 0.625,
            "weights": {"yellow": 1.5},
            **OBSTACLE_ROLES,
        },
    },
}
DEFAULT_STEERING = "tuned"

# maps the controller is tuned on: loops of the collection whose layouts are not those of the
# evaluation maps (loop_empty / loop_obstacles share one layout, small_loop another; their
# copies and near-copies -- loop_*, small_loop*, ETH_small_loop*, Caltech_loop01 -- are out too)
TUNE_MAPS = (
    "ETHZ_loop",
    "ETHZ_autolab_technical_track",
    "Montreal_loop",
    "TTIC_loop",
    "ETH_large_loop",
    "experiment_loop",
    "zigzag_dists",
)
EVAL_TWINS = ("loop_", "small_loop", "ETH_small_loop", "Caltech_loop01")

MAIN_TABLE = {
    "lane_following": ("loop_empty", "small_loop"),
    "obstacle_avoidance": ("loop_obstacles",),
}


def steering(task: str, preset: str = DEFAULT_STEERING, **overrides):
    """The potential-field controller's settings for ``task`` in the world's class order
    (a preset's ``weights`` override class weights by name; its ``obstacles`` and ``divider``
    name the classes of those roles)."""
    from o4a_jax.duckieformer.controller import SteeringConfig, class_indicator, class_weights
    from sims.duckietown.labels import CLASS_NAMES

    if preset not in STEERING:
        raise ValueError(f"unknown steering preset {preset!r} (one of {sorted(STEERING)})")
    settings = dict(STEERING[preset][task])
    weights = settings.pop("weights", None)
    for role in ("obstacles", "divider"):
        if role in settings:
            settings[role] = class_indicator(settings[role], CLASS_NAMES)
    settings.update({k: v for k, v in overrides.items() if v is not None})
    return SteeringConfig(class_weights=class_weights(task, CLASS_NAMES, weights), **settings)


def driving_group(
    controller: str,
    task: str,
    resolution: str = "240p",
    realistic: bool = False,
    lens: str = "pinhole",
    dt: float = 0.05,
    speed: float = 0.25,
    preset: str = DEFAULT_STEERING,
    maps: tuple[int, ...] | None = None,
    cull: int = 16,
    **overrides,
):
    """A ``DriveGroup``: ``controller`` with the camera it reads, for ``task``.

    oracle: Eq. 3.2.2 on the exact labels of 8 x 8 patches (the camera renders the top-left
    pixel of each patch, which is the nearest-neighbour patch label), with the route's lane
    lines drawn through intersections; oracle_pixels: the same on every pixel; hsv: the
    classic stack on the nearest-neighbour 120 x 160 image (rendered directly).
    """
    from o4a_jax.duckieformer.agents import hsv_agent, mask_agent
    from o4a_jax.duckieformer.hsv import CameraModel, LineDetectorConfig
    from o4a_jax.duckieformer.lane_filter import LaneFilterConfig
    from sims.duckietown.camera import DUCKIEBOT_LENS, CameraConfig, image_size
    from sims.duckietown.evaluate import DriveGroup

    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r} (one of {CONTROLLERS})")
    height, width = image_size(resolution)
    if controller == "hsv":
        stride = max(1, height // 120)
        lens_model = None
        if lens == "duckiebot":
            k = DUCKIEBOT_LENS
            lens_model = (*k["size"], k["fx"], k["fy"], k["cx"], k["cy"], k["k1"], k["k2"])
            lens_model += (k["p1"], k["p2"])
        detector = LineDetectorConfig(camera=CameraModel(lens=lens_model))
        camera = CameraConfig(height, width, stride, lens, realistic=realistic, cull=cull)
        agent = hsv_agent(LaneFilterConfig(dt=dt, speed=speed, detector=detector))
        return DriveGroup("hsv", agent, camera, task, maps, guide=False, params=None)
    stride = 8 if controller == "oracle" else 1
    camera = CameraConfig(height, width, stride, lens, realistic=realistic, cull=cull)
    params = steering(task, preset, speed=speed, **overrides)
    return DriveGroup(controller, mask_agent(), camera, task, maps, guide=True, params=params)


def load_maps(names, turns=None, seed: int = 0):
    """(TileMaps, their lanes) of map names or paths; ``turns``: a turn sequence for maps with
    intersections (None: random turns)."""
    from sims.duckietown.maps import load_map
    from sims.duckietown.routes import default_routes

    tmaps = [load_map(n) for n in names]
    routes = [default_routes(t, turns, seed) for t in tmaps]
    return tmaps, routes


def run_table(tmaps, routes, groups, config, steps=None):
    """Drives every row: (per group, its rows), wall-clock s, CPU s, steps, compile s."""
    import jax

    from sims.duckietown.evaluate import make_table, summarize

    drive, jobs, steps = make_table(tmaps, routes, groups, config, steps=steps)
    t0, c0 = time.perf_counter(), time.process_time()
    compiled = jax.jit(drive).lower(jax.random.key(config.seed)).compile()
    compile_s = time.perf_counter() - t0
    counters = jax.block_until_ready(compiled(jax.random.key(config.seed)))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    names = [t.name for t in tmaps]
    out = []
    for g, c, j in zip(groups, counters, jobs, strict=True):
        for v in range(g.variants):
            out.append((g, v, summarize(c, j, routes, names, v)))
    return out, wall, cpu, steps, compile_s


def result_rows(summaries, resolution: str, extra: dict) -> list[dict]:
    """One row per (group, map): totals over its lanes, with the lanes inside."""
    rows = []
    for group, _, lanes in summaries:
        by_map: dict[str, list[dict]] = {}
        for lane in lanes:
            by_map.setdefault(lane["map"], []).append(lane)
        for name, ls in by_map.items():
            rows.append(
                {
                    "controller": group.name,
                    "task": group.task,
                    "map": name,
                    "images": group.images,
                    "lens": group.camera.lens,
                    "resolution": resolution,
                    "loops": round(sum(x["loops"] for x in ls), 2),
                    "minor": sum(x["minor"] for x in ls),
                    "major": sum(x["major"] for x in ls),
                    "collisions": sum(x["collisions"] for x in ls),
                    "off_route": sum(x["off_route"] for x in ls),
                    "lanes": ls,
                    **extra,
                }
            )
    return rows


def table_md(rows: list[dict]) -> str:
    """The infraction table, Tables 3.2 / 3.3 layout (one line per lane)."""
    runs = all("run" in r for r in rows) and rows
    lines = [
        "| controller | task | map | images | input | lane | loops | minor | major |"
        + (" run |" if runs else ""),
        "|---|---|---|---|---|---|---:|---:|---:|" + ("---:|" if runs else ""),
    ]
    for r in rows:
        for lane in r["lanes"]:
            lines.append(
                f"| {r['controller']} | {r['task']} | {r['map']} | {r['images']} | "
                f"{r['resolution']} {r['lens']} | {lane['lane']} | {lane['loops']:g} | "
                f"{lane['minor']} | {lane['major']} |" + (f" {r['run']} |" if runs else "")
            )
    return "\n".join(lines)


def _provenance(argv_tail: str, wall: float, cpu: float, steps: int, compile_s: float) -> dict:
    from experiments.provenance import cpu_model, device_name, git_commit

    return {
        "command": "o4a duckietown " + argv_tail,
        "git_commit": git_commit(Path(__file__).resolve().parents[1]),
        "device": device_name("auto"),
        "cpu_model": cpu_model(),
        "steps": steps,
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "compile_s": round(compile_s, 1),
    }


def _argv_tail() -> str:
    return " ".join(sys.argv[2:]) if len(sys.argv) > 2 else ""


# -- render ---------------------------------------------------------------------------------


def render_command(args) -> int:
    """Writes top view (route and turns drawn) | camera | label map as one PNG."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from sims.duckietown import appearance
    from sims.duckietown.camera import CameraConfig, image_size, render_frame
    from sims.duckietown.labels import label_colours
    from sims.duckietown.maps import MapError, load_map
    from sims.duckietown.preview import compose_views, draw_robot, draw_route, top_view
    from sims.duckietown.routes import LaneWidths, build_route, default_routes, route_pose
    from sims.duckietown.town import build_town
    from sims.indoor.preview import save_png

    tmap = load_map(args.map)
    town = build_town(tmap)
    height, width = image_size(args.res)
    camera = CameraConfig(height, width, lens=args.lens, realistic=args.realistic, cull=args.cull)
    view = top_view(town, tmap, args.pixels_per_tile)
    try:
        lanes = default_routes(tmap, args.turns.split(",") if args.turns else None, args.seed)
        lane = args.lane or next(iter(lanes))
        if lane not in lanes:
            raise ValueError(f"{tmap.name} has lanes {sorted(lanes)}, not {lane!r}")
        moves = lanes[lane]
        route = build_route(tmap, moves)
        pose = route_pose(route, args.progress, LaneWidths.of(tmap.tile_size))
        view = draw_route(view, tmap, moves, args.pixels_per_tile)
        where = f"lane {lane}, turns {''.join('LSR'[1 - m.turn] for m in moves)}"
    except MapError as e:  # no closed route: the start pose, else the map's centre
        width_m, height_m = tmap.extent
        pose = jnp.asarray(tmap.start_pose or (width_m / 2, height_m / 2, 0.0), jnp.float32)
        where = f"no route ({e})"
    key = jax.random.key(args.seed)
    look = appearance.sample_look(key, town) if args.realistic else appearance.flat_look()
    shot = jax.jit(lambda t, lk, p, k: render_frame(t, lk, p, k, camera))(town, look, pose, key)
    image = compose_views(
        draw_robot(view, tmap, np.asarray(pose), args.pixels_per_tile),
        np.asarray(shot.rgb),
        label_colours(np.asarray(shot.label)),
    )
    save_png(args.out, image)
    print(f"wrote {args.out} ({image.shape[1]}x{image.shape[0]}): {tmap.name}, {where}")
    return 0


# -- drive ----------------------------------------------------------------------------------


def drive_command(args) -> int:
    from experiments.provenance import write_text_atomic
    from sims.duckietown.evaluate import DriveConfig

    config = DriveConfig(
        loops=(args.outer_loops, args.inner_loops),
        robots=args.robots,
        speed=args.speed,
        dt=args.dt,
        seed=args.seed,
    )
    tmaps, routes = load_maps(args.map, args.turns.split(",") if args.turns else None, args.seed)
    group = driving_group(
        args.controller,
        args.task,
        args.res,
        args.realistic,
        args.lens,
        args.dt,
        args.speed,
        args.steering,
        gamma=args.gamma,
    )
    print(
        f"driving {', '.join(t.name for t in tmaps)} ({args.task}, {args.controller}, {args.res}, "
        f"{group.images} images): {config.robots} robots a lane",
        flush=True,
    )
    summaries, wall, cpu, steps, compile_s = run_table(tmaps, routes, [group], config, args.steps)
    rows = result_rows(summaries, args.res, {})
    meta = _provenance(_argv_tail(), wall, cpu, steps, compile_s)
    result = {**(rows[0] if len(rows) == 1 else {}), "rows": rows, **meta}
    out = Path(args.out)
    write_text_atomic(out / "results.json", json.dumps(result, indent=2) + "\n")
    print(table_md(rows))
    print(f"wrote {out / 'results.json'} ({wall:.0f} s, {cpu:.0f} CPU s)")
    return 0


# -- tables ---------------------------------------------------------------------------------


def main_table_groups(args, tmaps):
    """The main table's rows: ``--controllers`` (oracle, hsv) x ``--images`` (flat, realistic)
    x both tasks on their maps."""
    names = [t.name for t in tmaps]
    controllers = args.controllers.split(",")
    images = args.images.split(",")
    for c in controllers:
        if c not in ("oracle", "hsv"):
            raise ValueError(f"--controllers takes oracle and / or hsv, got {c!r}")
    for i in images:
        if i not in ("flat", "realistic"):
            raise ValueError(f"--images takes flat and / or realistic, got {i!r}")
    groups = []
    for task, maps in MAIN_TABLE.items():
        idx = tuple(names.index(m) for m in maps)
        for controller, res in (("oracle", args.res), ("hsv", args.hsv_res)):
            if controller not in controllers:
                continue
            for realistic in (False, True):
                if ("realistic" if realistic else "flat") not in images:
                    continue
                lens = "duckiebot" if realistic else "pinhole"
                groups.append(
                    driving_group(
                        controller,
                        task,
                        res,
                        realistic,
                        lens,
                        args.dt,
                        args.speed,
                        args.steering,
                        idx,
                    )
                )
    return groups


def table_command(args) -> int:
    from experiments.provenance import write_text_atomic
    from sims.duckietown.evaluate import DriveConfig
    from sims.duckietown.maps import MapError, load_map, map_names

    config = DriveConfig(
        loops=(args.outer_loops, args.inner_loops),
        robots=args.robots,
        speed=args.speed,
        dt=args.dt,
        seed=args.seed,
    )
    skipped = []
    if args.preset == "main":
        names = [m for maps in MAIN_TABLE.values() for m in maps]
        tmaps, routes = load_maps(names, seed=args.seed)
        groups = main_table_groups(args, tmaps)
    else:  # every map that has a closed route, oracle lane following
        from sims.duckietown.routes import default_routes

        tmaps, routes = [], []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for name in args.maps or map_names():
                tmap = load_map(name)
                try:
                    routes.append(default_routes(tmap, None, args.seed))
                    tmaps.append(tmap)
                except MapError as e:
                    skipped.append({"map": name, "reason": str(e)})
        groups = [
            driving_group(
                "oracle",
                "lane_following",
                args.res,
                False,
                "pinhole",
                args.dt,
                args.speed,
                args.steering,
            )
        ]
    print(f"table {args.preset}: {len(tmaps)} maps, {len(groups)} groups; compiling", flush=True)
    summaries, wall, cpu, steps, compile_s = run_table(tmaps, routes, groups, config, args.steps)
    rows = []
    for group, _, lanes in summaries:
        res = args.hsv_res if group.name == "hsv" else args.res
        rows += result_rows([(group, 0, lanes)], res, {})
    meta = _provenance(_argv_tail(), wall, cpu, steps, compile_s)
    meta.update(robots_per_lane=config.robots, laps=list(config.loops), dt=config.dt)
    meta["robots"] = sum(len(row["lanes"]) * config.robots for row in rows)
    out = Path(args.out)
    name = "duckietown_drive" if args.preset == "main" else "duckietown_all_maps"
    doc = merge_runs(None, rows, skipped, meta)
    md = _table_doc(args.preset, doc)
    write_text_atomic(out / "results.json", json.dumps(doc, indent=2) + "\n")
    write_text_atomic(out / "results.md", md)
    print(md)
    if args.commit_results:
        path = RESULTS / f"{name}.json"
        old = json.loads(path.read_text()) if path.is_file() else None
        doc = merge_runs(old, rows, skipped, meta)
        write_text_atomic(path, json.dumps(doc, indent=2) + "\n")
        write_text_atomic(RESULTS / f"{name}.md", _table_doc(args.preset, doc))
        print(f"recorded in {RESULTS / name}.json / .md ({len(doc['runs'])} run(s))")
    return 0


ROW_KEY = ("controller", "task", "map", "images", "resolution", "lens")


def merge_runs(old: dict | None, rows: list[dict], skipped: list[dict], meta: dict) -> dict:
    """A committed table with this run's rows in place of the same rows (by ``ROW_KEY``) of
    earlier runs, so a table can be filled by several runs (CPU and GPU, groups of maps). Every
    row names its run, an index into ``runs`` (command, commit, device, times); a table of the
    older layout (no ``runs``) is replaced."""
    kept, runs = [], []
    if old and "runs" in old:
        new = {tuple(r[k] for k in ROW_KEY) for r in rows}
        kept = [r for r in old["rows"] if tuple(r[k] for k in ROW_KEY) not in new]
        used = sorted({r["run"] for r in kept})
        runs = [old["runs"][i] for i in used]
        kept = [{**r, "run": used.index(r["run"])} for r in kept]
    rows = kept + [{**r, "run": len(runs)} for r in rows]
    runs.append(meta)
    driven = {r["map"] for r in rows}
    earlier = old.get("skipped", []) if old and "runs" in old else []
    by_map = {s["map"]: s for s in [*earlier, *skipped]}
    skipped = [by_map[m] for m in sorted(by_map) if m not in driven]
    return {"rows": rows, "skipped": skipped, "runs": runs}


def _table_doc(preset: str, doc: dict) -> str:
    title = (
        "Duckietown closed-loop driving"
        if preset == "main"
        else "Oracle lane following on every map"
    )
    lines = [
        f"# {title}",
        "",
        "Minor infraction: a wheel reaches a white line or (lane following) the yellow line;",
        "major: leaving the road, a wrong turn at an intersection, touching an object or driving",
        "the wrong way (the robot is then put back on its lane). Outer / inner: a loop's",
        "counter-clockwise / clockwise lane; route / reverse: a closed route through",
        "intersections (random turns, seed in the command) and the same route driven backwards.",
        "Loops = laps completed, summed over a lane's robots; the run column names the run below",
        "(robots per lane, laps on the first / second lane, times, device, command, commit).",
        "",
        table_md(doc["rows"]),
        "",
    ]
    for i, run in enumerate(doc["runs"]):
        lines.append(
            f"- run {i}: {run['robots_per_lane']} robot(s) a lane, laps {tuple(run['laps'])}, "
            f"one vmapped rollout of {run['steps']} control periods ({run['dt']} s): "
            f"{run['wall_s']} s wall clock, {run['cpu_s']} s CPU time (compile "
            f"{run['compile_s']} s) on {run['device']} ({run['cpu_model']}); "
            f"`{run['command']}` at commit {run['git_commit']}."
        )
    if doc["skipped"]:
        lines += ["", "Maps without a closed route (not driven):", ""]
        for s in doc["skipped"]:  # a MapError's reason names its map
            named = s["reason"].startswith(s["map"])
            lines.append(f"- {s['reason'] if named else s['map'] + ': ' + s['reason']}")
    return "\n".join(lines) + "\n"


# -- tune -----------------------------------------------------------------------------------


GRID_WEIGHT = "weight."


def parse_grid(items) -> dict[str, list[float]]:
    """``["gamma=4,8", "weight.yellow=0,1"]`` -> {"gamma": [4.0, 8.0], "weight.yellow": [0.0,
    1.0]}: scalar ``SteeringConfig`` fields, or a class's weight (``weight.<class>``)."""
    from o4a_jax.duckieformer.controller import SteeringConfig
    from sims.duckietown.labels import CLASS_NAMES

    per_class = {"class_weights", "obstacles", "divider"}
    fields = set(SteeringConfig.__dataclass_fields__) - per_class - {"speed"}
    fields |= {GRID_WEIGHT + name for name in CLASS_NAMES}
    grid = {}
    for item in items:
        name, _, values = item.partition("=")
        if name not in fields or not values:
            raise ValueError(f"bad --grid entry {item!r}: NAME=v1,v2 with NAME in {sorted(fields)}")
        grid[name] = [float(v) for v in values.split(",")]
    return grid


def stack_candidates(base, keys: list[str], combos: list[tuple[float, ...]]):
    """``base`` (a SteeringConfig) stacked once per combination of ``keys`` values."""
    import jax
    import jax.numpy as jnp

    from sims.duckietown.labels import CLASS_NAMES

    stack = jax.tree.map(lambda a: jnp.broadcast_to(a, (len(combos),) + jnp.shape(a)), base)
    column = {k: jnp.asarray([c[i] for c in combos], jnp.float32) for i, k in enumerate(keys)}
    weights = list(stack.class_weights)
    for k in [k for k in keys if k.startswith(GRID_WEIGHT)]:
        weights[CLASS_NAMES.index(k[len(GRID_WEIGHT) :])] = column.pop(k)
    return stack.replace(class_weights=tuple(weights), **column)


def tune_command(args) -> int:
    """Every combination of ``--grid`` drives every lane of the tuning maps in one rollout;
    the scores (minor + 10 major per loop) are written, best first."""
    import itertools

    from experiments.provenance import write_text_atomic
    from sims.duckietown.evaluate import DriveConfig, DriveGroup
    from sims.duckietown.routes import default_routes, place_obstacles

    tmaps, routes = load_maps(args.maps or TUNE_MAPS, seed=args.seed)
    banned = [t.name for t in tmaps if any(t.name.startswith(e) for e in EVAL_TWINS)]
    if banned:  # by the maps' own names, so a path to a copy is refused too
        raise ValueError(f"{banned}: evaluation maps (or copies of them) are not for tuning")
    if args.task == "obstacle_avoidance":
        tmaps = [
            place_obstacles(t, r[next(iter(r))], args.seed)
            for t, r in zip(tmaps, routes, strict=True)
        ]
        routes = [default_routes(t, None, args.seed) for t in tmaps]
    grid = parse_grid(args.grid)
    bands = grid.pop("band", [None])
    keys = sorted(grid)
    combos = list(itertools.product(*(grid[k] for k in keys)))
    groups, candidates = [], []
    for band in bands:
        base = driving_group(
            "oracle",
            args.task,
            args.res,
            False,
            "pinhole",
            args.dt,
            args.speed,
            args.steering,
            band=band,
        )
        stack = stack_candidates(base.params, keys, combos)
        groups.append(
            DriveGroup("oracle", base.agent, base.camera, args.task, None, True, stack, len(combos))
        )
        candidates += [
            {"band": base.params.band, **dict(zip(keys, c, strict=True))} for c in combos
        ]
    config = DriveConfig(
        loops=(args.outer_loops, args.inner_loops),
        robots=args.robots,
        speed=args.speed,
        dt=args.dt,
        seed=args.seed,
    )
    print(f"tuning {args.task}: {len(candidates)} candidates x {len(tmaps)} maps", flush=True)
    summaries, wall, cpu, steps, compile_s = run_table(tmaps, routes, groups, config, args.steps)
    scored = []
    for cand, (_, _, lanes) in zip(candidates, summaries, strict=True):
        loops = sum(x["loops"] for x in lanes)
        minor, major = sum(x["minor"] for x in lanes), sum(x["major"] for x in lanes)
        worst = max(x["minor"] / max(x["loops"], 1e-9) for x in lanes)
        scored.append(
            {
                **cand,
                "score": round((minor + 10 * major) / max(loops, 1e-9), 4),
                "minor": minor,
                "major": major,
                "loops": loops,
                "worst_minor_per_loop": round(worst, 3),
                "lanes": lanes,
            }
        )
    scored.sort(key=lambda r: (r["score"], r["worst_minor_per_loop"]))
    meta = _provenance(_argv_tail(), wall, cpu, steps, compile_s)
    doc = {
        "task": args.task,
        "maps": [t.name for t in tmaps],
        "grid": args.grid,
        "candidates": scored,
        **meta,
    }
    lines = [
        f"# Tuning Eq. 3.2.2 for {args.task}",
        "",
        f"Maps: {', '.join(t.name for t in tmaps)} (no evaluation map, no copy of one);",
        f"{config.robots} robot(s) a lane, laps {config.loops}; "
        "score = (minor + 10 major) / loops.",
        "",
        "| "
        + " | ".join(["band"] + keys)
        + " | score | minor | major | loops | worst minor/loop |",
        "|" + "---|" * (len(keys) + 6),
    ]
    for r in scored:
        vals = [f"{r['band']:.3f}"] + [f"{r[k]:g}" for k in keys]
        lines.append(
            f"| {' | '.join(vals)} | {r['score']} | {r['minor']} | {r['major']} | "
            f"{r['loops']:g} | {r['worst_minor_per_loop']} |"
        )
    lines += [
        "",
        f"One rollout: {meta['wall_s']} s wall, {meta['cpu_s']} s CPU on {meta['device']} "
        f"({meta['cpu_model']}); command `{meta['command']}` at {meta['git_commit']}.",
    ]
    md = "\n".join(lines) + "\n"
    out = Path(args.out)
    write_text_atomic(out / "tune.json", json.dumps(doc, indent=2) + "\n")
    write_text_atomic(out / "tune.md", md)
    print(md)
    if args.commit_results:
        name = f"duckietown_tune_{args.task}"
        write_text_atomic(RESULTS / f"{name}.json", json.dumps(doc, indent=2) + "\n")
        write_text_atomic(RESULTS / f"{name}.md", md)
    return 0


# -- the parser -----------------------------------------------------------------------------


def add_parser(subparsers) -> None:
    """Registers ``o4a duckietown {render,drive,table}``."""
    p = subparsers.add_parser("duckietown", help="Duckietown roads: render maps, drive laps")
    sub = p.add_subparsers(dest="duckietown_command", required=True)

    def common(q):
        q.add_argument("--res", default="240p", help="240p, 480p, 960p or a height (4:3)")
        q.add_argument("--seed", type=int, default=0)
        q.add_argument("--turns", default=None, help="turns at intersections, e.g. L,S,R")

    r = sub.add_parser("render", help="top view (route drawn) + camera + label map PNG")
    r.add_argument("--map", required=True, help="a map name or a map YAML path")
    common(r)
    r.add_argument("--out", required=True, help="PNG path")
    r.add_argument("--lane", default=None, help="outer / inner, or route / reverse")
    r.add_argument("--progress", type=float, default=0.5, help="route position, tiles")
    r.add_argument("--lens", default="pinhole", choices=("pinhole", "duckiebot"))
    r.add_argument("--realistic", action="store_true", help="textures, lights, distractors")
    r.add_argument("--pixels-per-tile", type=int, default=48)
    r.add_argument("--cull", type=int, default=0, help="nearest geoms per type (0: all)")
    r.set_defaults(func=render_command)

    def driving(q):
        common(q)
        q.add_argument("--robots", type=int, default=2, help="start poses per lane")
        q.add_argument("--outer-loops", type=int, default=2, help="laps on the first lane")
        q.add_argument("--inner-loops", type=int, default=3, help="laps on the second lane")
        q.add_argument("--speed", type=float, default=0.25, help="forward speed, m/s")
        q.add_argument("--dt", type=float, default=0.05, help="control period, s")
        q.add_argument("--steering", default=DEFAULT_STEERING, choices=sorted(STEERING))
        q.add_argument("--steps", type=int, default=None, help="control periods (default: laps)")
        q.add_argument("--out", required=True, help="directory for results.json")

    d = sub.add_parser("drive", help="closed-loop laps, infraction table")
    d.add_argument("--map", required=True, action="append", help="map name or YAML (repeatable)")
    driving(d)
    d.add_argument("--controller", required=True, choices=CONTROLLERS)
    d.add_argument("--task", default="lane_following", choices=TASKS)
    d.add_argument("--lens", default="pinhole", choices=("pinhole", "duckiebot"))
    d.add_argument("--realistic", action="store_true", help="realistic images")
    d.add_argument("--gamma", type=float, default=None, help="override the steering gain")
    d.set_defaults(func=drive_command)

    t = sub.add_parser("table", help="every row of a preset in one vmapped rollout")
    t.add_argument("--preset", required=True, choices=("main", "all_maps"))
    driving(t)
    t.add_argument("--hsv-res", default="480p", help="the HSV baseline's input (thesis: 480p)")
    t.add_argument("--maps", nargs="*", default=None, help="all_maps: these instead of all")
    t.add_argument("--controllers", default="oracle,hsv", help="main: oracle and / or hsv")
    t.add_argument("--images", default="flat,realistic", help="main: flat and / or realistic")
    t.add_argument("--commit-results", action="store_true", help="also write experiments/results")
    t.set_defaults(func=table_command)

    u = sub.add_parser("tune", help="grid search of Eq. 3.2.2 on the tuning maps, one rollout")
    u.add_argument("--task", default="lane_following", choices=TASKS)
    driving(u)
    u.add_argument("--grid", nargs="+", required=True, help="NAME=v1,v2 ... (SteeringConfig)")
    u.add_argument("--maps", nargs="*", default=None, help="tuning maps (default: TUNE_MAPS)")
    u.add_argument("--commit-results", action="store_true", help="also write experiments/results")
    u.set_defaults(func=tune_command)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="o4a")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
