"""Orbax checkpoints for long runs: save every N steps, resume from the latest, config beside it."""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp


def _to_jsonable(config: Any) -> Any:
    if dataclasses.is_dataclass(config):
        return {k: _to_jsonable(v) for k, v in dataclasses.asdict(config).items()}
    if isinstance(config, dict):
        return {k: _to_jsonable(v) for k, v in config.items()}
    if isinstance(config, list | tuple):
        return [_to_jsonable(v) for v in config]
    return config


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Writes ``text`` to ``path`` through a unique temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """Writes JSON (dataclasses included) to ``path`` atomically."""
    write_text_atomic(path, json.dumps(_to_jsonable(obj), indent=1, default=str))


class Checkpointer:
    """A thin wrapper over ``orbax.checkpoint.CheckpointManager`` for one training stage.

    Args:
      directory: the stage's folder; created if missing.
      save_every: save when the step is a multiple of this (and always at the end).
      max_to_keep: how many checkpoints to keep.
      config: written as ``config.json`` beside the checkpoints, for the record.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        save_every: int = 1000,
        max_to_keep: int = 2,
        config: Any = None,
    ):
        self.directory = Path(directory).absolute()
        self.directory.mkdir(parents=True, exist_ok=True)
        self.save_every = save_every
        # Without OCDBT every array is its own file (at most one array's bytes, e.g. 9 MiB for
        # ResNet-18's largest kernel) instead of one file holding all of them: checkpoints then
        # travel back from a device whose output files are size-limited.
        self._manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
            item_handlers=ocp.StandardCheckpointHandler(use_ocdbt=False),
        )
        if config is not None:
            write_json_atomic(self.directory / "config.json", config)

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def due(self, step: int) -> bool:
        return self.save_every > 0 and step % self.save_every == 0

    def save(self, step: int, tree: Any) -> None:
        """Saves ``tree`` (a pytree of arrays) at ``step``; orbax writes atomically."""
        self._manager.save(step, args=ocp.args.StandardSave(tree), force=True)
        self._manager.wait_until_finished()

    def restore(self, target: Any, step: int | None = None) -> Any:
        """Restores into the structure (and shardings) of ``target``; latest step by default."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"{self.directory}: no checkpoint to restore")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, target)
        return self._manager.restore(step, args=ocp.args.StandardRestore(abstract))

    def close(self) -> None:
        self._manager.close()
