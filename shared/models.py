"""Equilibrium models: the kinds, their uniform interface, and the artifact format.

Shared by the trainer (which builds them), the model server (which serves them) and the interaction
service (which evaluates them every tick). Every kind is a ``Model`` registered in ``KINDS``::

    kind                 predicts                                   parameterised by payload
    fixed                q -> tau at the payload it was trained with   no
    input_extension      (q, payload) -> tau  (Method I)               yes
    payload_predictor    (q, tau) -> payload  (the paper's predictor)  -
    model_space          (q, payload) -> tau  (Method II, generalist)  yes
    model_space_linear   tau = a(q) + p b(q)  (affine readout),         yes
                         and payload by inverting it in closed form
    nominal              the analytic static torque of the published    yes (the declared one when
                         UR5 parameters (no weights), and payload        none is given)
                         by inverting it
    inertial_affine      tau = a(q) + B(q) theta, theta = (m, m c)      yes: masses or (mass, CoG)
                         (model space over mass and CoG), payload       rows
                         estimation in closed form (shared.payload)
    input_extension_inertial  (q, m, m c) -> tau (Method I with CoG)    yes: masses or rows
    inertial_identification   LS-identified link parameters, payload    yes: masses or rows
                         through the rigid-body regressor
    friction_band        (q, payload) -> the friction band's          yes (the mass)
                         half-width per joint (predict_band; no
                         torque, no payload), learned per joint or
                         a constant where the band does not vary

Uniform interface::

    model.kind, model.metadata (the artifact's JSON), model.parameterised
    model.predict_torque(q (N,6) [rad], payload_kg (N,) | float | None) -> (N,6) [Nm]
        (the inertial kinds and nominal also take payload rows (N, 4) | (1, 4): mass kg, CoG xyz m)
    model.predict_payload(q (N,6) [rad], tau (N,6) [Nm]) -> (N,) [kg]
    model.robot              the robot description it was made for (shared.ur5.description) or None
    model.payload_range_kg   (min, max) of the payloads its training data held, or None
    model.profile_matters    False only for the nominal kind (it knows the arm, not the profile)

A call a model cannot answer raises ``ModelCallError`` (a ValueError): a fixed-payload model asked
about another payload, a parameterised one asked without a payload, a torque model asked for a
payload and the reverse.

Both payload inversions use ``least_squares_payload``: for a model affine in the payload mass,
tau_hat(p) = a(q) + p b(q), the payload that best explains a measured tau over the six joints is
p = b . (tau - a) / (b . b) (NaN where b = 0: the payload moves no joint).

Artifacts: ``<name>.npz`` (weights, plain arrays, no pickle) + ``<name>.json`` (metadata: kind,
version, the ELM description(s), the weights' sha256, and ``provenance``: the datasets with their
content hashes, payload range and CoGs, the robot description, the training settings).
``artifact_bytes`` / ``load_artifact_bytes`` work on bytes (what the model server sends);
``save_artifact`` / ``load_artifact`` on files (``path``: a stem, ``.json``/``.npz`` name, or a directory
holding ``model.npz`` + ``model.json``).
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from shared.elm import ELM, check_precision
from shared.payload import INERTIAL_TERM_KINDS, theta_from_rows
from shared.ur5 import description
from shared.ur5.dh import DEFAULT_PAYLOAD_COG_M

ARTIFACT_VERSION = 1
# Tolerance for "same payload" when a fixed-payload model is asked about a payload.
FIXED_PAYLOAD_TOL_KG = 1e-6
# |b|^2 below this [Nm^2/kg^2]: the payload moves no joint, no payload can be inferred.
PAYLOAD_SENSITIVITY_MIN = 1e-12


class ModelCallError(ValueError):
    """The model cannot answer this call (see the module docstring)."""


def least_squares_payload(a, b, tau) -> np.ndarray:
    """p (N,) minimising |a + p b - tau|^2 per row, for a, b, tau (N, J); NaN where b = 0."""
    a, b, tau = (np.asarray(x, dtype=np.float64) for x in (a, b, tau))
    den = np.sum(b * b, axis=-1)
    num = np.sum(b * (tau - a), axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > PAYLOAD_SENSITIVITY_MIN, num / den, np.nan)


def q_array(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != 6:
        raise ModelCallError(f"expected q of shape (N, 6) [rad], got {q.shape}")
    return q


def payload_array(payload_kg, n: int) -> np.ndarray:
    p = np.asarray(payload_kg, dtype=np.float64).reshape(-1)
    if p.size == 1:
        p = np.full(n, float(p[0]))
    if p.shape != (n,):
        raise ModelCallError(f"payload_kg must be a scalar or shape ({n},), got {np.shape(payload_kg)}")
    return p


# ----------------------------------------------------------------------------------------------------
# The kinds
# ----------------------------------------------------------------------------------------------------
KINDS: dict[str, type["Model"]] = {}


def register(cls):
    KINDS[cls.kind] = cls
    return cls


class Model:
    """Base of every kind (see the module docstring)."""

    kind = ""
    parameterised = False     # predict_torque needs (or accepts) a payload
    predicts_torque = True
    predicts_payload = False
    profile_matters = True    # learned from data of one robot profile

    def __init__(self, metadata: dict | None = None):
        self.metadata = dict(metadata or {})

    # the interface -----------------------------------------------------------------------------
    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        raise ModelCallError(f"a {self.kind!r} model does not predict torque")

    def predict_payload(self, q, tau) -> np.ndarray:
        raise ModelCallError(f"a {self.kind!r} model does not predict payload")

    @property
    def provenance(self) -> dict:
        p = self.metadata.get("provenance")
        return p if isinstance(p, dict) else {}

    @property
    def robot(self) -> dict | None:
        r = self.provenance.get("robot")
        return r if isinstance(r, dict) else None

    @property
    def payload_range_kg(self) -> tuple[float, float] | None:
        r = self.provenance.get("payload_range_kg")
        if isinstance(r, (list, tuple)) and len(r) == 2 and all(np.isfinite(r)) and 0 <= r[0] <= r[1]:
            return float(r[0]), float(r[1])
        return None

    # precision and storage ----------------------------------------------------------------------
    def elms(self) -> list[ELM]:
        return []

    def set_precision(self, precision: str) -> "Model":
        """Prediction precision of all this model's ELMs ("float64", default, or "float32"); returns self."""
        check_precision(precision)
        for e in self.elms():
            e.set_precision(precision)
        return self

    @property
    def precision(self) -> str:
        e = self.elms()
        return e[0].precision if e else "float64"

    def arrays(self) -> dict[str, np.ndarray]:
        """The weights, as named plain arrays (the .npz)."""
        return {}

    def describe(self) -> dict:
        """What load needs besides the arrays (the metadata's "model" entry)."""
        return {}

    @classmethod
    def from_stored(cls, arrays: dict, desc: dict, meta: dict, device=None) -> "Model":
        raise ModelCallError(f"kind {cls.kind!r} cannot be loaded")


def _elm_from(arrays: dict, prefix: str, desc: dict, device) -> ELM:
    e = ELM.from_arrays(arrays, prefix, device)
    e.seed = desc.get("seed")
    init = desc.get("init", {})
    e.weight_scale = init.get("weight_scale", e.weight_scale)
    e.bias_scale = init.get("bias_scale", e.bias_scale)
    return e


class _OneELM(Model):
    """A kind made of one ELM stored under the prefix "elm." (its describe() under "elm")."""

    def __init__(self, elm: ELM, metadata: dict | None = None):
        super().__init__(metadata)
        self.elm = elm

    def elms(self):
        return [self.elm]

    def arrays(self):
        return self.elm.hidden_arrays("elm.")

    def describe(self):
        return {"elm": self.elm.describe()}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(_elm_from(arrays, "elm.", desc.get("elm", {}), device), meta)


@register
class FixedPayloadModel(_OneELM):
    """q -> tau for one payload (the payload it was trained with, ``payload_kg``)."""

    kind = "fixed"

    def __init__(self, elm: ELM, payload_kg: float, metadata: dict | None = None):
        super().__init__(elm, metadata)
        self.payload_kg = float(payload_kg)

    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        q = q_array(q)
        if payload_kg is not None:
            p = payload_array(payload_kg, q.shape[0])
            if np.any(np.abs(p - self.payload_kg) > FIXED_PAYLOAD_TOL_KG):
                raise ModelCallError(f"fixed-payload model for {self.payload_kg} kg asked about another payload")
        return self.elm.predict(q)

    def describe(self):
        return {"payload_kg": self.payload_kg, "elm": self.elm.describe()}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(_elm_from(arrays, "elm.", desc.get("elm", {}), device), desc["payload_kg"], meta)


@register
class InputExtensionModel(_OneELM):
    """Method I: (q, payload) -> tau."""

    kind = "input_extension"
    parameterised = True

    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        q = q_array(q)
        if payload_kg is None:
            raise ModelCallError(f"an input-extension model needs {self.payload_needed}")
        return self.elm.predict(np.concatenate([q, self.payload_columns(payload_kg, q.shape[0])], axis=1))

    payload_needed = "payload_kg"

    def payload_columns(self, payload_kg, n: int) -> np.ndarray:
        """The payload part of the ELM's input, (n, 1): the masses."""
        return payload_array(payload_kg, n)[:, None]


@register
class PayloadPredictorModel(_OneELM):
    """(q, tau) -> payload [kg]."""

    kind = "payload_predictor"
    predicts_torque = False
    predicts_payload = True

    def predict_payload(self, q, tau) -> np.ndarray:
        q = q_array(q)
        tau = np.asarray(tau, dtype=np.float64).reshape(q.shape[0], 6)
        return self.elm.predict(np.concatenate([q, tau], axis=1))[:, 0]


@register
class FrictionBandModel(_OneELM):
    """(q, payload mass) -> the friction band's half-width per joint [Nm] (two-sided datasets'
    ``band1..6``: how far either side of the band's centre a joint at rest can sit). Per joint either
    the ELM's output (``learned``) or one number (``constant_nm``, the training median) where the
    ELM did not explain the band better than a constant (lab.trainer.core.train_friction_band)."""

    kind = "friction_band"
    parameterised = True
    predicts_torque = False

    def __init__(self, elm: ELM, constant_nm, learned, metadata: dict | None = None):
        super().__init__(elm, metadata)
        self.constant_nm = np.asarray(constant_nm, np.float64).reshape(6)
        self.learned = np.asarray(learned, bool).reshape(6)
        if not (np.isfinite(self.constant_nm).all() and (self.constant_nm >= 0).all()):
            raise ValueError("friction band constants must be finite and >= 0")

    def predict_band(self, q, payload_kg=0.0) -> np.ndarray:
        """(N, 6) half-widths >= 0 [Nm] at postures q (N, 6) with payload masses (N,) | float."""
        q = q_array(q)
        out = np.broadcast_to(self.constant_nm, (q.shape[0], 6)).copy()
        if self.learned.any():
            x = np.concatenate([q, payload_array(payload_kg, q.shape[0])[:, None]], axis=1)
            out[:, self.learned] = np.maximum(self.elm.predict(x)[:, self.learned], 0.0)
        return out

    def arrays(self):
        return {**self.elm.hidden_arrays("elm."), "band.constant_nm": self.constant_nm,
                "band.learned": self.learned.astype(np.uint8)}

    def describe(self):
        return {"elm": self.elm.describe(), "learned": self.learned.tolist(), "constant_nm": self.constant_nm.tolist()}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(_elm_from(arrays, "elm.", desc.get("elm", {}), device), arrays["band.constant_nm"],
                   arrays["band.learned"].astype(bool), meta)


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
        from shared.ur5.statics import StaticTorque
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


# ----------------------------------------------------------------------------------------------------
# Kinds with the payload's inertial parameters (mass and CoG): tau affine in theta = (m, m c)
# ----------------------------------------------------------------------------------------------------
def payload_theta(payload, n: int, default_cog_m=DEFAULT_PAYLOAD_COG_M) -> np.ndarray:
    """theta (n, 4) = (m, m c) from a payload argument: masses (scalar or (n,) [kg], at default_cog_m)
    or rows ((n, 4) or (1, 4): mass kg, CoG xyz m in the flange frame)."""
    p = np.asarray(payload, dtype=np.float64)
    if p.ndim == 2:
        if p.shape[1] != 4 or p.shape[0] not in (1, n):
            raise ModelCallError(f"payload rows must be (1, 4) or ({n}, 4) (mass, CoG xyz), got {p.shape}")
        return theta_from_rows(np.broadcast_to(p, (n, 4)))
    m = payload_array(p, n)
    return m[:, None] * np.concatenate([[1.0], np.asarray(default_cog_m, np.float64).reshape(3)])[None, :]


def _rows_of(payload, n: int, default_cog_m) -> np.ndarray:
    """Payload rows (n, 4) (mass, CoG) from masses or rows (see payload_theta)."""
    p = np.asarray(payload, dtype=np.float64)
    if p.ndim == 2:
        if p.shape[1] != 4 or p.shape[0] not in (1, n):
            raise ModelCallError(f"payload rows must be (1, 4) or ({n}, 4) (mass, CoG xyz), got {p.shape}")
        return np.broadcast_to(p, (n, 4)).copy()
    m = payload_array(p, n)
    return np.column_stack([m, np.tile(np.asarray(default_cog_m, np.float64).reshape(3), (n, 1))])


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
    (lab.trainer.core.train_inertial_affine); payload estimation in closed form (shared.payload)."""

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
    parameters theta_L identified from data with known payloads (lab.trainer.core), the payload's
    theta through the same regressor: a(q) = Y(q) theta_L, B(q) = Y_6(q) (columns 20:24 of
    shared.ur5.dh.gravity_regressor, the flange body's). Knows nothing the rigid-body model cannot
    express (an attachment's spring)."""

    kind = "inertial_identification"

    def __init__(self, theta_links, metadata: dict | None = None):
        super().__init__(metadata)
        self.theta_links = np.asarray(theta_links, np.float64).reshape(24)

    def terms(self, q):
        from shared.ur5.dh import gravity_regressor
        y = gravity_regressor(q_array(q))
        return y @ self.theta_links, y[..., 20:24].copy()

    def arrays(self):
        return {"ident.theta_links": self.theta_links}

    def describe(self):
        return {"theta_links": "24 raw link parameters (m, m c) per link, shared.ur5.dh"}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(arrays["ident.theta_links"], meta)


def recorded_torque_error_nm(model: Model) -> np.ndarray | None:
    """The model's own torque error per joint (6,) [Nm] as its metadata records it: the root of the
    test MSE when it was evaluated, else the training residual RMS; None when it records neither."""
    meta = model.metadata
    mse = (meta.get("metrics") or {}).get("test_mse_per_joint_nm2")
    if isinstance(mse, list) and len(mse) == 6 and np.all(np.isfinite(mse)):
        return np.sqrt(np.maximum(np.asarray(mse, float), 0.0))
    rms = meta.get("residual_rms_nm")
    if isinstance(rms, list) and len(rms) == 6 and np.all(np.isfinite(rms)):
        return np.asarray(rms, float)
    return None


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


# ----------------------------------------------------------------------------------------------------
# Provenance
# ----------------------------------------------------------------------------------------------------
def provenance(datasets: list[dict], robot: dict | None, training: dict) -> dict:
    """The metadata's "provenance" entry: datasets (each {path, content_hash, rows, payload_range_kg,
    payload_cogs_m, ...}), their joint payload range and CoGs, the robot description, the settings."""
    lo = [d["payload_range_kg"][0] for d in datasets if d.get("payload_range_kg")]
    hi = [d["payload_range_kg"][1] for d in datasets if d.get("payload_range_kg")]
    cogs = sorted({tuple(c) for d in datasets for c in d.get("payload_cogs_m", [])})
    return {"datasets": datasets, "payload_range_kg": [min(lo), max(hi)] if lo else None,
            "payload_cogs_m": [list(c) for c in cogs], "robot": robot, "training": training}


# ----------------------------------------------------------------------------------------------------
# Artifacts
# ----------------------------------------------------------------------------------------------------
def artifact_paths(path) -> tuple[Path, Path]:
    """(weights .npz, metadata .json) for a directory, a stem, or either file name."""
    p = Path(path)
    if p.is_dir() or (not p.suffix and str(path).endswith(os.sep)):
        return p / "model.npz", p / "model.json"
    if p.suffix in (".npz", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".npz"), p.with_name(p.name + ".json")


def artifact_name(path) -> str:
    """The name an artifact is served under (the model server's directory scan): its file stem, or
    its directory's name for DIR/model.json."""
    json_path = artifact_paths(path)[1]
    return json_path.parent.name if json_path.name == "model.json" else json_path.stem


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


SIGNATURE_FIELD = "signature"   # the metadata entry shared.trust signs into (not itself signed)


def signed_bytes(npz: bytes, metadata: dict) -> bytes:
    """What an artifact's signature covers (shared.trust): a domain tag, the weights' sha256 and
    the canonical JSON (sorted keys, no spaces, ASCII) of every metadata entry but the signature."""
    rest = {k: v for k, v in metadata.items() if k != SIGNATURE_FIELD}
    canonical = json.dumps(rest, sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=_json_default)
    return b"ahl-artifact-v1\n" + hashlib.sha256(npz).hexdigest().encode() + b"\n" + canonical.encode()


def _metadata_json(meta: dict) -> bytes:
    return (json.dumps(meta, indent=2, sort_keys=True, default=_json_default) + "\n").encode()


def write_metadata(json_path, meta: dict) -> None:
    """Rewrite an artifact's metadata file atomically (e.g. to add its signature)."""
    _atomic_write_bytes(Path(json_path), _metadata_json(meta))


def artifact_bytes(model: Model, metadata: dict[str, Any] | None = None) -> tuple[bytes, bytes]:
    """(npz bytes, JSON bytes) of a model. ``metadata`` is merged over the model's own; ``kind``,
    ``version``, the description and the weights' sha256 are filled in. model.metadata is updated.
    A signature the model's metadata carried is dropped: it would not match the new artifact."""
    if KINDS.get(model.kind) is not type(model):
        raise ValueError(f"unknown model kind {model.kind!r}")
    buf = io.BytesIO()
    np.savez(buf, **model.arrays())
    data = buf.getvalue()
    meta = {k: v for k, v in model.metadata.items() if k != SIGNATURE_FIELD}
    meta.update(metadata or {})
    meta.update({"kind": model.kind, "version": ARTIFACT_VERSION,
                 "weights_sha256": hashlib.sha256(data).hexdigest(), "model": model.describe()})
    model.metadata = meta
    return data, _metadata_json(meta)


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_artifact(path, model: Model, metadata: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write model weights (.npz) and metadata (.json) atomically; returns both paths."""
    npz_path, json_path = artifact_paths(path)
    data, meta = artifact_bytes(model, {**(metadata or {}), "weights_file": npz_path.name})
    _atomic_write_bytes(npz_path, data)
    _atomic_write_bytes(json_path, meta)
    return npz_path, json_path




def load_artifact_bytes(npz: bytes, meta_json: bytes | str | dict, device=None, verify: bool = True,
                        precision: str = "float64") -> Model:
    """A model from an artifact's bytes; checks the version and (verify) the weights' sha256."""
    check_precision(precision)
    meta = meta_json if isinstance(meta_json, dict) else json.loads(meta_json)
    if not isinstance(meta, dict):
        raise ValueError("artifact metadata is not a JSON object")
    if meta.get("version") != ARTIFACT_VERSION:
        raise ValueError(f"artifact version {meta.get('version')} != {ARTIFACT_VERSION}")
    if verify and hashlib.sha256(npz).hexdigest() != meta.get("weights_sha256"):
        raise ValueError("the weights do not match the sha256 in the metadata")
    cls = KINDS.get(meta.get("kind"))
    if cls is None:
        raise ValueError(f"unknown artifact kind {meta.get('kind')!r}; known: {sorted(KINDS)}")
    with np.load(io.BytesIO(npz), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    desc = meta.get("model", {})
    try:
        model = cls.from_stored(arrays, desc if isinstance(desc, dict) else {}, meta, device)
    except (KeyError, TypeError) as e:
        raise ValueError(f"a {cls.kind!r} artifact lacks {e}") from None
    return model.set_precision(precision)


def load_artifact(path, device=None, verify: bool = True, precision: str = "float64") -> Model:
    """Load a model written by save_artifact (see load_artifact_bytes)."""
    npz_path, json_path = artifact_paths(path)
    try:
        return load_artifact_bytes(npz_path.read_bytes(), json_path.read_bytes(), device, verify, precision)
    except ValueError as e:
        raise ValueError(f"{json_path}: {e}") from None
