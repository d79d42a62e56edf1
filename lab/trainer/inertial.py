"""Mass and CoG (pure): the kinds parameterised by the payload's inertial parameters theta = (m, m c).

inertial_affine (the readout affine in theta on one hidden layer), input_extension_inertial (Method I
with the CoG) and inertial_identification (baseline (c) with the CoG). Their cross-validation is in
lab.trainer.inertial_cv."""
from __future__ import annotations

import numpy as np
import torch

from lab.trainer.baselines import payload_regressor
from lab.trainer.config import INERTIAL_AFFINE, INERTIAL_INPUT_EXTENSION, ELMConfig
from lab.trainer.fit import Q_IO, TAU_IO, fit_elm
from lab.trainer.solver import make_elm, matmul, ridge_readout, solve_gram
from shared.models import InertialAffineModel, InertialIdentificationModel, InertialInputExtensionModel
from shared.payload import theta_from_rows

INERTIAL_KINDS = ("inertial_affine", "input_extension_inertial", "inertial_identification")
INERTIAL_METHODS = ("auto", "conditions", "kronecker")    # the fits of train_inertial_affine
THETA_IO = [{"name": "m", "unit": "kg"}, {"name": "m_cx", "unit": "kg m"}, {"name": "m_cy", "unit": "kg m"},
            {"name": "m_cz", "unit": "kg m"}]


def as_payload_rows(rows, n: int) -> np.ndarray:
    """rows as a float (n, 4) array (mass kg, CoG xyz m), else ValueError."""
    r = np.asarray(rows, dtype=np.float64)
    if r.shape != (n, 4):
        raise ValueError(f"payload rows must be ({n}, 4) (mass kg, CoG xyz m), got {r.shape}")
    return r


def theta_design(payload_rows) -> dict:
    """What the training payloads determine: the rank of [1, theta] over the rows (5 needed for the
    affine readout: a and the four columns of B), the distinct (mass, CoG) conditions, the ranges."""
    rows = np.asarray(payload_rows, dtype=np.float64).reshape(-1, 4)
    theta = theta_from_rows(rows)
    ext = np.column_stack([np.ones(len(theta)), theta])
    sv = np.linalg.svd(ext / np.maximum(np.abs(ext).max(axis=0), 1e-12), compute_uv=False)
    rank = int(np.sum(sv > sv[0] * 1e-9)) if sv.size else 0
    cond = np.unique(np.round(rows, 9), axis=0)
    cog_r = np.linalg.norm(rows[:, 1:], axis=1)
    return {"rank": rank, "conditions": int(len(cond)), "conditions_listed": cond[:16].tolist(),
            "payload_range_kg": [float(rows[:, 0].min()), float(rows[:, 0].max())] if len(rows) else None,
            "cog_radius_max_m": float(cog_r.max()) if len(rows) else None}


def train_inertial_affine(q, payload_rows, tau, cfg: ELMConfig = INERTIAL_AFFINE,
                          metadata: dict | None = None, method: str = "auto", max_conditions: int = 16,
                          chunk_rows: int = 2048) -> InertialAffineModel:
    """The readout affine in theta = (m, m c) on one hidden layer h(q) (kind inertial_affine):
    W(theta) = W_0 + sum_k theta_k W_k. Two fits (``method``; "auto": conditions when the rows hold at
    most max_conditions distinct (mass, CoG) conditions, else kronecker):

    * conditions (model space, Method II with an affine generalist): a ridge readout W_c (Eq. 3) per
      condition c on the shared h(q), then [W_0 .. W_4] by least squares through them,
      W_c = W_0 + sum_k theta_ck W_k (exact interpolation for five conditions). Cost C R^3.
    * kronecker (any mix, e.g. a random mass and CoG per row): ridge regression on the features
      z = (1, t) x h(q) (5 R), t = (theta - mu) / sd (theta's mean and std over the rows: the penalty
      treats the directions alike), then back to theta:
      tau = V_0^T h + sum_k t_k V_k^T h -> W_0 = V_0^T - sum_k (mu_k / sd_k) V_k^T, W_k = V_k^T / sd_k.
      The Gram (5 R)^2 is accumulated over chunks of rows. Cost N (5 R)^2.

    [1, theta] must have rank 5 over the rows (five affinely independent conditions), else
    ValueError. metadata gets the per-joint training residual RMS ("residual_rms_nm": the torque
    error a payload estimate should expect), the design and the method."""
    q = np.asarray(q, dtype=np.float64)
    tau = np.asarray(tau, dtype=np.float64).reshape(len(q), -1)
    rows = as_payload_rows(payload_rows, len(q))
    design = theta_design(rows)
    if design["rank"] < 5:
        raise ValueError(f"the training payloads span {design['rank']} of the 5 directions of (1, m, m c) "
                         f"({design['conditions']} distinct (mass, CoG) conditions): add payloads with other "
                         "masses and CoGs off the flange axis (e.g. the cond_* collector presets)")
    theta = theta_from_rows(rows)
    spec = make_elm(q, cfg.n_hidden, cfg.seed, cfg.weight_scale, cfg.bias_scale)
    if method == "auto":
        method = "conditions" if design["conditions"] <= max_conditions else "kronecker"
    if method == "conditions":
        w = _conditions_readouts(spec, q, rows, tau, cfg.ridge_lambda, cfg.n_hidden)
    elif method == "kronecker":
        w = _kronecker_readouts(spec, q, theta, tau, cfg.ridge_lambda, cfg.n_hidden, chunk_rows)
    else:
        raise ValueError(f"method must be auto, conditions or kronecker, got {method!r}")
    model = InertialAffineModel(spec, w)
    resid = model.predict_torque(q, rows) - tau
    meta = {"inputs": Q_IO + THETA_IO, "outputs": TAU_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed, "theta_design": design, "method": method,
            "residual_rms_nm": np.sqrt(np.mean(resid ** 2, axis=0)).tolist()}
    meta.update(metadata or {})
    model.metadata = meta
    return model


def _conditions_readouts(spec, q, rows, tau, ridge_lambda: float, r: int) -> np.ndarray:
    """W (5, O, R) of the conditions fit. One ridge readout per (mass, CoG) condition on the shared
    hidden layer, then the affine W(theta) by least squares through them: E (C, 5) = [1, theta_c],
    E X = [W_c] (C, O R)."""
    o = tau.shape[1]
    cond, inv = np.unique(np.round(rows, 9), axis=0, return_inverse=True)
    readouts = []
    for ci in range(len(cond)):
        m = inv.reshape(-1) == ci
        readouts.append(ridge_readout(spec.hidden(q[m]), torch.as_tensor(tau[m], device=spec.device),
                                      ridge_lambda).cpu().numpy().reshape(-1))
    e = np.column_stack([np.ones(len(cond)), theta_from_rows(cond)])
    return np.linalg.lstsq(e, np.stack(readouts), rcond=None)[0].reshape(5, o, r)


def _kronecker_readouts(spec, q, theta, tau, ridge_lambda: float, r: int, chunk_rows: int) -> np.ndarray:
    """W (5, O, R) of the kronecker fit: one ridge on z = (1, t) x h(q), its Gram accumulated over
    chunks of rows, then back from the standardised t to theta."""
    o = tau.shape[1]
    mu, sd = theta.mean(axis=0), theta.std(axis=0)
    ext = np.column_stack([np.ones(len(q)), (theta - mu) / sd])              # (N, 5)
    g = c = None
    for s in range(0, len(q), chunk_rows):
        h = spec.hidden(q[s:s + chunk_rows])
        e = torch.as_tensor(ext[s:s + chunk_rows], device=h.device)
        z = (e[:, :, None] * h[:, None, :]).reshape(h.shape[0], 5 * r)     # column k * R + j
        gz = matmul(z.T, z)
        cz = matmul(z.T, torch.as_tensor(tau[s:s + chunk_rows], device=h.device))
        g, c = (gz, cz) if g is None else (g + gz, c + cz)
    v = solve_gram(g, c, ridge_lambda).cpu().numpy().reshape(5, r, o)   # V_k (R, O)
    w = np.empty((5, o, r))
    w[1:] = v[1:].transpose(0, 2, 1) / sd[:, None, None]
    w[0] = v[0].T - np.einsum("k,kor->or", mu / sd, v[1:].transpose(0, 2, 1))
    return w


def train_inertial_input_extension(q, payload_rows, tau, cfg: ELMConfig = INERTIAL_INPUT_EXTENSION,
                                   metadata: dict | None = None) -> InertialInputExtensionModel:
    """Method I extended by the CoG: one ELM on (q, m, m c) -> tau (kind input_extension_inertial)."""
    q = np.asarray(q, dtype=np.float64)
    rows = as_payload_rows(payload_rows, len(q))
    elm = fit_elm(np.concatenate([q, theta_from_rows(rows)], axis=1), tau, cfg)
    meta = {"inputs": Q_IO + THETA_IO, "outputs": TAU_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed, "theta_design": theta_design(rows)}
    meta.update(metadata or {})
    return InertialInputExtensionModel(elm, meta)


def train_inertial_identification(q, payload_rows, tau, metadata: dict | None = None,
                                  rcond: float = 1e-10) -> InertialIdentificationModel:
    """Baseline (c) with the CoG (kind inertial_identification): the 24 raw link parameters theta_L by
    least squares on tau - Y_6(q) theta_p = Y(q) theta_L, theta_p = (m, m c) of each row's known
    payload; minimum-norm over the directions gravity cannot identify. The payload of new rows then
    comes through the same rigid-body regressor (shared.payload)."""
    q = np.asarray(q, dtype=np.float64)
    rows = as_payload_rows(payload_rows, len(q))
    y, y6 = payload_regressor(q)
    target = np.asarray(tau, np.float64).reshape(len(q), 6) - np.einsum("njk,nk->nj", y6, theta_from_rows(rows))
    theta = np.linalg.lstsq(y.reshape(-1, 24), target.reshape(-1), rcond=rcond)[0]
    model = InertialIdentificationModel(theta)
    resid = model.predict_torque(q, rows) - np.asarray(tau, np.float64).reshape(len(q), 6)
    meta = {"inputs": Q_IO + THETA_IO, "outputs": TAU_IO, "theta_design": theta_design(rows),
            "residual_rms_nm": np.sqrt(np.mean(resid ** 2, axis=0)).tolist()}
    meta.update(metadata or {})
    model.metadata = meta
    return model
