"""Scale benchmark: sampler stacks on two (namespaced) hosts against one; aggregate samples/s.

    python -m benchmarks.bench_scale                          # K = 16 arms per sampler, 600 postures
    python -m benchmarks.bench_scale --arms 64 --count 3000

Needs root and `ip netns` (shared/netns.py). Hosts: a router namespace, h1 and h2 for samplers, h3
for the collector; everything is a Zenoh client of the router (docs/deploy.md), as on real
machines. Runs the same dataset three ways: 1 sampler on h1; 2 samplers on h1; 1 sampler each on
h1 and h2. The namespaces share this machine's cores, so the last two differ only by the network
path: a two-host speed-up here is bounded by the CPU, not by the deployment (see docs/deploy.md).
"""
import argparse
import tempfile
import time

import zenoh

from lab.datacheck import check
from lab import netns
from shared import keys
from lab.harness import wait_port
from shared.stack_client import wait_alive
from shared.zenoh_cli import zenoh_config

ROUTER_CONF = "deploy/zenoh/multihost/router.json5"
CLIENT_CONF = "deploy/zenoh/multihost/client.json5"


def run(net: netns.Topology, placement: list[str], arms: int, count: int) -> dict:
    """Collect `count` postures with one sampler per entry of placement (its host); returns figures."""
    ep = net.router_endpoint()
    first = len(net.procs)
    try:
        net.start(netns.ROUTER, "services.router", "--config", ROUTER_CONF, "--listen", ep, name="router")
        wait_port(netns.ROUTER_PORT, host=net.addrs[netns.ROUTER])
        client = ("--mode", "client", "--config", CLIENT_CONF, "--connect", ep, "--log-level", "WARNING")
        sids = [f"s{i}" for i in range(len(placement))]
        for host, sid in zip(placement, sids):
            net.start(host, "services.sim", *client, "--sampler-id", sid, "--arms", str(arms), name=f"sim-{sid}")
            net.start(host, "services.pid", *client, "--sampler-id", sid, name=f"pid-{sid}")
        with zenoh.open(zenoh_config(CLIENT_CONF, connect=[ep])) as s:
            for sid in sids:
                wait_alive(s, keys.alive(sid, "sim"), timeout_s=60)
                wait_alive(s, keys.alive(sid, "pid"), timeout_s=60)
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            col = net.start("h3", "services.collector", *client, "--dataset-dir", out, "--generator", "uniform",
                            "--count", str(count), "--min-samplers", str(len(sids)), "--progress-period-s", "0",
                            name="collector")
            rc = col.proc.wait(1800)
            wall = time.perf_counter() - t0
            if rc != 0:
                raise RuntimeError(f"collector failed:\n{col.output()[-3000:]}")
            report = check(out)
        return dict(placement=placement, wall_s=wall, samples_per_s=count / wall, ok=report["ok"], rows=report["rows"])
    finally:
        for p in reversed(net.procs[first:]):
            p.stop()
        del net.procs[first:]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", type=int, default=16)
    ap.add_argument("--count", type=int, default=600)
    args = ap.parse_args()
    ok, why = netns.available()
    if not ok:
        raise SystemExit(f"bench_scale needs network namespaces: {why}")
    with netns.Topology(["h1", "h2", "h3"]) as net:
        print(f"scale: {args.count} postures, K = {args.arms} arms per sampler, collector on h3, all via the router")
        res = {}
        for name, placement in (("1 host, 1 sampler", ["h1"]), ("1 host, 2 samplers", ["h1", "h1"]),
                                ("2 hosts, 1 sampler each", ["h1", "h2"])):
            r = res[name] = run(net, placement, args.arms, args.count)
            print(f"  {name:24s} {r['wall_s']:7.1f} s  {r['samples_per_s']:7.1f} samples/s  dataset ok={r['ok']}", flush=True)
        one, two = res["1 host, 1 sampler"], res["2 hosts, 1 sampler each"]
        same = res["1 host, 2 samplers"]
        print(f"  ratio 2 hosts / 1 host: {two['samples_per_s'] / one['samples_per_s']:.2f}"
              f"   (2 samplers on 1 host / 1 host: {same['samples_per_s'] / one['samples_per_s']:.2f})")


if __name__ == "__main__":
    main()
