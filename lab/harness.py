"""The process harness of tests, benchmarks, experiments and demos: service processes, a hub, a stack.

Processes are started by exec (never a fork of a process holding a Zenoh session), each in a process
group of its own and with the parent-death signal set (shared.children): they end with the process
that started them, kill -9 included.

    hub = Hub(log_dir)                                   # a router on a free loopback port
    p = ServiceProcess("services.sim", "--connect", hub.endpoint, log_dir=d)
    stack = Stack(arms=4, realtime=True)                 # hub + sim + PID (+ model server), a session
    watch = StatsWatch(session, keys.sim_stats("s0")); watch.wait(lambda s: s["tick"] > 100)
"""
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from shared import children, codec, keys
from shared.codec import STATUS_EPOCH
from shared.config import REPO_ROOT
from shared.net import free_port, wait_port  # noqa: F401  (re-exported: tests and benchmarks)
from shared.service import decode_stats
from shared.stack_client import StackClient, wait_alive
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config

REALTIME_SETTINGS = REPO_ROOT / "deploy" / "config" / "realtime.toml"
SAMPLER_SETTINGS = REPO_ROOT / "deploy" / "config" / "sampler.toml"


class ServiceProcess:
    """A service started as `python -m <module> args...`, its output in a log file."""

    def __init__(self, module: str, *args: str, log_dir: Path | None = None, name: str | None = None,
                 prefix: tuple = ()):
        """prefix: a command that execs the rest (e.g. `ip netns exec NS`), so pid stays Python's."""
        self.name = name or module.rsplit(".", 1)[-1]
        self.log_path = Path(log_dir or "/tmp") / f"{self.name}-{os.getpid()}-{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH", "")]))
        self.proc = children.spawn([*prefix, sys.executable, "-m", module, *map(str, args)], cwd=REPO_ROOT,
                                   env=env, stdout=self._log, stderr=subprocess.STDOUT)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout_s: float = 10.0, sig=signal.SIGTERM) -> int:
        """Signal the service, wait for it to shut down, kill it after timeout_s; then whatever it
        left in its process group."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        children.stop(self.proc, 1.0)
        self._log.close()
        return self.proc.returncode

    def kill9(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)


def start_stack(start, session, sid, *sim_args, profile="ideal", alive_timeout_s=120.0):
    """A sampler stack (simulator + PID, both on the robot profile) under sid, started with
    start(module, *args, name=...) (the tests' ``services`` fixture); returns (sim, pid) once both
    liveliness tokens are seen."""
    sim = start("services.sim", "--sampler-id", sid, "--profile", profile, *sim_args, name=f"sim-{sid}")
    pid = start("services.pid", "--sampler-id", sid, "--profile", profile, name=f"pid-{sid}")
    # generous: a simulator of hundreds of arms beside a CPU hog takes ~30 s to build its model
    wait_alive(session, keys.alive(sid, "sim"), alive_timeout_s)
    wait_alive(session, keys.alive(sid, "pid"), alive_timeout_s)
    return sim, pid


class Hub:
    """A router (services.router) on 127.0.0.1:<free port>; ``endpoint`` is what the others connect to."""

    def __init__(self, log_dir: Path | None = None, port: int | None = None):
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.proc = ServiceProcess("services.router", "--listen", self.endpoint, log_dir=log_dir)
        wait_port(self.port)

    def session(self) -> zenoh.Session:
        return zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[self.endpoint]))

    def stop(self) -> None:
        self.proc.stop()


class StatsWatch:
    """Keep the newest JSON stats message of a service."""

    def __init__(self, session: zenoh.Session, key: str):
        self._lock = threading.Lock()
        self.latest: dict | None = None
        self.received = 0
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        try:
            stats = decode_stats(sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self.latest = stats
            self.received += 1

    def wait(self, predicate=lambda s: True, timeout_s: float = 20.0, fresh: bool = False) -> dict:
        """The newest stats that satisfy predicate. fresh: only stats published after this call - the
        second message to arrive after it (the first may have been on its way already), so a counter
        asserted on it counts everything that happened before the call."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            first = self.received + (2 if fresh else 0)
        while time.monotonic() < deadline:
            with self._lock:
                s, n = self.latest, self.received
            if s is not None and n >= first and predicate(s):
                return s
            time.sleep(0.02)
        raise TimeoutError(f"stats never satisfied the condition{' (fresh)' if fresh else ''}; last: {self.latest}")

    def close(self) -> None:
        self._sub.undeclare()


class Tap:
    """Raw messages of one key while switched on (decoded afterwards, off the hot path)."""

    def __init__(self, session, key):
        self.raw, self.on = [], False
        self._sub = session.declare_subscriber(key, self._cb)

    def _cb(self, sample):
        if self.on:
            self.raw.append(sample.payload.to_bytes())

    def decoded(self, kind):
        out = []
        for r in self.raw:
            try:
                out.append(codec.decode(r, kind))
            except codec.CodecError:
                pass
        return out

    def close(self):
        self._sub.undeclare()


class Stack:
    """A hub, one sim + PID (any clock, on a robot profile), optionally a model server; interaction
    services on demand."""

    def __init__(self, arms=1, scenario="", payload_kg=0.0, model_dir=None, realtime=True, sid="x0",
                 log_dir=None, sim_args=(), profile="ideal"):
        self.arms, self.sid, self.profile = arms, sid, profile
        self.model_dir = None if model_dir is None else Path(model_dir)
        self.log_dir = Path(log_dir or REPO_ROOT / "runs" / "harness")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs, self.session, self.client, self.hub, self.interaction = [], None, None, None, None
        try:
            self.hub = Hub(self.log_dir)
            settings = REALTIME_SETTINGS if realtime else SAMPLER_SETTINGS
            sim = ["--settings", settings, "--sampler-id", sid, "--profile", profile, "--arms", arms,
                   "--payload-kg", payload_kg, *sim_args]
            if scenario:
                sim += ["--scenario", scenario]
            self.procs.append(self.start("services.sim", *sim))
            self.procs.append(self.start("services.pid", "--settings", settings, "--sampler-id", sid, "--profile", profile))
            if model_dir is not None:
                self.procs.append(self.start("services.model_server", "--model-dir", model_dir))
            self.session = self.hub.session()
            for k in (keys.alive(sid, "sim"), keys.alive(sid, "pid")) + ((keys.model_alive(),) if model_dir else ()):
                wait_alive(self.session, k, 90)
            self.client = StackClient(self.session, sid)
            self.client.wait_state(timeout_s=30)
        except BaseException:
            self.close()
            raise

    def start(self, module, *args):
        return ServiceProcess(module, "--connect", self.hub.endpoint, *[str(a) for a in args], log_dir=self.log_dir)

    def start_interaction(self, thresholds, model="", nominal=False, nominal_payload_kg=0.0, extra=()):
        """An interaction service on this stack (learned model from the model server, or the nominal
        analytic one); returns once its liveliness token is up."""
        self.stop_interaction()
        common = ["--sampler-id", self.sid, "--thresholds-nm", ",".join(f"{t:g}" for t in thresholds), *extra]
        if nominal:
            common += ["--model-source", "nominal", "--declared-payload-kg", nominal_payload_kg]
        else:
            common += ["--torque-model", model]
            if self.model_dir is not None:     # the key the models of this directory are signed with
                common += ["--trust-key-file", self.model_dir / "model.key"]
        self.interaction = self.start("services.interaction", *common)
        wait_alive(self.session, keys.interaction_alive(self.sid), 90)
        return self.interaction

    def stop_interaction(self):
        if self.interaction is not None:
            self.interaction.stop()
            self.interaction = None

    def teleport_and_wait_active(self, postures, timeout_s=90.0):
        """Teleport every arm and wait until the interaction service has re-latched the posture and
        settled (stats: one more teleport reset, not holding). Stats come once a second and the settle
        takes 0.6 s, so a stats message showing the new reset and no hold comes after the settle."""
        postures = np.asarray(postures, float).reshape(self.arms, 6)
        watch = StatsWatch(self.session, keys.interaction_stats(self.sid))
        try:
            before = watch.wait(timeout_s=timeout_s, fresh=True)["teleport_resets"]
            epoch = self.client.newest()["status"][:, STATUS_EPOCH].copy()
            self.client.wrench(np.zeros((self.arms, 6)))
            self.client.teleport(postures)
            self.client.wait_state(timeout_s=30, predicate=lambda s: (s["status"][:, STATUS_EPOCH] > epoch).all())
            watch.wait(lambda x: x["teleport_resets"] > before and not x["holding"], timeout_s)
        finally:
            watch.close()

    def close(self):
        if self.session is not None:
            try:
                if self.client is not None:
                    self.client.wrench(np.zeros((self.arms, 6)))
                    self.client.close()
            finally:
                self.session.close()
        self.stop_interaction()
        for p in reversed(self.procs):
            p.stop()
        if self.hub is not None:
            self.hub.stop()
