"""Vectorised PID position control of K arms, pure: time and state are passed in.

tau = Kp e + Ki integral(e) - Kd qd  (derivative on measurement: no kick when the target jumps),
saturated at the UR5 limits. No gravity feed-forward: as in the paper, the integrator carries the
load. Anti-windup: the integral only grows while the output is unsaturated (or the error unwinds
it), and it is clamped so Ki * integral alone never exceeds the torque limit. An integral deadband
(|e| below it: nothing integrated) stops the hunting an integrator and joint stiction cause together
(the arm sticks a little off its target; the integral would ramp until it breaks away, again and
again); 0 (the ideal profile) integrates everything.

Entry hold (the robot profile's pid_entry_hold, or entry_hold): an arm put at a posture restarts
with its integral at Ki^-1 times the nominal static torque there with the payload its STATUS reports
(shared/ur5/statics.py), not at zero: the loop starts as a controller that carried the arm in, with no
sag first.

Gains: a triple pole at omega on the robot profile's nominal joint inertias (armature included),
Kp = 3 I w^2, Ki = I w^3, Kd = 3 I w (shared/ur5/profiles.py); each can be set instead.
"""
from dataclasses import dataclass, field

import numpy as np

from shared.config import require
from shared.limits import rows_in_joint_limits
from shared.ur5.params import N_JOINTS, TORQUE_LIMIT_NM
from shared.ur5.profiles import PROFILE_NAMES, profile

# The ideal profile's tuning: a triple pole at 40 rad/s on nominal inertias with armature 0.1 kg m^2
# was stable over 300 random postures at a 2 ms step (ur5.md); omega >= 60 went unstable for some.
DEFAULT_KP, DEFAULT_KI, DEFAULT_KD = profile("ideal").pid_gains()


@dataclass(frozen=True)
class PidConfig:
    SECTION = "pid"
    sampler_id: str = field(default="s0", metadata={"help": "sampler stack id"})
    profile: str = field(default="ideal", metadata={"help": f"robot profile whose tuning and period to use: {' | '.join(PROFILE_NAMES)}"})
    kp_nm_per_rad: tuple[float, ...] = field(default=(), metadata={"help": "proportional gains (empty: the profile's)"})
    ki_nm_per_rad_s: tuple[float, ...] = field(default=(), metadata={"help": "integral gains (empty: the profile's)"})
    kd_nms_per_rad: tuple[float, ...] = field(default=(), metadata={"help": "derivative gains, on measurement (empty: the profile's)"})
    integral_deadband_rad: tuple[float, ...] = field(default=(), metadata={"help": "per joint: no integration while |error| is below this (empty: the profile's)"})
    entry_hold: bool | None = field(default=None, metadata={"help": "an arm put at a posture restarts with the integral holding the nominal static torque (empty: the profile's)"})
    torque_limit_nm: tuple[float, ...] = field(default=tuple(TORQUE_LIMIT_NM), metadata={"help": "saturation"})
    control_period_s: float | None = field(default=None, metadata={"help": "the simulator's control period: dt of one tick, must match the simulator's (empty: the profile's)"})
    watchdog_timeout_s: float = field(default=0.05, metadata={"help": "state older than this in sim time or wall time is stale"})
    stats_period_s: float = field(default=1.0, metadata={"help": "period of the stats message"})
    nice: int = field(default=-10, metadata={"help": "nice increment of the process: the loop must not starve (0: leave)"})

    def __post_init__(self):
        require(self.profile in PROFILE_NAMES, f"profile must be one of {PROFILE_NAMES}, got {self.profile!r}")
        prof = profile(self.profile)
        kp, ki, kd = prof.pid_gains()
        for name, value in (("kp_nm_per_rad", kp), ("ki_nm_per_rad_s", ki), ("kd_nms_per_rad", kd)):
            if not getattr(self, name):
                object.__setattr__(self, name, tuple(float(x) for x in value))
        deadband = self.integral_deadband_rad or prof.pid_integral_deadband_rad
        object.__setattr__(self, "integral_deadband_rad",
                           tuple(float(x) for x in np.broadcast_to(np.asarray(deadband, float), (N_JOINTS,))))
        if self.control_period_s is None:
            object.__setattr__(self, "control_period_s", prof.control_period_s)
        if self.entry_hold is None:
            object.__setattr__(self, "entry_hold", bool(prof.pid_entry_hold))
        require(min(self.integral_deadband_rad) >= 0, "integral_deadband_rad must be >= 0")
        require(-20 <= self.nice <= 0, f"nice must be in -20..0, got {self.nice}")
        for name in ("kp_nm_per_rad", "ki_nm_per_rad_s", "kd_nms_per_rad", "torque_limit_nm"):
            v = getattr(self, name)
            require(len(v) == N_JOINTS, f"{name} needs {N_JOINTS} values, got {len(v)}")
            require(all(np.isfinite(x) and x >= 0 for x in v), f"{name} must be finite and >= 0, got {v}")
        require(all(np.asarray(self.torque_limit_nm) <= TORQUE_LIMIT_NM + 1e-9),
                f"torque_limit_nm may not exceed the UR5 limits {tuple(TORQUE_LIMIT_NM)}")
        require(self.watchdog_timeout_s > 0, f"watchdog_timeout_s must be > 0, got {self.watchdog_timeout_s}")
        require(self.control_period_s > 0, f"control_period_s must be > 0, got {self.control_period_s}")
        require(self.stats_period_s > 0, "stats_period_s must be > 0")


def target_in_limits(target: np.ndarray) -> np.ndarray:
    """Per arm: True where the (finite) target lies inside the joint limits, or the row is all NaN."""
    return rows_in_joint_limits(target)


class PidCore:
    """State of K arms' PID loops. Call update(q, qd, dt) once per tick."""

    def __init__(self, cfg: PidConfig, arms: int, static=None):
        """static(q (N, 6), payload (N, 4)) -> (N, 6): the nominal static torque the entry hold loads
        (default: shared.ur5.statics.StaticTorque of the plain arm, built here when the entry hold is on)."""
        self.cfg = cfg
        self.arms = arms
        self.kp = np.asarray(cfg.kp_nm_per_rad)
        self.ki = np.asarray(cfg.ki_nm_per_rad_s)
        self.kd = np.asarray(cfg.kd_nms_per_rad)
        self.limit = np.asarray(cfg.torque_limit_nm)
        self.deadband = np.asarray(cfg.integral_deadband_rad)
        self._no_deadband = not self.deadband.any()
        # Integral clamp: Ki * integral within the limit (joints with Ki = 0 keep no integral).
        with np.errstate(divide="ignore"):
            self.integral_max = np.where(self.ki > 0, self.limit / np.where(self.ki > 0, self.ki, 1), 0.0)
        self.integral = np.zeros((arms, N_JOINTS))
        self.target = np.full((arms, N_JOINTS), np.nan)  # NaN: latch the current posture on next update
        self._holding = True
        self._static = static
        if self._static is None and cfg.entry_hold:
            # Built now, not at the first teleport: importing MuJoCo and compiling the arm inside
            # the torque loop stalled it ~100 ms (the real-time simulator braked).
            from shared.ur5.statics import StaticTorque
            self._static = StaticTorque()

    def entry_integral(self, q: np.ndarray, payload: np.ndarray) -> np.ndarray:
        """(N, 6): the integral whose Ki term is the nominal static torque of postures q with payload
        rows (mass kg, CoG xyz m), within the integral clamp."""
        if self._static is None:   # entry_integral called with the entry hold off
            from shared.ur5.statics import StaticTorque
            self._static = StaticTorque()
        tau = self._static(q, payload)
        ki = np.where(self.ki > 0, self.ki, 1.0)
        return np.clip(np.where(self.ki > 0, tau / ki, 0.0), -self.integral_max, self.integral_max)

    def reset(self, arms_mask=None, q=None, payload=None) -> None:
        """Restart the masked arms' loops: target q (or 'hold current'), integral zero - or, with the
        entry hold and q and the payload rows (K, 4) given, holding the static torque at q."""
        mask = np.ones(self.arms, bool) if arms_mask is None else np.asarray(arms_mask, bool)
        self.integral[mask] = 0.0
        if self.cfg.entry_hold and q is not None and payload is not None and mask.any():
            qm = np.asarray(q, dtype=float).reshape(self.arms, -1)[mask]
            self.integral[mask] = self.entry_integral(qm, np.asarray(payload, dtype=float).reshape(self.arms, -1)[mask, :4])
        self.target[mask] = np.nan if q is None else np.asarray(q, dtype=float).reshape(self.arms, -1)[mask]
        self._holding = self._holding or q is None

    def set_target(self, target: np.ndarray) -> np.ndarray:
        """Take a (K, 6) target; NaN rows mean hold the current posture. Returns per-arm accepted mask.

        Rows outside the joint limits are rejected (previous target kept)."""
        target = np.asarray(target, dtype=float).reshape(self.arms, N_JOINTS)
        ok = target_in_limits(target)
        self.target[ok] = target[ok]
        self._holding = self._holding or bool(np.isnan(target[ok]).any())
        return ok

    def on_state(self, q: np.ndarray, qd: np.ndarray, moved: np.ndarray, dt_s: float,
                 payload: np.ndarray) -> np.ndarray:
        """One tick from a state: arms that moved (their teleport epoch changed) restart their loop at
        the posture they were put in (target = that posture; see reset for the integral; payload: the
        STATE's payload columns), then update. The service does the same, with the targets due at
        that state set between the two."""
        if moved.any():
            self.reset(moved, q, payload)
        return self.update(q, qd, dt_s)

    def update(self, q: np.ndarray, qd: np.ndarray, dt_s: float) -> np.ndarray:
        """One control step; returns the torque command (K, 6)."""
        if self._holding:
            hold = np.isnan(self.target[:, 0])
            self.target[hold] = q[hold]
            self._holding = False
        error = self.target - q
        pd = self.kp * error - self.kd * qd
        integrated = error if self._no_deadband else np.where(np.abs(error) > self.deadband, error, 0.0)
        candidate = np.clip(self.integral + integrated * dt_s, -self.integral_max, self.integral_max)
        unsat = pd + self.ki * candidate
        # Anti-windup: keep the old integral where the output saturates and the error pushes further.
        winding = (np.abs(unsat) > self.limit) & (error * unsat > 0)
        self.integral = np.where(winding, self.integral, candidate)
        return np.clip(pd + self.ki * self.integral, -self.limit, self.limit)
