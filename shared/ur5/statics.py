"""The exact static torque of one UR5 arm: MuJoCo's inverse dynamics with qvel = qacc = 0.

One loop serves both the simulator's static-torque queryable (its model with the scenario's
attachment; forces the attachment applies besides the motors are subtracted) and the nominal
analytic gravity model (``shared.models.NominalModel``: the published parameters and the declared
payload, nothing else). For a plain arm it equals ``shared.ur5.dh.static_torque`` (the numpy DH
reference; tests/unit/test_model.py) at ~8 us a posture instead of ~4 ms.
"""
from __future__ import annotations

import mujoco
import numpy as np

from shared.ur5.mjcf import build_mjcf, set_payload
from shared.ur5.params import N_JOINTS


class StaticTorque:
    """tau(q, payload) = the motor torque that holds posture q still.

    ``xml``: MJCF of one arm (``build_mjcf(1, ...)``; default: the plain arm). ``extra_forces(model,
    data)`` -> joint torques (6,) or None: torques something else applies at the posture (an
    attachment's spring); the motors need that much less."""

    def __init__(self, xml: str | None = None, extra_forces=None):
        self.model = mujoco.MjModel.from_xml_string(xml or build_mjcf(1))
        self.data = mujoco.MjData(self.model)
        self._payload_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "a0_payload")
        if self._payload_body < 0:
            raise ValueError("the model has no a0_payload body: build it with shared.ur5.mjcf.build_mjcf(1, ...)")
        self._extra = extra_forces

    def __call__(self, q, payload=None) -> np.ndarray:
        """Static torque (N, 6) [Nm] of postures q (N, 6) [rad] with payload rows (N, >= 4: mass kg,
        CoG xyz m in the flange frame); payload None keeps the model's own payload."""
        q = np.asarray(q, dtype=float).reshape(-1, N_JOINTS)
        rows = None if payload is None else np.asarray(payload, dtype=float).reshape(q.shape[0], -1)
        m, d = self.model, self.data
        out = np.empty_like(q)
        for n in range(q.shape[0]):
            if rows is not None:
                set_payload(m, self._payload_body, rows[n, :4])
            d.qpos[:] = q[n]
            d.qvel[:] = 0.0
            d.qacc[:] = 0.0
            mujoco.mj_inverse(m, d)
            out[n] = d.qfrc_inverse
            if self._extra is not None:
                f = self._extra(m, d)
                if f is not None:
                    out[n] -= np.asarray(f, dtype=float)
        return out
