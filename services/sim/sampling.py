"""Sampling inside the lockstep, pure: per-arm episodes and the equilibrium rule, on every tick.

An episode is one posture on one arm of a sampler stack (a lockstep simulator and its PID):

* tick 0, the tick boundary it starts at: the arm is put at the posture (q = posture) moving at the
  approach velocity (qd = 0 unless the job asks for an approach: then +-approach_speed per joint, the
  signs the assignment's approach mask gives, as if it arrived there by motion), its payload set and
  its teleport epoch advanced, so the PID restarts that arm's loop (integral zero, target = the
  posture); with joint friction, how the arm arrives decides where in its friction band it stops;
* ticks e = 1, 2, ...: the state published at each boundary is observed: q, qd and the measured
  torque tau_e (what the PID commanded from state e - 1 of this episode);
* quiet(e), for e >= 2: on every joint |qd| < qd_tol, |q - posture| < pos_tol, and the motor torque
  steady, |u_e - u_(e-1)| < dtau_tol (u: the torque the motors apply, which the controller knows
  exactly; the measured torque carries sensor noise) - or, on an arm with joint friction, the joint
  held: its encoder reading unchanged since the last tick and |qd| < HELD_QD_RADPS (stiction holds
  it still while the integrator ramps the torque inside the friction band; it is at rest all the
  same);
* detect mode: settled at the first e where the last window_ticks + 1 observations were all quiet
  (window_ticks = window_s / control period); recorded flagged unsettled at e = timeout_ticks;
  fixed mode (the paper's): recorded at e = fixed_ticks, settled = the detector agrees there.

Two-sided (rule.sides = 2): when the first rest is found the arm starts the same posture again at
the next boundary, arriving with the opposite approach (every joint's sign flipped; its own noise
stream), and the sample is the mean of the two rests: q and tau the means, band = |tau_a - tau_b| / 2
per joint (the friction band's half-width as the two approaches found it), e the ticks of both,
settled only if both were; a one-sided sample's band is -1 (not measured).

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

SECOND_SIDE_NOISE_KEY = 1 << 40     # above every posture id
# A joint held by stiction: slower than this, less than an encoder count (6 urad on ur5) in a settle
# window, where friction is at its break-away level (the ur5 profile's Stribeck velocity).
HELD_QD_RADPS = 1e-4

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
    band: np.ndarray       # (n, 6) half-width of the two rests [Nm]; -1: one-sided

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
    friction: bool = False              # the arm has joint friction: a joint held still by it is quiet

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
        self.prev_q = np.full((k, 6), np.nan)
        # Two-sided: the side an arm is on (0, 1) and what its first rest gave.
        self.side = np.zeros(k, dtype=np.int64)
        self.first_q, self.first_tau = np.zeros((k, 6)), np.zeros((k, 6))
        self.first_ticks, self.first_settled = np.zeros(k, dtype=np.int64), np.zeros(k, bool)
        self.first_approach = np.full(k, -1, dtype=np.int64)
        self.again: list[tuple[int, Assignment]] = []     # arms to start their second side next boundary
        self.waiting = np.zeros(k, bool)                  # ... observed no more until then
        self._dev = np.empty((k, 18))            # work buffers of observe()
        self._quiet = np.empty((k, 18), bool)
        e = np.zeros(0, dtype=np.int64)
        self._none = Finished(e, e, e, np.zeros((0, 6)), np.zeros((0, 6)), np.zeros((0, 4)), e, np.zeros(0, bool), e,
                              np.zeros((0, 6)))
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
        self.again.clear()
        self.waiting[:] = False
        self.posture_id[:] = -1
        return n

    @property
    def out_of_work(self) -> bool:
        """A job in hand and nothing of it left here: no episode running, none queued."""
        return self.token != 0 and not self.pending and not self.again and not self.busy.any()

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
        for arm, a in self.again:          # second sides first: their arms are still busy
            self._begin(arm, a)
            out.append((arm, a))
        self.again.clear()
        self.waiting[:] = False
        for arm in np.flatnonzero(~self.busy):
            if not self.pending:
                break
            a = self.pending.popleft()
            arm = int(arm)
            self.posture_id[arm], self.owner[arm] = a.posture_id, a.token
            self.target[arm], self.payload[arm] = a.q, a.payload
            self.side[arm] = 0
            self._begin(arm, a)
            out.append((arm, a))
        return out

    def _begin(self, arm: int, a: Assignment) -> None:
        self.approach[arm] = a.approach
        self.e[arm] = -1          # the state of this boundary (tick 0) is observed as e = 0
        self.quiet_run[arm] = 0
        self.prev_q[arm] = np.nan

    def observe(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, u: np.ndarray | None = None) -> Finished:
        """The state of a tick boundary as published (q, qd, measured tau, all (K, 6)) and the motor
        torque u applied (default: tau); the episodes that end with it (their arms become idle, to
        start again at the next boundary)."""
        u = tau if u is None else u
        active = self.busy & ~self.waiting
        self.e += active
        # |qd|, |u - u_prev|, |q - posture| against their tolerances, in one pass over (K, 18).
        dev = self._dev
        dev[:, :6] = qd
        np.subtract(u, self.prev_tau, out=dev[:, 6:12])
        np.subtract(q, self.target, out=dev[:, 12:])
        np.abs(dev, out=dev)
        below = np.less(dev, self._tol, out=self._quiet)
        if self.friction:
            # held by stiction (encoder still, not creeping): the torque may ramp inside the band
            below[:, 6:12] |= (q == self.prev_q) & (dev[:, :6] < HELD_QD_RADPS)
            np.copyto(self.prev_q, q, where=active[:, None])
        quiet = below.all(axis=1) & active & (self.e >= 2)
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
        q_rec, ticks, ok, mask = q[arms].copy(), self.e[arms].copy(), settled[arms].copy(), self.approach[arms].copy()
        band = np.full((len(arms), 6), -1.0)
        if self.rule.sides == 2:
            first = self.side[arms] == 0
            for j in np.flatnonzero(first):      # first rest: keep it, start the other side next boundary
                arm = int(arms[j])
                self.first_q[arm], self.first_tau[arm] = q_rec[j], tau_rec[j]
                self.first_ticks[arm], self.first_settled[arm] = ticks[j], ok[j]
                self.first_approach[arm], self.side[arm] = mask[j], 1
                self.waiting[arm] = True
                self.again.append((arm, Assignment(int(self.posture_id[arm]), self.target[arm], self.payload[arm],
                                                   int(self.owner[arm]), opposite(int(mask[j])))))
            second = ~first
            arms, q_rec, tau_rec, ticks, ok = arms[second], q_rec[second], tau_rec[second], ticks[second], ok[second]
            if not len(arms):
                return self._none
            band = np.abs(tau_rec - self.first_tau[arms]) / 2
            q_rec = (q_rec + self.first_q[arms]) / 2
            tau_rec = (tau_rec + self.first_tau[arms]) / 2
            ticks, ok, mask = ticks + self.first_ticks[arms], ok & self.first_settled[arms], self.first_approach[arms].copy()
        out = Finished(arms, self.posture_id[arms].copy(), self.owner[arms].copy(), q_rec, tau_rec,
                       self.payload[arms].copy(), ticks, ok, mask, band)
        self.posture_id[arms] = -1
        return out


def opposite(mask: int) -> int:
    """The approach mask with every joint's direction flipped."""
    return (~int(mask)) & 0b111111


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
        # A second side draws its own noise stream: key posture id + SECOND_SIDE_NOISE_KEY.
        keys = [x.posture_id + (SECOND_SIDE_NOISE_KEY if episodes.side[arm] else 0) for arm, x in due]
        sim.start_episodes([a for a, _ in due], np.array([x.q for _, x in due]), np.array([x.payload for _, x in due]),
                           np.array(keys, dtype=np.int64), np.array([approach_velocity(x.approach, speed) for _, x in due]))
