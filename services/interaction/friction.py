"""Hand guiding on joints with stiction (beyond the paper), pure: no Zenoh, no clock.

On an arm with joint friction the paper's rule has two failure modes. At rest the measured torque
sits anywhere in the friction band (up to +-tau_s away from the model), so thresholds low enough to
feel a gentle push let model error and sensor noise walk the target away (drift), and thresholds
above the band need a push of up to twice the break-away force. And while the arm is guided the
person drags the joints' Coulomb friction and the PID's derivative term along.

The friction-aware rule splits the two phases by what the encoders see:

* at rest (no joint moving) the target does not move at all: the PID holds the stuck arm, so no
  model error or noise can make it drift. A push is first absorbed by friction, as on the passive
  arm, and shows only when a joint breaks away;
* the arm becomes guided when a joint moves (|qd_i| > slip_velocity) the way its torque error
  points (sign(qd_i) = sign(e_i), |e_i| > T_i), and stays guided until no joint has been pushed for
  guided_hold_s. While guided the paper's rule moves the target (q*_i += beta_i e_i dt where
  |e_i| > T_i) and every joint moving with its push gets a target lead
    lead_i = (c_c tau_c,i sign(qd_i) + c_d K_d,i qd_i) / K_p,i,
  clipped to 0.9 of the PID's integral deadband: the PID then pushes the joint along its motion
  with part of its Coulomb friction and of its own derivative term (both fractions < 1, and the
  clip: the lead never drives the arm by itself; a lead beyond the deadband would be integrated into
  a torque that carries the joint on after the push ends);
* when no joint has been pushed for guided_hold_s the target is the measured posture again.

So the force to start the arm is its passive break-away force (at rest the controller adds no
preload of its own), and the force to keep it moving is its friction less the lead. Measured in
docs/handling_results.md (python -m lab.handling friction).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.config import require
from shared.ur5.params import N_JOINTS


@dataclass(frozen=True)
class FrictionSettings:
    """What the rule needs to know of the arm: its Coulomb friction and the PID's gains (6 each)."""
    coulomb_nm: tuple
    kp_nm_per_rad: tuple
    kd_nms_per_rad: tuple
    coulomb_fraction: float = 0.8
    damping_fraction: float = 0.8
    slip_velocity_radps: float = 1e-3
    guided_hold_s: float = 0.2

    def __post_init__(self):
        for name in ("coulomb_nm", "kp_nm_per_rad", "kd_nms_per_rad"):
            v = np.asarray(getattr(self, name), float)
            require(v.shape == (N_JOINTS,) and np.isfinite(v).all() and (v >= 0).all(), f"{name} needs 6 values >= 0")
        require(min(self.kp_nm_per_rad) > 0, "kp_nm_per_rad must be > 0")
        require(0 <= self.coulomb_fraction < 1 and 0 <= self.damping_fraction < 1,
                "coulomb_fraction and damping_fraction must be in [0, 1): more would push the arm on its own")
        require(self.slip_velocity_radps > 0 and self.guided_hold_s > 0, "slip_velocity_radps and guided_hold_s must be > 0")

    @classmethod
    def of_profile(cls, name: str, **overrides) -> "FrictionSettings":
        """The settings for a robot profile of shared/ur5/profiles.py (its friction, its PID tuning)."""
        from shared.ur5.profiles import profile
        p = profile(name)
        kp, _, kd = p.pid_gains()
        return cls(tuple(p.coulomb_nm), tuple(kp), tuple(kd), **overrides)


class FrictionAwareRule:
    """The target update of the friction-aware rule for K arms (see the module docstring)."""

    def __init__(self, settings: FrictionSettings, arms: int, deadband_rad=None):
        self.s = settings
        self.k = arms
        self.tc = np.asarray(settings.coulomb_nm, float)
        self.kp = np.asarray(settings.kp_nm_per_rad, float)
        self.kd = np.asarray(settings.kd_nms_per_rad, float)
        # The lead stays inside the PID's integral deadband: a lead beyond it would be integrated
        # (Ki / Kp = w / 3 per second) into a torque that drives the joint on after the push ends.
        self.max_lead = np.full(N_JOINTS, np.inf) if deadband_rad is None else 0.9 * np.asarray(deadband_rad, float)
        self.guided_s = np.zeros(arms)             # > 0: guided, counting down since the last push
        self._last_lead = np.zeros((arms, N_JOINTS))

    def reset(self, arms_mask=None) -> None:
        m = slice(None) if arms_mask is None else np.asarray(arms_mask, bool)
        self.guided_s[m] = 0.0
        self._last_lead[m] = 0.0

    @property
    def guided(self) -> np.ndarray:
        return self.guided_s > 0

    def lead(self, qd) -> np.ndarray:
        """The target lead (K, 6) [rad] that makes the PID push along the motion."""
        raw = (self.s.coulomb_fraction * self.tc * np.sign(qd) + self.s.damping_fraction * self.kd * qd) / self.kp
        return np.clip(raw, -self.max_lead, self.max_lead)

    def update(self, q, qd, error, over, gain, target, dt_s) -> tuple[np.ndarray, np.ndarray]:
        """New targets (K, 6) and the joints whose error moved them (K, 6 bool), from the measured
        q, qd, the torque error e = tau_hat - tau_meas, where it is over its threshold (K, 6 bool),
        beta and the current target."""
        moving = np.abs(qd) > self.s.slip_velocity_radps
        lead = np.where(moving, self.lead(qd), 0.0)
        # The push is the error itself: the torque the lead adds shows in it as less push, so the
        # lead alone never keeps the arm guided (it would carry an arm along after release).
        pushed = moving & over & (np.sign(qd) == np.sign(error))
        was = self.guided
        self.guided_s = np.where(pushed.any(axis=1), self.s.guided_hold_s, np.maximum(self.guided_s - dt_s, 0.0))
        guided = self.guided
        new = target.copy()
        if guided.any():
            g = guided
            # The paper's rule on the push, plus the lead on the joints moving with it.
            step = np.where(over[g], gain * error[g] * dt_s, 0.0)
            base = target[g] - self._last_lead[g]
            self._last_lead[g] = np.where(pushed[g], lead[g], 0.0)
            new[g] = base + step + self._last_lead[g]
        ended = was & ~guided                 # came to rest: hold where it is
        if ended.any():
            new[ended] = q[ended]
            self._last_lead[ended] = 0.0
        return new, over & guided[:, None]
