"""Acquisition benchmark: a full fixed-payload dataset through the services vs the in-process loop.

    python -m benchmarks.bench_collect                      # 15625 postures (5^6), K = 64, 1 sampler
    python -m benchmarks.bench_collect --arms 64,128,256    # one run per K
    python -m benchmarks.bench_collect --values-per-joint 4 --arms 32 --samplers 2
    python -m benchmarks.bench_collect --settle-mode fixed  # the paper's fixed 3.5 s wait
    python -m benchmarks.bench_collect --profiles ideal ur5 --arms 256   # each robot profile, and ur5 / ideal

Services: router + N x (sim + PID) + collector as separate processes over loopback Zenoh, wall
time from the collector's start to its exit (dataset written, content hash computed). In-process:
lab/sampling_reference.py, the same simulator and PID cores and the same episodes and settle rule,
with N x K arms in one model, in one loop without Zenoh or disk. The two datasets' rows are compared
bit for bit (they must be equal: docs/data.md).
"""
import argparse
import json
import os
import tempfile
import time

import numpy as np

from lab.datacheck import check
from lab.sampling_reference import sample_in_process
from services.collector.core import SETTLE_MODES, CollectorConfig
from services.sim.core import SimConfig
from shared import dataset as ds
from shared import keys
from lab.harness import ServiceProcess, free_port, wait_port
from shared.stack_client import wait_alive
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config


def services(cfg_args: list[str], arms: int, samplers: int, out: str, profile: str = "ideal") -> float:
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    procs = [ServiceProcess("services.router", "--listen", hub)]
    try:
        wait_port(port)
        for n in range(samplers):
            common = ("--connect", hub, "--sampler-id", f"s{n}", "--log-level", "WARNING")
            procs.append(ServiceProcess("services.sim", *common, "--arms", str(arms), "--profile", profile))
            procs.append(ServiceProcess("services.pid", *common, "--profile", profile))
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
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--values-per-joint", type=int, default=CollectorConfig.values_per_joint)
    p.add_argument("--arms", default="64", help="arms per sampler; comma-separated: one run per value")
    p.add_argument("--samplers", type=int, default=1)
    p.add_argument("--preset", default="fixed_0kg")
    p.add_argument("--settle-mode", choices=SETTLE_MODES, default=CollectorConfig.settle_mode)
    p.add_argument("--profiles", nargs="+", default=["ideal"], help="robot profiles, each in turn")
    p.add_argument("--json", default="", help="write the figures to this file")
    args = p.parse_args()
    cfg_args = ["--preset", args.preset, "--values-per-joint", str(args.values_per_joint), "--settle-mode", args.settle_mode]
    cfg = CollectorConfig.with_preset(dict(preset=args.preset, values_per_joint=args.values_per_joint,
                                           settle_mode=args.settle_mode))
    n = args.values_per_joint ** 6
    results = []
    for profile in args.profiles:
        for arms in (int(a) for a in args.arms.split(",")):
            k = arms * args.samplers
            print(f"acquisition, profile {profile}: {n} postures, preset {args.preset}, settle {args.settle_mode}, "
                  f"K = {arms} arms x {args.samplers} sampler(s); load average {os.getloadavg()[0]:.1f}", flush=True)
            rows, base_wall = sample_in_process(cfg, SimConfig(profile=profile), arms=k)
            print(f"  in-process loop   {base_wall:8.1f} s  {n / base_wall:8.0f} samples/s  (K = {k} in one model)", flush=True)
            with tempfile.TemporaryDirectory() as out:
                wall = services(cfg_args, arms, args.samplers, out, profile)
                report = check(out)
                same, compared = _equal(rows, out)
            ratio = base_wall / wall
            print(f"  services (Zenoh)  {wall:8.1f} s  {n / wall:8.0f} samples/s   ratio {ratio:.2f}"
                  f"   dataset ok={report['ok']} settled={report['settled']}/{report['rows']}"
                  f"   rows equal to the in-process ones: {same}/{compared}", flush=True)
            results.append(dict(profile=profile, postures=n, arms=arms, samplers=args.samplers, in_process_s=base_wall,
                                services_s=wall, ratio=ratio, settled=report["settled"], rows=report["rows"],
                                equal_rows=same, content_hash=report.get("content_hash")))
    first = [r for r in results if r["profile"] == args.profiles[0]]
    for r in results:
        if r["profile"] != args.profiles[0]:
            b = next(x for x in first if x["arms"] == r["arms"])
            print(f"  K = {r['arms']}: {r['profile']} / {b['profile']} wall: in-process {r['in_process_s'] / b['in_process_s']:.2f}, "
                  f"services {r['services_s'] / b['services_s']:.2f}")
    print(f"  paper's rate (one posture per 3.5 s of real time): {n * 3.5 / 3600:.1f} h")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
