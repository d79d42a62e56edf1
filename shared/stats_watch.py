"""Keep the newest JSON stats message of a service (tests, demos, benchmarks)."""
import threading
import time

import zenoh

from shared.runtime import decode_stats


class StatsWatch:
    def __init__(self, session: zenoh.Session, key: str):
        self._lock = threading.Lock()
        self.latest: dict | None = None
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        stats = decode_stats(sample.payload.to_bytes())
        with self._lock:
            self.latest = stats

    def wait(self, predicate, timeout_s: float = 20.0) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                s = self.latest
            if s is not None and predicate(s):
                return s
            time.sleep(0.02)
        raise TimeoutError(f"stats never satisfied the condition; last: {self.latest}")
