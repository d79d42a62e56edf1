"""Multi-host deployment on one machine: network namespaces joined by veth pairs (shared/netns.py).

A router namespace (services.router in router mode), two sampler hosts (sim + PID as Zenoh
clients) and a collector host; this test process joins the same LAN as a client to watch. Every
message goes through the router, as it would between real machines (docs/deploy.md).
Skipped, with the exact reason, where `ip netns add` does not work (no root, no iproute2, a
container without CAP_SYS_ADMIN).
"""
import time

import pytest
import zenoh

from lab.datacheck import check
from lab import netns
from shared import keys
from shared.dataset import read_dataset
from lab.harness import wait_port
from shared.stack_client import wait_alive
from lab.harness import StatsWatch
from shared.zenoh_cli import zenoh_config

NETNS_OK, NETNS_WHY = netns.available()
pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(not NETNS_OK, reason=f"network namespaces unavailable: {NETNS_WHY}")]
ROUTER_CONF = "deploy/zenoh/multihost/router.json5"
CLIENT_CONF = "deploy/zenoh/multihost/client.json5"
SMALL = ("--generator", "uniform")
COUNT = 300
ARMS = "8"


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    with netns.Topology(["h1", "h2", "h3"], log_dir=tmp_path_factory.mktemp("netns")) as t:
        yield t


@pytest.fixture
def lan(net):
    """Per test: a fresh router; helpers to start services on hosts; every process stopped after."""
    ep = net.router_endpoint()
    first = len(net.procs)

    def router():
        p = net.start(netns.ROUTER, "services.router", "--config", ROUTER_CONF, "--listen", ep, name="router")
        wait_port(netns.ROUTER_PORT, host=net.addrs[netns.ROUTER])
        return p

    def client(host, module, *args, name=None):
        return net.start(host, module, "--mode", "client", "--config", CLIENT_CONF, "--connect", ep, *args, name=name)

    def stack(host, sid):
        return (client(host, "services.sim", "--sampler-id", sid, "--arms", ARMS, "--log-level", "WARNING", name=f"sim-{sid}"),
                client(host, "services.pid", "--sampler-id", sid, "--log-level", "WARNING", name=f"pid-{sid}"))

    r = router()
    yield dict(router=router, client=client, stack=stack, first_router=r, endpoint=ep)
    mine = net.procs[first:]
    for p in reversed(mine):  # clients first, the router last
        p.stop()
    print("\n".join(f"----- {p.name} -----\n{p.output()[-2500:]}" for p in mine))
    del net.procs[first:]


@pytest.fixture
def watcher(lan):
    with zenoh.open(zenoh_config(CLIENT_CONF, connect=[lan["endpoint"]])) as s:
        yield s


def _collector(lan, out, *extra, count=COUNT):
    return lan["client"]("h3", "services.collector", "--dataset-dir", str(out), *SMALL, "--count", str(count),
                         "--progress-period-s", "0.2",
                         "--shard-rows", "64", "--min-samplers", "2", *extra, name="collector")


def _complete(col, out, timeout_s=180, count=COUNT):
    assert col.proc.wait(timeout_s) == 0, col.output()[-3000:]
    report = check(out)
    assert report["ok"], report["problems"]
    assert report["rows"] == count
    return read_dataset(out, columns=["posture_id", "sampler"])


def test_dataset_across_hosts_and_sampler_host_loss(net, lan, watcher, tmp_path):
    a = lan["stack"]("h1", "a")
    b = lan["stack"]("h2", "b")
    for sid in "ab":
        for svc in ("sim", "pid"):
            wait_alive(watcher, keys.alive(sid, svc))
    sim_stats = StatsWatch(watcher, keys.sim_stats("a"))
    progress = StatsWatch(watcher, keys.collector_progress())
    out = tmp_path / "ds"
    col = _collector(lan, out, "--preset", "random_0_5kg")
    before = progress.wait(lambda p: p["done"] > 60 and p["per_sampler"].get("b", 0) > 20, timeout_s=120)
    # Lockstep through the router (client -> router -> client, both ways): report the rate.
    s0 = sim_stats.wait(lambda s: s["tick"] > 0)
    s1 = sim_stats.wait(lambda s: s["wall_s"] > s0["wall_s"] + 1.5)
    rate = (s1["tick"] - s0["tick"]) / (s1["wall_s"] - s0["wall_s"])
    print(f"lockstep through the router, K = {ARMS}: {rate:.0f} ticks/s, p50 round trip {s1['latency_p50_us']:.0f} us")
    assert rate > 100, rate
    # Host h2's sampler dies (kill -9): its in-flight postures go back to the queue.
    for p in b:
        p.kill9()
    lost = progress.wait(lambda p: p["losses"] == 1, timeout_s=30)
    assert lost["requeued"] > 0 and "b" not in lost["per_sampler"]
    data = _complete(col, out)
    assert set(data["sampler"]) == {"a", "b"}
    assert before["done"] < COUNT and all(p.alive() for p in a)


def _two_sampler_hosts(lan, watcher) -> StatsWatch:
    """Sampler stacks a on h1 and b on h2, both alive; a watch on the collector's progress."""
    for host, sid in (("h1", "a"), ("h2", "b")):
        lan["stack"](host, sid)
    for sid in "ab":
        wait_alive(watcher, keys.alive(sid, "sim"))
    return StatsWatch(watcher, keys.collector_progress())


def test_router_restart_is_survived_and_nothing_lost(net, lan, watcher, tmp_path):
    progress = _two_sampler_hosts(lan, watcher)
    out = tmp_path / "ds"
    col = _collector(lan, out, "--preset", "fixed_1kg")
    before = progress.wait(lambda p: p["done"] > 60, timeout_s=120)
    lan["first_router"].kill9()
    t_kill = time.monotonic()
    lan["router"]()
    # Every client finds the new router by itself (connect/retry in client.json5).
    after = progress.wait(lambda p: p["done"] > before["done"] + 30 and p["losses"] >= 1, timeout_s=60)
    print(f"router restarted: collection going again after {time.monotonic() - t_kill:.1f} s; "
          f"losses {after['losses']}, re-queued {after['requeued']}")
    data = _complete(col, out)
    assert sorted(data["posture_id"].tolist()) == list(range(COUNT))


def test_host_cut_off_is_dropped_at_the_lease_and_rejoins(net, lan, watcher, tmp_path):
    """A pulled cable closes no socket: the router notices at the lease (3 s, client.json5), the
    collector re-queues; plugged back, the host's clients reconnect and it gets work again.
    Measured: ~3 s when the link was idle, ~13 s with traffic queued towards the cut-off host (the
    router's teardown of a link with unsent data takes ~10 s more); sampler a keeps working."""
    progress = _two_sampler_hosts(lan, watcher)
    out = tmp_path / "ds"
    # Work for well beyond the drop (up to ~13 s) and b's reconnection: with 300 postures sampler a
    # alone could finish them first, the collector gone before b rejoins.
    count = 900
    col = _collector(lan, out, "--preset", "fixed_0kg", count=count)
    progress.wait(lambda p: p["per_sampler"].get("b", 0) > 10, timeout_s=120)
    a_at_cut = progress.wait(fresh=True, timeout_s=30)["per_sampler"].get("a", 0)   # a baseline of now, not stale
    net.link("h2", False)
    t_cut = time.monotonic()
    try:
        # An idle link goes at the 3 s lease; with traffic queued towards the cut host it took ~13 s
        # here (docs/deploy.md), so allow well beyond that.
        lost = progress.wait(lambda p: p["losses"] >= 1, timeout_s=30)
        noticed = time.monotonic() - t_cut
    finally:
        net.link("h2", True)
    print(f"host cut off: dropped after {noticed:.1f} s (lease 3 s), {lost['requeued']} postures re-queued; "
          f"sampler a meanwhile {a_at_cut} -> {lost['per_sampler'].get('a', 0)}")
    assert 1.5 < noticed < 30 and "b" not in lost["per_sampler"]
    # The other host kept collecting meanwhile, and was never dropped itself.
    assert lost["per_sampler"].get("a", 0) > a_at_cut + 20, (a_at_cut, lost)
    # Plugged back, b rejoins and delivers again. The router's teardown of the cut link can stall its
    # receive from a past a's lease: then a is dropped too and rejoins at once (its postures
    # re-queued, docs/deploy.md); both are in and working either way.
    back = progress.wait(lambda p: p["joins"] >= 3 and p["per_sampler"].get("b", 0) > 0, timeout_s=60)
    assert back["joins"] - back["losses"] == 2 and back["losses"] <= 2, back
    data = _complete(col, out, count=count)
    assert sorted(data["posture_id"].tolist()) == list(range(count))
