"""Acquisition benchmark: a full fixed-payload dataset through the services vs the in-process loop.

    python -m benchmarks.bench_collect --profiles ideal ur5   # the deploy layout (deploy/config/collect.toml)
    python -m benchmarks.bench_collect --samplers 1,2 --arms 256,512,1024   # one run per layout
    python -m benchmarks.bench_collect --values-per-joint 4 --arms 32 --samplers 2
    python -m benchmarks.bench_collect --settle-mode fixed     # the paper's fixed 3.5 s wait

Services: router + N x (sim + PID) + collector as separate processes over loopback Zenoh, wall
time from the collector's start to its exit (dataset written, content hash computed). In-process:
lab/sampling_reference.py, the same simulator and PID cores and the same episodes and settle rule,
with N x K arms in one model, in one loop on one core without Zenoh or disk. The two datasets' rows
are compared bit for bit (they must be equal: docs/data.md). Each posture is rested at as
deploy/collect.sh rests it (two sides on an arm with joint friction; --sides overrides). CPU: the
seconds per posture of every process (from /proc) beside the in-process loop's.
"""
import argparse
import json
import os
import tempfile
import time

import numpy as np

from benchmarks.bench_foundation import cpu_s
from lab.datacheck import check
from lab.sampling_reference import sample_in_process
from services.collector.core import SETTLE_MODES, CollectorConfig
from services.sim.core import SimConfig
from shared import dataset as ds
from shared import keys
from shared.deploy_defaults import collect_layout, collect_sides
from lab.harness import ServiceProcess, free_port, wait_port
from shared.stack_client import wait_alive
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config


def services(cfg_args: list[str], arms: int, samplers: int, out: str, profile: str = "ideal") -> tuple[float, dict, float]:
    """(wall s from the collector's start to its exit, CPU s of each process over that time, wall s
    from starting the stacks to their liveliness)."""
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    procs = [ServiceProcess("services.router", "--listen", hub)]
    try:
        wait_port(port)
        t_start = time.perf_counter()
        for n in range(samplers):
            common = ("--connect", hub, "--sampler-id", f"s{n}", "--log-level", "WARNING")
            procs.append(ServiceProcess("services.sim", *common, "--arms", str(arms), "--profile", profile,
                                        name=f"sim s{n}"))
            procs.append(ServiceProcess("services.pid", *common, "--profile", profile, name=f"pid s{n}"))
        import zenoh
        with zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[hub])) as s:
            for n in range(samplers):
                wait_alive(s, keys.alive(f"s{n}", "sim"))
                wait_alive(s, keys.alive(f"s{n}", "pid"))
        startup = time.perf_counter() - t_start
        cpu0 = {p.name: cpu_s(p.pid) for p in procs}
        t0 = time.perf_counter()
        col = ServiceProcess("services.collector", "--connect", hub, "--dataset-dir", out, "--min-samplers",
                             str(samplers), "--progress-period-s", "0", "--log-level", "WARNING", *cfg_args)
        procs.append(col)
        collector_cpu = 0.0
        while col.proc.poll() is None:      # the collector's CPU is read while it still exists
            try:
                collector_cpu = cpu_s(col.pid)
            except OSError:
                pass
            time.sleep(0.05)
        wall = time.perf_counter() - t0
        cpu = {p.name: cpu_s(p.pid) - cpu0[p.name] for p in procs[:-1]}
        cpu["collector"] = collector_cpu
        if col.proc.returncode != 0:
            raise RuntimeError(f"collector failed:\n{col.output()[-3000:]}")
        return wall, cpu, startup
    finally:
        for p in reversed(procs):
            p.stop()


def _equal(rows: dict, out: str) -> tuple[int, int]:
    """(rows equal bit for bit to the in-process reference, rows compared)."""
    d = ds.read_dataset(out)
    q, tau, static = ds.get_q(d), ds.get_tau(d), ds.get_tau_static(d)
    same = 0
    for n, pid in enumerate(d["posture_id"]):
        r = rows[int(pid)]
        same += bool(np.array_equal(q[n], r["q"]) and np.array_equal(tau[n], r["tau"])
                     and np.array_equal(static[n], r["tau_static"]) and bool(d["settled"][n]) == r["settled"])
    return same, len(d["posture_id"])


def main():
    samplers0, arms0 = collect_layout()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--values-per-joint", type=int, default=CollectorConfig.values_per_joint)
    p.add_argument("--arms", default=str(arms0), help="arms per sampler; comma-separated: one run per value "
                   "(default: deploy/config/collect.toml)")
    p.add_argument("--samplers", default=str(samplers0), help="sampler stacks; comma-separated: one run per value "
                   "(default: deploy/config/collect.toml)")
    p.add_argument("--preset", default="fixed_0kg")
    p.add_argument("--settle-mode", choices=SETTLE_MODES, default=CollectorConfig.settle_mode)
    p.add_argument("--sides", type=int, choices=(1, 2), default=None,
                   help="rests per posture (default: as deploy/collect.sh, two on an arm with joint friction)")
    p.add_argument("--profiles", nargs="+", default=["ideal"], help="robot profiles, each in turn")
    p.add_argument("--json", default="", help="write the figures to this file")
    args = p.parse_args()
    n = args.values_per_joint ** 6
    results = []
    for profile in args.profiles:
        sides = args.sides or collect_sides(profile)
        cfg_args = ["--preset", args.preset, "--values-per-joint", str(args.values_per_joint), "--settle-mode",
                    args.settle_mode, "--sides", str(sides)]
        cfg = CollectorConfig.with_preset(dict(preset=args.preset, values_per_joint=args.values_per_joint,
                                               settle_mode=args.settle_mode, sides=sides))
        for samplers in (int(x) for x in args.samplers.split(",")):
            for arms in (int(a) for a in args.arms.split(",")):
                k = arms * samplers
                print(f"acquisition, profile {profile}: {n} postures, preset {args.preset}, settle {args.settle_mode}, "
                      f"{sides} side(s), K = {arms} arms x {samplers} sampler(s); load average "
                      f"{os.getloadavg()[0]:.1f}", flush=True)
                timing = {}
                sim_cfg = SimConfig(profile=profile, arms=k)
                rows, base_wall = sample_in_process(cfg, sim_cfg, arms=k, timing=timing)
                base_cpu = timing["cpu_s"]
                print(f"  in-process loop   {base_wall:8.1f} s  {n / base_wall:8.0f} samples/s  (K = {k} arms in "
                      f"{sim_cfg.parts()} model(s) of <= {sim_cfg.arms_per_model}, one process, one thread)", flush=True)
                with tempfile.TemporaryDirectory() as out:
                    wall, cpu, startup = services(cfg_args, arms, samplers, out, profile)
                    report = check(out)
                    same, compared = _equal(rows, out)
                ratio = base_wall / wall
                print(f"  services (Zenoh)  {wall:8.1f} s  {n / wall:8.0f} samples/s   ratio {ratio:.2f}"
                      f"   dataset ok={report['ok']} settled={report['settled']}/{report['rows']}"
                      f"   rows equal to the in-process ones: {same}/{compared}   (the stacks started in {startup:.1f} s)",
                      flush=True)
                per = {name: 1e3 * c / n for name, c in cpu.items()}
                print("  CPU ms per posture: in-process " + f"{1e3 * base_cpu / n:.3f}; " + ", ".join(
                    f"{name} {v:.3f}" for name, v in per.items()) + f"; services in all {sum(per.values()):.3f}"
                    + f"; load average {os.getloadavg()[0]:.1f}", flush=True)
                results.append(dict(profile=profile, postures=n, sides=sides, arms=arms, samplers=samplers,
                                    in_process_s=base_wall, services_s=wall, ratio=ratio, settled=report["settled"],
                                    rows=report["rows"], equal_rows=same, startup_s=startup, content_hash=report.get("content_hash"),
                                    in_process_cpu_ms_per_posture=1e3 * base_cpu / n, cpu_ms_per_posture=per,
                                    load_average=os.getloadavg()[0]))
    first = [r for r in results if r["profile"] == args.profiles[0]]
    for r in results:
        if r["profile"] != args.profiles[0]:
            b = next(x for x in first if x["arms"] == r["arms"] and x["samplers"] == r["samplers"])
            print(f"  K = {r['arms']} x {r['samplers']}: {r['profile']} / {b['profile']} wall: in-process "
                  f"{r['in_process_s'] / b['in_process_s']:.2f}, services {r['services_s'] / b['services_s']:.2f}")
    print(f"  paper's rate (one posture per 3.5 s of real time): {n * 3.5 / 3600:.1f} h")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
