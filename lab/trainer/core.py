"""Training logic (pure: no Zenoh, no clock): ELM fits, cross-validation, the paper's experiments.

Conventions: q (N, 6) [rad], tau (N, 6) [Nm], payload (N,) [kg]; joints are 0-based in arrays
(joint 2..5 of the paper = columns 1..4, ``JOINTS_2_5``).

Fast K-fold CV (``cv_fast``), exact, for all hidden sizes R <= R_max and all lambda at once:
  1. H = f(X_s W_inp^T + b) for the R_max-unit ELM (units nested: the R-unit ELM is the first R columns).
  2. Per fold k: G_k = H_k^T H_k (lower triangle only, by block rows: half the multiply-adds) and
     C_k = H_k^T T_k; the training Gram of fold f is G_(-f) = sum_{k != f} G_k (sums, no subtractive
     downdate, so no cancellation).
  3. Per (fold, lambda): one Cholesky L L^T = G_(-f) + lambda I of size R_max (LAPACK potrf through
     torch, lambda put on the diagonal in place). The Cholesky factor of a leading R x R block is the leading
     block of L, and so is the forward solve y = L^-1 C: W_R = L[:R,:R]^-T y[:R] for every R in the grid,
     all R in ONE back solve of L^T W = [y_R1 ... y_RM], each y_R zero-padded below row R (then W_R is
     zero below R and, above, solves the leading R x R system).
     Should a pivot fail at column k (numerically singular Gram, tiny lambda), R < k still use L and
     R >= k use the eigendecomposition of G_(-f)[:R,:R] (eigenvalues clipped at 0), once for all lambda.
  4. Validation predictions H_val[:, :R] [W_R(lambda_1) ... W_R(lambda_L)] in one product per (fold, R).
``cv_reference`` refits every (R, lambda, fold) from scratch with the plain ELM; a test holds both equal.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

from lab.trainer.solver import (
    fit_readout, gram, inv_shifted, make_elm, matmul, ridge_readout, solve_gram, solve_gram_eigh,
)
from shared.elm import DEFAULT_BIAS_SCALE, DEFAULT_WEIGHT_SCALE, ELM, InputScaling
from shared.models import (
    AffineModel, FixedPayloadModel, FrictionBandModel, InertialAffineModel, InertialIdentificationModel, InertialInputExtensionModel,
    InputExtensionModel, ModelSpaceModel, PayloadPredictorModel, least_squares_payload,
)
from shared.payload import theta_from_rows

JOINTS_2_5 = (1, 2, 3, 4)
TRAINING_PAYLOADS_KG = (0.0, 1.0, 3.0, 5.0)
# The paper's Tables II and III (Sec. V-A).
PAPER_TABLE_II_MSE = {  # payload -> per-joint MSE (joints 1..6)
    0.0: (0.07129, 0.06367, 0.06073, 0.3849, 0.002545, 0.7739),
    1.0: (0.1405, 0.05289, 0.03215, 0.1248, 0.006557, 0.7546),
    3.0: (0.2854, 0.1734, 0.0757, 0.07985, 0.02558, 0.7335),
    5.0: (0.4953, 0.7105, 0.2675, 0.1605, 0.005091, 0.9231),
}
PAPER_TABLE_II_VAR = {
    0.0: (0.1426, 0.1273, 0.1214, 0.7699, 0.002545, 1.548),
    1.0: (0.2809, 0.1058, 0.06429, 0.2494, 0.01311, 1.509),
    3.0: (0.5707, 0.3466, 0.1514, 0.1597, 0.05166, 1.467),
    5.0: (0.9905, 1.421, 0.535, 0.321, 0.1362, 1.846),
}
PAPER_TABLE_III = {0.0: (500, 1e-5), 1.0: (500, 1e-5), 3.0: (750, 1e-5), 5.0: (750, 1e-5)}
# Grids. The figures' axes are not in the paper's text; these follow the issue (8 sizes 50..2000 x
# 9 lambda 1e-9..1e-1) and, for the generalist of Method II, a small-R grid around the chosen R = 20.
HIDDEN_GRID = (50, 100, 250, 500, 750, 1000, 1500, 2000)
LAMBDA_GRID = tuple(10.0 ** e for e in range(-9, 0))
GENERALIST_HIDDEN_GRID = (2, 5, 10, 20, 50, 100, 200, 500)
TRAIN_SIZES = (100, 200, 500, 1000, 2000, 5000, 7500)

_CHOL_BLOCK = 256
_GRAM_BLOCK = 256


def _check_pos(name, v):
    if not v > 0:
        raise ValueError(f"{name} must be > 0, got {v}")


# ----------------------------------------------------------------------------------------------------
# Configs
# ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ELMConfig:
    """One ELM: hidden units, ridge lambda, seed of the hidden layer, init scales (see shared.elm)."""

    n_hidden: int = 750
    ridge_lambda: float = 1e-5
    seed: int = 0
    weight_scale: float = DEFAULT_WEIGHT_SCALE
    bias_scale: float = DEFAULT_BIAS_SCALE

    def __post_init__(self):
        if int(self.n_hidden) != self.n_hidden or self.n_hidden < 1:
            raise ValueError(f"n_hidden must be a positive integer, got {self.n_hidden}")
        if not self.ridge_lambda >= 0:
            raise ValueError(f"ridge_lambda must be >= 0, got {self.ridge_lambda}")
        _check_pos("weight_scale", self.weight_scale)
        if not self.bias_scale >= 0:
            raise ValueError(f"bias_scale must be >= 0, got {self.bias_scale}")


@dataclass(frozen=True)
class CVConfig:
    """Grid search with K-fold CV. score_outputs: output columns averaged into the selection score."""

    hidden_sizes: tuple[int, ...] = HIDDEN_GRID
    lambdas: tuple[float, ...] = LAMBDA_GRID
    n_folds: int = 5
    seed: int = 0
    weight_scale: float = DEFAULT_WEIGHT_SCALE
    bias_scale: float = DEFAULT_BIAS_SCALE
    score_outputs: tuple[int, ...] | None = JOINTS_2_5

    def __post_init__(self):
        object.__setattr__(self, "hidden_sizes", tuple(int(r) for r in self.hidden_sizes))
        object.__setattr__(self, "lambdas", tuple(float(l) for l in self.lambdas))
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError(f"hidden_sizes must be non-empty positive integers, got {self.hidden_sizes}")
        if not self.lambdas or min(self.lambdas) < 0:
            raise ValueError(f"lambdas must be non-empty and >= 0, got {self.lambdas}")
        if self.n_folds < 2:
            raise ValueError(f"n_folds must be >= 2, got {self.n_folds}")
        _check_pos("weight_scale", self.weight_scale)


@dataclass(frozen=True)
class CurveConfig:
    """Training-set-size study (Fig 8 / 9): per-payload sizes, trials, and the learners' settings."""

    train_sizes_per_payload: tuple[int, ...] = TRAIN_SIZES
    n_trials: int = 10
    input_extension: ELMConfig = ELMConfig(1500, 1e-5)
    payload_predictor: ELMConfig = ELMConfig(2000, 1e-4)
    specialist: ELMConfig = ELMConfig(500, 1e-5)
    generalist: ELMConfig = ELMConfig(20, 1e-9)
    # hidden layer of the affine model inverted for the payload (affine_inversion); R and lambda as our
    # fixed-payload CV selects them on uniform postures (docs/results.md, Table III)
    affine_inversion: ELMConfig = ELMConfig(2000, 1e-8)

    def __post_init__(self):
        if self.n_trials < 1:
            raise ValueError(f"n_trials must be >= 1, got {self.n_trials}")
        if not self.train_sizes_per_payload or min(self.train_sizes_per_payload) < 2:
            raise ValueError("train_sizes_per_payload must be non-empty sizes >= 2")


# ----------------------------------------------------------------------------------------------------
# Plain fits
# ----------------------------------------------------------------------------------------------------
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


# ----------------------------------------------------------------------------------------------------
# Cross-validation
# ----------------------------------------------------------------------------------------------------
@dataclass
class CVResult:
    """mse: (n_R, n_lambda, O) validation MSE averaged over folds; euclid: (n_R, n_lambda) mean
    Euclidean error over score_outputs; score: (n_R, n_lambda) mean of mse over score_outputs."""

    hidden_sizes: tuple[int, ...]
    lambdas: tuple[float, ...]
    mse: np.ndarray
    mse_folds: np.ndarray
    euclid: np.ndarray
    score_outputs: tuple[int, ...]
    n_samples: int
    method: str
    fallbacks: int = 0

    @property
    def score(self) -> np.ndarray:
        return self.mse[:, :, list(self.score_outputs)].mean(axis=2)

    @property
    def best(self) -> tuple[int, float]:
        i, j = np.unravel_index(np.nanargmin(self.score), self.score.shape)
        return self.hidden_sizes[i], self.lambdas[j]

    def to_json(self) -> dict:
        r, l = self.best
        return {"hidden_sizes": list(self.hidden_sizes), "lambdas": list(self.lambdas),
                "mse": self.mse.tolist(), "euclid": self.euclid.tolist(), "score": self.score.tolist(),
                "score_outputs": list(self.score_outputs), "n_samples": self.n_samples,
                "method": self.method, "best": {"R": r, "lambda": l}, "fallbacks": self.fallbacks}


def fold_indices(n: int, n_folds: int, seed: int) -> list[np.ndarray]:
    """Random, near-equal folds (a seeded permutation dealt round-robin), each sorted."""
    perm = np.random.default_rng(np.random.SeedSequence([int(seed), 0xF01D])).permutation(n)
    return [np.sort(perm[k::n_folds]) for k in range(n_folds)]


def _errors(pred: np.ndarray, target: np.ndarray, sel) -> tuple[np.ndarray, float]:
    e = pred - target
    return np.mean(e ** 2, axis=0), float(np.mean(np.sqrt(np.sum(e[:, sel] ** 2, axis=1))))


def nested_cholesky(a: np.ndarray, block: int = _CHOL_BLOCK) -> int:
    """In-place Cholesky of the lower triangle of a (n, n), float64 (LAPACK potrf through torch).

    Returns how many leading columns are valid (n on success, k where the (k+1)-th pivot failed): the
    leading k x k block of a then holds the Cholesky factor of the leading k x k block of the input.
    ``block`` is kept for API compatibility (LAPACK blocks internally).
    """
    l, k = _nested_cholesky_t(torch.from_numpy(np.ascontiguousarray(a)))
    if k:
        a[:k, :k] = l.numpy()
    return k


def _nested_cholesky_t(a: torch.Tensor) -> tuple[torch.Tensor | None, int]:
    """(L of the largest leading block a[:k, :k] that potrf factors, k). One potrf when a is positive
    definite; on a failed pivot at column k the leading k x k block is refactored (the factor of a leading
    block is the leading block of the factor, so it serves every hidden size R <= k)."""
    k = a.shape[0]
    while k > 0:
        l, info = torch.linalg.cholesky_ex(a[:k, :k])
        if int(info) == 0:
            return l, k
        k = int(info) - 1
    return None, 0


class _TorchThreads:
    """Run torch with n threads inside a block (restored after)."""

    def __init__(self, n: int):
        self.n = n

    def __enter__(self):
        self.old = torch.get_num_threads()
        torch.set_num_threads(self.n)

    def __exit__(self, *exc):
        torch.set_num_threads(self.old)


def cv_fast(x, y, cfg: CVConfig, progress: Callable[[int, int], None] | None = None,
            threads: int | None = None) -> CVResult:
    """Exact K-fold CV over cfg.hidden_sizes x cfg.lambdas (algorithm in the module docstring).

    All heavy linear algebra (Grams, potrf, triangular solves, eigh, validation products) runs in torch
    (MKL) with ``threads`` threads (default: torch's setting); numpy's OpenBLAS is not mixed in, so the
    two libraries' thread pools never compete (they did, several-fold, on 2 cores)."""
    with _TorchThreads(threads or torch.get_num_threads()):
        return _cv_fast(x, y, cfg, progress)


def lower_gram(h: torch.Tensor, block: int = _GRAM_BLOCK) -> torch.Tensor:
    """The lower triangle (with the diagonal blocks) of H^T H, by block rows: half the multiply-adds of
    a full product. The strictly upper part beyond the diagonal blocks is zero; potrf (uplo L) and eigh
    (UPLO L) read only the lower triangle."""
    n = h.shape[1]
    g = torch.zeros((n, n), dtype=h.dtype, device=h.device)
    for s in range(0, n, block):
        e = min(n, s + block)
        torch.mm(h[:, s:e].T, h[:, :e], out=g[s:e, :e])
    return g


def _cv_fast(x, y, cfg: CVConfig, progress) -> CVResult:
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64).reshape(len(x), -1)
    sizes, lams = sorted(cfg.hidden_sizes), list(cfg.lambdas)
    r_max, o, k_f = sizes[-1], y.shape[1], cfg.n_folds
    sel = list(cfg.score_outputs) if cfg.score_outputs is not None else list(range(o))
    folds = fold_indices(len(x), k_f, cfg.seed)
    elm = make_elm(x, r_max, cfg.seed, cfg.weight_scale, cfg.bias_scale)
    cpu = torch.device("cpu")
    with torch.no_grad():
        h = elm.hidden(torch.as_tensor(x, device=cpu) if elm.device.type == "cpu" else x).to(cpu)
        yt = torch.as_tensor(y)
        hf = [h[torch.as_tensor(f)] for f in folds]
        grams = [lower_gram(hk) for hk in hf]
        rhs = [torch.mm(hk.T, yt[torch.as_tensor(f)]) for hk, f in zip(hf, folds)]
        mse = np.zeros((len(sizes), len(lams), k_f, o))
        euclid = np.zeros((len(sizes), len(lams), k_f))
        fallbacks = 0
        total, done = k_f * len(lams), 0
        for fi, f in enumerate(folds):
            others = [j for j in range(k_f) if j != fi]
            g_tr, c_tr = grams[others[0]].clone(), rhs[others[0]].clone()
            for j in others[1:]:
                g_tr += grams[j]
                c_tr += rhs[j]
            diag0 = g_tr.diagonal().clone()
            h_val, y_val = hf[fi], y[f]
            w = {r: torch.empty((r, len(lams) * o), dtype=h.dtype) for r in sizes}  # W_R^T, all lambda
            eig_cache = {}
            for li, lam in enumerate(lams):
                g_tr.diagonal().copy_(diag0 + lam)           # G + lambda I in place (potrf copies its input)
                l, n_ok = _nested_cholesky_t(g_tr)
                cols = slice(li * o, (li + 1) * o)
                ok = [r for r in sizes if r <= n_ok]
                if ok:
                    # One back solve for every R <= n_ok: with y zero-padded below row R, the full system
                    # L^T w = y has w = 0 below R and, above, exactly L[:R,:R]^T w = y[:R].
                    y_fw = torch.linalg.solve_triangular(l, c_tr[:n_ok], upper=False)
                    z = torch.zeros((n_ok, len(ok) * o), dtype=h.dtype)
                    for i, r in enumerate(ok):
                        z[:r, i * o:(i + 1) * o] = y_fw[:r]
                    wz = torch.linalg.solve_triangular(l.mT, z, upper=True)
                    for i, r in enumerate(ok):
                        w[r][:, cols] = wz[:r, i * o:(i + 1) * o]
                for r in sizes[len(ok):]:
                    fallbacks += 1
                    if r not in eig_cache:
                        g_tr.diagonal().copy_(diag0)
                        s, v = torch.linalg.eigh(g_tr[:r, :r])
                        eig_cache[r] = (torch.clamp(s, min=0.0), v, v.T @ c_tr[:r])
                    s, v, p = eig_cache[r]
                    w[r][:, cols] = v @ (p * inv_shifted(s, lam)[:, None])
                done += 1
                if progress:
                    progress(done, total)
            for ri, r in enumerate(sizes):
                pred = torch.mm(h_val[:, :r], w[r]).numpy()
                for li in range(len(lams)):
                    mse[ri, li, fi], euclid[ri, li, fi] = _errors(pred[:, li * o:(li + 1) * o], y_val, sel)
    order = [sizes.index(r) for r in cfg.hidden_sizes]
    return CVResult(tuple(cfg.hidden_sizes), tuple(lams), mse.mean(axis=2)[order], mse[order],
                    euclid.mean(axis=2)[order], tuple(sel), len(x), "fast", fallbacks)


def cv_reference(x, y, cfg: CVConfig, progress: Callable[[int, int], None] | None = None) -> CVResult:
    """The plain reference: every (R, lambda, fold) refits an R-unit ELM from scratch."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64).reshape(len(x), -1)
    o = y.shape[1]
    sel = list(cfg.score_outputs) if cfg.score_outputs is not None else list(range(o))
    folds = fold_indices(len(x), cfg.n_folds, cfg.seed)
    scaling = InputScaling.from_data(x)
    mse = np.zeros((len(cfg.hidden_sizes), len(cfg.lambdas), cfg.n_folds, o))
    euclid = np.zeros(mse.shape[:3])
    total, done = mse.shape[0] * mse.shape[1] * mse.shape[2], 0
    for ri, r in enumerate(cfg.hidden_sizes):
        for li, lam in enumerate(cfg.lambdas):
            for fi, f in enumerate(folds):
                train = np.setdiff1d(np.arange(len(x)), f)
                elm = ELM.create(x.shape[1], r, cfg.seed, scaling, cfg.weight_scale, cfg.bias_scale)
                fit_readout(elm, x[train], y[train], lam)
                mse[ri, li, fi], euclid[ri, li, fi] = _errors(elm.predict(x[f]), y[f], sel)
                done += 1
                if progress:
                    progress(done, total)
    return CVResult(tuple(cfg.hidden_sizes), tuple(cfg.lambdas), mse.mean(axis=2), mse,
                    euclid.mean(axis=2), tuple(sel), len(x), "reference")


# ----------------------------------------------------------------------------------------------------
# Baselines
# ----------------------------------------------------------------------------------------------------
def nominal_torque(q, payload_kg, cog_m=None) -> np.ndarray:
    """Baseline (a): the nominal UR5's rigid-body static torque with the declared payload."""
    from shared.ur5.dh import DEFAULT_PAYLOAD_COG_M, static_torque
    q = np.asarray(q, dtype=np.float64)
    p = np.broadcast_to(np.asarray(payload_kg, dtype=np.float64), q.shape[:1])
    return static_torque(q, p, DEFAULT_PAYLOAD_COG_M if cog_m is None else cog_m)


def _payload_regressor(q):
    """Y (N, 6, 24) and the payload block Y6 (N, 6, 4) of the gravity regressor."""
    from shared.ur5.dh import gravity_regressor
    y = gravity_regressor(np.asarray(q, dtype=np.float64))
    return y, y[..., 20:24]


@dataclass
class GravityIdentification:
    """Baseline (c): least squares on tau = Y(q) theta + p Y6(q) phi (theta: the 24 raw link parameters,
    phi = (1, c_x, c_y, c_z) per kg of payload), minimum-norm over the unidentifiable directions."""

    theta: np.ndarray
    phi: np.ndarray

    @classmethod
    def fit(cls, q, tau, payload_kg, rcond: float = 1e-10) -> "GravityIdentification":
        y, y6 = _payload_regressor(q)
        p = np.broadcast_to(np.asarray(payload_kg, dtype=np.float64), (len(q),))
        varies = np.ptp(p) > 0
        a = np.concatenate([y, p[:, None, None] * y6], axis=2) if varies else y
        sol = np.linalg.lstsq(a.reshape(-1, a.shape[2]), np.asarray(tau, np.float64).reshape(-1),
                              rcond=rcond)[0]
        theta = sol[:24].copy()
        phi = sol[24:] if varies else np.zeros(4)  # a fixed payload is lumped into link 6's theta
        return cls(theta, phi)

    def predict_torque(self, q, payload_kg=0.0) -> np.ndarray:
        y, y6 = _payload_regressor(q)
        p = np.broadcast_to(np.asarray(payload_kg, dtype=np.float64), (len(q),))
        return y @ self.theta + p[:, None] * (y6 @ self.phi)

    def predict_payload(self, q, tau) -> np.ndarray:
        """Per posture least squares of tau = Y theta + p Y6 phi."""
        y, y6 = _payload_regressor(q)
        return least_squares_payload(y @ self.theta, y6 @ self.phi, tau)


def nominal_payload(q, tau) -> np.ndarray:
    """Baseline (a) for payload: per-posture least squares on tau = tau_nom(q, 0) + p dtau/dp."""
    t0 = nominal_torque(q, 0.0)
    return least_squares_payload(t0, nominal_torque(q, 1.0) - t0, tau)


# ----------------------------------------------------------------------------------------------------
# Fixed payload (Tables II, III; Fig 4)
# ----------------------------------------------------------------------------------------------------
def train_fixed(q, tau, payload_kg: float, cfg: ELMConfig, metadata: dict | None = None) -> FixedPayloadModel:
    elm = fit_elm(q, tau, cfg)
    meta = {"inputs": _Q_IO, "outputs": _TAU_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed, "payload_kg": float(payload_kg)}
    meta.update(metadata or {})
    return FixedPayloadModel(elm, payload_kg, meta)


_Q_IO = [{"name": f"q{i}", "unit": "rad"} for i in range(1, 7)]
_TAU_IO = [{"name": f"tau{i}", "unit": "Nm"} for i in range(1, 7)]
_P_IO = [{"name": "payload_kg", "unit": "kg"}]


def subsample(n_total: int, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5AB]))
    return np.sort(rng.choice(n_total, size=min(n, n_total), replace=False))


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
def train_input_extension(q, payload, tau, cfg: ELMConfig = ELMConfig(1500, 1e-5),
                          metadata: dict | None = None) -> InputExtensionModel:
    x = np.concatenate([q, np.asarray(payload, np.float64).reshape(-1, 1)], axis=1)
    elm = fit_elm(x, tau, cfg)
    meta = {"inputs": _Q_IO + _P_IO, "outputs": _TAU_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed, "training_payloads_kg": sorted(set(np.round(np.asarray(payload), 9).tolist()))}
    meta.update(metadata or {})
    return InputExtensionModel(elm, meta)


def train_payload_predictor(q, tau, payload, cfg: ELMConfig = ELMConfig(2000, 1e-4),
                            metadata: dict | None = None) -> PayloadPredictorModel:
    x = np.concatenate([q, tau], axis=1)
    elm = fit_elm(x, np.asarray(payload, np.float64).reshape(-1, 1), cfg)
    meta = {"inputs": _Q_IO + _TAU_IO, "outputs": _P_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed}
    meta.update(metadata or {})
    return PayloadPredictorModel(elm, meta)


# ----------------------------------------------------------------------------------------------------
# Method II: regression in the model space (and baseline (b), its linear-in-payload rival)
# ----------------------------------------------------------------------------------------------------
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


def train_model_space(q, payload, tau, specialist: ELMConfig = ELMConfig(500, 1e-5),
                      generalist: ELMConfig = ELMConfig(20, 1e-9), linear: bool = False,
                      metadata: dict | None = None) -> ModelSpaceModel | AffineModel:
    """Method II (or, linear=True, baseline (b)) from data at a few fixed payloads."""
    if linear:
        return train_affine_readout(q, payload, tau, specialist, metadata)
    return train_model_space_pair(q, payload, tau, specialist, generalist, metadata)[0]


def _specialists_and_meta(q, payload, tau, specialist: ELMConfig, metadata: dict | None):
    """The shared hidden layer, the per-payload readouts and the artifact metadata of a model-space fit."""
    qg, tg = _group(np.asarray(q), np.asarray(tau), payload)
    hidden, readouts = fit_specialists(qg, tg, specialist)
    meta = {"inputs": _Q_IO + _P_IO, "outputs": _TAU_IO, "R": specialist.n_hidden,
            "lambda": specialist.ridge_lambda, "seed": specialist.seed, "training_payloads_kg": sorted(readouts)}
    meta.update(metadata or {})
    return hidden, readouts, meta


def train_affine_readout(q, payload, tau, specialist: ELMConfig = ELMConfig(500, 1e-5),
                         metadata: dict | None = None) -> AffineModel:
    """Baseline (b) alone (kind model_space_linear): specialists and W(p) = A + p B, no generalist."""
    hidden, readouts, meta = _specialists_and_meta(q, payload, tau, specialist, metadata)
    return AffineModel(hidden, 6, *fit_linear_readout(readouts), metadata=meta)


def train_model_space_pair(q, payload, tau, specialist: ELMConfig = ELMConfig(500, 1e-5),
                           generalist: ELMConfig = ELMConfig(20, 1e-9),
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
                mse[ri, li, fi], euclid[ri, li, fi] = _errors(pred, tau[f], list(JOINTS_2_5))
        done += 1
        if progress:
            progress(done, total)
    return CVResult(tuple(hidden_sizes), tuple(lambdas), mse.mean(axis=2), mse, euclid.mean(axis=2),
                    JOINTS_2_5, len(q), "model_space")


# ----------------------------------------------------------------------------------------------------
# Training-set-size study (Fig 8, Fig 9) with the baselines
# ----------------------------------------------------------------------------------------------------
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


def rmse(a, b) -> float:
    return float(math.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))




# ----------------------------------------------------------------------------------------------------
# Mass and CoG: the kinds parameterised by the payload's inertial parameters theta = (m, m c)
# ----------------------------------------------------------------------------------------------------
INERTIAL_KINDS = ("inertial_affine", "input_extension_inertial", "inertial_identification")
_THETA_IO = [{"name": "m", "unit": "kg"}, {"name": "m_cx", "unit": "kg m"}, {"name": "m_cy", "unit": "kg m"},
             {"name": "m_cz", "unit": "kg m"}]


def _payload_rows(payload_rows, n: int) -> np.ndarray:
    r = np.asarray(payload_rows, dtype=np.float64)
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


def train_inertial_affine(q, payload_rows, tau, cfg: ELMConfig = ELMConfig(1000, 1e-8),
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
    from lab.trainer.solver import solve_gram
    q = np.asarray(q, dtype=np.float64)
    tau = np.asarray(tau, dtype=np.float64).reshape(len(q), -1)
    rows = _payload_rows(payload_rows, len(q))
    design = theta_design(rows)
    if design["rank"] < 5:
        raise ValueError(f"the training payloads span {design['rank']} of the 5 directions of (1, m, m c) "
                         f"({design['conditions']} distinct (mass, CoG) conditions): add payloads with other "
                         "masses and CoGs off the flange axis (e.g. the cond_* collector presets)")
    theta = theta_from_rows(rows)
    spec = make_elm(q, cfg.n_hidden, cfg.seed, cfg.weight_scale, cfg.bias_scale)
    r, o = cfg.n_hidden, tau.shape[1]
    if method == "auto":
        method = "conditions" if design["conditions"] <= max_conditions else "kronecker"
    if method == "conditions":
        # One ridge readout per (mass, CoG) condition on the shared hidden layer, then the affine
        # W(theta) by least squares through them: E (C, 5) = [1, theta_c], E X = [W_c] (C, O R).
        cond, inv = np.unique(np.round(rows, 9), axis=0, return_inverse=True)
        readouts = []
        for ci in range(len(cond)):
            m = inv.reshape(-1) == ci
            readouts.append(ridge_readout(spec.hidden(q[m]), torch.as_tensor(tau[m], device=spec.device),
                                          cfg.ridge_lambda).cpu().numpy().reshape(-1))
        e = np.column_stack([np.ones(len(cond)), theta_from_rows(cond)])
        w = np.linalg.lstsq(e, np.stack(readouts), rcond=None)[0].reshape(5, o, r)
    elif method == "kronecker":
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
        v = solve_gram(g, c, cfg.ridge_lambda).cpu().numpy().reshape(5, r, o)   # V_k (R, O)
        w = np.empty((5, o, r))
        w[1:] = v[1:].transpose(0, 2, 1) / sd[:, None, None]
        w[0] = v[0].T - np.einsum("k,kor->or", mu / sd, v[1:].transpose(0, 2, 1))
    else:
        raise ValueError(f"method must be auto, conditions or kronecker, got {method!r}")
    model = InertialAffineModel(spec, w)
    resid = model.predict_torque(q, rows) - tau
    meta = {"inputs": _Q_IO + _THETA_IO, "outputs": _TAU_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed, "theta_design": design, "method": method,
            "residual_rms_nm": np.sqrt(np.mean(resid ** 2, axis=0)).tolist()}
    meta.update(metadata or {})
    model.metadata = meta
    return model


def train_inertial_input_extension(q, payload_rows, tau, cfg: ELMConfig = ELMConfig(1500, 1e-5),
                                   metadata: dict | None = None) -> InertialInputExtensionModel:
    """Method I extended by the CoG: one ELM on (q, m, m c) -> tau (kind input_extension_inertial)."""
    q = np.asarray(q, dtype=np.float64)
    rows = _payload_rows(payload_rows, len(q))
    elm = fit_elm(np.concatenate([q, theta_from_rows(rows)], axis=1), tau, cfg)
    meta = {"inputs": _Q_IO + _THETA_IO, "outputs": _TAU_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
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
    rows = _payload_rows(payload_rows, len(q))
    y, y6 = _payload_regressor(q)
    target = np.asarray(tau, np.float64).reshape(len(q), 6) - np.einsum("njk,nk->nj", y6, theta_from_rows(rows))
    theta = np.linalg.lstsq(y.reshape(-1, 24), target.reshape(-1), rcond=rcond)[0]
    model = InertialIdentificationModel(theta)
    resid = model.predict_torque(q, rows) - np.asarray(tau, np.float64).reshape(len(q), 6)
    meta = {"inputs": _Q_IO + _THETA_IO, "outputs": _TAU_IO, "theta_design": theta_design(rows),
            "residual_rms_nm": np.sqrt(np.mean(resid ** 2, axis=0)).tolist()}
    meta.update(metadata or {})
    model.metadata = meta
    return model


# ----------------------------------------------------------------------------------------------------
# The friction band as a model (beyond the paper)
# ----------------------------------------------------------------------------------------------------
_BAND_IO = [{"name": f"band{i}", "unit": "Nm"} for i in range(1, 7)]
# A joint's band is learned when the ELM's held-out RMS error is below this share of the constant's
# (the training median): a band that hardly varies with q and payload is one number per joint.
BAND_LEARNED_MAX_RATIO = 0.8


def train_friction_band(q, payload_kg, band, cfg: ELMConfig = ELMConfig(300, 1e-4),
                        metadata: dict | None = None, holdout_fraction: float = 0.2) -> FrictionBandModel:
    """The friction band's half-width per joint (two-sided rows' band1..6) as a function of (q, payload
    mass) (kind friction_band). An ELM on (q, m) is fitted on all but a held-out share of the rows
    (seeded), compared per joint on them with the constant (the median of the training part), and
    the joint keeps the ELM where its RMS error is below BAND_LEARNED_MAX_RATIO of the constant's;
    then both are refitted on every row. metadata gets, per joint, the held-out RMS errors of both
    ("heldout_rms_nm": {"constant", "learned"}), the band's median and 90th percentile and which
    joints were learned. Rows with a NaN band (one-sided) are rejected: ValueError."""
    q = np.asarray(q, np.float64)
    band = np.asarray(band, np.float64).reshape(len(q), 6)
    p = np.asarray(payload_kg, np.float64).reshape(len(q))
    if not np.isfinite(band).all():
        raise ValueError("the friction band needs two-sided rows (band1..6 measured): a one-sided row has band NaN")
    if len(q) < 20:
        raise ValueError(f"the friction band needs at least 20 rows, got {len(q)}")
    x = np.column_stack([q, p])
    rng = np.random.default_rng(np.random.SeedSequence([int(cfg.seed), 0xBA4D]))
    held = np.zeros(len(q), bool)
    held[rng.choice(len(q), size=max(1, int(round(holdout_fraction * len(q)))), replace=False)] = True
    fit = fit_elm(x[~held], band[~held], cfg)
    const = np.median(band[~held], axis=0)
    rms_const = np.sqrt(np.mean((band[held] - const) ** 2, axis=0))
    rms_elm = np.sqrt(np.mean((np.maximum(fit.predict(x[held]), 0.0) - band[held]) ** 2, axis=0))
    learned = rms_elm < BAND_LEARNED_MAX_RATIO * np.maximum(rms_const, 1e-12)
    elm = fit_elm(x, band, cfg)
    meta = {"inputs": _Q_IO + _P_IO, "outputs": _BAND_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed, "learned_max_ratio": BAND_LEARNED_MAX_RATIO, "learned": learned.tolist(),
            "heldout_rows": int(held.sum()),
            "heldout_rms_nm": {"constant": rms_const.tolist(), "learned": rms_elm.tolist()},
            "band_median_nm": np.median(band, axis=0).tolist(),
            "band_p90_nm": np.percentile(band, 90, axis=0).tolist()}
    meta.update(metadata or {})
    return FrictionBandModel(elm, np.median(band, axis=0), learned, meta)


# ----------------------------------------------------------------------------------------------------
# Cross-validation of the inertial affine model: R, lambda and postures per condition
# ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InertialCVConfig:
    """K-fold CV of inertial_affine (the "conditions" fit): folds dealt within every (mass, CoG)
    condition; ``sizes``: postures per condition the training part is cut to (0: all of it);
    payloads are estimated from ``estimate_postures`` validation rows of a condition at a time."""

    hidden_sizes: tuple[int, ...] = (1000, 2000, 4000, 8000)
    lambdas: tuple[float, ...] = (1e-10, 1e-8, 1e-6)
    sizes: tuple[int, ...] = (0,)
    n_folds: int = 3
    seed: int = 0
    estimate_postures: int = 4

    def __post_init__(self):
        object.__setattr__(self, "hidden_sizes", tuple(int(r) for r in self.hidden_sizes))
        object.__setattr__(self, "lambdas", tuple(float(v) for v in self.lambdas))
        object.__setattr__(self, "sizes", tuple(int(n) for n in self.sizes))
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError(f"hidden_sizes must be positive, got {self.hidden_sizes}")
        if not self.lambdas or min(self.lambdas) < 0:
            raise ValueError(f"lambdas must be >= 0, got {self.lambdas}")
        if not self.sizes or min(self.sizes) < 0:
            raise ValueError(f"sizes must be >= 0 (0: all), got {self.sizes}")
        if self.n_folds < 2 or self.estimate_postures < 2:
            raise ValueError("n_folds and estimate_postures must be >= 2")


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


def cv_inertial_affine(q, payload_rows, tau, cfg: InertialCVConfig = InertialCVConfig(), progress=None) -> dict:
    """K-fold CV of the inertial_affine model over hidden sizes, lambdas and training postures per
    condition (the fit of train_inertial_affine, method "conditions", refitted per fold). Per cell:
    the validation torque RMS per joint, and the mass and CoG RMS errors of payloads estimated from
    ``estimate_postures`` validation postures of a condition at a time (random postures: D-optimal
    ones, as lab.payload_estimate picks, do better). Best: the least mass error (the CoG error
    breaks ties at 1 %), per size. Returns JSON-ready figures."""
    q = np.asarray(q, np.float64)
    tau = np.asarray(tau, np.float64).reshape(len(q), 6)
    rows = _payload_rows(payload_rows, len(q))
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
    shape = (len(cfg.sizes), len(cfg.hidden_sizes), len(cfg.lambdas))
    torque_sq = np.zeros(shape + (6,))
    mass_sq, cog_sq, counts, torque_n = np.zeros(shape), np.zeros(shape), np.zeros(shape), np.zeros(shape)
    total, done = len(cfg.hidden_sizes) * cfg.n_folds, 0
    for ri, r in enumerate(cfg.hidden_sizes):
        spec = make_elm(q, r, cfg.seed)
        for fi in range(cfg.n_folds):
            val = {c: members[c][folds_of[c][fi]] for c in members}
            trn_all = {c: np.setdiff1d(members[c], val[c]) for c in members}
            # Training postures of a condition are nested across sizes (a size takes the first n
            # of the fold's): the Gram grows by the rows between one size and the next.
            order = sorted(range(len(cfg.sizes)), key=lambda si: cfg.sizes[si] or np.inf)
            readouts = {(si, li): [] for si in range(len(cfg.sizes)) for li in range(len(cfg.lambdas))}
            for c in range(len(cond)):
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
            for si in range(len(cfg.sizes)):
                for li in range(len(cfg.lambdas)):
                    w = (e_pinv @ np.stack(readouts[si, li])).reshape(5, 6, r)
                    model = InertialAffineModel(spec, w)
                    for c in range(len(cond)):
                        v = val[c]
                        a_v, b_v = model.terms(q[v])
                        pred = a_v + np.einsum("nok,k->no", b_v, theta_from_rows(cond[c:c + 1])[0])
                        torque_sq[si, ri, li] += ((pred - tau[v]) ** 2).sum(axis=0)
                        torque_n[si, ri, li] += len(v)
                        dm, dc = _theta_errors(a_v, b_v, tau[v], rows[v], cfg.estimate_postures)
                        mass_sq[si, ri, li] += (dm ** 2).sum()
                        cog_sq[si, ri, li] += (dc ** 2).sum()
                        counts[si, ri, li] += len(dm)
            done += 1
            if progress:
                progress(done, total)
    torque_rms = np.sqrt(torque_sq / np.maximum(torque_n, 1)[..., None])
    mass_rms, cog_rms = np.sqrt(mass_sq / np.maximum(counts, 1)), np.sqrt(cog_sq / np.maximum(counts, 1))
    best = []
    for si, size in enumerate(cfg.sizes):
        score = mass_rms[si] * (1 + 0.01 * cog_rms[si] / max(float(cog_rms[si].max()), 1e-12))
        ri, li = np.unravel_index(int(np.argmin(score)), score.shape)
        per_cond = [int(min(size, len(trn_all[c])) if size else len(trn_all[c])) for c in members]
        best.append({"postures_per_condition": size or None, "train_rows_per_condition": per_cond,
                     "R": cfg.hidden_sizes[ri], "lambda": cfg.lambdas[li], "mass_rms_kg": float(mass_rms[si, ri, li]),
                     "cog_rms_m": float(cog_rms[si, ri, li]), "torque_rms_nm": torque_rms[si, ri, li].tolist()})
    return {"method": "inertial_affine", "n_rows": int(len(q)), "conditions": cond.tolist(), "n_folds": cfg.n_folds,
            "hidden_sizes": list(cfg.hidden_sizes), "lambdas": list(cfg.lambdas), "sizes": list(cfg.sizes),
            "estimate_postures": cfg.estimate_postures, "torque_rms_nm": torque_rms.tolist(),
            "mass_rms_kg": mass_rms.tolist(), "cog_rms_m": cog_rms.tolist(), "best": best}
