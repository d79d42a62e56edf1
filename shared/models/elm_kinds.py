"""The kinds made of one ELM: q -> tau at one payload (``fixed``), (q, payload) -> tau (Method I,
``input_extension``) and (q, tau) -> payload (``payload_predictor``)."""
from __future__ import annotations

import numpy as np

from shared.elm import ELM
from shared.models.base import (
    FIXED_PAYLOAD_TOL_KG, Model, ModelCallError, _elm_from, payload_array, q_array, register,
)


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
