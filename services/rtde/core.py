"""The RTDE endpoint's logic, pure: a UR controller's side of RTDE and of the Dashboard server for one
simulated arm (no sockets, no Zenoh, no clock).

- ``Snapshot``: one tick of the arm (our STATE row, the PID's target and command) and the RTDE
  output fields computed from it on demand (forward kinematics, the current-based TCP wrench).
- ``OUTPUTS``: every output field the endpoint serves, with UR's name and type; ``INPUTS``: the
  input fields a client may set (registers). Anything else is ``NOT_FOUND``, as on a controller.
- ``Controller``: what all connections share (the version, the input registers and who claimed
  them, the output registers, the modes the Dashboard server changes).
- ``RtdeSession``: one client connection; ``handle`` answers a package, ``due`` gives the data
  packages of a tick.
- ``dashboard_reply``: one Dashboard server command line and its answer.
"""
from __future__ import annotations

import functools
import struct
from dataclasses import dataclass, field

import numpy as np

from services.rtde.protocol import Cmd, ProtocolError, flatten, package, struct_of, unflatten
from shared.ur5 import dh
from shared.ur5.params import N_JOINTS

# Controller versions the endpoint reports (major, minor, bugfix, build): an e-Series controller for
# the 500 Hz profiles, a CB3 one for the 125 Hz profile.
E_SERIES_VERSION = (5, 23, 0, 0)
CB3_VERSION = (3, 15, 8, 0)
MAX_FREQUENCY_HZ = {5: 500.0, 3: 125.0}

# UR's enumerations (RTDE guide).
ROBOT_MODE = {"NO_CONTROLLER": -1, "DISCONNECTED": 0, "CONFIRM_SAFETY": 1, "BOOTING": 2, "POWER_OFF": 3,
              "POWER_ON": 4, "IDLE": 5, "BACKDRIVE": 6, "RUNNING": 7, "UPDATING_FIRMWARE": 8}
SAFETY_MODE = {"NORMAL": 1, "REDUCED": 2, "PROTECTIVE_STOP": 3, "RECOVERY": 4, "SAFEGUARD_STOP": 5,
               "SYSTEM_EMERGENCY_STOP": 6, "ROBOT_EMERGENCY_STOP": 7, "VIOLATION": 8, "FAULT": 9}
JOINT_RUNNING, JOINT_IDLE, JOINT_POWER_OFF = 253, 255, 239
RUNTIME_STOPPED, RUNTIME_PLAYING, RUNTIME_PAUSED = 1, 2, 4
# robot_status_bits: power on, program running, teach button pressed, power button pressed.
STATUS_POWER_ON, STATUS_PROGRAM_RUNNING = 1, 2
# safety_status_bits: bit 0 normal mode.
SAFETY_NORMAL_BIT = 1

REGISTERS = 48            # input/output int and double registers 0..47 (24..47: the upper range)
GRAVITY_MPS2 = 9.82       # what a UR's accelerometer reads at rest (its published g)


@dataclass(frozen=True)
class ArmTick:
    """One tick of the arm the endpoint serves: our STATE row and what the PID was told and did."""
    seq: int
    sim_time_s: float
    q: np.ndarray             # rad
    qd: np.ndarray            # rad/s
    tau: np.ndarray           # measured joint torque [Nm] (the ur5 profiles: current-based, with their errors)
    target_q: np.ndarray      # the PID's target [rad]
    command_nm: np.ndarray    # the PID's last torque command [Nm]
    braked: bool              # the simulator's brakes hold the arm (no torque command in real time)


class Snapshot:
    """The output fields of one tick; what takes work (kinematics, statics) is computed once, when a
    recipe asks for it."""

    def __init__(self, tick: ArmTick, controller: "Controller", qd_before: np.ndarray | None, period_s: float):
        self.t, self.c = tick, controller
        self._qd_before, self._period_s = qd_before, period_s

    @functools.cached_property
    def frames(self):
        return dh.forward_frames(self.t.q)

    @functools.cached_property
    def jacobian(self) -> np.ndarray:
        """The flange's geometric Jacobian in the base frame (6, 6): linear rows, then angular."""
        f = self.frames
        return np.vstack([dh.flange_jacobian(self.t.q, f), f[:N_JOINTS, :3, 2].T])

    @functools.cached_property
    def gravity_nm(self) -> np.ndarray:
        """The controller's own model of the torque gravity asks at q, with the payload it was told."""
        return dh.static_torque(self.t.q, self.c.payload_kg, self.c.payload_cog_m, self.frames)

    @functools.cached_property
    def tcp_wrench(self) -> np.ndarray:
        """The external wrench at the TCP in the base frame (F [N], M [Nm]), as a controller without a
        force sensor estimates it: the joint torques its gravity model does not explain, through the
        Jacobian's transpose (least squares near a singularity)."""
        return self.raw_wrench - self.c.wrench_offset

    @functools.cached_property
    def raw_wrench(self) -> np.ndarray:
        residual = self.gravity_nm - self.t.tau   # what the arm's joints hold against from outside
        return np.linalg.lstsq(self.jacobian.T, residual, rcond=1e-6)[0]

    @functools.cached_property
    def actual_pose(self) -> tuple:
        return _pose_of_frame(self.frames[N_JOINTS])

    @property
    def target_pose(self) -> tuple:
        """The target's pose: computed when the target changes (a held target costs nothing)."""
        key = self.t.target_q.tobytes()
        if self.c.target_pose_cache[0] != key:
            self.c.target_pose_cache = (key, flange_pose(self.t.target_q))
        return self.c.target_pose_cache[1]

    def value(self, name: str):
        return OUTPUTS[name][1](self)


def flange_pose(q) -> tuple:
    """UR's pose of the flange (the TCP, no tool offset): x, y, z [m] and a rotation vector [rad]."""
    return _pose_of_frame(dh.forward_frames(q)[N_JOINTS])


def _pose_of_frame(f) -> tuple:
    return tuple(float(x) for x in f[:3, 3]) + tuple(float(x) for x in rotation_vector(f[:3, :3]))


def rotation_vector(r: np.ndarray) -> np.ndarray:
    """Axis times angle of a rotation matrix (UR's pose orientation), angle in [0, pi]."""
    cos = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-9:
        return np.zeros(3)
    if np.pi - angle < 1e-6:                  # near pi: (R + I) / 2 = a a^T
        m = (r + np.eye(3)) / 2
        k = int(np.argmax(np.diag(m)))
        axis = m[:, k] / np.sqrt(m[k, k])
        return axis / np.linalg.norm(axis) * angle
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2 * np.sin(angle))
    return axis * angle


def _vec(v) -> tuple:
    return tuple(float(x) for x in v)


def _robot_mode(s: Snapshot) -> int:
    return s.c.robot_mode if not s.t.braked or s.c.robot_mode != ROBOT_MODE["RUNNING"] else ROBOT_MODE["IDLE"]


def _joint_mode(s: Snapshot) -> tuple:
    mode = _robot_mode(s)
    code = JOINT_RUNNING if mode == ROBOT_MODE["RUNNING"] else JOINT_POWER_OFF if mode == ROBOT_MODE["POWER_OFF"] else JOINT_IDLE
    return (code,) * N_JOINTS


def _qdd(s: Snapshot) -> tuple:
    if s._qd_before is None:
        return (0.0,) * N_JOINTS
    return _vec((s.t.qd - s._qd_before) / s._period_s)


def _accelerometer(s: Snapshot) -> tuple:
    # at rest an accelerometer reads the reaction to gravity, +g up, in the tool frame
    return _vec(s.frames[N_JOINTS, :3, :3].T @ np.array([0.0, 0.0, GRAVITY_MPS2]))


def _robot_status_bits(s: Snapshot) -> int:
    on = s.c.robot_mode >= ROBOT_MODE["POWER_ON"]
    return (STATUS_POWER_ON if on else 0) | (STATUS_PROGRAM_RUNNING if s.c.runtime_state == RUNTIME_PLAYING else 0)


def _zeros6(_s) -> tuple:
    return (0.0,) * N_JOINTS


def _const(value):
    return lambda _s: value


# name -> (UR type, value of a Snapshot). "modelled" fields come from the simulation; the rest are
# what a healthy arm at room temperature reports (docs/rtde.md lists which is which).
OUTPUTS: dict[str, tuple[str, object]] = {
    "timestamp": ("DOUBLE", lambda s: float(s.t.sim_time_s)),
    "target_q": ("VECTOR6D", lambda s: _vec(s.t.target_q)),
    "target_qd": ("VECTOR6D", _zeros6),
    "target_qdd": ("VECTOR6D", _zeros6),
    "target_current": ("VECTOR6D", lambda s: _vec(s.t.command_nm / s.c.torque_constant_nm_per_a)),
    "target_moment": ("VECTOR6D", lambda s: _vec(s.t.command_nm)),
    "actual_q": ("VECTOR6D", lambda s: _vec(s.t.q)),
    "actual_qd": ("VECTOR6D", lambda s: _vec(s.t.qd)),
    "actual_qdd": ("VECTOR6D", _qdd),
    "actual_current": ("VECTOR6D", lambda s: _vec(s.t.tau / s.c.torque_constant_nm_per_a)),
    "actual_current_as_torque": ("VECTOR6D", lambda s: _vec(s.t.tau - s.gravity_nm)),
    "actual_moment": ("VECTOR6D", lambda s: _vec(s.t.tau)),
    "joint_control_output": ("VECTOR6D", lambda s: _vec(s.t.command_nm / s.c.torque_constant_nm_per_a)),
    "actual_TCP_pose": ("VECTOR6D", lambda s: s.actual_pose),
    "actual_TCP_speed": ("VECTOR6D", lambda s: _vec(s.jacobian @ s.t.qd)),
    "actual_TCP_force": ("VECTOR6D", lambda s: _vec(s.tcp_wrench)),
    "ft_raw_wrench": ("VECTOR6D", lambda s: _vec(s.raw_wrench)),
    "target_TCP_pose": ("VECTOR6D", lambda s: s.target_pose),
    "target_TCP_speed": ("VECTOR6D", _zeros6),
    "actual_tool_accelerometer": ("VECTOR3D", _accelerometer),
    "robot_mode": ("INT32", _robot_mode),
    "joint_mode": ("VECTOR6INT32", _joint_mode),
    "safety_mode": ("INT32", lambda s: s.c.safety_mode),
    "safety_status": ("INT32", lambda s: s.c.safety_mode),
    "runtime_state": ("UINT32", lambda s: s.c.runtime_state),
    "robot_status_bits": ("UINT32", _robot_status_bits),
    "safety_status_bits": ("UINT32", lambda s: SAFETY_NORMAL_BIT if s.c.safety_mode == SAFETY_MODE["NORMAL"] else 0),
    "speed_scaling": ("DOUBLE", lambda s: s.c.speed_fraction),
    "target_speed_fraction": ("DOUBLE", lambda s: s.c.speed_fraction),
    "payload": ("DOUBLE", lambda s: float(s.c.payload_kg)),
    "payload_cog": ("VECTOR3D", lambda s: _vec(s.c.payload_cog_m)),
    "payload_inertia": ("VECTOR6D", _zeros6),
    # not simulated: what a healthy arm reports
    "joint_temperatures": ("VECTOR6D", _const((25.0,) * N_JOINTS)),
    "actual_execution_time": ("DOUBLE", _const(0.0)),
    "actual_momentum": ("DOUBLE", _const(0.0)),
    "actual_main_voltage": ("DOUBLE", _const(48.0)),
    "actual_robot_voltage": ("DOUBLE", _const(48.0)),
    "actual_robot_current": ("DOUBLE", _const(0.0)),
    "actual_joint_voltage": ("VECTOR6D", _const((48.0,) * N_JOINTS)),
    "actual_digital_input_bits": ("UINT64", _const(0)),
    "actual_digital_output_bits": ("UINT64", _const(0)),
    "standard_analog_input0": ("DOUBLE", _const(0.0)),
    "standard_analog_input1": ("DOUBLE", _const(0.0)),
    "standard_analog_output0": ("DOUBLE", _const(0.0)),
    "standard_analog_output1": ("DOUBLE", _const(0.0)),
    "output_bit_registers0_to_31": ("UINT32", lambda s: s.c.output_bits & 0xFFFFFFFF),
    "output_bit_registers32_to_63": ("UINT32", lambda s: s.c.output_bits >> 32),
    "input_bit_registers0_to_31": ("UINT32", lambda s: s.c.inputs.get("input_bit_registers0_to_31", 0)),
    "input_bit_registers32_to_63": ("UINT32", lambda s: s.c.inputs.get("input_bit_registers32_to_63", 0)),
}
for _i in range(REGISTERS):
    OUTPUTS[f"output_int_register_{_i}"] = ("INT32", lambda s, i=_i: s.c.output_int[i])
    OUTPUTS[f"output_double_register_{_i}"] = ("DOUBLE", lambda s, i=_i: s.c.output_double[i])
    OUTPUTS[f"input_int_register_{_i}"] = ("INT32", lambda s, i=_i: s.c.inputs.get(f"input_int_register_{i}", 0))
    OUTPUTS[f"input_double_register_{_i}"] = ("DOUBLE", lambda s, i=_i: s.c.inputs.get(f"input_double_register_{i}", 0.0))

# Input fields a client may write: the general purpose registers, the speed slider, the external
# force/torque (kept, not applied) and the controller's I/O (kept, no I/O is simulated).
INPUTS: dict[str, str] = {"input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
                          "speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE",
                          "external_force_torque": "VECTOR6D",
                          "standard_digital_output_mask": "UINT8", "standard_digital_output": "UINT8",
                          "configurable_digital_output_mask": "UINT8", "configurable_digital_output": "UINT8",
                          "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
                          "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
                          "standard_analog_output_0": "DOUBLE", "standard_analog_output_1": "DOUBLE"}
for _i in range(REGISTERS):
    INPUTS[f"input_int_register_{_i}"] = "INT32"
    INPUTS[f"input_double_register_{_i}"] = "DOUBLE"


@dataclass
class Controller:
    """What every connection of one endpoint shares."""
    version: tuple = E_SERIES_VERSION
    torque_constant_nm_per_a: np.ndarray = field(default_factory=lambda: np.full(N_JOINTS, 10.0))
    robot_mode: int = ROBOT_MODE["RUNNING"]
    safety_mode: int = SAFETY_MODE["NORMAL"]
    runtime_state: int = RUNTIME_STOPPED
    speed_fraction: float = 1.0
    payload_kg: float = 0.0
    payload_cog_m: tuple = (0.0, 0.0, 0.0)
    output_bits: int = 0
    output_int: list = field(default_factory=lambda: [0] * REGISTERS)
    output_double: list = field(default_factory=lambda: [0.0] * REGISTERS)
    wrench_offset: np.ndarray = field(default_factory=lambda: np.zeros(6))   # zeroFtSensor's
    zero_wrench_pending: bool = False
    program_loaded: bool = False                                  # a control program came (play restarts it)
    target_pose_cache: tuple = (b"", ())                          # (target q bytes, its flange pose)
    inputs: dict = field(default_factory=dict)            # input field -> last value written
    claims: dict = field(default_factory=dict)            # input field -> the connection that set it up

    def take_zero(self, snapshot: "Snapshot") -> None:
        """zeroFtSensor: the wrench read now becomes the zero of actual_TCP_force."""
        if self.zero_wrench_pending:
            self.wrench_offset = snapshot.raw_wrench.copy()
            self.zero_wrench_pending = False

    @property
    def max_frequency_hz(self) -> float:
        return MAX_FREQUENCY_HZ.get(self.version[0], 125.0)

    def release(self, owner) -> None:
        for name in [n for n, o in self.claims.items() if o is owner]:
            del self.claims[name]

    def write_inputs(self, names: list[str], values: list) -> None:
        for name, value in zip(names, values):
            if name == "speed_slider_fraction":
                if self.inputs.get("speed_slider_mask", 0) & 1:
                    self.speed_fraction = float(min(max(value, 0.0), 1.0))
            self.inputs[name] = value


@dataclass
class OutputRecipe:
    names: list
    types: list
    frequency_hz: float
    struct: struct.Struct


@dataclass
class InputRecipe:
    names: list
    types: list
    struct: struct.Struct


MAX_RECIPES = 255


class RtdeSession:
    """One client's RTDE connection: the protocol version it negotiated, its recipes, started or
    paused. ``handle`` returns the packages to send back; a package that is not RTDE raises
    ProtocolError (the connection ends)."""

    def __init__(self, controller: Controller, rate_hz: float):
        self.c, self.rate_hz = controller, rate_hz
        self.version = 1
        self.started = False
        self.outputs: dict[int, OutputRecipe] = {}
        self.inputs: dict[int, InputRecipe] = {}
        self.counts = {"refused": 0}
        self._sent_at: dict[int, int] = {}      # recipe id -> the tick of its last package
        self.last_refusal = ""

    def _refuse(self, why: str) -> None:
        self.counts["refused"] += 1
        self.last_refusal = why

    def close(self) -> None:
        self.c.release(self)

    def handle(self, cmd: int, payload: bytes) -> list[bytes]:
        if cmd == Cmd.REQUEST_PROTOCOL_VERSION:
            if len(payload) != 2:
                raise ProtocolError("protocol version request: 2 bytes expected")
            (want,) = struct.unpack(">H", payload)
            ok = want in (1, 2)
            if ok:
                self.version = want
            else:
                self._refuse(f"protocol version {want} is not supported")
            return [package(cmd, bytes([ok]))]
        if cmd == Cmd.GET_URCONTROL_VERSION:
            return [package(cmd, struct.pack(">IIII", *self.c.version))]
        if cmd == Cmd.CONTROL_PACKAGE_SETUP_OUTPUTS:
            return [self._setup_outputs(payload)]
        if cmd == Cmd.CONTROL_PACKAGE_SETUP_INPUTS:
            return [self._setup_inputs(payload)]
        if cmd == Cmd.CONTROL_PACKAGE_START:
            ok = bool(self.outputs) or bool(self.inputs)
            if not ok:
                self._refuse("start without a recipe")
            self.started = self.started or ok
            return [package(cmd, bytes([ok]))]
        if cmd == Cmd.CONTROL_PACKAGE_PAUSE:
            self.started = False
            return [package(cmd, bytes([1]))]
        if cmd == Cmd.DATA_PACKAGE:
            self._data(payload)
            return []
        if cmd == Cmd.TEXT_MESSAGE:
            return []
        raise ProtocolError(f"unknown RTDE command {cmd}")

    def _names(self, raw: bytes) -> list[str]:
        try:
            text = raw.decode("ascii")
        except UnicodeDecodeError:
            raise ProtocolError("variable names are not ASCII") from None
        return [n.strip() for n in text.split(",") if n.strip()]

    def _setup_outputs(self, payload: bytes) -> bytes:
        cmd = Cmd.CONTROL_PACKAGE_SETUP_OUTPUTS
        if self.version >= 2:
            if len(payload) < 8:
                raise ProtocolError("output setup: the frequency (8 bytes) is missing")
            (freq,) = struct.unpack(">d", payload[:8])
            names = self._names(payload[8:])
        else:
            freq, names = self.rate_hz, self._names(payload)
        types = [OUTPUTS[n][0] if n in OUTPUTS else "NOT_FOUND" for n in names]
        problem = ("no variables" if not names else "setup while started" if self.started
                   else f"frequency {freq:g} Hz outside (0, {self.c.max_frequency_hz:g}]"
                   if not (0 < freq <= self.c.max_frequency_hz) else "too many recipes"
                   if len(self.outputs) >= MAX_RECIPES else
                   "not found: " + ", ".join(n for n, t in zip(names, types) if t == "NOT_FOUND")
                   if "NOT_FOUND" in types else "")
        recipe_id = 0
        if problem:
            self._refuse(f"output setup: {problem}")
        else:
            recipe_id = len(self.outputs) + 1
            self.outputs[recipe_id] = OutputRecipe(names, types, freq, struct_of(types))
        body = ",".join(types).encode()
        return package(cmd, (bytes([recipe_id]) if self.version >= 2 else b"") + body)

    def _setup_inputs(self, payload: bytes) -> bytes:
        cmd = Cmd.CONTROL_PACKAGE_SETUP_INPUTS
        names = self._names(payload)
        types = []
        for n in names:
            owner = self.c.claims.get(n)
            types.append("NOT_FOUND" if n not in INPUTS else "IN_USE" if owner is not None and owner is not self
                         else INPUTS[n])
        problem = ("no variables" if not names else "setup while started" if self.started else
                   "too many recipes" if len(self.inputs) >= MAX_RECIPES else
                   ", ".join(f"{n}: {t}" for n, t in zip(names, types) if t in ("NOT_FOUND", "IN_USE")))
        recipe_id = 0
        if problem:
            self._refuse(f"input setup: {problem}")
        else:
            recipe_id = len(self.inputs) + 1
            self.inputs[recipe_id] = InputRecipe(names, types, struct_of(types))
            for n in names:
                self.c.claims[n] = self
        body = ",".join(types).encode()
        return package(cmd, (bytes([recipe_id]) if self.version >= 2 else b"") + body)

    def _data(self, payload: bytes) -> None:
        if self.version >= 2:
            if not payload:
                raise ProtocolError("data package without a recipe id")
            recipe = self.inputs.get(payload[0])
            body = payload[1:]
        else:
            recipe, body = (self.inputs.get(1), payload)
        if recipe is None or not self.started or len(body) != recipe.struct.size:
            self._refuse("data package for no started input recipe of that size")
            return
        values = unflatten(recipe.types, recipe.struct.unpack(body))
        self.c.write_inputs(recipe.names, values)

    def due(self, snapshot: Snapshot, tick: int) -> list[bytes]:
        """The data packages of this tick: each output recipe at its own frequency (a package at the
        ticks where tick * f / rate passes a whole number; ticks the endpoint did not see, e.g. under
        load, are not made up for: the next one seen carries the newest state)."""
        if not self.started:
            return []
        out = []
        for rid, r in self.outputs.items():
            last = self._sent_at.get(rid, tick - 1)
            if int(tick * r.frequency_hz / self.rate_hz) <= int(last * r.frequency_hz / self.rate_hz):
                continue
            self._sent_at[rid] = tick
            values = [snapshot.value(n) for n in r.names]
            body = r.struct.pack(*flatten(r.types, values))
            out.append(package(Cmd.DATA_PACKAGE, (bytes([rid]) if self.version >= 2 else b"") + body))
        return out


# --- the Dashboard server (port 29999): one line in, one line out --------------------------------
DASHBOARD_GREETING = "Connected: Universal Robots Dashboard Server"


def polyscope_version(version: tuple) -> str:
    return f"URSoftware {'.'.join(str(v) for v in version)} (simulated UR5, adaptive-handling)"


def dashboard_reply(line: str, c: Controller) -> tuple[str, bool]:
    """(answer, close the connection after it) for one command line."""
    cmd = " ".join(line.strip().split())
    low = cmd.lower()
    mode_name = {v: k for k, v in ROBOT_MODE.items()}
    if low == "polyscopeversion":
        return polyscope_version(c.version), False
    if low == "version":
        return ".".join(str(v) for v in c.version), False
    if low == "robotmode":
        return f"Robotmode: {mode_name.get(c.robot_mode, 'UNKNOWN')}", False
    if low in ("safetymode", "safetystatus"):
        names = {v: k for k, v in SAFETY_MODE.items()}
        return f"{'Safetymode' if low == 'safetymode' else 'Safetystatus'}: {names.get(c.safety_mode)}", False
    if low == "power on":
        if c.robot_mode < ROBOT_MODE["IDLE"]:
            c.robot_mode = ROBOT_MODE["IDLE"]
        return "Powering on", False
    if low == "power off":
        c.robot_mode, c.runtime_state = ROBOT_MODE["POWER_OFF"], RUNTIME_STOPPED
        return "Powering off", False
    if low == "brake release":
        if c.robot_mode < ROBOT_MODE["IDLE"]:
            return "Brake release failed: the robot is powered off (power on first)", False
        c.robot_mode = ROBOT_MODE["RUNNING"]
        return "Brake releasing", False
    if low == "play":
        if c.robot_mode != ROBOT_MODE["RUNNING"] or not c.program_loaded:
            return "Failed to execute: play", False
        c.runtime_state = RUNTIME_PLAYING
        return "Starting program", False
    if low == "stop":
        c.runtime_state = RUNTIME_STOPPED
        return "Stopped", False
    if low == "pause":
        if c.runtime_state == RUNTIME_PLAYING:
            c.runtime_state = RUNTIME_PAUSED
        return "Pausing program", False
    if low == "programstate":
        state = {RUNTIME_PLAYING: "PLAYING", RUNTIME_PAUSED: "PAUSED"}.get(c.runtime_state, "STOPPED")
        return f"{state} <unnamed>", False
    if low == "running":
        return f"Program running: {'true' if c.runtime_state == RUNTIME_PLAYING else 'false'}", False
    if low == "is in remote control":
        return "true", False
    if low == "get robot model":
        return "UR5", False
    if low == "get serial number":
        return "20265500001", False
    if low == "unlock protective stop":
        c.safety_mode = SAFETY_MODE["NORMAL"]
        return "Protective stop releasing", False
    if low == "close safety popup":
        return "closing safety popup", False
    if low == "quit":
        return "Disconnected", True
    return f"could not understand: '{cmd}'", False
