"""The uniform interface every kind implements (``Model``), the registry ``KINDS``, and the checks
and conversions of the arguments the kinds take (postures, payload masses, payload rows)."""
from __future__ import annotations

import numpy as np

from shared.elm import ELM, check_precision
from shared.payload import theta_from_rows
from shared.ur5.dh import DEFAULT_PAYLOAD_COG_M

# Tolerance for "same payload" when a fixed-payload model is asked about a payload.
FIXED_PAYLOAD_TOL_KG = 1e-6
# |b|^2 below this [Nm^2/kg^2]: the payload moves no joint, no payload can be inferred.
PAYLOAD_SENSITIVITY_MIN = 1e-12


class ModelCallError(ValueError):
    """The model cannot answer this call (see shared.models)."""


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


KINDS: dict[str, type["Model"]] = {}


def register(cls):
    KINDS[cls.kind] = cls
    return cls


class Model:
    """Base of every kind (see shared.models)."""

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
