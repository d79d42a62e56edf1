"""Fuzzing: malformed messages on every key a service subscribes to or answers (lab/attacks.py).

Default run: AHL_FUZZ_COUNT (1000) messages per key; the long run, 10,000 per key:
    python -m benchmarks.fuzz_services --count 10000
The codec itself is property-tested in-process (tests/unit/test_codec_fuzz.py).
"""
import json
import os

import numpy as np
import pytest

from lab.fixtures import ideal_robot
from lab.attacks import PID_PORTS, SIM_PORTS, blast, fuzz_collector, query_garbage
from shared import keys
from shared.stack_client import StackClient, wait_alive
from lab.harness import StatsWatch

COUNT = int(os.environ.get("AHL_FUZZ_COUNT", "1000"))
SEED = int(os.environ.get("AHL_FUZZ_SEED", "7"))
Q_A = np.array([[0.5, -1.2, 2.0, -1.0, 0.3, 0.2]])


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
    # a state 200 ticks after the stats that counted every malformed message (and after before)
    after = c.wait_state(timeout_s=30, after_seq=max(before.seq, s["seq"]) + 200)
    np.testing.assert_allclose(after["q"], before["q"], atol=1e-4)
    np.testing.assert_array_equal(after["status"], before["status"])
    assert (s["teleports"], s["payload_changes"], s["wrench_changes"], s["static_queries"]) == (1, 0, 0, 0)
    assert np.isfinite(after["tau"]).all() and after.seq > before.seq


@pytest.mark.integration
def test_collector_rejects_every_malformed_state(services, session, tmp_path):
    sid = "fzc"
    token = session.liveliness().declare_token(keys.sampler_alive(sid))  # a fake sampler it will join
    actions, queries = [], []
    subs = [session.declare_subscriber(k(sid), lambda s: actions.append(str(s.key_expr)))
            for k in (keys.sim_teleport, keys.sim_payload, keys.pid_target, keys.sim_wrench)]
    assigned = []
    subs.append(session.declare_subscriber(keys.sampler_assign(sid), lambda s: assigned.append(s.payload.to_bytes())))
    qbl = session.declare_queryable(keys.sim_static_torque(sid), lambda q: queries.append(q.key_expr))
    robot = json.dumps(ideal_robot()).encode()
    robot_qbl = session.declare_queryable(keys.sim_robot(sid), lambda q: q.reply(q.key_expr, robot))
    jobs = []

    def on_job(q):
        job = json.loads(q.payload.to_bytes())
        jobs.append(job)
        q.reply(q.key_expr, json.dumps({"token": job["token"], "arms": 1, "capacity": 1, "control_period_s": 0.002}).encode())
    job_qbl = session.declare_queryable(keys.sampler_job(sid), on_job)
    progress = StatsWatch(session, keys.collector_progress())
    col = services("services.collector", "--dataset-dir", str(tmp_path / "ds"), "--generator", "uniform",
                   "--count", "10", "--progress-period-s", "0.05", "--log-level", "ERROR", name="collector")
    progress.wait(lambda p: sid in p["per_sampler"], timeout_s=30)
    # Signed with the job's key, as the sampler that took the job: the collector's decoder gets them.
    rejected = fuzz_collector(session, progress, sid, COUNT, SEED + 20, samples_key=bytes.fromhex(jobs[0]["samples_key"]))
    final = progress.wait(lambda p: p["rejected_total"] >= COUNT)
    print(f"fuzz: collector rejected {rejected} of {COUNT} malformed states")
    assert rejected == COUNT and final["rejected_total"] == COUNT
    assert col.alive() and not actions and not queries and final["done"] == 0
    assert len(jobs) == 1 and len(assigned) == 1          # one posture handed out, never answered
    token.undeclare()
    for q in (qbl, robot_qbl, job_qbl):
        q.undeclare()
    for s in subs:
        s.undeclare()
