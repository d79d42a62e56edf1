"""Foundation benchmarks B1 (lockstep throughput) and B2 (real-time 500 Hz), see docs/benchmarks.md.

    python -m benchmarks.bench_foundation            # both, B2 for 60 s; B1 at the deploy layout
    python -m benchmarks.bench_foundation --b1 --arms 64 512 --stacks 1 2
    python -m benchmarks.bench_foundation --b2 --seconds 60
    python -m benchmarks.bench_foundation --profiles ideal ur5   # each profile, and ur5 / ideal

B1: robot-steps/s of N stacks of separate sim and PID processes over Zenoh (lockstep, all at once)
against the same PID core and physics (N x K arms) stepped in one process on one thread without
Zenoh, in the same run; prints the ratio. Default: the deploy layout (deploy/config/collect.toml).
B2: a real-time stack at 500 Hz: achieved rate, state-to-torque latency p50/p99 and missed
deadlines, beside raw Zenoh ping-pong round trips of the same message size, back to back and paced
at the control period, each repeated (median and spread), and their ratios.
With several robot profiles each runs in turn; the cost of one profile's physics and sensing is the
ratio of its figures to the first profile's, in the same run.
"""
import argparse
import os
import time

import numpy as np
import zenoh

from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig
from services.sim.parts import simulator
from shared.deploy_defaults import collect_layout
from shared import codec, keys
from shared.ur5.profiles import profile as profile_of
from lab.harness import ServiceProcess, free_port, wait_port
from shared.stack_client import wait_alive
from lab.harness import StatsWatch
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config


PINGPONG_REPEATS = 3   # B2: each raw baseline this many times, interleaved


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads), from /proc."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def in_process_steps_per_s(arms: int, seconds: float, profile: str = "ideal") -> tuple[float, float]:
    """What the services do per tick, in one process: measure (encoders, torque sensing), control,
    step. (robot-steps/s, CPU us per tick of the loop: the models built before are not in it)."""
    sim = simulator(SimConfig(arms=arms, profile=profile))
    pid = PidCore(PidConfig(profile=profile), arms)
    dt = sim.cfg.control_period_s

    def tick():
        sim.measured_tau()
        sim.step(pid.update(sim.measured_q(), sim.qd, dt))

    for _ in range(50):
        tick()
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            tick()
        n += 100
    return arms * n / (time.perf_counter() - t0), 1e6 * (time.process_time() - c0) / n


class Stack:
    """Router + sim + PID as processes on loopback, and a session of our own."""

    def __init__(self, sid: str, *sim_args: str, profile: str = "ideal"):
        port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.procs = [ServiceProcess("services.router", "--listen", self.endpoint)]
        wait_port(port)
        common = ("--connect", self.endpoint, "--sampler-id", sid, "--log-level", "WARNING")
        self.session = None
        try:
            self.procs.append(ServiceProcess("services.sim", *common, "--profile", profile, *sim_args))
            self.procs.append(ServiceProcess("services.pid", *common, "--profile", profile))
            self.session = zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[self.endpoint]))
            wait_alive(self.session, keys.alive(sid, "sim"))
            wait_alive(self.session, keys.alive(sid, "pid"))
            self.stats = StatsWatch(self.session, keys.sim_stats(sid))
        except BaseException:
            self.close()
            raise

    def close(self):
        if self.session is not None:
            self.session.close()
        for p in reversed(self.procs):
            p.stop()


def zenoh_steps_per_s(arms: int, seconds: float, profile: str = "ideal", stacks: int = 1) -> tuple[float, float, float]:
    """(robot-steps/s of all stacks together, sim CPU us per tick, PID CPU us per tick: the mean of
    the stacks')."""
    started = []
    try:
        for n in range(stacks):
            started.append(Stack(f"b{n}", "--arms", str(arms), "--stats-period-s", "0.25", profile=profile))
        for st in started:
            st.stats.wait(lambda s: s["tick"] > 200)
        a = [st.stats.wait(fresh=True) for st in started]       # all stacks running: the window starts
        cpu_a = [(cpu_s(st.procs[1].pid), cpu_s(st.procs[2].pid)) for st in started]
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            time.sleep(0.05)
        b = [st.stats.wait(fresh=True, timeout_s=30) for st in started]
        cpu_b = [(cpu_s(st.procs[1].pid), cpu_s(st.procs[2].pid)) for st in started]
        rate = sum(arms * (y["tick"] - x["tick"]) / (y["wall_s"] - x["wall_s"]) for x, y in zip(a, b))
        # CPU us per tick of each stack's sim (0) and PID (1), averaged over the stacks
        per_tick = np.mean([[1e6 * (cb[j] - ca[j]) / (y["tick"] - x["tick"]) for j in (0, 1)]
                            for ca, cb, x, y in zip(cpu_a, cpu_b, a, b)], axis=0)
        return rate, float(per_tick[0]), float(per_tick[1])
    finally:
        for st in started:
            st.close()


def b1(arm_counts, seconds, profile="ideal", stack_counts=(1,)):
    print(f"B1 lockstep, profile {profile}: robot-steps/s (K arms x ticks/s, all stacks); load average "
          f"{os.getloadavg()[0]:.1f}")
    print(f"{'stacks':>6} {'K':>5} {'in-process':>12} {'over Zenoh':>12} {'ratio':>7}   CPU us/tick: {'in-proc':>8} "
          f"{'sim':>7} {'PID':>7}")
    rows = []
    for stacks in stack_counts:
        for k in arm_counts:
            base, base_cpu = in_process_steps_per_s(stacks * k, seconds, profile)
            over, sim_cpu, pid_cpu = zenoh_steps_per_s(k, seconds, profile, stacks)
            rows.append((stacks, k, base, over, over / base))
            print(f"{stacks:>6} {k:>5} {base:>12.0f} {over:>12.0f} {over / base:>7.2f}   {'':>12} {base_cpu:>8.0f} "
                  f"{sim_cpu:>7.0f} {pid_cpu:>7.0f}", flush=True)
    return rows


def pingpong(endpoint: str, size: int, count: int = 5000, period_s: float = 0.0) -> dict:
    echo = ServiceProcess("benchmarks.pingpong", "echo", "--connect", endpoint)
    try:
        ping = ServiceProcess("benchmarks.pingpong", "ping", "--connect", endpoint, "--size", str(size),
                              "--count", str(count), "--period-s", str(period_s))
        ping.proc.wait(120)
        line = ping.output().strip().splitlines()[-1]          # "p50_us=... p99_us=..."
        return {k: float(v) for k, v in (kv.split("=") for kv in line.split())}
    finally:
        echo.stop()


def b2(seconds: float, arms: int = 1, profile: str = "ideal") -> dict:
    print(f"B2 real time, profile {profile}: {seconds:.0f} s at 500 Hz, K = {arms}; load average {os.getloadavg()[0]:.1f}")
    stack = Stack("b2", "--arms", str(arms), "--clock-mode", "realtime", profile=profile)
    try:
        a = stack.stats.wait(lambda s: s["tick"] > 500)
        b = stack.stats.wait(lambda s: s["wall_s"] > a["wall_s"] + seconds, timeout_s=seconds + 30)
        ticks = b["tick"] - a["tick"]
        rate = ticks / (b["wall_s"] - a["wall_s"])
        missed = b["missed_deadlines"] - a["missed_deadlines"]
        late = b["late_commands"] - a["late_commands"]
        print(f"  achieved rate      {rate:.2f} Hz (goal >= 499.5)")
        print(f"  latency p50 / p99  {b['latency_p50_us']:.0f} / {b['latency_p99_us']:.0f} us "
              f"(state published -> torque received; goal: p99 <= 1000)")
        print(f"  missed deadlines   {missed} of {ticks} ({100 * missed / max(ticks, 1):.3f} %, goal <= 0.1 %)")
        print(f"  late commands      {late} ({100 * late / max(ticks, 1):.3f} %)")
        size = codec.message_size(codec.Kind.STATE, arms)
        # The raw baselines, each taken PINGPONG_REPEATS times, interleaved (a VM's round trip varies
        # by up to 3x between runs minutes apart): the median is compared with, the spread reported.
        # Paced at the control period, both ends idle between exchanges, as the simulator and the PID
        # do (the wake-up from idle is part of every real-time round trip).
        period = profile_of(profile).control_period_s
        back, paced = [], []
        for _ in range(PINGPONG_REPEATS):
            back.append(pingpong(stack.endpoint, size))
            paced.append(pingpong(stack.endpoint, size, count=int(min(seconds, 4.0) / period), period_s=period))
        ping_p50, paced_p50 = (float(np.median([r["p50_us"] for r in rs])) for rs in (back, paced))
        spread = lambda rs: f"{min(r['p50_us'] for r in rs):.0f}-{max(r['p50_us'] for r in rs):.0f}"   # noqa: E731
        print(f"  raw Zenoh ping-pong, {size} B, back to back: p50 {ping_p50:.0f} us (median of {PINGPONG_REPEATS}, "
              f"spread {spread(back)}), p99 {float(np.median([r['p99_us'] for r in back])):.0f} us")
        print(f"  state-to-torque p50 / back-to-back ping-pong p50: {b['latency_p50_us'] / ping_p50:.2f} (goal <= 1.5)")
        print(f"  raw Zenoh ping-pong paced at {1 / period:.0f} Hz: p50 {paced_p50:.0f} us (median of {PINGPONG_REPEATS}, "
              f"spread {spread(paced)}), p99 {float(np.median([r['p99_us'] for r in paced])):.0f} us")
        print(f"  state-to-torque p50 / paced ping-pong p50: {b['latency_p50_us'] / paced_p50:.2f}")
        return dict(rate_hz=rate, p50_us=b["latency_p50_us"], p99_us=b["latency_p99_us"], missed=missed, ticks=ticks,
                    ping_p50_us=ping_p50, paced_ping_p50_us=paced_p50)
    finally:
        stack.close()


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--b1", action="store_true")
    p.add_argument("--b2", action="store_true")
    samplers0, arms0 = collect_layout()
    p.add_argument("--arms", type=int, nargs="+", default=[arms0], help="B1: arms per stack (default: the deploy layout)")
    p.add_argument("--stacks", type=int, nargs="+", default=[samplers0],
                   help="B1: stacks run at once (default: the deploy layout, deploy/config/collect.toml)")
    p.add_argument("--b1-seconds", type=float, default=5.0)
    p.add_argument("--seconds", type=float, default=60.0, help="B2 duration")
    p.add_argument("--profiles", nargs="+", default=["ideal"], help="robot profiles, each in turn (shared/ur5/profiles.py)")
    args = p.parse_args()
    both = not (args.b1 or args.b2)
    rows, rt = {}, {}
    for profile in args.profiles:
        if args.b1 or both:
            rows[profile] = b1(args.arms, args.b1_seconds, profile, args.stacks)
        if args.b2 or both:
            rt[profile] = b2(args.seconds, profile=profile)
    if len(args.profiles) > 1:
        first = args.profiles[0]
        for profile in args.profiles[1:]:
            for (stacks, k, base, over, _), (_, _, base0, over0, _) in zip(rows.get(profile, []), rows.get(first, [])):
                print(f"B1 {stacks} x {k}: {profile} / {first}: in-process {base / base0:.2f}, over Zenoh "
                      f"{over / over0:.2f}")
            if profile in rt and first in rt:
                print(f"B2: {profile} / {first}: rate {rt[profile]['rate_hz'] / rt[first]['rate_hz']:.3f}, "
                      f"latency p50 {rt[profile]['p50_us'] / rt[first]['p50_us']:.2f}")


if __name__ == "__main__":
    main()
