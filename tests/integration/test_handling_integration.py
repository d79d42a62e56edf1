"""Hand guiding over loopback Zenoh: real-time sim + PID + model server + interaction as processes."""
import numpy as np
import pytest

from lab.fixtures import trust_key, write_synthetic_artifacts
from services.virtual_human.core import PushConfig
from services.virtual_human.main import push
from shared import codec, keys
from shared.codec import Kind
from shared.stack_client import StackClient, wait_alive
from lab.harness import StatsWatch
from shared.ur5.params import TORQUE_LIMIT_NM
from shared.workspace import in_workspace

pytestmark = pytest.mark.integration
Q0 = np.array([1.0, -1.2, 1.9, -1.5, 0.3, 0.2])   # inside Table I
# Thresholds above the synthetic test models' largest error (~0.2-0.4 Nm), as the Table IV procedure would.
THRESHOLDS = "1.5,1.5,1.0,0.6,0.5,0.3"


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("handling-models")
    write_synthetic_artifacts(d, hidden=800, n=5000)
    return d


def _stack(services, session, sid, model_dir, *interaction_args, profile="ideal", thresholds=THRESHOLDS):
    services("services.sim", "--sampler-id", sid, "--clock-mode", "realtime", "--profile", profile, name=f"sim-{sid}")
    services("services.pid", "--sampler-id", sid, "--profile", profile, name=f"pid-{sid}")
    server = services("services.model_server", "--model-dir", model_dir, name="model_server")
    inter = services("services.interaction", "--sampler-id", sid, "--thresholds-nm", thresholds,
                     "--trust-key-file", trust_key(model_dir), *interaction_args, name=f"interaction-{sid}")
    for key in (keys.alive(sid, "sim"), keys.alive(sid, "pid"), keys.model_alive(), keys.interaction_alive(sid)):
        wait_alive(session, key)
    client = StackClient(session, sid)
    client.wait_state(timeout_s=20)
    client.teleport(Q0[None])
    stats = StatsWatch(session, keys.interaction_stats(sid))
    # Guiding once the teleport has settled (the service holds for its settle time after a teleport).
    stats.wait(lambda s: not s["holding"] and s["target"] and np.allclose(s["target"][0], Q0, atol=1e-3), timeout_s=30)
    return client, stats, server, inter


class Targets:
    def __init__(self, session, sid):
        self.rows = []
        self._sub = session.declare_subscriber(keys.pid_target(sid), lambda s: self.rows.append(s.payload.to_bytes()))

    def decoded(self):
        return np.array([codec.decode(r, Kind.TARGET)["q"][0] for r in list(self.rows)]).reshape(-1, 6)


def test_push_follows_stops_and_holds_without_model_server(services, session, model_dir):
    sid = "hg"
    client, stats, server, _ = _stack(services, session, sid, model_dir, "--torque-model", "fixed_0kg")
    targets = Targets(session, sid)
    taus = []
    sub = session.declare_subscriber(keys.sim_state(sid), lambda s: taus.append(codec.decode(s.payload.to_bytes())["tau"][0]))
    # No drift at rest: 3 s of simulated time with no force.
    first = client.newest()
    q_a = first["q"][0].copy()
    q_b = client.wait_state(timeout_s=30, predicate=lambda m: m.sim_time_s >= first.sim_time_s + 3.0)["q"][0].copy()
    assert np.abs(q_b - q_a).max() < 1e-3, q_b - q_a
    assert stats.wait(fresh=True, timeout_s=30)["target_updates"] == 0   # none up to now
    # A 30 N push along +x for 1 s: the flange follows along +x, and stops after release.
    report = push(session, PushConfig(sampler_id=sid, direction=(1, 0, 0), force_n=30.0, delay_s=0.2, hold_s=1.0,
                                      after_s=3.0))
    print(report)
    d = np.asarray(report["displacement_final_m"])
    assert report["along_push_final_m"] > 0.02, report
    assert report["along_push_final_m"] > 0.7 * np.linalg.norm(d), report   # mostly along the push
    assert report["stopped"], report
    t = targets.decoded()
    assert len(t) > 10 and in_workspace(t).all()
    sub.undeclare()
    assert np.all(np.abs(np.array(taus)) <= TORQUE_LIMIT_NM + 1e-9)
    # The model server goes away: the service holds the posture and says so.
    server.kill9()
    s = stats.wait(lambda s: s["holding"] and "gone" in s["hold_reason"], timeout_s=30)
    n_updates = s["target_updates"]
    before = client.newest()["q"][0].copy()
    report = push(session, PushConfig(sampler_id=sid, direction=(1, 0, 0), force_n=30.0, delay_s=0.1, hold_s=0.5,
                                      after_s=1.5))
    s = stats.wait(lambda s: s["holding"], timeout_s=30, fresh=True)   # published after the push
    assert s["target_updates"] == n_updates           # no target moved while holding
    after = client.newest()["q"][0]
    assert np.abs(after - before).max() < 2e-3        # the PID brought it back to the held target
    assert abs(report["along_push_final_m"]) < 2e-3


def test_unannounced_payload_change_is_absorbed(services, session, model_dir):
    sid = "pl"
    client, stats, _, _ = _stack(services, session, sid, model_dir, "--torque-model", "param",
                                 "--payload-mode", "inferred", "--declared-payload-kg", "0")
    q_a = client.newest()["q"][0].copy()
    client.payload(np.array([[2.0, 0.0, 0.0, 0.05]]))   # nobody tells the interaction service
    client.wait_state(timeout_s=10, predicate=lambda m: m["status"][0, codec.STATUS_PAYLOAD_KG] == 2.0)
    stats.wait(lambda s: s["absorbed"] >= 1, timeout_s=30)
    # back at rest after the sag
    q_b = client.wait_state(timeout_s=30, predicate=lambda m: np.abs(m["qd"]).max() < 1e-3)["q"][0]
    s = stats.wait(lambda s: s["absorbed"] >= 1, timeout_s=30, fresh=True)   # counters up to the rest, not the absorption
    assert s["target_updates"] == 0, s
    assert s["absorbed"] >= 1
    assert s["payload_kg"][0] == pytest.approx(2.0, abs=0.25)
    # The target never moved; the PID recovers the short sag (under heavy CPU load a PID stale-state
    # reset can re-latch the posture a few mrad off, hence the tolerance).
    assert np.abs(q_b - q_a).max() < 1e-2
    # And the arm is still guidable with the absorbed payload.
    report = push(session, PushConfig(sampler_id=sid, direction=(0, 1, 0), force_n=30.0, delay_s=0.1, hold_s=1.0,
                                      after_s=3.0))
    assert report["along_push_final_m"] > 0.02 and report["stopped"], report


def test_on_ur5_the_friction_aware_rule_holds_still_then_follows_and_stops(services, session, model_dir):
    """The ur5 profile (friction, current-based torque sensing, latency) with the nominal model: at
    rest nothing moves (the friction band and the noise are far above these thresholds), a 30 N push
    moves the flange along it, and the arm stops after release."""
    sid = "fr"
    client, stats, _, _ = _stack(services, session, sid, model_dir, "--model-source", "nominal", "--friction-mode", "aware",
                                 "--gain-rad-per-nm-s", "0.004,0.003,0.006,0.1,0.1,0.1", profile="ur5",
                                 thresholds="1.5,1.5,1.5,0.15,0.15,0.15")
    assert stats.wait(lambda s: s["friction_aware"], timeout_s=30)["friction_mode"] == "aware"
    start = client.wait_state()
    rest = client.wait_state(timeout_s=20, predicate=lambda m: m.sim_time_s > start.sim_time_s + 3.0)
    assert np.abs(rest["q"][0] - start["q"][0]).max() < 1e-4          # 3 s at rest: no motion
    assert stats.wait(fresh=True, timeout_s=30)["target_updates"] == 0   # none up to now
    report = push(session, PushConfig(sampler_id=sid, profile="step", direction=(1.0, 0.0, 0.0), force_n=30.0,
                                      delay_s=0.2, hold_s=1.0, after_s=3.0))
    assert report["along_push_final_m"] > 0.01, report
    assert report["stopped"], report


def test_on_ur5_per_posture_thresholds_from_a_band_model(services, session, model_dir, tmp_path):
    """The paper's rule on ur5 with thresholds per posture from a friction band model (here one that
    says the band is the break-away torque everywhere) plus a margin: the service takes its
    thresholds from the model, nothing moves at rest, and a 30 N push above the band is followed
    and stops after release."""
    from lab.fixtures import constant_band_model
    from shared.models import save_artifact
    from shared.trust import sign_artifact
    band_js = save_artifact(tmp_path / "band", constant_band_model("ur5"))[1]
    sign_artifact(band_js, trust_key(model_dir))
    sid = "fb"
    client, stats, _, _ = _stack(services, session, sid, model_dir, "--model-source", "nominal",
                                 "--band-model", str(tmp_path / "band"), "--band-margin-nm", "1.0,1.0,1.0,0.3,0.3,0.3",
                                 "--gain-rad-per-nm-s", "0.004,0.003,0.006,0.1,0.1,0.1", profile="ur5")
    s = stats.wait(lambda s: s["band_model"] and s["thresholds_nm"] and s["thresholds_nm"][0] > 5, timeout_s=30)
    np.testing.assert_allclose(s["thresholds_nm"], [7.0, 7.0, 7.0, 2.1, 2.1, 2.1])   # stiction 6 / 1.8 + margin
    assert s["band_trust"].startswith("signed")
    start = client.wait_state()
    rest = client.wait_state(timeout_s=20, predicate=lambda m: m.sim_time_s > start.sim_time_s + 3.0)
    assert np.abs(rest["q"][0] - start["q"][0]).max() < 1e-4          # 3 s at rest: no motion
    assert stats.wait(fresh=True, timeout_s=30)["target_updates"] == 0
    report = push(session, PushConfig(sampler_id=sid, profile="step", direction=(1.0, 0.0, 0.0), force_n=30.0,
                                      delay_s=0.2, hold_s=1.0, after_s=3.0))
    assert report["along_push_final_m"] > 0.01, report
    assert report["stopped"], report
