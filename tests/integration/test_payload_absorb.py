"""Unannounced payloads never move the arm (payload mode estimated), on a real-time stack over loopback
Zenoh, on both robot profiles: twelve arms at twelve Table I postures each get a payload of 0-5 kg
with a CoG within 0.15 m of the flange (one of them 2 kg at (0.05, 0, 0.08) m), all at once, telling
nobody. The arms sag, the PID recovers, the interaction service absorbs every payload without a
target update (every arm back at its posture after the sag, within 1 mrad on the ideal arm and
within the PID's own hold band on ur5), and on the ideal arm a push afterwards is still followed."""
import numpy as np
import pytest

from lab.fixtures import hold_band_rad, random_payloads
from lab.harness import StatsWatch
from services.virtual_human.core import PushConfig
from services.virtual_human.main import push
from shared import codec, keys
from shared.config import REPO_ROOT
from shared.stack_client import StackClient, wait_alive
from shared.workspace import uniform_postures

pytestmark = pytest.mark.integration
K = 12
# the deploy settings of each profile (the admittance law, its thresholds and gains)
SETTINGS = {"ideal": REPO_ROOT / "deploy/config/handling-ideal.toml", "ur5": REPO_ROOT / "deploy/config/handling.toml"}


@pytest.mark.parametrize("profile", ["ideal", "ur5"])
def test_unannounced_payloads_are_absorbed_without_moving_the_arm(services, session, profile):
    sid = f"ab{profile[:2]}"
    q0 = uniform_postures(K, seed=7)
    services("services.sim", "--sampler-id", sid, "--arms", str(K), "--clock-mode", "realtime", "--profile", profile,
             name=f"sim-{sid}")
    services("services.pid", "--sampler-id", sid, "--profile", profile, name=f"pid-{sid}")
    services("services.interaction", "--sampler-id", sid, "--model-source", "nominal", "--payload-mode", "estimated",
             "--declared-payload-kg", "0", "--settings", SETTINGS[profile], name=f"interaction-{sid}")
    for key in (keys.alive(sid, "sim"), keys.alive(sid, "pid"), keys.interaction_alive(sid)):
        wait_alive(session, key, 90)
    client = StackClient(session, sid)
    stats = StatsWatch(session, keys.interaction_stats(sid))
    epoch = client.wait_state(timeout_s=30)["status"][:, codec.STATUS_EPOCH].copy()
    before = stats.wait(timeout_s=60, fresh=True)["teleport_resets"]
    client.teleport(q0)
    client.wait_state(timeout_s=30, predicate=lambda m: (m["status"][:, codec.STATUS_EPOCH] > epoch).all())
    stats.wait(lambda s: s["teleport_resets"] > before and not s["holding"], timeout_s=60)
    rest = client.wait_state(timeout_s=30, predicate=lambda m: np.abs(m["qd"]).max() < 1e-4)
    q_ref, updates = rest["q"].copy(), stats.wait(timeout_s=30, fresh=True)["target_updates"]
    # Put the payloads on, telling nobody; then 4 s of simulated time.
    payloads = random_payloads(K, seed=11)
    client.payload(payloads)
    on = client.wait_state(timeout_s=10, predicate=lambda m: np.allclose(m["status"][:, codec.STATUS_PAYLOAD], payloads))
    late = client.wait_state(timeout_s=60, predicate=lambda m: m.sim_time_s > on.sim_time_s + 4.0
                             and np.abs(m["qd"]).max() < 1e-3)
    s = stats.wait(timeout_s=30, fresh=True)
    assert s["target_updates"] == updates, s                   # no target moved for a payload
    dev = np.abs(late["q"] - q_ref)
    # The PID brought every arm back after its sag: within 1 mrad (the goal), or its hold band where
    # that is wider (a wrist's break-away hop on ur5).
    assert (dev < np.maximum(hold_band_rad(profile), 1e-3)).all(), dev.max(axis=0)
    assert s["absorbed"] >= 1, s
    if profile == "ideal":
        # And a push is still followed: 30 N along +y on arm 0, for 1 s. (On ur5 a push the friction
        # band can hold reads as a payload at rest: docs/handling.md, payload estimation.)
        report = push(session, PushConfig(sampler_id=sid, arm=0, direction=(0.0, 1.0, 0.0), force_n=30.0,
                                          delay_s=0.1, hold_s=1.0, after_s=2.0))
        assert report["along_push_final_m"] > 0.01 and report["stopped"], report
