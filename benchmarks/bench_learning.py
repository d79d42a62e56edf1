"""Learning benchmark: full CV grid fast path vs per-point refit (same run), a single fit, predict throughput.

    python -m benchmarks.bench_learning [--skip-reference] [--n 7500] [--only cv|fit|predict] [--repeats 3]

Grid: 8 hidden sizes 50..2000 x 9 lambda 1e-9..1e-1 x 5 folds, N = 7500 postures (6 inputs, 6 outputs),
SYNTHETIC targets (nominal static torque + 0.01 Nm noise). Prints wall times (median of --repeats runs,
fast CV and single fit), the ratio against one reference run, prediction throughput for 100k-posture
batches at R = 500, 750, 1500 (float64 and float32; and the previous torch path for comparison), with
the load average seen (the machine is shared: numbers under load are not idle figures).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from shared.ur5.dh import static_torque  # noqa: E402
from shared.workspace import grid_postures  # noqa: E402
from lab.trainer.config import CVConfig, ELMConfig  # noqa: E402
from lab.trainer.cv import cv_fast, cv_reference  # noqa: E402
from lab.trainer.fit import fit_elm, subsample  # noqa: E402
from shared.elm import default_device  # noqa: E402


def _timed(fn, repeats: int):
    """(median wall s, median CPU s of this process, last result)."""
    walls, cpus, res = [], [], None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        res = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return float(np.median(walls)), float(np.median(cpus)), res


def _load() -> str:
    return "load %.1f %.1f %.1f" % os.getloadavg()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=7500)
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--only", choices=("cv", "fit", "predict"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--predict-rows", type=int, default=100_000)
    a = ap.parse_args(argv)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {default_device()}, "
          f"{os.cpu_count()} CPUs, {_load()}")
    q = grid_postures(5, seed=0)
    idx = subsample(len(q), a.n, 1)
    x = q[idx]
    y = static_torque(x, 0.0) + 0.01 * np.random.default_rng(0).standard_normal((len(x), 6))
    cfg = CVConfig()
    fast = t_fast = None
    if a.only in (None, "cv"):
        print(f"grid: R {cfg.hidden_sizes} x {len(cfg.lambdas)} lambda x {cfg.n_folds} folds, N = {len(x)}")
        cv_fast(x[:500], y[:500], CVConfig(hidden_sizes=(50,), lambdas=(1e-3,)))  # warm-up
        print(_load())
        t_fast, c_fast, fast = _timed(lambda: cv_fast(x, y, cfg), a.repeats)
        print(f"fast CV: {t_fast:.2f} s wall (median of {a.repeats}), {c_fast:.2f} CPU-s, best {fast.best}, "
              f"eigh fallbacks {fast.fallbacks}; {_load()}", flush=True)
    if a.only in (None, "fit"):
        t, c, _ = _timed(lambda: fit_elm(x, y, ELMConfig(750, 1e-5)), a.repeats)
        print(f"single fit R = 750, N = {len(x)}: {t:.3f} s wall (median of {a.repeats}), {c:.3f} CPU-s; "
              f"{_load()}", flush=True)
    if a.only in (None, "predict"):
        big = np.tile(x, (a.predict_rows // len(x) + 1, 1))[:a.predict_rows]
        for r in (500, 750, 1500):
            m = fit_elm(x, y, ELMConfig(r, 1e-5))
            ref = m.predict(big)
            for label, fn in (
                    ("float64", lambda: m.predict(big)),
                    ("float32", lambda: m.predict(big, precision="float32")),
                    ("previous torch path, float64",
                     lambda: m._predict_torch(big, None, 4096, "float64", None, None, False))):
                fn()
                t, c, out = _timed(fn, max(3, a.repeats))
                err = float(np.max(np.abs(out - ref)))
                print(f"predict R = {r:4d} {label:29s}: {len(big) / t / 1e6:6.3f} M postures/s wall, "
                      f"{len(big) / c / 1e6:6.3f} M/s per CPU-s ({len(big)} rows, median); max |diff| vs "
                      f"float64 {err:.1e} Nm; {_load()}", flush=True)
    if a.only in (None, "cv") and not a.skip_reference:
        print(_load())
        t0 = time.perf_counter()
        ref = cv_reference(x, y, cfg)
        t_ref = time.perf_counter() - t0
        rel = np.max(np.abs(fast.mse - ref.mse) / ref.mse)
        print(f"reference CV (per-point refit, one run): {t_ref:.1f} s wall, best {ref.best}; {_load()}")
        print(f"speed-up fast vs reference: {t_ref / t_fast:.1f}x; same selection: {fast.best == ref.best}; "
              f"max rel. difference of the MSE table: {rel:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
