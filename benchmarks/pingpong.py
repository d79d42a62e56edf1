"""Raw Zenoh ping-pong (the floor any service exchange sits on): `echo` and `ping` roles."""
import argparse
import time

import numpy as np
import zenoh

from shared import keys
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args

# Benchmark-private keys: not part of the system's protocol.
PING, PONG = keys.bench_ping(), keys.bench_pong()


def echo(session):
    """Answer every ping until killed (blocking receive: no Python callback, no polling)."""
    pub = session.declare_publisher(PONG, congestion_control=zenoh.CongestionControl.BLOCK,
                                    priority=zenoh.Priority.REAL_TIME, express=True)
    sub = session.declare_subscriber(PING, zenoh.handlers.FifoChannel(64))
    token = session.liveliness().declare_token("bench/echo")  # noqa: F841 (kept alive)
    while True:
        pub.put(sub.recv().payload.to_bytes())


def _wait_until(deadline: float) -> None:
    """Sleep, then spin the last 0.3 ms: the simulator's real-time tick wait (services/sim/main.py)."""
    remaining = deadline - time.monotonic()
    if remaining > 3e-4:
        time.sleep(remaining - 3e-4)
    while time.monotonic() < deadline:
        pass


def ping(session, count, size, period_s=0.0):
    """Round-trip times in seconds of `count` messages of `size` bytes: back to back, or one every
    period_s (paced like the simulator's ticks: both processes idle between exchanges)."""
    pub = session.declare_publisher(PING, congestion_control=zenoh.CongestionControl.BLOCK,
                                    priority=zenoh.Priority.REAL_TIME, express=True)
    sub = session.declare_subscriber(PONG, zenoh.handlers.FifoChannel(64))
    deadline = time.monotonic() + 20
    while not any(r.ok is not None for r in session.liveliness().get("bench/echo", timeout=1.0)):
        if time.monotonic() > deadline:
            raise TimeoutError("no echo")
    msg = b"\0" * size
    rtt = np.empty(count)
    deadline = time.monotonic()
    for i in range(count + 200):
        if period_s > 0:
            deadline += period_s
            _wait_until(deadline)
        t = time.perf_counter()
        pub.put(msg)
        sub.recv()
        if i >= 200:  # warm-up excluded
            rtt[i - 200] = time.perf_counter() - t
    return rtt


def main():
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["echo", "ping"])
    p.add_argument("--count", type=int, default=5000)
    p.add_argument("--size", type=int, default=216)
    p.add_argument("--period-s", type=float, default=0.0, help="one ping every so long (0: back to back)")
    add_zenoh_args(p)
    args = p.parse_args()
    with zenoh.open(zenoh_config_from_args(args)) as s:
        if args.role == "echo":
            echo(s)
        else:
            r = ping(s, args.count, args.size, args.period_s) * 1e6
            print(f"p50_us={np.percentile(r, 50):.1f} p99_us={np.percentile(r, 99):.1f}")


if __name__ == "__main__":
    main()
