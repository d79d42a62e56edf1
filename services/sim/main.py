"""Simulator service: K UR5 arms in MuJoCo, one STATE message per control tick over Zenoh.

Clock modes: ``lockstep`` (a tick advances only once that tick's TORQUE has arrived: deterministic
and as fast as the machine allows) and ``realtime`` (paced to the wall clock, zero-order hold of the
last command; late commands and missed deadlines counted; no command for command_timeout_s -> the
brakes hold the arm and an alarm is raised).
"""
import json
import logging
import queue
import time

import numpy as np
import zenoh

from services.sim.core import SimConfig, Simulator, brake
from shared import codec, keys
from shared.codec import CodecError, Kind
from shared.limits import payload_problem, rows_in_joint_limits, wrench_problem
from shared.service import Service, parse, serve

SERVICE = "sim"
LATENCY_WINDOW = 65536  # 131 s at 500 Hz


class SimService(Service):
    """Ports of one simulator, wired to a Simulator core."""
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: SimConfig, log: logging.Logger):
        sid = cfg.sampler_id
        super().__init__(session, cfg, log, keys.alive(sid, SERVICE), keys.sim_stats(sid), cfg.stats_period_s)
        self.sim = Simulator(cfg)
        self.robot_json = json.dumps(cfg.robot_description(), sort_keys=True).encode()
        self.counters.update(stale_torque=0, late_commands=0, missed_deadlines=0, brake_events=0,
                             teleports=0, payload_changes=0, wrench_changes=0, static_queries=0, republished=0,
                             diverged=0, robot_queries=0)
        self.braked = False
        self._latency_us = np.zeros(LATENCY_WINDOW)
        self._latency_n = 0
        self.commands = queue.SimpleQueue()  # (port, payload bytes | Query)
        self.pub_state = self.declare(session.declare_publisher(
            keys.sim_state(sid), congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME, express=True))
        # Callbacks only enqueue: decoding and acting happen on the loop's thread.
        self.torques = self.inbox(keys.pid_torque(sid), stamp=True)   # (arrival monotonic s, bytes)
        for port, key in (("teleport", keys.sim_teleport(sid)), ("payload", keys.sim_payload(sid)),
                          ("wrench", keys.sim_wrench(sid))):
            self.declare(session.declare_subscriber(key, lambda s, p=port: self.commands.put((p, s.payload.to_bytes()))))
        self.declare(session.declare_queryable(keys.sim_static_torque(sid), lambda q: self.commands.put(("static", q))))
        self.declare(session.declare_queryable(keys.sim_robot(sid), self._on_robot))
        self.seq = 0
        self._published_at = time.monotonic()

    def _on_robot(self, query: zenoh.Query) -> None:
        # A constant answer: replied from Zenoh's thread.
        self.counters["robot_queries"] += 1
        query.reply(query.key_expr, self.robot_json)
        query.drop()

    # --- ports ------------------------------------------------------------------------------
    def guard(self) -> None:
        """Never publish a non-finite state: an arm whose physics diverged is braked where it was."""
        bad = self.sim.diverged()
        if bad.any():
            self.counters["diverged"] += int(bad.sum())
            self.log.error("physics diverged on arms %s: reset to their last finite posture, braked", np.flatnonzero(bad).tolist())
            self.sim.recover(bad)

    def publish_state(self) -> None:
        s = self.sim
        self.pub_state.put(codec.encode(Kind.STATE, self.seq, s.sim_time_s, s.q, s.qd, s.measured_tau(), s.status()))
        self._published_at = time.monotonic()

    def apply_commands(self) -> None:
        k = self.sim.arms
        while True:
            try:
                port, item = self.commands.get_nowait()
            except queue.Empty:
                return
            if port == "static":
                self._answer_static(item)
                continue
            try:
                if port == "teleport":
                    msg = codec.decode(item, Kind.TELEPORT, k)
                    if not rows_in_joint_limits(msg["q"]).all():
                        raise CodecError("teleport posture outside the joint limits")
                    self.counters["teleports"] += int(self.sim.teleport(msg["q"]).sum())
                elif port == "payload":
                    msg = codec.decode(item, Kind.PAYLOAD, k)
                    if (problem := payload_problem(msg["payload"])) is not None:
                        raise CodecError(problem)
                    self.sim.set_payload(msg["payload"])
                    self.counters["payload_changes"] += 1
                elif port == "wrench":
                    msg = codec.decode(item, Kind.WRENCH, k)
                    if (problem := wrench_problem(msg["wrench"])) is not None:
                        raise CodecError(problem)
                    self.sim.set_wrench(msg["wrench"])
                    self.counters["wrench_changes"] += 1
            except CodecError as e:
                self.rejections.reject(port, e)

    def _answer_static(self, query: zenoh.Query) -> None:
        try:
            if query.payload is None:
                raise CodecError("static_torque query carries no payload")
            msg = codec.decode(query.payload.to_bytes(), Kind.STATIC_REQUEST)
            if not rows_in_joint_limits(msg["q"]).all():
                raise CodecError("posture outside the joint limits")
            if (problem := payload_problem(msg["payload"][:, :4])) is not None:
                raise CodecError(problem)
            tau = self.sim.static_torque(msg["q"], msg["payload"])
            query.reply(query.key_expr, codec.encode(Kind.STATIC_REPLY, msg.seq, self.sim.sim_time_s, tau))
            self.counters["static_queries"] += 1
        except CodecError as e:
            self.rejections.reject("static_torque", e)
            query.reply_err(str(e).encode())
        finally:
            query.drop()

    def take_torque(self, block_s: float | None):
        """Next valid TORQUE message (arrival time, Message), or None when none came in block_s."""
        while True:
            try:
                arrived, raw = self.torques.get(timeout=block_s) if block_s else self.torques.get_nowait()
            except queue.Empty:
                return None
            try:
                return arrived, codec.decode(raw, Kind.TORQUE, self.sim.arms)
            except CodecError as e:
                self.rejections.reject("torque", e)

    def _record_latency(self, arrived: float) -> None:
        self._latency_us[self._latency_n % LATENCY_WINDOW] = (arrived - self._published_at) * 1e6
        self._latency_n += 1

    def stats(self) -> dict:
        n = min(self._latency_n, LATENCY_WINDOW)
        lat = self._latency_us[:n]
        return dict(**self.base_stats(), sampler_id=self.cfg.sampler_id, clock_mode=self.cfg.clock_mode,
                    arms=self.sim.arms, tick=self.sim.tick, seq=self.seq, sim_time_s=self.sim.sim_time_s,
                    braked=self.braked,
                    latency_p50_us=float(np.percentile(lat, 50)) if n else None,
                    latency_p99_us=float(np.percentile(lat, 99)) if n else None)

    # --- loops ------------------------------------------------------------------------------
    def run_lockstep(self, stop) -> None:
        self.publish_state()
        while not stop.is_set():
            got = self.take_torque(self.cfg.lockstep_timeout_s)
            if got is None:
                # No answer (PID not up yet, or a message lost): offer the same state again.
                self.apply_commands()
                self.publish_state()
                self.counters["republished"] += 1
            elif got[1].seq != self.seq:
                self.counters["stale_torque"] += 1
            else:
                self._record_latency(got[0])
                self.sim.step(got[1]["tau"])
                self.guard()
                self.seq += 1
                self.apply_commands()
                self.publish_state()
                self.sim.prepare()  # overlaps the physics with the round trip to the PID
            self.publish_stats_if_due()

    def run_realtime(self, stop) -> None:
        period = self.cfg.control_period_s
        tau = None
        last_command_at = time.monotonic()
        self.publish_state()
        deadline = time.monotonic() + period
        while not stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining > 3e-4:
                time.sleep(remaining - 3e-4)
            while time.monotonic() < deadline:  # short spin: sleep overshoots by ~60-100 us
                pass
            on_time = False
            while (got := self.take_torque(None)) is not None:
                if got[1].seq == self.seq:
                    self._record_latency(got[0])
                    on_time = True
                tau, last_command_at = got[1]["tau"], got[0]
            if not on_time and tau is not None:
                self.counters["late_commands"] += 1
            now = time.monotonic()
            if tau is None or now - last_command_at > self.cfg.command_timeout_s:
                if not self.braked and tau is not None:
                    self.counters["brake_events"] += 1
                    self.log.error("no torque command for %.0f ms: brakes hold the arms", (now - last_command_at) * 1e3)
                self.braked = True
                brake(self.sim)
            else:
                if self.braked:
                    self.log.info("torque commands back: brakes released")
                self.braked = False
                self.sim.step(tau)
                self.guard()
            self.seq += 1
            self.apply_commands()
            self.publish_state()
            if not self.braked:
                self.sim.prepare()
            deadline += period
            late_by = time.monotonic() - deadline
            if late_by > 0:
                missed = int(late_by // period) + 1
                self.counters["missed_deadlines"] += missed
                deadline += missed * period
            self.publish_stats_if_due()


def run(conf: zenoh.Config, cfg: SimConfig, stop, log: logging.Logger) -> dict:
    loop = SimService.run_lockstep if cfg.clock_mode == "lockstep" else SimService.run_realtime
    return serve(conf, cfg, log, "simulator", lambda session: SimService(session, cfg, log), stop, loop,
                 nice=cfg.realtime_nice if cfg.clock_mode == "realtime" else 0)


def main(argv=None) -> None:
    _, cfg, conf, log, stop = parse("ahl-sim", __doc__.splitlines()[0], SimConfig, argv,
                                    logger=lambda a: f"sim[{a.sampler_id or 's0'}]")
    run(conf, cfg, stop, log)


if __name__ == "__main__":
    main()
