"""The collector with real sampler stacks over loopback Zenoh: a dataset is a pure function of its
configuration. The rows equal, bit for bit, those of the in-process reference (lab/sampling_reference.py)
whatever the number of stacks and arms, a stalled collector, a collector killed and resumed, or a
sampler killed mid-run."""
import os
import signal

import numpy as np
import pytest

from lab.datacheck import check
from lab.harness import StatsWatch
from lab.sampling_reference import sample_in_process
from services.collector.core import CollectorConfig
from services.sim.core import SimConfig
from shared import dataset as ds
from shared import keys
from shared.stack_client import wait_alive

pytestmark = pytest.mark.integration
PERIOD_S = 0.002


@pytest.fixture(scope="module")
def reference():
    """In-process rows of the two configurations used here, keyed by (preset, values per joint)."""
    out = {}
    for preset, n in (("fixed_3kg", 3), ("random_0_5kg", 3), ("fixed_1kg", 2)):
        out[(preset, n)] = sample_in_process(CollectorConfig.with_preset({"preset": preset, "values_per_joint": n}),
                                             arms=16)[0]
    # ur5 as deploy/collect.sh samples it: two-sided
    out[("ur5", "fixed_1kg", 2)] = sample_in_process(
        CollectorConfig.with_preset({"preset": "fixed_1kg", "values_per_joint": 2, "sides": 2}),
        SimConfig(profile="ur5"), arms=16)[0]
    return out


def _stacks(services, session, ids, arms=8, profile="ideal"):
    procs = {}
    for sid in ids:
        procs[sid] = (services("services.sim", "--sampler-id", sid, "--arms", str(arms), "--profile", profile, name=f"sim-{sid}"),
                      services("services.pid", "--sampler-id", sid, "--profile", profile, name=f"pid-{sid}"))
    for sid in ids:
        wait_alive(session, keys.sampler_alive(sid))
        wait_alive(session, keys.alive(sid, "pid"))
    return procs


def _collector(services, out, preset, n, *extra):
    return services("services.collector", "--dataset-dir", str(out), "--preset", preset, "--values-per-joint", str(n),
                    "--progress-period-s", "0.2", "--shard-rows", "64", *extra, name="collector")


def _wait_exit(proc, timeout_s=240):
    proc.proc.wait(timeout_s)
    return proc.proc.returncode


def assert_equal_to_reference(out, ref: dict) -> dict:
    """Every row of the dataset equals the reference's row of its posture id, bit for bit."""
    report = check(out)
    assert report["ok"], report["problems"]
    data = ds.read_dataset(out)
    assert report["rows"] == len(ref) and sorted(data["posture_id"].tolist()) == sorted(ref)
    q, tau, static, cog = ds.get_q(data), ds.get_tau(data), ds.get_tau_static(data), ds.get_cog(data)
    band = ds.get_band(data)
    for n, pid in enumerate(data["posture_id"]):
        r = ref[int(pid)]
        np.testing.assert_array_equal(q[n], r["q"])
        np.testing.assert_array_equal(tau[n], r["tau"])
        np.testing.assert_array_equal(static[n], r["tau_static"])
        np.testing.assert_array_equal(np.r_[data["payload_kg"][n], cog[n]], r["payload"])
        assert data["settle_s"][n] == r["settle_ticks"] * PERIOD_S and bool(data["settled"][n]) == r["settled"]
        assert data["approach"][n] == r["approach"]
        np.testing.assert_array_equal(band[n], np.where(r["band"] >= 0, r["band"], np.nan))
    assert ds.read_manifest(out)["content_hash"] == report["content_hash"]
    return report


def test_two_samplers_make_the_reference_dataset(services, session, tmp_path, reference):
    """Beside a CPU hog on both cores."""
    services("lab.hog", "--workers", "2", name="hog")
    _stacks(services, session, ["a", "b"])
    out = tmp_path / "ds"
    col = _collector(services, out, "fixed_3kg", 3, "--min-samplers", "2")
    assert _wait_exit(col) == 0, col.output()[-2000:]
    report = assert_equal_to_reference(out, reference[("fixed_3kg", 3)])
    assert report["settled"] == 729, report          # equilibrium decided on every tick: none missed
    data = ds.read_dataset(out)
    assert set(data["sampler"]) == {"a", "b"}
    err = np.abs(ds.get_tau(data) - ds.get_tau_static(data))[:, 1:5]
    assert err.max() < 0.05, err.max(axis=0)


@pytest.mark.parametrize("layout", [(1, 16, "ideal"), (3, 3, "ideal"), (2, 5, "ur5")])
def test_any_number_of_stacks_and_arms_gives_the_same_rows(services, session, tmp_path, reference, layout):
    """On the ur5 profile too: friction, sensing noise, encoder and command latency included."""
    n_stacks, arms, profile = layout
    ids = [f"s{i}" for i in range(n_stacks)]
    out = tmp_path / "ds"
    progress = StatsWatch(session, keys.collector_progress())
    col = _collector(services, out, "fixed_1kg", 2, "--min-samplers", str(n_stacks),
                     *(() if profile == "ideal" else ("--sides", "2")))
    for n, sid in enumerate(ids):
        _stacks(services, session, [sid], arms=arms, profile=profile)
        p = progress.wait(lambda p: p["joins"] == n + 1, timeout_s=60)
        if n + 1 < n_stacks:
            assert p["done"] == 0 and p["in_flight"] == 0, p   # --min-samplers: no work before all joined
    assert _wait_exit(col) == 0, col.output()[-2000:]
    assert_equal_to_reference(out, reference[("fixed_1kg", 2) if profile == "ideal" else (profile, "fixed_1kg", 2)])
    robot = ds.read_manifest(out)["robot"]
    assert robot["profile"]["name"] == profile, robot
    if profile != "ideal":      # two-sided: every row has its band, J1 (no gravity) wide open
        band = ds.get_band(ds.read_dataset(out))
        assert np.isfinite(band).all() and (band >= 0).all() and np.median(band[:, 0]) > 1.0, band


def test_a_stalled_collector_and_a_killed_sampler_change_no_row(services, session, tmp_path, reference):
    procs = _stacks(services, session, ["a", "b"])
    out = tmp_path / "ds"
    progress = StatsWatch(session, keys.collector_progress())
    col = _collector(services, out, "random_0_5kg", 3, "--min-samplers", "2")
    progress.wait(lambda p: p["done"] > 100, timeout_s=120)
    os.kill(col.pid, signal.SIGSTOP)           # 2 s without the collector: the stacks wait, no row changes
    try:
        progress.wait(lambda p: False, timeout_s=2.0)
    except TimeoutError:
        pass
    os.kill(col.pid, signal.SIGCONT)
    before = progress.wait(lambda p: p["done"] > 250 and p["per_sampler"].get("b", 0) > 20, timeout_s=120)
    for p in procs["b"]:
        p.kill9()
    # What b held goes back to the queue as soon as its liveliness token vanishes.
    lost = progress.wait(lambda p: p["losses"] == 1, timeout_s=30)
    assert lost["requeued"] > 0 and "b" not in lost["per_sampler"]
    assert _wait_exit(col) == 0, col.output()[-2000:]
    assert before["done"] < 729
    assert_equal_to_reference(out, reference[("random_0_5kg", 3)])


def test_collector_killed_and_resumed_gives_the_same_rows(services, session, tmp_path, reference):
    _stacks(services, session, ["a"], arms=16)
    out = tmp_path / "ds"
    progress = StatsWatch(session, keys.collector_progress())
    col = _collector(services, out, "fixed_3kg", 3)
    # killed once shards are on disk (rows received but not yet written are lost and collected again)
    written = progress.wait(lambda p: p["written"] >= 192, timeout_s=120)["written"]
    col.kill9()
    partial = ds.read_dataset(out, columns=["posture_id"])["posture_id"]
    assert written <= len(partial) < 729
    col2 = _collector(services, out, "fixed_3kg", 3)
    assert _wait_exit(col2) == 0, col2.output()[-2000:]
    assert "resuming" in col2.output()
    ids = ds.read_dataset(out, columns=["posture_id"])["posture_id"]
    np.testing.assert_array_equal(ids, np.arange(729))  # sorted, complete, no duplicates
    assert_equal_to_reference(out, reference[("fixed_3kg", 3)])
