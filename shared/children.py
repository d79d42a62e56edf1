"""Child processes that end with the process that started them.

``spawn(cmd)`` starts cmd in a process group of its own, with the parent-death signal set
(``setpriv --pdeathsig TERM``, util-linux, where present): when the parent dies, even by kill -9,
the kernel sends the child SIGTERM. ``stop(proc)`` terminates the whole group (grandchildren too),
then kills what is left. The death signal follows the *thread* that spawned the child: spawn from
a thread that lives as long as the child is wanted (the main thread, as every user here does).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess

_SETPRIV = shutil.which("setpriv")


def with_death_signal(cmd: list[str]) -> list[str]:
    """cmd prefixed so that it gets SIGTERM when its parent dies (unchanged where setpriv is missing)."""
    return [_SETPRIV, "--pdeathsig", "TERM", "--", *cmd] if _SETPRIV else list(cmd)


def spawn(cmd: list[str], **popen_kwargs) -> subprocess.Popen:
    """Popen(cmd) in its own process group, ending with its parent (see the module docstring)."""
    return subprocess.Popen(with_death_signal([str(c) for c in cmd]), start_new_session=True, **popen_kwargs)


def stop(proc: subprocess.Popen, timeout_s: float = 5.0, sig=signal.SIGTERM) -> int | None:
    """Signal proc's process group, wait up to timeout_s, then SIGKILL the group; returns the exit code."""
    def signal_group(s):
        try:
            os.killpg(proc.pid, s)
        except (ProcessLookupError, PermissionError):
            pass
    if proc.poll() is None:
        signal_group(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            signal_group(signal.SIGKILL)
            proc.wait(timeout_s)
    signal_group(signal.SIGKILL)   # anything the child left in its group
    return proc.returncode
