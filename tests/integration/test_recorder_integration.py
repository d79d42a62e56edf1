"""Recorder and replay as real processes over loopback Zenoh, read back with rerun.chunk.RrdReader."""
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from shared import codec, keys
from shared.codec import Kind
from lab.harness import StatsWatch
from shared.net import free_port
from shared.stack_client import wait_alive
from shared.zenoh_cli import zenoh_config

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]


class Procs:
    def __init__(self, tmp: Path):
        self.tmp, self.procs = tmp, []

    def start(self, name: str, *args: str) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "w")
        p = subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                             env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.procs.append((name, p))
        return p

    def stop(self, p: subprocess.Popen, timeout_s: float = 20.0) -> int:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
        return p.wait(timeout_s)

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def close(self):
        for _name, p in reversed(self.procs):
            if p.poll() is None:
                p.kill()
                p.wait(5)


@pytest.fixture
def stack(tmp_path):
    port = free_port()
    procs = Procs(tmp_path)
    endpoint = f"tcp/127.0.0.1:{port}"
    procs.start("router", "services.router", "--listen", endpoint)
    conf = zenoh_config(None, "peer", [endpoint], ["tcp/127.0.0.1:0"], True)
    conf.insert_json5("transport/shared_memory/enabled", "false")
    deadline = time.monotonic() + 20
    while True:  # the router listens once its socket accepts
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            break
        except OSError:
            assert time.monotonic() < deadline, "router did not come up"
            time.sleep(0.05)
    with zenoh.open(conf) as session:
        yield procs, endpoint, session
    procs.close()


def rrd_rows(path: Path) -> dict:
    from rerun.chunk import RrdReader

    rows = {}
    for chunk in RrdReader(str(path)).stream().filter(is_static=False):
        ep = str(chunk.entity_path)
        rows[ep] = rows.get(ep, 0) + chunk.to_record_batch().num_rows
    return rows


def static_text(path: Path, entity: str) -> dict:
    """The JSON of a static text document in a recording."""
    from rerun.chunk import RrdReader

    for chunk in RrdReader(str(path)).stream().filter(is_static=True):
        if str(chunk.entity_path) == entity:
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith("TextDocument:text") or name.endswith(":text"):
                    value = batch.column(name)[0]
                    value = value.as_py() if hasattr(value, "as_py") else value
                    return json.loads(value[0] if isinstance(value, list) else value)
    raise KeyError(f"no static text at {entity}")


def start_recorder(procs, endpoint, tmp, name="recorder", *extra):
    rrd, stats = tmp / f"{name}.rrd", tmp / f"{name}.json"
    p = procs.start(name, "services.recorder", "--connect", endpoint, "--sampler-ids", "s0",
                    "--save", str(rrd), "--stats-path", str(stats), "--flush-period-s", "0.1", *extra)
    return p, rrd, stats


def _recorded(rec_stats: dict, port: str) -> int:
    """Rows of a port of sampler s0 the recorder has written so far (its stats message)."""
    return rec_stats["samplers"].get("s0", {}).get("rows", {}).get(port, 0)


def test_recorded_rows_equal_published_messages_and_replay_republishes_them(stack, tmp_path):
    procs, endpoint, session = stack
    rec, rrd, stats_path = start_recorder(procs, endpoint, tmp_path)
    wait_alive(session, keys.alive("s0", "recorder"), 60)
    rec_watch = StatsWatch(session, keys.recorder_stats())

    # Our own count of what is published, from the same moment on.
    counts = {"state": [], "torque": []}
    subs = [session.declare_subscriber(keys.sim_state("s0"), lambda s: counts["state"].append(s.payload.to_bytes())),
            session.declare_subscriber(keys.pid_torque("s0"), lambda s: counts["torque"].append(s.payload.to_bytes()))]
    sim = procs.start("sim", "services.sim", "--connect", endpoint, "--sampler-id", "s0", "--arms", "2")
    pid = procs.start("pid", "services.pid", "--connect", endpoint, "--sampler-id", "s0")
    deadline = time.monotonic() + 120
    while len(counts["torque"]) < 1500:
        assert time.monotonic() < deadline, f"stack too slow: {len(counts['torque'])} torques"
        assert sim.poll() is None and pid.poll() is None, procs.log("sim") + procs.log("pid")
        time.sleep(0.05)
    assert procs.stop(sim) == 0
    assert procs.stop(pid) == 0
    # The publishers are gone. First the simulator's last state (the seq of its final stats, in its log)
    # has reached us, then our counts stop moving (the PID's answers to the last states).
    final_seq = json.loads(re.search(r"simulator stopped: (\{.*\})", procs.log("sim")).group(1))["seq"]
    deadline = time.monotonic() + 60
    while not counts["state"] or codec.decode(counts["state"][-1], Kind.STATE).seq != final_seq:
        assert time.monotonic() < deadline, f"the simulator's last state (seq {final_seq}) never came"
        time.sleep(0.02)
    last, still_since = None, time.monotonic()
    while time.monotonic() - still_since < 1.0:
        now = (len(counts["state"]), len(counts["torque"]))
        if now != last:
            last, still_since = now, time.monotonic()
        time.sleep(0.02)
    n_state, n_torque = len(counts["state"]), len(counts["torque"])
    # Stop the recorder once it has written (not merely received) as many rows as we counted.
    rec_watch.wait(lambda r: _recorded(r, "state") >= n_state and _recorded(r, "torque") >= n_torque, timeout_s=60)
    rec_watch.close()
    assert procs.stop(rec) == 0, procs.log("recorder")
    for s in subs:
        s.undeclare()

    rows = rrd_rows(rrd)
    assert rows["/s0/arm0/q"] == n_state and rows["/s0/arm1/status"] == n_state, (rows, n_state)
    assert rows["/s0/arm0/tau_cmd"] == n_torque and rows["/s0/arm1/tau_cmd"] == n_torque
    assert rows.get("/s0/world/a0_link2", 0) > 0 and rows.get("/s0/world/wrench", 0) > 0
    assert rows.get("/events", 0) >= 2, "sampler joins (sim, pid) are events"
    assert static_text(rrd, "/s0/robot")["profile"]["name"] == "ideal"     # the robot, with the traces
    stats = json.loads(stats_path.read_text())
    assert stats["rejected_total"] == 0

    # Replay the recording onto another sampler id; count and order what comes back.
    got = []
    sub = session.declare_subscriber(keys.sim_state("r0"), lambda s: got.append(s.payload.to_bytes()))
    tq = []
    sub2 = session.declare_subscriber(keys.pid_torque("r0"), lambda s: tq.append(s.payload.to_bytes()))
    rp = procs.start("replay", "services.recorder.replay", "--recording", str(rrd), "--sampler-id", "s0", "--as-sampler-id", "r0",
                     "--connect", endpoint, "--wait-subscriber-s", "30")
    assert rp.wait(300) == 0, procs.log("replay")
    deadline = time.monotonic() + 60
    while len(got) < n_state or len(tq) < n_torque:
        assert time.monotonic() < deadline, (len(got), n_state, len(tq), n_torque)
        time.sleep(0.05)
    sub.undeclare()
    sub2.undeclare()
    assert len(got) == n_state and len(tq) == n_torque
    replayed = [codec.decode(b, Kind.STATE) for b in got]
    original = [codec.decode(b, Kind.STATE) for b in counts["state"]]
    assert [m.seq for m in replayed] == sorted(m.seq for m in original)
    # Exact reconstruction of the fields (float64); sim time to the timeline's 1 ns resolution.
    first = {}
    for m in original:
        first.setdefault(m.seq, m)
    for m in replayed:
        o = first[m.seq]
        assert m.arms == o.arms == 2 and abs(m.sim_time_s - o.sim_time_s) < 1e-9
        assert all(np.array_equal(m[f], o[f]) for f in ("q", "qd", "tau", "status"))


def test_recorder_survives_malformed_messages_and_counts_them(stack, tmp_path):
    procs, endpoint, session = stack
    rec, rrd, stats_path = start_recorder(procs, endpoint, tmp_path, "rec_bad", "--pose-rate-hz", "0")
    wait_alive(session, keys.alive("s0", "recorder"), 60)
    rec_watch = StatsWatch(session, keys.recorder_stats())
    opts = dict(congestion_control=zenoh.CongestionControl.BLOCK)
    pubs = {fn: session.declare_publisher(fn("s0"), **opts)
            for fn in (keys.sim_state, keys.pid_torque, keys.pid_target, keys.sim_wrench, keys.sim_payload,
                       keys.sim_stats, keys.pid_stats)}
    rng = np.random.default_rng(0)
    good = codec.encode(Kind.STATE, 0, 0.0, *(np.zeros((1, 6)),) * 4)
    bads = [b"", b"AH", b"\xff" * 24, good[:-1], good + b"\0", b"ZZ" + good[2:],
            codec.encode(Kind.TORQUE, 0, 0.0, np.zeros(6))]
    fns = list(pubs)
    for i in range(1000):
        fn = fns[i % len(fns)]
        raw = bads[i % len(bads)] if fn not in (keys.sim_stats, keys.pid_stats) else rng.bytes(int(rng.integers(1, 40)))
        if fn is keys.pid_torque and raw == bads[-1]:
            raw = good  # a STATE on the torque key is malformed there too
        pubs[fn].put(raw)
    for i in range(10):
        pubs[keys.sim_state].put(codec.encode(Kind.STATE, i, 0.002 * i, *(np.zeros((1, 6)),) * 4))
    # Stop the recorder once it has handled all of it (its stats), not merely once it was sent.
    rec_watch.wait(lambda r: r["rejected_total"] >= 1000 and _recorded(r, "state") >= 10, timeout_s=60)
    rec_watch.close()
    assert rec.poll() is None, procs.log("rec_bad")
    assert procs.stop(rec) == 0, procs.log("rec_bad")
    stats = json.loads(stats_path.read_text())
    assert stats["rejected_total"] == 1000, stats
    assert rrd_rows(rrd)["/s0/arm0/q"] == 10
