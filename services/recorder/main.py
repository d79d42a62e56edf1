"""Recorder service: subscribes to every sampler stack's keys and streams them to Rerun.

Callbacks only enqueue (sampler, port, bytes); the loop decodes, batches rows per entity and
flushes every flush_period_s with send_columns (services/recorder/core.py). Samplers are the ones
named in sampler_ids, or, if none are named, every sampler whose simulator announces itself by its
liveliness token. Sinks: --save FILE.rrd, --serve (gRPC + web viewer on 127.0.0.1), --viewer-url.
The file is rotated at --max-file-mb (FILE.rrd -> FILE.1.rrd ..., --keep-files kept): its disk use
is bounded however long the recorder runs (rerun_log.FileRotation).
"""
import json
import logging
import queue
import threading
import time
from pathlib import Path

import zenoh

from services.recorder.core import ROBOT_PORT, RecorderConfig, RecorderCore
from services.recorder.rerun_log import FileRotation, RerunSink, SinkConfig, blueprint, open_recording
from shared import keys, ports
from shared.config import as_dict
from shared.ports import RECORDER, SUBSCRIBE
from shared.service import Periodic, Service, parse, serve

SERVICE = "recorder"
LIVE = "__liveliness__"
# Ports: shared/ports.py, RECORDER. Every subscribe port there is subscribed per recorded sampler and
# handed to the core under its port name (SIGNALS, STATS and the payload estimate in core.py); the
# robot query runs once per sampler, retried until its simulator answers; the liveliness watch finds
# joins, losses and (without sampler_ids) the samplers; the token is held per subscribed sampler.


class RecorderService(Service):
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: RecorderConfig, sink_cfg: SinkConfig, log: logging.Logger,
                 stats_path: str = ""):
        super().__init__(session, cfg, log, None, RECORDER["stats"].at(), 1.0)
        self.sink_cfg, self.stats_path = sink_cfg, stats_path
        bp = blueprint(cfg.blueprint_sampler_id, cfg.blueprint_arm)
        self.rec, self.served = open_recording(sink_cfg, bp, log)
        sink = RerunSink(self.rec)
        self.core = RecorderCore(cfg, sink, self.rejections)
        self.rotation = FileRotation(self.rec, sink, sink_cfg, self.served, bp)
        self.inbox_q = queue.SimpleQueue()   # (sid, port, bytes) | (LIVE, key, alive)
        self._subscribed = set()
        for sid in cfg.sampler_ids:
            self.subscribe(sid)
        self.declare(ports.watch(session, RECORDER["liveliness"].at(), self._on_live))
        log.info("sinks %s", as_dict(sink_cfg))

    def _on_live(self, sample) -> None:
        self.inbox_q.put((LIVE, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def subscribe(self, sid: str) -> None:
        if sid in self._subscribed:
            return
        put = self.inbox_q.put
        for port in RECORDER.by(SUBSCRIBE):
            self.declare(ports.subscriber(self.session, port.at(sid),
                                          lambda s, p=port.name: put((sid, p, s.payload.to_bytes()))))
        self.declare(ports.token(self.session, RECORDER["alive"].at(sid)))
        self._subscribed.add(sid)
        threading.Thread(target=self._fetch_robot, args=(sid,), daemon=True, name=f"robot {sid}").start()
        self.log.info("recording sampler %s", sid)

    def _fetch_robot(self, sid: str, attempts: int = 30) -> None:
        """Ask the sampler's simulator what robot it simulates (recorded with the traces); retried
        while the simulator is not up yet."""
        for _ in range(attempts):
            if self.closing:
                return
            try:
                for reply in ports.query(self.session, RECORDER["robot"].at(sid), timeout=1.0):
                    if reply.ok is not None:
                        self.inbox_q.put((sid, ROBOT_PORT, reply.ok.payload.to_bytes()))
                        return
            except zenoh.ZError:
                return
            time.sleep(0.5)

    def _dispatch(self, item) -> None:
        a, b, c = item
        if a == LIVE:
            sid = self.core.liveliness(b, c)
            if c and sid and not self.cfg.sampler_ids and b == keys.alive(sid, "sim") and sid not in self._subscribed:
                if len(self._subscribed) >= self.cfg.max_samplers:
                    # A flood of announced samplers must not make this process subscribe without bound.
                    self.rejections.reject("liveliness", f"sampler {sid}: already recording {self.cfg.max_samplers} (max_samplers)")
                    return
                try:
                    self.subscribe(sid)
                except ValueError as e:   # a token whose sampler id is no valid key chunk
                    self.rejections.reject("liveliness", e)
        else:
            self.core.handle(a, b, c)

    def drain(self, timeout_s: float) -> int:
        """Handle what is queued; wait at most timeout_s for the first item. Returns items handled."""
        n = 0
        try:
            item = self.inbox_q.get(timeout=timeout_s) if timeout_s > 0 else self.inbox_q.get_nowait()
        except queue.Empty:
            return 0
        while True:
            self._dispatch(item)
            n += 1
            try:
                item = self.inbox_q.get_nowait()
            except queue.Empty:
                return n

    def stats(self) -> dict:
        return {**self.base_stats(), **self.core.stats(), **self.rotation.stats()}

    def run(self, stop) -> None:
        flush_due = Periodic(self.cfg.flush_period_s)
        log_due = Periodic(10.0)
        while not stop.is_set():
            self.drain(min(0.05, self.cfg.flush_period_s))
            if flush_due.due():
                self.core.flush()
                if self.rotation.check():
                    self.log.info("recording rotated at %.0f MB (%d rotations, %d old files deleted)",
                                  self.sink_cfg.max_file_mb, self.rotation.rotations, self.rotation.deleted)
            if log_due.due():
                self.log.info("stats %s", json.dumps(self.core.stats()))
            self.publish_stats_if_due()
        # Stopping: what was sent before the stop is still arriving; drain until quiet (bounded).
        deadline = time.monotonic() + 2.0
        quiet_since = time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - quiet_since < self.cfg.drain_quiet_s:
            if self.drain(0.02):
                quiet_since = time.monotonic()
        self.core.flush()

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.rec.flush()
            if self.stats_path:
                Path(self.stats_path).write_text(json.dumps(self.core.stats(), sort_keys=True))
            if self.served is not None:
                self.rec.disconnect()
                self.served.close()


def run(conf: zenoh.Config, cfg: RecorderConfig, sink_cfg: SinkConfig, stop, log: logging.Logger,
        stats_path: str = "") -> dict:
    return serve(conf, cfg, log, "recorder", lambda session: RecorderService(session, cfg, sink_cfg, log, stats_path),
                 stop)


def main(argv=None) -> None:
    from services.recorder.rerun_log import add_sink_args

    def extra(parser):
        add_sink_args(parser)
        parser.add_argument("--stats-path", default="", help="write the final counters as JSON to this file")
    args, cfg, conf, log, stop = parse("ahl-recorder", __doc__.splitlines()[0], RecorderConfig, argv,
                                       logger=lambda a: SERVICE, extra=extra)
    from shared.config import config_from_args
    sink_cfg = config_from_args(SinkConfig, args)
    if not sink_cfg.any:
        sink_cfg = SinkConfig(**{**as_dict(sink_cfg), "serve": True})
        log.info("no sink given: serving a live viewer (use --save FILE.rrd to record)")
    run(conf, cfg, sink_cfg, stop, log, args.stats_path)


if __name__ == "__main__":
    main()
