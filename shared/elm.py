"""Extreme Learning Machine (ELM): forward pass, ridge readout and the model-artifact format.

Shared by the trainer, the model server and the interaction service; needs nothing from the trainer.

ELM (paper Sec. III-A, Eq. 2): for an input x in R^I,
    x_s   = (x - center) / half_range                      (input scaling, per input dimension)
    h_j   = f(sum_k W_inp[j, k] x_s[k] + b[j]),  f(a) = 1 / (1 + exp(-a))   (R logistic hidden units)
    y_o   = sum_j W_out[o, j] h_j                            (readout, no output bias)

Input scaling: ``InputScaling.from_data`` maps each input's training range [min, max] onto [-1, 1]
(center = (min + max) / 2, half_range = (max - min) / 2; a constant input gets half_range 1).

Initialisation (fixed afterwards): hidden unit j's weights and bias are drawn i.i.d. uniform,
    W_inp[j, k] ~ U(-weight_scale, +weight_scale),   b[j] ~ U(-bias_scale, +bias_scale),
from numpy's PCG64 seeded with SeedSequence([seed, j // 64]) (blocks of 64 units). Unit j therefore
depends only on (seed, j, I): the first R units of an R_max-unit ELM *are* the R-unit ELM with the same
seed ("nested hidden layers"), which the fast cross-validation relies on.

Readout (Eq. 3): W_out = argmin ||H W^T - T||^2 + lambda ||W||^2, solved exactly through the Gram
matrix: (H^T H + lambda I) W^T = H^T T by Cholesky; should the Cholesky fail (the Gram matrix is
numerically singular and lambda tiny), by a symmetric eigendecomposition with the eigenvalues clipped
at zero: W^T = V diag(1 / (s + lambda)) V^T H^T T, directions with s + lambda at rounding level
(<= R eps max(s)) dropped as in a pseudo-inverse.

Computation is torch float64 on ``default_device()`` (CUDA when present, else CPU); ``predict`` accepts
numpy or torch input and returns the same kind, processing the batch in chunks (no per-sample loop).
On CPU, prediction is the fused kernel ``_cpu_forward``: [x, 1] @ [A; c] (scaling and bias folded into
one (I+1, R) matrix), in-place ``torch.sigmoid_``, @ W_out^T, in L2-sized chunks split over
``PREDICT_THREADS`` threads. Prediction precision is float64 by default; ``precision="float32"``
(``ELM.predict``, ``load_artifact``, ``model.set_precision``) runs the hidden layer and readout in
float32 (about 2x faster on CPU): on the simulated UR5 its error is < 1 % of the noise floor's MSE on
every joint (docs/learning.md). Training and CV are always float64.

Artifacts: ``save_artifact(path, model, metadata)`` writes ``<name>.npz`` (weights, plain arrays, no
pickle) and ``<name>.json`` (metadata); ``load_artifact(path)`` returns a model object with the uniform
interface below. ``path`` is either a stem/``.json``/``.npz`` file name or a directory (then the files are
``<dir>/model.npz`` and ``<dir>/model.json``).

Uniform model interface (all kinds):
    model.kind                      one of ARTIFACT_KINDS
    model.metadata                  the JSON metadata (dict)
    model.predict_torque(q (N,6) [rad], payload_kg (N,) | float | None) -> (N,6) [Nm]   torque models
    model.predict_payload(q (N,6) [rad], tau (N,6) [Nm]) -> (N,) [kg]                  payload predictor,
                                                                                      model_space_linear
A torque model that cannot honour the call raises ValueError (a fixed-payload model asked about another
payload, a parameterised model asked without a payload); the payload predictor's predict_torque and the
other torque models' predict_payload raise NotImplementedError. The affine model (model_space_linear)
predicts payload by inverting its torque model: tau_hat(p) = a(q) + p b(q), so the least-squares payload
over the six joints is b . (tau - a) / (b . b), in closed form and not bounded to the training payloads.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

ARTIFACT_VERSION = 1
ARTIFACT_KINDS = ("fixed", "input_extension", "payload_predictor", "model_space", "model_space_linear")
UNITS_PER_SEED_BLOCK = 64
DEFAULT_WEIGHT_SCALE = 1.0
DEFAULT_BIAS_SCALE = 1.0
DEFAULT_CHUNK_ROWS = 4096   # rows per chunk on CUDA; on CPU see _cpu_chunk_rows
# CPU prediction: chunks of about this many hidden activations (rows x R), so that one chunk's hidden
# states stay in the per-core L2 cache and torch's sigmoid runs inline (its grain size is 32768).
CPU_CHUNK_ELEMS = 32768
# Batches of at least this many rows are split over PREDICT_THREADS Python threads (numpy's BLAS and
# torch release the GIL; each chunk's ops are below the libraries' own threading thresholds).
PREDICT_PARALLEL_MIN_ROWS = 2048
PREDICT_THREADS = max(1, min(os.cpu_count() or 1, 8))
PRECISIONS = ("float64", "float32")
# Tolerance for "same payload" when a fixed-payload model is asked about a payload.
FIXED_PAYLOAD_TOL_KG = 1e-6

DTYPE = torch.float64


def default_device() -> torch.device:
    """CUDA when available, else CPU."""
    return torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu")


def _as_tensor(x, device) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(device=device, dtype=DTYPE)
    return torch.as_tensor(np.asarray(x, dtype=np.float64), device=device)


# ----------------------------------------------------------------------------------------------------
# Input scaling and initialisation
# ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InputScaling:
    """x_s = (x - center) / half_range, per input dimension."""

    center: np.ndarray
    half_range: np.ndarray

    def __post_init__(self):
        c = np.asarray(self.center, dtype=np.float64).reshape(-1)
        h = np.asarray(self.half_range, dtype=np.float64).reshape(-1)
        if c.shape != h.shape:
            raise ValueError(f"center {c.shape} and half_range {h.shape} differ in shape")
        if not np.all(np.isfinite(c)) or not np.all(np.isfinite(h)) or np.any(h <= 0):
            raise ValueError("scaling must be finite with half_range > 0")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "half_range", h)

    @property
    def n_inputs(self) -> int:
        return int(self.center.size)

    @classmethod
    def from_data(cls, x) -> "InputScaling":
        """Map each column's [min, max] of x (N, I) onto [-1, 1]; a constant column gets half_range 1."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] == 0:
            raise ValueError(f"need x of shape (N>0, I), got {x.shape}")
        lo, hi = x.min(axis=0), x.max(axis=0)
        half = (hi - lo) / 2.0
        half = np.where(half > 1e-12 * np.maximum(1.0, np.abs(lo)), half, 1.0)
        return cls((lo + hi) / 2.0, half)

    @classmethod
    def identity(cls, n_inputs: int) -> "InputScaling":
        return cls(np.zeros(n_inputs), np.ones(n_inputs))

    def to_json(self) -> dict:
        return {"type": "minmax_to_unit_interval", "center": self.center.tolist(),
                "half_range": self.half_range.tolist()}


def draw_hidden_parameters(n_inputs: int, n_hidden: int, seed: int,
                           weight_scale: float = DEFAULT_WEIGHT_SCALE,
                           bias_scale: float = DEFAULT_BIAS_SCALE) -> tuple[np.ndarray, np.ndarray]:
    """(W_inp (R, I), b (R,)) uniform as documented in the module docstring; nested in n_hidden."""
    if n_inputs < 1 or n_hidden < 1:
        raise ValueError(f"need n_inputs >= 1 and n_hidden >= 1, got {n_inputs}, {n_hidden}")
    if not (weight_scale > 0 and bias_scale >= 0):
        raise ValueError(f"need weight_scale > 0 and bias_scale >= 0, got {weight_scale}, {bias_scale}")
    n_blocks = -(-n_hidden // UNITS_PER_SEED_BLOCK)
    blocks = [np.random.default_rng(np.random.SeedSequence([int(seed), blk]))
              .uniform(-1.0, 1.0, size=(UNITS_PER_SEED_BLOCK, n_inputs + 1)) for blk in range(n_blocks)]
    u = np.concatenate(blocks, axis=0)[:n_hidden]
    return u[:, :n_inputs] * weight_scale, u[:, n_inputs] * bias_scale


# ----------------------------------------------------------------------------------------------------
# Ridge readout
# ----------------------------------------------------------------------------------------------------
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
    return [matmul(v, p * _inv_shifted(s, lam)[:, None]) for lam in lambdas]


def _inv_shifted(s, lam: float):
    """1 / (s + lam), with directions at rounding level (s + lam <= n eps max(s)) dropped (pseudo-inverse)."""
    tol = s.shape[0] * float(torch.finfo(s.dtype).eps) * float(s.max()) if s.numel() else 0.0
    d = s + lam
    return torch.where(d > tol, 1.0 / torch.clamp(d, min=1e-300), torch.zeros_like(d))


def ridge_readout(h, t, ridge_lambda: float) -> torch.Tensor:
    """W_out (O, R) of Eq. 3 for hidden states h (N, R) and targets t (N, O)."""
    if ridge_lambda < 0:
        raise ValueError(f"ridge_lambda must be >= 0, got {ridge_lambda}")
    h = _as_tensor(h, h.device if isinstance(h, torch.Tensor) else default_device())
    t = _as_tensor(t, h.device)
    if t.ndim == 1:
        t = t[:, None]
    return solve_gram(gram(h), matmul(h.T, t), ridge_lambda).T.contiguous()


# ----------------------------------------------------------------------------------------------------
# CPU prediction kernel
# ----------------------------------------------------------------------------------------------------
_POOL = None


def _check_precision(precision: str) -> str:
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return precision


def _cpu_chunk_rows(n_hidden: int) -> int:
    """Rows per CPU chunk: about CPU_CHUNK_ELEMS hidden activations, 8..1024 rows, a multiple of 8."""
    return int(min(1024, max(8, (CPU_CHUNK_ELEMS // max(1, n_hidden)) // 8 * 8)))


def _pool():
    global _POOL
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor
        _POOL = ThreadPoolExecutor(PREDICT_THREADS, thread_name_prefix="elm-predict")
    return _POOL


def _cpu_forward(x: np.ndarray, a_aug: np.ndarray, w: np.ndarray, chunk_rows: int, post=None,
                 n_out: int | None = None) -> np.ndarray:
    """sigmoid([x, 1] @ a_aug) @ w for x (N, I) float64, a_aug (I+1, R), w (R, K) of one dtype.

    Chunks of chunk_rows rows reuse one hidden-state buffer per worker; rows are split into contiguous
    blocks over PREDICT_THREADS threads when N >= PREDICT_PARALLEL_MIN_ROWS. Returns float64 (N, K) or,
    with ``post``, (N, n_out) from post(z_chunk, row_slice).
    """
    n, i_in = x.shape
    dt = a_aug.dtype
    xa = np.empty((n, i_in + 1), dtype=dt)
    xa[:, :i_in] = x
    xa[:, i_in] = 1.0
    r = a_aug.shape[1]
    out = np.empty((n, w.shape[1] if post is None else int(n_out)), dtype=np.float64)

    def block(b0: int, b1: int) -> None:
        h = np.empty((min(chunk_rows, max(1, b1 - b0)), r), dtype=dt)
        ht = torch.from_numpy(h)
        z = np.empty((h.shape[0], w.shape[1]), dtype=dt)
        for i in range(b0, b1, chunk_rows):
            m = min(chunk_rows, b1 - i)
            if m != h.shape[0]:
                h, z = h[:m], z[:m]
                ht = torch.from_numpy(h)
            np.matmul(xa[i:i + m], a_aug, out=h)
            torch.sigmoid_(ht)
            np.matmul(h, w, out=z)
            if post is None:
                out[i:i + m] = z
            else:
                out[i:i + m] = post(z, slice(i, i + m))

    n_thr = PREDICT_THREADS if n >= PREDICT_PARALLEL_MIN_ROWS else 1
    if n_thr == 1:
        block(0, n)
    else:
        edges = [n * k // n_thr // chunk_rows * chunk_rows for k in range(n_thr)] + [n]
        futs = [_pool().submit(block, edges[k], edges[k + 1]) for k in range(n_thr) if edges[k] < edges[k + 1]]
        for f in futs:
            f.result()
    return out


# ----------------------------------------------------------------------------------------------------
# The ELM
# ----------------------------------------------------------------------------------------------------
class ELM:
    """An ELM with fixed hidden layer (W_inp, b, scaling) and readout W_out (None until fitted).

    Internally the scaling is folded into the hidden layer: a = x @ A^T + c with A = W_inp / half_range
    and c = b - A @ center, which is algebraically identical to W_inp x_s + b.
    """

    def __init__(self, w_inp, bias, scaling: InputScaling, w_out=None, device=None,
                 weight_scale: float = DEFAULT_WEIGHT_SCALE, bias_scale: float = DEFAULT_BIAS_SCALE,
                 seed: int | None = None):
        self.device = torch.device(device) if device is not None else default_device()
        self.w_inp = np.asarray(w_inp, dtype=np.float64)
        self.bias = np.asarray(bias, dtype=np.float64).reshape(-1)
        if self.w_inp.ndim != 2 or self.bias.shape != (self.w_inp.shape[0],):
            raise ValueError(f"W_inp {self.w_inp.shape} and b {self.bias.shape} do not match")
        if scaling.n_inputs != self.w_inp.shape[1]:
            raise ValueError(f"scaling has {scaling.n_inputs} inputs, W_inp {self.w_inp.shape[1]}")
        self.scaling = scaling
        self.weight_scale, self.bias_scale, self.seed = weight_scale, bias_scale, seed
        a = self.w_inp / scaling.half_range[None, :]
        self._a_t = torch.as_tensor(a.T.copy(), device=self.device)            # (I, R)
        self._c = torch.as_tensor(self.bias - a @ scaling.center, device=self.device)  # (R,)
        self._a_aug = {"float64": np.ascontiguousarray(np.vstack([a.T, (self.bias - a @ scaling.center)[None]]))}
        self._a_aug["float32"] = self._a_aug["float64"].astype(np.float32)   # (I+1, R): [A^T; c]
        self.precision = "float64"
        self.w_out = None
        self._w_out_t = None
        self._w_cpu = {}
        if w_out is not None:
            self.set_readout(w_out)

    @classmethod
    def create(cls, n_inputs: int, n_hidden: int, seed: int, scaling: InputScaling | None = None,
               weight_scale: float = DEFAULT_WEIGHT_SCALE, bias_scale: float = DEFAULT_BIAS_SCALE,
               device=None) -> "ELM":
        w, b = draw_hidden_parameters(n_inputs, n_hidden, seed, weight_scale, bias_scale)
        return cls(w, b, scaling or InputScaling.identity(n_inputs), device=device,
                   weight_scale=weight_scale, bias_scale=bias_scale, seed=seed)

    @property
    def n_inputs(self) -> int:
        return self.w_inp.shape[1]

    @property
    def n_hidden(self) -> int:
        return self.w_inp.shape[0]

    @property
    def n_outputs(self) -> int | None:
        return None if self.w_out is None else self.w_out.shape[0]

    def set_readout(self, w_out) -> None:
        w = w_out.detach().cpu().numpy() if isinstance(w_out, torch.Tensor) else np.asarray(w_out, np.float64)
        if w.ndim == 1:
            w = w[None, :]
        if w.shape[1] != self.n_hidden:
            raise ValueError(f"W_out {w.shape} does not match R = {self.n_hidden}")
        self.w_out = np.ascontiguousarray(w, dtype=np.float64)
        self._w_out_t = torch.as_tensor(self.w_out.T.copy(), device=self.device)  # (R, O)
        wt = np.ascontiguousarray(self.w_out.T)
        self._w_cpu = {"float64": wt, "float32": wt.astype(np.float32)}

    def set_precision(self, precision: str) -> None:
        """Prediction precision ("float64", default, or "float32"); training is always float64."""
        self.precision = _check_precision(precision)

    def hidden(self, x) -> torch.Tensor:
        """Hidden states H (N, R) for inputs x (N, I), torch float64 on self.device."""
        x = _as_tensor(x, self.device)
        if x.ndim != 2 or x.shape[1] != self.n_inputs:
            raise ValueError(f"expected inputs (N, {self.n_inputs}), got {tuple(x.shape)}")
        return torch.sigmoid_(torch.addmm(self._c, x, self._a_t))

    def fit(self, x, y, ridge_lambda: float) -> "ELM":
        """Fit the readout on (x (N, I), y (N, O)) by ridge regression; returns self."""
        y = _as_tensor(y, self.device)
        if y.ndim == 1:
            y = y[:, None]
        self.set_readout(ridge_readout(self.hidden(x), y, ridge_lambda))
        return self

    def predict(self, x, chunk_rows: int | None = None, precision: str | None = None):
        """Outputs (N, O) for inputs x (N, I); numpy in -> numpy out, torch in -> torch out (float64).

        ``precision``: None (this ELM's ``precision``, float64 unless set), "float64" or "float32".
        ``chunk_rows``: rows per chunk (default: DEFAULT_CHUNK_ROWS on CUDA, _cpu_chunk_rows(R) on CPU).
        """
        if self._w_out_t is None:
            raise ValueError("ELM readout not fitted")
        return self.predict_with(x, None, chunk_rows, precision)

    def predict_with(self, x, w_t=None, chunk_rows: int | None = None, precision: str | None = None,
                     post=None, n_out: int | None = None):
        """Hidden layer of this ELM with readout ``w_t`` (R, K) (default W_out^T): f(x) @ w_t.

        ``post(z, rows) -> (n, n_out)`` (optional, with ``n_out``) maps a chunk's z = h @ w_t (n, K) and
        its row slice to the output chunk (used by the model-space models).
        """
        prec = _check_precision(precision or self.precision)
        is_torch = isinstance(x, torch.Tensor)
        if self.device.type != "cpu":
            return self._predict_torch(x, w_t, chunk_rows, prec, post, n_out, is_torch)
        xn = x.detach().cpu().numpy() if is_torch else x
        xn = np.asarray(xn, dtype=np.float64)
        if xn.ndim != 2 or xn.shape[1] != self.n_inputs:
            raise ValueError(f"expected inputs (N, {self.n_inputs}), got {tuple(xn.shape)}")
        if w_t is None:
            w = self._w_cpu[prec]
        else:
            w = np.ascontiguousarray(w_t.detach().cpu().numpy() if isinstance(w_t, torch.Tensor) else w_t,
                                     dtype=np.float64 if prec == "float64" else np.float32)
        out = _cpu_forward(xn, self._a_aug[prec], w, chunk_rows or _cpu_chunk_rows(self.n_hidden), post, n_out)
        return torch.from_numpy(out) if is_torch else out

    def _predict_torch(self, x, w_t, chunk_rows, prec, post, n_out, is_torch):
        dt = torch.float64 if prec == "float64" else torch.float32
        xt = _as_tensor(x, self.device)
        if xt.ndim != 2 or xt.shape[1] != self.n_inputs:
            raise ValueError(f"expected inputs (N, {self.n_inputs}), got {tuple(xt.shape)}")
        w = self._w_out_t if w_t is None else _as_tensor(w_t, self.device)
        a, c, w = self._a_t.to(dt), self._c.to(dt), w.to(dt)
        chunk_rows = chunk_rows or DEFAULT_CHUNK_ROWS
        parts = []
        with torch.no_grad():
            for i in range(0, xt.shape[0], chunk_rows):
                h = torch.sigmoid_(torch.addmm(c, xt[i:i + chunk_rows].to(dt), a))
                z = (h @ w).to(DTYPE)
                if post is not None:
                    z = torch.as_tensor(np.asarray(post(z.cpu().numpy(), slice(i, i + h.shape[0])),
                                                   dtype=np.float64), device=self.device)
                parts.append(z)
        o = w.shape[1] if post is None else int(n_out)
        out = torch.cat(parts) if parts else torch.empty((0, o), dtype=DTYPE, device=self.device)
        return out if is_torch else out.cpu().numpy()

    def hidden_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        arrays = {f"{prefix}w_inp": self.w_inp, f"{prefix}bias": self.bias,
                  f"{prefix}center": self.scaling.center, f"{prefix}half_range": self.scaling.half_range}
        if self.w_out is not None:
            arrays[f"{prefix}w_out"] = self.w_out
        return arrays

    @classmethod
    def from_arrays(cls, arrays, prefix: str, device=None) -> "ELM":
        w_out = arrays[f"{prefix}w_out"] if f"{prefix}w_out" in arrays else None
        return cls(arrays[f"{prefix}w_inp"], arrays[f"{prefix}bias"],
                   InputScaling(arrays[f"{prefix}center"], arrays[f"{prefix}half_range"]), w_out, device)

    def describe(self) -> dict:
        return {"R": self.n_hidden, "n_inputs": self.n_inputs, "n_outputs": self.n_outputs,
                "seed": self.seed, "activation": "logistic",
                "init": {"distribution": "uniform", "weight_scale": self.weight_scale,
                         "bias_scale": self.bias_scale, "units_per_seed_block": UNITS_PER_SEED_BLOCK},
                "scaling": self.scaling.to_json()}


# ----------------------------------------------------------------------------------------------------
# Models with the uniform interface
# ----------------------------------------------------------------------------------------------------
def _q_array(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != 6:
        raise ValueError(f"expected q of shape (N, 6) [rad], got {q.shape}")
    return q


def _payload_array(payload_kg, n: int) -> np.ndarray:
    p = np.asarray(payload_kg, dtype=np.float64).reshape(-1)
    if p.size == 1:
        p = np.full(n, float(p[0]))
    if p.shape != (n,):
        raise ValueError(f"payload_kg must be a scalar or shape ({n},), got {np.shape(payload_kg)}")
    return p


class _Model:
    kind = ""

    def __init__(self, metadata: dict | None = None):
        self.metadata = dict(metadata or {})

    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        raise NotImplementedError(f"a {self.kind!r} model does not predict torque")

    def predict_payload(self, q, tau) -> np.ndarray:
        raise NotImplementedError(f"a {self.kind!r} model does not predict payload")

    def elms(self) -> list["ELM"]:
        return [self.elm]

    def set_precision(self, precision: str) -> "_Model":
        """Prediction precision of all this model's ELMs ("float64", default, or "float32"); returns self."""
        for e in self.elms():
            e.set_precision(precision)
        return self

    @property
    def precision(self) -> str:
        return self.elms()[0].precision

    def arrays(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def describe(self) -> dict:
        raise NotImplementedError


class FixedPayloadModel(_Model):
    """q -> tau for one payload (the payload it was trained with, ``payload_kg``)."""

    kind = "fixed"

    def __init__(self, elm: ELM, payload_kg: float, metadata: dict | None = None):
        super().__init__(metadata)
        self.elm, self.payload_kg = elm, float(payload_kg)

    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        q = _q_array(q)
        if payload_kg is not None:
            p = _payload_array(payload_kg, q.shape[0])
            if np.any(np.abs(p - self.payload_kg) > FIXED_PAYLOAD_TOL_KG):
                raise ValueError(f"fixed-payload model for {self.payload_kg} kg asked about another payload")
        return self.elm.predict(q)

    def arrays(self):
        return self.elm.hidden_arrays("elm.")

    def describe(self):
        return {"payload_kg": self.payload_kg, "elm": self.elm.describe()}


class InputExtensionModel(_Model):
    """Method I: (q, payload) -> tau."""

    kind = "input_extension"

    def __init__(self, elm: ELM, metadata: dict | None = None):
        super().__init__(metadata)
        self.elm = elm

    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        q = _q_array(q)
        if payload_kg is None:
            raise ValueError("an input-extension model needs payload_kg")
        p = _payload_array(payload_kg, q.shape[0])
        return self.elm.predict(np.concatenate([q, p[:, None]], axis=1))

    def arrays(self):
        return self.elm.hidden_arrays("elm.")

    def describe(self):
        return {"elm": self.elm.describe()}


class PayloadPredictorModel(_Model):
    """(q, tau) -> payload [kg]."""

    kind = "payload_predictor"

    def __init__(self, elm: ELM, metadata: dict | None = None):
        super().__init__(metadata)
        self.elm = elm

    def predict_payload(self, q, tau) -> np.ndarray:
        q = _q_array(q)
        tau = np.asarray(tau, dtype=np.float64).reshape(q.shape[0], 6)
        return self.elm.predict(np.concatenate([q, tau], axis=1))[:, 0]

    def arrays(self):
        return self.elm.hidden_arrays("elm.")

    def describe(self):
        return {"elm": self.elm.describe()}


class ModelSpaceModel(_Model):
    """Method II: a specialist hidden layer shared by all payloads whose readout is a function of payload.

    W_S(p) (O, R) = reshape(W_G h_G(p)) with the generalist ELM (kind "model_space"), or
    W_S(p) = A + p B (kind "model_space_linear", baseline (b)). tau(q, p) = W_S(p) h_S(q).
    """

    def __init__(self, specialist: ELM, n_outputs: int, generalist: ELM | None = None,
                 affine: tuple[np.ndarray, np.ndarray] | None = None, metadata: dict | None = None):
        super().__init__(metadata)
        if (generalist is None) == (affine is None):
            raise ValueError("give exactly one of generalist and affine")
        self.specialist, self.n_outputs = specialist, int(n_outputs)
        self.generalist = generalist
        self.affine = None if affine is None else (np.asarray(affine[0], np.float64),
                                                   np.asarray(affine[1], np.float64))
        self.kind = "model_space" if generalist is not None else "model_space_linear"
        r = specialist.n_hidden
        dev = specialist.device
        if generalist is not None:
            if generalist.n_outputs != self.n_outputs * r:
                raise ValueError(f"generalist outputs {generalist.n_outputs} != O * R = {self.n_outputs * r}")
            # (R_G, O*R) -> (R, O, R_G): Z = h_S @ wg -> (N, O, R_G)
            wg = generalist.w_out.reshape(self.n_outputs, r, generalist.n_hidden)
            self._wg = torch.as_tensor(np.ascontiguousarray(wg.transpose(1, 0, 2)).reshape(r, -1), device=dev)
        else:
            a, b = self.affine
            if a.shape != (self.n_outputs, r) or b.shape != (self.n_outputs, r):
                raise ValueError(f"affine readout must be two ({self.n_outputs}, {r}) arrays")
            self._wab = torch.as_tensor(np.concatenate([a.T, b.T], axis=1), device=dev)  # (R, 2*O)

    def readout(self, payload_kg: float) -> np.ndarray:
        """The specialist readout W_S(p) (O, R) for one payload."""
        if self.generalist is not None:
            return self.generalist.predict(np.array([[float(payload_kg)]]))[0].reshape(self.n_outputs, -1)
        a, b = self.affine
        return a + float(payload_kg) * b

    def elms(self):
        return [self.specialist] + ([self.generalist] if self.generalist is not None else [])

    def predict_payload(self, q, tau) -> np.ndarray:
        """Affine kind only: the payload whose predicted torque a(q) + p b(q) is nearest (least squares
        over the six joints) to the measured tau; NaN where the payload moves no joint (b = 0)."""
        if self.generalist is not None:
            return super().predict_payload(q, tau)
        q = _q_array(q)
        tau = np.asarray(tau, dtype=np.float64).reshape(q.shape[0], self.n_outputs)
        ab = self.specialist.predict_with(q, self._wab)            # (N, 2*O): [a(q) b(q)]
        a, b = ab[:, :self.n_outputs], ab[:, self.n_outputs:]
        den = np.sum(b * b, axis=1)
        num = np.sum(b * (tau - a), axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den > 1e-12, num / den, np.nan)

    def set_precision(self, precision: str) -> "ModelSpaceModel":
        """As for the other kinds, except that Method II (generalist) always predicts in float64: its
        generalist readout has large, cancelling weights and float32 hidden states gave errors of
        ~0.04 Nm (measured), far above the noise floor."""
        _check_precision(precision)
        return super().set_precision("float64" if self.generalist is not None else precision)

    def predict_torque(self, q, payload_kg=None, chunk_rows: int | None = None) -> np.ndarray:
        q = _q_array(q)
        if payload_kg is None:
            raise ValueError("a model-space model needs payload_kg")
        p = _payload_array(payload_kg, q.shape[0])
        o, spec = self.n_outputs, self.specialist
        if p.size and np.all(p == p[0]):   # one payload: a plain ELM with readout W_S(p)
            return spec.predict_with(q, self.readout(p[0]).T, chunk_rows)
        if self.generalist is not None:
            hg_all = self.generalist.predict_with(p[:, None], np.eye(self.generalist.n_hidden))  # (N, R_G)

            def post(z, rows):     # z (n, O*R_G) = h_S @ wg; tau_o = sum_g z[o, g] h_G[g]
                return np.einsum("nog,ng->no", z.reshape(z.shape[0], o, -1), hg_all[rows])
            w = self._wg
        else:
            def post(z, rows):     # z (n, 2*O) = h_S @ [A^T B^T]
                return z[:, :o] + p[rows, None] * z[:, o:]
            w = self._wab
        return spec.predict_with(q, w, chunk_rows, post=post, n_out=o)

    def arrays(self):
        arrays = self.specialist.hidden_arrays("spec.")
        if self.generalist is not None:
            arrays.update(self.generalist.hidden_arrays("gen."))
        else:
            arrays["affine.a"], arrays["affine.b"] = self.affine
        return arrays

    def describe(self):
        d = {"specialist": self.specialist.describe(), "n_outputs": self.n_outputs}
        if self.generalist is not None:
            d["generalist"] = self.generalist.describe()
        return d


# ----------------------------------------------------------------------------------------------------
# Artifacts
# ----------------------------------------------------------------------------------------------------
def artifact_paths(path) -> tuple[Path, Path]:
    """(weights .npz, metadata .json) for a directory, a stem, or either file name."""
    p = Path(path)
    if p.is_dir() or (not p.suffix and str(path).endswith(os.sep)):
        return p / "model.npz", p / "model.json"
    if p.suffix in (".npz", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".npz"), p.with_name(p.name + ".json")


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_artifact(path, model: _Model, metadata: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write model weights (.npz) and metadata (.json) atomically; returns both paths.

    ``metadata`` is merged over the model's own (``model.metadata``); recommended keys: inputs and
    outputs ([{"name", "unit"}]), R, lambda, seed, scaling, dataset_manifest_hash, metrics. ``kind``,
    ``version``, the ELM description(s) and the weights' sha256 are filled in here.
    """
    if model.kind not in ARTIFACT_KINDS:
        raise ValueError(f"unknown model kind {model.kind!r}")
    npz_path, json_path = artifact_paths(path)
    import io
    buf = io.BytesIO()
    np.savez(buf, **model.arrays())
    data = buf.getvalue()
    meta = dict(model.metadata)
    meta.update(metadata or {})
    meta.update({"kind": model.kind, "version": ARTIFACT_VERSION, "weights_file": npz_path.name,
                 "weights_sha256": hashlib.sha256(data).hexdigest(), "model": model.describe()})
    _atomic_write_bytes(npz_path, data)
    _atomic_write_bytes(json_path, (json.dumps(meta, indent=2, sort_keys=True, default=_json_default)
                                    + "\n").encode())
    model.metadata = meta
    return npz_path, json_path


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def read_artifact_metadata(path) -> dict:
    return json.loads(artifact_paths(path)[1].read_text())


def load_artifact(path, device=None, verify: bool = True, precision: str = "float64") -> _Model:
    """Load a model written by save_artifact; checks version and (optionally) the weights' sha256.
    ``precision``: prediction precision ("float64" or "float32", see the module docstring)."""
    _check_precision(precision)
    npz_path, json_path = artifact_paths(path)
    meta = json.loads(json_path.read_text())
    if meta.get("version") != ARTIFACT_VERSION:
        raise ValueError(f"{json_path}: artifact version {meta.get('version')} != {ARTIFACT_VERSION}")
    data = npz_path.read_bytes()
    if verify and hashlib.sha256(data).hexdigest() != meta.get("weights_sha256"):
        raise ValueError(f"{npz_path}: weights do not match the sha256 in {json_path.name}")
    import io
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    kind = meta.get("kind")
    desc = meta.get("model", {})

    def elm(prefix, key):
        e = ELM.from_arrays(arrays, prefix, device)
        d = desc.get(key, {})
        e.seed = d.get("seed")
        e.weight_scale = d.get("init", {}).get("weight_scale", e.weight_scale)
        e.bias_scale = d.get("init", {}).get("bias_scale", e.bias_scale)
        return e

    if kind == "fixed":
        model = FixedPayloadModel(elm("elm.", "elm"), desc["payload_kg"], meta)
    elif kind == "input_extension":
        model = InputExtensionModel(elm("elm.", "elm"), meta)
    elif kind == "payload_predictor":
        model = PayloadPredictorModel(elm("elm.", "elm"), meta)
    elif kind == "model_space":
        model = ModelSpaceModel(elm("spec.", "specialist"), desc["n_outputs"],
                                generalist=elm("gen.", "generalist"), metadata=meta)
    elif kind == "model_space_linear":
        model = ModelSpaceModel(elm("spec.", "specialist"), desc["n_outputs"],
                                affine=(arrays["affine.a"], arrays["affine.b"]), metadata=meta)
    else:
        raise ValueError(f"{json_path}: unknown artifact kind {kind!r}")
    return model.set_precision(precision)
