"""The secured profile (deploy/zenoh/secure/): TLS, user/password authentication and access control
at the router. Certificates and passwords are generated into the test's tmp dir."""
import json
import subprocess
import threading
import time

import numpy as np
import pytest
import zenoh

from lab.datacheck import check
from shared import codec, keys
from shared.codec import Kind
from shared.config import REPO_ROOT
from lab.harness import ServiceProcess, free_port, wait_port
from shared.stack_client import wait_alive
from shared.zenoh_cli import zenoh_config

pytestmark = pytest.mark.integration
SECURE = REPO_ROOT / "deploy" / "zenoh" / "secure"
SID = "sa"
Q = np.array([[0.5, -1.2, 2.0, -1.0, 0.3, 0.2]])


def _load_profile():
    import importlib.util
    spec = importlib.util.spec_from_file_location("ahl_secure_profile", SECURE / "profile.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    """Certificates, passwords, configs and a secured router on tls/localhost:<free port>."""
    d = tmp_path_factory.mktemp("secure")
    subprocess.run(["bash", str(SECURE / "make_certs.sh"), str(d)], check=True, capture_output=True)
    passwords = _load_profile().write_profile(d, d, [SID])
    port = free_port()
    endpoint = f"tls/localhost:{port}"
    router = ServiceProcess("services.router", "--config", d / "router.json5", "--listen", f"tls/127.0.0.1:{port}",
                            log_dir=d, name="router")
    wait_port(port)
    yield dict(dir=d, endpoint=endpoint, passwords=passwords, router=router)
    router.stop()
    print(router.output()[-3000:])


def _conf(secure, user, password=None, wait_ms=-1):
    conf = zenoh_config(secure["dir"] / f"client-{user}.json5", connect=[secure["endpoint"]])
    if password is not None:
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    if wait_ms >= 0:
        conf.insert_json5("connect/timeout_ms", str(wait_ms))
        conf.insert_json5("connect/exit_on_failure", "true")
    return conf


def _refused(conf) -> bool:
    try:
        with zenoh.open(conf):
            return False
    except zenoh.ZError:
        return True


def test_no_or_wrong_credentials_cannot_connect(secure):
    assert not _refused(_conf(secure, "observer", wait_ms=3000))  # the right password works
    assert _refused(_conf(secure, "observer", password="wrong", wait_ms=1500))
    no_user = _conf(secure, "observer", wait_ms=1500)
    no_user.insert_json5("transport/auth/usrpwd", "{}")
    assert _refused(no_user)
    no_tls = zenoh_config(secure["dir"] / "client-observer.json5", connect=[secure["endpoint"].replace("tls/", "tcp/")])
    no_tls.insert_json5("connect/timeout_ms", "1500")
    no_tls.insert_json5("connect/exit_on_failure", "true")
    assert _refused(no_tls)  # plain TCP against the TLS listener


class _Inbox:
    def __init__(self, session, key):
        self.got = []
        self.event = threading.Event()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample):
        self.got.append(sample.payload.to_bytes())
        self.event.set()


def _put_until_seen(session, key, inbox, payload, timeout_s=10.0) -> bool:
    """Put repeatedly (declarations take a moment to reach the router) until inbox sees it."""
    pub = session.declare_publisher(key)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.put(payload)
        if inbox.event.wait(0.1):
            return True
    return False


def test_roles_at_the_router(secure):
    target = codec.encode(Kind.TARGET, 7, 0.0, Q)
    with zenoh.open(_conf(secure, f"pid-{SID}")) as pid, zenoh.open(_conf(secure, "collector")) as col, \
            zenoh.open(_conf(secure, "observer")) as obs, zenoh.open(_conf(secure, f"sim-{SID}")) as sim:
        at_pid = _Inbox(pid, keys.pid_target(SID))
        at_obs = _Inbox(obs, keys.pid_target(SID))
        # The collector's target reaches the PID (and the observer, who may read everything).
        assert _put_until_seen(col, keys.pid_target(SID), at_pid, target)
        assert at_obs.event.wait(2.0)
        at_pid.event.clear()
        n = len(at_pid.got)
        # An observer's put and a sampler's put on the target key are dropped at the router: the
        # put returns normally, nothing arrives (checked at the receiver, after a collector put
        # sent later on the same key has arrived, so nothing is merely late).
        # (session.put, not a declared publisher: that one would not even send without a matching
        # subscriber declared to it, and here the router itself must drop the message.)
        for who in (obs, sim):
            for _ in range(20):
                who.put(keys.pid_target(SID), b"forbidden")
        marker = codec.encode(Kind.TARGET, 8, 0.0, Q)
        assert _put_until_seen(col, keys.pid_target(SID), at_pid, marker)
        assert b"forbidden" not in at_pid.got[n:]
        # The observer's subscriber sees its own 20 puts (delivered inside its session, never on the
        # network) and none of the sampler's.
        assert at_obs.got.count(b"forbidden") == 20
        # A sampler cannot publish another sampler's state, nor a teleport (collector's job).
        at_obs_state = _Inbox(obs, keys.sim_state("other"))
        for _ in range(20):
            sim.put(keys.sim_state("other"), b"x")
        own = _Inbox(obs, keys.sim_state(SID))
        assert _put_until_seen(sim, keys.sim_state(SID), own, b"own state")  # its own state is fine
        assert not at_obs_state.got
        # An observer cannot query the simulator either.
        assert list(obs.get(keys.sim_static_torque(SID), timeout=0.5)) == []


def test_full_sampling_flow_under_the_profile(secure, tmp_path):
    d, ep = secure["dir"], secure["endpoint"]

    def start(module, user, *args):
        return ServiceProcess(module, "--mode", "client", "--config", d / f"client-{user}.json5", "--connect", ep,
                              *args, log_dir=tmp_path, name=user)

    procs = [start("services.sim", f"sim-{SID}", "--sampler-id", SID, "--arms", "4"),
             start("services.pid", f"pid-{SID}", "--sampler-id", SID)]
    out = tmp_path / "ds"
    try:
        with zenoh.open(_conf(secure, "observer")) as obs:
            wait_alive(obs, keys.alive(SID, "sim"))
            wait_alive(obs, keys.alive(SID, "pid"))
        col = start("services.collector", "collector", "--dataset-dir", out, "--generator", "uniform", "--count", "40",
                    "--preset", "random_0_5kg", "--progress-period-s", "0", "--shard-rows", "16")
        procs.append(col)
        assert col.proc.wait(120) == 0, col.output()[-3000:]
        report = check(out)
        assert report["ok"] and report["rows"] == 40, report
    finally:
        for p in reversed(procs):
            p.stop()
