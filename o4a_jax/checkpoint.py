"""Orbax checkpoints for long runs (save every N steps, resume from the latest, config beside
it), atomic JSON / text writes, and parameter files: safetensors shards small enough to travel."""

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
import jax.numpy as jnp
import numpy as np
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


# ---------------------------------------------------------------------------------------------
# Parameter files: flat names, safetensors shards of at most 16 MiB (what a device call can
# carry back one file at a time), read with numpy alone.

MAX_FILE_BYTES = 16 * 2**20
PARAM_DTYPES = ("float32", "bfloat16")


def _flatten(tree, prefix=""):
    out = {}
    for k, v in tree.items():
        name = f"{prefix}{k}"
        out.update(_flatten(v, name + "/") if isinstance(v, dict) else {name: np.asarray(v)})
    return out


def _unflatten(flat):
    tree: dict = {}
    for name, v in flat.items():
        *path, leaf = name.split("/")
        node = tree
        for p in path:
            node = node.setdefault(p, {})
        node[leaf] = jnp.asarray(v, jnp.float32)
    return tree


def save_params(prefix: Path, tree, dtype: str = "float32") -> list[Path]:
    """Writes the nested dict ``tree`` as ``prefix-000.safetensors``, ``prefix-001...`` (each at
    most 16 MiB, each written atomically; earlier shards of ``prefix`` are removed), every
    array stored as ``dtype`` ("float32" or "bfloat16": half the bytes). Returns the paths."""
    import ml_dtypes

    from o4a_jax.nets.vit_weights import write_safetensors

    if dtype not in PARAM_DTYPES:
        raise ValueError(f"parameter files are {PARAM_DTYPES}, got dtype {dtype!r}")
    as_dtype = ml_dtypes.bfloat16 if dtype == "bfloat16" else np.float32
    flat = {k: v.astype(as_dtype) for k, v in _flatten(tree).items()}
    shards, current, size = [], {}, 0
    for name, v in flat.items():
        if current and size + v.nbytes > MAX_FILE_BYTES - 2**16:
            shards.append(current)
            current, size = {}, 0
        current[name] = v
        size += v.nbytes
    shards.append(current)
    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    for old in prefix.parent.glob(prefix.name + "-*.safetensors"):
        old.unlink()
    paths = []
    for i, shard in enumerate(shards):
        path = prefix.parent / f"{prefix.name}-{i:03d}.safetensors"
        tmp = path.with_suffix(".tmp")
        write_safetensors(tmp, shard)
        tmp.replace(path)
        paths.append(path)
    return paths


def load_params(prefix: Path):
    """The nested dict :func:`save_params` wrote under ``prefix``, every array float32.

    Raises:
      FileNotFoundError: no ``prefix-*.safetensors`` file.
    """
    from o4a_jax.nets.vit_weights import read_safetensors

    prefix = Path(prefix)
    paths = sorted(prefix.parent.glob(prefix.name + "-*.safetensors"))
    if not paths:
        raise FileNotFoundError(f"no parameter files {prefix}-*.safetensors")
    flat = {}
    for p in paths:
        flat.update(read_safetensors(p))
    return _unflatten(flat)


def has_params(prefix: Path) -> bool:
    """Whether :func:`save_params` wrote shards under ``prefix``."""
    prefix = Path(prefix)
    return any(prefix.parent.glob(prefix.name + "-*.safetensors"))
