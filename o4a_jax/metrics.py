"""Navigation metrics: per-episode records reduced to SR, SSR, SPL, soft SPL, CFT, DTG.

Definitions (thesis Eq. 4.3.1; Anderson et al. 2018 as habitat-lab implements them):
- success S_i: the agent called STOP inside the goal region;
- soft success: the agent was inside the goal region at some step (STOP or not);
- SPL = mean_i S_i * l_i / max(p_i, l_i), l_i the shortest-path length, p_i the path taken;
  an episode that starts at the goal (l_i = 0) and stops without moving scores 1;
- soft SPL = mean_i max(0, 1 - d_T / d_0) * l_i / max(p_i, l_i);
- CFT = the fraction of episodes without a collision; DTG = the mean final geodesic distance.
"""

from __future__ import annotations

import jax
import numpy as np
from flax import struct

_TOL = 1e-4
# grid geodesic oracles (the indoor world's 16-neighbour fields) overestimate lengths by <= 3%
_GEODESIC_RTOL = 0.05


@struct.dataclass
class EpisodeRecord:
    """What one episode leaves behind (leading axes: episodes)."""

    success: jax.Array  # () bool, STOP called inside the goal region
    soft_success: jax.Array  # () bool, inside the goal region at some step
    path_length: jax.Array  # () float32, p: the length of the path taken
    shortest: jax.Array  # () float32, l: the shortest-path length start -> goal
    final_distance: jax.Array  # () float32, d_T: geodesic distance to the goal at the end
    collisions: jax.Array  # () int32
    steps: jax.Array  # () int32, actions taken, STOP included
    stopped: jax.Array  # () bool, the agent called STOP before the step cap


def path_efficiency(shortest: np.ndarray, path: np.ndarray) -> np.ndarray:
    """l / max(p, l), with 0 / 0 = 1 (start at the goal, no move)."""
    denom = np.maximum(path, shortest)
    return np.where(denom > 0, shortest / np.where(denom > 0, denom, 1.0), 1.0)


def summarize(record: EpisodeRecord) -> dict[str, float]:
    """Reduces a batch of episodes to the thesis's metrics.

    Raises:
      ValueError: for impossible records: a successful episode whose path plus final
        distance falls short of the geodesic (by more than 5%, the slack of grid oracles),
        negative lengths, or non-finite values.
    """
    r = jax.tree.map(np.asarray, record)
    n = int(np.size(r.success))
    if n == 0:
        raise ValueError("no episode to summarise")
    shortest = r.shortest.astype(np.float64).reshape(-1)
    path = r.path_length.astype(np.float64).reshape(-1)
    success = r.success.astype(bool).reshape(-1)
    for name, v in (("shortest", shortest), ("path_length", path)):
        if not np.isfinite(v).all():
            raise ValueError(f"{name} holds non-finite values (an unreachable goal?)")
        if (v < 0).any():
            raise ValueError(f"{name} holds negative values")
    # a success region of some radius lets the path end short of the goal, by the final
    # distance at most (triangle inequality); grid geodesics may overestimate by a few percent
    final = r.final_distance.astype(np.float64).reshape(-1)
    short = success & (path + final < shortest * (1 - _GEODESIC_RTOL) - _TOL)
    if short.any():
        i = int(np.flatnonzero(short)[0])
        raise ValueError(
            f"episode {i} succeeded with a path of {path[i]} shorter than the geodesic "
            f"{shortest[i]} less its final distance {final[i]}: impossible, so the oracle or "
            "the path bookkeeping is wrong"
        )
    eff = path_efficiency(shortest, path)
    d0 = np.maximum(shortest, 1e-9)
    progress = np.clip(1.0 - r.final_distance.reshape(-1) / d0, 0.0, 1.0)
    progress = np.where(shortest > 0, progress, 1.0)
    return {
        "episodes": n,
        "sr": float(success.mean()),
        "ssr": float(r.soft_success.reshape(-1).mean()),
        "spl": float((success * eff).mean()),
        "soft_spl": float((progress * eff).mean()),
        "cft": float((r.collisions.reshape(-1) == 0).mean()),
        "dtg": float(np.mean(r.final_distance)),
        "mean_steps": float(np.mean(r.steps)),
        "stop_rate": float(np.mean(r.stopped)),
    }
