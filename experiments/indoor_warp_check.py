"""How near ``view_warp``'s guessed next views come to the views the simulator renders.

For the start states of every scene's test episodes (the evaluation key of seed ``--seeds``,
``--episodes`` a bin), each move's rendered next views are compared (pixel MSE, 0..255 units)
with the current views (no forward model) and with the current views warped by the move's
camera motion at each ``--depth``. Needs no trained run: the scenes, cameras and actions of the
preset are all it reads. Minutes on CPU for the quick preset.

    python -m experiments.indoor_warp_check --preset quick --depth 1 2 4 --out runs/warp_check

Writes ``OUT/warp_check.json`` and ``OUT/warp_check.md``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import configs
from experiments.indoor_o4a import bin_episodes, warp_config
from experiments.indoor_oracle import run_world, tool_record
from experiments.provenance import git_commit
from o4a_jax import view_warp
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from sims.indoor import ACTION_NAMES, STOP


def pixel_errors(world, params, starts, depths: tuple[float, ...]) -> np.ndarray:
    """(E, 1 + len(depths), A) pixel MSE of the views after each action from each start: the
    current views', then the warp's at each depth (STOP's column: zero by construction)."""
    configs_ = [warp_config(world, params, d) for d in depths]

    @jax.jit
    def one(start):
        s = world.reset_to(start, params)
        now = world.observe(s, params)
        actions = jnp.arange(len(world.action_names))
        seen = jax.vmap(lambda a: world.observe(world.physics_step(None, s, a, params), params))(
            actions
        ).astype(jnp.float32)
        guesses = [jnp.broadcast_to(now, seen.shape)] + [
            view_warp.next_views(now, c) for c in configs_
        ]
        return jnp.stack(
            [jnp.mean((g.astype(jnp.float32) - seen) ** 2, (1, 2, 3, 4)) for g in guesses]
        )

    return np.asarray(jax.lax.map(one, starts))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", choices=sorted(configs.INDOOR_PRESETS), default="quick")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seeds", type=int, nargs=1, default=[0], help="the evaluation key's seed")
    p.add_argument("--episodes", type=int, default=16, help="starts per bin per scene")
    p.add_argument("--depth", type=float, nargs="+", default=[2.0], help="assumed depths, m")
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    exp = configs.INDOOR_PRESETS[args.preset]()
    _, _, names, world, params = run_world(exp)
    k_eval = jax.random.split(jax.random.key(args.seeds[0]), 3)[2]  # as indoor_nav_sweep
    rows = []
    for scene, name in enumerate(names):
        starts = [
            s for _, s, _, _ in bin_episodes(world, params, exp, scene, k_eval, args.episodes)
        ]
        starts = jax.tree.map(lambda *x: jnp.concatenate(x), *starts)
        err = pixel_errors(world, params, starts, tuple(args.depth)).mean(0)  # (1 + D, A)
        for a, action in enumerate(ACTION_NAMES):
            if a == STOP:
                continue
            row = {"scene": name, "action": action, "starts": int(len(starts.pose))}
            row["mse_current"] = float(err[0, a])
            row |= {f"mse_warp_depth_{d:g}": float(err[1 + i, a]) for i, d in enumerate(args.depth)}
            rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    record = tool_record("indoor_warp_check", argv, args, git_commit(), rows=rows)
    write_json_atomic(args.out / "warp_check.json", record)
    keys = ["mse_current"] + [f"mse_warp_depth_{d:g}" for d in args.depth]
    lines = [
        f"# view_warp against the rendered next views ({args.preset} preset)",
        "",
        f"`{record['command']}` at {record['git_commit']}, {record['device']} ({record['cpu']}).",
        "",
        "| scene | action | starts | " + " | ".join(keys) + " |",
        "|---|---|---:|" + "---:|" * len(keys),
    ]
    lines += [
        f"| {r['scene']} | {r['action']} | {r['starts']} | "
        + " | ".join(f"{r[k]:.1f}" for k in keys)
        + " |"
        for r in rows
    ]
    write_text_atomic(args.out / "warp_check.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
