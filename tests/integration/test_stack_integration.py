"""A sampler stack (simulator + PID as real processes) over loopback Zenoh."""
import time

import numpy as np
import pytest
import zenoh

from shared import codec, keys
from shared.codec import Kind
from shared.stack_client import StackClient
from lab.harness import StatsWatch
from shared.ur5 import dh
from lab.harness import start_stack

pytestmark = pytest.mark.integration
Q_A = np.array([0.5, -1.2, 2.0, -1.0, 0.3, 0.2])


def _settled(client, after_seq, ticks=400):
    """Wait past the teleport and then for `ticks` more ticks of standstill."""
    first = client.wait_state(timeout_s=30, predicate=lambda m: m.seq > after_seq and m["status"][:, 0].min() >= 1)
    return client.wait_state(timeout_s=30, predicate=lambda m: m.seq > first.seq + ticks and np.abs(m["qd"]).max() < 1e-3)


def test_lockstep_reaches_posture_with_static_torque(services, session):
    start_stack(services, session, "lk", "--arms", "2")
    c = StackClient(session, "lk")
    start = c.wait_state(timeout_s=30)
    payload = np.array([[0.0, 0, 0, 0.05], [3.0, 0.0, 0.02, 0.06]])
    c.payload(payload)
    c.wait_state(timeout_s=30, predicate=lambda m: m["status"][1, 1] == 3.0)
    q = np.vstack([Q_A, Q_A + [0.3, 0.2, -0.3, 0.2, 0.1, 0.0]])
    c.teleport(q)
    m = _settled(c, start.seq)
    np.testing.assert_allclose(m["q"], q, atol=1e-4)
    exact = c.static_torque(q, payload)
    np.testing.assert_allclose(exact, dh.static_torque(q, payload[:, 0], payload[:, 1:]), atol=1e-6)
    np.testing.assert_allclose(m["tau"][:, 1:5], exact[:, 1:5], atol=0.05)
    # The PID holds a new target too (a drive instead of a teleport).
    c.target(q + 0.05)
    m = c.wait_state(timeout_s=30, predicate=lambda m: np.abs(m["q"] - (q + 0.05)).max() < 1e-4 and np.abs(m["qd"]).max() < 1e-3)
    assert m.seq > 0


def test_realtime_clock_tracks_wall_clock(services, session):
    start_stack(services, session, "rt", "--clock-mode", "realtime")
    watch = StatsWatch(session, keys.sim_stats("rt"))
    c = StackClient(session, "rt")
    first = c.wait_state(timeout_s=30)
    t0 = time.monotonic()
    # Run a few seconds of wall time, then compare the simulator's clock with it.
    last = c.wait_state(timeout_s=30, predicate=lambda m: time.monotonic() - t0 > 3.0)
    wall = time.monotonic() - t0
    sim = last.sim_time_s - first.sim_time_s
    # Never ahead of the wall clock; behind it only where the machine cannot keep up (beside
    # `lab.hog` 2.2 s in 3 s), and then the simulator says so: it slips, it never skips.
    assert sim < 1.02 * wall + 0.01, (sim, wall)
    stats = watch.wait(lambda s: s["tick"] > 1000, timeout_s=60)
    if sim < 0.85 * wall:
        stats = watch.wait(lambda s: s["missed_deadlines"] > 0 and s["overload_events"] > 0, timeout_s=10)
    else:
        assert not stats["braked"], stats
    assert stats["clock_mode"] == "realtime"
    assert stats["latency_p50_us"] is not None


def _garbage(kind: Kind, n: int, rng) -> list[bytes]:
    """Malformed messages of every sort, none of which a service may act on."""
    ws = codec.widths(kind)
    good = codec.encode(kind, 1, 0.0, *[np.zeros((1, w)) for w in ws])
    out = []
    for i in range(n):
        r = i % 5
        if r == 0:
            out.append(rng.integers(0, 256, rng.integers(0, 120), dtype=np.uint8).tobytes())
        elif r == 1:
            out.append(good[: len(good) - 1 - i % 8])
        elif r == 2:
            out.append(good[:2] + bytes([7]) + good[3:])  # wrong schema version
        elif r == 3 and kind != Kind.STATIC_REQUEST:
            out.append(codec.encode(kind, 1, 0.0, *[np.zeros((2, w)) for w in ws]))  # wrong K
        elif r == 3:
            out.append(good[:3] + bytes([Kind.TORQUE]) + good[4:])  # wrong kind
        else:
            out.append(good[:24] + np.full(len(good[24:]) // 8, np.inf).tobytes())
    return out


def test_garbage_on_every_key_is_counted_and_ignored(services, session):
    sim, pid = start_stack(services, session, "gb")
    sim_stats = StatsWatch(session, keys.sim_stats("gb"))
    pid_stats = StatsWatch(session, keys.pid_stats("gb"))
    c = StackClient(session, "gb")
    c.teleport(Q_A[None])
    before = _settled(c, -1, ticks=200)
    rng = np.random.default_rng(0)
    n = 1000
    ports = {keys.pid_torque("gb"): Kind.TORQUE, keys.sim_teleport("gb"): Kind.TELEPORT,
             keys.sim_payload("gb"): Kind.PAYLOAD, keys.sim_wrench("gb"): Kind.WRENCH,
             keys.pid_target("gb"): Kind.TARGET, keys.sim_state("gb"): Kind.STATE}
    for key, kind in ports.items():
        pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        for raw in _garbage(kind, n, rng):
            pub.put(raw)
        pub.undeclare()
    errors = 0
    for raw in _garbage(Kind.STATIC_REQUEST, n, rng):
        for reply in session.get(keys.sim_static_torque("gb"), payload=raw, timeout=5.0):
            errors += reply.ok is None
    assert errors == n
    s = sim_stats.wait(lambda s: s["rejected_total"] >= 5 * n, timeout_s=60)
    assert s["rejected"] == {"torque": n, "teleport": n, "payload": n, "wrench": n, "static_torque": n}
    p = pid_stats.wait(lambda s: s["rejected_total"] >= 2 * n, timeout_s=60)
    assert p["rejected"] == {"target": n, "state": n}
    assert sim.alive() and pid.alive()
    # Still running, acting on none of it: same posture, no teleport, no payload, no push.
    after = c.wait_state(timeout_s=30, predicate=lambda m: m.seq > before.seq + 200)
    np.testing.assert_allclose(after["q"], before["q"], atol=1e-4)  # still settling by ~1e-6
    np.testing.assert_array_equal(after["status"], before["status"])
    assert s["teleports"] == 1 and s["payload_changes"] == 0 and s["wrench_changes"] == 0


def test_commands_take_effect_at_the_tick_they_name(services, session):
    """A TELEPORT, a PAYLOAD and a TARGET whose header seq names a later tick apply exactly there."""
    start_stack(services, session, "tb")
    sim_stats = StatsWatch(session, keys.sim_stats("tb"))
    c = StackClient(session, "tb", keep_states=True)
    now = c.wait_state(timeout_s=30)
    # Far enough ahead that the commands reach the simulator before that tick even on loaded cores
    # (a lockstep stack runs thousands of ticks a second); checked below on its stats.
    at = now.seq + 5000
    c.payload(np.array([[1.5, 0.0, 0.0, 0.05]]), seq=at)
    c.teleport(Q_A[None], seq=at)
    c.target((Q_A + 0.02)[None], seq=at + 200)
    c.wait_state(timeout_s=60, predicate=lambda m: m.seq > at + 600)
    # both simulator commands came before their tick and waited for it (none was late)
    assert sim_stats.wait(lambda s: s["seq"] > at, timeout_s=30)["scheduled_commands"] == 2
    states = []
    while not c.kept.empty():
        states.append(codec.decode(c.kept.get()))
    by_seq = {m.seq: m for m in states}
    assert at - 1 in by_seq and at in by_seq and at + 199 in by_seq
    assert by_seq[at - 1]["status"][0, 0] == 0 and by_seq[at]["status"][0, 0] == 1      # the epoch: teleported at `at`
    np.testing.assert_array_equal(by_seq[at]["q"][0], Q_A)
    assert by_seq[at - 1]["status"][0, 1] == 0.0 and by_seq[at]["status"][0, 1] == 1.5   # the payload too
    # The target applies at the PID's state at + 200: the arm moves towards it only from then on.
    moving = [m.seq for m in states if m.seq > at + 1 and np.abs(m["q"][0] - Q_A).max() > 5e-3]
    assert moving and min(moving) > at + 200
