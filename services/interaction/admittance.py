"""Hand guiding as an admittance (beyond the paper), pure: no Zenoh, no clock.

The paper's rule integrates the torque error into the target joint by joint. On a joint with
stiction that rule cannot be light and stable at once: what moves the target is the torque the
motor no longer has to supply, and while the arm moves that is the push *minus* the friction the
PID now carries. The admittance law instead gives the flange the dynamics of a light virtual body
that the person pushes:

    e      = tau_hat - tau_meas                      the external torque the model sees [Nm]
    e_c,i  = e_i + c_c tau_c,i sign(qd_i) + c_v b_i qd_i     where joint i slips (|qd_i| > slip)
                                                     (friction compensation: the share c < 1 of the
                                                     Coulomb and viscous friction the PID carries
                                                     for the moving joint, from the robot profile)
    e_g,i  = sign(e_c,i) max(|e_c,i| - T_i, 0)       soft deadband: noise and model error below T
    F      = argmin_F sum_i w_i (J_i^T F - e_g,i)^2  the push at the flange (J: the flange's
                                                     translational Jacobian, w_i = 1 / T_i^2)
    M dv/dt = F - D v,   |v| <= v_max, |dv/dt| <= a_max       the virtual body (flange velocity v)
    qd*    = J^+ v                                   joint velocity: the flange along the push
    q*    += qd* dt                                  the target; the PID tracks it

J and the force estimate take every joint (``guided_joints`` = 6); with 3 only the shoulder and
elbow joints place the flange and the wrists hold their angles (measured: less follow on `ur5`).

Guided or at rest, as the friction-aware rule: at rest (no joint slipping with its push) the target
does not move at all, so no noise or model error makes the arm drift, and a push is first held by
friction as on the passive arm: the arm starts at its break-away force. The arm is guided from the
first slip in the direction of its push: a joint whose raw error is over its threshold the way it
slips, or one that breaks away from rest (still for breakaway_rest_s) with its compensated error
over the threshold the way it slips, within breakaway_window_s of the break (see broke_away). It
stays guided until no joint has been pushed for guided_hold_s; then v = 0 and the target is the
measured posture. The compensation acts only on
slipping joints and stays below the friction (c < 1): it never moves a resting arm, and an arm
left alone decelerates (its estimated push is -(1 - c) x its friction).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.config import require
from shared.ur5.dh import flange_jacobian, mass_matrix
from shared.ur5.params import N_JOINTS


MASS_MATRIX_STEP_RAD = 5e-3


@dataclass(frozen=True)
class AdmittanceSettings:
    """The virtual body, its limits and what the law knows of the arm (6 values per joint)."""
    coulomb_nm: tuple
    viscous_nms_per_rad: tuple
    stiction_nm: tuple
    armature_kgm2: tuple = (0.0,) * 6
    torque_filter_hz: float = 0.0
    inertia_fraction: float = 0.8
    mass_kg: float = 3.0
    damping_ns_per_m: float = 80.0
    max_speed_mps: float = 0.25
    max_accel_mps2: float = 3.0
    coulomb_fraction: float = 0.8
    viscous_fraction: float = 0.8
    slip_velocity_radps: float = 1e-3
    guided_hold_s: float = 0.2
    damped_ls_m: float = 0.02
    kp_nm_per_rad: tuple = (0.0,) * 6
    integral_deadband_rad: tuple = (0.0,) * 6
    unload_after_s: float = 0.5
    guided_joints: int = 6
    breakaway_rest_s: float = 0.05
    breakaway_window_s: float = 0.05
    breakaway_starts: bool = True

    def __post_init__(self):
        for name in ("coulomb_nm", "viscous_nms_per_rad", "stiction_nm", "armature_kgm2", "kp_nm_per_rad",
                     "integral_deadband_rad"):
            v = np.asarray(getattr(self, name), float)
            require(v.shape == (N_JOINTS,) and np.isfinite(v).all() and (v >= 0).all(), f"{name} needs 6 values >= 0")
        for name in ("mass_kg", "damping_ns_per_m", "max_speed_mps", "max_accel_mps2", "slip_velocity_radps",
                     "guided_hold_s", "damped_ls_m", "breakaway_rest_s", "breakaway_window_s"):
            require(np.isfinite(getattr(self, name)) and getattr(self, name) > 0, f"{name} must be > 0")
        require(self.torque_filter_hz >= 0, "torque_filter_hz must be >= 0")
        require(self.guided_joints in (3, 6), "guided_joints must be 3 (shoulder and elbow) or 6")
        require(0 <= self.inertia_fraction < 1, "inertia_fraction must be in [0, 1)")
        require(0 <= self.coulomb_fraction < 1 and 0 <= self.viscous_fraction < 1,
                "coulomb_fraction and viscous_fraction must be in [0, 1): more would push the arm on its own")

    @classmethod
    def of_profile(cls, name: str, **overrides) -> "AdmittanceSettings":
        """The settings for a robot profile of shared/ur5/profiles.py (its friction)."""
        from shared.ur5.profiles import profile
        p = profile(name)
        kp, _, _ = p.pid_gains()
        return cls(tuple(p.coulomb_nm), tuple(p.viscous_nms_per_rad), tuple(p.stiction_nm), tuple(p.armature_kgm2),
                   p.torque_filter_hz, kp_nm_per_rad=tuple(kp), integral_deadband_rad=tuple(p.pid_integral_deadband_rad),
                   **overrides)


class AdmittanceRule:
    """The target update of the admittance law for K arms (see the module docstring)."""

    def __init__(self, settings: AdmittanceSettings, arms: int):
        self.s = settings
        self.k = arms
        self.tc = np.asarray(settings.coulomb_nm, float)
        self.b = np.asarray(settings.viscous_nms_per_rad, float)
        self.ts = np.asarray(settings.stiction_nm, float)
        self.law_joints = np.arange(N_JOINTS) < settings.guided_joints
        self.armature = np.asarray(settings.armature_kgm2, float)
        self.qd_prev = None                   # for the acceleration estimate
        self.qdd = np.zeros((arms, N_JOINTS))   # joint acceleration, filtered as the torque is [rad/s^2]
        self._m = np.zeros((arms, N_JOINTS, N_JOINTS))        # M(q) of each arm, at _m_q
        self._m_q = np.full((arms, N_JOINTS), np.inf)
        self.v = np.zeros((arms, 3))          # the virtual body's velocity [m/s]
        self.force_n = np.zeros((arms, 3))    # the push the law saw last tick [N]
        self.guided_s = np.zeros(arms)        # > 0: guided, counting down since the last push
        self.still_s = np.zeros((arms, N_JOINTS))      # how long each joint has not slipped [s]
        self.breakaway_s = np.zeros((arms, N_JOINTS))  # > 0: the joint broke away from rest this recently
        self.breakaway_dir = np.zeros((arms, N_JOINTS))
        # unloading at rest: the target offset inside the PID's integral deadband that brings the
        # motor torque toward the model's static torque (see unload)
        kp = np.asarray(settings.kp_nm_per_rad, float)
        self.unload_max = np.where(kp > 0, 0.9 * np.asarray(settings.integral_deadband_rad, float), 0.0)
        self.kp = np.where(kp > 0, kp, 1.0)
        self.rest_s = np.zeros(arms)
        self.rest_q = np.zeros((arms, N_JOINTS))
        self.rest_error = np.zeros((arms, N_JOINTS))
        self.unloaded = np.zeros(arms, bool)
        # a rest after the payload decisions held the arm (a payload change being decided or
        # absorbed) is not unloaded: its target stays untouched until it is guided or reset again
        self.unload_armed = np.ones(arms, bool)

    def reset(self, arms_mask=None) -> None:
        m = slice(None) if arms_mask is None else np.asarray(arms_mask, bool)
        self.v[m] = 0.0
        self.force_n[m] = 0.0
        self.guided_s[m] = 0.0
        self.still_s[m] = 0.0
        self.breakaway_s[m] = 0.0
        self.qdd[m] = 0.0
        self.qd_prev = None
        self.rest_s[m] = 0.0
        self.unloaded[m] = False
        self.unload_armed[m] = True

    @property
    def guided(self) -> np.ndarray:
        return self.guided_s > 0

    def observe(self, qd, dt_s) -> None:
        """The joint acceleration from the velocity, through the torque sensing's own low-pass (so
        that the inertial torque it predicts arrives when the measured torque shows it)."""
        if self.qd_prev is not None and dt_s > 0:
            raw = (qd - self.qd_prev) / dt_s
            f = self.s.torque_filter_hz
            alpha = 1.0 - np.exp(-2 * np.pi * f * dt_s) if f > 0 else 1.0
            self.qdd += alpha * (raw - self.qdd)
        self.qd_prev = np.array(qd, float, copy=True)

    def compensated(self, q, qd, error) -> np.ndarray:
        """e_c (K, 6): the error plus the share of friction the PID carries for a slipping joint and
        of the arm's own inertial torque M(q) qdd (which the measured torque holds too: without it
        the arm's inertia would read as a push that carries on after release)."""
        moving = np.abs(qd) > self.s.slip_velocity_radps
        ff = self.s.coulomb_fraction * self.tc * np.sign(qd) + self.s.viscous_fraction * self.b * qd
        inertial = np.zeros_like(error)
        busy = np.abs(self.qdd).max(axis=1) > 0
        if self.s.inertia_fraction > 0 and busy.any():
            inertial[busy] = self.s.inertia_fraction * np.einsum("kij,kj->ki", self.inertia(q, busy), self.qdd[busy])
        return error + np.where(moving, ff, 0.0) + inertial

    def unpushed_band_nm(self, qd, thresholds) -> np.ndarray:
        """(K, 6) how far e_c of a joint may lie from 0 with no push on it: the threshold plus, on a
        slipping joint, the friction share the compensation leaves ((1 - c) of its Coulomb and
        viscous friction), on a stuck one its stiction (it rests anywhere in the band)."""
        qd = np.asarray(qd, float)
        moving = np.abs(qd) > self.s.slip_velocity_radps
        left = (1 - self.s.coulomb_fraction) * self.tc + (1 - self.s.viscous_fraction) * self.b * np.abs(qd)
        return np.asarray(thresholds, float) + np.where(moving, left, self.ts)

    def inertia(self, q, arms) -> np.ndarray:
        """M(q) of the given arms (bool mask), recomputed for an arm once it has moved more than
        MASS_MATRIX_STEP_RAD on a joint from where it was computed (M changes by ~1 % there)."""
        stale = arms & (np.abs(q - self._m_q).max(axis=1) > MASS_MATRIX_STEP_RAD)
        if stale.any():
            self._m[stale] = mass_matrix(q[stale], self.armature)
            self._m_q[stale] = q[stale]
        return self._m[arms]

    def flange_force(self, jac, e_g, weights) -> np.ndarray:
        """F (K, 3): weighted least squares of J^T F = e_g (rows of J^T weighted by sqrt(w))."""
        sw = np.sqrt(weights)
        a = np.swapaxes(jac, 1, 2) * sw[:, :, None]                 # (K, 6, 3)
        b = e_g * sw
        ata = np.einsum("kij,kil->kjl", a, a) + 1e-9 * np.eye(3)
        return np.linalg.solve(ata, np.einsum("kij,ki->kj", a, b)[..., None])[..., 0]

    def joint_velocity(self, jac, v) -> np.ndarray:
        """qd* = J^T (J J^T + mu^2 I)^-1 v (K, 6): damped least squares, bounded near singularities."""
        mu2 = self.s.damped_ls_m ** 2
        jjt = np.einsum("kij,klj->kil", jac, jac) + mu2 * np.eye(3)
        return np.einsum("kji,kj->ki", jac, np.linalg.solve(jjt, v[..., None])[..., 0])

    def update(self, q, qd, error, thresholds, gain, target, dt_s, held=None, start=None) -> tuple[np.ndarray, np.ndarray]:
        """New targets (K, 6) and the joints whose push moved them (K, 6 bool), from the measured
        q, qd, the torque error e = tau_hat - tau_meas, the thresholds T (K, 6), beta (6,) and the
        current targets. held (K,) bool: arms the payload decisions hold (their error is a payload
        being decided, or absorbed): not guided, and their next rest is not unloaded. start (K,)
        bool: arms the payload decisions found pushed (at a rest, where no payload explains the
        error): guided from now on their error over the band, moving or not."""
        q, qd, error = (np.asarray(a, float) for a in (q, qd, error))
        t = np.asarray(thresholds, float)
        self.observe(qd, dt_s)
        e_c = self.compensated(q, qd, error)
        moving = np.abs(qd) > self.s.slip_velocity_radps
        # A stuck joint's torque lies anywhere in its friction band: of a push it tells only what
        # exceeds the band; inside it, it constrains nothing (weight 0).
        band = t + np.where(moving, 0.0, self.ts)
        e_g = np.sign(e_c) * np.maximum(np.abs(e_c) - band, 0.0)
        weights = np.where((moving | (e_g != 0)) & self.law_joints, 1.0 / np.maximum(band, 1e-3) ** 2, 0.0)
        e_g = np.where(self.law_joints, e_g, 0.0)
        if start is not None:
            # a push decided at a rest (no payload explains the error): its error over the
            # threshold is the push, band or not (friction bears the rest of it while the PID holds
            # the arm); the arm starts on it and, slipping, goes on as any guided arm
            start = np.asarray(start, bool)
            e_s = np.where(self.law_joints, np.sign(e_c) * np.maximum(np.abs(e_c) - t, 0.0), 0.0)
            e_g[start] = e_s[start]
            weights[start] = np.where(e_s[start] != 0, 1.0 / np.maximum(t[start], 1e-3) ** 2, 0.0)
        # Guided from rest only on the error itself (a slipping joint whose raw error is over its
        # threshold in its direction of motion): the compensation, which follows the motion, would
        # otherwise turn any creep of a resting joint into a push of its own. Once guided, the
        # compensated error keeps it guided (a push below the friction keeps the arm moving).
        raw = moving & (np.abs(error) > t) & (np.sign(qd) == np.sign(error)) & self.law_joints
        kept = moving & (e_g != 0) & (np.sign(qd) == np.sign(e_g))
        was = self.guided
        # A payload put on the flange starts the arm exactly as a push does (its weight accelerates
        # the arm before the measured torque shows it): where the payload decisions must tell the
        # two apart (breakaway_starts off), the arm starts only from its raw error, which they see.
        starts = kept & self.broke_away(moving, qd, dt_s) & self.law_joints if self.s.breakaway_starts else False
        pushed = np.where(was[:, None], kept | raw, raw | starts)
        if start is not None:
            pushed[start] |= e_g[start] != 0
        if held is not None:
            held = np.asarray(held, bool)
            pushed[held] = False
            self.unload_armed &= ~held
        self.guided_s = np.where(pushed.any(axis=1), self.s.guided_hold_s, np.maximum(self.guided_s - dt_s, 0.0))
        guided = self.guided
        new = np.array(target, float, copy=True)
        if guided.any():
            new[guided] = self._body_step(q, guided, e_g, weights, target, dt_s)
        ended = was & ~guided                  # came to rest: hold where it is
        self.unload_armed |= ended
        if ended.any():
            new[ended] = q[ended]
            self.v[ended] = 0.0
            self.force_n[ended] = 0.0
        self.unload(q, moving, error, guided, new, dt_s)
        return new, (e_g != 0) & guided[:, None]

    def _body_step(self, q, g, e_g, weights, target, dt_s) -> np.ndarray:
        """The guided arms' (mask g) virtual body one tick on: the flange force of their push, the
        mass-damper's velocity within the speed and acceleration limits, the targets it moves to."""
        jac = flange_jacobian(q[g]) * self.law_joints          # the wrist columns out: held still
        force = self.flange_force(jac, e_g[g], weights[g])
        self.force_n[g] = force
        # A push against the motion is a release (or a person braking): the body stops at once
        # instead of coasting on the arm's inertia that the compensation does not cancel.
        braking = np.einsum("kx,kx->k", force, self.v[g]) < 0
        self.v[np.flatnonzero(g)[braking]] = 0.0
        accel = (force - self.s.damping_ns_per_m * self.v[g]) / self.s.mass_kg
        norm = np.linalg.norm(accel, axis=1, keepdims=True)
        accel *= np.minimum(1.0, self.s.max_accel_mps2 / np.maximum(norm, 1e-12))
        v = self.v[g] + accel * dt_s
        speed = np.linalg.norm(v, axis=1, keepdims=True)
        self.v[g] = v * np.minimum(1.0, self.s.max_speed_mps / np.maximum(speed, 1e-12))
        return target[g] + self.joint_velocity(jac, self.v[g]) * dt_s

    def broke_away(self, moving, qd, dt_s) -> np.ndarray:
        """(K, 6) the joints that broke away from rest: still for breakaway_rest_s, then slipping one
        way for at most breakaway_window_s. Such a slip is the push's: the PID alone breaks a joint
        loose only toward its target, against the measured external torque (its compensated error
        points against the motion), while a joint that reverses (the PID catching an overshoot)
        was not at rest. A push shows its size in the torque only once the joint slips (the
        friction bore it before), and the PID stops a joint within ~0.1 mrad: the raw error is then
        the push minus the Coulomb friction, which can stay below the threshold, and the arm would
        start only after the PID's catch had wound up against the push (a second break-away)."""
        started = moving & (self.still_s >= self.s.breakaway_rest_s)
        self.breakaway_dir = np.where(started, np.sign(qd), self.breakaway_dir)
        self.breakaway_s = np.where(started, self.s.breakaway_window_s, np.maximum(self.breakaway_s - dt_s, 0.0))
        self.still_s = np.where(moving, 0.0, self.still_s + dt_s)
        return moving & (self.breakaway_s > 0) & (np.sign(qd) == self.breakaway_dir)

    def unload(self, q, moving, error, guided, target, dt_s) -> None:
        """At rest the motor torque sits where the arm's arrival left it in the friction band, and
        friction preloaded against a push makes the arm start late. Once an arm has been at rest
        (not guided, no joint slipping) for unload_after_s, its target is set once to the rest
        posture plus (tau_hat - tau_meas) / K_p per joint, averaged over the rest, clipped to 0.9 of
        the PID's integral deadband (so it is never integrated): the motor torque moves toward the
        static torque by at most K_p x that, between two torques the stuck joint holds (both inside
        its band), so the arm does not move; a push then meets the unloaded band. In place on
        target (K, 6)."""
        if not self.unload_max.any():
            return
        rest = ~guided & ~moving.any(axis=1)
        self.unloaded &= rest
        rest &= self.unload_armed
        fresh = rest & (self.rest_s == 0)
        self.rest_q[fresh] = target[fresh]
        self.rest_error[fresh] = error[fresh]
        self.rest_s = np.where(rest, self.rest_s + dt_s, 0.0)
        a = min(1.0, dt_s / 0.1)                 # 0.1 s average of the error at rest
        self.rest_error[rest] += a * (error[rest] - self.rest_error[rest])
        due = rest & ~self.unloaded & (self.rest_s >= self.s.unload_after_s)
        if due.any():
            offset = np.clip(self.rest_error[due] / self.kp, -self.unload_max, self.unload_max)
            target[due] = self.rest_q[due] + offset
            self.unloaded[due] = True
