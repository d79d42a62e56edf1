"""The attacks an outsider tried against the loopback stacks, each replayed here (lab/attacks.py).

Seeded; small counts by default (the whole file runs in about a minute). The long run, ten times
the counts: ``python -m benchmarks.attack_suite`` (AHL_ATTACK_SCALE=10). Each test names the attack:
 1 bad JSON on the model metadata        2 a rogue model server (unsigned model)
 3 large static-torque queries at 500 Hz 4 a target with seq 2^64 - 1 to the recorder
 5 an invalid sampler id token           6 a malformed flood (stale/fresh flapping)
 7 forged rows (rogue static torques; tau
   5 Nm off on J2), answered first         8 a fake sampler holding postures
 9 the Rerun viewer binary outliving the recorder
10 a flood of predict queries, postures outside the joint limits, answers beyond the actuator limits
12 TORQUE commands beyond the motor limits (1e308 Nm)
14 a rogue robot description, answered while the simulator is down and beside it
15 with a server key: a rogue serving copied genuine artifacts, first and beside the real server
13 the model server in use gone: a stranger's token, a rogue serving genuine artifacts copied from
   disk, a renamed and a rolled-back signed artifact from it, the real server back beside it
(11, real time under CPU overload, is the overload policy's test.)
"""
import os
import signal
import time

import numpy as np
import psutil
import pytest
import zenoh

from lab.attacks import (
    FakeSampler,
    RogueModelServer,
    RogueRobotDescription,
    RogueSampleReplier,
    publish_bad_meta,
    query_flood,
    static_requests,
)
from lab.datacheck import check
from lab.fixtures import (
    ideal_robot,
    robot_of,
    rogue_artifact,
    trust_key,
    write_synthetic_artifacts,
)
from lab.harness import StatsWatch, free_port, start_stack
from shared import codec, keys
from shared import dataset as ds
from shared.codec import Kind
from shared.model_client import encode_request
from shared.stack_client import StackClient, wait_alive
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config

pytestmark = pytest.mark.integration
SCALE = int(os.environ.get("AHL_ATTACK_SCALE", "1"))
SEED = int(os.environ.get("AHL_ATTACK_SEED", "11"))
Q0 = np.array([1.0, -1.2, 1.9, -1.5, 0.3, 0.2])
THRESHOLDS = "1.5,1.5,1.0,0.6,0.5,0.3"


@pytest.fixture(scope="module")
def signed_models(tmp_path_factory):
    d = tmp_path_factory.mktemp("signed-models")
    write_synthetic_artifacts(d, hidden=300, n=2000, param=False)
    return d


def _realtime_stack(services, session, sid, *others, profile="ideal"):
    """A real-time sim + PID under sid on a robot profile, the arm teleported to Q0; others:
    (module, args, name) started at the same time (start-up is most of a test's time). Returns once
    the arm rests at Q0."""
    services("services.sim", "--sampler-id", sid, "--clock-mode", "realtime", "--profile", profile, name=f"sim-{sid}")
    services("services.pid", "--sampler-id", sid, "--profile", profile, name=f"pid-{sid}")
    procs = [services(module, *args, name=name) for module, args, name in others]
    wait_alive(session, keys.alive(sid, "sim"))
    wait_alive(session, keys.alive(sid, "pid"))
    client = StackClient(session, sid)
    client.wait_state(timeout_s=30)
    client.teleport(Q0[None])
    # Back at Q0 and still: the PID starts from a zero integrator, so the arm sags for a few hundred
    # ticks after the teleport; a posture read in that sag is not the one the arm holds.
    atol = 2e-5 if profile == "ideal" else 2e-3
    client.wait_state(timeout_s=30, predicate=lambda m: m["status"][0, codec.STATUS_EPOCH] >= 1
                      and np.abs(m["q"][0] - Q0).max() <= atol and np.abs(m["qd"][0]).max() <= 1e-3)
    return client, procs


# --- 1, 2: the model plane ---------------------------------------------------------------------------
def test_rogue_model_server_and_bad_metadata_never_move_the_arm(services, session, hub, signed_models, tmp_path):
    sid = "am"
    models = tmp_path / "models"       # the real server starts empty: the rogue's is the only model
    models.mkdir()
    with RogueModelServer(session, rogue_artifact(tmp_path / "rogue", readout_scale=1.5)) as rogue:
        client, (inter, server_proc) = _realtime_stack(services, session, sid, (
            "services.interaction", ("--sampler-id", sid, "--thresholds-nm", THRESHOLDS, "--torque-model", "fixed_0kg",
                                     "--trust-key-file", trust_key(signed_models), "--model-timeout-s", "0.5"),
            f"interaction-{sid}"), ("services.model_server", ("--model-dir", models, "--scan-period-s", "0.2"),
                                    "model_server"))
        stats = StatsWatch(session, keys.interaction_stats(sid))
        wait_alive(session, keys.interaction_alive(sid))
        before = client.wait_state(timeout_s=10)
        # 2: the rogue's weights are refused (unsigned), never loaded; the arm holds where it is.
        s = stats.wait(lambda s: s["models_untrusted"] >= 2, timeout_s=30)
        assert s["model_loads"] == 0 and s["holding"] and s["target_updates"] == 0 and rogue.weights_queries >= 2
        assert "unsigned" in s["model_untrusted"]
        # 1: malformed metadata (lists, numbers, no models object, bad UTF-8, deep nesting, bad types).
        n_meta = 40 * SCALE
        meta0 = stats.wait(fresh=True, timeout_s=30)["meta_rejected"]   # a baseline published now, not stale
        publish_bad_meta(session, n_meta, SEED)
        s = stats.wait(lambda s: s["meta_rejected"] >= meta0 + n_meta, timeout_s=30)
        assert inter.alive() and s["model_loads"] == 0 and s["target_updates"] == 0
        after = client.wait_state(timeout_s=10, after_seq=before.seq + 500)
        np.testing.assert_allclose(after["q"], before["q"], atol=1e-4)
        # The real server gets its signed model: that one is taken (the rogue's reply is refused
        # again), and from then on only that server's replies and metadata count.
        for f in signed_models.iterdir():
            if f.suffix in (".npz", ".json"):
                (models / f.name).write_bytes(f.read_bytes())
        server = StatsWatch(session, keys.model_stats()).wait(lambda x: x["models"], timeout_s=30)
        s = stats.wait(lambda s: s["model_loads"] == 1 and not s["holding"], timeout_s=40)
        assert s["server_id"] == server["server_id"] and s["model_trust"] == "signed with key synthetic"
        s = stats.wait(lambda s: s["meta_foreign"] > 0, timeout_s=10)   # the rogue's metadata, dropped
        assert s["model_loads"] == 1 and inter.alive()
        held = client.wait_state(timeout_s=10)
        with zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[hub])) as other:   # a session of its own
            _rogue_first_rename_rollback(services, session, other, stats, server_proc, signed_models, models,
                                         tmp_path, s["server_id"])
        np.testing.assert_allclose(client.wait_state(timeout_s=10)["q"], held["q"], atol=1e-3)


def _rogue_first_rename_rollback(services, session, other, stats, server_proc, signed_models, models, tmp_path,
                                 real_id):
    """13: with the stack of the test above (a rogue with an unsigned model alive throughout); the
    second rogue on the session `other` (a server is known by its session's id)."""
    from shared.trust import sign_artifact
    key = trust_key(signed_models)
    genuine = signed_models / "fixed_0kg.json"
    loads = stats.wait(timeout_s=10)["model_loads"]
    # The server in use goes: holding, and the rogue's token (its model refused) lifts nothing.
    server_proc.stop()
    s = stats.wait(lambda s: s["hold_reason"] == "model server gone" and s["server_id"] is None, timeout_s=30)
    s = stats.wait(lambda x: x["models_untrusted"] >= s["models_untrusted"] + 2, timeout_s=30)
    assert s["holding"] and s["hold_reason"] == "model server gone" and s["servers_lost"] == 1
    # A rogue that copied the genuine signed artifact is trusted for that artifact alone.
    renamed, older = tmp_path / "renamed", tmp_path / "older"
    for d, name in ((renamed, "fixed_3kg"), (older, "fixed_0kg")):
        d.mkdir()
        for suffix in (".npz", ".json"):
            (d / f"{name}{suffix}").write_bytes(genuine.with_suffix(suffix).read_bytes())
    sign_artifact(renamed / "fixed_3kg", key)             # genuine weights, signed for another name
    sign_artifact(older / "fixed_0kg", key, release=1)    # genuine weights, an older release
    with RogueModelServer(other, genuine) as copier:
        s = stats.wait(lambda s: s["server_id"] == copier.id and not s["holding"], timeout_s=30)
        assert s["model_loads"] == loads     # the same artifact: nothing new loaded
        copier.serve(renamed / "fixed_3kg.json")
        stats.wait(lambda s: s["renames"] >= 1, timeout_s=30)
        copier.serve(older / "fixed_0kg.json")
        s = stats.wait(lambda s: s["rollbacks"] >= 1, timeout_s=30)
        assert s["model_loads"] == loads and s["server_id"] == copier.id and not s["holding"]
        # The real server restarts while the rogue lives: its metadata is foreign, the rogue stays in use.
        services("services.model_server", "--model-dir", models, "--scan-period-s", "0.2", name="model_server-2")
        new_id = StatsWatch(session, keys.model_stats()).wait(lambda x: x["server_id"] != real_id, timeout_s=30)["server_id"]
        s = stats.wait(lambda s: s["servers_seen"] == 3, timeout_s=30)
        assert s["server_id"] == copier.id
    # The rogue goes: the real server is taken again, and only a verified server lifts the hold.
    s = stats.wait(lambda s: s["server_id"] == new_id and not s["holding"], timeout_s=30)
    assert s["servers_lost"] == 2 and s["model_loads"] == loads


# --- 15: a server key ---------------------------------------------------------------------------------
def test_with_a_server_key_a_rogue_is_never_used(services, session, signed_models, tmp_path):
    from shared.trust import generate_key
    sid = "ak"
    server_key = tmp_path / "server.key"
    generate_key(server_key, "srv")
    models = tmp_path / "models"
    models.mkdir()
    for f in signed_models.iterdir():
        if f.suffix in (".npz", ".json"):
            (models / f.name).write_bytes(f.read_bytes())
    with RogueModelServer(session, signed_models / "fixed_0kg.json") as rogue:
        _realtime_stack(services, session, sid, (
            "services.interaction", ("--sampler-id", sid, "--thresholds-nm", THRESHOLDS, "--trust-key-file",
                                     trust_key(signed_models), "--server-key-file", server_key, "--model-timeout-s", "0.5"),
            f"interaction-{sid}"))
        stats = StatsWatch(session, keys.interaction_stats(sid))
        # Genuine artifacts, but no key: never used.
        s = stats.wait(lambda s: s["servers_unproven"] >= 2, timeout_s=30)
        assert s["model_loads"] == 0 and s["holding"] and s["server_id"] is None and rogue.weights_queries == 0
        services("services.model_server", "--model-dir", models, "--server-key-file", server_key, name="model_server")
        real = StatsWatch(session, keys.model_stats()).wait(lambda x: x["models"], timeout_s=30)["server_id"]
        s = stats.wait(lambda s: s["model_loads"] == 1 and not s["holding"], timeout_s=40)
        assert s["server_id"] == real and s["model_trust"] == "signed with key synthetic"


# --- 14: the robot description -------------------------------------------------------------------------
def test_a_rogue_robot_description_never_sticks(services, session, tmp_path):
    sid = "ar"
    models_dir = tmp_path / "ur5-models"
    write_synthetic_artifacts(models_dir, hidden=200, n=1500, param=False, profile="ur5")
    ur5 = robot_of("ur5")
    with RogueRobotDescription(session, sid, ideal_robot()) as rogue:
        # The simulator is down: the rogue's answer is all there is, and the ur5 model is refused for it.
        services("services.interaction", "--sampler-id", sid, "--model-source", "file",
                 "--torque-model", models_dir / "fixed_0kg", "--trust-key-file", trust_key(models_dir),
                 "--friction-mode", "admittance", "--thresholds-nm", THRESHOLDS, name=f"interaction-{sid}")
        wait_alive(session, keys.interaction_alive(sid))
        stats = StatsWatch(session, keys.interaction_stats(sid))
        s = stats.wait(lambda s: s["sim_robot_hash"] == ideal_robot()["hash"], timeout_s=30)
        assert s["holding"] and rogue.queries >= 1
        # The real ur5 simulator starts: its token makes the service ask again; two answers differ,
        # so neither is taken (a conflict, held), however long the rogue goes on.
        client, _ = _realtime_stack(services, session, sid, profile="ur5")
        s = stats.wait(lambda s: s["sim_robot_conflicts"] >= 2, timeout_s=40)
        assert s["holding"] and s["sim_robot_hash"] is None and not s["friction_aware"]
    # The rogue goes: the simulator's own description is taken, the ur5 rule with it, and guiding starts.
    s = stats.wait(lambda s: s["sim_robot_hash"] == ur5["hash"] and not s["holding"], timeout_s=40)
    assert s["friction_aware"] and s["model_refused"] is None


# --- 10: the model server's bounds ----------------------------------------------------------------------
def test_model_server_bounds_queries_postures_and_answers(services, session, signed_models, tmp_path):
    d = tmp_path / "models"
    d.mkdir()
    for f in signed_models.iterdir():
        (d / f.name).write_bytes(f.read_bytes())
    rogue_artifact(d, "huge", readout_scale=100.0)     # answers ~5000 Nm on joint 2
    server = services("services.model_server", "--model-dir", d, "--predict-queue", "4", name="model_server")
    wait_alive(session, keys.model_alive())
    watch = StatsWatch(session, keys.model_stats())
    proc = psutil.Process(server.pid)
    rng = np.random.default_rng(SEED)
    from shared.workspace import uniform_postures
    q = uniform_postures(1024, seed=SEED)
    flood = query_flood(session, keys.model_predict() + "?model=fixed_0kg",
                        [encode_request(q, seq=i) for i in range(100 * SCALE)], window=100 * SCALE)
    rss_after_first = proc.memory_info().rss
    flood2 = query_flood(session, keys.model_predict() + "?model=fixed_0kg",
                         [encode_request(q, seq=i) for i in range(100 * SCALE)], window=100 * SCALE)
    rss_after_second = proc.memory_info().rss
    for f in (flood, flood2):
        # Every query answered: with a prediction of all 1024 rows, or at once with "busy".
        assert f["none"] == 0 and f["error"] == 0 and f["ok"] + f["busy"] == 100 * SCALE, f
        assert f["ok"] >= 4 and f["busy"] > 0 and set(f["rows"]) == {1024}
    # Memory returns: a second flood as large as the first grows the server by < 50 MB (an
    # unbounded queue held every batch: +374 MB for 1000).
    assert rss_after_second - rss_after_first < 50e6, (rss_after_first, rss_after_second)
    bad = q[:8].copy()
    bad[3, 0] = 7.0 + rng.random()      # beyond the 2 pi joint limit
    refused = query_flood(session, keys.model_predict() + "?model=fixed_0kg", [encode_request(bad)])
    too_many = query_flood(session, keys.model_predict() + "?model=fixed_0kg",
                           [codec.encode(Kind.PREDICT_REQUEST, 0, 0.0, np.tile(q, (2, 1)), np.zeros((2048, 6)))])
    beyond = query_flood(session, keys.model_predict() + "?model=huge", [encode_request(q[:8])])
    assert "outside the joint limits" in refused["errors"][0]
    assert "at most 1024" in too_many["errors"][0]
    assert "beyond the actuator limits" in beyond["errors"][0] and beyond["ok"] == 0
    busy = flood["busy"] + flood2["busy"]
    # predict_queries is counted just after the reply is sent: wait for it too, then assert it exactly
    s = watch.wait(lambda s: s["predict_torque_beyond_limits"] >= 1
                   and s["predict_queries"] >= flood["ok"] + flood2["ok"], timeout_s=30)
    assert s["predict_torque_beyond_limits"] == 1
    assert s["predict_busy"] == busy and s["predict_outside_limits"] == 1 and s["predict_batch_too_large"] == 1
    assert s["predict_queries"] == flood["ok"] + flood2["ok"] and server.alive()


# --- 3, 6: a real-time stack under load and garbage ---------------------------------------------------
def test_malformed_flood_and_large_static_queries_neither_flap_nor_starve(services, session):
    sid = "ar"
    client, (inter,) = _realtime_stack(services, session, sid, (
        "services.interaction", ("--sampler-id", sid, "--model-source", "nominal", "--thresholds-nm", THRESHOLDS),
        f"interaction-{sid}"))
    wait_alive(session, keys.interaction_alive(sid))
    sim_w, pid_w = StatsWatch(session, keys.sim_stats(sid)), StatsWatch(session, keys.pid_stats(sid))
    int_w = StatsWatch(session, keys.interaction_stats(sid))
    int_w.wait(lambda s: not s["holding"], timeout_s=30)
    # baselines published after this point (a stale one would miss events just before the flood)
    sim0, pid0, int0 = (w.wait(fresh=True, timeout_s=30) for w in (sim_w, pid_w, int_w))
    # 6: four malformed STATEs per tick for 2 s while valid ones keep coming at 500 Hz.
    import zenoh
    pub = session.declare_publisher(keys.sim_state(sid), congestion_control=zenoh.CongestionControl.BLOCK)
    garbage = [b"", b"AH\x01\x01", codec.encode(Kind.TORQUE, 1, 0.0, np.zeros((1, 6))),
               codec.encode(Kind.STATE, 1, 0.0, *[np.zeros((2, 6))] * 4)]      # wrong kind, wrong K
    sent, end = 0, time.monotonic() + 2.0 * SCALE
    while time.monotonic() < end:
        for g in garbage:
            pub.put(g)
        sent += len(garbage)
        time.sleep(0.002)
    pub.undeclare()
    p = pid_w.wait(lambda s: s["rejected"].get("state", 0) >= pid0["rejected"].get("state", 0) + sent, timeout_s=30)
    i = int_w.wait(lambda s: s["rejected"].get("state", 0) >= int0["rejected"].get("state", 0) + sent, timeout_s=30)
    assert p["stale_events"] == pid0["stale_events"] and not p["stale"]
    assert i["stale_events"] == int0["stale_events"] and i["hold_events"] == int0["hold_events"]
    # 12: TORQUE commands of 1e308 Nm from a stranger: finite, so the codec passes them; the
    # simulator rejects every one (beyond the motor limits) and the arm stays where it is.
    held = client.wait_state(timeout_s=30)["q"][0].copy()
    pub = session.declare_publisher(keys.pid_torque(sid), congestion_control=zenoh.CongestionControl.BLOCK)
    absurd = np.zeros((1, 6))
    absurd[0, 1] = 1e308
    for n in range(200 * SCALE):
        pub.put(codec.encode(Kind.TORQUE, n, 0.0, absurd))
        time.sleep(0.001)
    pub.undeclare()
    s = sim_w.wait(lambda s: s["rejected"].get("torque", 0) >= sim0["rejected"].get("torque", 0) + 200 * SCALE,
                   timeout_s=30)
    assert s["brake_events"] == sim0["brake_events"]
    assert np.abs(client.wait_state(timeout_s=30, after_seq=s["seq"])["q"][0] - held).max() < 1e-3
    # 3: large static-torque queries (the attack: 620 of 4096 postures): every one gets an answer
    # (1024 postures at most per query: larger ones are refused at once) or a "busy" error reply,
    # and the tick loop is not starved: no brake event.
    big = static_requests(31 * SCALE, 4096, SEED) + static_requests(31 * SCALE, 1024, SEED + 1)
    out = query_flood(session, keys.sim_static_torque(sid), big, window=64)
    assert out["none"] == 0 and out["ok"] + out["busy"] + out["error"] == len(big), out
    assert 0 < out["error"] <= 31 * SCALE and all("at most 1024" in e for e in out["errors"])   # or busy first
    assert out["ok"] >= 1 and set(out["rows"]) == {1024}
    s = sim_w.wait(lambda s: s["static_queries"] >= sim0["static_queries"] + out["ok"], timeout_s=20)
    assert s["static_queries"] - sim0["static_queries"] == out["ok"]
    assert s["brake_events"] == sim0["brake_events"] and not s["braked"]
    assert inter.alive() and client.wait_state(timeout_s=30, after_seq=s["seq"])   # still publishing after the flood


# --- 4: the recorder ----------------------------------------------------------------------------------
def test_extreme_seq_and_time_do_not_kill_the_recorder(services, session, tmp_path):
    sid = "rc"
    rec = services("services.recorder", "--sampler-ids", sid, "--save", tmp_path / "r.rrd", "--pose-rate-hz", "0",
                   "--flush-period-s", "0.1", name="recorder")
    wait_alive(session, keys.alive(sid, "recorder"), 60)
    watch = StatsWatch(session, keys.recorder_stats())
    import zenoh
    pubs = {fn: session.declare_publisher(fn(sid), congestion_control=zenoh.CongestionControl.BLOCK)
            for fn in (keys.sim_state, keys.pid_target, keys.interaction_status, keys.sim_stats)}
    zeros = np.zeros((1, 6))
    pubs[keys.sim_state].put(codec.encode(Kind.STATE, 1, 0.002, *[zeros] * 4))
    top = 2 ** 64 - 1
    for _ in range(5 * SCALE):
        pubs[keys.pid_target].put(codec.encode(Kind.TARGET, top, 0.0, zeros))
        pubs[keys.sim_state].put(codec.encode(Kind.STATE, top, 0.004, *[zeros] * 4))
        pubs[keys.interaction_status].put(codec.encode(Kind.INTERACTION, 2, 1e300, *[zeros] * 6))
        pubs[keys.sim_stats].put(b'{"tick": ' + b"9" * 400 + b', "rejected_total": 1e999}')
    pubs[keys.sim_state].put(codec.encode(Kind.STATE, 2, 0.006, *[zeros] * 4))
    s = watch.wait(lambda s: s["received"] >= 2 + 20 * SCALE and s["samplers"][sid]["rows"].get("state") == 2,
                   timeout_s=30)
    assert rec.alive()
    n = 5 * SCALE
    assert s["rejected"] == {f"{sid}/target": n, f"{sid}/state": n, f"{sid}/interaction": n}, s


# --- 5, 8: the collector -------------------------------------------------------------------------------
def test_invalid_token_and_a_fake_sampler_do_not_stall_the_collector(services, session, tmp_path):
    # 5: a token whose sampler id is no valid key chunk; 8: a sampler that takes postures, never answers.
    with FakeSampler(session, "x.y"), FakeSampler(session, "fk", robot=ideal_robot()) as fake:
        progress = StatsWatch(session, keys.collector_progress())
        out = tmp_path / "ds"
        col = services("services.collector", "--dataset-dir", out, "--generator", "uniform", "--count",
                       str(40 * SCALE), "--assign-timeout-s", "1.0", "--progress-period-s", "0.2", "--shard-rows", "16",
                       name="collector")
        # The fake joins first and is handed every posture; the real stack comes later.
        progress.wait(lambda p: "fk" in p["per_sampler"] and p["in_flight"] > 0, timeout_s=30)
        start_stack(services, session, "ok", "--arms", "4")
        assert col.proc.wait(120) == 0, col.output()[-3000:]
        p = progress.wait(lambda p: p["complete"], timeout_s=30)   # its last message, not the latest one seen yet
        assert p["complete"] and p["timed_out"] > 0 and fake.assigned > 0 and fake.jobs == 1
        assert p["rejected"].get("liveliness", 0) >= 1
    r = check(out)
    assert r["ok"] and r["rows"] == 40 * SCALE, r


# --- 7: rogue static torques in the rows -------------------------------------------------------------
@pytest.mark.parametrize("forged", ["static_1234", "tau_plus_5nm_j2"])
def test_forged_rows_are_never_recorded(services, session, tmp_path, forged):
    """7: a stranger who reads the assignments answers every posture first, as the stack would
    (rogue static torques; or the nominal static torque with tau 5 Nm off on J2): the collector
    takes none of it, the dataset is the simulator's own and passes the check."""
    sid = "rg"
    rogue_args = {"static_1234": dict(tau_static_nm=1234.5),
                  "tau_plus_5nm_j2": dict(tau_static_nm=None, tau_offset_nm=(0, 5.0, 0, 0, 0, 0))}[forged]
    with RogueSampleReplier(session, sid, **rogue_args) as rogue:
        start_stack(services, session, sid, "--arms", "2")
        out = tmp_path / "ds"
        col = services("services.collector", "--dataset-dir", out, "--generator", "uniform", "--count",
                       str(20 * SCALE), "--progress-period-s", "0", name="collector")
        assert col.proc.wait(120) == 0, col.output()[-3000:]
    final = ds.read_manifest(out)["collector"]            # its counters at the end
    assert rogue.answered > 0 and final["forged"] >= 1 and final["complete"]
    r = check(out)
    assert r["ok"] and r["rows"] == 20 * SCALE and r["tau_static_off_rows"] == 0, r["problems"]
    assert (ds.read_dataset(out)["sampler"] == sid).all()


# --- 9: the viewer binary ends with the recorder -------------------------------------------------------
def test_the_viewer_binary_ends_with_a_killed_recorder(services, session):
    rec = services("services.recorder", "--sampler-ids", "vw", "--serve", "--grpc-port", str(free_port()),
                   "--web-port", str(free_port()), "--pose-rate-hz", "0", name="recorder")
    wait_alive(session, keys.alive("vw", "recorder"), 60)
    viewers = [c for c in psutil.Process(rec.pid).children(recursive=True) if "rerun" in " ".join(c.cmdline())]
    assert viewers, "the recorder started no viewer"
    os.kill(rec.pid, signal.SIGKILL)
    _, alive = psutil.wait_procs(viewers, timeout=30)
    assert not alive, [p.cmdline() for p in alive]
