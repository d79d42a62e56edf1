"""The real-time overload policy (services/sim/main.py): the simulation slips, it never skips.

An overloaded loop (more arms than one control period of wall time can step) runs slower than the
wall clock; every state is still one control period after the previous one, and the overload is
reported. Beside a CPU hog on both cores a one-arm stack keeps running and holding its posture, and
what it reports is what its states show. A slow controller is waited for (command_wait_s): the
loop slips rather than step on an older command."""
import queue
import threading
import time

import numpy as np
import pytest
import zenoh

from lab.harness import StatsWatch, Tap, start_stack
from shared import codec, keys
from shared.codec import Kind
from shared.stack_client import StackClient, wait_alive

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
    # The simulator's own slip: it does not wait for the PID (a 1024-arm command is slow too).
    start_stack(services, session, sid, "--clock-mode", "realtime", "--arms", "1024", "--overload-factor", "0.95",
                "--command-wait-s", "0")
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


class SlowController:
    """The test as the arm's controller, answering every state delay_s after it came (a PID on a
    loaded machine): the command of a state is the static torque of the upright arm."""

    def __init__(self, session, sid, delay_s, tau):
        self.delay_s, self.tau = delay_s, tau
        self.states = queue.SimpleQueue()
        self.stop = threading.Event()
        self.pub = session.declare_publisher(keys.pid_torque(sid), congestion_control=zenoh.CongestionControl.BLOCK)
        self.sub = session.declare_subscriber(keys.sim_state(sid), lambda s: self.states.put(s.payload.to_bytes()))
        self.thread = threading.Thread(target=self._answer, daemon=True)
        self.thread.start()

    def _answer(self):
        while not self.stop.is_set():
            try:
                raw = self.states.get(timeout=0.1)
            except queue.Empty:
                continue
            while True:         # the freshest state only, as the PID does
                try:
                    raw = self.states.get_nowait()
                except queue.Empty:
                    break
            msg = codec.decode(raw, Kind.STATE)
            time.sleep(self.delay_s)
            self.pub.put(codec.encode(Kind.TORQUE, msg.seq, msg.sim_time_s, self.tau))

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        self.sub.undeclare()
        self.pub.undeclare()


@pytest.mark.parametrize("wait_s", [0.05, 0.0])
def test_a_slow_controller_is_waited_for_or_held(services, session, wait_s):
    sid = f"slow{int(wait_s * 1e3)}"
    services("services.sim", "--sampler-id", sid, "--clock-mode", "realtime", "--command-wait-s", str(wait_s),
             name=f"sim-{sid}")
    wait_alive(session, keys.alive(sid, "sim"), 120)
    c = StackClient(session, sid)
    first = c.wait_state(timeout_s=30)
    tau = c.static_torque(first["q"], np.array([[0.0, 0.0, 0.0, 0.05]]))
    ctl = SlowController(session, sid, 0.006, tau)      # 3 control periods per answer
    try:
        watch = StatsWatch(session, keys.sim_stats(sid))
        s1 = watch.wait(lambda s: s["waited_commands"] + s["late_commands"] > 100, timeout_s=60)
        s2 = watch.wait(lambda s: s["tick"] > s1["tick"] + 300, timeout_s=60)
    finally:
        ctl.close()
    ticks = s2["tick"] - s1["tick"]
    late = (s2["late_commands"] - s1["late_commands"]) / ticks
    waited = (s2["waited_commands"] - s1["waited_commands"]) / ticks
    if wait_s:
        # Every tick steps on the command of its own state: the loop slips to the controller's pace
        # (one answer per >= 6 ms: at most a third of real time), the loop's delay stays one tick.
        assert late < 0.05 and waited > 0.9 and s2["realtime_factor"] < 0.4
    else:
        # Zero-order hold: the simulator keeps its pace (the wall clock, where the machine allows)
        # and most ticks step on the command of an older state.
        assert late > 0.5 and waited == 0
