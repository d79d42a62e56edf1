"""Sampling inside the lockstep, pure: per-arm episodes and the equilibrium rule, on every tick.

An episode is one posture on one arm of a sampler stack (a lockstep simulator and its PID):

* tick 0, the tick boundary it starts at: the arm is put at the posture (q = posture) moving at the
  approach velocity (qd = 0 unless the job asks for an approach: then +-approach_speed per joint, the
  signs the assignment's approach mask gives, as if it arrived there by motion), its payload set and
  its teleport epoch advanced, so the PID restarts that arm's loop (integral zero, target = the
  posture); with joint friction, how the arm arrives decides where in its friction band it stops;
* ticks e = 1, 2, ...: the state published at each boundary is observed: q, qd and the measured
  torque tau_e (what the PID commanded from state e - 1 of this episode);
* quiet(e), for e >= 2: every |qd| < qd_tol, every change of the motor torque since the last tick
  |u_e - u_(e-1)| < dtau_tol (u: the torque the motors apply, which the controller knows exactly;
  the measured torque carries sensor noise) and every |q - posture| < pos_tol;
* detect mode: settled at the first e where the last window_ticks + 1 observations were all quiet
  (window_ticks = window_s / control period); recorded flagged unsettled at e = timeout_ticks;
  fixed mode (the paper's): recorded at e = fixed_ticks, settled = the detector agrees there.

The sample is (q_e, tau, e, settled) with tau the mean of the measured torque over the final quiet
run (the last window_ticks + 1 observations when it settles; the last measured torque when it ends
unsettled), and the posture id, payload and job token it was assigned with; the simulator adds the exact static torque of q_e. Nothing in it depends on the wall clock, on
which arm of which simulator ran the episode, or on what that arm did before: a posture's row is a
function of the configuration alone (the arms of one model do not interact, and every arm stands
at the same base: shared/ur5/mjcf.py).

The simulator observes a boundary's state after publishing it, while the PID computes (off the
tick's critical path): an arm whose episode ends there starts its next posture at the next boundary.
Assignments wait in a queue (``capacity`` = arms + queue_depth in all) so that this happens whatever
the collector is doing.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from shared.sampling import SettleRule

@dataclass(frozen=True)
class Assignment:
    posture_id: int
    q: np.ndarray          # (6,) rad
    payload: np.ndarray    # (4,) mass kg, CoG xyz m
    token: int
    approach: int = -1     # bit j set: joint j arrives moving +, clear: -; -1: at rest


@dataclass
class Finished:
    """The arms whose episode ended at this tick (arrays over those arms)."""
    arms: np.ndarray
    posture_id: np.ndarray
    token: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    payload: np.ndarray
    ticks: np.ndarray
    settled: np.ndarray
    approach: np.ndarray

    def __len__(self) -> int:
        return len(self.arms)


@dataclass
class Episodes:
    """The episodes of the K arms of one stack, vectorised."""
    arms: int
    period_s: float
    queue_depth: int = 0
    rule: SettleRule = field(default_factory=SettleRule)
    token: int = 0                      # the job whose assignments are taken (0: none)

    def __post_init__(self):
        k = self.arms
        self.queue_depth = self.queue_depth or k
        self.posture_id = np.full(k, -1, dtype=np.int64)   # -1: idle
        self.owner = np.zeros(k, dtype=np.int64)            # the job token of the arm's episode
        self.target = np.zeros((k, 6))
        self.payload = np.zeros((k, 4))
        self.e = np.zeros(k, dtype=np.int64)
        self.quiet_run = np.zeros(k, dtype=np.int64)
        self.prev_tau = np.zeros((k, 6))
        self.sum_tau = np.zeros((k, 6))          # measured torque summed over the current quiet run
        self.approach = np.full(k, -1, dtype=np.int64)
        self._dev = np.empty((k, 18))            # work buffers of observe()
        self._quiet = np.empty((k, 18), bool)
        e = np.zeros(0, dtype=np.int64)
        self._none = Finished(e, e, e, np.zeros((0, 6)), np.zeros((0, 6)), np.zeros((0, 4)), e, np.zeros(0, bool), e)
        self.pending: deque[Assignment] = deque()
        self._set_ticks()

    def _set_ticks(self):
        self.window_ticks, self.timeout_ticks, self.fixed_ticks = self.rule.ticks(self.period_s)
        r = self.rule
        self._tol = np.repeat([r.qd_tol_radps, r.dtau_tol_nm, r.pos_tol_rad], 6)

    # --- the job and its assignments -----------------------------------------------------------
    @property
    def capacity(self) -> int:
        """How many assignments the stack holds at once (arms + queue)."""
        return self.arms + self.queue_depth

    @property
    def busy(self) -> np.ndarray:
        return self.posture_id >= 0

    def set_job(self, token: int, rule: SettleRule) -> bool:
        """Take a job: a new token drops everything of the old one (queue and running episodes).
        Returns False when it is the job already held (nothing changes)."""
        if token == self.token and rule == self.rule:
            return False
        self.abort()
        self.token, self.rule = int(token), rule
        self._set_ticks()
        return True

    def abort(self) -> int:
        """Drop every pending assignment and stop every episode (the arms stay where they are)."""
        n = len(self.pending) + int(self.busy.sum())
        self.pending.clear()
        self.posture_id[:] = -1
        return n

    def free_slots(self) -> int:
        return self.capacity - len(self.pending) - int(self.busy.sum())

    def add(self, assignment: Assignment) -> bool:
        """Queue one assignment of the current job; False (not taken) when it is of another job or
        the stack is full."""
        if assignment.token != self.token or self.token == 0 or self.free_slots() <= 0:
            return False
        self.pending.append(assignment)
        return True

    # --- ticks ---------------------------------------------------------------------------------
    def due(self) -> list[tuple[int, Assignment]]:
        """Start assignments on the idle arms, now (call at a tick boundary, then put those arms at
        their postures, then observe that boundary's state): returns (arm, assignment) pairs."""
        out = []
        for arm in np.flatnonzero(~self.busy):
            if not self.pending:
                break
            a = self.pending.popleft()
            arm = int(arm)
            self.posture_id[arm], self.owner[arm] = a.posture_id, a.token
            self.target[arm], self.payload[arm] = a.q, a.payload
            self.approach[arm] = a.approach
            self.e[arm] = -1          # the state of this boundary (tick 0) is observed as e = 0
            self.quiet_run[arm] = 0
            out.append((arm, a))
        return out

    def observe(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, u: np.ndarray | None = None) -> Finished:
        """The state of a tick boundary as published (q, qd, measured tau, all (K, 6)) and the motor
        torque u applied (default: tau); the episodes that end with it (their arms become idle, to
        start again at the next boundary)."""
        u = tau if u is None else u
        active = self.busy
        self.e += active
        # |qd|, |u - u_prev|, |q - posture| against their tolerances, in one pass over (K, 18).
        dev = self._dev
        dev[:, :6] = qd
        np.subtract(u, self.prev_tau, out=dev[:, 6:12])
        np.subtract(q, self.target, out=dev[:, 12:])
        np.abs(dev, out=dev)
        quiet = np.less(dev, self._tol, out=self._quiet).all(axis=1) & active & (self.e >= 2)
        np.copyto(self.prev_tau, u, where=active[:, None])
        self.quiet_run = (self.quiet_run + 1) * quiet
        self.sum_tau *= quiet[:, None]
        self.sum_tau += tau * quiet[:, None]
        settled = self.quiet_run > self.window_ticks
        if self.rule.mode == "detect":
            done = active & (settled | (self.e >= self.timeout_ticks))
        else:
            done = active & (self.e >= self.fixed_ticks)
        if not done.any():
            return self._none
        arms = np.flatnonzero(done)
        run = self.quiet_run[arms]
        tau_rec = np.where(run[:, None] > 0, self.sum_tau[arms] / np.maximum(run, 1)[:, None], tau[arms])
        out = Finished(arms, self.posture_id[arms].copy(), self.owner[arms].copy(), q[arms].copy(), tau_rec,
                       self.payload[arms].copy(), self.e[arms].copy(), settled[arms].copy(), self.approach[arms].copy())
        self.posture_id[arms] = -1
        return out


def approach_velocity(mask: int, speed_radps: float) -> np.ndarray:
    """(6,) joint velocities of an approach: +speed where bit j of mask is set, -speed where not;
    zero for mask -1 (at rest) or speed 0."""
    if mask < 0 or speed_radps == 0:
        return np.zeros(6)
    return np.where((int(mask) >> np.arange(6)) & 1, speed_radps, -speed_radps)


def start_due(sim, episodes: Episodes) -> None:
    """At a tick boundary, before its state is published: start the assignments due on idle arms of
    the simulator (used by the simulator service and by the in-process reference alike)."""
    due = episodes.due()
    if due:
        speed = episodes.rule.approach_speed_radps
        sim.start_episodes([a for a, _ in due], np.array([x.q for _, x in due]), np.array([x.payload for _, x in due]),
                           np.array([x.posture_id for _, x in due]),
                           np.array([approach_velocity(x.approach, speed) for _, x in due]))
