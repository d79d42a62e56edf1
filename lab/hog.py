"""A CPU hog: keeps N cores busy until it is stopped (load for tests and benchmarks).

    python -m lab.hog [--workers 2] [--seconds 0 (= until SIGTERM)]

Each worker is a process spinning in pure Python; they end with the hog (the parent-death signal
of shared.children), SIGTERM or kill -9 of the hog included.
"""
import argparse
import signal
import sys
import time
from dataclasses import dataclass, field

from lab import add_other_config_args, config_or_exit
from shared import children
from shared.config import require


@dataclass(frozen=True)
class HogConfig:
    """`python -m lab.hog`."""
    workers: int = field(default=2, metadata={"help": "busy processes"})
    seconds: float = field(default=0.0, metadata={"help": "how long (0: until SIGTERM)"})

    def __post_init__(self):
        require(self.workers >= 0, f"workers must be >= 0, got {self.workers}")


def spin(seconds: float) -> None:
    end = time.monotonic() + seconds if seconds > 0 else float("inf")
    x = 0
    while time.monotonic() < end:
        for _ in range(100_000):
            x += 1


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.hog", description=__doc__.splitlines()[0])
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    add_other_config_args(p, HogConfig)
    a = p.parse_args(argv)
    cfg = config_or_exit(p, HogConfig, a)
    if a.worker:
        spin(cfg.seconds)
        return 0
    procs = [children.spawn([sys.executable, "-m", "lab.hog", "--worker", "--seconds", str(cfg.seconds)])
             for _ in range(cfg.workers)]
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    try:
        while not stopping and any(pr.poll() is None for pr in procs):
            time.sleep(0.1)
    finally:
        for pr in procs:
            children.stop(pr, 2.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
