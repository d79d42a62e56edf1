"""Soak: the full real-time stack for a long run; memory growth, deadline misses and their bursts.

    python -m benchmarks.soak --minutes 30            # the documented soak (not CI)
    python -m benchmarks.soak --minutes 3 --json out.json

Stack: hub + simulator (realtime, 500 Hz, deploy/config/realtime.toml) + PID, and a driver in this
process that sends the PID a new target posture every --target-period-s (the arm keeps moving,
as under hand guiding). Every second the simulator's stats give the deadline counters; every
--sample-s this process reads each service's resident memory (VmRSS). Memory growth is measured
from the end of a warm-up (--warmup-s, at most half the run: measured, the simulator's and the
PID's RSS rise by 10-17 % in the first ~2 minutes, allocator and Zenoh buffers filling, and are
flat after) to the end; the goal is <= 5 %. The slope after the warm-up (KiB/min, least squares)
tells a leak from a plateau. A burst is a run of consecutive
stats seconds with at least one missed deadline (the counters come once a second, so bursts are
resolved to a second).
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np
import zenoh

from shared import keys
from shared.config import DEPLOY_DIR
from lab.harness import ServiceProcess, free_port, wait_port
from shared.stack_client import StackClient, wait_alive

from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config

SID = "soak"


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def bursts(per_second: list[int]) -> dict:
    runs, cur = [], 0
    for v in per_second:
        if v > 0:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    if cur:
        runs.append(cur)
    return dict(seconds_with_misses=int(sum(v > 0 for v in per_second)), bursts=len(runs),
                longest_burst_s=max(runs, default=0), worst_second=max(per_second, default=0))


def soak(minutes: float, target_period_s: float, sample_s: float, warmup_s: float, log_dir: Path) -> dict:
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    settings = str(DEPLOY_DIR / "config" / "realtime.toml")
    procs = {"router": ServiceProcess("services.router", "--listen", hub, log_dir=log_dir)}
    try:
        wait_port(port)
        common = ("--connect", hub, "--settings", settings, "--sampler-id", SID, "--log-level", "WARNING")
        procs["sim"] = ServiceProcess("services.sim", *common, log_dir=log_dir)
        procs["pid"] = ServiceProcess("services.pid", *common, log_dir=log_dir)
        with zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[hub])) as s:
            wait_alive(s, keys.alive(SID, "sim"))
            wait_alive(s, keys.alive(SID, "pid"))
            client = StackClient(s, SID)
            client.wait_state()
            per_second = []
            last = {}

            def on_stats(sample):
                st = json.loads(sample.payload.to_bytes())
                if last:
                    per_second.append((st["missed_deadlines"] - last["missed_deadlines"],
                                       st["late_commands"] - last["late_commands"],
                                       st["brake_events"] - last["brake_events"]))
                last.clear()
                last.update(st)

            sub = s.declare_subscriber(keys.sim_stats(SID), on_stats)
            rng = np.random.default_rng(0)
            home = np.array([0.0, -1.2, 1.2, -1.5, -1.5, 0.0])
            t0 = time.monotonic()
            end = t0 + minutes * 60
            warm_at = t0 + min(warmup_s, minutes * 30)
            rss, warm = [], None
            next_target = next_sample = t0
            while (now := time.monotonic()) < end:
                if now >= next_target:
                    client.target((home + rng.uniform(-0.4, 0.4, 6))[None])
                    next_target += target_period_s
                if now >= next_sample:
                    row = {n: rss_kib(p.pid) for n, p in procs.items() if p.alive()}
                    rss.append((now - t0, row))
                    if warm is None and now >= warm_at:
                        warm = row
                    next_sample += sample_s
                    dead = [n for n, p in procs.items() if not p.alive()]
                    if dead:
                        raise RuntimeError(f"died during the soak: {dead}")
                time.sleep(0.05)
            final = dict(last)
            sub.undeclare()
        end_rss = rss[-1][1]
        growth = {n: 100.0 * (end_rss[n] - warm[n]) / warm[n] for n in warm}
        after = [(t, row) for t, row in rss if t >= min(warmup_s, minutes * 30)]
        slope = {n: float(np.polyfit([t for t, _ in after], [row[n] for _, row in after], 1)[0] * 60)
                 if len(after) > 2 else 0.0 for n in warm}
        missed = [m for m, _, _ in per_second]
        late = [x for _, x, _ in per_second]
        return dict(minutes=minutes, ticks=final.get("tick"), wall_s=final.get("wall_s"),
                    rss_kib_warm=warm, rss_kib_end=end_rss, rss_growth_pct=growth, rss_slope_kib_per_min=slope,
                    memory_goal_met=all(g <= 5.0 for g in growth.values()),
                    missed_deadlines=final.get("missed_deadlines"), late_commands=final.get("late_commands"),
                    brake_events=final.get("brake_events"), latency_p50_us=final.get("latency_p50_us"),
                    latency_p99_us=final.get("latency_p99_us"), missed_bursts=bursts(missed), late_bursts=bursts(late),
                    rss_series=rss)
    finally:
        for p in reversed(list(procs.values())):
            p.stop()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--target-period-s", type=float, default=2.0)
    ap.add_argument("--sample-s", type=float, default=5.0)
    ap.add_argument("--warmup-s", type=float, default=120.0, help="memory growth is measured from here (at most half the run)")
    ap.add_argument("--log-dir", type=Path, default=Path("/tmp"))
    ap.add_argument("--json", type=Path, default=None, help="write the full result (with the RSS series) here")
    args = ap.parse_args()
    r = soak(args.minutes, args.target_period_s, args.sample_s, args.warmup_s, args.log_dir)
    if args.json:
        args.json.write_text(json.dumps(r, indent=2))
    print(f"soak {r['minutes']:.1f} min: {r['ticks']} ticks in {r['wall_s']:.0f} s")
    for n in r["rss_kib_warm"]:
        print(f"  {n:7s} RSS {r['rss_kib_warm'][n] / 1024:7.1f} -> {r['rss_kib_end'][n] / 1024:7.1f} MiB "
              f"({r['rss_growth_pct'][n]:+.2f} %, {r['rss_slope_kib_per_min'][n]:+.1f} KiB/min after warm-up)")
    print(f"  memory goal (<= 5 %) met: {r['memory_goal_met']}")
    print(f"  missed deadlines {r['missed_deadlines']}, bursts {r['missed_bursts']}")
    print(f"  late commands {r['late_commands']}, bursts {r['late_bursts']}; brake events {r['brake_events']}")
    print(f"  state->torque latency p50 {r['latency_p50_us']:.0f} us, p99 {r['latency_p99_us']:.0f} us")


if __name__ == "__main__":
    main()
