"""One-ELM fits (pure: no Zenoh, no clock): the plain fit and its error measures, the fixed-payload
model (Tables II, III; Fig 4) and Method I (input extension, and the payload predictor)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lab.trainer.config import INPUT_EXTENSION, PAYLOAD_PREDICTOR, ELMConfig
from lab.trainer.solver import fit_readout, make_elm
from shared.elm import ELM, InputScaling
from shared.models import FixedPayloadModel, InputExtensionModel, PayloadPredictorModel

# The inputs and outputs an artifact's metadata names.
Q_IO = [{"name": f"q{i}", "unit": "rad"} for i in range(1, 7)]
TAU_IO = [{"name": f"tau{i}", "unit": "Nm"} for i in range(1, 7)]
P_IO = [{"name": "payload_kg", "unit": "kg"}]


def fit_elm(x, y, cfg: ELMConfig, scaling: InputScaling | None = None) -> ELM:
    """Plain ELM fit: scaling from x (unless given), hidden layer from cfg.seed, ridge readout."""
    elm = make_elm(x, cfg.n_hidden, cfg.seed, cfg.weight_scale, cfg.bias_scale, scaling)
    return fit_readout(elm, x, np.asarray(y, dtype=np.float64).reshape(len(x), -1), cfg.ridge_lambda)


def mse_per_output(pred, target) -> np.ndarray:
    pred = np.asarray(pred).reshape(len(pred), -1)
    target = np.asarray(target).reshape(len(target), -1)
    return np.mean((pred - target) ** 2, axis=0)


def noise_floor(tau, tau_static) -> np.ndarray:
    """Per-joint mean squared deviation of the target from the exact static torque [Nm^2]."""
    return mse_per_output(tau, tau_static)


def rmse(a, b) -> float:
    return float(math.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def subsample(n_total: int, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5AB]))
    return np.sort(rng.choice(n_total, size=min(n, n_total), replace=False))


# ----------------------------------------------------------------------------------------------------
# Fixed payload (Tables II, III; Fig 4)
# ----------------------------------------------------------------------------------------------------
def train_fixed(q, tau, payload_kg: float, cfg: ELMConfig, metadata: dict | None = None) -> FixedPayloadModel:
    elm = fit_elm(q, tau, cfg)
    meta = {"inputs": Q_IO, "outputs": TAU_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed, "payload_kg": float(payload_kg)}
    meta.update(metadata or {})
    return FixedPayloadModel(elm, payload_kg, meta)


@dataclass
class RepeatResult:
    """Per-joint test MSE over repeats: mse (n_repeats, 6)."""

    mse: np.ndarray

    @property
    def mean(self):
        return self.mse.mean(axis=0)

    @property
    def var(self):
        return self.mse.var(axis=0, ddof=1) if len(self.mse) > 1 else np.zeros(self.mse.shape[1])


def table_ii_repeats(q_tr, tau_tr, q_te, tau_te, cfg: ELMConfig, n_train: int = 5000,
                     n_repeats: int = 10, seed: int = 0, progress=None) -> RepeatResult:
    """Repeat: draw n_train training rows and a fresh hidden layer, fit, per-joint MSE on the test set."""
    out = []
    for rep in range(n_repeats):
        idx = subsample(len(q_tr), n_train, seed * 1000 + rep)
        c = ELMConfig(cfg.n_hidden, cfg.ridge_lambda, cfg.seed + rep, cfg.weight_scale, cfg.bias_scale)
        elm = fit_elm(q_tr[idx], tau_tr[idx], c)
        out.append(mse_per_output(elm.predict(q_te), tau_te))
        if progress:
            progress(rep + 1, n_repeats)
    return RepeatResult(np.array(out))


# ----------------------------------------------------------------------------------------------------
# Method I: input-space extension, and the payload predictor
# ----------------------------------------------------------------------------------------------------
def train_input_extension(q, payload, tau, cfg: ELMConfig = INPUT_EXTENSION,
                          metadata: dict | None = None) -> InputExtensionModel:
    x = np.concatenate([q, np.asarray(payload, np.float64).reshape(-1, 1)], axis=1)
    elm = fit_elm(x, tau, cfg)
    meta = {"inputs": Q_IO + P_IO, "outputs": TAU_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed, "training_payloads_kg": sorted(set(np.round(np.asarray(payload), 9).tolist()))}
    meta.update(metadata or {})
    return InputExtensionModel(elm, meta)


def train_payload_predictor(q, tau, payload, cfg: ELMConfig = PAYLOAD_PREDICTOR,
                            metadata: dict | None = None) -> PayloadPredictorModel:
    x = np.concatenate([q, tau], axis=1)
    elm = fit_elm(x, np.asarray(payload, np.float64).reshape(-1, 1), cfg)
    meta = {"inputs": Q_IO + TAU_IO, "outputs": P_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed}
    meta.update(metadata or {})
    return PayloadPredictorModel(elm, meta)
