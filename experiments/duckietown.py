"""The ``o4a duckietown`` commands: look at a map, drive closed-loop laps and count infractions.

o4a duckietown render --map small_loop --out small_loop.png [--res 240p] [--progress 1.5]
o4a duckietown drive --map small_loop --controller oracle --task lane_following --out runs/x
o4a duckietown drive --map loop_obstacles --controller oracle --task obstacle_avoidance \
    --out runs/y --commit-results

``drive`` writes ``DIR/results.json`` (controller, task, map, loops, minor, major, per-lane rows,
device, command, wall time) and prints the infraction table in the layout of Tables 3.2 / 3.3;
``--commit-results`` also records the run in ``experiments/results/duckietown_drive.{json,md}``
(replacing an earlier row of the same map, controller, task, resolution and device).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "duckietown_drive"
CONTROLLERS = ("oracle", "oracle_pixels", "hsv")


def _env(args):
    from sims.duckietown import DuckietownConfig, DuckietownEnv, image_size

    height, width = image_size(args.res)
    return DuckietownEnv(args.map, DuckietownConfig(height=height, width=width))


def render_command(args) -> int:
    """Writes top view | camera | label map as one PNG."""
    import jax
    import numpy as np

    from sims.duckietown import MapError, lane_pose
    from sims.duckietown.preview import compose_views, label_colours, top_view
    from sims.indoor.preview import save_png

    env = _env(args)
    try:
        pose = lane_pose(env.lanes, args.progress, float(args.direction))
    except MapError:  # maps without a single loop: the map's centre, heading east
        width, height = env.town.tmap.extent
        pose = jax.numpy.asarray([width / 2, height / 2, 0.0], jax.numpy.float32)
    state = env.world.reset_at(pose, env.params)
    frame = jax.jit(env.world.camera)(state, env.params)
    image = compose_views(
        top_view(env, state, np.asarray(pose)),
        np.asarray(frame.rgb),
        label_colours(np.asarray(frame.label)),
    )
    save_png(args.out, image)
    print(f"wrote {args.out} ({image.shape[1]}x{image.shape[0]}), pose {np.round(pose, 3)}")
    return 0


def make_controller(name: str, task: str, env, args):
    from o4a_jax.duckieformer.controller import SteeringConfig
    from o4a_jax.duckieformer.lane_filter import LaneFilterConfig
    from sims.duckietown.evaluate import hsv_controller, oracle_controller

    if name in ("oracle", "oracle_pixels"):
        steering = SteeringConfig.for_task(task, gamma=args.gamma, speed=args.speed)
        return oracle_controller(steering, patch=8 if name == "oracle" else 1)
    if name == "hsv":
        if task != "lane_following":
            raise ValueError("the hsv baseline is a lane-following stack (--task lane_following)")
        return hsv_controller(LaneFilterConfig(dt=env.duck_config.dt, speed=args.speed))
    raise ValueError(f"unknown controller {name!r} (one of {CONTROLLERS})")


def table(rows: list[dict]) -> str:
    """The infraction table, Tables 3.2 / 3.3 layout (one line per lane)."""
    lines = [
        "| map | controller | task | input | outer loop | inner loop | loops | minor | major |",
        "|---|---|---|---|:-:|:-:|---:|---:|---:|",
    ]
    for run in rows:
        for lane in run["lanes"]:
            outer, inner = ("x", "-") if lane["lane"] == "outer" else ("-", "x")
            lines.append(
                f"| {run['map']} | {run['controller']} | {run['task']} | {run['resolution']} | "
                f"{outer} | {inner} | {lane['loops']:g} | {lane['minor']} | {lane['major']} |"
            )
    return "\n".join(lines)


def drive_command(args) -> int:
    import jax

    from experiments.provenance import device_name, git_commit
    from experiments.provenance import write_text_atomic as _write_atomic
    from sims.duckietown.evaluate import DriveConfig, make_drive, num_steps, summarize

    env = _env(args)
    config = DriveConfig(
        task=args.task,
        outer_loops=args.outer_loops,
        inner_loops=args.inner_loops,
        robots=args.robots,
        speed=args.speed,
        seed=args.seed,
    )
    controller = make_controller(args.controller, args.task, env, args)
    steps = num_steps(env, config)
    print(
        f"driving {args.map} ({args.task}, {args.controller}, {env.duck_config.height}p): "
        f"{2 * args.robots} robots x {steps} steps of {env.duck_config.dt:g} s",
        flush=True,
    )
    t0 = time.perf_counter()
    counters, target, direction = jax.jit(make_drive(env, controller, config))(
        jax.random.key(args.seed)
    )
    jax.block_until_ready(counters)
    wall = time.perf_counter() - t0
    lanes = summarize(counters, target, direction, env.lanes.num_tiles)
    result = {
        "controller": args.controller,
        "task": args.task,
        "map": env.town.tmap.name,
        "loops": round(sum(r["loops"] for r in lanes), 2),
        "minor": sum(r["minor"] for r in lanes),
        "major": sum(r["major"] for r in lanes),
        "resolution": f"{env.duck_config.height}p",
        "lanes": lanes,
        "steps": steps,
        "dt_s": env.duck_config.dt,
        "speed_m_s": args.speed,
        "gamma": args.gamma if args.controller.startswith("oracle") else None,
        "device": device_name("auto"),
        "wall_s": round(wall, 1),
        "git_commit": git_commit(Path(__file__).resolve().parents[1]),
        "command": "o4a duckietown " + " ".join(sys.argv[2:] if len(sys.argv) > 2 else []),
    }
    out = Path(args.out)
    _write_atomic(out / "results.json", json.dumps(result, indent=2) + "\n")
    print(table([result]))
    print(f"wrote {out / 'results.json'} ({wall:.0f} s)")
    if args.commit_results:
        _commit(result, _write_atomic)
    return 0


def _commit(result: dict, write) -> None:
    path = RESULTS.with_suffix(".json")
    rows = json.loads(path.read_text())["rows"] if path.is_file() else []
    key = ("map", "controller", "task", "resolution", "device")
    rows = [r for r in rows if tuple(r[k] for k in key) != tuple(result[k] for k in key)]
    rows.append(result)
    rows.sort(key=lambda r: (r["task"], r["map"], r["controller"], r["resolution"]))
    write(path, json.dumps({"rows": rows}, indent=2) + "\n")
    md = [
        "# Duckietown closed-loop driving",
        "",
        "Minor infraction: a wheel reaches a white line or (lane following) the yellow line;",
        "major: leaving the road, touching an object or driving the wrong way (the robot is then",
        "put back on its lane). Outer loop = the loop's counter-clockwise lane, inner = the other.",
        "Totals over the robots of each lane (each robot drives the row's loops).",
        "",
        table(rows),
        "",
        "| map | controller | task | input | robots x loops (outer, inner) | device | wall s |",
        "|---|---|---|---|---|---|---:|",
    ]
    for r in rows:
        lanes = ", ".join(f"{x['robots']}x{x['loops_per_robot']}" for x in r["lanes"])
        md.append(
            f"| {r['map']} | {r['controller']} | {r['task']} | {r['resolution']} | {lanes} | "
            f"{r['device']} | {r['wall_s']} |"
        )
    md += ["", "Commands:", ""] + [f"    {r['command']}" for r in rows]
    write(path.with_suffix(".md"), "\n".join(md) + "\n")
    print(f"recorded in {path}")


def add_parser(subparsers) -> None:
    """Registers ``o4a duckietown {render,drive}``."""
    p = subparsers.add_parser("duckietown", help="Duckietown roads: render maps, drive laps")
    sub = p.add_subparsers(dest="duckietown_command", required=True)

    def common(q):
        q.add_argument("--map", required=True, help="a shipped map name or a map YAML path")
        q.add_argument("--res", default="240p", help="240p, 480p, 960p or a height (4:3)")
        q.add_argument("--seed", type=int, default=0)

    r = sub.add_parser("render", help="top view + camera + label map PNG")
    common(r)
    r.add_argument("--out", required=True, help="PNG path")
    r.add_argument("--progress", type=float, default=0.5, help="loop position, tiles")
    r.add_argument("--direction", type=int, choices=(1, -1), default=1, help="+1 outer lane")
    r.set_defaults(func=render_command)

    d = sub.add_parser("drive", help="closed-loop laps, infraction table")
    common(d)
    d.add_argument("--controller", required=True, choices=CONTROLLERS)
    d.add_argument(
        "--task", default="lane_following", choices=("lane_following", "obstacle_avoidance")
    )
    d.add_argument("--out", required=True, help="directory for results.json")
    d.add_argument("--robots", type=int, default=2, help="start poses per lane")
    d.add_argument("--outer-loops", type=int, default=2)
    d.add_argument("--inner-loops", type=int, default=3)
    d.add_argument("--speed", type=float, default=0.25, help="forward speed, m/s")
    d.add_argument("--gamma", type=float, default=23.0, help="potential-field gain")
    d.add_argument("--commit-results", action="store_true")
    d.set_defaults(func=drive_command)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="o4a")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
