"""Equilibrium-based hand guiding (paper Sec. III-B, Fig. 3), pure: no Zenoh, no clock.

Each tick, for K arms at once (arrays (K, 6)):

    tau_hat  = model(q_p)            q_p = measured q (default) or the current target q* (the paper)
    error    = tau_hat - tau_meas    [Nm]; at equilibrium tau_meas = g(q) - tau_ext, so
                                     error = tau_ext, the joint torque of the external force
    active_i = |error_i| > T_i
    dq_i     = beta_i * error_i * dt       where active, else 0    (beta in rad / (Nm s))
    dq_i     = clip(dq_i, -rate_i dt, +rate_i dt)                  (target rate limit)
    q*       = clamp(q* + dq)  to  q +- max_lead, the Table I workspace and the joint limits

Sign: the simulator's joint dynamics are M qdd + g(q) = tau_motor + J^T F, and the PID's torque at
rest is tau_meas = g(q) - J^T F: the motor resists the push. error = tau_hat - tau_meas is therefore
+J^T F, the push in joint space, and a positive beta moves the target *with* the push (the paper's
Delta q_i = beta_i (tau_hat_i - tau_i) with beta > 0). Verified against the simulator
(tests/test_handling_integration.py: the flange moves along the push).

beta is a rate (rad/(Nm s)), not the paper's per-tick factor, so the behaviour does not depend on the
rate at which states arrive; the paper's per-tick beta at 500 Hz is beta * 0.002 s.

Payload inference (beyond the paper): when the error exceeds a threshold while the arm is quiet (no
target update for ``quiet_s``), the arm is held until it has been at rest (joint speeds below
``rest_velocity_radps``) for ``absorb_rest_s`` since (``undecided``); then the payload is estimated
from (q, tau) and, if the model at that payload explains the measured torque within the thresholds
plus the robot's rest band on every joint, the estimate is adopted and the target does not move: an
unannounced payload change is absorbed. Otherwise the error is a push and the target follows it.

Payload estimation (mode ``estimated``, estimator.py): mass and CoG from the rows taken at the rest
postures a person guides the arm to; the payload in use switches once the estimate is confident, and
a payload change is absorbed as above, in mass and CoG.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from services.interaction.admittance import AdmittanceRule, AdmittanceSettings
from services.interaction.estimator import PayloadEstimator
from services.interaction.friction import FrictionAwareRule, FrictionSettings
from services.interaction.identify import Identification, IdentifySettings, identify_postures
from shared.config import require
from shared.models import inertial_terms
from shared.payload import INERTIAL_TERM_KINDS
from shared.ur5.params import DEFAULT_PAYLOAD_COG_M, JOINT_LIMIT_RAD, N_JOINTS
from shared.workspace import clamp_to_workspace, in_workspace

PAYLOAD_MODES = ("fixed", "declared", "inferred", "estimated")
FRICTION_MODES = ("off", "aware", "admittance")
PREDICT_AT = ("measured", "target")
MODEL_SOURCES = ("server", "nominal", "file")

# Defaults (docs/handling.md justifies each, by experiment).
DEFAULT_THRESHOLDS_NM = (1.0, 1.0, 0.6, 0.3, 0.2, 0.2)
DEFAULT_GAIN = (0.02, 0.02, 0.04, 0.2, 0.2, 0.2)        # rad / (Nm s)
DEFAULT_RATE_RADPS = (0.5, 0.5, 0.5, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class InteractionConfig:
    SECTION = "interaction"
    sampler_id: str = field(default="s0", metadata={"help": "sampler stack id"})
    model_source: str = field(default="server", metadata={"help": "server (the model server) | nominal (the analytic model, in this process) | file (artifact files)"})
    torque_model: str = field(default="fixed_0kg", metadata={"help": "torque model: artifact name on the model server, or a path with model_source file"})
    payload_model: str = field(default="", metadata={"help": "payload predictor, named like torque_model ('' = fit in the torque model's space)"})
    payload_cog_m: tuple[float, ...] = field(default=DEFAULT_PAYLOAD_COG_M, metadata={"help": "CoG of the declared payload in the flange frame [m] (model_source nominal; payload_mode estimated: the initial one)"})
    payload_mode: str = field(default="fixed", metadata={"help": "fixed | declared | inferred | estimated (mass and CoG online: estimator.py)"})
    declared_payload_kg: float = field(default=0.0, metadata={"help": "payload given to a parameterised model (declared/initial for inferred)"})
    payload_range_kg: tuple[float, ...] = field(default=(), metadata={"help": "inferred payloads are clipped to this range (empty: the range the model was trained on)"})
    thresholds_nm: tuple[float, ...] = field(default=DEFAULT_THRESHOLDS_NM, metadata={"help": "per-joint thresholds T_i [Nm]"})
    thresholds_file: str = field(default="", metadata={"help": "JSON thresholds file (thresholds command); overrides thresholds_nm"})
    threshold_scale: float = field(default=1.0, metadata={"help": "factor applied to the thresholds"})
    band_model: str = field(default="", metadata={"help": "friction_band artifact file: thresholds per posture = band(q, payload) + band_margin_nm, instead of thresholds_nm ('' = off)"})
    band_margin_nm: tuple[float, ...] = field(default=(0.5, 0.5, 0.5, 0.1, 0.1, 0.1), metadata={"help": "band_model: noise and model-error margin added to the band per joint [Nm] (a thresholds file's band_margin_nm overrides)"})
    gain_rad_per_nm_s: tuple[float, ...] = field(default=DEFAULT_GAIN, metadata={"help": "beta_i: target rate per Nm of error"})
    max_rate_radps: tuple[float, ...] = field(default=DEFAULT_RATE_RADPS, metadata={"help": "target rate limit per joint"})
    max_lead_rad: float = field(default=0.05, metadata={"help": "target stays within this of the measured posture"})
    predict_at: str = field(default="measured", metadata={"help": "measured | target: posture the model is evaluated at"})
    rest_velocity_radps: float = field(default=0.02, metadata={"help": "payload inference only below this joint speed"})
    confirm_max_s: float = field(default=3.0, metadata={"help": "inferred and estimated modes: an error that appears while the arm is quiet waits at most this long for the arm to settle before it is followed"})
    absorb_rest_s: float = field(default=0.1, metadata={"help": "inferred and estimated modes: such an error is decided (payload or push) once the arm has been at rest this long"})
    quiet_s: float = field(default=0.3, metadata={"help": "payload inference only this long after the last target update"})
    payload_smoothing: float = field(default=1.0, metadata={"help": "weight of a new payload estimate (1 = adopt at once)"})
    max_dt_s: float = field(default=0.01, metadata={"help": "longer gaps between states are counted as this"})
    state_timeout_s: float = field(default=0.05, metadata={"help": "no state for this long -> hold"})
    model_timeout_s: float = field(default=2.0, metadata={"help": "model server: wait this long at start before holding"})
    status_every: int = field(default=1, metadata={"help": "publish INTERACTION every n-th tick"})
    stats_period_s: float = field(default=1.0, metadata={"help": "period of the stats message"})
    nice: int = field(default=-5, metadata={"help": "nice increment of the process (a 500 Hz loop; 0: leave)"})
    # friction (services/interaction/friction.py): off = the paper's rule; aware = rest gate + lead
    friction_mode: str = field(default="off", metadata={"help": "the guiding rule: off (the paper's rule) | aware (no target motion at rest; guided from the first slip, with a friction lead: friction.py) | admittance (a virtual mass and damper at the flange, friction compensated: admittance.py)"})
    friction_coulomb_fraction: float = field(default=0.8, metadata={"help": "aware: lead for this fraction of a moving joint's Coulomb friction"})
    friction_damping_fraction: float = field(default=0.8, metadata={"help": "aware: lead cancelling this fraction of the PID's derivative torque"})
    slip_velocity_radps: float = field(default=1e-3, metadata={"help": "aware: a joint faster than this moves (it broke away)"})
    guided_hold_s: float = field(default=0.2, metadata={"help": "aware, admittance: guided until no joint was pushed for this long"})
    admittance_mass_kg: float = field(default=3.0, metadata={"help": "admittance: the virtual body's mass [kg]"})
    admittance_damping_ns_per_m: float = field(default=80.0, metadata={"help": "admittance: its damping [N s/m] (steady speed = push / damping)"})
    admittance_max_speed_mps: float = field(default=0.25, metadata={"help": "admittance: flange speed limit [m/s] (ISO 10218-1 hand guiding: 0.25)"})
    admittance_max_accel_mps2: float = field(default=3.0, metadata={"help": "admittance: flange acceleration limit [m/s^2]"})
    admittance_guided_joints: int = field(default=6, metadata={"help": "admittance: the joints that place the flange, 6 or 3 (J1-J3, the wrists held)"})
    admittance_unload_after_s: float = field(default=0.5, metadata={"help": "admittance: at rest this long, the target is offset inside the PID's integral deadband toward the model's static torque (friction unloaded for the next push)"})
    admittance_inertia_fraction: float = field(default=0.8, metadata={"help": "admittance: compensate this fraction of the arm's own inertial torque M(q) qdd in the measured torque"})
    admittance_viscous_fraction: float = field(default=0.8, metadata={"help": "admittance: compensate this fraction of a slipping joint's viscous friction (friction_coulomb_fraction: of its Coulomb friction)"})
    admittance_breakaway_rest_s: float = field(default=0.05, metadata={"help": "admittance: a joint still this long that slips breaks away from rest: its compensated error pushes the arm"})
    admittance_breakaway_window_s: float = field(default=0.05, metadata={"help": "admittance: for this long after the break (raw error over the threshold after that)"})
    # payload_mode estimated (services/interaction/estimator.py: rows, confidence rule, switch)
    estimate_window_s: float = field(default=0.2, metadata={"help": "estimated mode: q and tau averaged over this long at each rest for one row"})
    estimate_rest_velocity_radps: float = field(default=0.005, metadata={"help": "estimated mode: rows only while every |qd| is below this"})
    estimate_distinct_rad: float = field(default=0.2, metadata={"help": "estimated mode: a rest within this of a row's posture on every joint replaces that row"})
    estimate_max_postures: int = field(default=12, metadata={"help": "estimated mode: rows kept per arm (the oldest dropped)"})
    estimate_min_postures: int = field(default=2, metadata={"help": "confidence rule: rows from at least this many rest postures"})
    estimate_max_condition: float = field(default=1e3, metadata={"help": "confidence rule: the rows' condition number at most this"})
    estimate_mass_std_kg: float = field(default=0.05, metadata={"help": "confidence rule: mass std at most this [kg]"})
    estimate_cog_std_m: float = field(default=0.01, metadata={"help": "confidence rule: every CoG std at most this [m]"})
    estimate_torque_std_nm: tuple[float, ...] = field(default=(), metadata={"help": "estimated mode: torque error per joint the estimate assumes at least [Nm] (empty: the model's recorded error, >= 0.02)"})
    estimate_max_mass_kg: float = field(default=6.0, metadata={"help": "estimated mode: a payload heavier than this (or lighter than -0.5 kg) is no payload the arm carries: never absorbed nor used [kg]"})
    estimate_max_cog_m: float = field(default=0.3, metadata={"help": "estimated mode: a payload whose CoG lies farther than this from the flange is never absorbed nor used [m]"})

    def __post_init__(self):
        require(-20 <= self.nice <= 0, f"nice must be in -20..0, got {self.nice}")
        require(self.payload_mode in PAYLOAD_MODES, f"payload_mode must be one of {PAYLOAD_MODES}, got {self.payload_mode!r}")
        require(self.predict_at in PREDICT_AT, f"predict_at must be one of {PREDICT_AT}, got {self.predict_at!r}")
        require(self.friction_mode in FRICTION_MODES, f"friction_mode must be one of {FRICTION_MODES}, got {self.friction_mode!r}")
        require(0 <= self.friction_coulomb_fraction < 1 and 0 <= self.friction_damping_fraction < 1
                and 0 <= self.admittance_viscous_fraction < 1 and 0 <= self.admittance_inertia_fraction < 1,
                "friction_coulomb_fraction, friction_damping_fraction and admittance_viscous_fraction must be in [0, 1)")
        for name in ("admittance_mass_kg", "admittance_damping_ns_per_m", "admittance_max_speed_mps",
                     "admittance_max_accel_mps2", "admittance_unload_after_s", "admittance_breakaway_rest_s",
                     "admittance_breakaway_window_s"):
            require(np.isfinite(getattr(self, name)) and getattr(self, name) > 0, f"{name} must be > 0")
        require(self.admittance_guided_joints in (3, 6), "admittance_guided_joints must be 3 or 6")
        require(self.slip_velocity_radps > 0 and self.guided_hold_s > 0, "slip_velocity_radps and guided_hold_s must be > 0")
        for name in ("thresholds_nm", "gain_rad_per_nm_s", "max_rate_radps", "band_margin_nm"):
            v = getattr(self, name)
            require(len(v) == N_JOINTS, f"{name} needs {N_JOINTS} values, got {len(v)}")
            require(all(np.isfinite(x) and x >= 0 for x in v), f"{name} must be finite and >= 0, got {v}")
        require(self.model_source in MODEL_SOURCES, f"model_source must be one of {MODEL_SOURCES}, got {self.model_source!r}")
        require(len(self.payload_cog_m) == 3, f"payload_cog_m needs 3 values, got {self.payload_cog_m}")
        require(len(self.payload_range_kg) == 0 or (len(self.payload_range_kg) == 2 and
                                                    0 <= self.payload_range_kg[0] <= self.payload_range_kg[1]),
                f"payload_range_kg must be empty or (min, max) with 0 <= min <= max, got {self.payload_range_kg}")
        require(self.threshold_scale > 0, "threshold_scale must be > 0")
        require(self.confirm_max_s > 0 and 0 < self.absorb_rest_s < self.confirm_max_s,
                "need 0 < absorb_rest_s < confirm_max_s")
        require(self.max_lead_rad > 0, "max_lead_rad must be > 0")
        require(0 < self.payload_smoothing <= 1, "payload_smoothing must be in (0, 1]")
        require(self.max_dt_s > 0 and self.state_timeout_s > 0 and self.model_timeout_s > 0, "timeouts must be > 0")
        require(self.status_every >= 1 and self.stats_period_s > 0, "status_every >= 1, stats_period_s > 0")
        require(self.declared_payload_kg >= 0, "declared_payload_kg must be >= 0")
        for name in ("estimate_window_s", "estimate_rest_velocity_radps", "estimate_distinct_rad",
                     "estimate_max_condition", "estimate_mass_std_kg", "estimate_cog_std_m",
                     "estimate_max_mass_kg", "estimate_max_cog_m"):
            require(getattr(self, name) > 0, f"{name} must be > 0")
        require(1 <= self.estimate_min_postures <= self.estimate_max_postures,
                "need 1 <= estimate_min_postures <= estimate_max_postures")
        require(len(self.estimate_torque_std_nm) in (0, N_JOINTS) and all(x > 0 for x in self.estimate_torque_std_nm),
                f"estimate_torque_std_nm must be empty or {N_JOINTS} values > 0")


def model_problem(cfg: InteractionConfig, kind: str, parameterised: bool, payload_range_kg) -> str | None:
    """Why a torque model of this kind cannot serve this configuration, or None."""
    if cfg.payload_mode != "fixed" and not parameterised:
        return f"payload_mode {cfg.payload_mode} needs a parameterised model, the model is {kind!r}"
    if cfg.payload_mode == "estimated" and kind not in INERTIAL_TERM_KINDS:
        return (f"payload_mode estimated needs a model affine in mass and CoG ({', '.join(INERTIAL_TERM_KINDS)}), "
                f"the model is {kind!r}")
    if cfg.payload_mode == "inferred" and not (cfg.payload_range_kg or payload_range_kg):
        return "payload_mode inferred needs a payload range: the model records none, give payload_range_kg"
    return None


@dataclass
class TickResult:
    target: np.ndarray      # (K, 6) target after this tick [rad]
    tau_hat: np.ndarray     # (K, 6) [Nm]
    error: np.ndarray       # (K, 6) tau_hat - tau_meas [Nm]
    active: np.ndarray      # (K, 6) bool: joint's error above threshold and its target moved
    changed: bool           # any target changed this tick
    absorbed: np.ndarray    # (K,) bool: a payload change was absorbed this tick


def clamp_target(target, q, max_lead_rad):
    """Target within q +- max_lead, inside the Table I workspace and the joint limits."""
    t = np.clip(target, q - max_lead_rad, q + max_lead_rad)
    t = clamp_to_workspace(t)
    return np.clip(t, -JOINT_LIMIT_RAD, JOINT_LIMIT_RAD)


def fit_payload_grid(predict, q, tau, lo_kg, hi_kg, weights, n_grid=41):
    """Payload p in [lo, hi] minimising sum_i w_i (predict(q, p)_i - tau_i)^2, one posture (6,).

    A grid of n_grid payloads (one batched predict call), refined by a parabola through the best
    grid point and its neighbours. predict(q (N,6), p (N,)) -> (N,6)."""
    if hi_kg <= lo_kg:
        return float(lo_kg)
    grid = np.linspace(lo_kg, hi_kg, n_grid)
    pred = predict(np.repeat(np.asarray(q, float).reshape(1, 6), n_grid, axis=0), grid)
    cost = ((pred - np.asarray(tau, float).reshape(1, 6)) ** 2 * weights).sum(axis=1)
    i = int(np.argmin(cost))
    if 0 < i < n_grid - 1:
        c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
        den = c0 - 2 * c1 + c2
        if den > 0:
            step = grid[1] - grid[0]
            return float(np.clip(grid[i] + 0.5 * step * (c0 - c2) / den, lo_kg, hi_kg))
    return float(grid[i])


class InteractionCore:
    """Target postures of K arms under hand guiding. reset(q) first, then tick(...) per state."""

    def __init__(self, cfg: InteractionConfig, arms: int, thresholds_nm=None, payload_range_kg=None):
        self.cfg = cfg
        self.arms = arms
        # Inferred payloads are clipped to this range: the config's, else the model's training range.
        self.payload_range_kg = tuple(cfg.payload_range_kg or payload_range_kg or (0.0, 0.0))
        t = np.asarray(cfg.thresholds_nm if thresholds_nm is None else thresholds_nm, float).reshape(-1, N_JOINTS)
        self.threshold = np.broadcast_to(t * cfg.threshold_scale, (arms, N_JOINTS)).copy()
        self.gain = np.asarray(cfg.gain_rad_per_nm_s, float)
        self.rate = np.asarray(cfg.max_rate_radps, float)
        self.target = None
        self.payload_kg = np.full(arms, cfg.declared_payload_kg if cfg.payload_mode != "fixed" else 0.0)
        self.payload_estimate = np.full(arms, -1.0)
        self.idle_s = np.full(arms, np.inf)   # time since this arm's target last moved
        self.pending_s = np.zeros(arms)       # inferred mode: how long an unexplained error has waited
        self.rest_s = np.zeros(arms)          # how long the arm has been at rest since an error appeared
        self.idle_ticks = np.zeros(arms, dtype=np.int64)
        self.workspace_ok = np.ones(arms, bool)
        # estimated mode: mass and CoG online; its payload in use is what tau_hat must be predicted at
        self.online = PayloadEstimator(cfg, arms, self.threshold) if cfg.payload_mode == "estimated" else None
        self.friction: FrictionAwareRule | AdmittanceRule | None = None   # aware / admittance, once the robot is known
        self.robot = None                                   # the arm's RobotProfile, once known
        self.thresholds_per_posture = False                 # set_thresholds: they hold the friction band
        self.model = None            # the torque model in use (use_model), and the payload predictor of the
        self.payload_model = None    # inferred mode (or None: a fit in the model space)
        self._calls = (None, None, None)   # (predict, estimate, terms) of the model in use, for tick
        self.identification: Identification | None = None  # estimated mode: a payload identification running
        self.identify_result: dict | None = None            # what the last one did

    def set_thresholds(self, thresholds_nm) -> None:
        """Thresholds per arm (K, 6) or for all (6,) [Nm] for the next ticks, threshold_scale applied:
        per posture from a friction band model (band(q, payload) + margin). Such thresholds already
        hold the band a joint at rest can sit anywhere in, so the payload decisions add no rest band
        of the robot's on top (rest_tolerance_nm). Values that are not finite and >= 0: ValueError."""
        t = np.broadcast_to(np.asarray(thresholds_nm, float), (self.arms, N_JOINTS))
        if not (np.isfinite(t).all() and (t >= 0).all()):
            raise ValueError("thresholds must be finite and >= 0")
        self.threshold[:] = t * self.cfg.threshold_scale      # in place: the estimator shares it
        if self.online is not None:
            self.online.threshold[:] = self.threshold
        self.thresholds_per_posture = True

    def forget_robot_profile(self) -> None:
        """A new simulator: nothing of the old one's robot applies until set_robot_profile again."""
        self.robot, self.friction = None, None

    def rest_tolerance_nm(self, k: int, tau_meas) -> np.ndarray:
        """(6,) how far a torque of arm k at rest may be from a model that explains it: the threshold
        plus the robot's rest band at that torque (friction holds a stuck joint anywhere in it)."""
        band = 0.0 if self.robot is None or self.thresholds_per_posture else self.robot.rest_band_nm(tau_meas)
        return self.threshold[k] + band

    def set_robot_profile(self, robot_profile: dict) -> None:
        """The arm's robot profile (the "profile" entry of a robot description): its rest band (how
        far a torque at rest may lie from the static torque: friction, sensing) for the payload
        decisions; and, friction_mode aware, the arm's Coulomb friction with the PID's gains and
        integral deadband from the named profile's tuning (a "custom-<name>" profile: <name>'s)."""
        from shared.ur5.profiles import PROFILE_NAMES, RobotProfile, profile
        if not isinstance(robot_profile, dict):
            raise ValueError("the robot profile is not a JSON object")
        name = str(robot_profile.get("name", ""))
        base = name[len("custom-"):] if name.startswith("custom-") else name
        if base not in PROFILE_NAMES:
            raise ValueError(f"unknown robot profile {name!r}")
        # the named profile's values, with what the description gives over them (validated)
        given = {f.name: robot_profile[f.name] for f in fields(RobotProfile) if f.name in robot_profile}
        self.robot = RobotProfile.from_json({**profile(base).to_json(), **given})
        if self.cfg.friction_mode == "admittance":
            c = self.cfg
            tuning = profile(base)
            settings = AdmittanceSettings(
                tuple(self.robot.coulomb_nm), tuple(self.robot.viscous_nms_per_rad), tuple(self.robot.stiction_nm),
                tuple(self.robot.armature_kgm2), self.robot.torque_filter_hz, c.admittance_inertia_fraction,
                c.admittance_mass_kg, c.admittance_damping_ns_per_m, c.admittance_max_speed_mps,
                c.admittance_max_accel_mps2, c.friction_coulomb_fraction, c.admittance_viscous_fraction,
                c.slip_velocity_radps, c.guided_hold_s, kp_nm_per_rad=tuple(tuning.pid_gains()[0]),
                integral_deadband_rad=tuple(tuning.pid_integral_deadband_rad),
                unload_after_s=c.admittance_unload_after_s, guided_joints=c.admittance_guided_joints,
                breakaway_rest_s=c.admittance_breakaway_rest_s, breakaway_window_s=c.admittance_breakaway_window_s,
                # payload or push is decided from the raw error at a rest (undecided): no break-away start
                breakaway_starts=c.payload_mode not in ("estimated", "inferred"))
            self.friction = AdmittanceRule(settings, self.arms)
            return
        if self.cfg.friction_mode != "aware":
            return
        tuning = profile(base)
        kp, _, kd = tuning.pid_gains()
        coulomb = tuple(float(x) for x in robot_profile.get("coulomb_nm", tuning.coulomb_nm))
        settings = FrictionSettings(coulomb, tuple(kp), tuple(kd), self.cfg.friction_coulomb_fraction,
                                    self.cfg.friction_damping_fraction, self.cfg.slip_velocity_radps,
                                    self.cfg.guided_hold_s)
        self.friction = FrictionAwareRule(settings, self.arms, tuning.pid_integral_deadband_rad)

    def reset(self, q) -> np.ndarray:
        """Latch the measured posture as the target (no motion). Arms outside the workspace are
        frozen (never moved: a clamp would yank them) until reset inside it."""
        q = np.asarray(q, float).reshape(self.arms, N_JOINTS)
        self.target = q.copy()
        self.workspace_ok = in_workspace(q, tol_rad=1e-6)
        self.idle_s[:] = np.inf
        self.idle_ticks[:] = 0
        if self.friction is not None:
            self.friction.reset()
        if self.identification is not None:   # a teleport, the brakes, a stale stream: it ends here
            self.identify_result = {"arms": np.flatnonzero(self.identification.arms).tolist(), "taken": [],
                                    "aborted": True}
            self.identification = None
        return self.target.copy()

    # --- payload identification (identify.py) -------------------------------------------------------
    @property
    def identifying(self) -> bool:
        return self.identification is not None

    def start_identification(self, settings: IdentifySettings, arms=None, terms=None) -> np.ndarray:
        """Identify the payload of arms (indices; None: all) by two-sided rests from the current
        target (identify.py); the arms outside the workspace are left out. terms: the model's
        (a, B), by default the model in use's. Returns the arms taken (K,) bool; ValueError when
        none can be (or not in payload mode estimated)."""
        terms = terms or self.terms
        if self.online is None or self.target is None:
            raise ValueError("payload identification needs payload mode estimated and a posture")
        mask = self.workspace_ok.copy()
        if arms is not None:
            wanted = np.zeros(self.arms, bool)
            wanted[np.asarray(arms, int)] = True
            mask &= wanted
        if not mask.any():
            raise ValueError("no arm to identify inside the Table I workspace")
        postures = identify_postures(self.target, terms, settings.postures, self.online.sigma)
        self.identification = Identification(settings, self.target, postures, mask)
        if self.friction is not None:
            self.friction.reset()
        return mask

    def _identify_tick(self, q, qd, tau_meas, tau_hat, error, dt, terms) -> TickResult:
        """A tick of the identification: its targets, no guiding, no payload decisions."""
        ident = self.identification
        new = ident.step(q, qd, tau_meas, dt)
        if ident.done:
            self.identification = None
            expected = None if self.robot is None or not self.robot.has_friction else self.robot.coulomb_nm
            taken = [int(k) for k in np.flatnonzero(ident.arms)
                     if self.online.take_identification(k, ident.rows(k), terms, expected)]
            self.payload_kg[:] = self.online.theta_use[:, 0]
            self.identify_result = {"arms": np.flatnonzero(ident.arms).tolist(), "taken": taken, "aborted": False,
                                    "postures": ident.n, "unsettled_rests": int((~ident.settled[ident.arms]).sum())}
            if self.friction is not None:
                self.friction.reset()
        changed = bool(np.any(new != self.target))
        self.target = new
        self.idle_s[:] = 0.0
        self.idle_ticks[:] = 0
        return TickResult(self.target.copy(), tau_hat, error, np.zeros_like(error, bool), changed,
                          np.zeros(self.arms, bool))

    def undecided(self, fresh, over, qd, dt: float) -> np.ndarray:
        """Payload or push? An error that appears while the arm is not being guided (fresh, per arm)
        is a new payload (the arm sags, the PID recovers, then the torque is explained by some
        payload) or a push (no payload explains it). It is decided once the arm has been at rest
        (|qd| < rest_velocity_radps) for absorb_rest_s since the error appeared (a sag starts from
        rest, and during it the torque is no equilibrium: the payload it would suggest is wrong);
        until then, at most confirm_max_s, the arm is held: neither absorbed nor followed (over
        cleared). Returns the arms to decide now; the caller sets pending_s to inf for a push."""
        at_rest = np.abs(qd).max(axis=1) < self.cfg.rest_velocity_radps
        self.pending_s[~fresh] = 0.0
        self.rest_s = np.where(fresh & at_rest, self.rest_s + dt, 0.0)
        waiting = fresh & (self.pending_s < self.cfg.confirm_max_s)
        decide = waiting & (self.rest_s >= self.cfg.absorb_rest_s)
        hold = waiting & ~decide
        self.pending_s[hold] += dt
        over[hold] = False
        return np.flatnonzero(decide)

    def _absorb_in_motion(self, q, qd, tau_meas, tau_hat, error, over, threshold, terms):
        """Estimated mode on an arm with friction: a guided arm whose push is seen only on slipping
        joints (where the compensation leaves little of the friction) and which a plausible payload
        explains there is carrying a payload its rests could not show (estimator module docstring,
        "In motion"). Returns (tau_hat, error, absorbed (K,)); clears over where absorbed."""
        law = self.friction
        if not (law.guided & self.workspace_ok).any():
            return tau_hat, error, np.zeros(self.arms, bool)   # at rest: nothing to fit (and no M(q) to compute)
        e_c = law.compensated(q, qd, error)
        slipping = np.abs(qd) > law.s.slip_velocity_radps
        pushed = (np.abs(e_c) > threshold) & law.law_joints
        candidates = law.guided & self.workspace_ok & pushed.any(axis=1) & ~(pushed & ~slipping).any(axis=1)
        # the band about the new payload: the uncertainty of the one in use is not the new one's
        band = law.unpushed_band_nm(qd, self.threshold)
        u = self.online.absorb_in_motion(self.prediction_posture(q), np.flatnonzero(candidates), e_c, band, tau_hat,
                                         terms)
        return self._take_update(u, tau_meas, over)

    def _take_update(self, u, tau_meas, over):
        """What the estimator decided (EstimatorUpdate), into this tick's arrays and the core's
        payload state. Returns (tau_hat, error, absorbed); clears over where a payload explains."""
        over &= ~u.explained[:, None]
        self.pending_s[u.pushes] = np.inf
        self.pending_s[u.absorbed] = 0.0
        self.payload_kg[:] = u.payload_kg
        known = np.isfinite(u.estimate_kg)
        self.payload_estimate[known] = u.estimate_kg[known]
        return u.tau_hat, u.tau_hat - tau_meas, u.absorbed

    def prediction_posture(self, q) -> np.ndarray:
        """The posture the model is evaluated at this tick (cfg.predict_at)."""
        return np.asarray(q, float) if self.cfg.predict_at == "measured" or self.target is None else self.target

    def use_model(self, model=None, payload_model=None, error_nm=None, payload_range_kg=None) -> None:
        """A new torque model is in use (shared.models; predict and tick evaluate it), with the
        payload predictor of the inferred mode (or None), its recorded error (6,) [Nm] or None, its
        payload range. The estimator's rows and estimates were of the other model's a(q), B(q):
        forgotten."""
        self.model, self.payload_model = model, payload_model
        self._calls = self._model_calls()           # what tick evaluates the model with
        self.payload_range_kg = tuple(self.cfg.payload_range_kg or payload_range_kg or (0.0, 0.0))
        if self.online is not None:
            self.online.reset()
            self.online.set_model_error(error_nm)

    def predict(self, q) -> np.ndarray:
        """tau_hat (K, 6): the model in use at prediction_posture(q) and the payload in use (estimated
        mode: each arm's mass and CoG; fixed: the model's own; else payload_kg). The model's
        ValueError (a ModelCallError) when it cannot predict."""
        return self._predict_at(self.prediction_posture(q), self.payload_kg)

    def _predict_at(self, q, payload_kg) -> np.ndarray:
        if self.online is not None:
            return self.model.predict_torque(q, self.online.rows_in_use())
        return self.model.predict_torque(q, None if self.cfg.payload_mode == "fixed" else payload_kg)

    def _model_calls(self) -> tuple:
        """(predict, estimate, terms) of the model in use, as tick takes them, for this payload mode."""
        if self.cfg.payload_mode == "inferred":
            pm = self.payload_model
            estimate = None if pm is None else (lambda q, tau: float(pm.predict_payload(q[None], tau[None])[0]))
            return self._predict_at, estimate, None
        if self.online is not None:
            return None, None, self.terms
        return None, None, None

    def terms(self, q):
        """(a (N, 6), B (N, 6, 4)) of the model in use at q (N, 6): estimated mode."""
        return inertial_terms(self.model, q)

    def payload_rows(self) -> np.ndarray:
        """(K, 4) the payload (mass, CoG) each arm's torque is to be predicted at, estimated mode."""
        return self.online.rows_in_use()

    def tick(self, q, qd, tau_meas, tau_hat, dt_s, predict=None, estimate=None, terms=None) -> TickResult:
        """One control tick. tau_hat = model(prediction_posture(q)) at the current payload_kg
        (estimated mode: at payload_rows()).

        Inferred payload mode needs predict(q_p (N,6), p (N,)) -> tau (N,6) and estimate(q_p (6,),
        tau (6,)) -> payload kg (or None to fit in the model space with fit_payload_grid). Estimated
        mode needs terms(q (N,6)) -> (a (N,6), B (N,6,4)) of the model (shared.models.inertial_terms).
        Given none of the three, those of the model in use (use_model) are taken."""
        q = np.asarray(q, float).reshape(self.arms, N_JOINTS)
        qd = np.asarray(qd, float).reshape(self.arms, N_JOINTS)
        tau_meas = np.asarray(tau_meas, float).reshape(self.arms, N_JOINTS)
        tau_hat = np.array(tau_hat, float).reshape(self.arms, N_JOINTS)
        if self.target is None:
            self.reset(q)
        if predict is None and estimate is None and terms is None and self.model is not None:
            predict, estimate, terms = self._calls
        dt = float(np.clip(dt_s, 0.0, self.cfg.max_dt_s))
        error = tau_hat - tau_meas
        if self.identification is not None and terms is not None:
            return self._identify_tick(q, qd, tau_meas, tau_hat, error, dt, terms)
        over = np.abs(error) > self.threshold
        absorbed = np.zeros(self.arms, bool)
        decided_before = np.isinf(self.pending_s)
        if self.cfg.payload_mode == "inferred" and predict is not None:
            absorbed = self._infer_payloads(q, qd, tau_meas, tau_hat, error, over, dt, predict, estimate)
        threshold = self.threshold
        estimating = self.online is not None and terms is not None
        if estimating:
            tau_hat, error, absorbed = self._estimate(q, qd, tau_meas, tau_hat, over, dt, terms)
            # error the payload in use may be off by (an absorbed estimate's own uncertainty) is no push
            threshold = self.threshold + self.online.torque_uncertainty(self.prediction_posture(q), terms)
            over &= np.abs(error) > threshold
        over &= self.workspace_ok[:, None]
        if isinstance(self.friction, AdmittanceRule):
            if estimating and self.robot is not None and self.robot.has_friction:
                tau_hat, error, moving = self._absorb_in_motion(q, qd, tau_meas, tau_hat, error, over, threshold,
                                                                terms)
                absorbed |= moving
            step, over = self._admittance_step(q, qd, error, over, threshold, absorbed, decided_before, dt)
        elif self.friction is not None:
            proposed, over = self.friction.update(q, qd, error, over, self.gain, self.target, dt)
            step = np.clip(self._frozen_step(proposed, over), -self.rate * dt, self.rate * dt)
        else:
            step = np.clip(np.where(over, self.gain * error * dt, 0.0), -self.rate * dt, self.rate * dt)
        moved_arms = over.any(axis=1) if self.friction is None else np.any(step != 0, axis=1)
        return self._commit(q, step, moved_arms, over, tau_hat, error, absorbed, dt)

    def _infer_payloads(self, q, qd, tau_meas, tau_hat, error, over, dt, predict, estimate) -> np.ndarray:
        """Inferred payload mode (module docstring): decide the arms whose error waited long enough;
        updates tau_hat, error and over in place; returns absorbed (K,)."""
        absorbed = np.zeros(self.arms, bool)
        fresh = over.any(axis=1) & (self.idle_s >= self.cfg.quiet_s)
        for k in self.undecided(fresh, over, qd, dt):
            qp = self.prediction_posture(q)[k]
            p = estimate(qp, tau_meas[k]) if estimate is not None else None
            if p is None or not np.isfinite(p):   # no estimate (e.g. NaN where b(q) = 0): search
                p = fit_payload_grid(predict, qp, tau_meas[k], *self.payload_range_kg,
                                     weights=1.0 / np.maximum(self.threshold[k], 1e-6) ** 2)
            p = float(np.clip(p, *self.payload_range_kg))
            self.payload_estimate[k] = p
            tau_p = predict(qp[None], np.array([p]))[0]
            if np.all(np.abs(tau_p - tau_meas[k]) <= self.rest_tolerance_nm(k, tau_meas[k])):
                a = self.cfg.payload_smoothing
                self.payload_kg[k] = (1 - a) * self.payload_kg[k] + a * p
                tau_hat[k] = tau_p if a == 1.0 else predict(qp[None], self.payload_kg[k:k + 1])[0]
                error[k] = tau_hat[k] - tau_meas[k]
                over[k] = False   # explained by the payload: not a push
                absorbed[k] = True
                self.pending_s[k] = 0.0
            else:
                self.pending_s[k] = np.inf   # no payload explains it at a settled rest: a push
        return absorbed

    def _estimate(self, q, qd, tau_meas, tau_hat, over, dt, terms):
        """Estimated payload mode: the payload decisions and rows of the estimator (estimator.py).
        Returns (tau_hat, error, absorbed); clears over where a payload explains the error."""
        quiet = self.idle_s >= self.cfg.quiet_s
        decide = self.undecided(over.any(axis=1) & quiet & self.workspace_ok, over, qd, dt)
        tol = np.array([self.rest_tolerance_nm(k, tau_meas[k]) for k in decide]).reshape(-1, N_JOINTS)
        u = self.online.step(self.prediction_posture(q), q, qd, tau_meas, tau_hat, over, quiet, decide, tol, dt,
                             terms)
        return self._take_update(u, tau_meas, over)

    def _admittance_step(self, q, qd, error, over, threshold, absorbed, decided_before, dt):
        """The admittance law's target step (K, 6), scaled as a whole to the rate limit (a per-joint
        clip would turn the flange off the push), and the joints it guides (K, 6)."""
        # an arm whose error over its threshold the payload decisions above cleared (held: a sag, or
        # absorbed) or that is outside the workspace is pushed on no joint (a sagging joint's slip
        # would read as a break-away with the push)
        cleared = (np.abs(error) > threshold) & ~over
        held = cleared.any(axis=1) | absorbed
        quiet = held | ~self.workspace_ok
        thresholds = np.where(quiet[:, None], np.inf, threshold)
        # decided a push at a rest, now: the decision starts the arm (while the PID holds it against
        # the push nothing slips, on a rigid arm or one with friction)
        pushed = np.isinf(self.pending_s) & ~decided_before
        proposed, over = self.friction.update(q, qd, error, thresholds, self.gain, self.target, dt, held=held,
                                              start=pushed)
        step = self._frozen_step(proposed, over)
        ratio = np.abs(step) / np.maximum(self.rate * dt, 1e-300)
        return step / np.maximum(ratio.max(axis=1, keepdims=True), 1.0), over

    def _frozen_step(self, proposed, over) -> np.ndarray:
        """proposed - target, none for arms outside the workspace (over cleared there, in place)."""
        over &= self.workspace_ok[:, None]
        frozen = ~self.workspace_ok
        proposed[frozen] = self.target[frozen]
        return proposed - self.target

    def _commit(self, q, step, moved_arms, over, tau_hat, error, absorbed, dt) -> TickResult:
        """The step taken: the new target, clamped (clamp_target) where an arm moved."""
        new = self.target + step
        if moved_arms.any():
            new[moved_arms] = clamp_target(new[moved_arms], q[moved_arms], self.cfg.max_lead_rad)
        active = over & (np.abs(new - self.target) > 0)
        changed = bool(moved_arms.any() and np.any(new != self.target))
        self.target = new
        moved = active.any(axis=1)
        self.idle_s = np.where(moved, 0.0, self.idle_s + dt)
        self.idle_ticks = np.where(moved, 0, self.idle_ticks + 1)
        return TickResult(self.target.copy(), tau_hat, error, active, changed, absorbed)
