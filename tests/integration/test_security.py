"""The secured profile (deploy/zenoh/secure/): TLS, user/password authentication and access control
at the router. Certificates and passwords are generated into the test's tmp dir."""
import json
import subprocess
import time

import numpy as np
import pytest
import zenoh

from lab.datacheck import check
from lab.fixtures import trust_key, write_synthetic_artifacts
from shared.models import NominalModel, save_artifact
from shared.trust import sign_artifact
from lab.harness import ServiceProcess, StatsWatch, free_port, wait_port
from shared import codec, keys
from shared.codec import Kind
from shared.config import REPO_ROOT
from shared.stack_client import StackClient, wait_alive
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
    assert not _refused(_conf(secure, "observer", wait_ms=20000))  # the right password works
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
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample):
        self.got.append(sample.payload.to_bytes())


def _put_until_seen(session, key, inboxes, payload, timeout_s=30.0) -> bool:
    """Put repeatedly (declarations take a moment to reach the router) until every inbox saw this
    payload (not merely something: an earlier put may still be arriving)."""
    inboxes = inboxes if isinstance(inboxes, (list, tuple)) else [inboxes]
    pub = session.declare_publisher(key)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.put(payload)
        again = time.monotonic() + 0.1
        while time.monotonic() < again:
            if all(payload in box.got for box in inboxes):
                return True
            time.sleep(0.005)
    return False


def test_roles_at_the_router(secure):
    target = codec.encode(Kind.TARGET, 7, 0.0, Q)
    with zenoh.open(_conf(secure, f"pid-{SID}")) as pid, zenoh.open(_conf(secure, "collector")) as col, \
            zenoh.open(_conf(secure, "observer")) as obs, zenoh.open(_conf(secure, f"sim-{SID}")) as sim, \
            zenoh.open(_conf(secure, f"interaction-{SID}")) as inter:
        at_pid = _Inbox(pid, keys.pid_target(SID))
        at_obs = _Inbox(obs, keys.pid_target(SID))
        # The collector's target reaches the PID (and the observer, who may read everything).
        assert _put_until_seen(col, keys.pid_target(SID), [at_pid, at_obs], target)
        n = len(at_pid.got)
        n_obs = len(at_obs.got)
        # An observer's put and a sampler's put on the target key are dropped at the router: the
        # put returns normally, nothing arrives (checked at the receiver, after a collector put
        # sent later on the same key has arrived, so nothing is merely late: and sent only once the
        # router has handled the forbidden puts, as it handles one session's messages in order).
        # (session.put, not a declared publisher: that one would not even send without a matching
        # subscriber declared to it, and here the router itself must drop the message.)
        for who in (obs, sim):
            for _ in range(20):
                who.put(keys.pid_target(SID), b"forbidden")
        # What the sampler sent after them (its own state: a put too, so not ahead of them) has reached
        # the router; the observer's, its subscription to that state (a declaration: those go at a
        # higher priority, so this orders the observer's puts only once they have left its session).
        after = _Inbox(obs, keys.sim_state(SID))
        assert _put_until_seen(sim, keys.sim_state(SID), after, b"after the forbidden puts")
        marker = codec.encode(Kind.TARGET, 8, 0.0, Q)
        assert _put_until_seen(col, keys.pid_target(SID), at_pid, marker)
        assert b"forbidden" not in at_pid.got[n:]
        # The observer's subscriber sees its own 20 puts (delivered inside its session, never on the
        # network) and none of the sampler's.
        assert at_obs.got[n_obs:].count(b"forbidden") == 20
        # A sampler cannot publish another sampler's state, nor a teleport (collector's job).
        # Both subscribers are declared first; once the second one receives, the first one's
        # declaration has reached the router too (one session's declarations arrive in order).
        at_obs_state = _Inbox(obs, keys.sim_state("other"))
        own = _Inbox(obs, keys.sim_state(SID))
        assert _put_until_seen(sim, keys.sim_state(SID), own, b"own state")  # its own state is fine
        for _ in range(20):
            sim.put(keys.sim_state("other"), b"x")
        assert _put_until_seen(sim, keys.sim_state(SID), own, b"own state, later")
        assert not at_obs_state.got
        # An observer cannot query the simulator either.
        assert list(obs.get(keys.sim_static_torque(SID), timeout=0.5)) == []
        # Reading everything includes wildcard subscriptions: every service's stats of a sampler id.
        early = pid.declare_publisher(keys.pid_stats(SID))     # declared before the wildcard subscriber
        every_stats = _Inbox(obs, keys.sim_stats(SID).replace("/sim/", "/*/"))
        deadline = time.monotonic() + 5
        while b"early" not in every_stats.got and time.monotonic() < deadline:
            early.put(b"early")
            time.sleep(0.05)
        assert b"early" in every_stats.got
        assert _put_until_seen(pid, keys.pid_stats(SID), every_stats, b'{"pid": 1}')
        assert _put_until_seen(sim, keys.sim_stats(SID), every_stats, b'{"sim": 1}')
        assert _put_until_seen(inter, keys.interaction_stats(SID), every_stats, b'{"interaction": 1}', timeout_s=5)
        everything = _Inbox(obs, keys.everything())
        assert _put_until_seen(inter, keys.interaction_payload(SID), everything, b'{"arms": []}', timeout_s=5)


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
        assert col.proc.wait(300) == 0, col.output()[-3000:]
        report = check(out)
        assert report["ok"] and report["rows"] == 40, report
    finally:
        for p in reversed(procs):
            p.stop()


def _start(secure, log_dir, module, user, *args):
    return ServiceProcess(module, "--mode", "client", "--config", secure["dir"] / f"client-{user}.json5",
                          "--connect", secure["endpoint"], *args, log_dir=log_dir, name=user)


def test_hand_guiding_demo_under_the_profile(secure, tmp_path):
    """Real-time sim, PID, model server, interaction (payload mode estimated: its payload key
    under the profile too), recorder and a push, each under its own role."""
    models = tmp_path / "models"
    write_synthetic_artifacts(models, hidden=300, n=2000, param=False)
    save_artifact(models / "nominal", NominalModel(0.0, (0.0, 0.0, 0.05)))
    sign_artifact(models / "nominal", trust_key(models))
    q0 = np.array([1.0, -1.2, 1.9, -1.5, 0.3, 0.2])
    procs = [_start(secure, tmp_path, "services.sim", f"sim-{SID}", "--sampler-id", SID, "--clock-mode", "realtime"),
             _start(secure, tmp_path, "services.pid", f"pid-{SID}", "--sampler-id", SID),
             _start(secure, tmp_path, "services.model_server", "model-server", "--model-dir", models),
             _start(secure, tmp_path, "services.interaction", f"interaction-{SID}", "--sampler-id", SID,
                    "--torque-model", "nominal", "--payload-mode", "estimated", "--trust-key-file", trust_key(models),
                    "--thresholds-nm", "1.5,1.5,1.0,0.6,0.5,0.3", "--friction-mode", "admittance",
                    "--max-rate-radps", "1,1,1,2,2,2"),
             _start(secure, tmp_path, "services.recorder", "recorder", "--sampler-ids", SID, "--save",
                    tmp_path / "demo.rrd", "--pose-rate-hz", "0")]
    try:
        with zenoh.open(_conf(secure, "operator")) as op:
            for k in (keys.alive(SID, "sim"), keys.alive(SID, "pid"), keys.model_alive(), keys.interaction_alive(SID),
                      keys.alive(SID, "recorder")):
                wait_alive(op, k, 60)
            client = StackClient(op, SID)
            client.wait_state(timeout_s=30)
            stats = StatsWatch(op, keys.interaction_stats(SID))
            client.teleport(q0[None])
            s = stats.wait(lambda s: not s["holding"] and s["target"] and np.allclose(s["target"][0], q0, atol=1e-3),
                           timeout_s=60)
            assert s["model_trust"] == "signed with key synthetic" and s["model_loads"] == 1
            push = _start(secure, tmp_path, "services.virtual_human", f"human-{SID}", "--sampler-id", SID, "--check",
                          "--force-n", "30", "--delay-s", "0.2", "--hold-s", "1.0", "--after-s", "2.0",
                          "--min-follow-m", "0.01", "--log-level", "WARNING")
            procs.append(push)
            assert push.proc.wait(180) == 0, push.output()[-3000:]
            report = json.loads(push.output()[push.output().index("{"):])
            assert report["along_push_final_m"] > 0.01 and report["stopped"], json.dumps(report)
            s = stats.wait(lambda s: s["target_updates"] > 10, timeout_s=60)
            assert s["payload_mode"] == "estimated" and s["model_kind"] == "nominal"
            # The estimate, published and answered under the interaction's role.
            estimate = json.loads(next(r.ok for r in op.get(keys.interaction_payload(SID), timeout=5)
                                       if r.ok is not None).payload.to_bytes())
            assert estimate["sampler_id"] == SID and len(estimate["arms"]) == 1
            rec = StatsWatch(op, keys.recorder_stats()).wait(
                lambda r: r["samplers"].get(SID, {}).get("rows", {}).get("state", 0) > 500, timeout_s=60)
            assert rec["rejected_total"] == 0
            client.close()
            stats.close()
    finally:
        for p in reversed(procs):
            p.stop()


class _Replier:
    """A queryable on keys that answers every query with a label."""

    def __init__(self, session, keys_, label: bytes):
        self.q = [session.declare_queryable(k, lambda q, lab=label: q.reply(q.key_expr, lab)) for k in keys_]


def _labels(session, key, timeout_s=5.0) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get(key, target=zenoh.QueryTarget.ALL, timeout=timeout_s)
            if r.ok is not None]


def _asked_until(session, key, label, timeout_s=30.0) -> list[bytes]:
    """Query (every queryable) until the legitimate label answers; returns every label seen then and
    in one more query."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = _labels(session, key)
        if label in got:
            return got + _labels(session, key)
        time.sleep(0.1)
    raise TimeoutError(f"{key}: the legitimate replier never answered")


def test_rogue_repliers_are_never_asked(secure):
    """Static-torque, predict and weights queryables of anyone but their own role are refused at the
    router: queries reach only the real simulator and model server. (The receivers' own checks of a
    reply, for when a rogue does get asked on an unsecured network: tests/integration/test_attacks.py.)"""
    static, model_keys = keys.sim_static_torque(SID), [keys.model_predict(), keys.model_weights(), keys.model_meta()]
    with zenoh.open(_conf(secure, f"sim-{SID}")) as sim, zenoh.open(_conf(secure, "model-server")) as server, \
            zenoh.open(_conf(secure, "observer")) as obs, zenoh.open(_conf(secure, f"pid-{SID}")) as pid, \
            zenoh.open(_conf(secure, f"human-{SID}")) as human, zenoh.open(_conf(secure, "operator")) as op, \
            zenoh.open(_conf(secure, f"interaction-{SID}")) as inter:
        rogues = [_Replier(obs, [static, *model_keys], b"rogue"), _Replier(pid, [static], b"rogue"),
                  _Replier(human, [static, *model_keys], b"rogue")]
        obs_token = obs.liveliness().declare_token(keys.model_alive(str(obs.info.zid())))   # not the observer's to hold
        legit = [_Replier(sim, [static], b"sim"), _Replier(server, model_keys, b"server")]
        # Every rogue declaration has reached the router (which handles one session's messages in
        # order): a put each rogue sent after them has, and an observer subscription declared after
        # its own queryables and token, which that put reached.
        for who, key in ((pid, keys.pid_stats(SID)), (human, keys.sim_wrench(SID))):
            assert _put_until_seen(who, key, _Inbox(obs, key), b"after the declarations"), key
        assert set(_asked_until(op, static, b"sim")) == {b"sim"}
        for k in model_keys:
            assert set(_asked_until(inter, k, b"server")) == {b"server"}, k
        # The model server's token: only the model server's own counts.
        assert list(inter.liveliness().get(keys.model_alive(), timeout=1.0)) == []
        token = server.liveliness().declare_token(keys.model_alive(str(server.info.zid())))
        wait_alive(inter, keys.model_alive(), 30)
        token.undeclare()
        obs_token.undeclare()
        for r in rogues + legit:
            for q in r.q:
                q.undeclare()


# a key each role may put (deploy/zenoh/secure/profile.py), by user name less "-<sid>"
OWN_KEY = {"interaction": keys.interaction_stats, "human": keys.sim_wrench, "model-server": lambda sid: keys.model_stats(),
           "recorder": lambda sid: keys.recorder_stats(), "replay": keys.sim_state, "rtde": keys.rtde_stats}


@pytest.mark.parametrize("user, key_fn", [
    (f"interaction-{SID}", keys.sim_teleport), (f"human-{SID}", keys.pid_target), ("model-server", keys.pid_target),
    ("recorder", keys.sim_wrench), (f"replay-{SID}", keys.pid_target), (f"interaction-{SID}", keys.sim_wrench),
    (f"rtde-{SID}", keys.sim_wrench),
])
def test_each_new_role_puts_only_its_own_keys(secure, user, key_fn):
    key = key_fn(SID)
    with zenoh.open(_conf(secure, user)) as who, zenoh.open(_conf(secure, "collector")) as col, \
            zenoh.open(_conf(secure, f"sim-{SID}")) as sim, zenoh.open(_conf(secure, f"pid-{SID}")) as pid, \
            zenoh.open(_conf(secure, "observer")) as obs:
        receiver = pid if key_fn is keys.pid_target else sim
        at = _Inbox(receiver, key)
        # First the receiver's subscription is known at the router (an allowed put arrives) ...
        assert _put_until_seen(col, key, at, b"allowed")
        for _ in range(20):
            who.put(key, b"forbidden")
        # ... the router has handled them (a put of its own key that `who` sent after them has reached
        # an observer: one session's messages are handled in order) ...
        own = OWN_KEY[user.removesuffix(f"-{SID}")](SID)
        assert _put_until_seen(who, own, _Inbox(obs, own), b"after the forbidden puts"), own
        # ... and an allowed put sent after that arrives: nothing earlier is late.
        assert _put_until_seen(col, key, at, b"allowed, later")
        assert b"forbidden" not in at.got
