"""The kinds with the payload's inertial parameters (mass and CoG), tau affine in theta = (m, m c):
model space over theta (``inertial_affine``), Method I with the CoG (``input_extension_inertial``)
and rigid-body identification (``inertial_identification``); ``inertial_terms`` gives a(q), B(q)."""
from __future__ import annotations

import numpy as np

from shared.elm import ELM
from shared.models.base import Model, ModelCallError, _elm_from, payload_theta, q_array, register
from shared.models.elm_kinds import InputExtensionModel
from shared.models.nominal import NominalModel
from shared.payload import INERTIAL_TERM_KINDS
from shared.ur5.dh import DEFAULT_PAYLOAD_COG_M, gravity_regressor


class _InertialTerms(Model):
    """A torque model affine in theta: tau(q, theta) = a(q) + B(q) theta (shared.payload).

    predict_torque(q, payload): payload masses (N,) or scalar (at ``default_cog_m``, the simulator's
    default CoG) or rows (N, 4) (mass, CoG); predict_payload(q, tau): the mass of each row by its own
    least squares (from one posture the mass is determined, the CoG only in part: shared.payload).
    A subclass gives ``terms(q) -> (a (N, 6) [Nm], B (N, 6, 4))`` at postures q (N, 6)."""

    parameterised = True
    predicts_payload = True
    default_cog_m = DEFAULT_PAYLOAD_COG_M

    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        q = q_array(q)
        if payload_kg is None:
            raise ModelCallError(f"a {self.kind!r} model needs a payload (masses or (mass, CoG) rows)")
        theta = payload_theta(payload_kg, q.shape[0], self.default_cog_m)
        a, b = self.terms(q)
        return a + np.einsum("njk,nk->nj", b, theta)

    def predict_payload(self, q, tau) -> np.ndarray:
        q = q_array(q)
        a, b = self.terms(q)
        y = np.asarray(tau, dtype=np.float64).reshape(q.shape[0], 6) - a
        # rank 3 per posture: the pseudo-inverse leaves out the moment along gravity, not the mass.
        # rcond: a learned B's fourth singular value is its error (~1e-3 of the first), the third is
        # above 1e-2 of the first at 99.9 % of Table I postures (exact B)
        return np.einsum("nkj,nj->nk", np.linalg.pinv(b, rcond=5e-3), y)[:, 0]


@register
class InertialAffineModel(_InertialTerms):
    """Model space over the payload's inertial parameters: the readout affine in theta,
    W(theta) = W_0 + sum_k theta_k W_k, on one specialist hidden layer h(q):
    a(q) = W_0 h(q), B(q)[:, k] = W_{k+1} h(q). Trained by ridge regression on h(q) x (1, theta)
    (lab.trainer.inertial.train_inertial_affine); payload estimation in closed form (shared.payload)."""

    kind = "inertial_affine"

    def __init__(self, specialist: ELM, w, metadata: dict | None = None, default_cog_m=DEFAULT_PAYLOAD_COG_M):
        super().__init__(metadata)
        self.specialist = specialist
        self.w = np.asarray(w, np.float64)
        if self.w.ndim != 3 or self.w.shape[0] != 5 or self.w.shape[2] != specialist.n_hidden:
            raise ValueError(f"inertial readout must be (5, O, {specialist.n_hidden}), got {self.w.shape}")
        self.n_outputs = self.w.shape[1]
        self.default_cog_m = np.asarray(default_cog_m, np.float64).reshape(3)
        # (R, 5 O): z = h @ w_t, z.reshape(N, 5, O): a = z[:, 0], B[:, :, k] = z[:, k + 1]
        self._w_t = np.ascontiguousarray(self.w.transpose(2, 0, 1).reshape(specialist.n_hidden, -1))

    def terms(self, q):
        z = self.specialist.predict_with(q_array(q), self._w_t).reshape(-1, 5, self.n_outputs)
        return z[:, 0], z[:, 1:].transpose(0, 2, 1)

    def predict_torque(self, q, payload_kg=None, chunk_rows: int | None = None) -> np.ndarray:
        q = q_array(q)
        if payload_kg is None:
            raise ModelCallError(f"a {self.kind!r} model needs a payload (masses or (mass, CoG) rows)")
        ext = np.column_stack([np.ones(q.shape[0]), payload_theta(payload_kg, q.shape[0], self.default_cog_m)])
        o = self.n_outputs

        def post(z, rows):     # z (n, 5 O): tau = sum_k (1, theta)_k z[:, k]
            return np.einsum("nko,nk->no", z.reshape(z.shape[0], 5, o), ext[rows])
        return self.specialist.predict_with(q, self._w_t, chunk_rows, post=post, n_out=o)

    def elms(self):
        return [self.specialist]

    def arrays(self):
        arrays = self.specialist.hidden_arrays("spec.")
        arrays["inertial.w"] = self.w
        return arrays

    def describe(self):
        return {"specialist": self.specialist.describe(), "n_outputs": self.n_outputs,
                "theta": ["m_kg", "m_cx_kgm", "m_cy_kgm", "m_cz_kgm"],
                "default_payload_cog_m": self.default_cog_m.tolist()}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(_elm_from(arrays, "spec.", desc.get("specialist", {}), device), arrays["inertial.w"], meta,
                   desc.get("default_payload_cog_m", DEFAULT_PAYLOAD_COG_M))


@register
class InertialInputExtensionModel(InputExtensionModel):
    """Method I extended by the CoG: one ELM (q, m, m c_x, m c_y, m c_z) -> tau. Payload masses
    alone are taken at ``default_cog_m`` (the simulator's default)."""

    kind = "input_extension_inertial"
    default_cog_m = DEFAULT_PAYLOAD_COG_M

    payload_needed = "a payload (masses or (mass, CoG) rows)"

    def payload_columns(self, payload_kg, n: int) -> np.ndarray:
        """(n, 4): theta = (m, m c) of each row."""
        return payload_theta(payload_kg, n, self.default_cog_m)


@register
class InertialIdentificationModel(_InertialTerms):
    """Least-squares identification with the payload's CoG (baseline (c) extended): the 24 raw link
    parameters theta_L identified from data with known payloads (lab.trainer.inertial), the payload's
    theta through the same regressor: a(q) = Y(q) theta_L, B(q) = Y_6(q) (columns 20:24 of
    shared.ur5.dh.gravity_regressor, the flange body's). Knows nothing the rigid-body model cannot
    express (an attachment's spring)."""

    kind = "inertial_identification"

    def __init__(self, theta_links, metadata: dict | None = None):
        super().__init__(metadata)
        self.theta_links = np.asarray(theta_links, np.float64).reshape(24)

    def terms(self, q):
        y = gravity_regressor(q_array(q))
        return y @ self.theta_links, y[..., 20:24].copy()

    def arrays(self):
        return {"ident.theta_links": self.theta_links}

    def describe(self):
        return {"theta_links": "24 raw link parameters (m, m c) per link, shared.ur5.dh"}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(arrays["ident.theta_links"], meta)


def inertial_terms(model: Model, q) -> tuple[np.ndarray, np.ndarray]:
    """(a (N, 6), B (N, 6, 4)) of a model affine in the payload's theta (kinds in
    shared.payload.INERTIAL_TERM_KINDS); the nominal model's from its static torque, which is
    affine in theta: a = tau(q, 0), B[:, :, 0] = tau(q, (1, 0)) - a, B[:, :, k] = tau(q, (1, e_k)) - tau(q, (1, 0))."""
    q = q_array(q)
    if isinstance(model, _InertialTerms):
        return model.terms(q)
    if isinstance(model, NominalModel):
        n = q.shape[0]
        rows = [np.zeros(4), np.array([1.0, 0, 0, 0]), np.array([1.0, 1, 0, 0]), np.array([1.0, 0, 1, 0]),
                np.array([1.0, 0, 0, 1])]
        t = [model._static(q, np.tile(r, (n, 1))) for r in rows]
        b = np.stack([t[1] - t[0]] + [t[k] - t[1] for k in (2, 3, 4)], axis=2)
        return t[0], b
    raise ModelCallError(f"a {model.kind!r} model is not affine in the payload's mass and CoG "
                         f"(kinds that are: {', '.join(INERTIAL_TERM_KINDS)})")

