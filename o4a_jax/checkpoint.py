"""Orbax checkpoints for long runs: save every N steps, resume from the latest, config beside it."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import tempfile
from collections.abc import Iterator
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


# Permissions of a plainly created file (0o666 less the umask), read once at import: mkstemp
# makes its files 0o600, which would leave results unreadable to the rest of a group.
_UMASK = os.umask(0)
os.umask(_UMASK)
FILE_MODE = 0o666 & ~_UMASK


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix) for the block to write; on success it
    gets a plain file's permissions and replaces ``path`` in one rename, on failure it is
    removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Writes ``text`` to ``path`` through :func:`atomic_path`, flushed to disk first."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """Writes JSON (dataclasses included) to ``path`` atomically."""
    write_text_atomic(path, json.dumps(_to_jsonable(obj), indent=1, default=str))


class CheckpointMismatchError(ValueError):
    """A checkpoint whose arrays do not fit the structure it is restored into."""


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
        try:
            return self._manager.restore(step, args=ocp.args.StandardRestore(abstract))
        except ValueError as e:  # orbax: another tree structure, shape or dtype on disk
            raise CheckpointMismatchError(
                f"{self.directory}: step {step} holds another network or state than this run "
                f"builds (other layer widths, depths or code size?); train into a fresh folder "
                f"or delete this one. orbax: {e}"
            ) from e

    def close(self) -> None:
        self._manager.close()
