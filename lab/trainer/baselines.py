"""The rigid-body baselines (pure): (a) the nominal UR5's static torque and its payload inversion,
(c) least-squares identification of the gravity parameters. Baseline (b), the affine readout, is
Method II's rival and lives beside it (lab.trainer.model_space)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.models import least_squares_payload


def nominal_torque(q, payload_kg, cog_m=None) -> np.ndarray:
    """Baseline (a): the nominal UR5's rigid-body static torque with the declared payload."""
    from shared.ur5.dh import DEFAULT_PAYLOAD_COG_M, static_torque
    q = np.asarray(q, dtype=np.float64)
    p = np.broadcast_to(np.asarray(payload_kg, dtype=np.float64), q.shape[:1])
    return static_torque(q, p, DEFAULT_PAYLOAD_COG_M if cog_m is None else cog_m)


def payload_regressor(q):
    """Y (N, 6, 24) and the payload block Y6 (N, 6, 4) of the gravity regressor."""
    from shared.ur5.dh import gravity_regressor
    y = gravity_regressor(np.asarray(q, dtype=np.float64))
    return y, y[..., 20:24]


@dataclass
class GravityIdentification:
    """Baseline (c): least squares on tau = Y(q) theta + p Y6(q) phi (theta: the 24 raw link parameters,
    phi = (1, c_x, c_y, c_z) per kg of payload), minimum-norm over the unidentifiable directions."""

    theta: np.ndarray
    phi: np.ndarray

    @classmethod
    def fit(cls, q, tau, payload_kg, rcond: float = 1e-10) -> "GravityIdentification":
        y, y6 = payload_regressor(q)
        p = np.broadcast_to(np.asarray(payload_kg, dtype=np.float64), (len(q),))
        varies = np.ptp(p) > 0
        a = np.concatenate([y, p[:, None, None] * y6], axis=2) if varies else y
        sol = np.linalg.lstsq(a.reshape(-1, a.shape[2]), np.asarray(tau, np.float64).reshape(-1),
                              rcond=rcond)[0]
        theta = sol[:24].copy()
        phi = sol[24:] if varies else np.zeros(4)  # a fixed payload is lumped into link 6's theta
        return cls(theta, phi)

    def predict_torque(self, q, payload_kg=0.0) -> np.ndarray:
        y, y6 = payload_regressor(q)
        p = np.broadcast_to(np.asarray(payload_kg, dtype=np.float64), (len(q),))
        return y @ self.theta + p[:, None] * (y6 @ self.phi)

    def predict_payload(self, q, tau) -> np.ndarray:
        """Per posture least squares of tau = Y theta + p Y6 phi."""
        y, y6 = payload_regressor(q)
        return least_squares_payload(y @ self.theta, y6 @ self.phi, tau)


def nominal_payload(q, tau) -> np.ndarray:
    """Baseline (a) for payload: per-posture least squares on tau = tau_nom(q, 0) + p dtau/dp."""
    t0 = nominal_torque(q, 0.0)
    return least_squares_payload(t0, nominal_torque(q, 1.0) - t0, tau)
