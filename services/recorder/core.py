"""The recorder's core, pure: decoded messages in, batched column buffers out, flushed to a Sink.

No Zenoh, no Rerun, no clock. The wiring (services/recorder/main.py) hands it raw payloads with the
port they came from; the core validates them with the codec, appends each message as one row per
arm to a numpy buffer per (sampler, signal), and on flush() writes every buffer as columns
(one call per entity) to a Sink. 3D body poses are computed with MuJoCo forward kinematics of the
sampler's K-arm model, decimated to pose_rate_hz of simulator time; scalars stay at full rate.

Extension point: SIGNALS maps a key builder + codec kind to entity leaves. An interaction signal
(predicted torque, error, threshold, update active) is one more Signal entry (see docs/observability.md).

Valid-but-extreme input (the codec allows any uint64 seq and any finite time): Rerun's timelines are
int64 (``seq``) and int64 nanoseconds (``sim_time``), so a message whose seq exceeds 2^63 - 1, or a
per-tick message whose simulator time lies outside 0..MAX_SIM_TIME_S, is rejected and counted (no
simulator of this system gets there). Stats JSON: only fields named like counters (STATS_NAME) with
values a float holds are logged, at most MAX_STATS_FIELDS per message.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from typing import Callable, Protocol

import mujoco
import numpy as np

from shared import codec, keys
from shared.codec import STATUS_COG, STATUS_EPOCH, STATUS_PAYLOAD, STATUS_PAYLOAD_KG, CodecError, Kind
from shared.config import require
from services.recorder.entities import (
    GLOBAL_EVENTS, body_path, events_path, signal_path, stats_path, world_path, wrench_arrow_path,
)
from shared.ur5.mjcf import DISPLAY_ARM_SPACING_M, arm_prefix, build_mjcf

SAMPLER_SPACING_M = 2.0   # samplers' 3D worlds are offset along x so that they do not overlap
MAX_SEQ = 2 ** 63 - 1     # Rerun's sequence timeline is int64
MAX_SIM_TIME_S = 1e9      # ~32 years; Rerun's duration timeline is int64 ns (overflows at 9.2e9 s)
MAX_ARROW_N = 1e6         # the drawn force arrow is clipped here (float32 in Rerun)
MAX_STATS_FIELDS = 256
STATS_NAME = re.compile(r"^[A-Za-z0-9_]{1,64}$")


# --- configuration ------------------------------------------------------------------------------
@dataclass(frozen=True)
class RecorderConfig:
    SECTION = "recorder"
    sampler_ids: tuple[str, ...] = field(default=(), metadata={
        "help": "samplers to record, comma-separated ('' = every sampler whose sim announces itself)"})
    flush_period_s: float = field(default=0.25, metadata={"help": "wall time between flushes to Rerun"})
    max_rows_per_flush: int = field(default=2048, metadata={"help": "flush a buffer early at this many rows"})
    pose_rate_hz: float = field(default=30.0, metadata={"help": "3D pose rate in simulator time (0 = no 3D)"})
    pose_max_arms: int = field(default=64, metadata={"help": "3D poses for the first N arms of a sampler"})
    arrow_scale_m_per_n: float = field(default=0.01, metadata={"help": "length of the wrench arrow per newton"})
    target_event_tol_rad: float = field(default=1e-3, metadata={"help": "a target change above this is an event"})
    blueprint_sampler_id: str = field(default="s0", metadata={"help": "sampler of the blueprint's joint grid"})
    blueprint_arm: int = field(default=0, metadata={"help": "arm of the blueprint's joint grid"})
    drain_quiet_s: float = field(default=0.2, metadata={"help": "at stop, drain until quiet this long (max 2 s)"})
    max_samplers: int = field(default=64, metadata={"help": "samplers recorded at most (more announced ones are refused, counted)"})

    def __post_init__(self):
        for sid in self.sampler_ids:
            keys.check_id(sid)
        require(self.flush_period_s > 0, f"flush_period_s must be > 0, got {self.flush_period_s}")
        require(self.max_rows_per_flush >= 1, "max_rows_per_flush must be >= 1")
        require(self.pose_rate_hz >= 0, f"pose_rate_hz must be >= 0, got {self.pose_rate_hz}")
        require(self.pose_max_arms >= 0, "pose_max_arms must be >= 0")
        require(self.arrow_scale_m_per_n >= 0, "arrow_scale_m_per_n must be >= 0")
        require(self.blueprint_arm >= 0, "blueprint_arm must be >= 0")
        require(self.drain_quiet_s >= 0, "drain_quiet_s must be >= 0")
        require(1 <= self.max_samplers <= 4096, f"max_samplers must be in 1..4096, got {self.max_samplers}")


# --- what is recorded ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Signal:
    """One subscribed port: key builder, codec kind, and which fields go to which entity leaves.

    clock: "message" uses the message's own sim time and seq (per-tick signals); "sampler" stamps
    the row with the sampler's newest STATE time (commands carry sim time 0) and no seq.
    events: optional hook (recorder, sampler, message) -> None that logs events.
    """
    port: str
    key_fn: Callable[[str], str]
    kind: Kind
    leaves: tuple[tuple[str, str], ...]   # (codec field, entity leaf)
    clock: str = "message"
    events: Callable | None = None
    mirror: tuple[str, ...] = ()          # leaves also logged negated as <leaf>_lo (a +- band)


def _state_events(rec: "RecorderCore", s: "SamplerLog", msg: codec.Message) -> None:
    status = msg["status"]
    if s.last_status is not None:
        epoch_changed = np.flatnonzero(status[:, STATUS_EPOCH] != s.last_status[:, STATUS_EPOCH])
        for k in epoch_changed:
            rec.event(s, msg.sim_time_s, f"arm {k}: teleported (epoch {int(status[k, STATUS_EPOCH])})")
        for k in np.flatnonzero(np.any(status[:, STATUS_PAYLOAD] != s.last_status[:, STATUS_PAYLOAD], axis=1)):
            cog = status[k, STATUS_COG]
            rec.event(s, msg.sim_time_s, f"arm {k}: payload now {status[k, STATUS_PAYLOAD_KG]:.3f} kg, "
                                         f"CoG ({cog[0]:.3f}, {cog[1]:.3f}, {cog[2]:.3f}) m")
    s.last_status = status.copy()


def _target_events(rec: "RecorderCore", s: "SamplerLog", msg: codec.Message) -> None:
    q = msg["q"]
    prev = s.last_target if s.last_target is not None else np.full_like(q, np.nan)
    held = np.isnan(q).all(axis=1)
    moved = ~held & ~(np.abs(np.nan_to_num(q - prev, nan=np.inf)) <= rec.cfg.target_event_tol_rad).all(axis=1)
    for k in np.flatnonzero(moved):
        rec.event(s, s.last_time_s, f"arm {k}: posture target " + ", ".join(f"{v:.3f}" for v in q[k]) + " rad")
    s.last_target = np.where(held[:, None], prev, q)


def _payload_events(rec: "RecorderCore", s: "SamplerLog", msg: codec.Message) -> None:
    for k in np.flatnonzero(~np.isnan(msg["payload"]).all(axis=1)):
        m, *cog = msg["payload"][k]
        rec.event(s, s.last_time_s, f"arm {k}: payload command {m:.3f} kg at ({cog[0]:.3f}, {cog[1]:.3f}, {cog[2]:.3f}) m")


def _interaction_events(rec: "RecorderCore", s: "SamplerLog", msg: codec.Message) -> None:
    active = msg["active"].any(axis=1)
    est = msg["info"][:, codec.INFO_PAYLOAD_ESTIMATE]
    prev = s.extra.get("interaction")
    if prev is not None:
        for k in np.flatnonzero(active != prev[0]):
            rec.event(s, msg.sim_time_s, f"arm {k}: posture update {'active' if active[k] else 'ended'}")
        for k in np.flatnonzero((est != prev[1]) & (est >= 0)):
            rec.event(s, msg.sim_time_s, f"arm {k}: payload estimate {est[k]:.3f} kg")
    s.extra["interaction"] = (active.copy(), est.copy())


SIGNALS: tuple[Signal, ...] = (
    Signal("state", keys.sim_state, Kind.STATE,
           (("q", "q"), ("qd", "qd"), ("tau", "tau_meas"), ("status", "status")), "message", _state_events),
    Signal("torque", keys.pid_torque, Kind.TORQUE, (("tau", "tau_cmd"),)),
    Signal("target", keys.pid_target, Kind.TARGET, (("q", "target"),), "sampler", _target_events),
    Signal("wrench", keys.sim_wrench, Kind.WRENCH, (("wrench", "wrench"),), "sampler"),
    Signal("payload", keys.sim_payload, Kind.PAYLOAD, (("payload", "payload_cmd"),), "sampler", _payload_events),
    Signal("interaction", keys.interaction_status, Kind.INTERACTION,
           (("tau_hat", "tau_pred"), ("error", "error"), ("threshold", "threshold"), ("active", "update_active"),
            ("target", "interaction_target"), ("info", "interaction_info")), "message", _interaction_events,
           mirror=("threshold",)),
)
# JSON stats ports: (port, key builder, service name).
STATS = (("sim_stats", keys.sim_stats, "sim"), ("pid_stats", keys.pid_stats, "pid"),
         ("interaction_stats", keys.interaction_stats, "interaction"))
# Counters of the stats whose growth is a fault worth an event (warn).
FAULT_COUNTERS = ("brake_events", "missed_deadlines", "late_commands", "stale_events", "stale_torque",
                  "rejected_total")


def _number(v) -> float | None:
    """A JSON value as a finite float, or None (booleans, strings, huge integers, NaN, inf)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        x = float(v)
    except OverflowError:
        return None
    return x if math.isfinite(x) else None


ROBOT_PORT = "robot"      # the simulator's robot description (a query answer, not a stream)
PAYLOAD_ESTIMATE_PORT = "payload_estimate"   # the interaction service's payload estimate (JSON)
# Per arm of a payload-estimate message: JSON field -> scalar leaf under /<sid>/arm<k>/payload_estimate/.
PAYLOAD_ESTIMATE_FIELDS = (("mass_kg", "mass_kg"), ("mass_std_kg", "mass_std_kg"), ("in_use_mass_kg", "in_use_mass_kg"),
                           ("postures", "postures"), ("confident", "confident"), ("in_use", "in_use"))
PAYLOAD_ESTIMATE_VECTORS = (("cog_m", "cog"), ("cog_std_m", "cog_std"))
MAX_ESTIMATE_ARMS = 4096


class Sink(Protocol):
    def scalars(self, path: str, times_s, seqs, values) -> None: ...
    def transforms(self, path: str, times_s, translations, quats_xyzw) -> None: ...
    def arrows(self, path: str, times_s, origins, vectors) -> None: ...
    def event(self, path: str, time_s: float, text: str, level: str = "info") -> None: ...
    def static_transform(self, path: str, translation, quat_xyzw) -> None: ...
    def geometry(self, path: str, geom) -> None: ...
    def document(self, path: str, text: str) -> None: ...


# --- buffers ------------------------------------------------------------------------------------
class RowBuffer:
    """Rows of (time, seq, K x W block), in a growing preallocated numpy array."""

    def __init__(self, arms: int, width: int, capacity: int = 256):
        self.arms, self.width = arms, width
        self.t = np.empty(capacity)
        self.seq = np.empty(capacity, dtype=np.int64)
        self.data = np.empty((capacity, arms, width))
        self.n = 0
        self.widths = [width]

    def append(self, t: float, seq: int, block: np.ndarray) -> None:
        if self.n == len(self.t):
            cap = 2 * len(self.t)
            self.t = np.resize(self.t, cap)
            self.seq = np.resize(self.seq, cap)
            data = np.empty((cap, self.arms, self.width))
            data[:self.n] = self.data[:self.n]
            self.data = data
        self.t[self.n], self.seq[self.n] = t, seq
        self.data[self.n] = block
        self.n += 1

    def take(self):
        n, self.n = self.n, 0
        return self.t[:n].copy(), self.seq[:n].copy(), self.data[:n].copy()


@dataclass(frozen=True)
class GeomSpec:
    shape: str          # capsule | cylinder | sphere | box
    size: tuple         # MuJoCo geom_size: radius, half-length, ...
    pos: tuple          # in the body frame [m]
    quat_xyzw: tuple
    rgba: tuple


def _xyzw(wxyz) -> np.ndarray:
    w = np.asarray(wxyz)
    return np.concatenate([w[..., 1:], w[..., :1]], axis=-1)


_SHAPES = {int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule", int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
           int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere", int(mujoco.mjtGeom.mjGEOM_BOX): "box"}


class PoseModel:
    """Forward kinematics of a sampler's K-arm model (our MJCF): body poses from q."""

    def __init__(self, arms: int, max_arms: int):
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(arms, arm_spacing_m=DISPLAY_ARM_SPACING_M))
        self.data = mujoco.MjData(self.model)
        m = self.model
        shown = min(arms, max_arms)
        self.qadr = np.array([[m.jnt_qposadr[m.joint(f"{arm_prefix(k)}joint{i}").id] for i in range(1, 7)]
                              for k in range(arms)])
        self.flange = np.array([m.body(f"{arm_prefix(k)}payload").id for k in range(shown)])
        # Bodies with geometry, of the shown arms: static (the bases) and moving (links, payload).
        self.geoms: dict[str, list[GeomSpec]] = {}
        for g in range(m.ngeom):
            b = m.geom_bodyid[g]
            name = m.body(b).name
            if b == 0 or _SHAPES.get(int(m.geom_type[g])) is None or not self._shown(name, shown):
                continue
            self.geoms.setdefault(name, []).append(GeomSpec(
                _SHAPES[int(m.geom_type[g])], tuple(m.geom_size[g]), tuple(m.geom_pos[g]),
                tuple(_xyzw(m.geom_quat[g])), tuple(m.geom_rgba[g])))
        names = list(self.geoms)
        self.body_names = names
        self.body_ids = np.array([m.body(n).id for n in names], dtype=int)
        self.moving = np.array([m.body_jntnum[i] > 0 or m.body_parentid[i] != 0 for i in self.body_ids])
        mujoco.mj_kinematics(m, self.data)

    @staticmethod
    def _shown(body: str, shown: int) -> bool:
        return body.startswith("a") and body[1:].split("_", 1)[0].isdigit() and int(body[1:].split("_", 1)[0]) < shown

    def poses(self, q: np.ndarray):
        """(B, 3) positions, (B, 4) xyzw quaternions of body_ids, (A, 3) flange positions."""
        self.data.qpos[self.qadr.ravel()] = np.ravel(q)
        mujoco.mj_kinematics(self.model, self.data)
        return (self.data.xpos[self.body_ids].copy(), _xyzw(self.data.xquat[self.body_ids]),
                self.data.xpos[self.flange].copy())


@dataclass
class SamplerLog:
    sid: str
    index: int
    arms: int | None = None
    buffers: dict = field(default_factory=dict)   # port -> RowBuffer
    rows: dict = field(default_factory=dict)      # port -> rows flushed so far
    last_time_s: float = 0.0
    last_status: np.ndarray | None = None
    last_target: np.ndarray | None = None
    wrench: np.ndarray | None = None              # (K, 6), newest commanded
    pose_model: PoseModel | None = None
    next_pose_t: float = -math.inf
    pose_t: list = field(default_factory=list)
    pose_xyz: list = field(default_factory=list)
    pose_quat: list = field(default_factory=list)
    arrow_origin: list = field(default_factory=list)
    arrow_vec: list = field(default_factory=list)
    robot_hash: object = None                     # the robot description recorded (its hash)
    stats_prev: dict = field(default_factory=dict)   # service -> previous stats
    extra: dict = field(default_factory=dict)        # state of Signal.events hooks


class RecorderCore:
    """Turns raw payloads into batched rows; flush() writes them to the sink."""

    def __init__(self, cfg: RecorderConfig, sink: Sink, rejections, signals=SIGNALS):
        self.cfg, self.sink, self.rejections = cfg, sink, rejections
        self.signals = {s.port: s for s in signals}
        self.samplers: dict[str, SamplerLog] = {}
        self.received = 0

    # --- input ----------------------------------------------------------------------------------
    def sampler(self, sid: str) -> SamplerLog:
        s = self.samplers.get(sid)
        if s is None:
            s = self.samplers[sid] = SamplerLog(sid, len(self.samplers))
        return s

    def handle(self, sid: str, port: str, raw: bytes) -> bool:
        """One raw payload from a port of a sampler; False (and counted) when rejected."""
        self.received += 1
        if port in self.signals:
            return self._handle_signal(self.sampler(sid), self.signals[port], raw)
        if port == ROBOT_PORT:
            return self._handle_robot(self.sampler(sid), raw)
        if port == PAYLOAD_ESTIMATE_PORT:
            return self._handle_payload_estimate(self.sampler(sid), raw)
        for stats_port, _fn, service in STATS:
            if port == stats_port:
                return self._handle_stats(self.sampler(sid), service, port, raw)
        raise KeyError(f"unknown port {port!r}")

    def _handle_robot(self, s: SamplerLog, raw: bytes) -> bool:
        """The simulator's robot description (its answer to keys.sim_robot): recorded once as a
        static document /<sid>/robot (the JSON), and an event naming the profile."""
        try:
            robot = json.loads(bytes(raw).decode())
            if not isinstance(robot, dict) or "arm_hash" not in robot or not isinstance(robot.get("profile"), (dict, type(None))):
                raise ValueError("not a robot description")
            name = str((robot.get("profile") or {}).get("name", "none"))[:64]
        except (ValueError, RecursionError, UnicodeDecodeError) as e:
            self.rejections.reject(f"{s.sid}/{ROBOT_PORT}", e)
            return False
        if s.robot_hash == robot.get("hash"):
            return True
        s.robot_hash = robot.get("hash")
        self.sink.document(f"/{s.sid}/robot", json.dumps(robot, indent=1, sort_keys=True))
        self.sink.event(f"/{s.sid}/events", s.last_time_s, f"robot profile {name} (robot {str(robot.get('hash'))[:12]})")
        return True

    def _handle_payload_estimate(self, s: SamplerLog, raw: bytes) -> bool:
        """The interaction service's payload estimate (keys.interaction_payload, docs/protocol.md): per
        arm mass, CoG and their std, postures used, confident / in use, as scalars on the simulator's
        time of the message; an event when an arm's payload in use switches."""
        try:
            msg = json.loads(bytes(raw).decode())
            if not isinstance(msg, dict) or not isinstance(msg.get("arms"), list):
                raise ValueError("payload estimate JSON needs an 'arms' list")
            t = _number(msg.get("sim_time_s"))
            if t is None or not 0.0 <= t <= MAX_SIM_TIME_S:
                raise ValueError(f"sim_time_s {msg.get('sim_time_s')!r} is no simulator time")
            rows = msg["arms"][:MAX_ESTIMATE_ARMS]
        except (ValueError, UnicodeDecodeError, RecursionError) as e:
            self.rejections.reject(f"{s.sid}/{PAYLOAD_ESTIMATE_PORT}", e)
            return False
        switched = s.extra.setdefault("payload_switches", {})
        for row in rows:
            if not isinstance(row, dict) or isinstance(row.get("arm"), bool) or not isinstance(row.get("arm"), int) \
                    or not 0 <= row["arm"] < MAX_ESTIMATE_ARMS:
                continue
            k = row["arm"]
            base = signal_path(s.sid, k, "payload_estimate")
            for name, leaf in PAYLOAD_ESTIMATE_FIELDS:
                x = _number(row.get(name)) if not isinstance(row.get(name), bool) else float(row[name])
                if x is not None:
                    self.sink.scalars(f"{base}/{leaf}", [t], None, [[x]])
            for name, leaf in PAYLOAD_ESTIMATE_VECTORS:
                v = row.get(name)
                if isinstance(v, list) and len(v) == 3 and all(_number(c) is not None for c in v):
                    for axis, c in zip("xyz", v):
                        self.sink.scalars(f"{base}/{leaf}_{axis}_m", [t], None, [[float(c)]])
            n = _number(row.get("switches"))
            if n is not None and n > switched.get(k, 0):
                mass = _number(row.get("in_use_mass_kg"))
                self.event(s, t, f"arm {k}: payload in use switched to the estimate"
                                 + (f" ({mass:.3f} kg)" if mass is not None else ""))
                switched[k] = n
        s.last_time_s = max(s.last_time_s, t)
        return True

    def _handle_signal(self, s: SamplerLog, sig: Signal, raw: bytes) -> bool:
        try:
            msg = codec.decode(raw, sig.kind, s.arms)
            if msg.seq > MAX_SEQ:
                raise CodecError(f"seq {msg.seq} beyond 2^63 - 1: no tick of this system (Rerun's timeline is int64)")
            if sig.clock == "message" and not 0.0 <= msg.sim_time_s <= MAX_SIM_TIME_S:
                raise CodecError(f"simulator time {msg.sim_time_s:g} s outside 0..{MAX_SIM_TIME_S:g} s")
        except CodecError as e:
            self.rejections.reject(f"{s.sid}/{sig.port}", e)
            return False
        if s.arms is None:
            s.arms = msg.arms
        buf = s.buffers.get(sig.port)
        if buf is None:
            widths = [msg[f].shape[1] for f, _ in sig.leaves]
            buf = s.buffers[sig.port] = RowBuffer(msg.arms, sum(widths))
            buf.widths = widths
        block = msg[sig.leaves[0][0]] if len(sig.leaves) == 1 else np.concatenate([msg[f] for f, _ in sig.leaves], axis=1)
        if sig.clock == "message":
            t, seq = msg.sim_time_s, msg.seq
            s.last_time_s = max(s.last_time_s, t)
        else:
            t, seq = s.last_time_s, msg.seq
        buf.append(t, seq, block)
        if sig.events is not None:
            sig.events(self, s, msg)
        if sig.port == "wrench":
            s.wrench = msg["wrench"].copy()
        if sig.kind == Kind.STATE:
            self._maybe_pose(s, msg)
        if buf.n >= self.cfg.max_rows_per_flush:
            self._flush_buffer(s, sig, buf)
        return True

    def _maybe_pose(self, s: SamplerLog, msg: codec.Message) -> None:
        if self.cfg.pose_rate_hz <= 0 or self.cfg.pose_max_arms == 0 or msg.sim_time_s < s.next_pose_t:
            return
        s.next_pose_t = msg.sim_time_s + 1.0 / self.cfg.pose_rate_hz
        if s.pose_model is None:
            s.pose_model = PoseModel(msg.arms, self.cfg.pose_max_arms)
            self._log_geometry(s)
        xyz, quat, flange = s.pose_model.poses(msg["q"])
        s.pose_t.append(msg.sim_time_s)
        s.pose_xyz.append(xyz)
        s.pose_quat.append(quat)
        shown = len(flange)
        force = np.zeros((shown, 3)) if s.wrench is None else np.clip(s.wrench[:shown, :3], -MAX_ARROW_N, MAX_ARROW_N)
        s.arrow_origin.append(flange)
        s.arrow_vec.append(force * self.cfg.arrow_scale_m_per_n)

    def _log_geometry(self, s: SamplerLog) -> None:
        pm = s.pose_model
        self.sink.static_transform(world_path(s.sid), (-SAMPLER_SPACING_M * s.index, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        xyz, quat, _ = pm.poses(np.zeros((s.arms, 6)))
        for b, name in enumerate(pm.body_names):
            if not pm.moving[b]:
                self.sink.static_transform(body_path(s.sid, name), xyz[b], quat[b])
            for j, g in enumerate(pm.geoms[name]):
                self.sink.geometry(f"{body_path(s.sid, name)}/g{j}", g)

    def _handle_stats(self, s: SamplerLog, service: str, port: str, raw: bytes) -> bool:
        try:
            stats = json.loads(bytes(raw).decode())
            if not isinstance(stats, dict):
                raise ValueError("stats JSON is not an object")
        except (ValueError, UnicodeDecodeError, RecursionError) as e:   # RecursionError: absurdly nested
            self.rejections.reject(f"{s.sid}/{port}", e)
            return False
        t = s.last_time_s
        numbers = {name: x for name, v in stats.items() if STATS_NAME.match(str(name)) and (x := _number(v)) is not None}
        for name, x in sorted(numbers.items())[:MAX_STATS_FIELDS]:
            self.sink.scalars(stats_path(s.sid, service, name), [t], None, [[x]])
        prev = s.stats_prev.get(service, {})
        for name in FAULT_COUNTERS:
            new, old = numbers.get(name), _number(prev.get(name, 0))
            if new is not None and old is not None and new > old:
                self.event(s, t, f"{service}: {name} {old:g} -> {new:g}", "warn")
        if stats.get("braked") is True and prev.get("braked") is not True:
            self.event(s, t, f"{service}: brakes hold the arms (no torque command)", "error")
        if stats.get("stale") is True and prev.get("stale") is not True:
            self.event(s, t, f"{service}: state stream stale", "warn")
        s.stats_prev[service] = {k: stats.get(k) for k in (*FAULT_COUNTERS, "braked", "stale")}
        return True

    def liveliness(self, key: str, alive: bool) -> str | None:
        """A liveliness PUT/DELETE of a service token; returns the sampler id (None if not ours)."""
        try:
            sid = keys.sampler_of(key)
        except ValueError:
            return None
        service = str(key).rsplit("/", 1)[-1]
        s = self.samplers.get(sid)
        t = s.last_time_s if s else 0.0
        level = "info" if alive else "warn"
        text = f"{sid}: {service} {'joined' if alive else 'lost'}"
        self.sink.event(GLOBAL_EVENTS, t, text, level)
        if s is not None:
            self.event(s, t, text, level)
        return sid

    def event(self, s: SamplerLog, time_s: float, text: str, level: str = "info") -> None:
        self.sink.event(events_path(s.sid), time_s, text, level)

    # --- output ---------------------------------------------------------------------------------
    def _flush_buffer(self, s: SamplerLog, sig: Signal, buf: RowBuffer) -> None:
        if buf.n == 0:
            return
        t, seq, data = buf.take()
        seqs = seq if sig.clock == "message" else None
        for k in range(buf.arms):
            c0 = 0
            for (_f, leaf), w in zip(sig.leaves, buf.widths):
                self.sink.scalars(signal_path(s.sid, k, leaf), t, seqs, data[:, k, c0:c0 + w])
                if leaf in sig.mirror:
                    self.sink.scalars(signal_path(s.sid, k, leaf + "_lo"), t, seqs, -data[:, k, c0:c0 + w])
                c0 += w
        s.rows[sig.port] = s.rows.get(sig.port, 0) + len(t)

    def flush(self) -> None:
        for s in self.samplers.values():
            for port, buf in s.buffers.items():
                self._flush_buffer(s, self.signals[port], buf)
            if s.pose_t:
                t = np.array(s.pose_t)
                xyz, quat = np.stack(s.pose_xyz), np.stack(s.pose_quat)
                pm = s.pose_model
                for b in np.flatnonzero(pm.moving):
                    self.sink.transforms(body_path(s.sid, pm.body_names[b]), t, xyz[:, b], quat[:, b])
                self.sink.arrows(wrench_arrow_path(s.sid), t, np.stack(s.arrow_origin), np.stack(s.arrow_vec))
                s.rows["pose"] = s.rows.get("pose", 0) + len(t)
                s.pose_t, s.pose_xyz, s.pose_quat, s.arrow_origin, s.arrow_vec = [], [], [], [], []

    def stats(self) -> dict:
        return dict(received=self.received, rejected=dict(self.rejections.counts), rejected_total=self.rejections.total,
                    samplers={sid: dict(arms=s.arms, rows=dict(s.rows)) for sid, s in self.samplers.items()})
