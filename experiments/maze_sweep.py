"""Schedule sweep for the maze: how few training steps keep SR >= 0.99 and SPL >= 0.95?

For each seed, the local stage (h, f-dagger) is trained once and extended: the run for the k-th
local-step count starts from the (k-1)-th run's local checkpoint (``fit`` resumes and continues, and
a resumed run draws exactly the batches of an uninterrupted one), then builds its own graphs,
trains f and p+ for the given steps and navigates the test mazes. Each row is one (seed, local,
dynamics, geodesic) schedule. Stage times are those of the extension, so the fresh-run time of a
schedule is measured separately (``o4a maze --preset fast``).

    python -m experiments.maze_sweep --preset paper --seeds 0 1 --local 2000 4000 8000 \\
        --dynamics 4000 --geodesic 2000 --out runs/maze_sweep
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
from pathlib import Path

from experiments import configs
from experiments import maze as maze_exp
from experiments.provenance import device_name, git_commit
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from o4a_jax.train import FitConfig
from sims.maze import layout


def schedule(exp: configs.MazeExperiment, local: int, dynamics: int, geodesic: int, chunk: int):
    """The experiment with these step counts (evaluation and checkpoints at the end only)."""
    for n in (local, dynamics, geodesic):
        if n % chunk:
            raise ValueError(f"step counts must be multiples of --chunk {chunk}, got {n}")
    o4a = dataclasses.replace(
        exp.o4a,
        local_fit=FitConfig(local, chunk, local, local),
        dynamics_fit=FitConfig(dynamics, chunk, dynamics, dynamics),
        geodesic_fit=FitConfig(geodesic, chunk, 0, geodesic),
    )
    return dataclasses.replace(exp, o4a=o4a)


def _extend_from(previous: Path | None, out: Path) -> None:
    """Seeds ``out`` with ``previous``'s local checkpoint and data, so its local stage resumes."""
    if previous is None or (out / "checkpoints" / "local").exists():
        return
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    shutil.copytree(previous / "checkpoints" / "local", out / "checkpoints" / "local")
    shutil.copytree(previous / "data", out / "data", dirs_exist_ok=True)


def _line(name: str, rows: list[dict], timings: dict) -> str:
    sr = " ".join(f"{r['sr']:.3f}" for r in rows)
    spl = " ".join(f"{r['spl']:.3f}" for r in rows)
    stages = ", ".join(f"{k} {v:.1f}" for k, v in timings.items())
    return f"{name}: SR {sr} SPL {spl} (worst SR {min(r['sr'] for r in rows):.3f}; {stages})"


def _table(rows: list[dict]) -> str:
    lines = [
        "| schedule | maze | SR | SPL | local s | dynamics s | geodesic s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t = r["timings_s"]
        lines.append(
            f"| {r['schedule']} | {r['maze']} | {r['sr']:.3f} | {r['spl']:.3f} | "
            f"{t['local_s']:.1f} | {t['dynamics_s']:.1f} | {t['geodesic_s']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", choices=sorted(configs.MAZE_PRESETS), default="paper")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--local", type=int, nargs="+", required=True, help="increasing step counts")
    p.add_argument("--dynamics", type=int, nargs="+", required=True)
    p.add_argument("--geodesic", type=int, nargs="+", required=True)
    p.add_argument("--chunk", type=int, default=500)
    p.add_argument("--episodes", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("runs/maze_sweep"))
    args = p.parse_args(argv)
    if sorted(args.local) != args.local:
        raise SystemExit("--local must be increasing (each run extends the previous one)")
    base = configs.MAZE_PRESETS[args.preset]()
    if args.episodes:
        base = dataclasses.replace(base, episodes=args.episodes)
    split = layout.official_split()
    layouts = maze_exp.load_layouts(split["train"], split["val"], split["test"])
    record = {
        "command": "python -m experiments.maze_sweep " + " ".join(argv or []),
        "preset": args.preset,
        "device": device_name(),
        "git_commit": git_commit(),
        "rows": [],
    }
    for seed in args.seeds:
        previous = None
        for local in args.local:
            for dyn in args.dynamics:
                for geo in args.geodesic:
                    name = f"seed{seed}_l{local}_d{dyn}_g{geo}"
                    out = args.out / name
                    _extend_from(previous, out)
                    exp = schedule(base, local, dyn, geo, args.chunk)
                    exp = dataclasses.replace(exp, seed=seed)
                    rows, extra = maze_exp.run_seed(exp, layouts, out, show_progress=False)
                    print(_line(name, rows, extra["timings_s"]), flush=True)
                    for r in rows:
                        r.pop("graph", None)
                        r.update(schedule=name, local=local, dynamics=dyn, geodesic=geo)
                        r["timings_s"] = extra["timings_s"]
                    record["rows"] += rows
                    write_json_atomic(args.out / "sweep.json", record)
            previous = args.out / f"seed{seed}_l{local}_d{args.dynamics[-1]}_g{args.geodesic[-1]}"
    write_text_atomic(args.out / "sweep.md", _table(record["rows"]))
    print(_table(record["rows"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
