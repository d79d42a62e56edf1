"""Collector service: hands postures to sampler stacks, records equilibrium samples into a dataset.

Samplers are found by liveliness (``ahl/*/alive/sim``): one that joins mid-run gets work at once;
one that disappears (kill -9 included) has its in-flight postures put back at the front of the
queue. A sample is written only once the simulator's exact static torque for it has come back;
shards are written atomically, so after a crash the same command resumes where it stopped.
"""
import argparse
import logging
import queue
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from services.collector.core import CollectorConfig, SettleTracker, WorkQueue, plan
from shared import codec, keys
from shared.codec import STATUS_EPOCH, STATUS_PAYLOAD_KG, CodecError, Kind
from shared.config import add_config_args, as_dict, config_from_args
from shared.dataset import ShardWriter, read_dataset, read_manifest, shard_paths, write_manifest
from shared.runtime import Periodic, Rejections, encode_stats, install_shutdown, setup_logging
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args

SERVICE = "collector"
STATE_RING = 16
IDLE_SLEEP_S = 2e-4  # nothing to read: yield the core to the simulator and the PID


class Sampler:
    """What the collector knows of one sampler stack."""

    def __init__(self, session, sid: str, events: queue.SimpleQueue):
        self.sid = sid
        self.arms = None
        self.tracker = None
        self.targets = None
        self.epoch = None
        self.samples = 0
        block = zenoh.CongestionControl.BLOCK
        # A ring buffer in Zenoh, read without a Python callback: a slow collector drops old states
        # instead of pushing back on the simulator (whose state publisher blocks when congested).
        self.sub = session.declare_subscriber(keys.sim_state(sid), zenoh.handlers.RingChannel(STATE_RING))
        self.pubs = {name: session.declare_publisher(fn(sid), congestion_control=block)
                     for name, fn in (("teleport", keys.sim_teleport), ("payload", keys.sim_payload), ("target", keys.pid_target))}

    def close(self):
        self.sub.undeclare()
        for p in self.pubs.values():
            p.undeclare()


class Collector:
    def __init__(self, session: zenoh.Session, cfg: CollectorConfig, log: logging.Logger):
        self.session, self.cfg, self.log = session, cfg, log
        self.q_plan, self.payload_plan = plan(cfg)
        self.total = len(self.q_plan)
        self.dir = Path(cfg.dataset_dir)
        done = self._resume()
        self.work = WorkQueue(range(self.total), done)
        self.resumed = len(done)
        self.writer = ShardWriter(self.dir, sampler=SERVICE, split_seed=cfg.seed)
        write_manifest(self.dir, self.manifest_config(), cfg.seed, extra={"complete": False, "total": self.total})
        self.events = queue.SimpleQueue()
        self.samplers: dict[str, Sampler] = {}
        self.rows: list[tuple] = []
        self.awaiting: dict[int, tuple] = {}  # query token -> (sid, samples, deadline)
        self._token_seq = 0
        self.rejections = Rejections(log)
        self.counters = dict(samples=0, unsettled=0, requeued=0, static_timeouts=0, refused=0, joins=0, losses=0)
        self.started = time.monotonic()
        self._done_at_start = len(done)
        self.pub_progress = session.declare_publisher(keys.collector_progress())
        self._live = session.liveliness().declare_subscriber(keys.alive_all("sim"), self._on_liveliness, history=True)
        self._token = session.liveliness().declare_token(keys.collector_alive())

    # --- dataset ------------------------------------------------------------------------------
    def manifest_config(self) -> dict:
        return {**as_dict(self.cfg), "total": self.total}

    def _resume(self) -> set:
        if not shard_paths(self.dir):
            return set()
        old = read_manifest(self.dir).get("config", {})
        keep = ("generator", "values_per_joint", "count", "seed", "payload_kg_min", "payload_kg_max", "payload_cog_m")
        mine = self.manifest_config()
        diff = {k: (old.get(k), mine[k]) for k in keep if old.get(k) != (list(mine[k]) if isinstance(mine[k], tuple) else mine[k])}
        if diff:
            raise SystemExit(f"{self.dir} holds another dataset (differs in {diff}); choose another --dataset-dir")
        ids = read_dataset(self.dir, columns=["posture_id"])["posture_id"]
        self.log.info("resuming %s: %d of %d postures already recorded", self.dir, len(ids), self.total)
        return set(ids.tolist())

    def flush(self) -> None:
        if not self.rows:
            return
        cols = list(zip(*self.rows))
        pid, q, tau, pay, sid, settle_s, settled, static = cols
        q, tau, pay, static = (np.array(c) for c in (q, tau, pay, static))
        batch = {"posture_id": np.array(pid, dtype=np.int64), "payload_kg": pay[:, 0], "cog_x_m": pay[:, 1],
                 "cog_y_m": pay[:, 2], "cog_z_m": pay[:, 3], "sampler": np.array(sid, dtype=object),
                 "settle_s": np.array(settle_s), "settled": np.array(settled, dtype=bool)}
        for j in range(6):
            batch[f"q{j + 1}"], batch[f"tau{j + 1}"], batch[f"tau_static{j + 1}"] = q[:, j], tau[:, j], static[:, j]
        self.writer.write(batch)
        self.rows = []

    # --- events ------------------------------------------------------------------------------
    def _on_liveliness(self, sample) -> None:
        self.events.put(("join" if sample.kind == zenoh.SampleKind.PUT else "leave", keys.sampler_of(sample.key_expr), None))

    def join(self, sid: str) -> None:
        if sid in self.samplers:
            return
        self.samplers[sid] = Sampler(self.session, sid, self.events)
        self.counters["joins"] += 1
        self.log.info("sampler joined: %s", sid)

    def leave(self, sid: str) -> None:
        smp = self.samplers.pop(sid, None)
        if smp is None:
            return
        smp.close()
        lost = self.work.release(sid)
        self.counters["losses"] += 1
        self.counters["requeued"] += len(lost)
        self.log.warning("sampler lost: %s; %d in-flight postures re-queued", sid, len(lost))
        self.feed_idle()

    def on_state(self, sid: str, raw: bytes) -> None:
        smp = self.samplers.get(sid)
        if smp is None:
            return
        try:
            msg = codec.decode(raw, Kind.STATE, smp.arms)
        except CodecError as e:
            self.rejections.reject(f"state/{sid}", e)
            return
        epoch = msg["status"][:, STATUS_EPOCH]
        if smp.arms is None:
            smp.arms = msg.arms
            smp.tracker = SettleTracker(msg.arms, self.cfg)
            smp.targets = msg["q"].copy()
            smp.epoch = epoch.copy()
            self.log.info("sampler %s simulates %d arm(s)", sid, msg.arms)
            self.assign(smp, np.arange(msg.arms))
            return
        smp.epoch = epoch.copy()
        arms, settled, waited = smp.tracker.update(msg.sim_time_s, msg["q"], msg["qd"], msg["tau"], epoch, msg.seq)
        if arms.size == 0:
            return
        samples = []
        for a, ok, w in zip(arms, settled, waited):
            pid = int(smp.tracker.posture[a])
            planned = self.payload_plan[pid]
            if abs(msg["status"][a, STATUS_PAYLOAD_KG] - planned[0]) > 1e-9:
                self.work.give_back(pid)  # the sim did not carry the payload asked for: redo
                self.counters["refused"] += 1
                continue
            samples.append((pid, int(a), msg["q"][a].copy(), msg["tau"][a].copy(), planned.copy(), sid, float(w), bool(ok)))
        self._query_static(sid, samples)
        self.assign(smp, arms)

    def _query_static(self, sid: str, samples: list) -> None:
        if not samples:
            return
        self._token_seq += 1
        token = self._token_seq
        q = np.array([s[2] for s in samples])
        pay = np.zeros((len(samples), 6))
        pay[:, :4] = [s[4] for s in samples]
        self.awaiting[token] = (sid, samples, time.monotonic() + self.cfg.static_query_timeout_s)
        request = codec.encode(Kind.STATIC_REQUEST, token, 0.0, q, pay)

        def on_reply(reply, token=token):
            self.events.put(("static", token, reply.ok.payload.to_bytes() if reply.ok is not None else None))

        self.session.get(keys.sim_static_torque(sid), on_reply, payload=request,
                         timeout=self.cfg.static_query_timeout_s)

    def on_static(self, token: int, raw) -> None:
        entry = self.awaiting.pop(token, None)
        if entry is None:
            return
        sid, samples, _ = entry
        try:
            if raw is None:
                raise CodecError("the simulator refused the static-torque query")
            static = codec.decode(raw, Kind.STATIC_REPLY, len(samples))["tau"]
        except CodecError as e:
            self.rejections.reject("static_reply", e)
            for s in samples:
                self.work.give_back(s[0])
            self.feed_idle()
            return
        for s, tau_static in zip(samples, static):
            pid, arm, q, tau, pay, sampler, waited, ok = s
            if not self.work.complete(pid, sampler, arm):
                continue  # re-queued meanwhile (its sampler was lost): the new holder records it
            self.rows.append((pid, q, tau, pay, sampler, waited, ok, tau_static.copy()))
            self.counters["samples"] += 1
            self.counters["unsettled"] += not ok
            if sampler in self.samplers:
                self.samplers[sampler].samples += 1
        if len(self.rows) >= self.cfg.shard_rows:
            self.flush()

    def check_timeouts(self) -> None:
        now = time.monotonic()
        for token in [t for t, (_, _, deadline) in self.awaiting.items() if deadline < now]:
            _, samples, _ = self.awaiting.pop(token)
            self.counters["static_timeouts"] += 1
            for s in samples:
                self.work.give_back(s[0])
            self.log.warning("static-torque query timed out: %d postures re-queued", len(samples))
        self.feed_idle()

    # --- handing out work -----------------------------------------------------------------------
    def assign(self, smp: Sampler, arms) -> None:
        """Give the next postures to these arms of one sampler (arms left without work go idle)."""
        teleport = np.full((smp.arms, 6), np.nan)
        payload = np.full((smp.arms, 4), np.nan)
        given = False
        for a in arms:
            pid = self.work.take(smp.sid, int(a))
            if pid is None:
                smp.tracker.idle(int(a))
                continue
            q = self.q_plan[pid]
            payload[a] = self.payload_plan[pid]
            if self.cfg.transition == "teleport":
                teleport[a] = q
                smp.tracker.assign(int(a), pid, q, smp.epoch[a] + 1)
            else:
                smp.targets[a] = q
                smp.tracker.assign(int(a), pid, q, smp.epoch[a])
            given = True
        if not given:
            return
        smp.pubs["payload"].put(codec.encode(Kind.PAYLOAD, 0, 0.0, payload))  # before the move: same link, in order
        if self.cfg.transition == "teleport":
            smp.pubs["teleport"].put(codec.encode(Kind.TELEPORT, 0, 0.0, teleport))
        else:
            smp.pubs["target"].put(codec.encode(Kind.TARGET, 0, 0.0, smp.targets))

    def feed_idle(self) -> None:
        if not self.work.pending:
            return
        for smp in self.samplers.values():
            if smp.tracker is not None:
                idle = np.flatnonzero(smp.tracker.posture < 0)
                if idle.size:
                    self.assign(smp, idle)

    # --- progress ---------------------------------------------------------------------------------
    def progress(self) -> dict:
        done = len(self.work.done)
        elapsed = time.monotonic() - self.started
        rate = (done - self._done_at_start) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else None
        return dict(done=done, total=self.total, samples_per_s=rate, eta_s=eta, elapsed_s=elapsed,
                    in_flight=len(self.work.in_flight), pending=len(self.work.pending),
                    per_sampler={s.sid: s.samples for s in self.samplers.values()},
                    rejected_total=self.rejections.total, **self.counters)

    def print_progress(self) -> None:
        p = self.progress()
        width = 30
        filled = int(width * p["done"] / max(self.total, 1))
        eta = "?" if p["eta_s"] is None else f"{p['eta_s']:.0f}s"
        per = " ".join(f"{k}:{v}" for k, v in sorted(p["per_sampler"].items()))
        print(f"\r[{'#' * filled}{'.' * (width - filled)}] {p['done']}/{self.total} {p['samples_per_s']:.0f}/s "
              f"ETA {eta} | {per}   ", end="", file=sys.stderr, flush=True)
        self.pub_progress.put(encode_stats(p))

    # --- loop ---------------------------------------------------------------------------------------
    def run(self, stop) -> bool:
        """Collect until every posture is recorded (True) or stop is set (False)."""
        tick = Periodic(0.05)
        show = Periodic(self.cfg.progress_period_s) if self.cfg.progress_period_s > 0 else None
        last_seen = time.monotonic()
        self.log.info("collecting %d postures (%d already recorded) into %s", self.total, self.resumed, self.dir)
        while not stop.is_set():
            if self.work.finished and not self.awaiting:
                break
            busy = False
            for smp in list(self.samplers.values()):
                while (sample := smp.sub.try_recv()) is not None:
                    self.on_state(smp.sid, sample.payload.to_bytes())
                    busy = True
            while True:
                try:
                    ev, a, b = self.events.get_nowait()
                except queue.Empty:
                    break
                busy = True
                if ev == "static":
                    self.on_static(a, b)
                elif ev == "join":
                    self.join(a)
                elif ev == "leave":
                    self.leave(a)
            if not busy:
                time.sleep(IDLE_SLEEP_S)
            if self.samplers:
                last_seen = time.monotonic()
            elif time.monotonic() - last_seen > self.cfg.discovery_timeout_s:
                self.log.error("no sampler for %.0f s: giving up", self.cfg.discovery_timeout_s)
                break
            if tick.due():
                self.check_timeouts()
            if show is not None and show.due():
                self.print_progress()
        self.flush()
        complete = self.work.finished and not self.awaiting
        write_manifest(self.dir, self.manifest_config(), self.cfg.seed,
                       extra={"complete": complete, "total": self.total, "collector": self.progress()})
        if show is not None:
            self.print_progress()
            print(file=sys.stderr)
        return complete

    def close(self) -> None:
        self._token.undeclare()
        self._live.undeclare()
        for smp in self.samplers.values():
            smp.close()


def run(conf: zenoh.Config, cfg: CollectorConfig, stop, log) -> dict:
    with zenoh.open(conf) as session:
        c = Collector(session, cfg, log)
        log.info("collector up: %s", as_dict(cfg))
        try:
            complete = c.run(stop)
        finally:
            c.close()
        summary = {**c.progress(), "complete": complete}
        log.info("collector finished: complete=%s samples=%d in %.1f s (%.0f samples/s) unsettled=%d requeued=%d",
                 complete, summary["samples"], summary["elapsed_s"], summary["samples_per_s"], summary["unsettled"],
                 summary["requeued"])
        return summary


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["check"]:
        from services.collector.check import main as check_main
        return check_main(argv[1:])
    if argv[:1] == ["collect"]:
        argv = argv[1:]
    parser = argparse.ArgumentParser(prog="ahl-collect", description=__doc__.splitlines()[0],
                                     epilog="`ahl-collect check DATASET` verifies a dataset.")
    add_zenoh_args(parser)
    add_config_args(parser, CollectorConfig)
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    log = setup_logging(SERVICE, args.log_level)
    cfg = config_from_args(CollectorConfig, args).resolved()
    summary = run(zenoh_config_from_args(args), cfg, install_shutdown(), log)
    sys.exit(0 if summary["complete"] else 3)


if __name__ == "__main__":
    main()
