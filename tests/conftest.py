"""Test tiers and process hygiene for the whole suite.

* Tiers: tests under tests/integration/ start real processes and carry the ``integration`` marker
  (set here for the whole directory, and in each module); everything else is the fast tier
  (``pytest -m "not integration"``), which may start no process at all: a test of that tier that
  tries (subprocess, os.fork, os.posix_spawn) fails at once. ``git`` is the one exception (a
  dataset manifest records ``git describe``).
* Hygiene: pytest becomes a child subreaper (prctl PR_SET_CHILD_SUBREAPER), so every process a test
  starts, and every process those start, stays our descendant even when its parent dies. At the
  end of the session any that is still alive is listed, killed, and fails the run.
"""
import ctypes
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

import shared  # noqa: F401  (its environment set-up comes before the tests import MuJoCo)

PR_SET_CHILD_SUBREAPER = 36
INTEGRATION_DIR = Path(__file__).parent / "integration"
ALLOWED_IN_FAST_TIER = {"git"}


def _become_subreaper() -> bool:
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _children(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of the live (non-zombie) children of pid."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[1]) != pid:
                continue
            if fields[0] == "Z":
                os.waitpid(int(d.name), os.WNOHANG)   # reap: it was ours
                continue
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
            out.append((int(d.name), cmd))
        except (OSError, ValueError, IndexError, ChildProcessError):
            continue
    return out


def pytest_configure(config):
    config._ahl_subreaper = _become_subreaper()
    _warm_matplotlib()


def _warm_matplotlib() -> None:
    """Build matplotlib's font cache now, outside any test: with an empty cache (a fresh machine)
    its first use runs fc-list, which the fast tier's no-process rule would refuse."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.font_manager  # noqa: F401
    except ImportError:
        pass


def pytest_collection_modifyitems(config, items):
    for item in items:
        if INTEGRATION_DIR in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.integration)


def pytest_sessionfinish(session, exitstatus):
    me = os.getpid()
    deadline = time.monotonic() + 10.0
    left = _children(me)
    while left and time.monotonic() < deadline:   # a process that is shutting down gets its time
        time.sleep(0.1)
        left = _children(me)
    if not left:
        return
    print("\nprocesses still running after the tests (killed now):")
    for pid, cmd in left:
        print(f"  {pid}: {cmd[:200]}")
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    session.exitstatus = pytest.ExitCode.TESTS_FAILED


class _NoProcesses:
    """Installed around a fast-tier test: starting a process raises."""

    def __init__(self, monkeypatch, nodeid):
        self.nodeid = nodeid
        real_popen_init = subprocess.Popen.__init__

        def popen_init(popen, args, *a, **kw):
            argv = [args] if isinstance(args, (str, bytes)) else list(args)
            name = os.path.basename(str(argv[0])) if argv else ""
            if name not in ALLOWED_IN_FAST_TIER:
                raise AssertionError(f"{nodeid} starts a process ({argv[:3]}): mark it integration "
                                     f"(move it to tests/integration/)")
            real_popen_init(popen, args, *a, **kw)

        def refuse(*a, **kw):
            raise AssertionError(f"{nodeid} starts a process: mark it integration (move it to tests/integration/)")

        monkeypatch.setattr(subprocess.Popen, "__init__", popen_init)
        monkeypatch.setattr(os, "fork", refuse)
        monkeypatch.setattr(os, "posix_spawn", refuse)
        monkeypatch.setattr(os, "posix_spawnp", refuse)


@pytest.fixture(autouse=True)
def _fast_tier_starts_no_process(request, monkeypatch):
    if request.node.get_closest_marker("integration") is None:
        _NoProcesses(monkeypatch, request.node.nodeid)
    yield
