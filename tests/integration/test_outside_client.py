"""A client written from docs/protocol.md alone, against a real stack.

It imports no project module: the keys, the message layout and the JSON fields below are typed in
from the document (sections "Messages", "Keys", "Commands: seq and time", "Queries", "Stats"), and
the stack is started as docs/deploy.md says (`deploy/ahl` with its environment variables: the hub's
port, the run directory, the profile), on a port and in a directory of the test's own.
"""
import json
import os
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

pytestmark = pytest.mark.integration

# --- from docs/protocol.md ---------------------------------------------------------------------------
HEADER = struct.Struct("<2sBBQdHH")      # magic "AH", version 2, kind, seq u64, sim time f64, K u16, 0
STATE, TELEPORT, STATIC_REQUEST, STATIC_REPLY = 1, 4, 7, 8
# the widths of each field's row (float64 per arm): a payload row is 4 wide, the rest 6
WIDTHS = {STATE: (6, 6, 6, 6), TELEPORT: (6,), STATIC_REQUEST: (6, 4), STATIC_REPLY: (6,)}
EPOCH = 0                                # STATE.status column 0: teleport epoch
SID = "oc"
Q_NEW = np.array([1.0, -1.2, 1.9, -1.5, 0.3, 0.2])        # inside Table I


def encode(kind: int, seq: int, sim_time_s: float, *fields) -> bytes:
    """Header, then each field as one block of K rows x its width float64, little-endian."""
    k = np.asarray(fields[0]).reshape(-1, WIDTHS[kind][0]).shape[0]
    body = b"".join(np.ascontiguousarray(np.asarray(f, dtype="<f8").reshape(k, w)).tobytes()
                    for f, w in zip(fields, WIDTHS[kind]))
    return HEADER.pack(b"AH", 2, kind, seq, sim_time_s, k, 0) + body


def decode(buf: bytes):
    magic, version, kind, seq, t, k, _ = HEADER.unpack_from(buf, 0)
    assert magic == b"AH" and version == 2
    assert set(WIDTHS[kind]) == {6}                     # the kinds read here: every field 6 wide
    n = len(WIDTHS[kind])
    assert len(buf) == HEADER.size + n * k * 6 * 8
    fields = np.frombuffer(buf, dtype="<f8", offset=HEADER.size).reshape(n, k, 6)
    return kind, seq, t, fields


AHL = Path(__file__).resolve().parents[2] / "deploy" / "ahl"


@pytest.fixture
def deployed(tmp_path):
    """A hub and one stack started with deploy/ahl, configured only by documented variables;
    yields the hub endpoint (tcp/127.0.0.1:AHL_HUB_PORT); everything stopped after."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "AHL_HUB_PORT": str(port), "AHL_RUN_DIR": str(tmp_path / "run"), "AHL_PROFILE": "ideal"}

    def ahl(*args):
        return subprocess.run(["bash", str(AHL), *args], env=env, capture_output=True, text=True, timeout=120)
    try:
        r = ahl("hub", "start")
        assert r.returncode == 0, r.stderr
        r = ahl("stack", "start", SID)
        assert r.returncode == 0, r.stderr
        yield f"tcp/127.0.0.1:{port}"
    finally:
        ahl("stop-all")
        assert (tmp_path / "run" / "logs" / f"sim-{SID}.log").exists()   # the run directory as documented


def session_for(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def wait_token(session, key: str, timeout_s: float = 60.0) -> None:
    """docs/protocol.md, "Waiting for a token": one empty get proves nothing; ask again until it answers."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(key, timeout=1.0)):
            return
        time.sleep(0.05)
    raise TimeoutError(key)


class Latest:
    """Newest payload of a key, and every STATE by seq (for the teleport check)."""

    def __init__(self, session, key, keep=False):
        self.lock, self.value, self.by_seq, self.keep = threading.Lock(), None, {}, keep
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample):
        raw = sample.payload.to_bytes()
        with self.lock:
            self.value = raw
            if self.keep:
                _, seq, _, f = decode(raw)
                self.by_seq[seq] = f.copy()

    def wait(self, predicate, timeout_s=30.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                v = self.value
            if v is not None and predicate(v):
                return v
            time.sleep(0.01)
        raise TimeoutError("no matching message")


def test_a_client_from_the_protocol_document(deployed):
    with session_for(deployed) as s:
        wait_token(s, f"ahl/{SID}/alive/sim")
        wait_token(s, f"ahl/{SID}/alive/pid")
        states = Latest(s, f"ahl/{SID}/sim/state", keep=True)
        sim_stats, pid_stats = Latest(s, f"ahl/{SID}/sim/stats"), Latest(s, f"ahl/{SID}/pid/stats")
        first = decode(states.wait(lambda raw: True))
        # A teleport that names a future tick takes effect exactly there: the STATE of that seq is the
        # first to show the new posture (q exact, qd 0) and the next teleport epoch.
        at = first[1] + 2000
        pub = s.declare_publisher(f"ahl/{SID}/sim/teleport", congestion_control=zenoh.CongestionControl.BLOCK)
        pub.put(encode(TELEPORT, at, 0.0, Q_NEW))
        states.wait(lambda raw: decode(raw)[1] > at + 1500, timeout_s=60)
        with states.lock:
            before, landed = states.by_seq[at - 1], states.by_seq[at]
        assert before[3][0, EPOCH] == first[3][3][0, EPOCH] and landed[3][0, EPOCH] == before[3][0, EPOCH] + 1
        np.testing.assert_array_equal(landed[0][0], Q_NEW)
        np.testing.assert_array_equal(landed[1][0], np.zeros(6))
        # Settled at Q_NEW (1500 ticks later): the measured torque is the static torque there.
        _, _, _, settled = decode(states.wait(lambda raw: True))
        # Static torque of 3 postures: the request is the query payload, the reply has K = 3 rows, same seq.
        q3 = np.stack([settled[0][0], Q_NEW + 0.1, Q_NEW - 0.1])
        payload = np.zeros((3, 4))                      # mass 0 kg, CoG (0, 0, 0.05) m
        payload[:, 3] = 0.05
        replies = list(s.get(f"ahl/{SID}/sim/static_torque", payload=encode(STATIC_REQUEST, 77, 0.0, q3, payload),
                             timeout=10.0))
        assert len(replies) == 1 and replies[0].ok is not None
        kind, seq, _, tau = decode(replies[0].ok.payload.to_bytes())
        assert kind == STATIC_REPLY and seq == 77 and tau.shape == (1, 3, 6)
        np.testing.assert_allclose(tau[0][0], settled[2][0], atol=0.05)
        assert np.abs(tau[0][1] - tau[0][0]).max() > 0.1      # other postures, other torques
        # A request the simulator refuses: an error reply with a text.
        bad = list(s.get(f"ahl/{SID}/sim/static_torque", payload=b"AH", timeout=10.0))
        assert bad[0].ok is None and bad[0].err.payload.to_bytes()
        # Stats: JSON once a second; rejected is an object port -> count, rejected_total their sum.
        st = json.loads(sim_stats.wait(lambda raw: json.loads(raw)["rejected_total"] >= 1, timeout_s=30))
        assert st["service"] == "sim" and st["teleports"] == 1 and st["rejected"] == {"static_torque": 1}
        assert st["rejected_total"] == 1 and st["clock_mode"] == "lockstep" and st["seq"] >= at
        pt = json.loads(pid_stats.wait(lambda raw: json.loads(raw)["teleport_resets"] >= 1, timeout_s=30))
        assert pt["service"] == "pid" and pt["teleport_resets"] == 1 and pt["rejected_total"] == 0
        for sub in (states.sub, sim_stats.sub, pid_stats.sub):
            sub.undeclare()
