"""Acquisition benchmark: a full fixed-payload dataset through the services vs an in-process loop.

    python -m benchmarks.bench_collect                      # 15625 postures (5^6), K = 64, 1 sampler
    python -m benchmarks.bench_collect --values-per-joint 4 --arms 32 --samplers 2
    python -m benchmarks.bench_collect --settle-mode fixed  # the paper's fixed 3.5 s wait

Services: router + N x (sim + PID) + collector as separate processes over loopback Zenoh, wall
time from the collector's start to its exit (dataset written). In-process: the same Simulator and
PID cores, the same SettleTracker rule, work queue and K, stepped in one loop without Zenoh or disk.
"""
import argparse
import tempfile
import time

import numpy as np

from lab.datacheck import check
from services.collector.core import CollectorConfig, SettleTracker, WorkQueue, plan
from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig, Simulator
from shared import keys
from lab.harness import ServiceProcess, free_port, wait_port
from shared.stack_client import wait_alive
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config


def in_process(cfg: CollectorConfig, arms: int) -> tuple[float, int]:
    """Collect every posture of cfg in one process; returns (wall s, samples)."""
    q_plan, pay_plan = plan(cfg)
    sim = Simulator(SimConfig(arms=arms))
    pid = PidCore(PidConfig(), arms)
    tracker = SettleTracker(arms, cfg)
    work = WorkQueue(range(len(q_plan)))
    dt = sim.cfg.control_period_s
    t0 = time.perf_counter()

    def assign(idx):
        tele = np.full((arms, 6), np.nan)
        pay = np.full((arms, 4), np.nan)
        for a in idx:
            p = work.take("s", int(a))
            if p is None:
                tracker.idle(int(a))
                continue
            tele[a], pay[a] = q_plan[p], pay_plan[p]
            tracker.assign(int(a), p, q_plan[p], sim.teleport_epoch[a] + 1)
        sim.set_payload(pay)
        moved = sim.teleport(tele)
        pid.reset(moved, sim.q)

    assign(np.arange(arms))
    samples = 0
    while not work.finished:
        sim.step(pid.update(sim.q, sim.qd, dt))
        tau = sim.measured_tau()
        done, _, _ = tracker.update(sim.sim_time_s, sim.q, sim.qd, tau, sim.status()[:, 0], sim.tick)
        if done.size:
            sim.static_torque(sim.q[done], sim.payload[done])  # the services query it too
            for a in done:
                work.complete(int(tracker.posture[a]), "s", int(a))
            samples += done.size
            assign(done)
    return time.perf_counter() - t0, samples


def services(cfg_args: list[str], arms: int, samplers: int, out: str) -> float:
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    procs = [ServiceProcess("services.router", "--listen", hub)]
    try:
        wait_port(port)
        for n in range(samplers):
            common = ("--connect", hub, "--sampler-id", f"s{n}", "--log-level", "WARNING")
            procs.append(ServiceProcess("services.sim", *common, "--arms", str(arms)))
            procs.append(ServiceProcess("services.pid", *common))
        import zenoh
        with zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[hub])) as s:
            for n in range(samplers):
                wait_alive(s, keys.alive(f"s{n}", "sim"))
                wait_alive(s, keys.alive(f"s{n}", "pid"))
        t0 = time.perf_counter()
        col = ServiceProcess("services.collector", "--connect", hub, "--dataset-dir", out, "--min-samplers",
                             str(samplers), "--progress-period-s", "0", "--log-level", "WARNING", *cfg_args)
        procs.append(col)
        col.proc.wait()
        wall = time.perf_counter() - t0
        if col.proc.returncode != 0:
            raise RuntimeError(f"collector failed:\n{col.output()[-3000:]}")
        return wall
    finally:
        for p in reversed(procs):
            p.stop()


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--values-per-joint", type=int, default=5)
    p.add_argument("--arms", type=int, default=64)
    p.add_argument("--samplers", type=int, default=1)
    p.add_argument("--preset", default="fixed_0kg")
    p.add_argument("--settle-mode", default="detect")
    args = p.parse_args()
    cfg_args = ["--preset", args.preset, "--values-per-joint", str(args.values_per_joint), "--settle-mode", args.settle_mode]
    cfg = CollectorConfig(preset=args.preset, values_per_joint=args.values_per_joint, settle_mode=args.settle_mode).resolved()
    n = args.values_per_joint ** 6
    print(f"acquisition: {n} postures, preset {args.preset}, settle {args.settle_mode}, "
          f"K = {args.arms} arms x {args.samplers} sampler(s)", flush=True)
    base_wall, _ = in_process(cfg, args.arms * args.samplers)
    print(f"  in-process loop   {base_wall:8.1f} s  {n / base_wall:8.0f} samples/s", flush=True)
    with tempfile.TemporaryDirectory() as out:
        wall = services(cfg_args, args.arms, args.samplers, out)
        report = check(out)
    print(f"  services (Zenoh)  {wall:8.1f} s  {n / wall:8.0f} samples/s   ratio {base_wall / wall:.2f}"
          f"   dataset ok={report['ok']} settled={report['settled']}/{report['rows']}")
    print(f"  paper's rate (one posture per 3.5 s of real time): {n * 3.5 / 3600:.1f} h")


if __name__ == "__main__":
    main()
