"""SYNTHETIC stand-ins of the report's ten presets (tests, demos: ``python -m lab.trainer synth``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.trainer.report.config import FIXED_PRESETS, UNIFORM_PRESETS


def make_synthetic_presets(root, noise_std_nm=0.01, seed=0, values_per_joint=5) -> None:
    """SYNTHETIC stand-ins for the ten presets, posture kinds as the collector's: grids of
    values_per_joint^6 postures (one grid for the fixed payloads, others for the random payloads) and
    as many uniform postures per uniform_* set."""
    from lab.fixtures import make_synthetic_dataset
    from shared.workspace import grid_postures, uniform_postures
    root = Path(root)
    grid = grid_postures(values_per_joint, seed=seed)
    for i, (p, name) in enumerate(FIXED_PRESETS.items()):
        make_synthetic_dataset(root / name, grid, p, noise_std_nm, seed=seed + 1 + i)
    for i, (p, name) in enumerate(UNIFORM_PRESETS.items()):
        make_synthetic_dataset(root / name, uniform_postures(len(grid), seed=seed + 10 + i), p,
                               noise_std_nm, seed=seed + 20 + i)
    rng = np.random.default_rng(seed + 100)
    for k, (name, lo, hi) in enumerate((("random_0_5kg", 0.0, 5.0), ("random_5_10kg", 5.0, 10.0))):
        q = grid_postures(values_per_joint, seed=seed + 200 + k)
        make_synthetic_dataset(root / name, q, rng.uniform(lo, hi, len(q)), noise_std_nm,
                               seed=seed + 300 + k)
