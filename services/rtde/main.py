"""RTDE endpoint: UR's RTDE (port 30004) and Dashboard server (port 29999) for one arm of a sampler stack.

A program written for a real UR with an RTDE client (``ur_rtde``'s RTDEReceiveInterface, UR's own
rtde client) reads the simulated arm as it would read a controller: protocol version negotiation,
the controller version (e-Series 5.23 for the 500 Hz profiles, CB3 3.15 for ``ur5_cb3``: from the
simulator's control period), output recipes with UR's field names and types at up to the
controller's rate, input recipes on the general purpose registers (a register set up by one
connection is ``IN_USE`` for the others), start and pause. Unknown fields are ``NOT_FOUND``.

Programs: ``RTDEControlInterface`` uploads ur_rtde's control script to the script port (30003, or
the secondary interface 30002); the endpoint recognises it and runs program.py in its place (moveJ,
servoJ, speedJ, stopJ, servoStop, teachMode / endTeachMode, ...), publishing the arm's PID target.
Any other URScript is refused with a log line: URScript is not interpreted. While a program moves
the arm, the interaction service's hand guiding is switched off (its guiding query); teachMode
switches it on (the learned hand guiding is this arm's freedrive), endTeachMode off again, the arm
held where the person left it. Safety: targets inside the joint limits, joint speed at most pi rad/s,
the program waits while the simulator's brakes hold the arm and stops when the state goes stale.

Ports: shared/ports.py RTDE. The simulator's robot description is asked at start; the TCP ports
open once it is known (as a controller's do once it has booted). Each STATE of the served arm is one
controller tick: the program's tick, then every started output recipe's data packages, sent from the
STATE's receive thread; a client that does not take them within send_timeout_s is disconnected.
"""
import contextlib
import json
import logging
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from services.rtde.core import (CB3_VERSION, DASHBOARD_GREETING, E_SERIES_VERSION, ROBOT_MODE, RUNTIME_PLAYING,
                                RUNTIME_STOPPED, ArmTick, Controller, RtdeSession, Snapshot, dashboard_reply,
                                flange_pose)
from services.rtde.program import ControlProgram, Step, is_rtde_control_script, register_offset
from services.rtde.protocol import ERROR, Cmd, PackageReader, ProtocolError, text_message
from shared import codec, ports
from shared.codec import STATUS_EPOCH, CodecError, Kind, braked
from shared.config import require
from shared.ports import RTDE
from shared.service import Service, parse, serve
from shared.ur5.params import N_JOINTS

SERVICE = "rtde"
# Joint-side torque per motor current [Nm/A]: UR does not publish the UR5's; these are the UR10e's
# (docs/rtde.md), used to report currents in amperes.
TORQUE_CONSTANT_NM_PER_A = (10.0, 10.70, 8.46, 9.00, 9.48, 10.12)
CB3_PERIOD_S = 0.004      # a control period at least this long is a CB3 controller's (125 Hz)
MAX_SCRIPT_CHARS = 1_000_000


@dataclass(frozen=True)
class RtdeConfig:
    SECTION = "rtde"
    sampler_id: str = field(default="s0", metadata={"help": "sampler stack id"})
    arm: int = field(default=0, metadata={"help": "which arm of the stack the endpoint serves"})
    host: str = field(default="127.0.0.1", metadata={"help": "address the RTDE and Dashboard ports listen on"})
    rtde_port: int = field(default=30004, metadata={"help": "RTDE port (UR's: 30004)"})
    dashboard_port: int = field(default=29999, metadata={"help": "Dashboard server port (UR's: 29999)"})
    script_ports: tuple[int, ...] = field(default=(30002, 30003), metadata={"help": "ports that take a URScript program (UR's secondary and real-time interfaces)"})
    stale_state_s: float = field(default=0.5, metadata={"help": "a running program stops when no state came for this long"})
    guiding_timeout_s: float = field(default=2.0, metadata={"help": "how long to wait for the interaction service to switch guiding"})
    controller_version: str = field(default="", metadata={"help": "major.minor.bugfix.build to report (empty: from the simulator's control period)"})
    torque_constant_nm_per_a: tuple[float, ...] = field(default=TORQUE_CONSTANT_NM_PER_A, metadata={"help": "joint torque per motor current, to report currents"})
    robot_timeout_s: float = field(default=60.0, metadata={"help": "how long to wait for the simulator's robot description at start"})
    send_timeout_s: float = field(default=1.0, metadata={"help": "a client that does not take a data package within this is disconnected"})
    max_connections: int = field(default=8, metadata={"help": "RTDE and Dashboard connections at once, each"})
    stats_period_s: float = field(default=1.0, metadata={"help": "period of the stats message"})
    nice: int = field(default=-10, metadata={"help": "nice increment of the process: a controller's ticks must not starve (0: leave)"})

    def __post_init__(self):
        require(-20 <= self.nice <= 0, f"nice must be in -20..0, got {self.nice}")
        require(0 <= self.arm < codec.MAX_ARMS, f"arm must be in 0..{codec.MAX_ARMS - 1}, got {self.arm}")
        all_ports = (self.rtde_port, self.dashboard_port, *self.script_ports)
        require(all(0 < p < 65536 for p in all_ports) and len(set(all_ports)) == len(all_ports),
                "rtde_port, dashboard_port and script_ports must be different TCP ports")
        require(self.stale_state_s > 0 and self.guiding_timeout_s > 0, "stale_state_s and guiding_timeout_s must be > 0")
        require(len(self.torque_constant_nm_per_a) == N_JOINTS and min(self.torque_constant_nm_per_a) > 0,
                "torque_constant_nm_per_a must be 6 values > 0")
        require(self.robot_timeout_s > 0 and self.send_timeout_s > 0 and self.max_connections >= 1
                and self.stats_period_s > 0, "timeouts and periods must be > 0, max_connections >= 1")
        if self.controller_version:
            parts = self.controller_version.split(".")
            require(len(parts) == 4 and all(p.isdigit() for p in parts) and parts[0] in ("3", "5"),
                    f"controller_version must be 3.x.y.z or 5.x.y.z, got {self.controller_version!r}")

    def version(self, control_period_s: float) -> tuple:
        if self.controller_version:
            return tuple(int(p) for p in self.controller_version.split("."))
        return CB3_VERSION if control_period_s >= CB3_PERIOD_S else E_SERIES_VERSION


class _Connection:
    """One accepted TCP connection: its socket (sends under a lock) and, for RTDE, its session."""

    def __init__(self, sock: socket.socket, peer, session: RtdeSession | None):
        self.sock, self.peer, self.session = sock, peer, session
        self.send_lock = threading.Lock()
        self.closed = False

    def send(self, data: bytes) -> None:
        with self.send_lock:
            self.sock.sendall(data)

    def close(self) -> None:
        self.closed = True
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()


class RtdeService(Service):
    name = SERVICE

    def __init__(self, session: zenoh.Session, cfg: RtdeConfig, log: logging.Logger):
        sid = cfg.sampler_id
        super().__init__(session, cfg, log, RTDE["alive"].at(sid), RTDE["stats"].at(sid), cfg.stats_period_s)
        self.counters.update(states=0, rtde_connections=0, dashboard_connections=0, dashboard_commands=0,
                             refused=0, disconnected_slow=0, data_packages_out=0, data_packages_in=0,
                             programs=0, scripts_refused=0, program_stops=0, commands=0, targets=0,
                             guiding_switches=0)
        self.controller: Controller | None = None
        self.rate_hz = None
        self.last_refusal = ""
        self._lock = threading.Lock()          # the controller and the connections
        self._connections: list[_Connection] = []
        self._listeners: list[socket.socket] = []
        self._target_raw = self._torque_raw = None
        self._target = self._command = None
        self._epoch = None
        self._qd_before = None
        self._seq = None
        self._arms = None
        self._braked = False
        self._last_state = None                 # monotonic time of the last state
        self._tick_us: list[float] = []          # time to handle a state (program, packages, sends)
        self.program: ControlProgram | None = None
        self.last_program_stop = ""
        self._last_command = ""
        self._published = None                  # the last target the program published
        self._guiding_wanted: bool | None = None   # None: no program asked anything of guiding yet
        self._guiding_reassert = False
        self.pub_command = self.declare(ports.publisher(session, RTDE["command"].at(sid)))
        self.declare(ports.watch(session, RTDE["interaction_alive"].at(sid), self._on_interaction_token))
        # Targets and torques only leave their newest bytes (a tiny callback); a state decodes them.
        self.declare(ports.subscriber(session, RTDE["target"].at(sid), lambda s: setattr(self, "_target_raw", s.payload.to_bytes())))
        self.declare(ports.subscriber(session, RTDE["torque"].at(sid), lambda s: setattr(self, "_torque_raw", s.payload.to_bytes())))
        self.receive(RTDE["state"].at(sid), self._on_states)

    # --- the robot ---------------------------------------------------------------------------------
    def _robot(self, stop) -> dict | None:
        deadline = time.monotonic() + self.cfg.robot_timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            for reply in ports.query(self.session, RTDE["sim_robot"].at(self.cfg.sampler_id), timeout=2.0):
                if reply.ok is None:
                    continue
                try:
                    robot = json.loads(reply.ok.payload.to_bytes())
                    float(robot["profile"]["control_period_s"])
                    return robot
                except (ValueError, KeyError, TypeError) as e:
                    self.rejections.reject("sim_robot", e)
            stop.wait(0.2)
        return None

    def _open(self, robot: dict) -> None:
        period = float(robot["profile"]["control_period_s"])
        self.rate_hz = 1.0 / period
        self.controller = Controller(version=self.cfg.version(period),
                                     torque_constant_nm_per_a=np.asarray(self.cfg.torque_constant_nm_per_a, float))
        servers = [(self.cfg.rtde_port, self._serve_rtde), (self.cfg.dashboard_port, self._serve_dashboard)]
        servers += [(p, self._serve_script) for p in self.cfg.script_ports]
        for port, accept in servers:
            srv = socket.create_server((self.cfg.host, port), reuse_port=False, backlog=self.cfg.max_connections)
            self._listeners.append(srv)
            threading.Thread(target=self._accept, args=(srv, accept), name=f"accept {port}", daemon=True).start()
        self.log.info("controller %s (%s, %.0f Hz) for arm %d of %s: RTDE on %s:%d, Dashboard on %s:%d",
                      ".".join(map(str, self.controller.version)), robot["profile"].get("name"), self.rate_hz,
                      self.cfg.arm, self.cfg.sampler_id, self.cfg.host, self.cfg.rtde_port, self.cfg.host,
                      self.cfg.dashboard_port)

    # --- the arm's ticks -----------------------------------------------------------------------------
    def _decode_row(self, raw, kind):
        if raw is None:
            return None
        try:
            msg = codec.decode(raw, kind)
        except CodecError as e:
            self.rejections.reject(kind.name.lower(), e)
            return None
        if msg.arms <= self.cfg.arm:
            self.rejections.reject(kind.name.lower(), f"{msg.arms} arm(s): no arm {self.cfg.arm}")
            return None
        return msg

    def _on_states(self, batch: list[bytes]) -> None:
        msg = None
        for raw in batch:
            msg = self._decode_row(raw, Kind.STATE) or msg
        if msg is None or self.controller is None:
            return
        a = self.cfg.arm
        q, qd, tau = msg["q"][a].copy(), msg["qd"][a].copy(), msg["tau"][a].copy()
        epoch = msg["status"][a, STATUS_EPOCH]
        if self._target is None or epoch != self._epoch or (self._seq is not None and msg.seq <= self._seq):
            self._target = q.copy()          # the PID holds where a teleport (or a new simulator) put the arm
            self._epoch = epoch
        target, self._target_raw = self._decode_row(self._target_raw, Kind.TARGET), None
        if target is not None and np.isfinite(target["q"][a]).all():
            self._target = target["q"][a].copy()
        torque, self._torque_raw = self._decode_row(self._torque_raw, Kind.TORQUE), None
        if torque is not None:
            self._command = torque["tau"][a].copy()
        held = bool(braked(msg["status"][a]))
        self._arms, self._braked, self._last_state = msg.arms, held, time.monotonic()
        self.counters["states"] += 1
        t0 = time.perf_counter()
        with self._lock:
            step = self._program_tick(msg.seq, q, qd, held)
            if step is not None and step.target is not None:
                self._publish_target(msg, step.target)
            tick = ArmTick(msg.seq, msg.sim_time_s, q, qd, tau, self._target,
                           self._command if self._command is not None else np.zeros(N_JOINTS), held)
            snapshot = Snapshot(tick, self.controller, self._qd_before, 1.0 / self.rate_hz)
            self.controller.take_zero(snapshot)
            due = [(c, c.session.due(snapshot, msg.seq)) for c in self._connections if c.session is not None]
        if step is not None:
            self._after_step(step)
        self._qd_before, self._seq = qd, msg.seq
        if len(self._tick_us) < 100000:
            self._tick_us.append((time.perf_counter() - t0) * 1e6)
        for conn, packages in due:
            if not packages:
                continue
            try:
                conn.send(b"".join(packages))
                self.counters["data_packages_out"] += len(packages)
            except OSError as e:
                if not conn.closed:
                    self.counters["disconnected_slow"] += 1
                    self.log.warning("RTDE client %s dropped: it did not take its data (%s)", conn.peer, e)
                    self._drop(conn)

    # --- the control program -----------------------------------------------------------------------
    def _program_tick(self, seq: int, q, qd, held: bool) -> Step | None:
        """One tick of a running program (under the lock); None when none runs."""
        prog, c = self.program, self.controller
        if prog is None or not prog.running:
            return None
        if held or c.runtime_state != RUNTIME_PLAYING:
            # the brakes hold the arm, or the Dashboard paused the program: it waits, its target frozen
            return None
        ticks = 1 if self._seq is None or seq <= self._seq else seq - self._seq
        return prog.tick(c, q, qd, flange_pose, ticks)

    def _publish_target(self, msg, target: np.ndarray) -> None:
        if self._published is not None and np.array_equal(self._published, target):
            return
        rows = np.full((msg.arms, N_JOINTS), np.nan)   # the other arms hold where they are
        rows[self.cfg.arm] = target
        self.pub_command.put(codec.encode(Kind.TARGET, msg.seq, msg.sim_time_s, rows))
        self._published = target.copy()
        self._target = target.copy()
        self.counters["targets"] += 1

    def _after_step(self, step: Step) -> None:
        """The log and the guiding switch a program's step asks for (off the lock)."""
        if step.command:
            self.counters["commands"] += 1
            if step.command != self._last_command:      # a servoJ stream is one line, not 500 a second
                self.log.info("program: %s", step.command)
            self._last_command = step.command
        if step.stopped:
            self._program_stopped(step.stopped)
        if step.guiding is not None:
            self._want_guiding(step.guiding)

    def _program_stopped(self, why: str) -> None:
        with self._lock:
            self.controller.runtime_state = RUNTIME_STOPPED
            self._published = None
        self.counters["program_stops"] += 1
        self.last_program_stop = why
        level = logging.INFO if why == "stopScript" else logging.WARNING
        self.log.log(level, "control program stopped: %s", why)

    def _want_guiding(self, on: bool) -> None:
        self._guiding_wanted = on
        threading.Thread(target=self._switch_guiding, args=(on,), name="guiding", daemon=True).start()

    def _switch_guiding(self, on: bool) -> None:
        """Ask the interaction service to switch hand guiding; the program learns the answer."""
        ok, why = False, f"no interaction service of sampler {self.cfg.sampler_id} answered the guiding switch"
        try:
            for reply in ports.query(self.session, RTDE["guiding"].at(self.cfg.sampler_id),
                                     payload=json.dumps({"guiding": on}).encode(), timeout=self.cfg.guiding_timeout_s):
                if reply.ok is None:
                    why = f"the interaction service refused: {reply.err.payload.to_bytes().decode(errors='replace')}"
                    continue
                answer = json.loads(reply.ok.payload.to_bytes())
                ok = isinstance(answer, dict) and answer.get("guiding") is on
        except (zenoh.ZError, ValueError) as e:
            why = f"guiding switch failed: {e}"
        if ok:
            self.counters["guiding_switches"] += 1
            self.log.info("hand guiding %s (teach mode %s)", "on" if on else "off", "on" if on else "off")
        elif not on:
            # nothing guides the arm that could be switched off: the program may go on
            self.log.info("guiding off: %s (nothing to switch off)", why)
            ok = True
        with self._lock:
            prog = self.program
            step = prog.guiding_switched(self.controller, ok, why) if prog is not None else Step()
        if step.stopped:
            self._program_stopped(step.stopped)

    def _on_interaction_token(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._guiding_reassert = True             # Zenoh's thread: flag only; the loop asks again

    def _start_program(self, text: str, peer) -> None:
        c = self.controller
        with self._lock:
            if c.robot_mode != ROBOT_MODE["RUNNING"]:
                refused = f"robot mode {c.robot_mode}: power on and release the brakes first"
            elif self._last_state is None:
                refused = "no state from the simulator yet"
            else:
                refused = ""
                self.program = ControlProgram(1.0 / self.rate_hz, register_offset(text))
                c.program_loaded = True
                c.runtime_state = RUNTIME_PLAYING
                self._published = None
        if refused:
            self.counters["scripts_refused"] += 1
            self.log.warning("control script from %s not started: %s", peer, refused)
            return
        self.counters["programs"] += 1
        self.log.info("ur_rtde control program from %s running (register offset %d)", peer, self.program.offset)
        self._want_guiding(False)

    # --- connections ---------------------------------------------------------------------------------
    def _accept(self, srv: socket.socket, serve_one) -> None:
        while not self.closing:
            try:
                sock, peer = srv.accept()
            except OSError:
                return                              # the listener closed: the service is ending
            with self._lock:
                kind_count = sum(1 for c in self._connections if (c.session is not None) == (serve_one == self._serve_rtde))
            if kind_count >= self.cfg.max_connections:
                self.rejections.reject("connection", f"{peer}: {kind_count} connections already")
                sock.close()
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            # a send that cannot go on for send_timeout_s fails (the client is not reading); receiving
            # stays blocking without a timeout
            sec = int(self.cfg.send_timeout_s)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO,
                            struct.pack("ll", sec, int((self.cfg.send_timeout_s - sec) * 1e6)))
            threading.Thread(target=serve_one, args=(sock, peer), name=f"client {peer}", daemon=True).start()

    def _drop(self, conn: _Connection) -> None:
        with self._lock:
            if conn in self._connections:
                self._connections.remove(conn)
            if conn.session is not None:
                conn.session.close()
        conn.close()

    @contextlib.contextmanager
    def _connection(self, sock: socket.socket, peer, what: str, session: RtdeSession | None = None):
        """One client's connection, listed while it lasts: a socket error ends it quietly (the client
        went away), and it is dropped however it ends."""
        conn = _Connection(sock, peer, session)
        with self._lock:
            self._connections.append(conn)
        try:
            yield conn
        except OSError as e:
            if not conn.closed:
                self.log.info("%s client %s: %s", what, peer, e)
        finally:
            self._drop(conn)

    def _serve_rtde(self, sock: socket.socket, peer) -> None:
        self.counters["rtde_connections"] += 1
        self.log.info("RTDE client %s connected", peer)
        with self._connection(sock, peer, "RTDE", RtdeSession(self.controller, self.rate_hz)) as conn:
            reader = PackageReader()
            try:
                while not self.closing:
                    data = sock.recv(65536)
                    if not data:
                        break
                    for cmd, payload in reader.feed(data):
                        with self._lock:
                            before = conn.session.counts["refused"]
                            replies = conn.session.handle(cmd, payload)
                            refused = conn.session.counts["refused"] - before
                        if cmd == Cmd.DATA_PACKAGE:
                            self.counters["data_packages_in"] += 1
                        if refused:
                            self.counters["refused"] += refused
                            self.last_refusal = conn.session.last_refusal
                            self.log.warning("RTDE client %s: refused %s", peer, conn.session.last_refusal)
                        if replies:
                            conn.send(b"".join(replies))
            except ProtocolError as e:
                self.rejections.reject("rtde", f"{peer}: {e}")
                conn.send(text_message(f"protocol error: {e}", "adaptive-handling", ERROR, conn.session.version))
        self.log.info("RTDE client %s disconnected", peer)

    def _serve_script(self, sock: socket.socket, peer) -> None:
        """A URScript port: each program (``def name():`` ... a line ``end`` at column 0) that
        comes is ur_rtde's control script, run in its place, or refused (not interpreted)."""
        with self._connection(sock, peer, "script"):
            buf = ""
            while not self.closing:
                data = sock.recv(65536)
                if not data:
                    break
                buf += data.decode("utf-8", "replace")
                if len(buf) > MAX_SCRIPT_CHARS:
                    self.counters["scripts_refused"] += 1
                    self.log.warning("script from %s over %d characters: refused", peer, MAX_SCRIPT_CHARS)
                    break
                while "\nend\n" in "\n" + buf:
                    cut = ("\n" + buf).index("\nend\n") + len("end\n")
                    program, buf = buf[:cut], buf[cut:]
                    if is_rtde_control_script(program):
                        self._start_program(program, peer)
                    else:
                        self.counters["scripts_refused"] += 1
                        first = program.strip().splitlines()[0] if program.strip() else ""
                        self.log.warning("script %r from %s refused: URScript is not interpreted here, only "
                                         "ur_rtde's control script runs (docs/rtde.md)", first[:80], peer)

    def _serve_dashboard(self, sock: socket.socket, peer) -> None:
        self.counters["dashboard_connections"] += 1
        with self._connection(sock, peer, "Dashboard") as conn:
            buf = b""
            conn.send((DASHBOARD_GREETING + "\n").encode())
            while not self.closing:
                data = sock.recv(4096)
                if not data:
                    break
                buf += data
                if len(buf) > 4096 and b"\n" not in buf:
                    self.rejections.reject("dashboard", f"{peer}: a line over 4096 bytes")
                    break
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    with self._lock:
                        answer, close = dashboard_reply(line.decode("utf-8", "replace"), self.controller)
                        restarted = self._dashboard_effect()
                    if restarted:
                        self._want_guiding(False)
                    self.counters["dashboard_commands"] += 1
                    conn.send((answer + "\n").encode())
                    if close:
                        return

    def announce(self) -> None:
        """The token waits for the ports (run): a client that sees it can connect."""

    def _dashboard_effect(self) -> bool:
        """What the Dashboard's modes do to the program (under the lock): stop and power off end it,
        play starts it again from where the arm stands. True when it was started again."""
        c, prog = self.controller, self.program
        if prog is None:
            return False
        if c.runtime_state == RUNTIME_STOPPED and prog.running:
            prog.running = False
            self._published = None
            self.last_program_stop = "stopped from the Dashboard"
            self.counters["program_stops"] += 1
            self.log.info("control program stopped from the Dashboard")
        elif c.runtime_state == RUNTIME_PLAYING and not prog.running:
            self.program = ControlProgram(prog.period_s, prog.offset)
            self._published = None
            self.counters["programs"] += 1
            self.log.info("control program started again from the Dashboard")
            return True
        return False

    # --- the loop --------------------------------------------------------------------------------------
    def stats(self) -> dict:
        c = self.controller
        with self._lock:
            rtde_open = sum(1 for x in self._connections if x.session is not None)
            started = sum(1 for x in self._connections if x.session is not None and x.session.started)
        return dict(**self.base_stats(), sampler_id=self.cfg.sampler_id, arm=self.cfg.arm,
                    controller_version=".".join(map(str, c.version)) if c else None, rate_hz=self.rate_hz,
                    rtde_open=rtde_open, rtde_started=started, last_refusal=self.last_refusal,
                    program_running=bool(self.program is not None and self.program.running),
                    teach_mode=bool(self.program is not None and self.program.teach),
                    last_program_stop=self.last_program_stop,
                    tick_p50_us=float(np.percentile(self._tick_us[-5000:], 50)) if self._tick_us else None,
                    tick_p99_us=float(np.percentile(self._tick_us[-5000:], 99)) if self._tick_us else None,
                    robot_mode=c.robot_mode if c else None, runtime_state=c.runtime_state if c else None)

    def run(self, stop) -> None:
        robot = self._robot(stop)
        if robot is None:
            if not stop.is_set():
                self.log.error("no robot description from sampler %s within %.0f s: the ports stay closed",
                               self.cfg.sampler_id, self.cfg.robot_timeout_s)
            return
        self._open(robot)
        super().announce()                     # alive once the ports are open
        self.publish_stats()
        while not stop.wait(0.02):
            last = self._last_state
            prog = self.program
            if prog is not None and prog.running and last is not None and \
                    time.monotonic() - last > self.cfg.stale_state_s:
                with self._lock:
                    prog.running = False
                self._program_stopped(f"no state for {self.cfg.stale_state_s * 1e3:.0f} ms")
            if self._guiding_reassert:
                self._guiding_reassert = False
                if self._guiding_wanted is not None and prog is not None and prog.running:
                    self._want_guiding(self._guiding_wanted)   # an interaction service (re)started
            self.publish_stats_if_due()

    def close(self) -> None:
        self.closing = True
        for srv in self._listeners:
            srv.close()
        with self._lock:
            conns = list(self._connections)
        for c in conns:
            self._drop(c)
        super().close()


def run(conf: zenoh.Config, cfg: RtdeConfig, stop, log: logging.Logger) -> dict:
    return serve(conf, cfg, log, "RTDE endpoint", lambda session: RtdeService(session, cfg, log), stop, nice=cfg.nice)


def main(argv=None) -> None:
    _, cfg, conf, log, stop = parse("ahl-rtde", __doc__.splitlines()[0], RtdeConfig, argv,
                                    logger=lambda a: f"rtde[{a.sampler_id or 's0'}]")
    run(conf, cfg, stop, log)


if __name__ == "__main__":
    main()
