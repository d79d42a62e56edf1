"""Fuzzing: malformed messages on every key a service subscribes to or answers (benchmarks/fuzz_services.py).

Default run: AHL_FUZZ_COUNT (1000) messages per key; the full 10,000 per key:
    python -m benchmarks.fuzz_services --count 10000
The codec itself is property-tested in-process with hypothesis (cheap, and it shrinks failures).
"""
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks.fuzz_services import PID_PORTS, SIM_PORTS, blast, fuzz_collector, query_garbage
from shared import codec, keys
from shared.codec import CodecError, Kind
from shared.stack_client import StackClient, wait_alive
from shared.stats_watch import StatsWatch

COUNT = int(os.environ.get("AHL_FUZZ_COUNT", "1000"))
SEED = int(os.environ.get("AHL_FUZZ_SEED", "7"))
Q_A = np.array([[0.5, -1.2, 2.0, -1.0, 0.3, 0.2]])


# --- in-process: the decoder never raises anything but CodecError, never returns a bad message ---
def _check_decoded(m: codec.Message) -> None:
    names, width = codec.FIELDS[m.kind]
    assert 1 <= m.arms <= codec.MAX_ARMS and np.isfinite(m.sim_time_s)
    for n in names:
        a = m[n]
        assert a.shape == (m.arms, width) and not np.isinf(a).any()
        nan = np.isnan(a)
        if m.kind in codec.NAN_ROWS_ALLOWED:
            assert (nan.all(axis=1) | ~nan.any(axis=1)).all()
        else:
            assert not nan.any()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=400), st.sampled_from(list(Kind) + [None]), st.sampled_from([None, 1, 2]))
def test_decoder_on_random_bytes(raw, kind, arms):
    try:
        m = codec.decode(raw, kind, arms)
    except CodecError:
        return
    _check_decoded(m)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(list(Kind)), st.integers(1, 3), st.data())
def test_decoder_on_mutated_valid_messages(kind, arms, data):
    names, width = codec.FIELDS[kind]
    floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
    fields = [np.array(data.draw(st.lists(floats, min_size=arms * width, max_size=arms * width))).reshape(arms, width)
              for _ in names]
    raw = bytearray(codec.encode(kind, 1, 0.0, *fields))
    for _ in range(data.draw(st.integers(0, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw) + 8))
    raw = bytes(raw[:cut]) + bytes(max(0, cut - len(raw)))
    try:
        m = codec.decode(raw, kind, arms)
    except CodecError:
        return
    _check_decoded(m)


# --- the services, as processes -------------------------------------------------------------------
@pytest.mark.integration
def test_sim_and_pid_reject_every_malformed_message(services, session):
    sid = "fz"
    sim = services("services.sim", "--sampler-id", sid, "--log-level", "ERROR", name="sim")
    pid = services("services.pid", "--sampler-id", sid, "--log-level", "ERROR", name="pid")
    wait_alive(session, keys.alive(sid, "sim"))
    wait_alive(session, keys.alive(sid, "pid"))
    sim_stats = StatsWatch(session, keys.sim_stats(sid))
    pid_stats = StatsWatch(session, keys.pid_stats(sid))
    c = StackClient(session, sid)
    c.teleport(Q_A)
    first = c.wait_state(timeout_s=30, predicate=lambda m: m["status"][0, 0] >= 1)
    before = c.wait_state(timeout_s=30, predicate=lambda m: m.seq > first.seq + 200 and np.abs(m["qd"]).max() < 1e-3)
    for i, (port, (key, kind)) in enumerate({**SIM_PORTS, **PID_PORTS}.items()):
        blast(session, key(sid), kind, 1, COUNT, SEED + i)
    errors = query_garbage(session, keys.sim_static_torque(sid), COUNT, SEED + 10)
    assert errors == COUNT
    s = sim_stats.wait(lambda s: s["rejected_total"] >= 5 * COUNT, timeout_s=120)
    p = pid_stats.wait(lambda s: s["rejected_total"] >= 2 * COUNT, timeout_s=120)
    print(f"fuzz: {COUNT} malformed messages per key; sim rejected {s['rejected']}, PID rejected {p['rejected']}")
    assert s["rejected"] == {"torque": COUNT, "teleport": COUNT, "payload": COUNT, "wrench": COUNT, "static_torque": COUNT}
    assert p["rejected"] == {"state": COUNT, "target": COUNT}
    assert sim.alive() and pid.alive()
    # Acted on none: same posture and status, the one teleport of the set-up, nothing else applied.
    after = c.wait_state(timeout_s=30, predicate=lambda m: m.seq > before.seq + 200)
    np.testing.assert_allclose(after["q"], before["q"], atol=1e-4)
    np.testing.assert_array_equal(after["status"], before["status"])
    assert (s["teleports"], s["payload_changes"], s["wrench_changes"], s["static_queries"]) == (1, 0, 0, 0)
    assert np.isfinite(after["tau"]).all() and after.seq > before.seq


@pytest.mark.integration
def test_collector_rejects_every_malformed_state(services, session, tmp_path):
    sid = "fzc"
    token = session.liveliness().declare_token(keys.alive(sid, "sim"))  # a fake sampler it will join
    actions, queries = [], []
    subs = [session.declare_subscriber(k(sid), lambda s: actions.append(str(s.key_expr)))
            for k in (keys.sim_teleport, keys.sim_payload, keys.pid_target, keys.sim_wrench)]
    qbl = session.declare_queryable(keys.sim_static_torque(sid), lambda q: queries.append(q.key_expr))
    progress = StatsWatch(session, keys.collector_progress())
    col = services("services.collector", "--dataset-dir", str(tmp_path / "ds"), "--generator", "uniform",
                   "--count", "10", "--progress-period-s", "0.05", "--log-level", "ERROR", name="collector")
    progress.wait(lambda p: sid in p["per_sampler"], timeout_s=30)
    rejected = fuzz_collector(session, progress, sid, COUNT, SEED + 20)
    final = progress.wait(lambda p: p["rejected_total"] >= COUNT)
    print(f"fuzz: collector rejected {rejected} of {COUNT} malformed states")
    assert rejected == COUNT and final["rejected_total"] == COUNT
    assert col.alive() and not actions and not queries and final["done"] == 0
    token.undeclare()
    qbl.undeclare()
    for s in subs:
        s.undeclare()
