"""A client of one sampler stack (simulator + PID): what the collector, demos and tests speak.

It subscribes to the stack's STATE messages (keeping the newest and counting them), and sends
teleports, targets, payloads and wrenches, and queries the simulator's exact static torque.
"""
import queue
import threading
import time

import numpy as np
import zenoh

from shared import codec, keys
from shared.codec import Kind


class StackClient:
    def __init__(self, session: zenoh.Session, sampler_id: str, keep_states: bool = False):
        self.session = session
        self.sampler_id = sampler_id
        self._lock = threading.Lock()
        self._newest = None
        self._event = threading.Event()
        self.states_seen = 0
        self.kept = queue.SimpleQueue() if keep_states else None
        self._sub = session.declare_subscriber(keys.sim_state(sampler_id), self._on_state)
        self._pubs = {k: session.declare_publisher(fn(sampler_id), congestion_control=zenoh.CongestionControl.BLOCK)
                      for k, fn in (("teleport", keys.sim_teleport), ("payload", keys.sim_payload),
                                    ("wrench", keys.sim_wrench), ("target", keys.pid_target))}

    def _on_state(self, sample) -> None:
        raw = sample.payload.to_bytes()
        with self._lock:
            self._newest = raw
            self.states_seen += 1
        if self.kept is not None:
            self.kept.put(raw)
        self._event.set()

    def newest(self) -> codec.Message | None:
        with self._lock:
            raw = self._newest
        return None if raw is None else codec.decode(raw, Kind.STATE)

    def wait_state(self, timeout_s: float = 10.0, after_seq: int = -1, predicate=None) -> codec.Message:
        """Block until a state with seq > after_seq (and predicate(msg), if given) arrives."""
        deadline = time.monotonic() + timeout_s
        while True:
            msg = self.newest()
            if msg is not None and msg.seq > after_seq and (predicate is None or predicate(msg)):
                return msg
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no matching state from sampler {self.sampler_id!r} in {timeout_s} s")
            self._event.clear()
            self._event.wait(min(remaining, 0.05))

    def teleport(self, q, seq: int = 0) -> None:
        self._pubs["teleport"].put(codec.encode(Kind.TELEPORT, seq, 0.0, q))

    def target(self, q, seq: int = 0) -> None:
        self._pubs["target"].put(codec.encode(Kind.TARGET, seq, 0.0, q))

    def payload(self, rows, seq: int = 0) -> None:
        self._pubs["payload"].put(codec.encode(Kind.PAYLOAD, seq, 0.0, rows))

    def wrench(self, rows, seq: int = 0) -> None:
        self._pubs["wrench"].put(codec.encode(Kind.WRENCH, seq, 0.0, rows))

    def static_torque(self, q, payload_rows, timeout_s: float = 5.0) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1, 6)
        request = codec.encode(Kind.STATIC_REQUEST, 0, 0.0, q, np.asarray(payload_rows, dtype=float).reshape(-1, 4))
        for reply in self.session.get(keys.sim_static_torque(self.sampler_id), payload=request, timeout=timeout_s):
            if reply.ok is None:
                raise RuntimeError(f"static torque query refused: {reply.err.payload.to_bytes().decode()}")
            return codec.decode(reply.ok.payload.to_bytes(), Kind.STATIC_REPLY).fields["tau"].copy()
        raise TimeoutError(f"no static torque reply from sampler {self.sampler_id!r}")

    def robot(self, timeout_s: float = 5.0) -> dict:
        """The simulator's robot description (shared.ur5.description), from its queryable."""
        import json
        for reply in self.session.get(keys.sim_robot(self.sampler_id), timeout=timeout_s):
            if reply.ok is None:
                raise RuntimeError(f"robot query refused: {reply.err.payload.to_bytes().decode()}")
            return json.loads(reply.ok.payload.to_bytes())
        raise TimeoutError(f"no robot description from sampler {self.sampler_id!r}")

    def identify(self, request: dict | None = None, timeout_s: float = 5.0) -> dict:
        """Ask the interaction service to identify the payload (payload mode estimated; request JSON:
        docs/handling.md, "Payload identification"). Its reply: {"started": true, ...} or an error
        (RuntimeError). The result comes on the payload key."""
        import json
        for reply in self.session.get(keys.interaction_identify(self.sampler_id),
                                      payload=json.dumps(request or {}).encode(), timeout=timeout_s):
            if reply.ok is None:
                raise RuntimeError(f"identify refused: {reply.err.payload.to_bytes().decode()}")
            return json.loads(reply.ok.payload.to_bytes())
        raise TimeoutError(f"no interaction service answers identify for {self.sampler_id!r}")

    def close(self) -> None:
        self._sub.undeclare()
        for p in self._pubs.values():
            p.undeclare()


def wait_alive(session: zenoh.Session, key: str, timeout_s: float = 20.0) -> None:
    """Block until a liveliness token matching key exists."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in session.liveliness().get(key, timeout=1.0):
            if reply.ok is not None:
                return
        time.sleep(0.05)
    raise TimeoutError(f"no liveliness token {key} within {timeout_s} s")
