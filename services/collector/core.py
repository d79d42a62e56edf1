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
from shared.limits import MAX_COG_OFFSET_M
from shared.ur5.params import DEFAULT_PAYLOAD_COG_M
from shared.workspace import grid_postures, uniform_postures

# The settle rule's defaults are SettleRule's: the collector only names them (settle_rule maps them back).
_RULE = {f.name: f.default for f in dataclasses.fields(SettleRule)}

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
    # Mass and CoG. random_cog_0_5kg: mass uniform in 0..5 kg and the CoG uniform in the ball |c| <= 0.15 m
    # around the flange origin (a real tool's range; centred on the flange, not on the default
    # (0, 0, 0.05), so that |c| itself is bounded as the tools' specifications state it; c_z < 0 lies
    # inside the wrist, harmless for a model that is affine in (m, m c)).
    "random_cog_0_5kg": dict(payload_kg_min=0.0, payload_kg_max=5.0, payload_cog_m=(0.0, 0.0, 0.0),
                             payload_cog_max_m=0.15, seed=210, generator="uniform", count=15625),
    # Fixed (mass, CoG) conditions: with uniform_0kg and uniform_5kg, five conditions whose (1, m, m c)
    # are affinely independent (each moment direction moved by 5 kg x 0.1 m): what the kind
    # inertial_affine needs (lab.trainer: --kind inertial_affine --data <these five>).
    "cond_5kg_x": dict(payload_kg_min=5.0, payload_kg_max=5.0, payload_cog_m=(0.1, 0.0, 0.05), seed=121,
                       generator="uniform", count=15625),
    "cond_5kg_y": dict(payload_kg_min=5.0, payload_kg_max=5.0, payload_cog_m=(0.0, 0.1, 0.05), seed=122,
                       generator="uniform", count=15625),
    "cond_5kg_z": dict(payload_kg_min=5.0, payload_kg_max=5.0, payload_cog_m=(0.0, 0.0, 0.15), seed=123,
                       generator="uniform", count=15625),
}
# The condition design of the inertial models: (mass, CoG) conditions as collector presets.
INERTIAL_CONDITIONS = ("uniform_0kg", "uniform_5kg", "cond_5kg_x", "cond_5kg_y", "cond_5kg_z")
# Stream of the random CoGs: its own generator, so that a config without them plans what it always did.
COG_STREAM = 0xC06
# What a dataset *is*: a resumed run must agree on these with the manifest it finds.
IDENTITY_FIELDS = ("generator", "values_per_joint", "count", "seed", "payload_kg_min", "payload_kg_max",
                   "payload_cog_m", "payload_cog_max_m", "settle_mode", "fixed_wait_s", "settle_timeout_s",
                   "qd_tol_radps", "dtau_tol_nm", "window_s", "pos_tol_rad", "approach_speed_radps", "sides")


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
    payload_cog_m: tuple[float, ...] = field(default=DEFAULT_PAYLOAD_COG_M, metadata={"help": "payload CoG in the flange frame [m] (with payload_cog_max_m: the centre of the CoGs drawn)"})
    payload_cog_max_m: float = field(default=0.0, metadata={"help": "CoG drawn per posture uniformly in the ball of this radius around payload_cog_m [m] (0: every posture at payload_cog_m)"})
    settle_mode: str = field(default=_RULE["mode"], metadata={"help": "detect (equilibrium detector) | fixed (the paper's wait)"})
    fixed_wait_s: float = field(default=_RULE["fixed_wait_s"], metadata={"help": "fixed mode: simulated wait before recording"})
    settle_timeout_s: float = field(default=_RULE["settle_timeout_s"], metadata={"help": "detect mode: record flagged unsettled after this much simulated time"})
    qd_tol_radps: float = field(default=_RULE["qd_tol_radps"], metadata={"help": "equilibrium: every |qd| below this"})
    dtau_tol_nm: float = field(default=_RULE["dtau_tol_nm"], metadata={"help": "equilibrium: every torque change per tick below this"})
    window_s: float = field(default=_RULE["window_s"], metadata={"help": "equilibrium: the tolerances held for this long (simulated time)"})
    pos_tol_rad: float = field(default=_RULE["pos_tol_rad"], metadata={"help": "equilibrium: every |q - posture| below this"})
    approach_speed_radps: float = field(default=_RULE["approach_speed_radps"], metadata={"help": "each posture is entered moving at this speed per joint, directions drawn from the seed (0: at rest); with joint friction the approach decides where in the friction band the arm stops"})
    sides: int = field(default=_RULE["sides"], metadata={"help": "2: rest at each posture from its approach and from the opposite one, record the mean and the friction band's half-width (twice the sampling time)"})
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
        require(0.0 <= self.payload_cog_max_m <= 0.5, f"payload_cog_max_m must be in 0..0.5 m, got {self.payload_cog_max_m}")
        require(float(np.linalg.norm(self.payload_cog_m)) + self.payload_cog_max_m <= MAX_COG_OFFSET_M,
                f"payload CoGs must stay within {MAX_COG_OFFSET_M:g} m of the flange")
        require(self.settle_mode in SETTLE_MODES, f"settle_mode must be one of {SETTLE_MODES}")
        for name in ("fixed_wait_s", "settle_timeout_s", "qd_tol_radps", "dtau_tol_nm", "window_s", "pos_tol_rad",
                     "assign_timeout_s"):
            require(getattr(self, name) > 0, f"{name} must be > 0")
        require(0 <= self.approach_speed_radps <= 1.0, "approach_speed_radps must be in 0..1 rad/s")
        require(self.sides in (1, 2), f"sides must be 1 or 2, got {self.sides}")
        require(self.sides == 1 or self.approach_speed_radps > 0, "sides = 2 needs approach_speed_radps > 0")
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
                      cfg.settle_timeout_s, cfg.fixed_wait_s, cfg.approach_speed_radps, cfg.sides)


def random_cogs(n: int, radius_m: float, seed: int) -> np.ndarray:
    """n CoG offsets (n, 3) [m] uniform in the ball of radius_m: r u, u uniform on the unit sphere (a
    normalised Gaussian 3-vector), r = radius_m v^(1/3), v ~ U(0, 1); from the stream
    SeedSequence([seed, COG_STREAM]), apart from the postures' and masses' streams (a config
    without random CoGs plans what it always did)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), COG_STREAM]))
    u = rng.standard_normal((n, 3))
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
    return u * (radius_m * rng.uniform(0.0, 1.0, (n, 1)) ** (1.0 / 3.0))


def plan(cfg: CollectorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Postures (N, 6), payload rows (N, 4: kg, CoG xyz) and approach masks (N,) of a dataset; row
    index = posture id. Approach mask: bit j set = joint j enters its posture moving +, clear = -
    (uniform over the 64 patterns, from seed + 2); -1 for all when approach_speed_radps is 0."""
    if cfg.generator == "grid":
        q = grid_postures(cfg.values_per_joint, cfg.seed)
    else:
        q = uniform_postures(cfg.count, cfg.seed)
    rng = np.random.default_rng(cfg.seed + 1)
    mass = rng.uniform(cfg.payload_kg_min, cfg.payload_kg_max, len(q))
    payload = np.column_stack([mass, np.tile(cfg.payload_cog_m, (len(q), 1))])
    if cfg.payload_cog_max_m > 0:
        payload[:, 1:] += random_cogs(len(q), cfg.payload_cog_max_m, cfg.seed)
    if cfg.approach_speed_radps > 0:
        approach = np.random.default_rng(cfg.seed + 2).integers(0, 64, len(q))
    else:
        approach = np.full(len(q), -1, dtype=np.int64)
    return q, payload, approach


# A settled sample's measured posture lies within the settle tolerance of its assigned one (measured
# on ur5, two-sided: at most 1e-4 rad); a settled one farther is not the posture that was asked for.
# An unsettled one is where the arm was when the settle rule gave up (a heavy payload beyond the
# motor limits sags far): that is its measurement, kept and marked unsettled.
POSTURE_TOL_RAD = 0.01


def band_ok(band, sides: int) -> bool:
    """A two-sided job's sample carries a finite band >= 0 on every joint, a one-sided one -1."""
    band = np.asarray(band, float)
    if sides == 2:
        return bool(np.all(np.isfinite(band)) and np.all(band >= 0))
    return bool(np.all(band == -1.0))


def sample_matches_plan(pid_f: float, q, payload, approach: float, band, settled: bool, q_plan, payload_plan,
                        approach_plan, sides: int) -> bool:
    """A sample is of its planned posture: a whole id within the plan, the id's payload and approach,
    the job's band kind, finite q, and (settled) q within POSTURE_TOL_RAD of the planned posture."""
    pid = int(pid_f) if np.isfinite(pid_f) else -1
    if pid != pid_f or not 0 <= pid < len(q_plan):
        return False
    q = np.asarray(q, float)
    if not np.all(np.isfinite(q)):
        return False
    if settled and not np.abs(q - q_plan[pid]).max() <= POSTURE_TOL_RAD:
        return False
    return bool(np.array_equal(np.asarray(payload, float), payload_plan[pid])
                and approach == approach_plan[pid] and band_ok(band, sides))


ASSIGN_CHUNK_DIVISOR = 8


def assignments_due(held: int, arms: int, capacity: int, pending: int, samplers: int, running: bool) -> int:
    """How many postures to hand a sampler now that holds `held` of at most `capacity` (arms that
    run them + its queue), with `pending` left for `samplers` samplers. Two rounds: running (up to
    its arms), then queued (up to its capacity); each time at most an even share of what is left, so
    a small dataset is split between the samplers instead of held by the first one's arms and queue.
    In chunks of an eighth of the capacity, the last of the work as it comes: each message carries
    many postures, and a sampler that holds up to twice its arms does not run dry meanwhile."""
    arms = arms if 0 < arms <= capacity else capacity
    share = -(-pending // max(samplers, 1))
    room = (arms if running else capacity) - held           # what the sampler can take
    want = min(share, pending) if running else min(max(held, arms) + share - held, pending)
    free = min(room, want)
    if free <= 0 or (room < want and free < max(1, capacity // ASSIGN_CHUNK_DIVISOR)):
        return 0                     # only room for a small chunk: wait until there is room for more
    return free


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
        """The next pending id for this sampler, or None. An id that timed out while this sampler
        holds it is another sampler's turn: handing it back would let one silent sampler take the
        whole queue again and again."""
        held = self.outstanding.setdefault(sampler, set())
        skipped = []
        try:
            while self.pending:
                pid = self.pending.popleft()
                if pid in held:
                    skipped.append(pid)
                    continue
                self._queued.discard(pid)
                if pid in self.done:
                    continue
                self.out[pid] = now
                held.add(pid)
                return pid
            return None
        finally:
            self.pending.extendleft(reversed(skipped))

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
