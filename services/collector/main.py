"""Collector service: hands postures to sampler stacks and writes the samples they return into a dataset.

Samplers (lockstep simulators, liveliness ``ahl/*/alive/sampler``) are joined when they appear: the
collector checks that each simulates the dataset's robot, gives it the job (a token, the settle
rule and a key of its own, acknowledged before any assignment) and keeps it filled up to its
capacity. Samples count only from the sampler a posture was assigned to, proven by the HMAC of the
job's key on every SAMPLES message (shared.codec.samples_mac: the key travels in the job query,
which no subscriber sees; a job answered by two sessions is refused), and only for the assigned
posture, payload and approach. A sampler decides
equilibrium itself, on every tick, and answers with finished samples (services/sim/sampling.py), so
nothing here can change a row: not its speed, not a stall, not a restart. A sampler that disappears
has the postures it held put back at the front of the queue; a posture not answered within
assign_timeout_s goes back too (the first answer for a posture wins: every answer is the same row).
Shards are written on a thread of their own, atomically, so after a crash the same command resumes
where it stopped; a finished dataset's manifest records the content hash of its rows.
"""
from __future__ import annotations

import json
import logging
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from services.collector.core import (CollectorConfig, WorkQueue, assignments_due, plan, sample_matches_plan,
                                     settle_rule)
from shared import codec, keys, ports
from shared.codec import CodecError, Kind
from shared.ports import COLLECTOR
from shared.config import as_dict, explicit_values
from shared.dataset import ShardWriter, content_hash, read_dataset, read_manifest, shard_paths, write_manifest
from shared.service import Periodic, Service, parse, serve
from shared.ur5.description import compatibility

SERVICE = "collector"   # ports: shared/ports.py, COLLECTOR
IDLE_WAIT_S = 0.01


@dataclass
class Sampler:
    """What the collector knows of one sampler stack."""
    sid: str
    capacity: int
    arms: int
    period_s: float
    sub: object
    pub: object
    key: bytes          # the job's samples key: its SAMPLES carry HMAC(key, message)
    replier: str = ""   # the Zenoh id of the session that took the job
    samples: int = 0

    def close(self):
        self.sub.undeclare()
        self.pub.undeclare()


class ShardThread:
    """Writes batches of rows as shards on its own thread: the collector's loop never waits on disk."""

    def __init__(self, writer: ShardWriter, log: logging.Logger):
        self.writer, self.log = writer, log
        self.queue: queue.Queue = queue.Queue()
        self.error: Exception | None = None
        self.rows_written = 0          # rows in shards on disk (only this thread writes it)
        self.thread = threading.Thread(target=self._work, daemon=True, name="shard-writer")
        self.thread.start()

    def _work(self):
        while (batch := self.queue.get()) is not None:
            try:
                self.writer.write(batch)
                self.rows_written += len(batch["posture_id"])
            except Exception as e:  # noqa: BLE001 - any write failure ends the run, reported by the loop
                self.error = e
                self.log.error("cannot write a shard: %s", e)

    def put(self, batch: dict) -> None:
        self.queue.put(batch)

    def close(self) -> None:
        """Write what is queued and end the thread."""
        self.queue.put(None)
        self.thread.join()


def _batch(rows: list[dict]) -> dict:
    q, tau, pay, static, band = (np.array([r[a] for r in rows]) for a in ("q", "tau", "payload", "tau_static", "band"))
    batch = {"posture_id": np.array([r["posture_id"] for r in rows], dtype=np.int64), "payload_kg": pay[:, 0],
             "cog_x_m": pay[:, 1], "cog_y_m": pay[:, 2], "cog_z_m": pay[:, 3],
             "sampler": np.array([r["sampler"] for r in rows], dtype=object),
             "settle_s": np.array([r["settle_s"] for r in rows]), "settled": np.array([r["settled"] for r in rows], dtype=bool),
             "approach": np.array([r["approach"] for r in rows], dtype=np.int64)}
    for j in range(6):
        batch[f"q{j + 1}"], batch[f"tau{j + 1}"], batch[f"tau_static{j + 1}"] = q[:, j], tau[:, j], static[:, j]
        batch[f"band{j + 1}"] = band[:, j]
    return batch


class Collector(Service):
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: CollectorConfig, log: logging.Logger):
        super().__init__(session, cfg, log, COLLECTOR["alive"].at(), None)
        self.q_plan, self.payload_plan, self.approach_plan = plan(cfg)
        self.total = len(self.q_plan)
        self.rule = settle_rule(cfg)
        self.token = int.from_bytes(os.urandom(6), "little") | 1     # this run's job: 1..2^48
        self.dir = Path(cfg.dataset_dir)
        self.robot = None     # the robot description every sampler must share (the manifest's "robot")
        self.attachment = None  # the attachment scenario every sampler must share ("" = none; the manifest's)
        done = self._resume()
        self.work = WorkQueue(range(self.total), done)
        self.resumed = len(done)
        self.shards = ShardThread(ShardWriter(self.dir, sampler=SERVICE, split_seed=cfg.seed), log)
        self._write_manifest(complete=False)
        self.events = queue.SimpleQueue()      # (kind, sid, payload)
        self.samplers: dict[str, Sampler] = {}
        self.rows: list[dict] = []
        self.complete = False
        self._working = False
        self.counters.update(samples=0, unsettled=0, requeued=0, timed_out=0, duplicates=0, refused=0, joins=0,
                             losses=0, robot_mismatch=0, forged=0, job_conflicts=0)
        self.started = time.monotonic()
        self.pub_progress = self.declare(ports.publisher(session, COLLECTOR["progress"].at()))
        self.declare(ports.watch(session, COLLECTOR["samplers"].at(), self._on_liveliness))

    # --- dataset ------------------------------------------------------------------------------
    def manifest_config(self) -> dict:
        return {**as_dict(self.cfg), "total": self.total}

    def _write_manifest(self, complete: bool, **extra) -> None:
        write_manifest(self.dir, self.manifest_config(), self.cfg.seed,
                       extra={"complete": complete, "total": self.total, "robot": self.robot,
                              "attachment": self.attachment, **extra})

    def _resume(self) -> set:
        if not shard_paths(self.dir):
            return set()
        manifest = read_manifest(self.dir)
        self.robot, self.attachment = manifest.get("robot"), manifest.get("attachment")
        old = CollectorConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in manifest.get("config", {}).items()
                                 if k in CollectorConfig.__dataclass_fields__})
        diff = {k: (v, self.cfg.identity()[k]) for k, v in old.identity().items() if v != self.cfg.identity()[k]}
        if diff:
            raise SystemExit(f"{self.dir} holds another dataset (differs in {diff}); choose another --dataset-dir")
        ids = read_dataset(self.dir, columns=["posture_id"])["posture_id"]
        self.log.info("resuming %s: %d of %d postures already recorded", self.dir, len(ids), self.total)
        return set(ids.tolist())

    def flush(self) -> None:
        if self.rows:
            self.shards.put(_batch(self.rows))
            self.rows = []

    # --- samplers -----------------------------------------------------------------------------
    def _on_liveliness(self, sample) -> None:
        self.events.put(("join" if sample.kind == zenoh.SampleKind.PUT else "leave", str(sample.key_expr), None))

    def _query_json(self, bound: ports.Bound, payload: bytes | None = None, timeout_s: float = 5.0) -> dict | None:
        for reply in ports.query(self.session, bound, payload=payload, timeout=timeout_s):
            if reply.ok is None:
                self.log.warning("%s: %s", bound.key, reply.err.payload.to_bytes().decode(errors="replace"))
                continue
            try:
                d = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                continue
            if isinstance(d, dict):
                return d
        return None

    def _job_acks(self, sid: str, job: bytes, timeout_s: float = 5.0) -> list[tuple[str, dict]]:
        """(replier id, acknowledgement) of every session that answered the job query of sid."""
        acks = []
        for reply in ports.query(self.session, COLLECTOR["job"].at(sid), payload=job, target=zenoh.QueryTarget.ALL,
                                 consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s):
            rid = getattr(reply, "replier_id", None)
            who = "" if rid is None else str(rid.zid)
            if reply.ok is None:
                self.log.warning("job of %s: %s", sid, reply.err.payload.to_bytes().decode(errors="replace"))
                continue
            try:
                ack = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                ack = None
            acks.append((who, ack if isinstance(ack, dict) else None))
        return acks

    def join(self, key: str) -> None:
        try:
            sid = keys.sampler_of(key)
            keys.check_id(sid)
        except ValueError as e:
            self.rejections.reject("liveliness", e)
            return
        if sid in self.samplers:
            return
        robot = self._query_json(COLLECTOR["robot"].at(sid))
        problem = "it gave no robot description" if robot is None else None
        if problem is None and self.robot is not None:
            problem = compatibility(robot, self.robot)
        if problem is not None:
            self.counters["robot_mismatch"] += 1
            self.log.error("sampler %s refused: %s", sid, problem)
            return
        key = os.urandom(codec.SAMPLES_KEY_BYTES)
        acks = self._job_acks(sid, json.dumps({"token": self.token, "settle_rule": as_dict(self.rule),
                                                "samples_key": key.hex()}).encode())
        if len(acks) > 1:
            # Two sessions took the job (a rogue beside the sampler): both hold the key, neither is used.
            self.counters["job_conflicts"] += 1
            self.log.error("sampler %s refused: %d sessions answered its job (%s)", sid, len(acks),
                           ", ".join(who for who, _ in acks))
            return
        replier, ack = acks[0] if acks else ("", None)
        if ack is None or ack.get("token") != self.token or not isinstance(ack.get("capacity"), int) \
                or not 1 <= ack["capacity"] <= codec.MAX_ARMS:
            self.log.error("sampler %s refused: it did not take the job (%s)", sid, ack)
            return
        attachment = ack.get("attachment", "")
        if self.attachment is not None and attachment != self.attachment:
            self.counters["robot_mismatch"] += 1
            self.log.error("sampler %s refused: it carries attachment %r, the dataset %r", sid, attachment,
                           self.attachment)
            return
        if self.robot is None:
            self.robot, self.attachment = robot, attachment
            self._write_manifest(complete=False)
        sub = ports.subscriber(self.session, COLLECTOR["samples"].at(sid), lambda s, sid=sid: self.events.put(
            ("samples", sid, (s.payload.to_bytes(), None if s.attachment is None else s.attachment.to_bytes()))))
        # DROP (the port's), not BLOCK: across hosts a put towards a dead link (cable pulled) blocks the
        # router's receive from the collector, and every other sampler's work with it, until the dead
        # host is dropped; a dropped assignment comes back after assign_timeout_s like any unanswered one.
        pub = ports.publisher(self.session, COLLECTOR["assign"].at(sid))
        self.samplers[sid] = Sampler(sid, ack["capacity"], ack.get("arms", 0), float(ack.get("control_period_s", 0.002)),
                                     sub, pub, key, replier)
        self.counters["joins"] += 1
        self.log.info("sampler joined: %s (%s arms, capacity %d)", sid, ack.get("arms"), ack["capacity"])
        self.feed()

    def leave(self, key: str) -> None:
        try:
            sid = keys.sampler_of(key)
        except ValueError:
            return
        smp = self.samplers.pop(sid, None)
        if smp is None:
            return
        smp.close()
        lost = self.work.release(sid)
        self.counters["losses"] += 1
        self.counters["requeued"] += len(lost)
        self.log.warning("sampler lost: %s; %d postures it held re-queued", sid, len(lost))
        self.feed()

    # --- work ---------------------------------------------------------------------------------
    def feed(self) -> None:
        """Fill every sampler up to its capacity (once min_samplers have joined: from then on, work
        goes out whoever is left): first up to its arms, then its queue, each time no more than an
        even share of what is left (a small dataset is split between the samplers, not held by the
        first one's arms and queue while another's arms are idle)."""
        if not self._working:
            if len(self.samplers) < self.cfg.min_samplers:
                return
            self._working = True
        now = time.monotonic()
        out: dict[str, list[int]] = {}
        for running in (True, False):
            pending = len(self.work.pending)
            for smp in self.samplers.values():
                n = assignments_due(self.work.held(smp.sid), smp.arms, smp.capacity, pending, len(self.samplers),
                                    running)
                ids = out.setdefault(smp.sid, [])
                for _ in range(n):
                    if (pid := self.work.take(smp.sid, now)) is None:
                        break
                    ids.append(pid)
        for sid, ids in out.items():
            if not ids:
                continue
            ids = np.array(ids)
            meta = np.zeros((len(ids), 6))
            meta[:, codec.META_POSTURE_ID], meta[:, codec.META_TOKEN] = ids, self.token
            meta[:, codec.META_APPROACH] = self.approach_plan[ids]
            self.samplers[sid].pub.put(codec.encode(Kind.ASSIGN, 0, 0.0, self.q_plan[ids], self.payload_plan[ids], meta))

    def on_samples(self, sid: str, message: tuple[bytes, bytes | None]) -> None:
        smp = self.samplers.get(sid)
        if smp is None:
            return
        raw, mac = message
        if not codec.samples_mac_ok(smp.key, raw, mac):
            self.counters["forged"] += 1
            self.rejections.reject(f"samples/{sid}", "not signed with the job's key: not from the sampler that "
                                   "took the job")
            return
        try:
            msg = codec.decode(raw, Kind.SAMPLES)
        except CodecError as e:
            self.rejections.reject(f"samples/{sid}", e)
            return
        meta = msg["meta"]
        for i in range(msg.arms):
            pid_f, token = meta[i, codec.META_POSTURE_ID], meta[i, codec.META_TOKEN]
            if token != self.token:
                self.rejections.reject(f"samples/{sid}", "a sample of another job")
                continue
            settled = bool(meta[i, codec.META_SETTLED])
            if not sample_matches_plan(pid_f, msg["q"][i], msg["payload"][i], meta[i, codec.META_APPROACH],
                                       msg["band"][i], settled, self.q_plan, self.payload_plan, self.approach_plan,
                                       self.cfg.sides):
                self.counters["refused"] += 1
                self.rejections.reject(f"samples/{sid}", f"sample {pid_f} does not match the plan")
                continue
            pid = int(pid_f)
            verdict = self.work.answer(sid, pid)
            if verdict == "foreign":
                self.counters["refused"] += 1
                continue
            if verdict == "duplicate":
                self.counters["duplicates"] += 1
                continue
            self.rows.append({"posture_id": pid, "q": msg["q"][i].copy(), "tau": msg["tau"][i].copy(),
                              "tau_static": msg["tau_static"][i].copy(), "payload": self.payload_plan[pid],
                              "band": msg["band"][i].copy() if self.cfg.sides == 2 else np.full(6, np.nan),
                              "sampler": sid, "settled": settled, "approach": int(self.approach_plan[pid]),
                              "settle_s": meta[i, codec.META_SETTLE_TICKS] * smp.period_s})
            self.counters["samples"] += 1
            self.counters["unsettled"] += not settled
            smp.samples += 1
        if len(self.rows) >= self.cfg.shard_rows:
            self.flush()
        self.feed()

    def check_timeouts(self) -> None:
        late = self.work.expire(time.monotonic(), self.cfg.assign_timeout_s)
        if late:
            self.counters["timed_out"] += len(late)
            self.log.warning("%d postures unanswered for %.0f s: back in the queue", len(late), self.cfg.assign_timeout_s)
            self.feed()

    # --- progress -----------------------------------------------------------------------------
    def progress(self) -> dict:
        done = len(self.work.done)
        elapsed = time.monotonic() - self.started
        rate = (done - self.resumed) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else None
        # done counts rows received; written counts rows in shards on disk (what survives a kill)
        return dict(**self.base_stats(), done=done, written=self.resumed + self.shards.rows_written,
                    total=self.total, samples_per_s=rate, eta_s=eta,
                    elapsed_s=elapsed, in_flight=self.work.in_flight, pending=len(self.work.pending),
                    per_sampler={s.sid: s.samples for s in self.samplers.values()}, complete=self.complete)

    def stats(self) -> dict:
        return self.progress()

    def print_progress(self) -> None:
        p = self.progress()
        width = 30
        filled = int(width * p["done"] / max(self.total, 1))
        eta = "?" if p["eta_s"] is None else f"{p['eta_s']:.0f}s"
        per = " ".join(f"{k}:{v}" for k, v in sorted(p["per_sampler"].items()))
        print(f"\r[{'#' * filled}{'.' * (width - filled)}] {p['done']}/{self.total} {p['samples_per_s']:.0f}/s "
              f"ETA {eta} | {per}   ", end="", file=sys.stderr, flush=True)
        self.pub_progress.put(json.dumps(p, sort_keys=True).encode())

    # --- loop ---------------------------------------------------------------------------------
    def run(self, stop) -> bool:
        """Collect until every posture is recorded (self.complete) or stop is set."""
        tick = Periodic(0.25)
        show = Periodic(self.cfg.progress_period_s) if self.cfg.progress_period_s > 0 else None
        last_seen = time.monotonic()
        self.log.info("collecting %d postures (%d already recorded) into %s", self.total, self.resumed, self.dir)
        while not stop.is_set() and not self.work.finished and self.shards.error is None:
            try:
                kind, a, b = self.events.get(timeout=IDLE_WAIT_S)
            except queue.Empty:
                kind = None
            if kind == "samples":
                self.on_samples(a, b)
            elif kind == "join":
                self.join(a)
            elif kind == "leave":
                self.leave(a)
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
        self.shards.close()
        if self.shards.error is not None:
            raise SystemExit(f"{self.dir}: writing a shard failed: {self.shards.error}")
        self.complete = self.work.finished
        extra = {"collector": self.progress()}
        if self.complete:
            extra["content_hash"] = content_hash(read_dataset(self.dir))
        self._write_manifest(self.complete, **extra)
        if show is not None:
            self.print_progress()
            print(file=sys.stderr)
        return self.complete

    def close(self) -> None:
        for smp in self.samplers.values():
            smp.close()
        super().close()


def run(conf: zenoh.Config, cfg: CollectorConfig, stop, log) -> dict:
    summary = serve(conf, cfg, log, "collector", lambda session: Collector(session, cfg, log), stop)
    log.info("collector finished: complete=%s samples=%d in %.1f s (%.0f samples/s) unsettled=%d requeued=%d",
             summary["complete"], summary["samples"], summary["elapsed_s"], summary["samples_per_s"],
             summary["unsettled"], summary["requeued"])
    return summary


def main(argv=None) -> None:
    args, _, conf, log, stop = parse("ahl-collect", __doc__.splitlines()[0], CollectorConfig, argv,
                                     logger=lambda a: SERVICE, epilog="`ahl-data check DATASET` verifies a dataset.")
    cfg = CollectorConfig.with_preset(explicit_values(CollectorConfig, args))
    summary = run(conf, cfg, stop, log)
    sys.exit(0 if summary["complete"] else 3)


if __name__ == "__main__":
    main()
