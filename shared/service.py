"""The frame every service process shares: flags, logging, shutdown, session, token, stats, close.

A service is a ``Service`` subclass built from (session, cfg, log). The base declares its stats
publisher and, once the service is built (``announce``, called by ``serve``), its liveliness token, counts rejected input (``self.rejections``), keeps ``self.counters``,
publishes ``stats()`` every ``stats_period_s`` when the loop calls ``publish_stats_if_due()``, hands
the loop the newest valid message of a queue (``newest``), and at ``close()`` undeclares everything
it declared and publishes the final stats. ``serve`` opens the session, builds the service, runs its
loop, always closes it and logs the final stats with the config it ran with; ``parse`` turns the
standard flags (Zenoh, the config dataclass, ``--log-level``) into what ``serve`` needs.

    args, cfg, conf, log, stop = parse("ahl-pid", "PID controller", PidConfig, argv)
    serve(conf, cfg, log, "PID", lambda session: PidService(session, cfg, log), stop)
"""
from __future__ import annotations

import argparse
import faulthandler
import json
import logging
import os
import queue
import signal
import threading
import time
from collections import Counter

import zenoh

from shared import ports
from shared.config import add_config_args, as_dict, config_from_args
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args


# --- process set-up ------------------------------------------------------------------------------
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


# --- counting and pacing ---------------------------------------------------------------------------
class Rejections:
    """Counts rejected inputs per port and logs each port's first few occurrences, then rate-limits."""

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


class Newest:
    """What ``newest_valid`` found: the newest valid message (or None), how many valid older ones
    were skipped, and whether anything arrived at all (``arrived`` False means a timeout, True with
    ``msg`` None means only malformed messages came: not a silence)."""
    __slots__ = ("msg", "skipped", "arrived")

    def __init__(self, msg, skipped: int, arrived: bool):
        self.msg, self.skipped, self.arrived = msg, skipped, arrived


def newest_valid(q: "queue.SimpleQueue", decode, rejections: Rejections, port: str, timeout_s: float) -> Newest:
    """Block up to timeout_s for a message, then drain the queue: every message is validated
    (decode raises ValueError on a malformed one, which is rejected and counted) and the newest
    valid one is returned."""
    try:
        raws = [q.get(timeout=timeout_s)]
    except queue.Empty:
        return Newest(None, 0, False)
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
    return Newest(newest, skipped, True)


def encode_stats(stats: dict) -> bytes:
    return json.dumps(stats, sort_keys=True, default=_json_default).encode()


def decode_stats(payload: bytes) -> dict:
    return json.loads(bytes(payload).decode())


def _json_default(o):
    if hasattr(o, "item"):
        return o.item()
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


# --- the service base ------------------------------------------------------------------------------
class Service:
    """Base of every service object (see the module docstring).

    alive_key, stats_key and the key of inbox() and receive(): a port of shared/ports.py bound to
    its key (``PID["stats"].at(sid)``), declared with the port's options."""

    #: name in the stats message and the logs
    name = "service"

    def __init__(self, session: zenoh.Session, cfg, log: logging.Logger, alive_key: "ports.Bound | None",
                 stats_key: "ports.Bound | None", stats_period_s: float = 1.0):
        self.session, self.cfg, self.log = session, cfg, log
        self.rejections = Rejections(log)
        self.counters: dict = {}
        self._started = time.monotonic()
        self._declared: list = []
        self._stats_due = Periodic(stats_period_s)
        self._pub_stats = self.declare(ports.publisher(session, stats_key)) if stats_key else None
        self._alive_key = alive_key
        self._token = None
        self._receivers: list = []      # receive(): subscribers drained by a thread, freed by the session
        self.closing = False

    def announce(self) -> None:
        """Declare the liveliness token: the others may now talk to this service. Called by serve()
        once the service is built, so that every port exists before anyone sees the token."""
        if self._alive_key is not None and self._token is None:
            self._token = ports.token(self.session, self._alive_key)

    # declarations -----------------------------------------------------------------------------
    def declare(self, entity):
        """Keep a Zenoh entity (subscriber, publisher, queryable, token) to undeclare at close."""
        self._declared.append(entity)
        return entity

    def inbox(self, key: "ports.Bound", stamp: bool = False) -> "queue.SimpleQueue":
        """A subscriber whose callback only enqueues the payload bytes (with the arrival time, stamp=True)."""
        q = queue.SimpleQueue()
        if stamp:
            self.declare(ports.subscriber(self.session, key, lambda s: q.put((time.monotonic(), s.payload.to_bytes()))))
        else:
            self.declare(ports.subscriber(self.session, key, lambda s: q.put(s.payload.to_bytes())))
        return q

    def receive(self, key: "ports.Bound", handle, capacity: int = 4096) -> None:
        """A hot input: a subscriber drained by a thread of its own that blocks inside Zenoh (no Python
        callback on Zenoh's receive thread, no hand-over through a queue). handle(payloads) runs on that
        thread with every payload that arrived since the last call (oldest first, at least one); a FIFO
        of `capacity` messages: none is lost unseen (each one is validated and counted), a flood
        beyond it waits in Zenoh. Used where the latency of
        one exchange matters (the PID's states, the simulator's torques): what the handler touches is
        this thread's; the main thread only reads it (stats, watchdog)."""
        sub = ports.subscriber(self.session, key, zenoh.handlers.FifoChannel(capacity))
        self._receivers.append(sub)
        key = key.key

        def drain():
            while True:
                try:
                    batch = [sub.recv().payload.to_bytes()]
                    while (more := sub.try_recv()) is not None:
                        batch.append(more.payload.to_bytes())
                except zenoh.ZError:
                    return                       # the session closed: the service is ending
                if self.closing:
                    return
                try:
                    handle(batch)
                except Exception:                # noqa: BLE001 - a handler bug must not end the input silently
                    if self.closing:
                        return
                    self.log.exception("input %s: handler failed", key)

        threading.Thread(target=drain, name=f"receive {key}", daemon=True).start()

    def newest(self, q: "queue.SimpleQueue", decode, port: str, timeout_s: float) -> Newest:
        return newest_valid(q, decode, self.rejections, port, timeout_s)

    # stats ------------------------------------------------------------------------------------
    @property
    def wall_s(self) -> float:
        return time.monotonic() - self._started

    def base_stats(self) -> dict:
        return dict(service=self.name, wall_s=self.wall_s, rejected=dict(self.rejections.counts),
                    rejected_total=self.rejections.total, **self.counters)

    def stats(self) -> dict:
        return self.base_stats()

    def publish_stats(self) -> None:
        if self._pub_stats is not None:
            self._pub_stats.put(encode_stats(self.stats()))

    def publish_stats_if_due(self) -> None:
        if self._stats_due.due():
            self.publish_stats()

    # shutdown ---------------------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare the token first (the others see this process go), publish the final stats,
        then undeclare every other entity (receive() subscribers end with the session: their threads
        are blocked in them)."""
        self.closing = True
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        try:
            self.publish_stats()
        finally:
            for entity in reversed(self._declared):
                try:
                    entity.undeclare()
                except Exception as e:  # noqa: BLE001 - a session already closing: nothing left to free
                    self.log.debug("undeclare: %s", e)
            self._declared.clear()


def serve(conf: zenoh.Config, cfg, log: logging.Logger, name: str, make, stop, loop=None, nice: int = 0) -> dict:
    """Run one service: make(session) builds it, loop(service, stop) runs it (default service.run).

    The service is always closed; its final stats are returned and logged. A shutdown that hangs
    ends the process after SHUTDOWN_TIMEOUT_S (shutdown_watchdog)."""
    raise_priority(nice, log)  # before Zenoh starts its threads: they inherit it
    watchdog = None
    try:
        with zenoh.open(conf) as session:
            service = make(session)
            service.announce()
            log.info("%s up: %s", name, as_dict(cfg))
            try:
                (loop or (lambda s, st: s.run(st)))(service, stop)
            finally:
                stats = service.stats()
                watchdog = shutdown_watchdog(log, name)
                service.close()
                log.info("%s stopped: %s", name, json.dumps(stats, default=_json_default))
            return stats
    finally:
        if watchdog is not None:
            watchdog.cancel()


SHUTDOWN_TIMEOUT_S = 10.0


def shutdown_watchdog(log: logging.Logger, name: str, timeout_s: float = SHUTDOWN_TIMEOUT_S) -> threading.Timer:
    """A process asked to stop ends: should undeclaring or closing the session hang (a Zenoh thread
    that does not let go), every thread's stack is written to stderr, the hang logged, and the
    process exits after timeout_s (status 0: the service's own work had ended)."""
    def stuck():
        log.error("%s: shutdown did not finish in %.0f s (Zenoh undeclare or close); thread stacks "
                  "follow; exiting", name, timeout_s)
        faulthandler.dump_traceback(all_threads=True)
        for h in logging.getLogger().handlers + log.handlers:
            h.flush()
        os._exit(0)

    t = threading.Timer(timeout_s, stuck)
    t.daemon = True
    t.start()
    return t


def parse(prog: str, description: str, config_cls, argv=None, logger=None, epilog=None, extra=None,
          extra_configs=()):
    """Standard flags (Zenoh, the config dataclass, --log-level) -> (args, cfg, zenoh config, log, stop).

    logger(args) names the log (default: prog); extra(parser) adds flags of the program's own;
    extra_configs: more config dataclasses whose flags the program takes (built into args.configs)."""
    parser = argparse.ArgumentParser(prog=prog, description=description, epilog=epilog)
    add_zenoh_args(parser)
    add_config_args(parser, config_cls)
    for cls in extra_configs:
        add_config_args(parser, cls, settings_flag=False)
    parser.add_argument("--log-level", default="INFO")
    if extra is not None:
        extra(parser)
    args = parser.parse_args(argv)
    log = setup_logging(logger(args) if logger else prog, args.log_level)
    args.configs = {cls: config_from_args(cls, args) for cls in extra_configs}
    return args, config_from_args(config_cls, args), zenoh_config_from_args(args), log, install_shutdown()
