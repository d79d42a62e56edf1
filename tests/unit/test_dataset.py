"""shared.dataset: schema, atomic shards, reading, split, manifest, synthetic data."""
import numpy as np
import pytest

from lab.fixtures import make_synthetic_dataset
from shared import dataset as ds
from shared.ur5.dh import static_torque
from shared.workspace import uniform_postures


def _batch(ids, payload=1.0):
    n = len(ids)
    rng = np.random.default_rng(int(ids[0]) if n else 0)
    b = {"posture_id": np.asarray(ids, np.int64), "payload_kg": np.full(n, payload),
         "sampler": np.full(n, "grid", object), "settle_s": np.full(n, 3.5), "settled": np.ones(n, bool),
         "split": ds.assign_split(ids, 0), "cog_x_m": np.zeros(n), "cog_y_m": np.zeros(n),
         "cog_z_m": np.full(n, 0.05)}
    for c in ds.Q_COLUMNS + ds.TAU_COLUMNS + ds.TAU_STATIC_COLUMNS:
        b[c] = rng.standard_normal(n)
    return b


def test_columns_and_schema():
    assert ds.COLUMNS[0] == "posture_id" and len(ds.COLUMNS) == len(set(ds.COLUMNS)) == 34
    assert "tau_static6" in ds.COLUMNS and "split" in ds.COLUMNS


def test_write_read_sorted_and_temp_files_ignored(tmp_path):
    w = ds.ShardWriter(tmp_path, "grid")
    p2 = w.write(_batch(np.arange(10, 20)))
    p1 = w.write(_batch(np.arange(0, 10)))
    assert p1 != p2 and p1.name.startswith("shard-grid-") and p1.parent.name == "shards"
    (tmp_path / "shards" / ".shard-grid-x-00009.parquet.tmp").write_bytes(b"partial garbage")
    data = ds.read_dataset(tmp_path)
    np.testing.assert_array_equal(data["posture_id"], np.arange(20))
    assert ds.get_q(data).shape == (20, 6) and ds.get_tau(data).dtype == np.float64
    assert set(data["split"]) <= {"train", "test"} and data["settled"].dtype == bool
    assert list(tmp_path.joinpath("shards").glob("*.tmp")) != []  # ignored, not read


def test_write_rejects_bad_batches(tmp_path):
    w = ds.ShardWriter(tmp_path, "grid")
    b = _batch(np.arange(5))
    del b["tau3"]
    with pytest.raises(ValueError, match="tau3"):
        w.write(b)
    b = _batch(np.arange(5))
    b["q1"] = b["q1"][:3]
    with pytest.raises(ValueError, match="length"):
        w.write(b)
    b = _batch(np.arange(5))
    b["split"] = np.full(5, "val", object)
    with pytest.raises(ValueError, match="split"):
        w.write(b)
    with pytest.raises(ValueError):
        ds.ShardWriter(tmp_path, "bad name/")


def test_split_is_deterministic_balanced_and_order_free():
    ids = np.arange(20000)
    s = ds.assign_split(ids, 5)
    assert abs(np.mean(s == "train") - 0.5) < 0.02
    perm = np.random.default_rng(0).permutation(ids)
    np.testing.assert_array_equal(ds.assign_split(perm, 5), s[perm])
    assert np.mean(ds.assign_split(ids, 6) != s) > 0.4


def test_manifest_counts_and_hash(tmp_path):
    w = ds.ShardWriter(tmp_path, "uniform", split_seed=3)
    b = _batch(np.arange(8))
    del b["split"]
    w.write(b)
    m = ds.write_manifest(tmp_path, {"payload_kg": 1.0}, seed=3, code_version_str="test")
    assert m["counts"]["rows"] == 8 and m["counts"]["train"] + m["counts"]["test"] == 8
    assert ds.read_manifest(tmp_path)["schema_version"] == ds.SCHEMA_VERSION
    h1 = ds.manifest_hash(tmp_path)
    w.write(_batch(np.arange(8, 12)))
    assert ds.manifest_hash(tmp_path) != h1


def test_synthetic_dataset(tmp_path):
    q = uniform_postures(300, seed=1)
    m = make_synthetic_dataset(tmp_path, q, 3.0, 0.02, seed=4)
    assert m["config"]["synthetic"] is True and m["counts"]["rows"] == 300
    d = ds.read_dataset(tmp_path)
    np.testing.assert_allclose(ds.get_tau_static(d), static_torque(q, 3.0), atol=1e-12)
    resid = ds.get_tau(d) - ds.get_tau_static(d)
    assert 0.015 < resid.std() < 0.025
    np.testing.assert_array_equal(d["payload_kg"], 3.0)
