"""ur_rtde's control program, its register contract carried out for the simulated arm (pure).

``RTDEControlInterface`` uploads a URScript program (``rtde_control.script`` in the ur_rtde repository)
to port 30003 and then talks to it only through RTDE registers. The endpoint does not interpret
URScript: it recognises that program (``is_rtde_control_script``) and runs this class in its place, one
``tick`` per controller tick, with the same contract:

- ``input_int_register_<0+offset>`` holds the command (ur_rtde's ``RobotCommand::Type``), the
  double registers its arguments, ``input_int_register_<1+offset>`` the async flag;
- ``output_int_register_<0+offset>`` is 1 (ready for a command) or 2 (done with it); the client then
  clears the command to 0 and the program is ready again. Real-time commands (servoJ, speedJ,
  getActualToolFlangePose) are taken every tick and answer ready at once.
- ``output_int_register_<2+offset>`` reports an asynchronous move (bit 15 set while it runs, the
  operation id in bits 24-30).

A command outside ``COMMANDS`` stops the program (as a URScript error would): ur_rtde then reports
that the control script is not running, and the endpoint's log says which command it was.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from shared.ur5.params import JOINT_LIMIT_RAD, N_JOINTS

# ur_rtde's RobotCommand::Type values the program carries out.
NO_CMD, MOVEJ, ZERO_FT_SENSOR, SPEEDJ, SERVOJ = 0, 1, 8, 9, 11
SPEED_STOP, SERVO_STOP, SET_PAYLOAD, TEACH_MODE, END_TEACH_MODE = 15, 16, 17, 18, 19
STOPJ, GET_TCP_OFFSET, GET_ACTUAL_TOOL_FLANGE_POSE, WATCHDOG, STOP_SCRIPT = 34, 40, 58, 99, 255
COMMANDS = {MOVEJ: "moveJ", ZERO_FT_SENSOR: "zeroFtSensor", SPEEDJ: "speedJ", SERVOJ: "servoJ",
            SPEED_STOP: "speedStop", SERVO_STOP: "servoStop", SET_PAYLOAD: "setPayload", TEACH_MODE: "teachMode",
            END_TEACH_MODE: "endTeachMode", STOPJ: "stopJ", GET_TCP_OFFSET: "getTCPOffset",
            GET_ACTUAL_TOOL_FLANGE_POSE: "getActualToolFlangePose", WATCHDOG: "kickWatchdog",
            STOP_SCRIPT: "stopScript"}
REALTIME = frozenset({SERVOJ, SPEEDJ, GET_ACTUAL_TOOL_FLANGE_POSE})
READY, DONE = 1, 2

MAX_JOINT_SPEED_RADPS = np.pi          # ur5.md: 180 deg/s on every joint
MAX_JOINT_ACCEL_RADPS2 = 40.0          # ur_rtde's UR_JOINT_ACCELERATION_MAX
SETTLE_SPEED_RADPS = 0.005             # a move is done when the arm is this still after its trajectory ...
SETTLE_ERROR_RAD = 2e-3                # ... and this close to its goal (the PID has no feed-forward: it lags) ...
SETTLE_TIMEOUT_S = 2.0                 # ... or this long after it


def is_rtde_control_script(text: str) -> bool:
    return "def rtde_control():" in text and "RTDE Control Script" in text


def _reachable(q: np.ndarray) -> bool:
    """A posture a command may go to: finite, inside the joint limits."""
    return bool(np.isfinite(q).all() and (np.abs(q) <= JOINT_LIMIT_RAD).all())


def register_offset(text: str) -> int:
    """The int register offset ur_rtde injected into its script (0, or 24 for the upper range)."""
    m = re.search(r"global\s+reg_offset_int\s*=\s*(\d+)", text)
    return int(m.group(1)) if m else 0


@dataclass
class Move:
    """A joint move as movej makes it: every joint on one trapezoidal profile (the one that goes
    farthest at speed v and acceleration a), ending at rest at the goal."""
    start: np.ndarray
    goal: np.ndarray
    speed: float
    accel: float
    t_s: float = 0.0
    settle_s: float = 0.0

    def __post_init__(self):
        d = float(np.abs(self.goal - self.start).max())
        v, a = self.speed, self.accel
        if d <= 0:
            self.t_acc, self.v_peak, self.duration = 0.0, 0.0, 0.0
        elif d < v * v / a:                          # triangular: the top speed is never reached
            self.t_acc = np.sqrt(d / a)
            self.v_peak, self.duration = a * self.t_acc, 2 * self.t_acc
        else:
            self.t_acc, self.v_peak = v / a, v
            self.duration = d / v + v / a
        self.distance = d

    def fraction(self, t: float) -> float:
        if self.distance <= 0 or t >= self.duration:
            return 1.0
        a, ta, T = self.accel, self.t_acc, self.duration
        if t < ta:
            s = 0.5 * a * t * t
        elif t <= T - ta:
            s = 0.5 * a * ta * ta + self.v_peak * (t - ta)
        else:
            s = self.distance - 0.5 * a * (T - t) ** 2
        return s / self.distance

    def target(self) -> np.ndarray:
        return self.start + (self.goal - self.start) * self.fraction(self.t_s)


@dataclass
class Step:
    """What one tick of the program asks of the endpoint."""
    target: np.ndarray | None = None    # publish this PID target
    guiding: bool | None = None         # switch hand guiding on / off
    stopped: str = ""                   # the program ended (why)
    command: str = ""                   # the command taken this tick (for the log)


@dataclass
class ControlProgram:
    """ur_rtde's control program for one arm; registers live in the Controller (core.py)."""
    period_s: float
    offset: int = 0
    running: bool = True
    executing: bool = False
    teach: bool = False
    target: np.ndarray | None = None        # the target the program holds the arm at
    move: Move | None = None
    move_async: bool = False
    blocking: str = ""                      # a synchronous command still being carried out
    servo: np.ndarray | None = None
    speed_cmd: np.ndarray | None = None
    speed_now: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    speed_accel: float = 1.0
    stopping_accel: float | None = None
    async_op: int = 0
    dt_s: float = 0.0                       # the time this tick advances (set by tick)

    # --- registers ---------------------------------------------------------------------------------
    def _int(self, c, i: int) -> int:
        return int(c.inputs.get(f"input_int_register_{i + self.offset}", 0))

    def _double(self, c, i: int) -> float:
        return float(c.inputs.get(f"input_double_register_{i + self.offset}", 0.0))

    def _q(self, c, first: int = 0) -> np.ndarray:
        return np.array([self._double(c, first + j) for j in range(N_JOINTS)])

    def _signal(self, c, value: int) -> None:
        c.output_int[0 + self.offset] = value

    def _async_progress(self, c, running: bool) -> None:
        c.output_int[2 + self.offset] = (self.async_op << 24) | (32768 if running else 0)

    def start(self, c, q: np.ndarray) -> None:
        self.target = np.asarray(q, float).copy()
        self._async_progress(c, False)
        self._signal(c, READY)

    # --- one tick ------------------------------------------------------------------------------------
    def tick(self, c, q: np.ndarray, qd: np.ndarray, pose_of, ticks: int = 1) -> Step:
        """One controller tick: take the command registers, advance what runs by `ticks` control
        periods (more than one where the endpoint did not see every state). pose_of(q): the flange
        pose (x, y, z, rx, ry, rz) of a posture (for getActualToolFlangePose)."""
        step = Step()
        self.dt_s = self.period_s * max(1, int(ticks))
        if not self.running:
            return step
        if self.target is None:
            self.start(c, q)
        if self.blocking:
            self._advance(c, q, qd, step)
            return self._finish(step)
        cmd = self._int(c, 0)
        if cmd in REALTIME:
            self._process(c, cmd, q, step)
            self._signal(c, READY)
        elif cmd in (NO_CMD, WATCHDOG):
            self.executing = False
            self._signal(c, READY)
        elif not self.executing:
            self.executing = True
            self._process(c, cmd, q, step)
            if self.running and not self.blocking:
                self._signal(c, DONE)
        if cmd == GET_ACTUAL_TOOL_FLANGE_POSE:
            for j, v in enumerate(pose_of(q)):
                c.output_double[j + self.offset] = float(v)
        self._advance(c, q, qd, step)
        return self._finish(step)

    def _finish(self, step: Step) -> Step:
        if self.running and not self.teach and step.target is None and self.target is not None:
            step.target = self.target
        return step

    def _stop(self, step: Step, why: str) -> None:
        self.running, self.blocking, self.move = False, "", None
        step.stopped = why

    def _process(self, c, cmd: int, q: np.ndarray, step: Step) -> None:
        name = COMMANDS.get(cmd)
        step.command = name or f"command {cmd}"
        if name is None:
            self._stop(step, f"command {cmd} is not implemented by this endpoint (docs/rtde.md lists those that are)")
            return
        if cmd == MOVEJ:
            goal, speed, accel = self._q(c), self._double(c, 6), self._double(c, 7)
            if not _reachable(goal):
                self._stop(step, f"moveJ to {np.round(goal, 4).tolist()}: outside the joint limits")
                return
            self._leave_teach(step, q)
            self.servo, self.speed_cmd, self.stopping_accel = None, None, None
            self.move = Move(self.target.copy(), goal, float(np.clip(speed, 1e-3, MAX_JOINT_SPEED_RADPS)),
                             float(np.clip(accel, 1e-3, MAX_JOINT_ACCEL_RADPS2)))
            self.move_async = self._int(c, 1) == 1
            if self.move_async:
                self.async_op = (self.async_op + 1) % 128
                self._async_progress(c, True)
            else:
                self.blocking = name
        elif cmd == SERVOJ:
            goal = self._q(c)
            if not _reachable(goal):
                self._stop(step, f"servoJ to {np.round(goal, 4).tolist()}: outside the joint limits")
                return
            self._leave_teach(step, q)
            self.move, self.speed_cmd = None, None
            self.servo = goal
        elif cmd == SPEEDJ:
            qd = self._q(c)
            if not np.isfinite(qd).all():
                self._stop(step, "speedJ: a speed is not finite")
                return
            self._leave_teach(step, q)
            self.move, self.servo, self.stopping_accel = None, None, None
            self.speed_cmd = np.clip(qd, -MAX_JOINT_SPEED_RADPS, MAX_JOINT_SPEED_RADPS)
            self.speed_accel = float(np.clip(self._double(c, 6), 1e-3, MAX_JOINT_ACCEL_RADPS2))
        elif cmd in (STOPJ, SPEED_STOP):
            accel = self._double(c, 0)
            self.stopping_accel = float(np.clip(accel if accel > 0 else 2.0, 1e-3, MAX_JOINT_ACCEL_RADPS2))
            self.servo, self.speed_cmd = None, np.zeros(N_JOINTS)
            if self.move is not None:             # a move stops where its own deceleration takes it
                self.speed_now = (self.move.goal - self.move.start) / max(self.move.distance, 1e-12) * \
                    self._move_speed(self.move)
                self.move = None
            if cmd == STOPJ and self._int(c, 1) != 1:
                self.blocking = "stopJ"
        elif cmd == SERVO_STOP:
            self.servo = None
        elif cmd == TEACH_MODE:
            self.move, self.servo, self.speed_cmd = None, None, None
            self.speed_now = np.zeros(N_JOINTS)
            self.teach = True
            step.guiding = True
            self.blocking = name          # done once the interaction service confirms (guiding_switched)
        elif cmd == END_TEACH_MODE:
            if self.teach:
                self._leave_teach(step, q)
                self.blocking = name
        elif cmd == ZERO_FT_SENSOR:
            c.zero_wrench_pending = True
        elif cmd == SET_PAYLOAD:
            mass = self._double(c, 0)
            cog = (self._double(c, 1), self._double(c, 2), self._double(c, 3))
            if not (np.isfinite(mass) and 0 <= mass <= 10 and np.isfinite(cog).all()):
                self._stop(step, f"setPayload({mass}, {cog}): mass must be 0..10 kg, CoG finite")
                return
            c.payload_kg, c.payload_cog_m = float(mass), cog
        elif cmd == GET_TCP_OFFSET:
            for j in range(N_JOINTS):
                c.output_double[j + self.offset] = 0.0
        elif cmd == STOP_SCRIPT:
            self._stop(step, "stopScript")

    def _leave_teach(self, step: Step, q: np.ndarray) -> None:
        if self.teach:
            self.teach = False
            self.target = np.asarray(q, float).copy()   # held where the person left the arm
            step.guiding = False

    def guiding_switched(self, c, ok: bool, why: str = "") -> Step:
        """The endpoint's answer to a step's guiding switch: a teach command waiting for it is done,
        or the program stops (teach mode needs an interaction service that answers)."""
        step = Step()
        if self.blocking in ("teachMode", "endTeachMode"):
            if ok:
                self.blocking = ""
                self._signal(c, DONE)
            else:
                self._stop(step, why)
        elif not ok and self.running:
            self._stop(step, why)
        return step

    @staticmethod
    def _move_speed(m: Move) -> float:
        t, ta, T = m.t_s, m.t_acc, m.duration
        if t >= T:
            return 0.0
        return m.accel * t if t < ta else m.v_peak if t <= T - ta else m.accel * (T - t)

    def _advance(self, c, q: np.ndarray, qd: np.ndarray, step: Step) -> None:
        dt = self.dt_s or self.period_s
        if self.move is not None:
            m = self.move
            m.t_s += dt
            self.target = m.target()
            if m.t_s >= m.duration:
                m.settle_s += dt
                still = float(np.abs(qd).max()) < SETTLE_SPEED_RADPS
                near = float(np.abs(q - self.target).max()) < SETTLE_ERROR_RAD
                if (still and near) or m.settle_s >= SETTLE_TIMEOUT_S:
                    self.move = None
                    if self.move_async:
                        self._async_progress(c, False)
                    if self.blocking == "moveJ":
                        self.blocking = ""
                        self._signal(c, DONE)
        elif self.servo is not None:
            # servoj: the target follows the command, no faster than the joints may turn
            self.target = self.target + np.clip(self.servo - self.target, -MAX_JOINT_SPEED_RADPS * dt,
                                                MAX_JOINT_SPEED_RADPS * dt)
        elif self.speed_cmd is not None:
            accel = self.stopping_accel if self.stopping_accel is not None else self.speed_accel
            self.speed_now = self.speed_now + np.clip(self.speed_cmd - self.speed_now, -accel * dt, accel * dt)
            self.target = np.clip(self.target + self.speed_now * dt, -JOINT_LIMIT_RAD, JOINT_LIMIT_RAD)
            if self.stopping_accel is not None and not self.speed_now.any():
                self.speed_cmd, self.stopping_accel = None, None
                if self.blocking == "stopJ":
                    self.blocking = ""
                    self._signal(c, DONE)
        elif self.blocking == "stopJ":
            self.blocking = ""
            self._signal(c, DONE)
