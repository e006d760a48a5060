"""The ``o4a indoor`` commands: look at a scene, write its MJCF, generate exploration data.

o4a indoor render --scene apartment_3 --out apartment_3.png [--mjcf apartment_3.xml]
o4a indoor render --scene ../shared/data/floorplans/brsu_c069/map.yaml --out brsu.png
o4a indoor explore --scene office_1 --out data/office_1 --trajectories 60 --steps 500
"""

from __future__ import annotations

import argparse
import time


def _scene(args):
    from sims.indoor import SceneConfig, load_scene

    config = SceneConfig() if args.wall_decor is None else SceneConfig(wall_decor=args.wall_decor)
    return load_scene(args.scene, resolution=args.map_resolution, seed=args.seed, config=config)


def _add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scene",
        required=True,
        help="apartment_<seed>, office_<seed>, a map_server .yaml or a text grid .txt",
    )
    p.add_argument(
        "--map-resolution",
        type=float,
        default=0.1,
        help="cell size for map files, metres (default 0.1)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the pose / data / appearance")
    p.add_argument(
        "--wall-decor",
        type=float,
        default=None,
        help="wall features per metre of wall (default: SceneConfig's; 0: plain walls)",
    )
    p.add_argument("--res", type=int, default=96, help="camera image size, pixels (default 96)")


def render_command(args) -> int:
    """Writes the top-down map with the robot and its two camera views as a PNG."""
    import jax
    import numpy as np

    from sims.indoor import (
        IndoorConfig,
        Start,
        compose,
        make_indoor,
        save_png,
        top_down,
        write_mjcf,
    )
    from sims.render import RenderConfig

    scene = _scene(args)
    config = IndoorConfig(image=RenderConfig(args.res, args.res, max_dist=60.0), goal_pool=1)
    world, params = make_indoor(scene, config)
    state = jax.jit(world.reset)(jax.random.key(args.seed), params)
    if args.pose is not None:
        pose = jax.numpy.asarray(args.pose, jax.numpy.float32)
        state = jax.jit(world.reset_to)(Start(pose=pose, goal=state.goal), params)
    views = np.asarray(jax.jit(world.observe)(state, params))
    pose = np.asarray(world.pose(state, params))
    image = compose(
        top_down(scene, pose=pose, pixels_per_cell=args.map_scale),
        views,
        view_scale=max(1, 256 // args.res),
    )
    save_png(args.out, image)
    print(
        f"{scene.name}: {scene.plan.shape[1]}x{scene.plan.shape[0]} cells of "
        f"{scene.plan.resolution:.3g} m, free {scene.plan.free_area():.1f} m^2, "
        f"{len(scene.boxes)} boxes, {len(scene.cylinders)} cylinders; robot at "
        f"({pose[0]:.2f}, {pose[1]:.2f}, {np.degrees(pose[2]):.0f} deg) -> {args.out}"
    )
    if args.mjcf:
        write_mjcf(args.mjcf, scene, config.robot)
        print(f"MJCF -> {args.mjcf} (python -m mujoco.viewer --mjcf={args.mjcf})")
    return 0


def explore_command(args) -> int:
    """Generates exploration data on the device and writes a dataset folder."""
    import jax

    from sims.indoor import ExploreConfig, IndoorConfig, explore, make_indoor, write_exploration
    from sims.render import RenderConfig

    scene = _scene(args)
    world, params = make_indoor(
        scene, IndoorConfig(image=RenderConfig(args.res, args.res, max_dist=60.0))
    )
    config = ExploreConfig(
        num_trajectories=args.trajectories,
        steps=args.steps,
        policy=args.policy,
        noise=args.noise,
        batch=args.batch,
        val_fraction=args.val_fraction,
    )
    t0 = time.perf_counter()
    ds = explore(jax.random.key(args.seed), world, params, config, (scene.name,))
    elapsed = time.perf_counter() - t0
    path = write_exploration(args.out, ds, world, params, config, seed=args.seed)
    print(
        f"{scene.name}: {len(ds)} samples ({config.num_trajectories} x {config.steps}) in "
        f"{elapsed:.1f} s -> {path}"
    )
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Registers ``indoor`` with its ``render`` and ``explore`` sub-commands."""
    parser = subparsers.add_parser(
        "indoor", help="the MJX indoor world", description=__doc__.split("\n")[0]
    )
    _add_commands(parser)
    return parser


def _add_commands(parser: argparse.ArgumentParser) -> None:
    """The ``render`` and ``explore`` sub-commands, under ``o4a indoor`` or this module's main."""
    sub = parser.add_subparsers(dest="indoor_command", required=True)

    render = sub.add_parser("render", help="PNG of a scene: map, robot, camera views")
    _add_scene_args(render)
    render.add_argument("--out", required=True, help="PNG file to write")
    render.add_argument(
        "--pose",
        type=float,
        nargs=3,
        metavar=("X", "Y", "YAW"),
        help="robot pose in metres and radians (default: a random free pose)",
    )
    render.add_argument("--map-scale", type=int, default=3, help="map pixels per cell")
    render.add_argument("--mjcf", help="also write the scene's MJCF here")
    render.set_defaults(func=render_command)

    exp = sub.add_parser("explore", help="exploration data in the o4a-jax dataset format")
    _add_scene_args(exp)
    exp.add_argument("--out", required=True, help="dataset folder to write (replaced)")
    exp.add_argument("--trajectories", type=int, default=60)
    exp.add_argument("--steps", type=int, default=500)
    exp.add_argument("--policy", choices=("goal", "random"), default="goal")
    exp.add_argument("--noise", type=float, default=0.1, help="random-action probability")
    exp.add_argument("--batch", type=int, default=16, help="trajectories per device call")
    exp.add_argument("--val-fraction", type=float, default=0.1)
    exp.set_defaults(func=explore_command)


def main(argv=None) -> int:
    """``python -m experiments.indoor render|explore ...`` (the same as ``o4a indoor ...``)."""
    parser = argparse.ArgumentParser(prog="o4a indoor", description=__doc__.split("\n")[0])
    _add_commands(parser)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
