"""Network namespaces joined by veth pairs: several "hosts" on one machine (tests, benchmarks, demos).

A Topology is one LAN: a bridge inside the router's namespace, one namespace per host, each joined
to the bridge by a veth pair, and one more veth pair that puts this (root) namespace on the LAN too,
so the test process itself can reach the router. Addresses are 10.A.B.0/24 with A.B picked at
random (and checked against this namespace's addresses), names carry a random tag: two runs at
once do not collide. Needs root and a kernel that allows namespaces; `available()` says why not.

    with Topology(["h1", "h2"]) as net:
        p = net.start("h1", "services.sim", "--mode", "client", "--connect", net.router_endpoint())
"""
import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

from lab.harness import ServiceProcess

ROUTER = "router"
ROUTER_PORT = 7447


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip() or r.stdout.strip()}")


def available() -> tuple[bool, str]:
    """(True, "") where `ip netns add` works here; else (False, the exact reason)."""
    if shutil.which("ip") is None:
        return False, "the `ip` command is missing (apt-get install -y iproute2)"
    if os.geteuid() != 0:
        return False, f"network namespaces need root; running as uid {os.geteuid()}"
    probe = f"ahlprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return False, f"`ip netns add {probe}` failed: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return True, ""


def _free_subnet() -> str:
    used = subprocess.run(["ip", "-4", "-o", "addr"], capture_output=True, text=True).stdout
    for _ in range(100):
        net = f"10.{random.randint(200, 249)}.{random.randint(0, 255)}"
        if f" {net}." not in used:
            return net
    raise RuntimeError("no free 10.2xx.x.0/24 subnet")


class NsProcess(ServiceProcess):
    """`python -m module args...` inside a namespace (`ip netns exec` execs: pid is Python's)."""

    def __init__(self, ns: str, module: str, *args: str, log_dir: Path, name: str):
        super().__init__(module, *args, log_dir=log_dir, name=name, prefix=("ip", "netns", "exec", ns))


class Topology:
    """A router namespace with a bridge, one namespace per host, and this namespace on the same LAN."""

    def __init__(self, hosts, log_dir: Path | str = "/tmp"):
        self.tag = f"{random.randrange(16 ** 4):04x}"
        self.hosts = list(hosts)
        self.log_dir = Path(log_dir)
        self.net = _free_subnet()
        self.addrs = {ROUTER: f"{self.net}.1", "root": f"{self.net}.254"}
        self.addrs.update({h: f"{self.net}.{i + 2}" for i, h in enumerate(self.hosts)})
        self.procs: list[NsProcess] = []
        self._made_ns: list[str] = []
        self._root_veth = None
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def ns(self, host: str) -> str:
        return f"ahl-{self.tag}-{host}"

    def router_endpoint(self, proto: str = "tcp", port: int = ROUTER_PORT) -> str:
        return f"{proto}/{self.addrs[ROUTER]}:{port}"

    def _add_ns(self, host: str) -> str:
        ns = self.ns(host)
        _ip("netns", "add", ns)
        self._made_ns.append(ns)
        _ip("-n", ns, "link", "set", "lo", "up")
        return ns

    def _build(self) -> None:
        rns = self._add_ns(ROUTER)
        _ip("-n", rns, "link", "add", "br0", "type", "bridge")
        _ip("-n", rns, "addr", "add", f"{self.addrs[ROUTER]}/24", "dev", "br0")
        _ip("-n", rns, "link", "set", "br0", "up")
        for i, host in enumerate(self.hosts + ["root"]):
            a, b = f"ah{self.tag}{i}a", f"ah{self.tag}{i}b"   # a: host side, b: bridge port
            _ip("link", "add", a, "type", "veth", "peer", "name", b)
            _ip("link", "set", b, "netns", rns)
            _ip("-n", rns, "link", "set", b, "master", "br0")
            _ip("-n", rns, "link", "set", b, "up")
            if host == "root":
                self._root_veth = a
                _ip("addr", "add", f"{self.addrs['root']}/24", "dev", a)
                _ip("link", "set", a, "up")
            else:
                ns = self._add_ns(host)
                _ip("link", "set", a, "netns", ns)
                _ip("-n", ns, "link", "set", a, "name", "eth0")
                _ip("-n", ns, "addr", "add", f"{self.addrs[host]}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")

    def start(self, host: str, module: str, *args: str, name: str | None = None) -> NsProcess:
        """Start `python -m module args` on a host (ROUTER for the router's namespace)."""
        p = NsProcess(self.ns(host), module, *args, log_dir=self.log_dir, name=name or f"{host}-{module.rsplit('.', 1)[-1]}")
        self.procs.append(p)
        return p

    def link(self, host: str, up: bool) -> None:
        """Pull (or plug back) a host's network cable."""
        _ip("-n", self.ns(host), "link", "set", "eth0", "up" if up else "down")

    def logs(self, tail: int = 3000) -> str:
        return "\n".join(f"----- {p.name} log -----\n{p.output()[-tail:]}" for p in self.procs)

    def close(self) -> None:
        for p in reversed(self.procs):
            try:
                p.stop()
            except Exception as e:  # keep tearing down: namespaces must not leak
                print(f"netns: stopping {p.name}: {e}", file=sys.stderr)
        if self._root_veth:
            subprocess.run(["ip", "link", "del", self._root_veth], capture_output=True)
        for ns in reversed(self._made_ns):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self._made_ns = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
