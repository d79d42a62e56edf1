"""Cross-validation of the inertial affine model (pure): R, lambda and postures per condition."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from lab.trainer.config import InertialCVConfig
from lab.trainer.cv import fold_indices, ticker
from lab.trainer.inertial import as_payload_rows, theta_design
from lab.trainer.solver import gram, make_elm, matmul, solve_gram
from shared.models import InertialAffineModel
from shared.payload import theta_from_rows


def _theta_errors(a, b, tau, rows, group: int) -> tuple[np.ndarray, np.ndarray]:
    """Mass and CoG errors of payloads estimated by least squares from consecutive groups of
    ``group`` rows of one condition (a (N, 6), B (N, 6, 4), tau (N, 6), rows (N, 4))."""
    n = (len(tau) // group) * group
    if n == 0:
        return np.zeros(0), np.zeros(0)
    a, b, tau = a[:n].reshape(-1, group * 6), b[:n].reshape(-1, group * 6, 4), tau[:n].reshape(-1, group * 6)
    theta = np.stack([np.linalg.lstsq(b[i], tau[i] - a[i], rcond=None)[0] for i in range(len(a))])
    truth = rows[0]
    mass = theta[:, 0]
    cog = theta[:, 1:] / np.where(np.abs(mass) > 1e-9, mass, np.nan)[:, None]
    return mass - truth[0], np.linalg.norm(cog - truth[1:], axis=1) if truth[0] > 0 else np.zeros(len(mass))


@dataclass
class _Scores:
    """Sums over the folds' validation rows per (size, R, lambda) cell."""

    torque_sq: np.ndarray     # (..., 6) squared torque errors
    torque_n: np.ndarray      # rows
    mass_sq: np.ndarray       # squared mass errors of the payload estimates
    cog_sq: np.ndarray        # squared CoG errors
    counts: np.ndarray        # payload estimates

    @classmethod
    def zeros(cls, shape: tuple) -> "_Scores":
        return cls(np.zeros(shape + (6,)), np.zeros(shape), np.zeros(shape), np.zeros(shape), np.zeros(shape))

    def add(self, cell: tuple, model: InertialAffineModel, q, tau, rows, val: dict, cond, group: int) -> None:
        """The validation rows of every condition, predicted by model, into the sums of cell."""
        for c in range(len(cond)):
            v = val[c]
            a_v, b_v = model.terms(q[v])
            pred = a_v + np.einsum("nok,k->no", b_v, theta_from_rows(cond[c:c + 1])[0])
            self.torque_sq[cell] += ((pred - tau[v]) ** 2).sum(axis=0)
            self.torque_n[cell] += len(v)
            dm, dc = _theta_errors(a_v, b_v, tau[v], rows[v], group)
            self.mass_sq[cell] += (dm ** 2).sum()
            self.cog_sq[cell] += (dc ** 2).sum()
            self.counts[cell] += len(dm)


def cv_inertial_affine(q, payload_rows, tau, cfg: InertialCVConfig = InertialCVConfig(), progress=None) -> dict:
    """K-fold CV of the inertial_affine model over hidden sizes, lambdas and training postures per
    condition (the fit of train_inertial_affine, method "conditions", refitted per fold). Per cell:
    the validation torque RMS per joint, and the mass and CoG RMS errors of payloads estimated from
    ``estimate_postures`` validation postures of a condition at a time (random postures: D-optimal
    ones, as lab.payload_estimate picks, do better). Best: the least mass error (the CoG error
    breaks ties at 1 %), per size. Returns JSON-ready figures."""
    q = np.asarray(q, np.float64)
    tau = np.asarray(tau, np.float64).reshape(len(q), 6)
    rows = as_payload_rows(payload_rows, len(q))
    design = theta_design(rows)
    if design["rank"] < 5:
        raise ValueError(f"the payloads span {design['rank']} of the 5 directions of (1, m, m c): need five "
                         "affinely independent (mass, CoG) conditions")
    cond, inv = np.unique(np.round(rows, 9), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    e = np.column_stack([np.ones(len(cond)), theta_from_rows(cond)])
    e_pinv = np.linalg.pinv(e)                                                   # (5, C)
    folds_of = {c: fold_indices(int((inv == c).sum()), cfg.n_folds, cfg.seed + c) for c in range(len(cond))}
    members = {c: np.flatnonzero(inv == c) for c in range(len(cond))}
    scores = _Scores.zeros((len(cfg.sizes), len(cfg.hidden_sizes), len(cfg.lambdas)))
    tick = ticker(progress, len(cfg.hidden_sizes) * cfg.n_folds)
    for ri, r in enumerate(cfg.hidden_sizes):
        spec = make_elm(q, r, cfg.seed)
        for fi in range(cfg.n_folds):
            val = {c: members[c][folds_of[c][fi]] for c in members}
            trn_all = {c: np.setdiff1d(members[c], val[c]) for c in members}
            readouts = _nested_readouts(spec, q, tau, trn_all, cfg)
            for si in range(len(cfg.sizes)):
                for li in range(len(cfg.lambdas)):
                    w = (e_pinv @ np.stack(readouts[si, li])).reshape(5, 6, r)
                    scores.add((si, ri, li), InertialAffineModel(spec, w), q, tau, rows, val, cond,
                               cfg.estimate_postures)
            tick()
    return _record(q, cond, cfg, scores, trn_all)


def _nested_readouts(spec, q, tau, trn_all: dict, cfg: InertialCVConfig) -> dict:
    """(size index, lambda index) -> every condition's readout (flattened (O R)) on its training rows.
    Training postures of a condition are nested across sizes (a size takes the first n of the
    fold's): the Gram grows by the rows between one size and the next."""
    order = sorted(range(len(cfg.sizes)), key=lambda si: cfg.sizes[si] or np.inf)
    readouts = {(si, li): [] for si in range(len(cfg.sizes)) for li in range(len(cfg.lambdas))}
    for c in range(len(trn_all)):
        g = cc = None
        start = 0
        for si in order:
            end = len(trn_all[c]) if not cfg.sizes[si] else min(cfg.sizes[si], len(trn_all[c]))
            if end > start:
                rows_c = trn_all[c][start:end]
                h = spec.hidden(q[rows_c])
                gh, ch = gram(h), matmul(h.T, torch.as_tensor(tau[rows_c], device=h.device))
                g, cc = (gh, ch) if g is None else (g + gh, cc + ch)
                start = end
            for li, lam in enumerate(cfg.lambdas):
                readouts[si, li].append(solve_gram(g, cc, lam).cpu().numpy().T.reshape(-1))   # (O R)
    return readouts


def _record(q, cond, cfg: InertialCVConfig, scores: _Scores, trn_all: dict) -> dict:
    """The JSON-ready record: the RMS errors of every cell and the best cell per size (trn_all: the
    training rows per condition of the last fold, whose counts the best cells report)."""
    torque_rms = np.sqrt(scores.torque_sq / np.maximum(scores.torque_n, 1)[..., None])
    mass_rms = np.sqrt(scores.mass_sq / np.maximum(scores.counts, 1))
    cog_rms = np.sqrt(scores.cog_sq / np.maximum(scores.counts, 1))
    best = []
    for si, size in enumerate(cfg.sizes):
        score = mass_rms[si] * (1 + 0.01 * cog_rms[si] / max(float(cog_rms[si].max()), 1e-12))
        ri, li = np.unravel_index(int(np.argmin(score)), score.shape)
        per_cond = [int(min(size, len(trn_all[c])) if size else len(trn_all[c])) for c in trn_all]
        best.append({"postures_per_condition": size or None, "train_rows_per_condition": per_cond,
                     "R": cfg.hidden_sizes[ri], "lambda": cfg.lambdas[li], "mass_rms_kg": float(mass_rms[si, ri, li]),
                     "cog_rms_m": float(cog_rms[si, ri, li]), "torque_rms_nm": torque_rms[si, ri, li].tolist()})
    return {"method": "inertial_affine", "n_rows": int(len(q)), "conditions": cond.tolist(), "n_folds": cfg.n_folds,
            "hidden_sizes": list(cfg.hidden_sizes), "lambdas": list(cfg.lambdas), "sizes": list(cfg.sizes),
            "estimate_postures": cfg.estimate_postures, "torque_rms_nm": torque_rms.tolist(),
            "mass_rms_kg": mass_rms.tolist(), "cog_rms_m": cog_rms.tolist(), "best": best}
