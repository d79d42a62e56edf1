"""The friction band's kind (``friction_band``): (q, payload mass) -> the band's half-width per joint."""
from __future__ import annotations

import numpy as np

from shared.elm import ELM
from shared.models.base import _elm_from, payload_array, q_array, register
from shared.models.elm_kinds import _OneELM


@register
class FrictionBandModel(_OneELM):
    """(q, payload mass) -> the friction band's half-width per joint [Nm] (two-sided datasets'
    ``band1..6``: how far either side of the band's centre a joint at rest can sit). Per joint either
    the ELM's output (``learned``) or one number (``constant_nm``, the training median) where the
    ELM did not explain the band better than a constant (lab.trainer.band.train_friction_band)."""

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
