"""Ridge regression for the ELM readout (paper Eq. 3), exact, through the Gram matrix.

W_out = argmin ||H W^T - T||^2 + lambda ||W||^2: (H^T H + lambda I) W^T = H^T T by Cholesky; should
the Cholesky fail (the Gram matrix is numerically singular and lambda tiny), by a symmetric
eigendecomposition with the eigenvalues clipped at zero, W^T = V diag(1 / (s + lambda)) V^T H^T T,
directions with s + lambda at rounding level (<= R eps max(s)) dropped as in a pseudo-inverse.
"""
from __future__ import annotations

import numpy as np
import torch

from shared.elm import ELM, InputScaling, as_tensor, default_device


def matmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b in float64. On CPU through numpy's BLAS (zero-copy views): torch's CPU wheel ships MKL,
    whose dgemm ran at ~35 GFLOP/s on the 2-core AMD EPYC we measured against ~63 GFLOP/s for numpy's
    OpenBLAS; on CUDA plain torch."""
    if a.device.type == "cpu" and b.device.type == "cpu":
        return torch.from_numpy(np.matmul(a.numpy(), b.numpy()))
    return a @ b


def gram(h: torch.Tensor) -> torch.Tensor:
    """H^T H (R, R)."""
    return matmul(h.T, h)


def solve_gram(gram: torch.Tensor, rhs: torch.Tensor, ridge_lambda: float) -> torch.Tensor:
    """Solve (gram + lambda I) X = rhs: Cholesky, falling back to a clipped eigendecomposition."""
    n = gram.shape[0]
    a = gram + ridge_lambda * torch.eye(n, dtype=gram.dtype, device=gram.device)
    chol, info = torch.linalg.cholesky_ex(a)
    if int(info) == 0:
        return torch.cholesky_solve(rhs, chol)
    return solve_gram_eigh(gram, rhs, [ridge_lambda])[0]


def solve_gram_eigh(gram: torch.Tensor, rhs: torch.Tensor, lambdas) -> list[torch.Tensor]:
    """All-lambda solve: (gram + lam I)^-1 rhs = V diag(1/(s+lam)) V^T rhs, eigenvalues clipped at 0."""
    s, v = torch.linalg.eigh(gram)
    s = torch.clamp(s, min=0.0)
    p = matmul(v.T, rhs)
    return [matmul(v, p * inv_shifted(s, lam)[:, None]) for lam in lambdas]


def inv_shifted(s, lam: float):
    """1 / (s + lam), with directions at rounding level (s + lam <= n eps max(s)) dropped (pseudo-inverse)."""
    tol = s.shape[0] * float(torch.finfo(s.dtype).eps) * float(s.max()) if s.numel() else 0.0
    d = s + lam
    return torch.where(d > tol, 1.0 / torch.clamp(d, min=1e-300), torch.zeros_like(d))


def ridge_readout(h, t, ridge_lambda: float) -> torch.Tensor:
    """W_out (O, R) of Eq. 3 for hidden states h (N, R) and targets t (N, O)."""
    if ridge_lambda < 0:
        raise ValueError(f"ridge_lambda must be >= 0, got {ridge_lambda}")
    h = as_tensor(h, h.device if isinstance(h, torch.Tensor) else default_device())
    t = as_tensor(t, h.device)
    if t.ndim == 1:
        t = t[:, None]
    return solve_gram(gram(h), matmul(h.T, t), ridge_lambda).T.contiguous()


def fit_readout(elm: ELM, x, y, ridge_lambda: float) -> ELM:
    """Fit elm's readout on (x (N, I), y (N, O)) by ridge regression; returns elm."""
    y = as_tensor(y, elm.device)
    if y.ndim == 1:
        y = y[:, None]
    elm.set_readout(ridge_readout(elm.hidden(x), y, ridge_lambda))
    return elm


def make_elm(x_train, n_hidden: int, seed: int, weight_scale: float = 1.0, bias_scale: float = 1.0,
             scaling: InputScaling | None = None) -> ELM:
    """An unfitted ELM whose input scaling comes from x_train (unless given)."""
    x_train = np.asarray(x_train, dtype=np.float64)
    return ELM.create(x_train.shape[1], n_hidden, seed, scaling or InputScaling.from_data(x_train),
                      weight_scale, bias_scale)
