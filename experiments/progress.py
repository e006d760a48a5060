"""The command line's view of training: a progress bar per stage and a JSONL metrics file."""

from __future__ import annotations

import json
import time
from pathlib import Path

from tqdm import tqdm

from o4a_jax.pipeline import O4AConfig


class StageProgress:
    """A ``progress_fn(step, metrics)`` that draws one tqdm bar per stage and logs JSONL lines.

    Each call appends ``{"step": ..., "time_s": ..., metrics...}`` to ``jsonl_path`` (flushed,
    so a killed run keeps its curve; ``time_s``: wall seconds since this object was made, so a
    run stopped by a time limit still tells its step rate).
    """

    def __init__(self, config: O4AConfig, jsonl_path: Path, enabled: bool = True):
        self.totals = {
            "local": config.local_fit.num_steps,
            "dynamics": config.dynamics_fit.num_steps,
            "geodesic": config.geodesic_fit.num_steps,
        }
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.bar: tqdm | None = None
        self.stage: str | None = None
        jsonl_path.parent.mkdir(parents=True, exist_ok=True)
        self.file = jsonl_path.open("a")

    def __call__(self, step: int, metrics: dict) -> None:
        elapsed = round(time.perf_counter() - self.t0, 3)
        self.file.write(json.dumps({"step": step, "time_s": elapsed, **metrics}) + "\n")
        self.file.flush()
        stage = next(iter(metrics)).split("/")[0]
        if not self.enabled or stage not in self.totals:
            return
        if stage != self.stage:
            if self.bar is not None:
                self.bar.close()
            self.bar = tqdm(total=self.totals[stage], desc=stage, initial=step, unit="step")
            self.stage = stage
        self.bar.n = step
        loss = metrics.get(f"{stage}/loss")
        if loss is not None:
            self.bar.set_postfix(loss=f"{loss:.4f}", refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.file.close()
