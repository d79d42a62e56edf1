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

Uniform interface::

    model.kind, model.metadata (the artifact's JSON), model.parameterised
    model.predict_torque(q (N,6) [rad], payload_kg (N,) | float | None) -> (N,6) [Nm]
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


@register
class FixedPayloadModel(Model):
    """q -> tau for one payload (the payload it was trained with, ``payload_kg``)."""

    kind = "fixed"

    def __init__(self, elm: ELM, payload_kg: float, metadata: dict | None = None):
        super().__init__(metadata)
        self.elm, self.payload_kg = elm, float(payload_kg)

    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        q = q_array(q)
        if payload_kg is not None:
            p = payload_array(payload_kg, q.shape[0])
            if np.any(np.abs(p - self.payload_kg) > FIXED_PAYLOAD_TOL_KG):
                raise ModelCallError(f"fixed-payload model for {self.payload_kg} kg asked about another payload")
        return self.elm.predict(q)

    def elms(self):
        return [self.elm]

    def arrays(self):
        return self.elm.hidden_arrays("elm.")

    def describe(self):
        return {"payload_kg": self.payload_kg, "elm": self.elm.describe()}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(_elm_from(arrays, "elm.", desc.get("elm", {}), device), desc["payload_kg"], meta)


@register
class InputExtensionModel(Model):
    """Method I: (q, payload) -> tau."""

    kind = "input_extension"
    parameterised = True

    def __init__(self, elm: ELM, metadata: dict | None = None):
        super().__init__(metadata)
        self.elm = elm

    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        q = q_array(q)
        if payload_kg is None:
            raise ModelCallError("an input-extension model needs payload_kg")
        p = payload_array(payload_kg, q.shape[0])
        return self.elm.predict(np.concatenate([q, p[:, None]], axis=1))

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
class PayloadPredictorModel(Model):
    """(q, tau) -> payload [kg]."""

    kind = "payload_predictor"
    predicts_torque = False
    predicts_payload = True

    def __init__(self, elm: ELM, metadata: dict | None = None):
        super().__init__(metadata)
        self.elm = elm

    def predict_payload(self, q, tau) -> np.ndarray:
        q = q_array(q)
        tau = np.asarray(tau, dtype=np.float64).reshape(q.shape[0], 6)
        return self.elm.predict(np.concatenate([q, tau], axis=1))[:, 0]

    def elms(self):
        return [self.elm]

    def arrays(self):
        return self.elm.hidden_arrays("elm.")

    def describe(self):
        return {"elm": self.elm.describe()}

    @classmethod
    def from_stored(cls, arrays, desc, meta, device=None):
        return cls(_elm_from(arrays, "elm.", desc.get("elm", {}), device), meta)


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


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def artifact_bytes(model: Model, metadata: dict[str, Any] | None = None) -> tuple[bytes, bytes]:
    """(npz bytes, JSON bytes) of a model. ``metadata`` is merged over the model's own; ``kind``,
    ``version``, the description and the weights' sha256 are filled in. model.metadata is updated."""
    if KINDS.get(model.kind) is not type(model):
        raise ValueError(f"unknown model kind {model.kind!r}")
    buf = io.BytesIO()
    np.savez(buf, **model.arrays())
    data = buf.getvalue()
    meta = dict(model.metadata)
    meta.update(metadata or {})
    meta.update({"kind": model.kind, "version": ARTIFACT_VERSION,
                 "weights_sha256": hashlib.sha256(data).hexdigest(), "model": model.describe()})
    model.metadata = meta
    return data, (json.dumps(meta, indent=2, sort_keys=True, default=_json_default) + "\n").encode()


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


def read_artifact_metadata(path) -> dict:
    return json.loads(artifact_paths(path)[1].read_text())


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
