"""Collector service: hands postures to sampler stacks, records equilibrium samples into a dataset.

Samplers are found by liveliness (``ahl/*/alive/sim``): one that joins mid-run gets work at once;
one that disappears (kill -9 included) has its in-flight postures put back at the front of the
queue. A sample is written only once the simulator's exact static torque for it has come back;
shards are written atomically, so after a crash the same command resumes where it stopped.
"""
import json
import logging
import queue
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from services.collector.core import CollectorConfig, SettleTracker, WorkQueue, plan
from shared import codec, keys
from shared.codec import STATUS_EPOCH, STATUS_PAYLOAD_KG, CodecError, Kind
from shared.config import as_dict
from shared.dataset import ShardWriter, read_dataset, read_manifest, shard_paths, write_manifest
from shared.service import Periodic, Service, parse, serve

SERVICE = "collector"
STATE_RING = 16
IDLE_SLEEP_S = 2e-4  # nothing to read: yield the core to the simulator and the PID


@dataclass
class Sample:
    """One finished posture, waiting for its exact static torque."""
    posture_id: int
    arm: int
    q: np.ndarray
    tau: np.ndarray
    payload: np.ndarray     # mass kg, CoG xyz m
    sampler: str
    settle_s: float
    settled: bool
    tau_static: np.ndarray | None = None   # filled in by the simulator's answer


class Sampler:
    """What the collector knows of one sampler stack."""

    def __init__(self, session, sid: str):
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


class Collector(Service):
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: CollectorConfig, log: logging.Logger):
        super().__init__(session, cfg, log, keys.collector_alive(), None)
        self.q_plan, self.payload_plan = plan(cfg)
        self.total = len(self.q_plan)
        self.dir = Path(cfg.dataset_dir)
        self.robot = None     # the robot description every sampler must share (the manifest's "robot")
        done = self._resume()
        self.work = WorkQueue(range(self.total), done)
        self.resumed = len(done)
        self.writer = ShardWriter(self.dir, sampler=SERVICE, split_seed=cfg.seed)
        self._write_manifest(complete=False)
        self.events = queue.SimpleQueue()
        self.samplers: dict[str, Sampler] = {}
        self.rows: list[Sample] = []
        self.awaiting: dict[int, tuple] = {}  # query token -> (sid, samples, deadline)
        self._token_seq = 0
        self.complete = False
        self.counters.update(samples=0, unsettled=0, requeued=0, static_timeouts=0, refused=0, joins=0, losses=0,
                             robot_mismatch=0)
        self.started = time.monotonic()
        self._done_at_start = len(done)
        self.pub_progress = self.declare(session.declare_publisher(keys.collector_progress()))
        self.declare(session.liveliness().declare_subscriber(keys.alive_all("sim"), self._on_liveliness, history=True))

    # --- dataset ------------------------------------------------------------------------------
    def manifest_config(self) -> dict:
        return {**as_dict(self.cfg), "total": self.total}

    def _write_manifest(self, complete: bool, **extra) -> None:
        write_manifest(self.dir, self.manifest_config(), self.cfg.seed,
                       extra={"complete": complete, "total": self.total, "robot": self.robot, **extra})

    def _resume(self) -> set:
        if not shard_paths(self.dir):
            return set()
        manifest = read_manifest(self.dir)
        self.robot = manifest.get("robot")
        old = manifest.get("config", {})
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
        rows = self.rows
        q, tau, pay, static = (np.array([getattr(r, a) for r in rows]) for a in ("q", "tau", "payload", "tau_static"))
        batch = {"posture_id": np.array([r.posture_id for r in rows], dtype=np.int64), "payload_kg": pay[:, 0],
                 "cog_x_m": pay[:, 1], "cog_y_m": pay[:, 2], "cog_z_m": pay[:, 3],
                 "sampler": np.array([r.sampler for r in rows], dtype=object),
                 "settle_s": np.array([r.settle_s for r in rows]), "settled": np.array([r.settled for r in rows], dtype=bool)}
        for j in range(6):
            batch[f"q{j + 1}"], batch[f"tau{j + 1}"], batch[f"tau_static{j + 1}"] = q[:, j], tau[:, j], static[:, j]
        self.writer.write(batch)
        self.rows = []

    # --- events ------------------------------------------------------------------------------
    def _on_liveliness(self, sample) -> None:
        self.events.put(("join" if sample.kind == zenoh.SampleKind.PUT else "leave", keys.sampler_of(sample.key_expr), None))

    def _query_robot(self, sid: str) -> dict | None:
        for reply in self.session.get(keys.sim_robot(sid), timeout=5.0):
            if reply.ok is not None:
                try:
                    robot = json.loads(reply.ok.payload.to_bytes())
                except ValueError:
                    continue
                if isinstance(robot, dict) and "hash" in robot:
                    return robot
        return None

    def join(self, sid: str) -> None:
        if sid in self.samplers:
            return
        try:
            keys.check_id(sid)
        except ValueError as e:
            self.rejections.reject("liveliness", e)
            return
        robot = self._query_robot(sid)
        if robot is None or (self.robot is not None and robot.get("hash") != self.robot.get("hash")):
            self.counters["robot_mismatch"] += 1
            self.log.error("sampler %s refused: %s", sid, "it gave no robot description" if robot is None else
                           f"it simulates robot {robot.get('hash', '')[:12]}, this dataset holds "
                           f"{self.robot.get('hash', '')[:12]} ({(robot.get('profile') or {}).get('name')!r} vs "
                           f"{(self.robot.get('profile') or {}).get('name')!r})")
            return
        if self.robot is None:
            self.robot = robot
            self._write_manifest(complete=False)
        self.samplers[sid] = Sampler(self.session, sid)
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
            samples.append(Sample(pid, int(a), msg["q"][a].copy(), msg["tau"][a].copy(), planned.copy(), sid,
                                  float(w), bool(ok)))
        self._query_static(sid, samples)
        self.assign(smp, arms)

    def _query_static(self, sid: str, samples: list) -> None:
        if not samples:
            return
        self._token_seq += 1
        token = self._token_seq
        q = np.array([s.q for s in samples])
        pay = np.zeros((len(samples), 6))
        pay[:, :4] = [s.payload for s in samples]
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
                self.work.give_back(s.posture_id)
            self.feed_idle()
            return
        for s, tau_static in zip(samples, static):
            if not self.work.complete(s.posture_id, s.sampler, s.arm):
                continue  # re-queued meanwhile (its sampler was lost): the new holder records it
            s.tau_static = tau_static.copy()
            self.rows.append(s)
            self.counters["samples"] += 1
            self.counters["unsettled"] += not s.settled
            if s.sampler in self.samplers:
                self.samplers[s.sampler].samples += 1
        if len(self.rows) >= self.cfg.shard_rows:
            self.flush()

    def check_timeouts(self) -> None:
        now = time.monotonic()
        for token in [t for t, (_, _, deadline) in self.awaiting.items() if deadline < now]:
            _, samples, _ = self.awaiting.pop(token)
            self.counters["static_timeouts"] += 1
            for s in samples:
                self.work.give_back(s.posture_id)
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
        return dict(**self.base_stats(), done=done, total=self.total, samples_per_s=rate, eta_s=eta,
                    elapsed_s=elapsed, in_flight=len(self.work.in_flight), pending=len(self.work.pending),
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

    # --- loop ---------------------------------------------------------------------------------------
    def run(self, stop) -> bool:
        """Collect until every posture is recorded (self.complete) or stop is set."""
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
        self.complete = self.work.finished and not self.awaiting
        self._write_manifest(self.complete, collector=self.progress())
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
    _, cfg, conf, log, stop = parse("ahl-collect", __doc__.splitlines()[0], CollectorConfig, argv,
                                    logger=lambda a: SERVICE,
                                    epilog="`ahl-data check DATASET` verifies a dataset.")
    summary = run(conf, cfg.resolved(), stop, log)
    sys.exit(0 if summary["complete"] else 3)


if __name__ == "__main__":
    main()
