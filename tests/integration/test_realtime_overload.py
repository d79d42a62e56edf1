"""The real-time overload policy (services/sim/main.py): the simulation slips, it never skips.

An overloaded loop (more arms than one control period of wall time can step) runs slower than the
wall clock; every state is still one control period after the previous one, and the overload is
reported. Beside a CPU hog on both cores a one-arm stack keeps running and holding its posture, and
what it reports is what its states show."""
import time

import numpy as np
import pytest

from lab.harness import StatsWatch, Tap, start_stack
from shared import keys
from shared.codec import Kind
from shared.stack_client import StackClient

pytestmark = pytest.mark.integration
PERIOD_S = 0.002
Q_A = np.array([0.5, -1.2, 2.0, -1.0, 0.3, 0.2])


def _contiguous(states):
    seq = np.array([m.seq for m in states])
    t = np.array([m.sim_time_s for m in states])
    return seq, t


def test_an_overloaded_loop_slips_and_says_so(services, session):
    sid = "ovl"
    # 1024 arms: one tick of physics and messages takes far longer than the 2 ms period on this machine
    # (512 arms took 3.3 ms a tick, and once fitted in 2 ms on a quiet run: not enough margin).
    start_stack(services, session, sid, "--clock-mode", "realtime", "--arms", "1024", "--overload-factor", "0.95")
    watch = StatsWatch(session, keys.sim_stats(sid))
    stats = watch.wait(lambda s: s["overloaded"] is True, timeout_s=60)
    assert stats["realtime_factor"] < 0.95 and stats["rate_hz"] < 0.95 / PERIOD_S
    assert stats["realtime_factor"] == pytest.approx(stats["rate_hz"] * PERIOD_S)
    assert stats["missed_deadlines"] > 0 and stats["overload_events"] >= 1
    tap = Tap(session, keys.sim_state(sid))
    tap.on = True
    # Until the tap itself holds enough states (its subscription takes a moment to reach the router, and
    # the stats may be late: a seq counted from them may be past before the tap receives anything).
    deadline = time.monotonic() + 60
    while len(tap.raw) < 50:
        assert time.monotonic() < deadline, f"the tap got {len(tap.raw)} states in 60 s"
        time.sleep(0.02)
    tap.on = False
    seq, t = _contiguous(tap.decoded(Kind.STATE))
    assert len(seq) > 10
    steps = np.diff(seq)
    # Every state is the next tick (a lost sample may leave a gap of whole ticks; never a time jump
    # that is not a whole number of ticks): sim time = seq x period, no burst, no skipped physics.
    np.testing.assert_allclose(t, seq * PERIOD_S, rtol=0, atol=1e-9)
    assert (steps >= 1).all() and np.median(steps) == 1


def test_beside_a_cpu_hog_a_stack_keeps_running_and_holding(services, session):
    sid = "hog"
    services("lab.hog", "--workers", "2", name="hog")
    start_stack(services, session, sid, "--clock-mode", "realtime")
    c = StackClient(session, sid)
    c.teleport(Q_A[None])
    first = c.wait_state(timeout_s=60, predicate=lambda m: m["status"][0, 0] >= 1 and np.abs(m["qd"]).max() < 1e-3)
    watch = StatsWatch(session, keys.sim_stats(sid))
    s1 = watch.wait(lambda s: s["seq"] > first.seq + 500, timeout_s=60)
    s2 = watch.wait(lambda s: s["seq"] > s1["seq"] + 1000, timeout_s=60)
    # What the stats say is what the states show: ticks per wall second, one period each.
    last = c.wait_state(timeout_s=30)
    assert last.sim_time_s == pytest.approx(last.seq * PERIOD_S)
    assert s2["realtime_factor"] == pytest.approx(s2["rate_hz"] * PERIOD_S)
    assert s2["overloaded"] == (s2["realtime_factor"] < 0.95)
    # The arm holds its posture through it (the PID, or the brakes when it fell behind: counted).
    assert np.abs(last["q"][0] - Q_A).max() < 1e-3
    assert s2["rejected_total"] == 0
