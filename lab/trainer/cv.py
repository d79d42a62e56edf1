"""K-fold cross-validation of the ELM over hidden sizes R and ridge lambdas (pure: no Zenoh, no clock).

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

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from lab.trainer.config import CVConfig
from lab.trainer.solver import fit_readout, inv_shifted, make_elm
from shared.elm import ELM, InputScaling

_CHOL_BLOCK = 256
_GRAM_BLOCK = 256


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


def validation_errors(pred: np.ndarray, target: np.ndarray, sel) -> tuple[np.ndarray, float]:
    """Per-output MSE and the mean Euclidean error over the output columns sel."""
    e = pred - target
    return np.mean(e ** 2, axis=0), float(np.mean(np.sqrt(np.sum(e[:, sel] ** 2, axis=1))))


def ticker(progress: Callable[[int, int], None] | None, total: int) -> Callable[[], None]:
    """A step counter: each call counts one step done and reports (done, total) to progress, if any."""
    done = [0]

    def tick():
        done[0] += 1
        if progress:
            progress(done[0], total)
    return tick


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
    o, k_f = y.shape[1], cfg.n_folds
    sel = list(cfg.score_outputs) if cfg.score_outputs is not None else list(range(o))
    folds = fold_indices(len(x), k_f, cfg.seed)
    elm = make_elm(x, sizes[-1], cfg.seed, cfg.weight_scale, cfg.bias_scale)
    cpu = torch.device("cpu")
    with torch.no_grad():
        h = elm.hidden(torch.as_tensor(x, device=cpu) if elm.device.type == "cpu" else x).to(cpu)
        yt = torch.as_tensor(y)
        hf = [h[torch.as_tensor(f)] for f in folds]
        grams = [lower_gram(hk) for hk in hf]
        rhs = [torch.mm(hk.T, yt[torch.as_tensor(f)]) for hk, f in zip(hf, folds)]
        mse = np.zeros((len(sizes), len(lams), k_f, o))
        euclid = np.zeros((len(sizes), len(lams), k_f))
        fallbacks, tick = 0, ticker(progress, k_f * len(lams))
        for fi, f in enumerate(folds):
            g_tr, c_tr = _training_sums(grams, rhs, fi)
            w, n_fallbacks = _fold_readouts(g_tr, c_tr, sizes, lams, o, tick)
            fallbacks += n_fallbacks
            for ri, r in enumerate(sizes):
                pred = torch.mm(hf[fi][:, :r], w[r]).numpy()
                for li in range(len(lams)):
                    mse[ri, li, fi], euclid[ri, li, fi] = validation_errors(pred[:, li * o:(li + 1) * o], y[f], sel)
    order = [sizes.index(r) for r in cfg.hidden_sizes]
    return CVResult(tuple(cfg.hidden_sizes), tuple(lams), mse.mean(axis=2)[order], mse[order],
                    euclid.mean(axis=2)[order], tuple(sel), len(x), "fast", fallbacks)


def _training_sums(grams: list, rhs: list, fi: int) -> tuple[torch.Tensor, torch.Tensor]:
    """G_(-f) and C_(-f): the sums of the other folds' Grams and right-hand sides (fresh tensors)."""
    others = [j for j in range(len(grams)) if j != fi]
    g_tr, c_tr = grams[others[0]].clone(), rhs[others[0]].clone()
    for j in others[1:]:
        g_tr += grams[j]
        c_tr += rhs[j]
    return g_tr, c_tr


def _fold_readouts(g_tr: torch.Tensor, c_tr: torch.Tensor, sizes: list, lams: list, o: int,
                   tick: Callable[[], None]) -> tuple[dict, int]:
    """W_R^T (R, n_lambda O) of every R in sizes for one fold's training Gram (changed in place on its
    diagonal, restored to G_(-f) + lambda_last I) and the number of eigendecomposition fallbacks."""
    diag0 = g_tr.diagonal().clone()
    w = {r: torch.empty((r, len(lams) * o), dtype=g_tr.dtype) for r in sizes}  # W_R^T, all lambda
    eig_cache, fallbacks = {}, 0
    for li, lam in enumerate(lams):
        g_tr.diagonal().copy_(diag0 + lam)           # G + lambda I in place (potrf copies its input)
        l, n_ok = _nested_cholesky_t(g_tr)
        cols = slice(li * o, (li + 1) * o)
        ok = [r for r in sizes if r <= n_ok]
        if ok:
            _nested_back_solve(l, c_tr, n_ok, ok, o, w, cols)
        for r in sizes[len(ok):]:
            fallbacks += 1
            if r not in eig_cache:
                g_tr.diagonal().copy_(diag0)
                s, v = torch.linalg.eigh(g_tr[:r, :r])
                eig_cache[r] = (torch.clamp(s, min=0.0), v, v.T @ c_tr[:r])
            s, v, p = eig_cache[r]
            w[r][:, cols] = v @ (p * inv_shifted(s, lam)[:, None])
        tick()
    return w, fallbacks


def _nested_back_solve(l: torch.Tensor, c_tr: torch.Tensor, n_ok: int, ok: list, o: int, w: dict,
                       cols: slice) -> None:
    """W_R for every R in ok (all <= n_ok) from the Cholesky factor l of the leading n_ok block, into
    w[R][:, cols]. One back solve for every R: with y zero-padded below row R, the full system
    L^T w = y has w = 0 below R and, above, exactly L[:R,:R]^T w = y[:R]."""
    y_fw = torch.linalg.solve_triangular(l, c_tr[:n_ok], upper=False)
    z = torch.zeros((n_ok, len(ok) * o), dtype=l.dtype)
    for i, r in enumerate(ok):
        z[:r, i * o:(i + 1) * o] = y_fw[:r]
    wz = torch.linalg.solve_triangular(l.mT, z, upper=True)
    for i, r in enumerate(ok):
        w[r][:, cols] = wz[:r, i * o:(i + 1) * o]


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
                mse[ri, li, fi], euclid[ri, li, fi] = validation_errors(elm.predict(x[f]), y[f], sel)
                done += 1
                if progress:
                    progress(done, total)
    return CVResult(tuple(cfg.hidden_sizes), tuple(cfg.lambdas), mse.mean(axis=2), mse,
                    euclid.mean(axis=2), tuple(sel), len(x), "reference")
