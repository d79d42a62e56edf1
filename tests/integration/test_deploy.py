"""deploy/ahl starts a sampler stack and its RTDE endpoint, records their PIDs and stops exactly those."""
import os
import socket
import subprocess
import time
from pathlib import Path

import pytest

from shared import keys
from lab.harness import free_port
from shared.stack_client import StackClient, wait_alive
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.integration


def _gone(pid: int) -> bool:
    """The process has exited (reaped first: the test run is its subreaper once its shell is gone)."""
    try:
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _wait_gone(pid: int, timeout_s: float = 30.0) -> bool:
    """The process has exited within timeout_s (a SIGKILLed one may take a moment to be reaped)."""
    deadline = time.monotonic() + timeout_s
    while not _gone(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _ahl(env, *args):
    return subprocess.run([str(ROOT / "deploy" / "ahl"), *args], env=env, capture_output=True, text=True, timeout=60)


def test_stack_script_starts_and_stops_exactly_its_processes(tmp_path):
    import zenoh
    port = free_port()
    env = dict(os.environ, AHL_RUN_DIR=str(tmp_path), AHL_HUB_PORT=str(port))
    bystander = subprocess.Popen(["sleep", "60"])
    try:
        assert _ahl(env, "hub", "start").returncode == 0
        r = _ahl(env, "stack", "start", "dep", "--arms", "2")
        assert r.returncode == 0, r.stderr
        r = _ahl(env, "rtde", "start", "dep", "--host", "127.0.0.26")
        assert r.returncode == 0, r.stderr
        pids = {p.stem: int(p.read_text()) for p in (tmp_path / "pids").glob("*.pid")}
        assert set(pids) == {"hub", "sim-dep", "pid-dep", "rtde-dep"}
        with zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[f"tcp/127.0.0.1:{port}"])) as s:
            wait_alive(s, keys.alive("dep", "sim"))
            wait_alive(s, keys.alive("dep", "pid"))
            assert StackClient(s, "dep").wait_state(timeout_s=20).arms == 2
            wait_alive(s, keys.rtde_alive("dep"), 60)         # its RTDE port is open then
        socket.create_connection(("127.0.0.26", 30004), timeout=5).close()
        assert "sim-dep running" in _ahl(env, "status").stdout
        assert _ahl(env, "rtde", "stop", "dep").returncode == 0
        assert _ahl(env, "stack", "stop", "dep").returncode == 0
        assert _ahl(env, "stop", "hub").returncode == 0
        for name, pid in pids.items():
            assert _wait_gone(pid), f"{name} (pid {pid}) still running"
        assert bystander.poll() is None  # untouched
        assert not list((tmp_path / "pids").glob("*.pid"))
    finally:
        _ahl(env, "stop-all")
        bystander.kill()
