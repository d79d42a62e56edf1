"""The simulator core: K UR5 arms in one MuJoCo model, torque in, state out. No Zenoh, no clock.

One control tick applies a torque command (saturated at the UR5 limits) and advances
control_period_s / physics_step_s physics steps. Teleports, payload changes and wrenches are
applied between ticks. The reported torque is the applied one plus optional Gaussian sensor noise,
drawn from a counter-based stream per arm (``keyed_normal``): an arm's noise depends on nothing the
other arms do.
"""
from dataclasses import dataclass, field

import mujoco
import numpy as np

from services.sim.attachments import SCENARIOS, attachment_for
from shared.config import require
from shared.ur5 import description
from shared.ur5.dh import DEFAULT_PAYLOAD_COG_M
from shared.ur5.mjcf import Attachment, JointSettings, arm_prefix, build_mjcf, set_payload
from shared.ur5.params import N_JOINTS, Q_UPRIGHT, TORQUE_LIMIT_NM
from shared.ur5.profiles import PROFILE_NAMES, RobotProfile, profile
from shared.ur5.statics import StaticTorque

CLOCK_MODES = ("lockstep", "realtime")
# SimConfig fields that override the robot profile's.
_PROFILE_FIELDS = ("physics_step_s", "control_period_s", "command_latency_s", "armature_kgm2", "viscous_nms_per_rad",
                   "coulomb_nm", "stiction_nm", "stribeck_radps", "torque_gain_error", "torque_offset_nm",
                   "torque_noise_std_nm", "torque_quantum_nm", "torque_filter_hz", "encoder_counts_per_rev")
_U64 = np.uint64


def _mix64(z: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser on uint64 arrays (wrapping arithmetic)."""
    z = (z ^ (z >> _U64(30))) * _U64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> _U64(27))) * _U64(0x94D049BB133111EB)
    return z ^ (z >> _U64(31))


def keyed_normal(seed: int, keys: np.ndarray, counts: np.ndarray, width: int = 6) -> np.ndarray:
    """Standard normal numbers (K, width), a pure function of (seed, key, count, column): counter-
    based, so an arm's noise depends on its own stream (e.g. its posture and the tick of its
    episode) and on nothing else. Box-Muller on two splitmix64 uniforms."""
    with np.errstate(over="ignore"):
        k = np.asarray(keys).astype(np.int64).astype(_U64)[:, None]
        c = np.asarray(counts).astype(np.int64).astype(_U64)[:, None]
        j = np.arange(2 * width, dtype=_U64)[None, :]
        z = (_U64(seed & 0xFFFFFFFFFFFFFFFF) * _U64(0x9E3779B97F4A7C15) + k * _U64(0xD1B54A32D192ED03)
             + c * _U64(0x8CB92BA72F3D8DD7) + j * _U64(0xF1357AEA2E62A9C5))
        z = _mix64(_mix64(z))
    u = ((z >> _U64(11)).astype(np.float64) + 1.0) * (1.0 / 9007199254740992.0)   # (0, 1]
    u1, u2 = u[:, :width], u[:, width:]
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


@dataclass(frozen=True)
class SimConfig:
    SECTION = "sim"
    sampler_id: str = field(default="s0", metadata={"help": "sampler stack id (one key chunk)"})
    arms: int = field(default=1, metadata={"help": "number of arms K simulated in this process"})
    profile: str = field(default="ideal", metadata={"help": f"robot profile: {' | '.join(PROFILE_NAMES)} (shared/ur5/profiles.py); the fields below left empty take its values"})
    physics_step_s: float | None = field(default=None, metadata={"help": "MuJoCo time step [s]"})
    control_period_s: float | None = field(default=None, metadata={"help": "one tick: state out, torque in [s] (0.008: the CB3's 125 Hz)"})
    command_latency_s: float | None = field(default=None, metadata={"help": "a torque command acts this long after its state [s] (whole ticks)"})
    clock_mode: str = field(default="lockstep", metadata={"help": "lockstep | realtime"})
    armature_kgm2: tuple[float, ...] = field(default=(), metadata={"help": "reflected rotor inertia per joint [kg m^2] (1 or 6 values)"})
    viscous_nms_per_rad: tuple[float, ...] = field(default=(), metadata={"help": "viscous joint friction [Nm s/rad]"})
    coulomb_nm: tuple[float, ...] = field(default=(), metadata={"help": "Coulomb (sliding) joint friction [Nm]"})
    stiction_nm: tuple[float, ...] = field(default=(), metadata={"help": "break-away (static) joint friction [Nm]"})
    stribeck_radps: float | None = field(default=None, metadata={"help": "speed over which stiction falls to Coulomb [rad/s]"})
    torque_gain_error: tuple[float, ...] = field(default=(), metadata={"help": "torque sensing: gain error per joint (0.01 = +1 %)"})
    torque_offset_nm: tuple[float, ...] = field(default=(), metadata={"help": "torque sensing: offset per joint [Nm]"})
    torque_noise_std_nm: tuple[float, ...] = field(default=(), metadata={"help": "torque sensing: white noise per tick [Nm]"})
    torque_quantum_nm: tuple[float, ...] = field(default=(), metadata={"help": "torque sensing: current quantisation [Nm] (0: none)"})
    torque_filter_hz: float | None = field(default=None, metadata={"help": "torque sensing: first-order low-pass cut-off [Hz] (0: none)"})
    encoder_counts_per_rev: int | None = field(default=None, metadata={"help": "joint encoder resolution (0: exact positions)"})
    noise_seed: int = field(default=0, metadata={"help": "seed of the sensor noise"})
    payload_kg: float = field(default=0.0, metadata={"help": "initial payload mass of every arm"})
    payload_cog_m: tuple[float, ...] = field(default=tuple(DEFAULT_PAYLOAD_COG_M),
                                             metadata={"help": "initial payload CoG x,y,z in the flange frame"})
    initial_q_rad: tuple[float, ...] = field(default=tuple(Q_UPRIGHT), metadata={"help": "initial posture"})
    lockstep_timeout_s: float = field(default=1.0, metadata={"help": "lockstep: republish state if no torque by then"})
    idle_wait_s: float = field(default=0.001, metadata={"help": "lockstep: a sampler with a job but no posture left to sample waits this long for an assignment before each tick (idle ticks leave the CPU to the machine's other stacks; 0: never waits)"})
    command_timeout_s: float = field(default=0.1, metadata={"help": "realtime: no torque for this long -> hold alarm"})
    command_wait_s: float = field(default=0.05, metadata={"help": "realtime: a tick waits this long past its deadline for the command of its own state before it holds the last one (0: never waits)"})
    stats_period_s: float = field(default=1.0, metadata={"help": "period of the stats message"})
    overload_factor: float = field(default=0.95, metadata={"help": "realtime mode: below this real-time factor over a stats period the stack is overloaded (reported, logged)"})
    realtime_nice: int = field(default=-10, metadata={"help": "realtime mode: nice increment of the process (0: leave)"})
    scenario: str = field(default="", metadata={"help": f"unmodelled attachment on every arm: {', '.join(SCENARIOS) or 'none yet'}"})
    arms_per_model: int = field(default=256, metadata={"help": "the arms are split into MuJoCo models of at most this many, stepped one after the other (bit-identical to one model; a model's compile time grows with the square of its arms)"})
    sampling_queue_depth: int = field(default=0, metadata={"help": "lockstep sampling: assignments queued beyond one per arm (0: as many as arms)"})
    static_query_max_postures: int = field(default=1024, metadata={"help": "static-torque query: most postures answered per query"})
    static_query_queue: int = field(default=8, metadata={"help": "static-torque queries waiting at most (more get an error reply)"})

    def __post_init__(self):
        require(1 <= self.arms <= 4096, f"arms must be in 1..4096, got {self.arms}")
        require(self.profile in PROFILE_NAMES, f"profile must be one of {PROFILE_NAMES}, got {self.profile!r}")
        # Resolve the profile: every field left empty takes the profile's value; the fields then hold
        # what the simulator runs with (a field changed from the profile's makes it "custom-<name>").
        robot = profile(self.profile).with_overrides(**{f: getattr(self, f) for f in _PROFILE_FIELDS})
        object.__setattr__(self, "_robot", robot)
        for f in _PROFILE_FIELDS:
            object.__setattr__(self, f, getattr(robot, f))
        require(self.clock_mode in CLOCK_MODES, f"clock_mode must be one of {CLOCK_MODES}, got {self.clock_mode!r}")
        require(self.payload_kg >= 0, f"payload_kg must be >= 0, got {self.payload_kg}")
        require(len(self.payload_cog_m) == 3, f"payload_cog_m needs 3 values, got {self.payload_cog_m}")
        require(len(self.initial_q_rad) == N_JOINTS, f"initial_q_rad needs 6 values, got {self.initial_q_rad}")
        require(-20 <= self.realtime_nice <= 0, f"realtime_nice must be in -20..0, got {self.realtime_nice}")
        require(0 < self.overload_factor <= 1, f"overload_factor must be in (0, 1], got {self.overload_factor}")
        require(self.scenario == "" or self.scenario in SCENARIOS,
                f"scenario must be one of {sorted(SCENARIOS)} (or empty), got {self.scenario!r}")
        require(0 <= self.idle_wait_s <= 1, f"idle_wait_s must be in [0, 1], got {self.idle_wait_s}")
        require(self.lockstep_timeout_s > 0 and self.command_timeout_s > 0 and self.stats_period_s > 0,
                "timeouts and stats_period_s must be > 0")
        require(0 <= self.command_wait_s < self.command_timeout_s,
                f"command_wait_s must be in [0, command_timeout_s), got {self.command_wait_s}")
        require(self.sampling_queue_depth >= 0, "sampling_queue_depth must be >= 0")
        require(1 <= self.arms_per_model <= 4096, f"arms_per_model must be in 1..4096, got {self.arms_per_model}")
        require(1 <= self.static_query_max_postures <= 4096 and 1 <= self.static_query_queue <= 1024,
                "static_query_max_postures must be in 1..4096 and static_query_queue in 1..1024")

    @property
    def robot(self) -> RobotProfile:
        """The robot profile this simulator runs (the named profile with the overrides)."""
        return self._robot

    def parts(self) -> int:
        """How many MuJoCo models hold the arms (services/sim/parts.py)."""
        return -(-self.arms // self.arms_per_model)

    @property
    def substeps(self) -> int:
        return self._robot.substeps

    @property
    def joints(self) -> JointSettings:
        # Friction is the simulator's own model (see Simulator._friction), not MuJoCo's.
        return JointSettings(0.0, self._robot.armature_kgm2, 0.0)

    def robot_description(self) -> dict:
        """The simulated robot (shared.ur5.description): the arm and how its joints, sensors and
        controller timing behave (the resolved profile; the PID's tuning is not part of the robot)."""
        prof = {k: v for k, v in self._robot.to_json().items() if not k.startswith("pid_")}
        return description.describe(prof)


def build_model(cfg: SimConfig, arms: int | None = None) -> mujoco.MjModel:
    xml = build_mjcf(arms or cfg.arms, cfg.physics_step_s, cfg.joints, cfg.payload_kg, cfg.payload_cog_m,
                     attachment_for(cfg.scenario))
    return mujoco.MjModel.from_xml_string(xml)


class Simulator:
    """K arms stepped together in one model (whatever cfg.arms_per_model says: services/sim/parts.py
    splits). Arrays are (K, 6) float64; rows are arms.

    first_arm: the global index of arm 0 when this model holds a part of a larger set of arms: it
    keys the arms' sensor noise outside sampling episodes."""

    def __init__(self, cfg: SimConfig, first_arm: int = 0):
        self.cfg = cfg
        self.attachment = attachment_for(cfg.scenario)
        self._has_forces = type(self.attachment).joint_forces is not Attachment.joint_forces
        self.model = build_model(cfg)
        self.data = mujoco.MjData(self.model)
        k = cfg.arms
        self.arms = k
        self._payload_body = np.array([self._body(f"{arm_prefix(i)}payload") for i in range(k)])
        self._flange_body = self._payload_body  # the payload body's frame is the flange frame
        self._flange_site = np.array([mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, f"{arm_prefix(i)}flange")
                                      for i in range(k)])
        # Sensor noise streams, one per arm: (key, count). Outside sampling episodes an arm's key is
        # -(arm + 1); an episode makes it its posture id, counted from its start (see keyed_normal).
        self.noise_key = -(np.arange(first_arm, first_arm + k, dtype=np.int64) + 1)
        self.noise_count = np.zeros(k, dtype=np.int64)
        self.tick = 0
        self.teleport_epoch = np.zeros(k)
        self.payload = np.tile(np.r_[cfg.payload_kg, cfg.payload_cog_m], (k, 1))
        self.wrench = np.zeros((k, 6))
        self.applied_tau = np.zeros((k, N_JOINTS))
        self._pushed = np.zeros(0, dtype=int)  # arms with a non-zero wrench
        self.braked = False                     # the brakes hold every arm (see Simulator.brake)
        self._prepared = False  # mj_step1 of the next step already done
        self._status = np.zeros((k, 6))
        self._refresh_status()
        self.data.qpos[:] = np.tile(cfg.initial_q_rad, k)
        self._last_good_q = self.q.copy()
        self._bad_qacc_seen = 0
        self._last_data_time = -1.0     # MuJoCo resets data.time when it resets an unstable step
        self._no_arm = np.zeros(k, bool)
        mujoco.mj_forward(self.model, self.data)
        # A single-arm model of the same settings gives the exact static torque of any posture.
        self._static = self.make_static()
        self.robot = cfg.robot
        self._init_friction(cfg.robot, k)
        self._init_sensing(cfg.robot, k)
        # Command latency: a ring of the last latency_ticks commands per arm.
        self._latency = cfg.robot.latency_ticks
        self._fifo = np.zeros((max(self._latency, 1), k, N_JOINTS))
        self._fifo_at = 0
        self._nominal_static = None     # the plain arm's static torque (entry hold), built on first use

    def close(self) -> None:
        """Nothing to end (the same call as a parted simulator's)."""

    def _init_friction(self, r: RobotProfile, k: int) -> None:
        """Friction (per joint, broadcast over arms) and the work arrays of _apply_friction."""
        self._friction = r.has_friction
        self._b = np.asarray(r.viscous_nms_per_rad)
        self._tc, self._ts = np.asarray(r.coulomb_nm), np.asarray(r.stiction_nm)
        self._unit_rhs = np.tile(np.eye(N_JOINTS), (1, k))       # (6, 6K): E_j, see _apply_friction
        self._minv_work = np.empty_like(self._unit_rhs)
        self._eye = np.broadcast_to(np.eye(N_JOINTS), (k, N_JOINTS, N_JOINTS))
        self._h = r.physics_step_s
        self._sticking = np.zeros((k, N_JOINTS), bool)

    def _init_sensing(self, r: RobotProfile, k: int) -> None:
        """Torque sensing: gain, offset, noise, quantisation, low-pass (state per arm, reset per
        episode); the encoders' resolution."""
        self._gain = 1.0 + np.asarray(r.torque_gain_error)
        self._offset = np.asarray(r.torque_offset_nm)
        self._noise_std = np.asarray(r.torque_noise_std_nm)
        self._quantum = np.asarray(r.torque_quantum_nm)
        self._alpha = 1.0 - np.exp(-2 * np.pi * r.torque_filter_hz * r.control_period_s) if r.torque_filter_hz > 0 else 1.0
        self._filtered = np.zeros((k, N_JOINTS))
        self._filter_fresh = np.ones(k, bool)     # the next sample starts the filter afresh
        self._ideal_sensing = (not np.any(self._gain != 1.0) and not np.any(self._offset) and not np.any(self._noise_std)
                               and not np.any(self._quantum) and self._alpha == 1.0)
        self._encoder_step = 2 * np.pi / r.encoder_counts_per_rev if r.encoder_counts_per_rev else 0.0

    def _body(self, name):
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise KeyError(name)
        return i

    @property
    def sim_time_s(self) -> float:
        return self.tick * self.cfg.control_period_s

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos.reshape(self.arms, N_JOINTS)

    @property
    def qd(self) -> np.ndarray:
        return self.data.qvel.reshape(self.arms, N_JOINTS)

    def measured_tau(self) -> np.ndarray:
        """The torque a UR5 reports, from its motor currents (call once per tick): the applied motor
        torque with the profile's gain error and offset, white noise, quantisation, then a first-order
        low-pass. Friction is on the joint side: what the motor does not carry, the current does not see.
        The ideal profile reports the applied torque exactly."""
        if self._ideal_sensing:
            return self.applied_tau.copy()
        raw = self.applied_tau * self._gain + self._offset
        if np.any(self._noise_std):
            raw = raw + keyed_normal(self.cfg.noise_seed, self.noise_key, self.noise_count) * self._noise_std
            self.noise_count += 1
        q = self._quantum
        if np.any(q):
            raw = np.where(q > 0, np.round(raw / np.where(q > 0, q, 1.0)) * q, raw)
        if self._alpha == 1.0:
            return raw
        y = self._filtered
        y += self._alpha * (raw - y)
        y[self._filter_fresh] = raw[self._filter_fresh]
        self._filter_fresh[:] = False
        return y.copy()

    def measured_q(self) -> np.ndarray:
        """Joint positions as the encoders report them (whole counts; exact without an encoder)."""
        if not self._encoder_step:
            return self.q.copy()
        return np.round(self.q / self._encoder_step) * self._encoder_step

    def status(self) -> np.ndarray:
        """(K, 6): teleport epoch, payload kg, CoG xyz, |force| of the external wrench."""
        return self._status

    def _refresh_status(self) -> None:
        force = np.linalg.norm(self.wrench[:, :3], axis=1)
        self._status = np.column_stack([self.teleport_epoch, self.payload, np.where(self.braked, -1.0, force)])

    def diverged(self) -> np.ndarray:
        """Per arm: the state is no longer finite (or MuJoCo flagged the step unstable)."""
        if self.data.time > self._last_data_time and np.isfinite(self.data.qpos).all() and \
                np.isfinite(self.data.qvel).all():
            self._last_data_time = self.data.time   # the common case, in two calls (every tick)
            return self._no_arm
        self._last_data_time = self.data.time
        finite = np.isfinite(self.q).all(axis=1) & np.isfinite(self.qd).all(axis=1)
        resets = self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
        if resets != self._bad_qacc_seen:  # MuJoCo reset the whole data after an unstable step
            self._bad_qacc_seen = resets
            return np.ones(self.arms, bool)
        return ~finite

    def recover(self, arms_mask) -> None:
        """Put diverged arms back at their last finite posture, at rest."""
        self.q[arms_mask] = self._last_good_q[arms_mask]
        self.qd[arms_mask] = 0.0
        self.data.qacc_warmstart[:] = 0.0
        self._prepared = False
        mujoco.mj_forward(self.model, self.data)

    def prepare(self) -> None:
        """Run the torque-independent first half of the next physics step (mj_step1) ahead of time.

        The service calls this right after publishing a state, so the physics overlaps the
        round trip to the controller; step() then only finishes it. Results are bit-identical
        to mj_step (checked in the tests)."""
        if not self._prepared:
            mujoco.mj_step1(self.model, self.data)
            self._prepared = True

    def step(self, tau: np.ndarray) -> None:
        """One control tick under torque command tau (K, 6), saturated at the UR5 limits."""
        self._last_good_q = self.q.copy()
        if self.braked:
            self.braked = False
            self._refresh_status()
        tau = np.clip(np.reshape(tau, (self.arms, N_JOINTS)), -TORQUE_LIMIT_NM, TORQUE_LIMIT_NM)
        if self._latency:   # the command of latency_ticks ago acts now
            applied = self._fifo[self._fifo_at].copy()
            self._fifo[self._fifo_at] = tau
            self._fifo_at = (self._fifo_at + 1) % self._latency
            tau = applied
        self.applied_tau = tau
        self.data.ctrl[:] = tau.ravel()
        pushed = self._pushed
        for _ in range(self.cfg.substeps):
            if not self._prepared:
                mujoco.mj_step1(self.model, self.data)
            self._prepared = False
            if pushed.size or self._has_forces or self._friction:
                self.data.qfrc_applied[:] = 0.0
                if pushed.size:
                    self._apply_wrenches(pushed)
                if self._has_forces:
                    self._apply_attachment_forces(self.model, self.data, self.arms, self.data.qfrc_applied, 1.0)
                if self._friction:
                    self._apply_friction()
            mujoco.mj_step2(self.model, self.data)
        self.tick += 1

    def _apply_friction(self) -> None:
        """Joint friction for this physics step, added to qfrc_applied (call after mj_step1).

        Viscous friction -b qd, and Coulomb friction with stiction decided per joint for the step,
        exactly for the semi-implicit Euler step MuJoCo takes: with A = M^-1 of each arm (armature
        included) and f the torque of motors, gravity and bias, other applied forces and viscous
        friction, the velocity at the end of the step is v = qd + h A (f + f_c). A joint sticks when
        the friction torque that keeps it at rest is within its break-away torque tau_s; the
        sticking joints' torques f_S solve v_S = 0 given the sliding joints' f_L; a sliding joint
        takes tau_k(|qd|) = tau_c + (tau_s - tau_c) exp(-(qd / v_s)^2) (a Stribeck curve) against its
        motion. The set of sticking joints starts from each joint alone (|f_stop| <= tau_s) and is
        revised once (a joint whose holding torque would exceed tau_s slides), a fixed amount of work.

        Why not MuJoCo's frictionloss: it is a soft constraint of the solver, which solves all arms
        of the model at once, so one arm's result would depend on the others' (and a soft constraint
        creeps under load); this model is computed arm by arm (M is block-diagonal, one 6 x 6 block
        per arm), so every arm's trajectory stays a function of its own state, and a sticking joint
        does not move at all."""
        m, d, k, h = self.model, self.data, self.arms, self._h
        qd = d.qvel.reshape(k, N_JOINTS)
        visc = -self._b * qd
        f = (d.ctrl - d.qfrc_bias + d.qfrc_passive + d.qfrc_applied).reshape(k, N_JOINTS) + visc
        # A = M^-1 per arm: solving M X = E_j, E_j = 1 at joint j of every arm, gives column j of each.
        x = self._minv_work
        mujoco.mj_solveM(m, d, x, self._unit_rhs)
        a = x.reshape(N_JOINTS, k, N_JOINTS).transpose(1, 2, 0)       # (K, 6, 6): a[arm, i, j]
        v_free = qd + h * np.einsum("kij,kj->ki", a, f)
        diag = np.einsum("kii->ki", a)
        stick = np.abs(v_free / (h * diag)) <= self._ts
        t_k = self._tc + (self._ts - self._tc) * np.exp(-np.square(qd / self.robot.stribeck_radps))
        slide = -t_k * np.sign(v_free)
        eye = self._eye
        for _ in range(2):
            fc = np.where(stick, 0.0, slide)
            # Sticking joints: A_SS f_S = -(v_free_S / h + A_SL f_L); identity rows/columns elsewhere.
            rhs = np.where(stick, -(v_free / h + np.einsum("kij,kj->ki", a, fc)), 0.0)
            both = stick[:, :, None] & stick[:, None, :]
            f_s = np.linalg.solve(np.where(both, a, eye), rhs[:, :, None])[:, :, 0]
            over = stick & (np.abs(f_s) > self._ts)
            if not over.any():
                break
            slide = np.where(over, -t_k * np.sign(-f_s), slide)    # it slides the way f_s would hold it
            stick = stick & ~over
        fc = np.where(stick, f_s, slide)
        self._sticking = stick
        d.qfrc_applied += (visc + fc).ravel()

    def _apply_wrenches(self, arms_idx) -> None:
        # The wrench acts at the flange origin (not the payload CoM): mj_applyFT maps it to joint space.
        for i in arms_idx:
            point = self.data.xpos[self._flange_body[i]]
            mujoco.mj_applyFT(self.model, self.data, self.wrench[i, :3], self.wrench[i, 3:], point,
                              int(self._flange_body[i]), self.data.qfrc_applied)

    def _apply_attachment_forces(self, model, data, arms, out, sign) -> None:
        for k in range(arms):
            f = self.attachment.joint_forces(model, data, arm_prefix(k))
            if f is not None:
                out[k * N_JOINTS:(k + 1) * N_JOINTS] += sign * np.asarray(f, dtype=float)

    def teleport(self, q: np.ndarray) -> np.ndarray:
        """Set postures of the arms whose row is finite (qvel = 0); returns the mask of arms moved."""
        q = np.asarray(q, dtype=float).reshape(self.arms, N_JOINTS)
        mask = np.isfinite(q).all(axis=1)
        self.q[mask] = q[mask]
        self.qd[mask] = 0.0
        # Only the moved arms' solver warm start: another arm's next step must not change.
        self.data.qacc_warmstart.reshape(self.arms, N_JOINTS)[mask] = 0.0
        self.teleport_epoch[mask] += 1
        self._filter_fresh[mask] = True
        # No mj_forward here: the next step's mj_step1 computes everything from qpos and qvel (a
        # forward pass of all K arms at every teleport cost as much as a step).
        self._prepared = False
        self._refresh_status()
        return mask

    def set_payload(self, payload: np.ndarray) -> np.ndarray:
        """Rows (mass kg, CoG xyz m); NaN rows are left alone. Returns the mask of arms changed."""
        payload = np.asarray(payload, dtype=float).reshape(self.arms, 4)
        mask = np.isfinite(payload).all(axis=1)
        self._set_payload_rows(np.flatnonzero(mask), payload[mask])
        self._refresh_status()
        return mask

    def _set_payload_rows(self, arms, rows) -> None:
        self._prepared = False
        for i, row in zip(arms, rows):
            set_payload(self.model, int(self._payload_body[i]), row)
        self.payload[arms] = rows

    def start_episodes(self, arms, q_rows, payload_rows, noise_keys, qd_rows=None) -> None:
        """Put arms at postures with payloads, at this tick boundary, moving at qd_rows (default at
        rest), and restart their sensor streams (noise under the given keys, the torque filter) and
        command latency line (sampling episodes, services/sim/sampling.py): nothing of what the arm
        did before carries into the episode. As set_payload and teleport of those rows."""
        arms = np.asarray(arms, dtype=int)
        self._set_payload_rows(arms, np.asarray(payload_rows, dtype=float))
        q, qd = self.q, self.qd
        q[arms] = q_rows
        qd[arms] = 0.0 if qd_rows is None else qd_rows
        self._filter_fresh[arms] = True
        self._fifo[:, arms] = self._entry_command(arms)
        self.data.qacc_warmstart.reshape(self.arms, N_JOINTS)[arms] = 0.0
        self.teleport_epoch[arms] += 1
        self._refresh_status()
        self.noise_key[arms] = noise_keys
        self.noise_count[arms] = 0

    def _entry_command(self, arms) -> np.ndarray | float:
        """What the command latency line holds as an episode starts: nothing, or with the profile's
        PID entry hold the nominal static torque at the posture as the encoders report it (what the
        PID restarts with, services/pid/core.py): the controller that carried the arm in was holding it."""
        if not self.robot.pid_entry_hold or not self._latency:
            return 0.0
        if self._nominal_static is None:
            self._nominal_static = StaticTorque()
        q = self.q[arms]
        if self._encoder_step:
            q = np.round(q / self._encoder_step) * self._encoder_step
        return self._nominal_static(q, self.payload[arms])

    def set_wrench(self, wrench: np.ndarray) -> None:
        self.wrench = np.asarray(wrench, dtype=float).reshape(self.arms, 6).copy()
        self._pushed = np.flatnonzero(np.any(self.wrench != 0, axis=1))
        if not self._pushed.size:
            self.data.qfrc_applied[:] = 0.0
        self._refresh_status()

    def make_static(self) -> StaticTorque:
        """A static-torque model of this simulator's arm (attachment included): one per thread."""
        extra = (lambda m, d: self.attachment.joint_forces(m, d, arm_prefix(0))) if self._has_forces else None
        return StaticTorque(build_mjcf(1, self.cfg.physics_step_s, self.cfg.joints, self.cfg.payload_kg,
                                       self.cfg.payload_cog_m, self.attachment), extra_forces=extra)

    def brake(self) -> None:
        """Safe hold when no command arrives in real time: the brakes lock the joints.

        Time advances, the posture stays, velocity is zero and the motors carry no torque."""
        self.qd[:] = 0.0
        self._prepared = False
        self.applied_tau = np.zeros_like(self.applied_tau)
        self.data.ctrl[:] = 0.0
        self.tick += 1
        if not self.braked:
            self.braked = True  # published in every STATE's status until the next step
            self._refresh_status()

    def static_torque(self, q: np.ndarray, payload: np.ndarray) -> np.ndarray:
        """Exact static torque (qvel = qacc = 0) of postures q (N, 6) with payload rows (N, >=4)."""
        return self._static(q, payload)
