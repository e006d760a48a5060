import json

import numpy as np
import pytest

from o4a_jax import data


def make(n=10, k=1, size=8, world_names=("a",)):
    rng = np.random.default_rng(0)
    return data.Dataset(
        obs=rng.integers(0, 255, (n, k, size, size, 3), dtype=np.uint8),
        action=rng.integers(0, 3, n).astype(np.int32),
        traj=np.repeat(np.arange(2, dtype=np.int32), n // 2),
        step=np.tile(np.arange(n // 2, dtype=np.int32), 2),
        world=np.zeros(n, np.int32),
        pose=rng.normal(size=(n, 3)).astype(np.float32),
        split=np.repeat(np.array([0, 1], np.uint8), n // 2),
        action_names=("STOP", "LEFT", "RIGHT"),
        world_names=world_names,
    )


def test_roundtrip_and_manifest(tmp_path):
    ds = make()
    path = data.save(tmp_path / "ds", ds, shard_size=3, note="x")
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["num_samples"] == 10 and len(manifest["shards"]) == 4
    assert manifest["meta"] == {"note": "x"}
    back = data.load(path)
    for name in ("obs", "action", "traj", "step", "world", "pose", "split"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
    assert back.action_names == ds.action_names
    # Shards open with numpy alone, without pickle.
    with np.load(path / "shard_00000.npz", allow_pickle=False) as z:
        assert z["obs"].shape == (3, 1, 8, 8, 3)


def test_save_replaces_atomically(tmp_path):
    data.save(tmp_path / "ds", make())
    data.save(tmp_path / "ds", make(n=4))
    assert len(data.load(tmp_path / "ds")) == 4
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no temporary folder left behind


def test_transitions():
    ds = make()
    tr = ds.transitions()
    assert tr.tolist() == [True] * 4 + [False] + [True] * 4 + [False]


def test_every_nth_step_keeps_trajectories_as_transitions():
    ds = make()  # two trajectories of steps 0-4
    kept = data.every_nth_step(ds, 2)
    assert kept.step.tolist() == [0, 1, 2, 0, 1, 2]
    np.testing.assert_array_equal(kept.obs, ds.obs[[0, 2, 4, 5, 7, 9]])
    assert kept.transitions().tolist() == [True, True, False, True, True, False]
    assert data.every_nth_step(ds, 1) is ds
    with pytest.raises(ValueError, match="stride"):
        data.every_nth_step(ds, 0)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("obs", np.zeros((10, 8, 8, 3), np.uint8), r"obs must be \(N, K, H, W, 3\)"),
        ("action", np.zeros(10, np.int64), "action must have dtype int32"),
        ("action", np.full(10, 7, np.int32), "action values must index action_names"),
        ("pose", np.zeros((9, 3), np.float32), "pose has"),
        ("world", np.ones(10, np.int32), "world values must index world_names"),
    ],
)
def test_validation_names_the_field(field, value, message):
    ds = make()
    kwargs = {f.name: getattr(ds, f.name) for f in ds.__dataclass_fields__.values()}
    kwargs[field] = value
    with pytest.raises(data.DatasetError, match=message):
        data.Dataset(**kwargs)


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no manifest.json"):
        data.load(tmp_path)
    path = data.save(tmp_path / "ds", make())
    (path / "shard_00000.npz").unlink()
    with pytest.raises(FileNotFoundError, match="shard listed in the manifest is missing"):
        data.load(path)
    (path / "manifest.json").write_text("{not json")
    with pytest.raises(data.DatasetError, match="invalid JSON"):
        data.load(path)


def test_concatenate_renumbers_worlds_and_trajectories():
    joined = data.concatenate([make(world_names=("a",)), make(world_names=("b",))])
    assert joined.world_names == ("a", "b")
    assert sorted(set(joined.traj.tolist())) == [0, 1, 2, 3]
    assert joined.world.tolist() == [0] * 10 + [1] * 10


def test_o4a_format_roundtrip(tmp_path):
    ds = make()
    data.export_o4a(ds, tmp_path / "export")
    meta = json.loads((tmp_path / "export" / "a" / "traj_1" / "meta" / "4.json").read_text())
    assert meta["done"] == 1 and set(meta) == {"time", "actions", "reward", "done", "pose"}
    back = data.import_o4a(tmp_path / "export" / "a", ds.action_names, val_fraction=0.5)
    np.testing.assert_array_equal(back.obs, ds.obs)
    np.testing.assert_array_equal(back.action, ds.action)
    np.testing.assert_allclose(back.pose, ds.pose, rtol=1e-6)
    assert back.split.tolist() == ds.split.tolist()


def test_import_authors_sample(shared_data):
    from sims.maze.env import ACTION_NAMES

    ds = data.import_o4a(shared_data / "o4a_format_sample" / "omaze_random", ACTION_NAMES)
    assert ds.obs.shape == (75, 1, 256, 256, 3)
    assert sorted(set(ds.traj.tolist())) == [0, 1, 2]
    assert ds.transitions().sum() == 72


def test_atomic_writes_keep_plain_permissions_and_leave_nothing_on_failure(tmp_path):
    import os
    import stat

    from o4a_jax.checkpoint import FILE_MODE, atomic_path, write_json_atomic

    target = tmp_path / "results.json"
    write_json_atomic(target, {"sr": 1.0})
    assert json.loads(target.read_text()) == {"sr": 1.0}
    assert stat.S_IMODE(os.stat(target).st_mode) == FILE_MODE  # not mkstemp's 0o600
    with pytest.raises(RuntimeError, match="half-written"):
        with atomic_path(target) as tmp:
            tmp.write_text('{"sr": 0.')
            raise RuntimeError("half-written")
    assert json.loads(target.read_text()) == {"sr": 1.0}
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]
