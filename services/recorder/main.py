"""Recorder service: subscribes to every sampler stack's keys and streams them to Rerun.

Callbacks only enqueue (sampler, port, bytes); the loop decodes, batches rows per entity and
flushes every flush_period_s with send_columns (services/recorder/core.py). Samplers are the ones
named in sampler_ids, or, if none are named, every sampler whose simulator announces itself by its
liveliness token. Sinks: --save FILE.rrd, --serve (gRPC + web viewer on 127.0.0.1), --viewer-url.
"""
import argparse
import json
import logging
import queue
import time
from pathlib import Path

import zenoh

from services.recorder.core import SIGNALS, STATS, RecorderConfig, RecorderCore
from shared import keys
from shared.config import add_config_args, as_dict, config_from_args
from shared.rerun_log import RerunSink, SinkConfig, add_sink_args, blueprint, open_recording
from shared.runtime import Periodic, Rejections, install_shutdown, setup_logging
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args

SERVICE = "recorder"
LIVE = "__liveliness__"
# Ports, per recorded sampler <sid> (key builders from shared/keys.py):
#   sim_state, pid_torque, pid_target, sim_wrench, sim_payload  -> SIGNALS in core.py
#   sim_stats, pid_stats (JSON)                                  -> STATS in core.py
#   liveliness ahl/*/alive/* (history)                           -> joins, losses, discovery
# Out: liveliness token keys.alive(<sid>, "recorder") once <sid> is subscribed.


class RecorderService:
    def __init__(self, session: zenoh.Session, cfg: RecorderConfig, core: RecorderCore, log: logging.Logger):
        self.session, self.cfg, self.core, self.log = session, cfg, core, log
        self.inbox = queue.SimpleQueue()   # (sid, port, bytes) | (LIVE, key, alive)
        self._subs, self._tokens = {}, {}
        for sid in cfg.sampler_ids:
            self.subscribe(sid)
        self._live = session.liveliness().declare_subscriber(keys.alive_all("*"), self._on_live, history=True)

    def _on_live(self, sample) -> None:
        self.inbox.put((LIVE, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def subscribe(self, sid: str) -> None:
        if sid in self._subs:
            return
        put = self.inbox.put
        subs = [self.session.declare_subscriber(sig.key_fn(sid), lambda s, p=sig.port: put((sid, p, s.payload.to_bytes())))
                for sig in SIGNALS]
        subs += [self.session.declare_subscriber(fn(sid), lambda s, p=port: put((sid, p, s.payload.to_bytes())))
                 for port, fn, _service in STATS]
        self._subs[sid] = subs
        self._tokens[sid] = self.session.liveliness().declare_token(keys.alive(sid, SERVICE))
        self.log.info("recording sampler %s", sid)

    def _dispatch(self, item) -> None:
        a, b, c = item
        if a == LIVE:
            sid = self.core.liveliness(b, c)
            if c and sid and not self.cfg.sampler_ids and b == keys.alive(sid, "sim"):
                self.subscribe(sid)
        else:
            self.core.handle(a, b, c)

    def drain(self, timeout_s: float) -> int:
        """Handle what is queued; wait at most timeout_s for the first item. Returns items handled."""
        n = 0
        try:
            item = self.inbox.get(timeout=timeout_s) if timeout_s > 0 else self.inbox.get_nowait()
        except queue.Empty:
            return 0
        while True:
            self._dispatch(item)
            n += 1
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return n

    def run(self, stop) -> None:
        flush_due = Periodic(self.cfg.flush_period_s)
        stats_due = Periodic(10.0)
        while not stop.is_set():
            self.drain(min(0.05, self.cfg.flush_period_s))
            if flush_due.due():
                self.core.flush()
            if stats_due.due():
                self.log.info("stats %s", json.dumps(self.core.stats()))
        # Stopping: what was sent before the stop is still arriving; drain until quiet (bounded).
        deadline = time.monotonic() + 2.0
        quiet_since = time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - quiet_since < self.cfg.drain_quiet_s:
            if self.drain(0.02):
                quiet_since = time.monotonic()
        self.core.flush()

    def close(self) -> None:
        for t in self._tokens.values():
            t.undeclare()
        self._live.undeclare()
        for subs in self._subs.values():
            for s in subs:
                s.undeclare()


def run(conf: zenoh.Config, cfg: RecorderConfig, sink_cfg: SinkConfig, stop, log: logging.Logger,
        stats_path: str = "") -> dict:
    rec, served = open_recording(sink_cfg, blueprint(cfg.blueprint_sampler_id, cfg.blueprint_arm), log)
    core = RecorderCore(cfg, RerunSink(rec), Rejections(log))
    try:
        with zenoh.open(conf) as session:
            service = RecorderService(session, cfg, core, log)
            log.info("recorder up: %s; sinks %s", as_dict(cfg), as_dict(sink_cfg))
            try:
                service.run(stop)
            finally:
                service.close()
    finally:
        rec.flush()
        stats = core.stats()
        if stats_path:
            Path(stats_path).write_text(json.dumps(stats, sort_keys=True))
        log.info("recorder stopped: %s", json.dumps(stats))
        if served is not None:
            rec.disconnect()
            served.close()
    return stats


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ahl-recorder", description=__doc__.splitlines()[0])
    add_zenoh_args(parser)
    add_config_args(parser, RecorderConfig)
    add_sink_args(parser)
    parser.add_argument("--stats-path", default="", help="write the final counters as JSON to this file")
    parser.add_argument("--log-level", default="INFO")
    return parser


def main(argv=None) -> None:
    args = build_parser().parse_args(argv)
    log = setup_logging(SERVICE, args.log_level)
    cfg = config_from_args(RecorderConfig, args)
    sink_cfg = config_from_args(SinkConfig, args)
    if not sink_cfg.any:
        sink_cfg = SinkConfig(**{**as_dict(sink_cfg), "serve": True})
        log.info("no sink given: serving a live viewer (use --save FILE.rrd to record)")
    stop = install_shutdown()
    run(zenoh_config_from_args(args), cfg, sink_cfg, stop, log, args.stats_path)


if __name__ == "__main__":
    main()
