"""Learning benchmark: full CV grid fast path vs per-point refit (same run), a single fit, predict throughput.

    python -m benchmarks.bench_learning [--skip-reference] [--n 7500]

Grid: 8 hidden sizes 50..2000 x 9 lambda 1e-9..1e-1 x 5 folds, N = 7500 postures (6 inputs, 6 outputs),
SYNTHETIC targets (nominal static torque + 0.01 Nm noise). Prints wall times and the ratio.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from shared.ur5.dh import static_torque  # noqa: E402
from shared.workspace import grid_postures  # noqa: E402
from services.trainer import core  # noqa: E402
from shared.elm import default_device  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=7500)
    ap.add_argument("--skip-reference", action="store_true")
    a = ap.parse_args(argv)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {default_device()}")
    q = grid_postures(5, seed=0)
    idx = core.subsample(len(q), a.n, 1)
    x = q[idx]
    y = static_torque(x, 0.0) + 0.01 * np.random.default_rng(0).standard_normal((len(x), 6))
    cfg = core.CVConfig()
    print(f"grid: R {cfg.hidden_sizes} x {len(cfg.lambdas)} lambda x {cfg.n_folds} folds, N = {len(x)}")
    core.cv_fast(x[:500], y[:500], core.CVConfig(hidden_sizes=(50,), lambdas=(1e-3,)))  # warm-up
    t0 = time.perf_counter()
    fast = core.cv_fast(x, y, cfg)
    t_fast = time.perf_counter() - t0
    print(f"fast CV: {t_fast:.2f} s wall, best {fast.best}, eigh fallbacks {fast.fallbacks}")
    t0 = time.perf_counter()
    fit = core.fit_elm(x, y, core.ELMConfig(750, 1e-5))
    print(f"single fit R = 750, N = {len(x)}: {time.perf_counter() - t0:.3f} s wall")
    for r in (500, 1500):
        m = core.fit_elm(x, y, core.ELMConfig(r, 1e-5))
        big = np.tile(x, (1_000_000 // len(x) + 1, 1))[:1_000_000]
        m.predict(big[:10000])
        t0 = time.perf_counter()
        m.predict(big)
        dt = time.perf_counter() - t0
        print(f"predict R = {r}: {len(big) / dt / 1e6:.2f} M postures/s (1 M batch, float64)")
    del fit
    if not a.skip_reference:
        t0 = time.perf_counter()
        ref = core.cv_reference(x, y, cfg)
        t_ref = time.perf_counter() - t0
        rel = np.max(np.abs(fast.mse - ref.mse) / ref.mse)
        print(f"reference CV (per-point refit): {t_ref:.1f} s wall, best {ref.best}")
        print(f"speed-up fast vs reference: {t_ref / t_fast:.1f}x; same selection: {fast.best == ref.best}; "
              f"max rel. difference of the MSE table: {rel:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
