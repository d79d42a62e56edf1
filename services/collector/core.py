"""Collector logic, pure: postures and payloads per preset, the work queue, equilibrium detection.

No Zenoh and no clock: simulator time is passed in. The service (main.py) feeds it STATE messages
and sends what it decides (teleports, payloads) to the sampler stacks.
"""
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from shared.config import require
from shared.workspace import grid_postures, uniform_postures

SETTLE_MODES = ("detect", "fixed")
TRANSITIONS = ("teleport", "drive")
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


@dataclass(frozen=True)
class CollectorConfig:
    SECTION = "collector"
    dataset_dir: str = field(default="data/fixed_0kg", metadata={"help": "output dataset directory"})
    preset: str = field(default="", metadata={"help": f"named dataset preset: {', '.join(PRESETS)} (sets payload and seed; uniform_*: generator and count too)"})
    generator: str = field(default="grid", metadata={"help": "grid (n^6 Cartesian product, the paper's) | uniform"})
    values_per_joint: int = field(default=5, metadata={"help": "grid: random values per joint (5 -> 15625 postures)"})
    count: int = field(default=1000, metadata={"help": "uniform: number of postures"})
    seed: int = field(default=0, metadata={"help": "seed of postures, payloads and split"})
    payload_kg_min: float = field(default=0.0, metadata={"help": "payload drawn uniformly per posture in [min, max]"})
    payload_kg_max: float = field(default=0.0, metadata={"help": "payload upper bound (= min: fixed payload)"})
    payload_cog_m: tuple[float, ...] = field(default=(0.0, 0.0, 0.05), metadata={"help": "payload CoG in the flange frame"})
    settle_mode: str = field(default="detect", metadata={"help": "detect (equilibrium detector) | fixed (the paper's wait)"})
    fixed_wait_s: float = field(default=3.5, metadata={"help": "fixed mode: simulated wait before recording"})
    settle_timeout_s: float = field(default=3.0, metadata={"help": "detect mode: record flagged unsettled after this"})
    qd_tol_radps: float = field(default=1e-3, metadata={"help": "equilibrium: every |qd| below this"})
    dtau_tol_nm: float = field(default=2e-4, metadata={"help": "equilibrium: every torque change per tick below this"})
    window_s: float = field(default=0.01, metadata={"help": "equilibrium: both tolerances held for this long"})
    pos_tol_rad: float = field(default=1e-3, metadata={"help": "equilibrium: every |q - target| below this"})
    transition: str = field(default="teleport", metadata={"help": "teleport (default) | drive (PID moves the arm there)"})
    shard_rows: int = field(default=2048, metadata={"help": "rows per shard written"})
    static_query_timeout_s: float = field(default=5.0, metadata={"help": "static-torque query timeout"})
    min_samplers: int = field(default=1, metadata={"help": "wait for this many samplers before starting"})
    discovery_timeout_s: float = field(default=60.0, metadata={"help": "give up when no sampler is seen this long"})
    progress_period_s: float = field(default=1.0, metadata={"help": "progress line period (0: off)"})

    def __post_init__(self):
        require(self.preset == "" or self.preset in PRESETS, f"preset must be one of {list(PRESETS)}, got {self.preset!r}")
        require(self.generator in GENERATORS, f"generator must be one of {GENERATORS}, got {self.generator!r}")
        require(self.values_per_joint >= 1 and self.count >= 1, "values_per_joint and count must be >= 1")
        require(0 <= self.payload_kg_min <= self.payload_kg_max, "need 0 <= payload_kg_min <= payload_kg_max")
        require(len(self.payload_cog_m) == 3, "payload_cog_m needs 3 values")
        require(self.settle_mode in SETTLE_MODES, f"settle_mode must be one of {SETTLE_MODES}")
        require(self.transition in TRANSITIONS, f"transition must be one of {TRANSITIONS}")
        for name in ("fixed_wait_s", "settle_timeout_s", "qd_tol_radps", "dtau_tol_nm", "window_s", "pos_tol_rad", "static_query_timeout_s"):
            require(getattr(self, name) > 0, f"{name} must be > 0")
        require(self.shard_rows >= 1 and self.min_samplers >= 1, "shard_rows and min_samplers must be >= 1")

    def resolved(self) -> "CollectorConfig":
        """The config with its preset's payload and seed filled in."""
        if not self.preset:
            return self
        from dataclasses import replace
        return replace(self, **PRESETS[self.preset])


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
    """Posture ids to hand out. Each id is in exactly one of pending, in flight (sampler, arm), done."""

    def __init__(self, ids, done=()):
        self.done = set(int(i) for i in done)
        self.pending = deque(int(i) for i in ids if int(i) not in self.done)
        self.in_flight: dict[int, tuple[str, int]] = {}

    def take(self, sampler: str, arm: int) -> int | None:
        if not self.pending:
            return None
        pid = self.pending.popleft()
        self.in_flight[pid] = (sampler, arm)
        return pid

    def complete(self, pid: int, sampler: str, arm: int) -> bool:
        """Accept a result only from the arm that holds the id (late or foreign results are refused)."""
        if self.in_flight.get(pid) != (sampler, arm):
            return False
        del self.in_flight[pid]
        self.done.add(pid)
        return True

    def give_back(self, pid: int) -> None:
        """Return an in-flight id to the front of the queue (its result was lost)."""
        if self.in_flight.pop(pid, None) is not None:
            self.pending.appendleft(pid)

    def release(self, sampler: str) -> list[int]:
        """A sampler is gone: its in-flight ids go back to the front of the queue."""
        lost = sorted(pid for pid, (s, _) in self.in_flight.items() if s == sampler)
        for pid in reversed(lost):
            del self.in_flight[pid]
            self.pending.appendleft(pid)
        return lost

    @property
    def finished(self) -> bool:
        return not self.pending and not self.in_flight


class SettleTracker:
    """Equilibrium detection for the K arms of one sampler, vectorised.

    An arm is at equilibrium once every |qd| < qd_tol, every per-tick torque change < dtau_tol and
    every |q - target| < pos_tol (so a drive that has not begun is not mistaken for rest) have held
    for window_s of simulated time. In 'fixed' mode the sample is taken fixed_wait_s after
    the arm arrived (the paper's 3.5 s), flagged settled if the detector agrees at that moment. In
    'detect' mode an arm that has not settled after settle_timeout_s is recorded, flagged unsettled.
    """

    def __init__(self, arms: int, cfg: CollectorConfig):
        self.cfg = cfg
        self.arms = arms
        self.posture = np.full(arms, -1)          # posture id per arm, -1 idle
        self.target = np.zeros((arms, 6))
        self.expected_epoch = np.zeros(arms)      # teleport epoch that marks arrival
        self.start = np.full(arms, np.nan)        # sim time the arm arrived
        self.quiet_since = np.full(arms, np.nan)
        self.prev_tau = np.zeros((arms, 6))
        self.prev_time = np.full(arms, np.nan)
        self.prev_seq = np.zeros(arms)

    def assign(self, arm: int, posture_id: int, target_q, expected_epoch: float) -> None:
        self.posture[arm] = posture_id
        self.target[arm] = target_q
        self.expected_epoch[arm] = expected_epoch
        self.start[arm] = np.nan
        self.quiet_since[arm] = np.nan
        self.prev_time[arm] = np.nan

    def idle(self, arm: int) -> None:
        self.posture[arm] = -1

    def update(self, sim_time_s: float, q, qd, tau, epoch, seq: int):
        """Feed one state; returns (done arms, settled flags, settle_s) for the arms finished now.

        States may be skipped (the collector reads the newest few): a torque change is divided by
        the number of ticks between the two states seen (seq difference)."""
        cfg = self.cfg
        active = (self.posture >= 0) & (epoch >= self.expected_epoch)
        arrived = active & np.isnan(self.start)
        self.start[arrived] = sim_time_s
        fresh = active & ~np.isnan(self.prev_time)
        quiet = (np.abs(qd).max(axis=1) < cfg.qd_tol_radps) & fresh & \
                (np.abs(tau - self.prev_tau).max(axis=1) < cfg.dtau_tol_nm * np.maximum(seq - self.prev_seq, 1)) & \
                (np.abs(q - self.target).max(axis=1) < cfg.pos_tol_rad)
        self.prev_tau[active] = tau[active]
        self.prev_time[active] = sim_time_s
        self.prev_seq[active] = seq
        start_quiet = quiet & np.isnan(self.quiet_since)
        self.quiet_since[start_quiet] = sim_time_s
        self.quiet_since[~quiet] = np.nan
        settled = quiet & (sim_time_s - self.quiet_since >= cfg.window_s - 1e-9)
        waited = sim_time_s - self.start
        if cfg.settle_mode == "detect":
            done = active & (settled | (waited >= cfg.settle_timeout_s))
        else:
            done = active & (waited >= cfg.fixed_wait_s - 1e-9)
        arms = np.flatnonzero(done)
        return arms, settled[arms], waited[arms]
