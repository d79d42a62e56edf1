"""Virtual human: push on a flange with a force profile and report how far the arm followed.

Publishes WRENCH on ahl/<sid>/sim/wrench at rate_hz (the simulator holds the last one), watches
STATE, and prints one JSON report. The force profile runs on the simulator's time (STATE sim time),
so a simulation slower than the wall clock gets the same push. The report: flange displacement at release and at the end (world frame, [m]),
its component along the push, the largest joint speed after release, whether the arm stopped
(flange moved < stop_tol_m over the last half of after_s) and the start force (the force applied
when the flange had first moved 1 mm along the push: with the ramp profile, the force that starts
the arm; null when it never did). Exit code 0 when the arm followed
(component along the push >= min_follow_m) and stopped; 1 otherwise (with --check).
"""
import json
import logging
import sys
import threading
import time

import numpy as np
import zenoh

from services.virtual_human.core import PushConfig, wrench
from shared import codec, ports
from shared.codec import Kind
from shared.config import as_dict
from shared.ports import VIRTUAL_HUMAN
from shared.service import Service, parse, serve
from shared.ur5 import dh

SERVICE = "push"


class PushService(Service):
    """One push with a force profile; the report is its final stats (``self.report``)."""
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: PushConfig, log: logging.Logger, stop_tol_m: float):
        super().__init__(session, cfg, log, VIRTUAL_HUMAN["alive"].at(cfg.sampler_id), None)
        self.stop_tol_m = stop_tol_m
        self.report: dict | None = None

    def run(self, stop) -> None:
        self.report = push(self.session, self.cfg, self.stop_tol_m, stop)

    def stats(self) -> dict:
        return {**self.base_stats(), "report": self.report}


class _Arm:
    """The newest STATE of one sampler stack, and the wrench it is pushed with (VIRTUAL_HUMAN ports)."""

    def __init__(self, session: zenoh.Session, sampler_id: str):
        self.sampler_id = sampler_id
        self._lock = threading.Lock()
        self._newest = None
        self._event = threading.Event()
        self._sub = ports.subscriber(session, VIRTUAL_HUMAN["state"].at(sampler_id), self._on_state)
        self._pub = ports.publisher(session, VIRTUAL_HUMAN["wrench"].at(sampler_id))

    def _on_state(self, sample) -> None:
        raw = sample.payload.to_bytes()
        with self._lock:
            self._newest = raw
        self._event.set()

    def newest(self) -> codec.Message | None:
        with self._lock:
            raw = self._newest
        return None if raw is None else codec.decode(raw, Kind.STATE)

    def wait_state(self, timeout_s: float) -> codec.Message:
        deadline = time.monotonic() + timeout_s
        while (msg := self.newest()) is None:
            if time.monotonic() >= deadline:
                raise TimeoutError(f"no state from sampler {self.sampler_id!r} in {timeout_s} s")
            self._event.clear()
            self._event.wait(min(deadline - time.monotonic(), 0.05))
        return msg

    def wrench(self, rows) -> None:
        self._pub.put(codec.encode(Kind.WRENCH, 0, 0.0, rows))

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()


class _Track:
    """The push's samples on the simulator's clock: a simulation that slips behind the wall clock (a
    loaded machine) gets the same push, in the arm's time, as one that keeps up."""

    def __init__(self, arm: _Arm, cfg: PushConfig, stop):
        self.arm, self.cfg, self.stop = arm, cfg, stop
        self.period = 1.0 / cfg.rate_hz
        self.rows = []   # (sim t since push start, sim time, flange xyz, max |qd|, force applied [N])
        self.wall_limit = time.monotonic() + 10.0 * (cfg.delay_s + cfg.duration_s + cfg.after_s) + 10.0
        self.t0 = 0.0    # sim time of the push's start

    def now(self) -> float:
        """Simulator time since the push's start [s]."""
        if time.monotonic() > self.wall_limit:
            raise TimeoutError("the simulator's time stopped advancing during the push")
        return self.arm.newest().sim_time_s - self.t0

    def stopped(self) -> bool:
        return self.stop is not None and self.stop.is_set()

    def sample(self, t: float, force_n: float) -> None:
        m, k = self.arm.newest(), self.cfg.arm
        self.rows.append((t, m.sim_time_s, *dh.flange_position(m["q"][k]), float(np.abs(m["qd"][k]).max()), force_n))

    def position(self) -> np.ndarray:
        return np.array(self.rows[-1][2:5])

    def hold(self, t_end: float) -> None:
        """Sample, pushing nothing, until t_end."""
        while (t := self.now()) < t_end and not self.stopped():
            self.sample(t, 0.0)
            time.sleep(self.period)


def push(session: zenoh.Session, cfg: PushConfig, stop_tol_m: float = 1e-3, stop=None,
         start_tol_m: float = 1e-3) -> dict:
    arm = _Arm(session, cfg.sampler_id)
    try:
        arms = arm.wait_state(timeout_s=10).arms
        if cfg.arm >= arms:
            raise ValueError(f"arm {cfg.arm} does not exist (K = {arms})")
        track = _Track(arm, cfg, stop)
        track.t0 = track.now() + cfg.delay_s
        track.hold(0.0)
        q_start = arm.newest()["q"][cfg.arm].copy()
        start_pos = track.position() if track.rows else dh.flange_position(q_start)
        end = cfg.duration_s
        d_unit = np.asarray(cfg.direction, float) / np.linalg.norm(cfg.direction)
        while (t := track.now()) < end and not track.stopped():
            w = wrench(cfg, t, arms)
            arm.wrench(w)
            track.sample(t, float(np.linalg.norm(w[cfg.arm, :3])))
            if cfg.release_on_start and (track.position() - start_pos) @ d_unit >= start_tol_m:
                break
            time.sleep(track.period)
        arm.wrench(np.zeros((arms, 6)))
        release_pos = track.position()
        end = min(end, track.rows[-1][0]) if cfg.release_on_start else end
        track.hold(end + cfg.after_s)
        return _report(cfg, np.array(track.rows), start_pos, release_pos, end, q_start, stop_tol_m, start_tol_m)
    finally:
        arm.close()


def _report(cfg: PushConfig, tr: np.ndarray, start_pos, release_pos, end: float, q_start, stop_tol_m: float,
            start_tol_m: float) -> dict:
    """The push's report from its track (rows of _Track), the push having lasted end [s]."""
    d = np.asarray(cfg.direction, float)
    d /= np.linalg.norm(d)
    final = tr[-1, 2:5]
    # The start force: the force applied when the flange had first moved start_tol_m along the push.
    along = (tr[:, 2:5] - start_pos) @ d
    hit = np.flatnonzero((along >= start_tol_m) & (tr[:, 0] >= 0))
    start_force = float(tr[hit[0], 6]) if hit.size else None
    # Stopped: the flange moved less than stop_tol_m between half-way through after_s and the end.
    mid = int(np.searchsorted(tr[:, 0], end + cfg.after_s / 2))
    mid = min(mid, len(tr) - 1)
    moved_late = float(np.linalg.norm(final - tr[mid, 2:5]))
    after = tr[tr[:, 0] >= end]
    return dict(sampler_id=cfg.sampler_id, arm=cfg.arm, profile=cfg.profile, force_n=cfg.force_n,
                direction=d.tolist(), push_s=end,
                displacement_at_release_m=(release_pos - start_pos).tolist(),
                displacement_final_m=(final - start_pos).tolist(),
                along_push_at_release_m=float((release_pos - start_pos) @ d),
                along_push_final_m=float((final - start_pos) @ d),
                after_release_m=float(np.linalg.norm(final - release_pos)),
                moved_in_last_half_m=moved_late, max_qd_after_release_radps=float(after[:, 5].max()),
                final_qd_radps=float(tr[-1, 5]), stopped=bool(moved_late < stop_tol_m),
                start_force_n=start_force, start_tol_m=start_tol_m, q_start=q_start.tolist())


def main(argv=None) -> int:
    def extra(parser):
        parser.add_argument("--min-follow-m", type=float, default=0.01, help="--check: least displacement along the push")
        parser.add_argument("--stop-tol-m", type=float, default=1e-3, help="stopped: moved less than this late after release")
        parser.add_argument("--check", action="store_true", help="exit 1 unless the arm followed and stopped")
    args, cfg, conf, log, stop = parse("ahl-push", __doc__.splitlines()[0], PushConfig, argv,
                                       logger=lambda a: SERVICE, extra=extra)
    stats = serve(conf, cfg, log, "virtual human", lambda session: PushService(session, cfg, log, args.stop_tol_m), stop)
    report = stats["report"]
    if report is None:
        return 1
    report["config"] = as_dict(cfg)
    print(json.dumps(report, indent=2))
    ok = report["along_push_final_m"] >= args.min_follow_m and report["stopped"]
    return 0 if (ok or not args.check) else 1


if __name__ == "__main__":
    sys.exit(main())
