"""What every service process shares: logging, shutdown on SIGINT/SIGTERM, counters, stats."""
import json
import logging
import os
import queue
import signal
import threading
import time
from collections import Counter


def setup_logging(name: str, level: str = "INFO") -> logging.Logger:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return logging.getLogger(name)


def raise_priority(nice_delta: int, log: logging.Logger) -> int:
    """Lower this process's nice value (a real-time loop must not be starved by batch work).

    Threads started afterwards (Zenoh's) inherit it. Without the privilege this only logs."""
    if nice_delta == 0:
        return os.nice(0)
    try:
        value = os.nice(nice_delta)
        log.info("process priority raised: nice %d", value)
        return value
    except PermissionError:
        log.info("no privilege to raise the process priority (nice %+d); running at nice %d", nice_delta, os.nice(0))
        return os.nice(0)


def install_shutdown() -> threading.Event:
    """An event set by SIGINT or SIGTERM; the service loop checks it and cleans up in finally."""
    stop = threading.Event()

    def handler(signum, _frame):
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


class Rejections:
    """Counts rejected inputs per reason and logs each reason's first few occurrences, then rate-limits."""

    def __init__(self, log: logging.Logger, log_first: int = 5, log_every_s: float = 5.0):
        self.counts = Counter()
        self.log = log
        self.log_first = log_first
        self.log_every_s = log_every_s
        self._last_log = {}

    def reject(self, port: str, error) -> None:
        self.counts[port] += 1
        n = self.counts[port]
        now = time.monotonic()
        if n <= self.log_first or now - self._last_log.get(port, 0.0) >= self.log_every_s:
            self._last_log[port] = now
            self.log.warning("rejected message on %s (%d so far): %s", port, n, error)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


class Periodic:
    """True once every period_s of monotonic time (checked from a loop)."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self._next = time.monotonic() + period_s

    def due(self) -> bool:
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.period_s
            return True
        return False


def newest_valid(q: "queue.SimpleQueue", decode, rejections: "Rejections", port: str, timeout_s: float):
    """Block up to timeout_s for a message, then drain the queue: every message is validated
    (decode raises on a malformed one, which is rejected and counted), the newest valid is returned
    with the number of older valid ones skipped: (message or None, skipped)."""
    try:
        raws = [q.get(timeout=timeout_s)]
    except queue.Empty:
        return None, 0
    while True:
        try:
            raws.append(q.get_nowait())
        except queue.Empty:
            break
    newest, skipped = None, 0
    for raw in raws:
        try:
            msg = decode(raw)
        except ValueError as e:
            rejections.reject(port, e)
            continue
        skipped += newest is not None
        newest = msg
    return newest, skipped


def encode_stats(stats: dict) -> bytes:
    return json.dumps(stats, sort_keys=True).encode()


def decode_stats(payload: bytes) -> dict:
    return json.loads(bytes(payload).decode())
