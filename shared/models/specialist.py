"""The kinds with a specialist hidden layer and a payload-dependent readout: Method II
(``model_space``, the readout from a generalist ELM) and its affine baseline (``model_space_linear``)."""
from __future__ import annotations

import numpy as np
import torch

from shared.elm import ELM, check_precision
from shared.models.base import (
    Model, ModelCallError, _elm_from, least_squares_payload, payload_array, q_array, register,
)


class _SpecialistModel(Model):
    """A specialist hidden layer h_S(q) shared by all payloads and a readout W_S(p) that depends on the
    payload: tau(q, p) = W_S(p) h_S(q). One payload per call is a plain ELM with readout W_S(p); a
    call with several payloads goes through ``_mixed`` (one pass, no loop over payloads)."""

    parameterised = True

    def readout(self, payload_kg: float) -> np.ndarray:
        """The specialist readout W_S(p) (O, R) for one payload."""
        raise ModelCallError(f"{type(self).__name__} has no readout")

    def _mixed(self, q, p, chunk_rows) -> np.ndarray:
        raise ModelCallError(f"{type(self).__name__} cannot mix payloads")

    def predict_torque(self, q, payload_kg=None, chunk_rows: int | None = None) -> np.ndarray:
        q = q_array(q)
        if payload_kg is None:
            raise ModelCallError(f"a {self.kind!r} model needs payload_kg")
        p = payload_array(payload_kg, q.shape[0])
        if p.size and np.all(p == p[0]):
            return self.specialist.predict_with(q, self.readout(p[0]).T, chunk_rows)
        return self._mixed(q, p, chunk_rows)


@register
class ModelSpaceModel(_SpecialistModel):
    """Method II: the readout W_S(p) = reshape(W_G h_G(p)) comes from the generalist ELM.

    Always predicts in float64: the generalist readout has large, cancelling weights, and float32
    hidden states gave errors of ~0.04 Nm (measured), far above the noise floor."""

    kind = "model_space"

    def __init__(self, specialist: ELM, n_outputs: int, generalist: ELM, metadata: dict | None = None):
        super().__init__(metadata)
        self.specialist, self.n_outputs, self.generalist = specialist, int(n_outputs), generalist
        r = specialist.n_hidden
        if generalist.n_outputs != self.n_outputs * r:
            raise ValueError(f"generalist outputs {generalist.n_outputs} != O * R = {self.n_outputs * r}")
        # (R_G, O*R) -> (R, O, R_G): Z = h_S @ wg -> (N, O, R_G)
        wg = generalist.w_out.reshape(self.n_outputs, r, generalist.n_hidden)
        self._wg = torch.as_tensor(np.ascontiguousarray(wg.transpose(1, 0, 2)).reshape(r, -1), device=specialist.device)

    def readout(self, payload_kg: float) -> np.ndarray:
        return self.generalist.predict(np.array([[float(payload_kg)]]))[0].reshape(self.n_outputs, -1)

    def _mixed(self, q, p, chunk_rows) -> np.ndarray:
        o = self.n_outputs
        hg_all = self.generalist.predict_with(p[:, None], np.eye(self.generalist.n_hidden))  # (N, R_G)

        def post(z, rows):     # z (n, O*R_G) = h_S @ wg; tau_o = sum_g z[o, g] h_G[g]
            return np.einsum("nog,ng->no", z.reshape(z.shape[0], o, -1), hg_all[rows])
        return self.specialist.predict_with(q, self._wg, chunk_rows, post=post, n_out=o)

    def elms(self):
        return [self.specialist, self.generalist]

    def set_precision(self, precision: str) -> "ModelSpaceModel":
        check_precision(precision)
        return super().set_precision("float64")

    def arrays(self):
        arrays = self.specialist.hidden_arrays("spec.")
        arrays.update(self.generalist.hidden_arrays("gen."))
        return arrays

    def describe(self):
        return {"specialist": self.specialist.describe(), "n_outputs": self.n_outputs,
                "generalist": self.generalist.describe()}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(_elm_from(arrays, "spec.", desc.get("specialist", {}), device), desc["n_outputs"],
                   _elm_from(arrays, "gen.", desc.get("generalist", {}), device), meta)


@register
class AffineModel(_SpecialistModel):
    """The readout affine in the payload, W_S(p) = A + p B (baseline (b) of docs/learning.md):
    tau(q, p) = a(q) + p b(q) with a = A h_S(q), b = B h_S(q). Predicts the payload by inverting
    that in closed form (``least_squares_payload``), not bounded to the training payloads."""

    kind = "model_space_linear"
    predicts_payload = True

    def __init__(self, specialist: ELM, n_outputs: int, a, b, metadata: dict | None = None):
        super().__init__(metadata)
        self.specialist, self.n_outputs = specialist, int(n_outputs)
        self.a, self.b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        r = specialist.n_hidden
        if self.a.shape != (self.n_outputs, r) or self.b.shape != (self.n_outputs, r):
            raise ValueError(f"affine readout must be two ({self.n_outputs}, {r}) arrays")
        self._wab = torch.as_tensor(np.concatenate([self.a.T, self.b.T], axis=1), device=specialist.device)  # (R, 2*O)

    def readout(self, payload_kg: float) -> np.ndarray:
        return self.a + float(payload_kg) * self.b

    def _mixed(self, q, p, chunk_rows) -> np.ndarray:
        o = self.n_outputs

        def post(z, rows):     # z (n, 2*O) = h_S @ [A^T B^T]
            return z[:, :o] + p[rows, None] * z[:, o:]
        return self.specialist.predict_with(q, self._wab, chunk_rows, post=post, n_out=o)

    def terms(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(a(q), b(q)), each (N, O): the torque at zero payload and per kg."""
        ab = self.specialist.predict_with(q_array(q), self._wab)
        return ab[:, :self.n_outputs], ab[:, self.n_outputs:]

    def predict_payload(self, q, tau) -> np.ndarray:
        q = q_array(q)
        a, b = self.terms(q)
        return least_squares_payload(a, b, np.asarray(tau, dtype=np.float64).reshape(q.shape[0], self.n_outputs))

    def elms(self):
        return [self.specialist]

    def arrays(self):
        arrays = self.specialist.hidden_arrays("spec.")
        arrays["affine.a"], arrays["affine.b"] = self.a, self.b
        return arrays

    def describe(self):
        return {"specialist": self.specialist.describe(), "n_outputs": self.n_outputs}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(_elm_from(arrays, "spec.", desc.get("specialist", {}), device), desc["n_outputs"],
                   arrays["affine.a"], arrays["affine.b"], meta)

