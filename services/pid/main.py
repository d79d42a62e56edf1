"""PID controller service: STATE + TARGET in, TORQUE out, for all K arms of one sampler stack.

Every STATE message is answered by one TORQUE message with the same seq. The integration step is
the configured control period times the ticks since the last state handled (seq difference): never a
difference of floating-point times. A teleport (the state's teleport epoch changed) resets that
arm's integrator and makes the teleported posture its target. A TARGET applies at the state whose
seq reaches the target's seq (0: the next state). Stale state: no valid STATE for
watchdog_timeout_s of wall time -> the PID says so and, having no state, sends nothing. A gap of
more than watchdog_timeout_s between two states (this process was starved) -> that step is not
integrated. seq going back (a new simulator) -> the integrators reset and every arm holds the
posture it is found in.
"""
import logging
import queue
import time

import numpy as np
import zenoh

from services.pid.core import PidConfig, PidCore, target_in_limits
from shared import codec, ports
from shared.codec import STATUS_EPOCH, STATUS_PAYLOAD, CodecError, Kind
from shared.ports import PID
from shared.service import Service, parse, serve

SERVICE = "pid"   # ports: shared/ports.py, PID
TARGET_HORIZON_TICKS = 500_000   # a target for a later tick may name one at most this far ahead
MAX_PENDING_TARGETS = 64


class PidService(Service):
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: PidConfig, log: logging.Logger):
        sid = cfg.sampler_id
        super().__init__(session, cfg, log, PID["alive"].at(sid), PID["stats"].at(sid), cfg.stats_period_s)
        self.core: PidCore | None = None
        self.counters.update(states=0, dropped_states=0, targets=0, stale_events=0, teleport_resets=0, period_mismatch=0)
        self._pending_targets: list[codec.Message] = []
        self.stale = False
        self._last_sim_time = None
        self._last_seq = None
        self._last_tau = None
        self._last_state_wall = None
        self._epochs = None
        self.pub_torque = self.declare(ports.publisher(session, PID["torque"].at(sid)))
        self.targets = self.inbox(PID["target"].at(sid))
        # States are handled on their own receive thread, as they arrive: the state-to-torque path
        # has no hand-over between threads (the main loop only watches for silence and publishes stats).
        self.receive(PID["state"].at(sid), self._on_states)

    def _on_states(self, batch: list[bytes]) -> None:
        """The freshest valid STATE of what arrived is handled; every message is validated (and
        rejections counted); older valid ones are dropped (a real-time loop acts on the freshest)."""
        arms = self.core.arms if self.core else None
        newest = None
        for raw in batch:
            try:
                msg = codec.decode(raw, Kind.STATE, arms)
            except CodecError as e:
                self.rejections.reject("state", e)
                continue
            self.counters["dropped_states"] += newest is not None
            newest = msg
        if newest is not None:
            self.handle_state(newest)

    def _apply_targets(self, seq: int) -> None:
        """Targets due at this state (their seq <= seq), in the order they came; later ones wait."""
        while True:
            try:
                raw = self.targets.get_nowait()
            except queue.Empty:
                break
            try:
                msg = codec.decode(raw, Kind.TARGET, self.core.arms)
                if not target_in_limits(msg["q"]).all():
                    raise CodecError(f"arms {np.flatnonzero(~target_in_limits(msg['q'])).tolist()} outside the joint limits")
                if msg.seq > seq + TARGET_HORIZON_TICKS or len(self._pending_targets) >= MAX_PENDING_TARGETS:
                    raise CodecError(f"seq {msg.seq} is too far ahead of tick {seq} (or too many targets waiting)")
                self._pending_targets.append(msg)
            except CodecError as e:
                self.rejections.reject("target", e)
        due = [m for m in self._pending_targets if m.seq <= seq]
        self._pending_targets = [m for m in self._pending_targets if m.seq > seq]
        for msg in due:
            self.core.set_target(msg["q"])
            self.counters["targets"] += 1

    def handle_state(self, msg: codec.Message) -> None:
        q, qd, epochs = msg["q"], msg["qd"], msg["status"][:, STATUS_EPOCH]
        if self.core is None:
            self.core = PidCore(self.cfg, msg.arms)   # builds the entry hold's model now
            self._epochs = epochs.copy()
            self.log.info("controlling %d arm(s)", msg.arms)
        if self._last_seq is not None and msg.seq == self._last_seq:
            # The simulator offered the same state again: answer the same command, integrate nothing.
            self.pub_torque.put(codec.encode(Kind.TORQUE, msg.seq, msg.sim_time_s, self._last_tau))
            return
        # Simulator ticks are the truth (in lockstep the wall clock says nothing about the arm).
        period = self.cfg.control_period_s
        ticks = 0 if self._last_seq is None else msg.seq - self._last_seq
        dt = ticks * period
        if self._last_seq is not None and ticks <= 0:
            # seq went back: a new simulator. Nothing of the old loop state applies.
            self.counters["stale_events"] += 1
            self.log.warning("simulator seq went back (%d -> %d): integrators reset, holding postures",
                             self._last_seq, msg.seq)
            self.core.reset(q=q)
            self._pending_targets = []
            dt = 0.0
        elif dt > self.cfg.watchdog_timeout_s:
            # States were missed (this process was starved): the integral is still right, but one
            # step of length dt would kick it; integrate nothing this step.
            self.counters["stale_events"] += 1
            self.log.warning("state gap of %.0f ms in simulator time: not integrated", dt * 1e3)
            dt = 0.0
        elif ticks and abs((msg.sim_time_s - self._last_sim_time) - dt) > 1e-6 * max(1, ticks):
            self.counters["period_mismatch"] += 1
            if self.counters["period_mismatch"] == 1:
                self.log.error("the simulator's control period is not control_period_s = %g s (%.6g s per tick): "
                               "set the same period on both", period, (msg.sim_time_s - self._last_sim_time) / ticks)
        moved = epochs != self._epochs
        if moved.any():
            # as PidCore.on_state does; targets due now come after
            self.core.reset(moved, q, msg["status"][:, STATUS_PAYLOAD])
            self.counters["teleport_resets"] += int(moved.sum())
            self._epochs = epochs.copy()
        self._apply_targets(msg.seq)
        tau = self.core.update(q, qd, dt)
        self.pub_torque.put(codec.encode(Kind.TORQUE, msg.seq, msg.sim_time_s, tau))
        self.counters["states"] += 1
        self._last_seq, self._last_sim_time, self._last_tau = msg.seq, msg.sim_time_s, tau
        self._last_state_wall = time.monotonic()
        if self.stale:
            self.log.info("state fresh again")
            self.stale = False

    def stats(self) -> dict:
        return dict(**self.base_stats(), sampler_id=self.cfg.sampler_id, stale=self.stale,
                    arms=self.core.arms if self.core else None)

    def run(self, stop) -> None:
        """The watchdog and the stats; states are handled by their receive thread (_on_states)."""
        check_s = min(0.01, self.cfg.watchdog_timeout_s / 4)
        while not stop.wait(check_s):
            last = self._last_state_wall
            if self.core is not None and not self.stale and last is not None and \
                    time.monotonic() - last > self.cfg.watchdog_timeout_s:
                # No *valid* state for the watchdog period (malformed traffic does not count).
                self.stale = True
                self.log.warning("no state for %.0f ms: sending no torque", self.cfg.watchdog_timeout_s * 1e3)
            self.publish_stats_if_due()


def run(conf: zenoh.Config, cfg: PidConfig, stop, log: logging.Logger) -> dict:
    return serve(conf, cfg, log, "PID", lambda session: PidService(session, cfg, log), stop, nice=cfg.nice)


def main(argv=None) -> None:
    _, cfg, conf, log, stop = parse("ahl-pid", __doc__.splitlines()[0], PidConfig, argv,
                                    logger=lambda a: f"pid[{a.sampler_id or 's0'}]")
    run(conf, cfg, stop, log)


if __name__ == "__main__":
    main()
