"""Collector logic, pure: the dataset a configuration means, and the work queue. No Zenoh, no clock
(times are passed in).

A dataset is a pure function of its configuration: ``plan(cfg)`` gives every posture and payload
(row index = posture id), the sampler stacks run each posture as an episode under ``settle_rule(cfg)``
(services/sim/sampling.py), and the rows they send back do not depend on which stack ran which
posture, when, or how often (docs/data.md).
"""
from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from shared.sampling import SETTLE_MODES, SettleRule
from shared.config import require
from shared.workspace import grid_postures, uniform_postures

GENERATORS = ("grid", "uniform")

# The six datasets of the paper (Sec. IV), each a named preset. Seeds differ so that the random
# payload sets use other postures than the fixed-payload training sets.
PRESETS = {
    "fixed_0kg": dict(payload_kg_min=0.0, payload_kg_max=0.0, seed=100),
    "fixed_1kg": dict(payload_kg_min=1.0, payload_kg_max=1.0, seed=101),
    "fixed_3kg": dict(payload_kg_min=3.0, payload_kg_max=3.0, seed=103),
    "fixed_5kg": dict(payload_kg_min=5.0, payload_kg_max=5.0, seed=105),
    "random_0_5kg": dict(payload_kg_min=0.0, payload_kg_max=5.0, seed=200),
    "random_5_10kg": dict(payload_kg_min=5.0, payload_kg_max=10.0, seed=300),
    # Beyond the paper: the fixed payloads at uniformly drawn postures (as many as the grid holds).
    # A grid has 5 values per joint and an ELM trained on it is accurate at those values only; the
    # parameterised learners and the payload predictor of docs/results.md train on these.
    "uniform_0kg": dict(payload_kg_min=0.0, payload_kg_max=0.0, seed=110, generator="uniform", count=15625),
    "uniform_1kg": dict(payload_kg_min=1.0, payload_kg_max=1.0, seed=111, generator="uniform", count=15625),
    "uniform_3kg": dict(payload_kg_min=3.0, payload_kg_max=3.0, seed=113, generator="uniform", count=15625),
    "uniform_5kg": dict(payload_kg_min=5.0, payload_kg_max=5.0, seed=115, generator="uniform", count=15625),
}
# What a dataset *is*: a resumed run must agree on these with the manifest it finds.
IDENTITY_FIELDS = ("generator", "values_per_joint", "count", "seed", "payload_kg_min", "payload_kg_max",
                   "payload_cog_m", "settle_mode", "fixed_wait_s", "settle_timeout_s", "qd_tol_radps",
                   "dtau_tol_nm", "window_s", "pos_tol_rad")


@dataclass(frozen=True)
class CollectorConfig:
    SECTION = "collector"
    dataset_dir: str = field(default="data/fixed_0kg", metadata={"help": "output dataset directory"})
    preset: str = field(default="", metadata={"help": f"named dataset preset: {', '.join(PRESETS)} (payload, seed; uniform_*: generator, count); flags given explicitly win over it"})
    generator: str = field(default="grid", metadata={"help": "grid (n^6 Cartesian product, the paper's) | uniform"})
    values_per_joint: int = field(default=5, metadata={"help": "grid: random values per joint (5 -> 15625 postures)"})
    count: int = field(default=1000, metadata={"help": "uniform: number of postures"})
    seed: int = field(default=0, metadata={"help": "seed of postures, payloads and split"})
    payload_kg_min: float = field(default=0.0, metadata={"help": "payload drawn uniformly per posture in [min, max]"})
    payload_kg_max: float = field(default=0.0, metadata={"help": "payload upper bound (= min: fixed payload)"})
    payload_cog_m: tuple[float, ...] = field(default=(0.0, 0.0, 0.05), metadata={"help": "payload CoG in the flange frame"})
    settle_mode: str = field(default="detect", metadata={"help": "detect (equilibrium detector) | fixed (the paper's wait)"})
    fixed_wait_s: float = field(default=3.5, metadata={"help": "fixed mode: simulated wait before recording"})
    settle_timeout_s: float = field(default=3.0, metadata={"help": "detect mode: record flagged unsettled after this much simulated time"})
    qd_tol_radps: float = field(default=1e-3, metadata={"help": "equilibrium: every |qd| below this"})
    dtau_tol_nm: float = field(default=2e-4, metadata={"help": "equilibrium: every torque change per tick below this"})
    window_s: float = field(default=0.01, metadata={"help": "equilibrium: the tolerances held for this long (simulated time)"})
    pos_tol_rad: float = field(default=1e-3, metadata={"help": "equilibrium: every |q - posture| below this"})
    shard_rows: int = field(default=2048, metadata={"help": "rows per shard written"})
    assign_timeout_s: float = field(default=60.0, metadata={"help": "wall time after which an unanswered posture goes back to the queue"})
    min_samplers: int = field(default=1, metadata={"help": "hand out no work before this many samplers have joined"})
    discovery_timeout_s: float = field(default=60.0, metadata={"help": "give up when no sampler is seen this long"})
    progress_period_s: float = field(default=1.0, metadata={"help": "progress line period (0: off)"})

    def __post_init__(self):
        require(self.preset == "" or self.preset in PRESETS, f"preset must be one of {list(PRESETS)}, got {self.preset!r}")
        require(self.generator in GENERATORS, f"generator must be one of {GENERATORS}, got {self.generator!r}")
        require(self.values_per_joint >= 1 and self.count >= 1, "values_per_joint and count must be >= 1")
        require(0 <= self.payload_kg_min <= self.payload_kg_max, "need 0 <= payload_kg_min <= payload_kg_max")
        require(len(self.payload_cog_m) == 3, "payload_cog_m needs 3 values")
        require(self.settle_mode in SETTLE_MODES, f"settle_mode must be one of {SETTLE_MODES}")
        for name in ("fixed_wait_s", "settle_timeout_s", "qd_tol_radps", "dtau_tol_nm", "window_s", "pos_tol_rad",
                     "assign_timeout_s"):
            require(getattr(self, name) > 0, f"{name} must be > 0")
        require(self.shard_rows >= 1 and self.min_samplers >= 1, "shard_rows and min_samplers must be >= 1")

    @classmethod
    def with_preset(cls, explicit: dict) -> "CollectorConfig":
        """The config from the values given explicitly (settings file, flags) over the named preset's
        over the defaults: an explicit flag always wins."""
        preset = explicit.get("preset", "")
        require(preset == "" or preset in PRESETS, f"preset must be one of {list(PRESETS)}, got {preset!r}")
        return cls(**{**PRESETS.get(preset, {}), **explicit})

    def identity(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: (list(d[k]) if isinstance(d[k], tuple) else d[k]) for k in IDENTITY_FIELDS}


def settle_rule(cfg: CollectorConfig) -> SettleRule:
    return SettleRule(cfg.settle_mode, cfg.qd_tol_radps, cfg.dtau_tol_nm, cfg.window_s, cfg.pos_tol_rad,
                      cfg.settle_timeout_s, cfg.fixed_wait_s)


def plan(cfg: CollectorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Postures (N, 6) and payload rows (N, 4: kg, CoG xyz) of a dataset; row index = posture id."""
    if cfg.generator == "grid":
        q = grid_postures(cfg.values_per_joint, cfg.seed)
    else:
        q = uniform_postures(cfg.count, cfg.seed)
    rng = np.random.default_rng(cfg.seed + 1)
    mass = rng.uniform(cfg.payload_kg_min, cfg.payload_kg_max, len(q))
    payload = np.column_stack([mass, np.tile(cfg.payload_cog_m, (len(q), 1))])
    return q, payload


class WorkQueue:
    """Posture ids to hand out. An id is pending, out (assigned to samplers: at least one), or done.

    The first result for an id completes it (every result for it is the same row: any later one is a
    duplicate). An id out for longer than the timeout goes back to the queue while the sampler that
    holds it may still answer; each sampler's outstanding ids occupy its capacity until it answers
    or leaves."""

    def __init__(self, ids, done=()):
        self.done = set(int(i) for i in done)
        self.pending = deque(int(i) for i in ids if int(i) not in self.done)
        self._queued = set(self.pending)
        self.out: dict[int, float] = {}                 # id -> when it was last handed out
        self.outstanding: dict[str, set[int]] = {}      # sampler -> ids it holds

    def take(self, sampler: str, now: float) -> int | None:
        while self.pending:
            pid = self.pending.popleft()
            self._queued.discard(pid)
            if pid in self.done:
                continue
            self.out[pid] = now
            self.outstanding.setdefault(sampler, set()).add(pid)
            return pid
        return None

    def held(self, sampler: str) -> int:
        return len(self.outstanding.get(sampler, ()))

    def answer(self, sampler: str, pid: int) -> str:
        """A result for pid from sampler: "new" (record it), "duplicate" (done already) or "foreign"
        (this sampler never held it: ignore)."""
        held = self.outstanding.get(sampler, set())
        if pid not in held:
            return "foreign"
        held.discard(pid)
        if pid in self.done:
            return "duplicate"
        self.done.add(pid)
        self.out.pop(pid, None)
        if pid in self._queued:          # it had timed out and gone back: no longer wanted
            self._queued.discard(pid)
            self.pending.remove(pid)
        return "new"

    def _requeue(self, pid: int) -> None:
        if pid not in self.done and pid not in self._queued:
            self.pending.appendleft(pid)
            self._queued.add(pid)

    def release(self, sampler: str) -> list[int]:
        """A sampler is gone: what it held goes back to the front of the queue."""
        lost = sorted(self.outstanding.pop(sampler, set()) - self.done)
        for pid in reversed(lost):
            self.out.pop(pid, None)
            self._requeue(pid)
        return lost

    def expire(self, now: float, timeout_s: float) -> list[int]:
        """Ids out for longer than timeout_s go back to the queue (their holders may still answer)."""
        late = sorted(pid for pid, t in self.out.items() if now - t > timeout_s)
        for pid in reversed(late):
            del self.out[pid]
            self._requeue(pid)
        return late

    @property
    def finished(self) -> bool:
        return not self.pending and not self.out

    @property
    def in_flight(self) -> int:
        return len(self.out)
