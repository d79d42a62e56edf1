"""Recorder CPU time per published sample and its lag behind real time, at 1, 8 and 64 arms, 500 Hz.

    python benchmarks/bench_recorder.py [--arms 1,8,64] [--duration-s 10] [--rate-hz 500]

For each K: a router, a recorder (--save to a temp .rrd) and this process as a synthetic simulator
publishing STATE + TORQUE messages of K arms at rate_hz, paced to the wall clock. The recorder's
CPU time comes from /proc/<pid>/stat (user + system); its lag is how long after the publisher's
last message the recorder has flushed and exited (what it still had to do), plus its drain time.
"""
import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from shared import codec, keys  # noqa: E402
from shared.codec import Kind  # noqa: E402
from shared.stack_client import wait_alive  # noqa: E402
from shared.zenoh_cli import zenoh_config  # noqa: E402
from shared.net import free_port  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def run_one(arms: int, duration_s: float, rate_hz: float, tmp: Path, extra: list[str]) -> dict:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    router = subprocess.Popen([sys.executable, "-m", "services.router", "--listen", ep], cwd=ROOT, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rrd = tmp / f"bench_{arms}.rrd"
    rec = subprocess.Popen([sys.executable, "-m", "services.recorder", "--connect", ep, "--sampler-ids", "s0",
                            "--save", str(rrd), "--log-level", "WARNING", *extra], cwd=ROOT, env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(0.5)
        conf = zenoh_config(None, "peer", [ep], ["tcp/127.0.0.1:0"], True)
        with zenoh.open(conf) as session:
            wait_alive(session, keys.alive("s0", "recorder"), 60)
            opts = dict(congestion_control=zenoh.CongestionControl.BLOCK)
            ps, pt = session.declare_publisher(keys.sim_state("s0"), **opts), session.declare_publisher(keys.pid_torque("s0"), **opts)
            rng = np.random.default_rng(0)
            q = rng.normal(size=(arms, 6))
            status = np.zeros((arms, 6))
            cpu0 = cpu_s(rec.pid)
            n = int(duration_s * rate_hz)
            period = 1.0 / rate_hz
            t0 = time.monotonic()
            late = 0
            for i in range(n):
                deadline = t0 + i * period
                wait = deadline - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                else:
                    late += 1
                qi = q + 0.001 * i
                ps.put(codec.encode(Kind.STATE, i, i * period, qi, qi, qi, status))
                pt.put(codec.encode(Kind.TORQUE, i, i * period, qi))
            t_end = time.monotonic()
            pub_wall = t_end - t0
            cpu_run = cpu_s(rec.pid) - cpu0
        rec.send_signal(signal.SIGINT)
        rec.wait(300)
        lag = time.monotonic() - t_end
    finally:
        for p in (rec, router):
            if p.poll() is None:
                p.kill()
                p.wait()
        router.wait()
    samples = n * arms  # one published sample = one arm's state row at one tick (+ its torque)
    return dict(arms=arms, ticks=n, pub_wall_s=pub_wall, pub_late_ticks=late, rec_cpu_s=cpu_run,
                cpu_us_per_sample=1e6 * cpu_run / samples, cpu_share=cpu_run / pub_wall, stop_lag_s=lag,
                rrd_mb=rrd.stat().st_size / 2 ** 20 if rrd.exists() else 0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", default="1,8,64")
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--rate-hz", type=float, default=500.0)
    ap.add_argument("recorder_args", nargs="*", help="extra recorder flags after --, e.g. -- --pose-rate-hz 0")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        print(f"{'arms':>4} {'ticks':>6} {'cpu s':>6} {'cpu us/sample':>13} {'cpu share':>9} "
              f"{'stop lag s':>10} {'pub late':>8} {'rrd MB':>7}")
        for k in (int(x) for x in a.arms.split(",")):
            r = run_one(k, a.duration_s, a.rate_hz, Path(tmp), a.recorder_args)
            print(f"{r['arms']:>4} {r['ticks']:>6} {r['rec_cpu_s']:>6.2f} {r['cpu_us_per_sample']:>13.2f} "
                  f"{r['cpu_share']:>9.2f} {r['stop_lag_s']:>10.2f} {r['pub_late_ticks']:>8} {r['rrd_mb']:>7.1f}",
                  flush=True)


if __name__ == "__main__":
    main()
