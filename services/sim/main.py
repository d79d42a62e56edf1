"""Simulator service: K UR5 arms in MuJoCo, one STATE message per control tick over Zenoh.

Clock modes: ``lockstep`` (a tick advances only once that tick's TORQUE has arrived: deterministic
and as fast as the machine allows) and ``realtime`` (paced to the wall clock; a tick waits up to
command_wait_s past its deadline for the command of its own state, then holds the last command
(zero-order hold); late and waited-for commands and missed deadlines counted; no command for
command_timeout_s -> the brakes hold the arm and an alarm is raised).

Real-time overload policy: the simulation slips, it never skips. Every tick is one control period
of physics (a longer step would change the dynamics and can destabilise the arm), so a loop that
cannot keep up, or waits for a slow controller, drops the deadlines it missed and carries on from
the next one: sim time falls behind wall time, the published seq and sim time stay contiguous
(seq + 1, sim time + one period per state: a client never sees a jump). Reported: stats
``rate_hz`` and ``realtime_factor`` (sim time / wall time over the last stats period),
``overloaded`` (realtime_factor below overload_factor), counters ``missed_deadlines`` and
``overload_events``, and one log line when an overload starts and one when it ends. A controller that falls behind too (no torque for command_timeout_s of wall time)
gets the brakes, as when it is gone.

A lockstep simulator is also a sampler: it takes a collector's job and assignments, runs each
posture as an episode of ticks with the equilibrium rule evaluated on every tick
(services/sim/sampling.py) and publishes the finished samples with their exact static torque
(its ports: services/sim/sampler_ports.py). Static-torque queries are answered on a thread of their
own (services/sim/static_query.py).
TELEPORT, PAYLOAD and WRENCH take effect at a tick boundary: the next one, or the tick their header
seq names when that is later.
"""
import json
import logging
import queue
import time

import numpy as np
import zenoh

from services.sim.core import SimConfig
from services.sim.parts import simulator
from services.sim.sampler_ports import SamplerPorts
from services.sim.static_query import StaticWorker
from shared import codec, ports
from shared.codec import CodecError, Kind
from shared.limits import joint_torque_problem, payload_problem, rows_in_joint_limits, wrench_problem
from shared.ports import SIM
from shared.service import Service, parse, serve

SERVICE = "sim"
LATENCY_WINDOW = 65536  # 131 s at 500 Hz
COMMAND_HORIZON_TICKS = 500_000   # a command for a later tick may name one at most this far ahead
MAX_SCHEDULED = 64


class SimService(Service):
    """Ports of one simulator, wired to a Simulator core (and, in lockstep, its sampler)."""
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: SimConfig, log: logging.Logger):
        sid = cfg.sampler_id
        super().__init__(session, cfg, log, SIM["alive"].at(sid), SIM["stats"].at(sid), cfg.stats_period_s)
        self.sim = simulator(cfg)
        self.robot_json = json.dumps(cfg.robot_description(), sort_keys=True).encode()
        self.counters.update(stale_torque=0, late_commands=0, waited_commands=0, missed_deadlines=0, brake_events=0,
                             teleports=0, payload_changes=0, wrench_changes=0, static_queries=0, republished=0,
                             diverged=0, robot_queries=0, scheduled_commands=0, jobs=0, assigned=0, samples=0,
                             aborted=0, overload_events=0)
        self.braked = False
        self._rt_window = None               # realtime: (wall, tick) at the start of the stats period
        self.rate_hz = self.realtime_factor = None
        self.overloaded = False
        self._latency_us = np.zeros(LATENCY_WINDOW)
        self._latency_n = 0
        self._last_state = None
        self._scheduled: list[tuple[int, str, codec.Message]] = []   # commands for a later tick
        self.commands = queue.SimpleQueue()  # (port, payload bytes | Query)
        self.torques = queue.SimpleQueue()   # (arrival monotonic s, bytes)
        self._declare_ports(session, sid)
        # Sampling: lockstep only (there a posture's row is a function of the configuration alone).
        self.sampler = None
        if cfg.clock_mode == "lockstep":
            self.sampler = SamplerPorts(session, self.declare, self.commands, self.sim, cfg,
                                        json.loads(self.robot_json)["hash"], self.counters, self.rejections, log)
        self.seq = 0
        self._published_at = time.monotonic()

    def _declare_ports(self, session: zenoh.Session, sid: str) -> None:
        """The simulator's own ports (the sampler's: services/sim/sampler_ports.py)."""
        self.pub_state = self.declare(ports.publisher(session, SIM["state"].at(sid)))
        # Callbacks only enqueue: decoding and acting happen on the loop's thread.
        # Torques come in on a receive thread of their own (no Python callback on Zenoh's thread),
        # stamped on arrival.
        self.receive(SIM["torque"].at(sid), self._on_torques)
        for port in (SIM["teleport"], SIM["payload"], SIM["wrench"]):
            self.declare(ports.subscriber(session, port.at(sid),
                                          lambda s, p=port.name: self.commands.put((p, s.payload.to_bytes()))))
        self.static = StaticWorker(self.sim.make_static(), self.cfg, self.rejections, self.counters, self.log)
        self.declare(ports.queryable(session, SIM["static_torque"].at(sid), self.static.submit))
        self.declare(ports.queryable(session, SIM["robot"].at(sid), self._on_robot))

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.sim.close()

    def announce(self) -> None:
        super().announce()
        if self.sampler is not None:
            self.sampler.announce()

    def _on_robot(self, query: zenoh.Query) -> None:
        # A constant answer: replied from Zenoh's thread.
        self.counters["robot_queries"] += 1
        ports.reply(query, SIM["robot"], self.robot_json)
        query.drop()

    # --- ports ------------------------------------------------------------------------------
    def guard(self) -> None:
        """Never publish a non-finite state: an arm whose physics diverged is braked where it was."""
        bad = self.sim.diverged()
        if bad.any():
            self.counters["diverged"] += int(bad.sum())
            self.log.error("physics diverged on arms %s: reset to their last finite posture, braked", np.flatnonzero(bad).tolist())
            self.sim.recover(bad)

    def publish_state(self, tau_meas: np.ndarray | None = None) -> None:
        """Publish this tick's STATE: the encoders' q, qd, and the measured torque (drawn once per tick)."""
        s = self.sim
        tau = s.measured_tau() if tau_meas is None else tau_meas
        self._q_meas, self._qd = s.measured_q(), s.qd     # as published: the sampler observes these
        self._last_state = codec.encode(Kind.STATE, self.seq, s.sim_time_s, self._q_meas, self._qd, tau, s.status())
        self.pub_state.put(self._last_state)
        self._published_at = time.monotonic()

    def republish_state(self) -> None:
        """The same STATE again, byte for byte (lockstep, no torque came): nothing is drawn anew."""
        self.pub_state.put(self._last_state)
        self._published_at = time.monotonic()

    def _busy_rows(self, rows: np.ndarray, port: str) -> np.ndarray:
        """Rows for arms in a sampling episode are not applied: that arm's sample must not change."""
        if self.sampler is None:
            return rows
        hit = self.sampler.busy & np.isfinite(rows).all(axis=1)
        if hit.any():
            self.rejections.reject(port, f"arms {np.flatnonzero(hit).tolist()} are sampling a posture")
            rows = rows.copy()
            rows[hit] = np.nan
        return rows

    def _apply(self, port: str, msg: codec.Message) -> None:
        if port == "teleport":
            self.counters["teleports"] += int(self.sim.teleport(self._busy_rows(msg["q"], port)).sum())
        elif port == "payload":
            self.sim.set_payload(self._busy_rows(msg["payload"], port))
            self.counters["payload_changes"] += 1
        elif port == "wrench":
            w = msg["wrench"]
            if self.sampler is not None and (self.sampler.busy & (w != 0).any(axis=1)).any():
                self.rejections.reject(port, "a wrench on arms that are sampling a posture")
                w = np.where(self.sampler.busy[:, None], 0.0, w)
            self.sim.set_wrench(w)
            self.counters["wrench_changes"] += 1

    def apply_commands(self) -> None:
        """Commands that came since the last tick take effect now, at this tick boundary; one whose
        header seq names a later tick waits for it (at most COMMAND_HORIZON_TICKS ahead)."""
        k = self.sim.arms
        # A sampler out of work yields the CPU until its next assignment (or idle_wait_s): the
        # tick after it is the same whenever it comes (lockstep).
        wait_s = self.cfg.idle_wait_s if self.sampler is not None and self.sampler.out_of_work else 0.0
        while True:
            try:
                port, item = self.commands.get(timeout=wait_s) if wait_s else self.commands.get_nowait()
            except queue.Empty:
                break
            wait_s = 0.0
            try:
                if port == "job":
                    self.sampler.answer_job(item, self.seq)
                elif port == "assign":
                    self.sampler.take_assignments(item)
                elif port == "collector":
                    self.sampler.collector_changed(item, self.seq)
                else:
                    kind, problem = {"teleport": (Kind.TELEPORT, None), "payload": (Kind.PAYLOAD, payload_problem),
                                     "wrench": (Kind.WRENCH, wrench_problem)}[port]
                    msg = codec.decode(item, kind, k)
                    field = codec.FIELDS[kind][0][0]
                    if port == "teleport" and not rows_in_joint_limits(msg[field]).all():
                        raise CodecError("teleport posture outside the joint limits")
                    if problem is not None and (why := problem(msg[field])) is not None:
                        raise CodecError(why)
                    if msg.seq > self.seq:
                        if msg.seq > self.seq + COMMAND_HORIZON_TICKS or len(self._scheduled) >= MAX_SCHEDULED:
                            raise CodecError(f"seq {msg.seq} is too far ahead of tick {self.seq} (or too many waiting)")
                        self._scheduled.append((msg.seq, port, msg))
                        self.counters["scheduled_commands"] += 1
                    else:
                        self._apply(port, msg)
            except CodecError as e:
                self.rejections.reject(port, e)
        if self._scheduled:
            due = [c for c in self._scheduled if c[0] <= self.seq]
            self._scheduled = [c for c in self._scheduled if c[0] > self.seq]
            for _, port, msg in sorted(due, key=lambda c: c[0]):
                self._apply(port, msg)

    def _on_torques(self, batch: list[bytes]) -> None:
        now = time.monotonic()
        for raw in batch:
            self.torques.put((now, raw))

    def take_torque(self, block_s: float | None):
        """Next valid TORQUE message (arrival time, Message), or None when none came in block_s."""
        while True:
            try:
                arrived, raw = self.torques.get(timeout=block_s) if block_s else self.torques.get_nowait()
            except queue.Empty:
                return None
            try:
                msg = codec.decode(raw, Kind.TORQUE, self.sim.arms)
            except CodecError as e:
                self.rejections.reject("torque", e)
                continue
            if (problem := joint_torque_problem(msg["tau"])) is not None:
                self.rejections.reject("torque", problem)
                continue
            return arrived, msg

    def _record_latency(self, arrived: float) -> None:
        self._latency_us[self._latency_n % LATENCY_WINDOW] = (arrived - self._published_at) * 1e6
        self._latency_n += 1

    def stats(self) -> dict:
        n = min(self._latency_n, LATENCY_WINDOW)
        lat = self._latency_us[:n]
        return dict(**self.base_stats(), sampler_id=self.cfg.sampler_id, clock_mode=self.cfg.clock_mode,
                    arms=self.sim.arms, tick=self.sim.tick, seq=self.seq, sim_time_s=self.sim.sim_time_s,
                    braked=self.braked, rate_hz=self.rate_hz, realtime_factor=self.realtime_factor,
                    overloaded=self.overloaded,
                    latency_p50_us=float(np.percentile(lat, 50)) if n else None,
                    latency_p99_us=float(np.percentile(lat, 99)) if n else None)

    # --- loops ------------------------------------------------------------------------------
    def run_lockstep(self, stop) -> None:
        self.apply_commands()
        self.publish_state()
        while not stop.is_set():
            got = self.take_torque(self.cfg.lockstep_timeout_s)
            if got is None:
                # No answer (PID not up yet, or a message lost): offer the same state again. The
                # tick does not advance, so commands wait for its boundary.
                self.republish_state()
                self.counters["republished"] += 1
            elif got[1].seq != self.seq:
                self.counters["stale_torque"] += 1
            else:
                self._record_latency(got[0])
                self.sim.step(got[1]["tau"])
                self.guard()
                self.seq += 1
                tau_meas = self.sim.measured_tau()
                self.sampler.start_due()
                self.apply_commands()
                self.publish_state(tau_meas)
                self.sim.prepare()  # overlaps the physics with the round trip to the PID
                self.sampler.observe(self._q_meas, self._qd, tau_meas, self.seq)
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
            # A controller that is only slow (a loaded machine) is waited for, up to command_wait_s:
            # the loop's delay stays the profile's command latency and the tick slips instead. A
            # held command of an older state adds delay to the loop and can shake the arm.
            wait_until, waited = deadline + self.cfg.command_wait_s, False
            while not on_time and tau is not None and (left := wait_until - time.monotonic()) > 0:
                if (got := self.take_torque(left)) is None:
                    break
                waited = True
                if got[1].seq == self.seq:
                    self._record_latency(got[0])
                    on_time = True
                tau, last_command_at = got[1]["tau"], got[0]
            if waited and on_time:
                self.counters["waited_commands"] += 1
            if not on_time and tau is not None:
                self.counters["late_commands"] += 1
            now = time.monotonic()
            if tau is None or now - last_command_at > self.cfg.command_timeout_s:
                if not self.braked and tau is not None:
                    self.counters["brake_events"] += 1
                    self.log.error("no torque command for %.0f ms: brakes hold the arms", (now - last_command_at) * 1e3)
                self.braked = True
                self.sim.brake()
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
            if late_by > 0:      # slip: the missed deadlines are dropped, the physics is not hurried
                missed = int(late_by // period) + 1
                self.counters["missed_deadlines"] += missed
                deadline += missed * period
            self._account_real_time(time.monotonic())
            self.publish_stats_if_due()

    def _account_real_time(self, now: float) -> None:
        """Rate and real-time factor over each stats period; an overload starts or ends (logged once)."""
        if self._rt_window is None:
            self._rt_window = (now, self.sim.tick)
            return
        wall0, tick0 = self._rt_window
        if now - wall0 < self.cfg.stats_period_s:
            return
        ticks = self.sim.tick - tick0
        self.rate_hz = ticks / (now - wall0)
        self.realtime_factor = self.rate_hz * self.cfg.control_period_s
        over = self.realtime_factor < self.cfg.overload_factor
        if over and not self.overloaded:
            self.counters["overload_events"] += 1
            self.log.warning("real-time overrun: %.0f Hz, %.2f x wall time over the last %.1f s (%d deadlines missed "
                             "so far): the simulation slips behind the wall clock", self.rate_hz, self.realtime_factor,
                             now - wall0, self.counters["missed_deadlines"])
        elif self.overloaded and not over:
            self.log.info("real time kept again: %.0f Hz, %.2f x wall time", self.rate_hz, self.realtime_factor)
        self.overloaded = over
        self._rt_window = (now, self.sim.tick)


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
