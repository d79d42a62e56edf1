"""Extreme Learning Machine (ELM): the forward pass. Training lives in the trainer (lab/trainer).

Shared by the trainer, the model server and the interaction service (through ``shared.models``).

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

The readout W_out (Eq. 3, ridge regression) is set with ``ELM.set_readout``; the trainer computes it.

Computation is torch float64 on ``default_device()`` (CUDA when present, else CPU); ``predict`` accepts
numpy or torch input and returns the same kind, processing the batch in chunks (no per-sample loop).
On CPU, prediction is the fused kernel ``_cpu_forward``: [x, 1] @ [A; c] (scaling and bias folded into
one (I+1, R) matrix), in-place ``torch.sigmoid_``, @ W_out^T, in L2-sized chunks split over
``PREDICT_THREADS`` threads. Prediction precision is float64 by default; ``precision="float32"``
(``ELM.predict``, ``model.set_precision``) runs the hidden layer and readout in float32 (about 2x
faster on CPU; its error is measured in docs/learning.md). Training and CV are always float64.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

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

DTYPE = torch.float64


def default_device() -> torch.device:
    """CUDA when available, else CPU."""
    return torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu")


def as_tensor(x, device) -> torch.Tensor:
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
# CPU prediction kernel
# ----------------------------------------------------------------------------------------------------
_POOL = None


def check_precision(precision: str) -> str:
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
        self.precision = check_precision(precision)

    def hidden(self, x) -> torch.Tensor:
        """Hidden states H (N, R) for inputs x (N, I), torch float64 on self.device."""
        x = as_tensor(x, self.device)
        if x.ndim != 2 or x.shape[1] != self.n_inputs:
            raise ValueError(f"expected inputs (N, {self.n_inputs}), got {tuple(x.shape)}")
        return torch.sigmoid_(torch.addmm(self._c, x, self._a_t))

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
        prec = check_precision(precision or self.precision)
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
        xt = as_tensor(x, self.device)
        if xt.ndim != 2 or xt.shape[1] != self.n_inputs:
            raise ValueError(f"expected inputs (N, {self.n_inputs}), got {tuple(xt.shape)}")
        w = self._w_out_t if w_t is None else as_tensor(w_t, self.device)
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


