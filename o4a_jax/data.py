"""The dataset format shared by every world: observation/action trajectories on disk.

A dataset is a folder holding ``manifest.json`` and one or more ``shard_XXXXX.npz`` files. Every
shard holds the same arrays (see :class:`Dataset`) for a contiguous range of samples; the manifest
records the format version, the array shapes, the action and world names and the split names, so
the folder can be read with numpy alone (``np.load(path, allow_pickle=False)``).

Sample ``i`` is the observation recorded at ``step[i]`` of trajectory ``traj[i]`` in world
``world[i]``; ``action[i]`` is the action taken there. The transition ``i -> i + 1`` exists iff the
two samples share a trajectory and ``step[i + 1] == step[i] + 1``. ``pose`` is ground truth for
evaluation and plots only: no model may read it.

Also here: an importer and exporter for the original One-4-All folder format
(``<env>/traj_N/images/i.png`` and ``meta/i.json``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
SPLITS = ("train", "val")
_ARRAYS = {
    "obs": np.uint8,
    "action": np.int32,
    "traj": np.int32,
    "step": np.int32,
    "world": np.int32,
    "pose": np.float32,
    "split": np.uint8,
}


class DatasetError(ValueError):
    """A dataset on disk or in memory does not follow the format."""


@dataclasses.dataclass(frozen=True)
class Dataset:
    """Trajectories of observations and actions, possibly from several worlds.

    Attributes:
      obs: (N, K, H, W, 3) uint8, K cameras per sample.
      action: (N,) int32 index into ``action_names``: the action taken at this sample.
      traj: (N,) int32 trajectory id, unique over the whole dataset.
      step: (N,) int32 time step inside the trajectory.
      world: (N,) int32 index into ``world_names``.
      pose: (N, 3) float32 ground-truth (x, y, yaw) or (row, col, 0); evaluation and plots only.
      split: (N,) uint8 index into ``SPLITS`` (0 train, 1 val), constant over a trajectory.
      action_names: names of the actions, in index order.
      world_names: names of the worlds, in index order.
    """

    obs: np.ndarray
    action: np.ndarray
    traj: np.ndarray
    step: np.ndarray
    world: np.ndarray
    pose: np.ndarray
    split: np.ndarray
    action_names: tuple[str, ...]
    world_names: tuple[str, ...]

    def __post_init__(self):
        validate(self)

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def select(self, mask: np.ndarray) -> Dataset:
        """The samples where ``mask`` (N,) bool is true, in order."""
        mask = np.asarray(mask, bool)
        arrays = {name: getattr(self, name)[mask] for name in _ARRAYS}
        return Dataset(**arrays, action_names=self.action_names, world_names=self.world_names)

    def transitions(self) -> np.ndarray:
        """(N,) bool: whether sample i has a recorded successor i + 1."""
        nxt = np.zeros(len(self), bool)
        if len(self) > 1:
            nxt[:-1] = (self.traj[1:] == self.traj[:-1]) & (self.step[1:] == self.step[:-1] + 1)
        return nxt


def validate(ds: Dataset) -> None:
    """Raises DatasetError naming the first field that breaks the format."""
    n = ds.obs.shape[0] if ds.obs.ndim else -1
    if ds.obs.ndim != 5 or ds.obs.shape[-1] != 3:
        raise DatasetError(f"obs must be (N, K, H, W, 3), got shape {ds.obs.shape}")
    for name, dtype in _ARRAYS.items():
        arr = getattr(ds, name)
        if not isinstance(arr, np.ndarray):
            raise DatasetError(f"{name} must be a numpy array, got {type(arr).__name__}")
        if arr.dtype != dtype:
            raise DatasetError(f"{name} must have dtype {np.dtype(dtype)}, got {arr.dtype}")
        if arr.shape[:1] != (n,):
            raise DatasetError(f"{name} has {arr.shape[:1]} samples, obs has {n}")
    if ds.pose.shape != (n, 3):
        raise DatasetError(f"pose must be (N, 3), got {ds.pose.shape}")
    if n and (ds.action.min() < 0 or ds.action.max() >= len(ds.action_names)):
        raise DatasetError(
            f"action values must index action_names ({len(ds.action_names)} names), "
            f"got range [{ds.action.min()}, {ds.action.max()}]"
        )
    if n and (ds.world.min() < 0 or ds.world.max() >= len(ds.world_names)):
        raise DatasetError(
            f"world values must index world_names ({len(ds.world_names)} names), "
            f"got range [{ds.world.min()}, {ds.world.max()}]"
        )
    if n and ds.split.max() >= len(SPLITS):
        raise DatasetError(f"split values must be 0 (train) or 1 (val), got {ds.split.max()}")
    if not np.isfinite(ds.pose).all():
        raise DatasetError("pose holds non-finite values")


def every_nth_step(ds: Dataset, stride: int) -> Dataset:
    """The samples at every ``stride``-th step of each trajectory (steps 0, stride, ...), with
    their steps divided by ``stride``, so that consecutive kept samples of a trajectory stay
    transitions (``Dataset.transitions``); a kept sample's action is still the one recorded
    at it, not a move to the next kept sample. ``stride`` 1 returns ``ds``."""
    if stride < 1:
        raise ValueError(f"every_nth_step needs a stride >= 1, got {stride}")
    if stride == 1:
        return ds
    kept = ds.select(ds.step % stride == 0)
    return dataclasses.replace(kept, step=(kept.step // stride).astype(kept.step.dtype))


def concatenate(datasets: Sequence[Dataset]) -> Dataset:
    """Joins datasets of different worlds, renumbering worlds and trajectories."""
    if not datasets:
        raise DatasetError("concatenate needs at least one dataset")
    names = datasets[0].action_names
    obs_shape = datasets[0].obs.shape[1:]
    parts, world_names, traj_offset = [], [], 0
    for ds in datasets:
        if ds.action_names != names:
            raise DatasetError(f"action names differ: {ds.action_names} vs {names}")
        if ds.obs.shape[1:] != obs_shape:
            raise DatasetError(f"observation shapes differ: {ds.obs.shape[1:]} vs {obs_shape}")
        arrays = {name: getattr(ds, name) for name in _ARRAYS}
        arrays["world"] = (ds.world + len(world_names)).astype(np.int32)
        arrays["traj"] = (ds.traj + traj_offset).astype(np.int32)
        traj_offset = int(arrays["traj"].max()) + 1 if len(ds) else traj_offset
        world_names.extend(ds.world_names)
        parts.append(arrays)
    joined = {name: np.concatenate([p[name] for p in parts]) for name in _ARRAYS}
    return Dataset(**joined, action_names=names, world_names=tuple(world_names))


def _atomic_dir(path: Path):
    """A temporary sibling folder that replaces ``path`` on success."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))


def _commit_dir(tmp: Path, path: Path) -> None:
    if path.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
        os.replace(path, old / path.name)
        os.replace(tmp, path)
        shutil.rmtree(old)
    else:
        os.replace(tmp, path)


def save(path: str | os.PathLike, ds: Dataset, shard_size: int = 8192, **meta) -> Path:
    """Writes ``ds`` to the folder ``path`` atomically (a half-written folder never appears).

    Args:
      path: destination folder; replaced if it exists.
      ds: the dataset.
      shard_size: samples per npz shard.
      **meta: extra JSON-serialisable entries for the manifest (e.g. the generator's config).

    Returns:
      The folder's path.
    """
    validate(ds)
    path = Path(path)
    tmp = _atomic_dir(path)
    try:
        shards = []
        for k, start in enumerate(range(0, max(len(ds), 1), shard_size)):
            name = f"shard_{k:05d}.npz"
            sl = slice(start, start + shard_size)
            np.savez(tmp / name, **{n: getattr(ds, n)[sl] for n in _ARRAYS})
            shards.append({"file": name, "start": start, "count": int(len(ds.obs[sl]))})
        manifest = {
            "format": "o4a-jax-dataset",
            "format_version": FORMAT_VERSION,
            "num_samples": len(ds),
            "shapes": {n: list(getattr(ds, n).shape[1:]) for n in _ARRAYS},
            "dtypes": {n: np.dtype(t).name for n, t in _ARRAYS.items()},
            "action_names": list(ds.action_names),
            "world_names": list(ds.world_names),
            "splits": list(SPLITS),
            "shards": shards,
            "meta": meta,
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
        _commit_dir(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def load(path: str | os.PathLike) -> Dataset:
    """Reads a dataset folder written by :func:`save`, checking it against its manifest."""
    path = Path(path)
    mpath = path / "manifest.json"
    if not mpath.is_file():
        raise FileNotFoundError(f"{path}: no manifest.json, not an o4a-jax dataset folder")
    try:
        manifest = json.loads(mpath.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{mpath}: invalid JSON ({e})") from e
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{mpath}: format_version {manifest.get('format_version')!r}, "
            f"this reader knows {FORMAT_VERSION}"
        )
    parts = {n: [] for n in _ARRAYS}
    for shard in manifest["shards"]:
        spath = path / shard["file"]
        if not spath.is_file():
            raise FileNotFoundError(f"{spath}: shard listed in the manifest is missing")
        with np.load(spath, allow_pickle=False) as z:
            for n in _ARRAYS:
                if n not in z:
                    raise DatasetError(f"{spath}: array {n!r} missing")
                parts[n].append(z[n])
    arrays = {n: np.concatenate(v) for n, v in parts.items()}
    if len(arrays["obs"]) != manifest["num_samples"]:
        raise DatasetError(
            f"{path}: manifest says {manifest['num_samples']} samples, shards hold "
            f"{len(arrays['obs'])}"
        )
    return Dataset(
        **arrays,
        action_names=tuple(manifest["action_names"]),
        world_names=tuple(manifest["world_names"]),
    )


# ---------------------------------------------------------------------------------------------
# The original One-4-All folder format.


def import_o4a(
    env_dir: str | os.PathLike,
    action_names: Sequence[str],
    world_name: str | None = None,
    camera_dirs: Sequence[str] = ("images",),
    val_fraction: float = 0.0,
) -> Dataset:
    """Reads ``env_dir/traj_N/{images/i.png, meta/i.json}`` into a Dataset.

    Args:
      env_dir: folder of one environment with ``traj_*`` sub-folders.
      action_names: the names for ``actions.motion`` indices.
      world_name: name of the world (default: the folder's name).
      camera_dirs: image folders per camera inside each trajectory (the original indoor data
        uses more than one); all must hold images of the same size.
      val_fraction: the share of trajectories (the last ones) marked as validation.
    """
    from PIL import Image

    env_dir = Path(env_dir)
    trajs = sorted(
        (p for p in env_dir.glob("traj_*") if p.is_dir()), key=lambda p: int(p.name.split("_")[1])
    )
    if not trajs:
        raise FileNotFoundError(f"{env_dir}: no traj_N folders")
    n_val = int(round(val_fraction * len(trajs)))
    cols = {n: [] for n in _ARRAYS}
    for t, tdir in enumerate(trajs):
        metas = sorted((tdir / "meta").glob("*.json"), key=lambda p: int(p.stem))
        if not metas:
            raise FileNotFoundError(f"{tdir / 'meta'}: no step files")
        for mpath in metas:
            i = int(mpath.stem)
            meta = json.loads(mpath.read_text())
            try:
                motion = int(meta["actions"]["motion"])
                pose = meta["pose"]
                xy = (float(pose["x"]), float(pose["y"]), float(pose.get("orientation", 0.0)))
            except (KeyError, TypeError, ValueError) as e:
                raise DatasetError(f"{mpath}: missing or bad field ({e})") from e
            imgs = []
            for cam in camera_dirs:
                ipath = tdir / cam / f"{i}.png"
                if not ipath.is_file():
                    raise FileNotFoundError(f"{ipath}: image for step {i} missing")
                imgs.append(np.asarray(Image.open(ipath).convert("RGB")))
            cols["obs"].append(np.stack(imgs))
            cols["action"].append(motion)
            cols["traj"].append(t)
            cols["step"].append(i)
            cols["world"].append(0)
            cols["pose"].append(xy)
            cols["split"].append(1 if t >= len(trajs) - n_val else 0)
    arrays = {n: np.asarray(v, dtype=_ARRAYS[n]) for n, v in cols.items()}
    return Dataset(
        **arrays, action_names=tuple(action_names), world_names=(world_name or env_dir.name,)
    )


def export_o4a(
    ds: Dataset, out_dir: str | os.PathLike, camera_dirs: Sequence[str] = ("images",)
) -> Path:
    """Writes ``ds`` in the original One-4-All folder format, one folder per world.

    Layout: ``out_dir/<world>/traj_N/{<camera_dir>/i.png, meta/i.json}``; ``meta/i.json`` is
    ``{time, actions: {motion}, reward, done, pose: {x, y, orientation}}`` (reward 0, done on the
    last step). The folder appears atomically.
    """
    from PIL import Image

    if len(camera_dirs) != ds.obs.shape[1]:
        raise DatasetError(f"{ds.obs.shape[1]} cameras but {len(camera_dirs)} camera_dirs given")
    out_dir = Path(out_dir)
    tmp = _atomic_dir(out_dir)
    try:
        last = ~ds.transitions()
        for i in range(len(ds)):
            tdir = tmp / ds.world_names[ds.world[i]] / f"traj_{ds.traj[i]}"
            (tdir / "meta").mkdir(parents=True, exist_ok=True)
            s = int(ds.step[i])
            for k, cam in enumerate(camera_dirs):
                (tdir / cam).mkdir(exist_ok=True)
                Image.fromarray(ds.obs[i, k]).save(tdir / cam / f"{s}.png")
            x, y, yaw = (float(v) for v in ds.pose[i])
            meta = {
                "time": s,
                "actions": {"motion": int(ds.action[i])},
                "reward": 0,
                "done": int(last[i]),
                "pose": {"x": x, "y": y, "orientation": yaw},
            }
            (tdir / "meta" / f"{s}.json").write_text(json.dumps(meta))
        _commit_dir(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
