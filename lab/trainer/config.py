"""The trainer's settings: one ELM, the CV grids, the training-set-size study and the inertial CV.

Conventions (every trainer module): q (N, 6) [rad], tau (N, 6) [Nm], payload (N,) [kg]; joints are
0-based in arrays (joint 2..5 of the paper = columns 1..4, ``JOINTS_2_5``). The defaults of the
learners (``INPUT_EXTENSION`` ... ``FRICTION_BAND``) are those of the paper where it gives them and
of our CV elsewhere; the training functions and the CLI take their defaults from here.
"""
from __future__ import annotations

from dataclasses import dataclass

from shared.config import require
from shared.elm import DEFAULT_BIAS_SCALE, DEFAULT_WEIGHT_SCALE

JOINTS_2_5 = (1, 2, 3, 4)
TRAINING_PAYLOADS_KG = (0.0, 1.0, 3.0, 5.0)
# Grids. The figures' axes are not in the paper's text; these follow the issue (8 sizes 50..2000 x
# 9 lambda 1e-9..1e-1) and, for the generalist of Method II, a small-R grid around the chosen R = 20.
HIDDEN_GRID = (50, 100, 250, 500, 750, 1000, 1500, 2000)
LAMBDA_GRID = tuple(10.0 ** e for e in range(-9, 0))
GENERALIST_HIDDEN_GRID = (2, 5, 10, 20, 50, 100, 200, 500)
TRAIN_SIZES = (100, 200, 500, 1000, 2000, 5000, 7500)


@dataclass(frozen=True)
class ELMConfig:
    """One ELM: hidden units, ridge lambda, seed of the hidden layer, init scales (see shared.elm)."""

    n_hidden: int = 750
    ridge_lambda: float = 1e-5
    seed: int = 0
    weight_scale: float = DEFAULT_WEIGHT_SCALE
    bias_scale: float = DEFAULT_BIAS_SCALE

    def __post_init__(self):
        require(int(self.n_hidden) == self.n_hidden and self.n_hidden >= 1,
                f"n_hidden must be a positive integer, got {self.n_hidden}")
        require(self.ridge_lambda >= 0, f"ridge_lambda must be >= 0, got {self.ridge_lambda}")
        require(self.weight_scale > 0, f"weight_scale must be > 0, got {self.weight_scale}")
        require(self.bias_scale >= 0, f"bias_scale must be >= 0, got {self.bias_scale}")


# The learners' settings.
INPUT_EXTENSION = ELMConfig(1500, 1e-5)          # Method I, (q, p) -> tau
PAYLOAD_PREDICTOR = ELMConfig(2000, 1e-4)        # (q, tau) -> p
SPECIALIST = ELMConfig(500, 1e-5)                # Method II's per-payload ELMs (and baseline (b))
GENERALIST = ELMConfig(20, 1e-9)                 # Method II's p -> specialist readout
# hidden layer of the affine model inverted for the payload (affine_inversion); R and lambda as our
# fixed-payload CV selects them on uniform postures (docs/results.md, Table III)
AFFINE_INVERSION = ELMConfig(2000, 1e-8)
INERTIAL_AFFINE = ELMConfig(1000, 1e-8)
INERTIAL_INPUT_EXTENSION = ELMConfig(1500, 1e-5)
FRICTION_BAND = ELMConfig(300, 1e-4)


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
        require(bool(self.hidden_sizes) and min(self.hidden_sizes) >= 1,
                f"hidden_sizes must be non-empty positive integers, got {self.hidden_sizes}")
        require(bool(self.lambdas) and not min(self.lambdas) < 0,
                f"lambdas must be non-empty and >= 0, got {self.lambdas}")
        require(self.n_folds >= 2, f"n_folds must be >= 2, got {self.n_folds}")
        require(self.weight_scale > 0, f"weight_scale must be > 0, got {self.weight_scale}")


@dataclass(frozen=True)
class CurveConfig:
    """Training-set-size study (Fig 8 / 9): per-payload sizes, trials, and the learners' settings."""

    train_sizes_per_payload: tuple[int, ...] = TRAIN_SIZES
    n_trials: int = 10
    input_extension: ELMConfig = INPUT_EXTENSION
    payload_predictor: ELMConfig = PAYLOAD_PREDICTOR
    specialist: ELMConfig = SPECIALIST
    generalist: ELMConfig = GENERALIST
    affine_inversion: ELMConfig = AFFINE_INVERSION

    def __post_init__(self):
        require(self.n_trials >= 1, f"n_trials must be >= 1, got {self.n_trials}")
        require(bool(self.train_sizes_per_payload) and min(self.train_sizes_per_payload) >= 2,
                "train_sizes_per_payload must be non-empty sizes >= 2")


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
        require(bool(self.hidden_sizes) and min(self.hidden_sizes) >= 1,
                f"hidden_sizes must be positive, got {self.hidden_sizes}")
        require(bool(self.lambdas) and not min(self.lambdas) < 0, f"lambdas must be >= 0, got {self.lambdas}")
        require(bool(self.sizes) and min(self.sizes) >= 0, f"sizes must be >= 0 (0: all), got {self.sizes}")
        require(self.n_folds >= 2 and self.estimate_postures >= 2, "n_folds and estimate_postures must be >= 2")
