"""The nominal kind (``nominal``): the analytic static torque of the published UR5 parameters."""
from __future__ import annotations

import numpy as np

from shared.models.base import Model, _rows_of, least_squares_payload, payload_array, q_array, register
from shared.ur5 import description
from shared.ur5.dh import DEFAULT_PAYLOAD_COG_M


@register
class NominalModel(Model):
    """The nominal analytic gravity compensation an industrial controller computes: the static
    torque of the published UR5 parameters (shared.ur5.statics, MuJoCo's inverse dynamics on our
    MJCF; equal to shared.ur5.dh.static_torque) with the declared payload, knowing nothing of
    unmodelled attachments. No weights: the artifact holds the payload and CoG only.

    predict_torque(q, None) uses the declared payload; predict_torque(q, p) another mass at the same
    CoG; predict_payload inverts tau = tau(q, 0) + p (tau(q, 1) - tau(q, 0)) by least squares."""

    kind = "nominal"
    parameterised = True
    predicts_payload = True
    profile_matters = False

    def __init__(self, payload_kg: float = 0.0, payload_cog_m=DEFAULT_PAYLOAD_COG_M, metadata: dict | None = None):
        from shared.ur5.statics import StaticTorque  # mujoco: only a process that builds a nominal model needs it
        super().__init__(metadata)
        self.payload_kg = float(payload_kg)
        self.payload_cog_m = np.asarray(payload_cog_m, dtype=np.float64).reshape(3)
        self._static = StaticTorque()
        prov = self.metadata.setdefault("provenance", {})
        prov.setdefault("robot", description.describe(None))
        prov.setdefault("payload_cogs_m", [self.payload_cog_m.tolist()])

    def _rows(self, p: np.ndarray) -> np.ndarray:
        return np.column_stack([p, np.tile(self.payload_cog_m, (p.size, 1))])

    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        q = q_array(q)
        if payload_kg is not None and np.ndim(payload_kg) == 2:   # (mass, CoG) rows
            return self._static(q, _rows_of(payload_kg, q.shape[0], self.payload_cog_m))
        p = payload_array(self.payload_kg if payload_kg is None else payload_kg, q.shape[0])
        return self._static(q, self._rows(p))

    def predict_payload(self, q, tau) -> np.ndarray:
        q = q_array(q)
        n = q.shape[0]
        a = self._static(q, self._rows(np.zeros(n)))
        b = self._static(q, self._rows(np.ones(n))) - a
        return least_squares_payload(a, b, np.asarray(tau, dtype=np.float64).reshape(n, 6))

    def describe(self):
        return {"payload_kg": self.payload_kg, "payload_cog_m": self.payload_cog_m.tolist()}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(desc.get("payload_kg", 0.0), desc.get("payload_cog_m", DEFAULT_PAYLOAD_COG_M), meta)

