"""Method II: regression in the model space (pure), and baseline (b), its linear-in-payload rival.

Specialists (one ridge readout per training payload on a shared hidden layer), then either the
generalist ELM payload -> specialist readout (Method II) or the least-squares line W(p) = A + p B
through the readouts (baseline (b), the affine readout, which also inverts for the payload)."""
from __future__ import annotations

import numpy as np
import torch

from lab.trainer.config import GENERALIST, GENERALIST_HIDDEN_GRID, JOINTS_2_5, LAMBDA_GRID, SPECIALIST, ELMConfig
from lab.trainer.cv import CVResult, fold_indices, validation_errors
from lab.trainer.fit import P_IO, Q_IO, TAU_IO, fit_elm
from lab.trainer.solver import gram, matmul, ridge_readout, solve_gram_eigh
from shared.elm import ELM, InputScaling
from shared.models import AffineModel, ModelSpaceModel


def fit_specialists(q_by_payload: dict, tau_by_payload: dict, cfg: ELMConfig,
                    scaling: InputScaling | None = None) -> tuple[ELM, dict]:
    """Specialists sharing W_inp, b (cfg.seed) and scaling (from all postures): payload -> W_out (O, R)."""
    if scaling is None:
        scaling = InputScaling.from_data(np.concatenate([np.asarray(v) for v in q_by_payload.values()]))
    hidden = ELM.create(6, cfg.n_hidden, cfg.seed, scaling, cfg.weight_scale, cfg.bias_scale)
    readouts = {}
    for p, q in q_by_payload.items():
        readouts[float(p)] = ridge_readout(hidden.hidden(q), torch.as_tensor(tau_by_payload[p],
                                           device=hidden.device), cfg.ridge_lambda).cpu().numpy()
    return hidden, readouts


def fit_generalist(readouts: dict, cfg: ELMConfig) -> ELM:
    """Generalist ELM payload (1) -> flattened specialist readout (O * R)."""
    p = np.array(sorted(readouts))[:, None]
    targets = np.stack([readouts[float(v)].reshape(-1) for v in p[:, 0]])
    return fit_elm(p, targets, cfg)


def fit_linear_readout(readouts: dict) -> tuple[np.ndarray, np.ndarray]:
    """Baseline (b): least-squares W(p) = A + p B through the specialists' readouts."""
    p = np.array(sorted(readouts))
    w = np.stack([readouts[float(v)].reshape(-1) for v in p])
    design = np.stack([np.ones_like(p), p], axis=1)
    coef = np.linalg.lstsq(design, w, rcond=None)[0]
    shape = readouts[float(p[0])].shape
    return coef[0].reshape(shape), coef[1].reshape(shape)


def _group(q, tau, payload):
    payload = np.asarray(payload, np.float64)
    groups = {}
    for p in np.unique(payload):
        m = payload == p
        groups[float(p)] = (q[m], tau[m])
    return {p: g[0] for p, g in groups.items()}, {p: g[1] for p, g in groups.items()}


def train_model_space(q, payload, tau, specialist: ELMConfig = SPECIALIST,
                      generalist: ELMConfig = GENERALIST, linear: bool = False,
                      metadata: dict | None = None) -> ModelSpaceModel | AffineModel:
    """Method II (or, linear=True, baseline (b)) from data at a few fixed payloads."""
    if linear:
        return train_affine_readout(q, payload, tau, specialist, metadata)
    return train_model_space_pair(q, payload, tau, specialist, generalist, metadata)[0]


def _specialists_and_meta(q, payload, tau, specialist: ELMConfig, metadata: dict | None):
    """The shared hidden layer, the per-payload readouts and the artifact metadata of a model-space fit."""
    qg, tg = _group(np.asarray(q), np.asarray(tau), payload)
    hidden, readouts = fit_specialists(qg, tg, specialist)
    meta = {"inputs": Q_IO + P_IO, "outputs": TAU_IO, "R": specialist.n_hidden,
            "lambda": specialist.ridge_lambda, "seed": specialist.seed, "training_payloads_kg": sorted(readouts)}
    meta.update(metadata or {})
    return hidden, readouts, meta


def train_affine_readout(q, payload, tau, specialist: ELMConfig = SPECIALIST,
                         metadata: dict | None = None) -> AffineModel:
    """Baseline (b) alone (kind model_space_linear): specialists and W(p) = A + p B, no generalist."""
    hidden, readouts, meta = _specialists_and_meta(q, payload, tau, specialist, metadata)
    return AffineModel(hidden, 6, *fit_linear_readout(readouts), metadata=meta)


def train_model_space_pair(q, payload, tau, specialist: ELMConfig = SPECIALIST,
                           generalist: ELMConfig = GENERALIST,
                           metadata: dict | None = None) -> tuple[ModelSpaceModel, AffineModel]:
    """(Method II, baseline (b)) sharing the same specialists."""
    hidden, readouts, meta = _specialists_and_meta(q, payload, tau, specialist, metadata)
    lin = AffineModel(hidden, 6, *fit_linear_readout(readouts), metadata=dict(meta))
    meta.update({"generalist_R": generalist.n_hidden, "generalist_lambda": generalist.ridge_lambda,
                 "generalist_seed": generalist.seed})
    m2 = ModelSpaceModel(hidden, 6, fit_generalist(readouts, generalist), metadata=meta)
    return m2, lin


def cv_model_space(q, payload, tau, specialist: ELMConfig, hidden_sizes=GENERALIST_HIDDEN_GRID,
                   lambdas=LAMBDA_GRID, n_folds: int = 5, seed: int = 0, progress=None) -> CVResult:
    """Fig 7: K-fold CV (folds dealt per payload) of the generalist grid; the specialists of a fold are
    trained on its training part; the score is the validation torque MSE on joints 2-5."""
    q, tau, payload = np.asarray(q), np.asarray(tau), np.asarray(payload, np.float64)
    folds = fold_indices(len(q), n_folds, seed)
    mse = np.zeros((len(hidden_sizes), len(lambdas), n_folds, 6))
    euclid = np.zeros(mse.shape[:3])
    scaling = InputScaling.from_data(q)
    total, done = n_folds, 0
    for fi, f in enumerate(folds):
        train = np.setdiff1d(np.arange(len(q)), f)
        qg, tg = _group(q[train], tau[train], payload[train])
        hidden, readouts = fit_specialists(qg, tg, specialist, scaling)
        h_val = hidden.hidden(q[f]).cpu().numpy()
        ps = np.array(sorted(readouts))
        targets = np.stack([readouts[float(v)].reshape(-1) for v in ps])
        pscale = InputScaling.from_data(ps[:, None])
        for ri, r in enumerate(hidden_sizes):
            gen = ELM.create(1, r, specialist.seed, pscale)
            hg_tr = gen.hidden(ps[:, None])
            hg_val = gen.hidden(payload[f][:, None]).cpu().numpy()
            g, c = gram(hg_tr), matmul(hg_tr.T, torch.as_tensor(targets, device=hg_tr.device))
            for li, w in enumerate(solve_gram_eigh(g, c, lambdas)):
                wg = w.cpu().numpy().T.reshape(6, specialist.n_hidden, r)        # (O, R_S, R_G)
                z = (h_val @ wg.transpose(1, 0, 2).reshape(specialist.n_hidden, -1)).reshape(-1, 6, r)
                pred = np.einsum("nog,ng->no", z, hg_val)
                mse[ri, li, fi], euclid[ri, li, fi] = validation_errors(pred, tau[f], list(JOINTS_2_5))
        done += 1
        if progress:
            progress(done, total)
    return CVResult(tuple(hidden_sizes), tuple(lambdas), mse.mean(axis=2), mse, euclid.mean(axis=2),
                    JOINTS_2_5, len(q), "model_space")
