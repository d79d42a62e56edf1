"""The friction band as a model (pure; beyond the paper): its half-width per joint from (q, payload)."""
from __future__ import annotations

import numpy as np

from lab.trainer.config import FRICTION_BAND, ELMConfig
from lab.trainer.fit import P_IO, Q_IO, fit_elm
from shared.models import FrictionBandModel

BAND_IO = [{"name": f"band{i}", "unit": "Nm"} for i in range(1, 7)]
# A joint's band is learned when the ELM's held-out RMS error is below this share of the constant's
# (the training median): a band that hardly varies with q and payload is one number per joint.
BAND_LEARNED_MAX_RATIO = 0.8


def train_friction_band(q, payload_kg, band, cfg: ELMConfig = FRICTION_BAND,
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
    meta = {"inputs": Q_IO + P_IO, "outputs": BAND_IO, "R": cfg.n_hidden, "lambda": cfg.ridge_lambda,
            "seed": cfg.seed, "learned_max_ratio": BAND_LEARNED_MAX_RATIO, "learned": learned.tolist(),
            "heldout_rows": int(held.sum()),
            "heldout_rms_nm": {"constant": rms_const.tolist(), "learned": rms_elm.tolist()},
            "band_median_nm": np.median(band, axis=0).tolist(),
            "band_p90_nm": np.percentile(band, 90, axis=0).tolist()}
    meta.update(metadata or {})
    return FrictionBandModel(elm, np.median(band, axis=0), learned, meta)
