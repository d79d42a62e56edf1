"""Force profiles of the virtual human, pure: wrench(t) for a push at the flange (world frame).

Profile phases, with t measured from the start of the push:
  step:  0 -> F at once, held for hold_s, then released (0) at once
  ramp:  0 -> F linearly over ramp_s, held for hold_s, then released at once
  ramp_release: as ramp, then F -> 0 linearly over ramp_s
The direction is normalised; force_n is the magnitude [N]; an optional torque [Nm] is carried along.
"""
from dataclasses import dataclass, field

import numpy as np

from shared.config import require

PROFILES = ("step", "ramp", "ramp_release")


@dataclass(frozen=True)
class PushConfig:
    SECTION = "push"
    sampler_id: str = field(default="s0", metadata={"help": "sampler stack id"})
    arm: int = field(default=0, metadata={"help": "arm pushed (others get no wrench)"})
    profile: str = field(default="step", metadata={"help": "step | ramp | ramp_release"})
    direction: tuple[float, ...] = field(default=(1.0, 0.0, 0.0), metadata={"help": "force direction, world frame"})
    force_n: float = field(default=20.0, metadata={"help": "force magnitude [N]"})
    torque_nm: tuple[float, ...] = field(default=(0.0, 0.0, 0.0), metadata={"help": "torque at the flange [Nm], world frame"})
    delay_s: float = field(default=0.5, metadata={"help": "wait before the push starts"})
    ramp_s: float = field(default=0.5, metadata={"help": "ramp duration"})
    hold_s: float = field(default=1.0, metadata={"help": "time the full force is held"})
    after_s: float = field(default=2.0, metadata={"help": "observe this long after release"})
    rate_hz: float = field(default=100.0, metadata={"help": "wrench update rate"})
    release_on_start: bool = field(default=False, metadata={"help": "release as soon as the flange has moved 1 mm along the push (with a ramp: the force that starts the arm)"})

    def __post_init__(self):
        require(self.profile in PROFILES, f"profile must be one of {PROFILES}, got {self.profile!r}")
        require(len(self.direction) == 3 and np.linalg.norm(self.direction) > 0, "direction: 3 values, not all 0")
        require(len(self.torque_nm) == 3, "torque_nm: 3 values")
        require(self.force_n >= 0 and self.ramp_s >= 0 and self.hold_s >= 0 and self.delay_s >= 0 and self.after_s >= 0,
                "force_n, ramp_s, hold_s, delay_s, after_s must be >= 0")
        require(self.rate_hz > 0 and self.arm >= 0, "rate_hz > 0, arm >= 0")

    @property
    def duration_s(self) -> float:
        """Push duration (start to full release)."""
        r = self.ramp_s if self.profile != "step" else 0.0
        return r + self.hold_s + (self.ramp_s if self.profile == "ramp_release" else 0.0)


def scale(cfg: PushConfig, t_s: float) -> float:
    """Fraction of the full wrench at time t after the push started (0 before and after)."""
    if t_s < 0:
        return 0.0
    r = cfg.ramp_s if cfg.profile != "step" else 0.0
    if r > 0 and t_s < r:
        return t_s / r
    if t_s < r + cfg.hold_s:
        return 1.0
    if cfg.profile == "ramp_release" and cfg.ramp_s > 0 and t_s < r + cfg.hold_s + cfg.ramp_s:
        return 1.0 - (t_s - r - cfg.hold_s) / cfg.ramp_s
    return 0.0


def wrench(cfg: PushConfig, t_s: float, arms: int) -> np.ndarray:
    """(arms, 6) wrench rows at time t after the push started."""
    d = np.asarray(cfg.direction, float)
    row = np.r_[d / np.linalg.norm(d) * cfg.force_n, cfg.torque_nm] * scale(cfg, t_s)
    out = np.zeros((arms, 6))
    out[cfg.arm] = row
    return out
