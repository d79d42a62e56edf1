"""Online payload estimation in the interaction service (payload mode estimated), real-time stack over
loopback Zenoh: a 2 kg payload with an off-axis CoG put on unannounced is absorbed (no target moves),
refined at a second rest posture, switched in once confident, and published on its key."""
import json
import threading
import time

import numpy as np
import pytest

from lab.harness import StatsWatch
from lab.identify import IdentifyConfig, identify
from shared import codec, keys
from shared.stack_client import StackClient, wait_alive

pytestmark = pytest.mark.integration
Q0 = np.array([1.0, -1.2, 1.9, -1.5, 0.3, 0.2])       # inside Table I
Q1 = np.array([4.87, -0.38, 2.29, -0.08, -0.57, 0.81])   # inside Table I, another flange orientation
TRUE = np.array([2.0, 0.08, -0.05, 0.1])              # mass kg, CoG m
THRESHOLDS = "1.5,1.5,1.0,0.6,0.5,0.3"


class PayloadKey:
    def __init__(self, session, sid):
        self.msgs, self._lock = [], threading.Lock()
        self._sub = session.declare_subscriber(keys.interaction_payload(sid), self._on)

    def _on(self, sample):
        with self._lock:
            self.msgs.append(json.loads(sample.payload.to_bytes()))

    def wait(self, predicate, timeout_s=30.0):
        """The newest message that satisfies predicate."""
        deadline, msg = time.monotonic() + timeout_s, None
        while time.monotonic() < deadline:
            with self._lock:
                msg = self.msgs[-1] if self.msgs else None
            if msg is not None and predicate(msg):
                return msg
            time.sleep(0.02)
        raise TimeoutError(f"no matching payload estimate; last: {msg}")


def _estimated_stack(services, session, sid):
    """A real-time ideal stack with the interaction service in payload mode estimated (nominal
    model, declared 0 kg): its client, stats watch and payload key."""
    services("services.sim", "--sampler-id", sid, "--clock-mode", "realtime", name=f"sim-{sid}")
    services("services.pid", "--sampler-id", sid, name=f"pid-{sid}")
    services("services.interaction", "--sampler-id", sid, "--thresholds-nm", THRESHOLDS, "--model-source", "nominal",
             "--payload-mode", "estimated", "--declared-payload-kg", "0", name=f"interaction-{sid}")
    for key in (keys.alive(sid, "sim"), keys.alive(sid, "pid"), keys.interaction_alive(sid)):
        wait_alive(session, key, 90)
    client = StackClient(session, sid)
    client.wait_state(timeout_s=30)
    return client, StatsWatch(session, keys.interaction_stats(sid)), PayloadKey(session, sid)


def _teleport_and_settle(client, stats, q):
    before = stats.wait(fresh=True, timeout_s=30)["teleport_resets"]
    epoch = client.newest()["status"][0, codec.STATUS_EPOCH]
    client.teleport(q[None])
    client.wait_state(timeout_s=30, predicate=lambda m: m["status"][0, codec.STATUS_EPOCH] > epoch)
    stats.wait(lambda s: s["teleport_resets"] > before and not s["holding"], timeout_s=60)


def test_payload_estimated_online_and_switched_without_moving_the_arm(services, session):
    sid = "po"
    client, stats, payload = _estimated_stack(services, session, sid)
    _teleport_and_settle(client, stats, Q0)
    assert stats.wait(fresh=True, timeout_s=30)["target_updates"] == 0
    # Put the payload on, telling nobody: the arm sags, the PID recovers, the service absorbs it.
    client.payload(TRUE[None])
    s = stats.wait(lambda s: s["absorbed"] >= 1 and s["payload_est_postures"] >= 1, timeout_s=60)
    assert s["target_updates"] == 0, s
    # absorbed from one tick at rest (the PID still recovering the sag: within 0.25 kg, as the inferred
    # mode); the row averaged once still gives the mass (one posture determines it)
    assert s["payload_in_use_mass_kg"] == pytest.approx(2.0, abs=0.25)
    assert s["payload_est_mass_kg"] == pytest.approx(2.0, abs=0.02)
    assert s["payload_est_in_use"] == 0.0                                  # not yet confident
    # A second rest posture (a person guiding it there; here a teleport): confident, switched in.
    _teleport_and_settle(client, stats, Q1)
    s = stats.wait(lambda s: s["payload_est_in_use"] == 1.0, timeout_s=60)
    assert s["target_updates"] == 0, s
    assert s["payload_switches"] >= 1 and s["payload_est_postures"] >= 2
    # The ideal simulator's torque at rest is the nominal model's: close to exact (settle and
    # rest detection: |qd| < 5e-3 rad/s); bounds 20 g and 5 mm.
    assert s["payload_est_mass_kg"] == pytest.approx(2.0, abs=0.02)
    np.testing.assert_allclose([s["payload_est_cog_x_m"], s["payload_est_cog_y_m"], s["payload_est_cog_z_m"]],
                               TRUE[1:], atol=5e-3)
    # the estimate's key is published after the stats of the same loop pass: wait for the switch there too
    msg = payload.wait(lambda m: m["arms"][0]["in_use"])
    arm = msg["arms"][0]
    assert msg["sampler_id"] == sid and arm["in_use"] and arm["confident"]
    np.testing.assert_allclose(arm["in_use_cog_m"], TRUE[1:], atol=5e-3)
    # late joiners: the queryable answers with the same estimate
    replies = [json.loads(r.ok.payload.to_bytes()) for r in session.get(keys.interaction_payload(sid), timeout=5.0)
               if r.ok is not None]
    assert replies and replies[0]["arms"][0]["in_use"]
    # the arm did not move by itself: still at Q1 (within the PID's hold), no target ever sent
    assert np.abs(client.newest()["q"][0] - Q1).max() < 5e-3
    assert stats.wait(fresh=True, timeout_s=30)["target_updates"] == 0


def test_a_payload_is_identified_on_request_by_two_sided_rests(services, session):
    # The payload wizard over Zenoh: an unannounced 2 kg is absorbed (no target moves), then an
    # identify query drives the arm through two-sided rests at 2 postures and back; the payload
    # key reports the identification and the payload in use is the payload put on.
    sid = "pi"
    client, stats, payload = _estimated_stack(services, session, sid)
    _teleport_and_settle(client, stats, Q0)
    client.payload(TRUE[None])
    stats.wait(lambda s: s["absorbed"] >= 1 and s["target_updates"] == 0, timeout_s=60)
    with pytest.raises(RuntimeError, match="unknown identify request fields"):
        client.identify({"arm": [0]})
    assert stats.wait(fresh=True, timeout_s=30)["rejected"].get("identify", 0) == 1
    result = {}
    wizard = threading.Thread(target=lambda: result.update(identify(session, IdentifyConfig(sampler_id=sid, postures=2,
                                                                                             timeout_s=90))))
    wizard.start()                                       # python -m lab.identify, as a user runs it
    stats.wait(lambda s: s["mode"] == "identifying", timeout_s=30)
    with pytest.raises(RuntimeError, match="not guiding now"):
        client.identify()                                # one at a time
    wizard.join(timeout=120)
    assert result["identification"]["taken"] == [0] and not result["identification"]["aborted"], result
    assert result["arms"][0]["in_use_mass_kg"] == pytest.approx(2.0, abs=0.01)
    msg = payload.wait(lambda m: m["identification"] is not None and not m["identifying"], timeout_s=30)
    arm = msg["arms"][0]
    assert arm["identified"] == 1 and arm["in_use"] and arm["confident"] and arm["postures"] == 2
    assert arm["in_use_mass_kg"] == pytest.approx(2.0, abs=0.01)
    np.testing.assert_allclose(arm["in_use_cog_m"], TRUE[1:], atol=3e-3)
    s = stats.wait(lambda s: s["mode"] == "guiding", timeout_s=30)
    assert s["target_updates"] > 0                        # the identification moved the arm, and back:
    rest = client.wait_state(timeout_s=30, predicate=lambda m: np.abs(m["qd"]).max() < 1e-4)
    assert np.abs(rest["q"][0] - Q0).max() < 1e-3
