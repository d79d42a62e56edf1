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
from shared.ur5.statics import StaticTorque

CLOCK_MODES = ("lockstep", "realtime")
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
    physics_step_s: float = field(default=0.002, metadata={"help": "MuJoCo time step"})
    control_period_s: float = field(default=0.002, metadata={"help": "one tick: state out, torque in"})
    clock_mode: str = field(default="lockstep", metadata={"help": "lockstep | realtime"})
    damping_nms_per_rad: float = field(default=0.0, metadata={"help": "joint viscous damping"})
    armature_kgm2: float = field(default=0.1, metadata={"help": "reflected rotor inertia per joint"})
    frictionloss_nm: float = field(default=0.0, metadata={"help": "joint dry friction"})
    torque_noise_std_nm: float = field(default=0.0, metadata={"help": "Gaussian torque-sensor noise"})
    noise_seed: int = field(default=0, metadata={"help": "seed of the sensor noise"})
    payload_kg: float = field(default=0.0, metadata={"help": "initial payload mass of every arm"})
    payload_cog_m: tuple[float, ...] = field(default=tuple(DEFAULT_PAYLOAD_COG_M),
                                             metadata={"help": "initial payload CoG x,y,z in the flange frame"})
    initial_q_rad: tuple[float, ...] = field(default=tuple(Q_UPRIGHT), metadata={"help": "initial posture"})
    lockstep_timeout_s: float = field(default=1.0, metadata={"help": "lockstep: republish state if no torque by then"})
    command_timeout_s: float = field(default=0.1, metadata={"help": "realtime: no torque for this long -> hold alarm"})
    stats_period_s: float = field(default=1.0, metadata={"help": "period of the stats message"})
    realtime_nice: int = field(default=-10, metadata={"help": "realtime mode: nice increment of the process (0: leave)"})
    scenario: str = field(default="", metadata={"help": f"unmodelled attachment on every arm: {', '.join(SCENARIOS) or 'none yet'}"})
    sampling_queue_depth: int = field(default=0, metadata={"help": "lockstep sampling: assignments queued beyond one per arm (0: as many as arms)"})
    static_query_max_postures: int = field(default=1024, metadata={"help": "static-torque query: most postures answered per query"})
    static_query_queue: int = field(default=8, metadata={"help": "static-torque queries waiting at most (more get an error reply)"})

    def __post_init__(self):
        require(1 <= self.arms <= 4096, f"arms must be in 1..4096, got {self.arms}")
        require(self.physics_step_s > 0, f"physics_step_s must be > 0, got {self.physics_step_s}")
        ratio = self.control_period_s / self.physics_step_s
        require(ratio >= 1 - 1e-9 and abs(ratio - round(ratio)) < 1e-6,
                f"control_period_s ({self.control_period_s}) must be a whole multiple of physics_step_s "
                f"({self.physics_step_s})")
        require(self.clock_mode in CLOCK_MODES, f"clock_mode must be one of {CLOCK_MODES}, got {self.clock_mode!r}")
        for name in ("damping_nms_per_rad", "armature_kgm2", "frictionloss_nm", "torque_noise_std_nm", "payload_kg"):
            require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        require(len(self.payload_cog_m) == 3, f"payload_cog_m needs 3 values, got {self.payload_cog_m}")
        require(len(self.initial_q_rad) == N_JOINTS, f"initial_q_rad needs 6 values, got {self.initial_q_rad}")
        require(-20 <= self.realtime_nice <= 0, f"realtime_nice must be in -20..0, got {self.realtime_nice}")
        require(self.scenario == "" or self.scenario in SCENARIOS,
                f"scenario must be one of {sorted(SCENARIOS)} (or empty), got {self.scenario!r}")
        require(self.lockstep_timeout_s > 0 and self.command_timeout_s > 0 and self.stats_period_s > 0,
                "timeouts and stats_period_s must be > 0")
        require(self.sampling_queue_depth >= 0, "sampling_queue_depth must be >= 0")
        require(1 <= self.static_query_max_postures <= 4096 and 1 <= self.static_query_queue <= 1024,
                "static_query_max_postures must be in 1..4096 and static_query_queue in 1..1024")

    @property
    def substeps(self) -> int:
        return int(round(self.control_period_s / self.physics_step_s))

    @property
    def joints(self) -> JointSettings:
        return JointSettings(self.damping_nms_per_rad, self.armature_kgm2, self.frictionloss_nm)

    def robot_description(self) -> dict:
        """The simulated robot (shared.ur5.description): the arm and how its joints and sensors behave."""
        return description.describe({
            "name": "ideal",
            "joints": {"damping_nms_per_rad": self.damping_nms_per_rad, "armature_kgm2": self.armature_kgm2,
                       "frictionloss_nm": self.frictionloss_nm},
            "sensing": {"torque_noise_std_nm": self.torque_noise_std_nm},
            "timing": {"physics_step_s": self.physics_step_s, "control_period_s": self.control_period_s},
        })


def build_model(cfg: SimConfig, arms: int | None = None) -> mujoco.MjModel:
    xml = build_mjcf(arms or cfg.arms, cfg.physics_step_s, cfg.joints, cfg.payload_kg, cfg.payload_cog_m,
                     attachment_for(cfg.scenario))
    return mujoco.MjModel.from_xml_string(xml)


class Simulator:
    """K arms stepped together. Arrays are (K, 6) float64; rows are arms."""

    def __init__(self, cfg: SimConfig):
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
        self.noise_key = -(np.arange(k, dtype=np.int64) + 1)
        self.noise_count = np.zeros(k, dtype=np.int64)
        self.tick = 0
        self.teleport_epoch = np.zeros(k)
        self.payload = np.tile(np.r_[cfg.payload_kg, cfg.payload_cog_m], (k, 1))
        self.wrench = np.zeros((k, 6))
        self.applied_tau = np.zeros((k, N_JOINTS))
        self._pushed = np.zeros(0, dtype=int)  # arms with a non-zero wrench
        self.braked = False                     # the brakes hold every arm (see brake())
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
        """The torque a UR5 reports: applied torque plus sensor noise (call once per tick)."""
        if self.cfg.torque_noise_std_nm > 0:
            noise = keyed_normal(self.cfg.noise_seed, self.noise_key, self.noise_count) * self.cfg.torque_noise_std_nm
            self.noise_count += 1
            return self.applied_tau + noise
        return self.applied_tau.copy()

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
        self.applied_tau = tau
        self.data.ctrl[:] = tau.ravel()
        pushed = self._pushed
        for _ in range(self.cfg.substeps):
            if not self._prepared:
                mujoco.mj_step1(self.model, self.data)
            self._prepared = False
            if pushed.size or self._has_forces:
                self.data.qfrc_applied[:] = 0.0
                if pushed.size:
                    self._apply_wrenches(pushed)
                if self._has_forces:
                    self._apply_attachment_forces(self.model, self.data, self.arms, self.data.qfrc_applied, 1.0)
            mujoco.mj_step2(self.model, self.data)
        self.tick += 1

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

    def start_episodes(self, arms, q_rows, payload_rows, noise_keys) -> None:
        """Put arms at postures at rest with payloads, at this tick boundary, and restart their
        sensor-noise streams under the given keys (sampling episodes, services/sim/sampling.py).
        The same as set_payload and teleport of those rows, without the NaN rows of the others."""
        arms = np.asarray(arms, dtype=int)
        self._set_payload_rows(arms, np.asarray(payload_rows, dtype=float))
        q, qd = self.q, self.qd
        q[arms] = q_rows
        qd[arms] = 0.0
        self.data.qacc_warmstart.reshape(self.arms, N_JOINTS)[arms] = 0.0
        self.teleport_epoch[arms] += 1
        self._refresh_status()
        self.noise_key[arms] = noise_keys
        self.noise_count[arms] = 0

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

    def static_torque(self, q: np.ndarray, payload: np.ndarray) -> np.ndarray:
        """Exact static torque (qvel = qacc = 0) of postures q (N, 6) with payload rows (N, >=4)."""
        return self._static(q, payload)


def brake(sim: Simulator) -> None:
    """Safe hold when no command arrives in real time: the brakes lock the joints.

    Time advances, the posture stays, velocity is zero and the motors carry no torque."""
    sim.qd[:] = 0.0
    sim._prepared = False
    sim.applied_tau = np.zeros_like(sim.applied_tau)
    sim.data.ctrl[:] = 0.0
    sim.tick += 1
    if not sim.braked:
        sim.braked = True  # published in every STATE's status until the next step
        sim._refresh_status()
