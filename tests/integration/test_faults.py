"""Faults: kill -9 each kind of service during a run; the behaviour of docs/architecture.md
("Safety behaviour") holds."""
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from lab.datacheck import check
from shared import codec, keys
from shared.dataset import read_dataset
from lab.harness import ServiceProcess, free_port, wait_port
from shared.stack_client import StackClient, wait_alive
from lab.harness import StatsWatch
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config
from lab.harness import start_stack

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]
Q_A = np.array([[0.5, -1.2, 2.0, -1.0, 0.3, 0.2]])


def test_pid_killed_in_realtime_brakes_and_alarms(services, session):
    sid = "frt"
    sim, pid = start_stack(services, session, sid, "--clock-mode", "realtime")
    watch = StatsWatch(session, keys.sim_stats(sid))
    c = StackClient(session, sid)
    c.teleport(Q_A)
    c.wait_state(timeout_s=20, predicate=lambda m: m["status"][0, 0] >= 1 and np.abs(m["qd"]).max() < 1e-2)
    # baseline published now, brakes off (a loaded PID can be late enough for a short brake)
    before = watch.wait(lambda s: s["tick"] > 500 and not s["braked"], timeout_s=30, fresh=True)
    pid.kill9()
    # published after the kill: not a short brake of before it
    braked = watch.wait(lambda s: s["braked"] and s["brake_events"] > before["brake_events"], timeout_s=30, fresh=True)
    # Brakes: posture frozen, velocity zero, while no command comes.
    m1 = c.wait_state(timeout_s=30, after_seq=braked["seq"], predicate=lambda m: codec.braked(m["status"]).all())
    m2 = c.wait_state(timeout_s=30, after_seq=m1.seq + 100)
    np.testing.assert_array_equal(m2["q"], m1["q"])
    assert np.abs(m2["qd"]).max() == 0.0
    assert "brakes hold the arms" in sim.output()
    # The controller comes back: brakes released, the arm held where it was.
    services("services.pid", "--sampler-id", sid, name=f"pid2-{sid}")
    released = watch.wait(lambda s: not s["braked"] and s["tick"] > braked["tick"] + 200, timeout_s=60)
    assert released["brake_events"] >= braked["brake_events"]
    m3 = c.wait_state(timeout_s=30, after_seq=released["seq"] + 200)   # 200 ticks after the release
    np.testing.assert_allclose(m3["q"], Q_A, atol=1e-2)


def test_pid_killed_in_lockstep_holds_the_tick(services, session):
    sid = "flk"
    sim, pid = start_stack(services, session, sid, "--lockstep-timeout-s", "0.2")
    watch = StatsWatch(session, keys.sim_stats(sid))
    c = StackClient(session, sid)
    c.wait_state(timeout_s=30, after_seq=100)
    # republished also counts the start-up (PID not up yet) and a loaded PID's late answers: baseline now
    r0 = watch.wait(fresh=True, timeout_s=30)["republished"]
    pid.kill9()
    s1 = watch.wait(lambda s: s["republished"] >= r0 + 2, timeout_s=30, fresh=True)   # published after the kill
    s2 = watch.wait(lambda s: s["republished"] >= s1["republished"] + 3, timeout_s=30)
    # No torque, no step: the same state is offered again and simulated time stands still.
    assert s2["tick"] == s1["tick"] and s2["sim_time_s"] == s1["sim_time_s"] and sim.alive()
    services("services.pid", "--sampler-id", sid, name=f"pid2-{sid}")
    watch.wait(lambda s: s["tick"] > s2["tick"] + 100, timeout_s=60)


def test_sim_killed_pid_goes_stale_and_stops_commanding(services, session):
    sid = "fsm"
    sim, pid = start_stack(services, session, sid)
    watch = StatsWatch(session, keys.pid_stats(sid))
    torques = []
    sub = session.declare_subscriber(keys.pid_torque(sid), lambda s: torques.append(time.monotonic()))
    watch.wait(lambda s: s["states"] > 100 and not s["stale"])
    sim.kill9()
    t_kill = time.monotonic()
    # published after the kill (a loaded simulator can be late enough for a short stale spell before it)
    stale = watch.wait(lambda s: s["stale"], timeout_s=30, fresh=True)
    n = len(torques)
    quiet = watch.wait(lambda s: s["wall_s"] > stale["wall_s"] + 1.0, timeout_s=30)  # one more stats period
    assert len(torques) == n, "the PID kept commanding a dead simulator"
    assert torques and torques[-1] - t_kill < 0.5 and quiet["stale"] and pid.alive()
    assert "sending no torque" in pid.output()
    sub.undeclare()


def test_collector_killed_resumes_without_loss_or_duplicates(services, session, tmp_path):
    start_stack(services, session, "fcl", "--arms", "8")
    out = tmp_path / "ds"
    progress = StatsWatch(session, keys.collector_progress())
    args = ("--dataset-dir", str(out), "--generator", "uniform", "--count", "160", "--progress-period-s", "0.2",
            "--shard-rows", "32", "--log-level", "WARNING")
    col = services("services.collector", *args, name="collector")
    # killed once shards are on disk (rows received but not yet written are lost and collected again)
    written = progress.wait(lambda p: p["written"] >= 64, timeout_s=120)["written"]
    col.kill9()
    partial = read_dataset(out, columns=["posture_id"])["posture_id"]
    assert written <= len(partial) < 160
    col2 = services("services.collector", *args, "--log-level", "INFO", name="collector2")
    assert col2.proc.wait(120) == 0, col2.output()[-2000:]
    assert "resuming" in col2.output()
    ids = read_dataset(out, columns=["posture_id"])["posture_id"]
    np.testing.assert_array_equal(np.sort(ids), np.arange(160))
    assert check(out)["ok"]


def test_router_killed_peers_keep_working_and_a_new_router_is_joined(tmp_path):
    """On one machine the hub is on no data path (docs/architecture.md): peers keep their direct
    links when it dies; a restarted hub lets newcomers find them again."""
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    procs = [ServiceProcess("services.router", "--listen", hub, log_dir=tmp_path, name="router")]
    try:
        wait_port(port)
        procs.append(ServiceProcess("services.sim", "--connect", hub, "--sampler-id", "frr", "--arms", "8", log_dir=tmp_path))
        procs.append(ServiceProcess("services.pid", "--connect", hub, "--sampler-id", "frr", log_dir=tmp_path))
        out = tmp_path / "ds"
        with zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[hub])) as s:
            wait_alive(s, keys.alive("frr", "sim"))
            wait_alive(s, keys.alive("frr", "pid"))
            progress = StatsWatch(s, keys.collector_progress())
            col = ServiceProcess("services.collector", "--connect", hub, "--dataset-dir", out, "--generator", "uniform",
                                 "--count", "120", "--progress-period-s", "0.2", log_dir=tmp_path, name="collector")
            procs.append(col)
            before = progress.wait(lambda p: p["done"] > 24, timeout_s=120)
            procs[0].kill9()
            t_kill = time.monotonic()
            after = progress.wait(lambda p: p["done"] > before["done"] + 24, timeout_s=60)
            print(f"router killed: +24 samples {time.monotonic() - t_kill:.1f} s later")
            assert after["losses"] == 0  # nobody noticed
        assert col.proc.wait(120) == 0, col.output()[-2000:]
        assert check(out)["ok"] and check(out)["rows"] == 120
        print(f"collection complete {time.monotonic() - t_kill:.1f} s after the kill")
        procs.append(ServiceProcess("services.router", "--listen", hub, log_dir=tmp_path, name="router2"))
        wait_port(port)
        with zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[hub])) as s:
            wait_alive(s, keys.alive("frr", "sim"), timeout_s=30)
            StackClient(s, "frr").wait_state(timeout_s=20)
            print(f"found again through the new router {time.monotonic() - t_kill:.1f} s after the kill")
    finally:
        for p in reversed(procs):
            p.stop()


def test_a_shutdown_that_hangs_still_ends_the_process(tmp_path):
    # A service whose Zenoh close never returns: the watchdog writes every thread's stack, logs the
    # hang and ends the process (status 0: the service's work had ended).
    script = ("import logging, threading, time\n"
              "from shared.service import shutdown_watchdog\n"
              "logging.basicConfig()\n"
              "shutdown_watchdog(logging.getLogger('svc'), 'svc', timeout_s=0.3)\n"
              "threading.Event().wait()\n")
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert p.returncode == 0 and time.monotonic() - t0 < 25
    assert "shutdown did not finish in 0 s" in p.stderr and "Thread" in p.stderr and "in <module>" in p.stderr
