"""What the report computes (ReportConfig) and the datasets it reads (the ten presets per profile)."""
from __future__ import annotations

from dataclasses import dataclass

from lab.trainer.config import GENERALIST_HIDDEN_GRID, CurveConfig, CVConfig
from shared.config import require


PAPER_PRESETS = ("fixed_0kg", "fixed_1kg", "fixed_3kg", "fixed_5kg", "random_0_5kg", "random_5_10kg")
FIXED_PRESETS = {0.0: "fixed_0kg", 1.0: "fixed_1kg", 3.0: "fixed_3kg", 5.0: "fixed_5kg"}
# Beyond the paper: the fixed payloads at uniformly drawn postures (collector presets uniform_*).
UNIFORM_PRESETS = {0.0: "uniform_0kg", 1.0: "uniform_1kg", 3.0: "uniform_3kg", 5.0: "uniform_5kg"}
PRESETS = PAPER_PRESETS + tuple(UNIFORM_PRESETS.values())
TRAIN_SOURCES = {"grid": FIXED_PRESETS, "uniform": UNIFORM_PRESETS}
JOINT_NAMES = ("joint 1", "joint 2", "joint 3", "joint 4", "joint 5", "joint 6")
UNSETTLED_POLICIES = ("auto", "drop", "keep")
SELECTIONS = ("table3", "cv")      # Table II settings: the paper's Table III or our CV
# The random-payload sets the training-set-size study (Fig 8, Fig 9) evaluates on.
EVAL_SETS = ("random_0_5kg", "random_5_10kg")


@dataclass(frozen=True)
class ReportConfig:
    """What the report computes; defaults are the paper's protocol.

    unsettled: what happens to rows whose settle criterion was not met (timed out after
    settle_timeout_s). "drop"; "keep"; "auto": keep them on a profile with joint friction (there the
    PID hunts in the stick-slip band and the row's torque is an equilibrium-band sample like any
    settled one; the datasets table shows both groups' |tau - tau_static|), drop them on a
    frictionless one (there an unsettled row is no equilibrium).
    band_postures, band_repeats: the friction band (lab.friction_band.band, 0 kg) per profile;
    band_postures = 0 leaves it out. Synthetic datasets get none (no simulator made them) unless the
    caller passes its own band function.
    generalist_hidden_sizes: the Fig 7 grid of the Method II generalist (lambda: cv.lambdas)."""

    table_ii_repeats: int = 10
    table_ii_train_samples: int = 5000
    cv_sample_sizes: tuple[int, ...] = (1000, 7500)
    curve: CurveConfig = CurveConfig()
    select: str = "table3"          # "table3" (paper's Table III) or "cv" (our CV choice) for Table II
    cv: CVConfig = CVConfig()
    # Training postures of the parameterised learners and the payload predictor (Fig 6-9): "uniform"
    # (uniform_* sets, our default) or "grid" (the paper's fixed_* sets).
    parameterised_train: str = "uniform"
    unsettled: str = "auto"
    band_postures: int = 256
    band_repeats: int = 8
    generalist_hidden_sizes: tuple[int, ...] = GENERALIST_HIDDEN_GRID

    def __post_init__(self):
        require(self.select in SELECTIONS, f"select must be 'table3' or 'cv', got {self.select!r}")
        require(self.parameterised_train in TRAIN_SOURCES, f"parameterised_train must be one of "
                f"{list(TRAIN_SOURCES)}, got {self.parameterised_train!r}")
        require(self.table_ii_repeats >= 1 and self.table_ii_train_samples >= 2,
                "table_ii_repeats >= 1 and table_ii_train_samples >= 2 required")
        require(self.unsettled in UNSETTLED_POLICIES,
                f"unsettled must be one of {UNSETTLED_POLICIES}, got {self.unsettled!r}")
        require(self.band_postures >= 0 and (not self.band_postures or self.band_repeats >= 3),
                "band_postures >= 0 and band_repeats >= 3 required")
