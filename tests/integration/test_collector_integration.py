"""The collector with real sampler stacks over loopback Zenoh: completeness under failures."""
import numpy as np
import pytest

from lab.datacheck import check
from shared import keys
from shared.dataset import get_tau, get_tau_static, read_dataset
from shared.stack_client import wait_alive
from lab.harness import StatsWatch

pytestmark = pytest.mark.integration
SMALL = ("--values-per-joint", "3")  # 3^6 = 729 postures


def _stacks(services, session, ids, arms=8):
    procs = {}
    for sid in ids:
        procs[sid] = (services("services.sim", "--sampler-id", sid, "--arms", str(arms), name=f"sim-{sid}"),
                      services("services.pid", "--sampler-id", sid, name=f"pid-{sid}"))
    for sid in ids:
        wait_alive(session, keys.alive(sid, "sim"))
        wait_alive(session, keys.alive(sid, "pid"))
    return procs


def _collector(services, out, *extra):
    return services("services.collector", "--dataset-dir", str(out), *SMALL, "--progress-period-s", "0.2",
                    "--shard-rows", "64", *extra, name="collector")


def _wait_exit(proc, timeout_s=240):
    proc.proc.wait(timeout_s)
    return proc.proc.returncode


def test_two_samplers_make_a_complete_dataset(services, session, tmp_path):
    _stacks(services, session, ["a", "b"])
    out = tmp_path / "ds"
    col = _collector(services, out, "--preset", "fixed_3kg", "--min-samplers", "2")
    assert _wait_exit(col) == 0, col.output()[-2000:]
    report = check(out)
    assert report["ok"], report["problems"]
    # Every posture is recorded; the few slow ones (3 s timeout at 3 kg) are kept and flagged.
    assert report["rows"] == 729 and report["settled"] >= 0.98 * 729, report
    data = read_dataset(out)
    assert set(data["sampler"]) == {"a", "b"}
    assert (data["payload_kg"] == 3.0).all()
    settled = data["settled"]
    err = np.abs(get_tau(data) - get_tau_static(data))[settled][:, 1:5]
    assert err.max() < 0.05, err.max(axis=0)


def test_sampler_killed_mid_run_loses_nothing(services, session, tmp_path):
    procs = _stacks(services, session, ["a", "b"])
    out = tmp_path / "ds"
    progress = StatsWatch(session, keys.collector_progress())
    col = _collector(services, out, "--preset", "random_0_5kg", "--min-samplers", "2")
    before = progress.wait(lambda p: p["done"] > 150 and p["per_sampler"].get("b", 0) > 20, timeout_s=120)
    for p in procs["b"]:
        p.kill9()
    # Its in-flight postures go back to the queue as soon as its liveliness token vanishes.
    lost = progress.wait(lambda p: p["losses"] == 1, timeout_s=2.0)
    assert lost["requeued"] > 0 and "b" not in lost["per_sampler"]
    assert _wait_exit(col) == 0, col.output()[-2000:]
    report = check(out)
    assert report["ok"], report["problems"]
    assert report["rows"] == 729
    assert before["done"] < 729


def test_collector_killed_and_resumed_gives_the_same_ids(services, session, tmp_path):
    _stacks(services, session, ["a"], arms=16)
    out = tmp_path / "ds"
    progress = StatsWatch(session, keys.collector_progress())
    col = _collector(services, out, "--preset", "fixed_0kg")
    progress.wait(lambda p: p["done"] > 200, timeout_s=120)
    col.kill9()
    partial = read_dataset(out, columns=["posture_id"])["posture_id"]
    assert 0 < len(partial) < 729
    col2 = _collector(services, out, "--preset", "fixed_0kg")
    assert _wait_exit(col2) == 0, col2.output()[-2000:]
    assert "resuming" in col2.output()
    ids = read_dataset(out, columns=["posture_id"])["posture_id"]
    np.testing.assert_array_equal(ids, np.arange(729))  # sorted, complete, no duplicates
    assert check(out)["ok"]
