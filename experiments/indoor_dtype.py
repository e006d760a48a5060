"""What storing f and p+ in bfloat16 (``O4AConfig.handoff_dtype``) costs Algorithm 1's moves.

The paper preset rounds every network to bfloat16 as it is trained, so that its export (what
the eval stage carries to a fresh device) is half the bytes. For an exported float32 run in
``--out`` (``o4a indoor-nav ... --stage heads`` or ``all``, same preset and ``--set``), this
encodes the seed's exploration views with h, draws ``--pairs`` (state, goal) code pairs a scene
and compares the attractor's choice, argmin over the moves of p+(f(x, a), x_goal), with f and p+
as trained and rounded to bfloat16 (h is left as it is: the hand-off rounds it before f and p+
are trained, so its rounding is part of what they fit). No rollout: a minute on CPU.

    python -m experiments.indoor_dtype --preset quick --out runs/indoor_quick --seeds 0

Writes ``--out/dtype.{json,md}``: per scene the share of pairs whose move is the same, the median
change of P against the median gap between the two best moves' P.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import configs
from experiments.indoor_o4a import group_by_world, load_model, load_scenes, scene_inputs
from experiments.provenance import cpu_model, device_name, git_commit
from o4a_jax import pipeline
from o4a_jax.checkpoint import write_json_atomic, write_text_atomic
from o4a_jax.navigate import O4AParams
from sims.indoor import explore, make_indoor


def move_agreement(model: pipeline.O4AModel, scene: str, codes: np.ndarray, pairs: int, rng):
    """The attractor's move with f and p+ as trained against rounded to bfloat16."""
    agent = model.agent()  # the attractor alone counts: the visited buffer starts empty
    i, j = rng.integers(0, len(codes), pairs), rng.integers(0, len(codes), pairs)
    moves = np.arange(model.num_actions) != agent.stop_action

    def potentials(dynamics, geodesic):
        params = O4AParams(backbone=model.backbone, dynamics=dynamics, geodesic=geodesic)

        def one(x, x_goal):
            goal = jnp.zeros(model.obs_shape, jnp.uint8)  # replaced: the goal is a code here
            state = agent.init(params, goal, None).replace(x_goal=x_goal)
            return agent.candidate_potentials(params, state, x)

        return np.asarray(jax.jit(jax.vmap(one))(codes[i], codes[j]))[:, moves]

    p32 = potentials(model.dynamics, model.geodesic[scene])
    to_bf16 = functools.partial(pipeline.round_to, "bfloat16")  # what the paper preset does
    p16 = potentials(to_bf16(model.dynamics), to_bf16(model.geodesic[scene]))
    top2 = np.sort(p32, axis=1)[:, :2]
    return {
        "scene": scene,
        "pairs": pairs,
        "move_agreement": float((p32.argmin(1) == p16.argmin(1)).mean()),
        "median_abs_change": float(np.median(np.abs(p32 - p16))),
        "median_move_gap": float(np.median(top2[:, 1] - top2[:, 0])),
        "median_potential": float(np.median(p32)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="quick", choices=sorted(configs.INDOOR_PRESETS))
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seeds", type=int, default=0)
    parser.add_argument("--pairs", type=int, default=4000)
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE")
    args = parser.parse_args(argv)
    exp = configs.INDOOR_PRESETS[args.preset]()
    for item in args.set:
        exp = configs.override(exp, item)
    seed = args.seeds
    scenes, _ = load_scenes(list(exp.scenes), [], exp.map_resolution, seed, exp.scene)
    names = [s.name for s in scenes]
    world, params = make_indoor(scenes, exp.world)
    k_data, _, _ = jax.random.split(jax.random.key(seed), 3)  # run_seed's data key
    dataset = group_by_world(explore(k_data, world, params, exp.explore, tuple(names)))
    model = load_model(args.out / f"seed_{seed}" / "model", exp.o4a, names, scene_inputs(exp.scene))
    backbone = model.networks()[0]
    rng = np.random.default_rng(seed)
    rows = []
    for w, name in enumerate(names):
        obs = np.asarray(dataset.obs)[np.asarray(dataset.world) == w]
        codes = pipeline.encode(backbone, model.backbone, obs, exp.o4a.encode_batch)
        rows.append(move_agreement(model, name, codes, args.pairs, rng))
        print(json.dumps(rows[-1]), flush=True)
    words = sys.argv[1:] if argv is None else argv
    record = {
        "command": "python -m experiments.indoor_dtype " + " ".join(words),
        "rows": rows,
        "device": device_name(),
        "cpu": cpu_model(),
        "git_commit": git_commit(),
    }
    write_json_atomic(args.out / "dtype.json", record)
    lines = [
        "| scene | pairs | same move | median abs change of P | median gap of the 2 best moves |",
        "|---|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {r['scene']} | {r['pairs']} | {r['move_agreement']:.4f} | "
        f"{r['median_abs_change']:.4f} | {r['median_move_gap']:.3f} |"
        for r in rows
    ]
    write_text_atomic(args.out / "dtype.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
