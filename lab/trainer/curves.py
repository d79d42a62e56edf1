"""The training-set-size study (Fig 8, Fig 9): the parameterised learners, the payload predictors and
the baselines trained on growing per-payload samples and evaluated on the random-payload sets (pure)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from lab.trainer.baselines import GravityIdentification, nominal_payload, nominal_torque
from lab.trainer.config import CurveConfig, ELMConfig
from lab.trainer.fit import mse_per_output, subsample, train_input_extension, train_payload_predictor
from lab.trainer.model_space import train_affine_readout, train_model_space_pair


@dataclass
class EvalSet:
    name: str
    q: np.ndarray
    tau: np.ndarray
    payload: np.ndarray


@dataclass
class CurveResult:
    """torque_mse[method][set] (n_sizes, n_trials, 6); payload_mse[method][set] (n_sizes, n_trials)."""

    sizes: tuple[int, ...]
    n_trials: int
    torque_mse: dict = field(default_factory=dict)
    payload_mse: dict = field(default_factory=dict)
    payload_scatter: dict = field(default_factory=dict)  # set -> (true, ELM, affine inversion) of the last fit

    def to_json(self) -> dict:
        return {"sizes": list(self.sizes), "n_trials": self.n_trials,
                "torque_mse": {m: {s: v.tolist() for s, v in d.items()} for m, d in self.torque_mse.items()},
                "payload_mse": {m: {s: v.tolist() for s, v in d.items()} for m, d in self.payload_mse.items()}}


TORQUE_METHODS = ("method_I", "method_II", "linear_readout", "ls_identification", "nominal")
# payload_elm: the paper's predictor (q, tau) -> payload; affine_inversion (beyond the paper): the
# payload that the learned affine model of baseline (b) needs to explain tau (closed form, extrapolates).
PAYLOAD_METHODS = ("payload_elm", "affine_inversion", "ls_identification", "nominal")


def training_curves(train: dict, eval_sets: Sequence[EvalSet], cfg: CurveConfig, progress=None) -> CurveResult:
    """train: payload -> (q, tau) training rows (the fixed-payload train splits). For every size N per
    payload and trial t, N rows per payload are drawn (seed t) and every learner gets the same rows."""
    sizes = tuple(cfg.train_sizes_per_payload)
    res = CurveResult(sizes, cfg.n_trials)
    shape = (len(sizes), cfg.n_trials)
    for m in TORQUE_METHODS:
        res.torque_mse[m] = {e.name: np.full(shape + (6,), np.nan) for e in eval_sets}
    for m in PAYLOAD_METHODS:
        res.payload_mse[m] = {e.name: np.full(shape, np.nan) for e in eval_sets}
    nominal = {e.name: mse_per_output(nominal_torque(e.q, e.payload), e.tau) for e in eval_sets}
    nominal_p = {e.name: float(np.mean((nominal_payload(e.q, e.tau) - e.payload) ** 2)) for e in eval_sets}
    total, done = len(sizes) * cfg.n_trials, 0
    for si, n in enumerate(sizes):
        for t in range(cfg.n_trials):
            qs, ts, ps = [], [], []
            for p, (q, tau) in sorted(train.items()):
                idx = subsample(len(q), n, 7919 * t + 13 * si + int(round(p * 100)))
                qs.append(q[idx]), ts.append(tau[idx]), ps.append(np.full(len(idx), float(p)))
            q_tr, tau_tr, p_tr = np.concatenate(qs), np.concatenate(ts), np.concatenate(ps)

            def seeded(c: ELMConfig) -> ELMConfig:
                return ELMConfig(c.n_hidden, c.ridge_lambda, c.seed + t, c.weight_scale, c.bias_scale)
            m1 = train_input_extension(q_tr, p_tr, tau_tr, seeded(cfg.input_extension))
            m2, lin = train_model_space_pair(q_tr, p_tr, tau_tr, seeded(cfg.specialist), seeded(cfg.generalist))
            ident = GravityIdentification.fit(q_tr, tau_tr, p_tr)
            pp = train_payload_predictor(q_tr, tau_tr, p_tr, seeded(cfg.payload_predictor))
            inv = (lin if cfg.affine_inversion == cfg.specialist else
                   train_affine_readout(q_tr, p_tr, tau_tr, seeded(cfg.affine_inversion)))
            for e in eval_sets:
                for m, model in (("method_I", m1), ("method_II", m2), ("linear_readout", lin),
                                 ("ls_identification", ident)):
                    res.torque_mse[m][e.name][si, t] = mse_per_output(model.predict_torque(e.q, e.payload), e.tau)
                res.torque_mse["nominal"][e.name][si, t] = nominal[e.name]
                p_hat = pp.predict_payload(e.q, e.tau)
                res.payload_mse["payload_elm"][e.name][si, t] = np.mean((p_hat - e.payload) ** 2)
                p_inv = inv.predict_payload(e.q, e.tau)
                res.payload_mse["affine_inversion"][e.name][si, t] = np.mean((p_inv - e.payload) ** 2)
                res.payload_mse["ls_identification"][e.name][si, t] = np.mean(
                    (ident.predict_payload(e.q, e.tau) - e.payload) ** 2)
                res.payload_mse["nominal"][e.name][si, t] = nominal_p[e.name]
                if si == len(sizes) - 1 and t == cfg.n_trials - 1:
                    res.payload_scatter[e.name] = (e.payload.copy(), p_hat, p_inv)
            done += 1
            if progress:
                progress(done, total)
    return res
