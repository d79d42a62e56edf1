"""The sampling job: what a collector tells a sampler stack (the equilibrium rule) and how.

The collector asks the stack's job queryable (keys.sampler_job) with
``{"token": int in 1..2^52, "settle_rule": {field: value}}`` and waits for the acknowledgement
``{"token", "arms", "capacity", "control_period_s", "robot_hash"}`` before it sends any ASSIGN; the
stack then takes assignments of that token only. The rule itself is evaluated by the stack on every
tick (services/sim/sampling.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.config import require

SETTLE_MODES = ("detect", "fixed")


@dataclass(frozen=True)
class SettleRule:
    """The equilibrium rule of one job (the collector's settings, sent with the job)."""
    mode: str = "detect"
    qd_tol_radps: float = 1e-3
    dtau_tol_nm: float = 2e-4
    window_s: float = 0.01
    pos_tol_rad: float = 1e-3
    settle_timeout_s: float = 3.0
    fixed_wait_s: float = 3.5
    # each posture is entered moving at this speed per joint (0: at rest); with joint friction the
    # approach decides where in the friction band the arm stops (docs/data.md)
    approach_speed_radps: float = 0.05
    sides: int = 1                        # 2: each posture is rested at from both sides (its approach, then the opposite)

    def __post_init__(self):
        require(self.mode in SETTLE_MODES, f"mode must be one of {SETTLE_MODES}, got {self.mode!r}")
        for name in ("qd_tol_radps", "dtau_tol_nm", "window_s", "pos_tol_rad", "settle_timeout_s", "fixed_wait_s"):
            v = getattr(self, name)
            require(isinstance(v, (int, float)) and np.isfinite(v) and v > 0, f"{name} must be finite and > 0, got {v!r}")
        v = self.approach_speed_radps
        require(isinstance(v, (int, float)) and np.isfinite(v) and 0 <= v <= 1.0,
                f"approach_speed_radps must be in 0..1 rad/s, got {v!r}")
        require(self.sides in (1, 2), f"sides must be 1 or 2, got {self.sides!r}")
        require(self.sides == 1 or v > 0, "sides = 2 needs an approach (approach_speed_radps > 0)")

    def ticks(self, period_s: float) -> tuple[int, int, int]:
        """(window, timeout, fixed wait) in ticks of period_s."""
        return tuple(max(1, int(round(v / period_s))) for v in (self.window_s, self.settle_timeout_s, self.fixed_wait_s))

    @classmethod
    def from_json(cls, d: dict) -> "SettleRule":
        if not isinstance(d, dict):
            raise ValueError("the settle rule is not a JSON object")
        names = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown settle rule fields {unknown}")
        return cls(**d)
