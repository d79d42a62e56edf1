"""The recorder's core without Zenoh or Rerun: rows per entity, timing, decimation, events, rejections."""
import json
import logging

import numpy as np
import pytest

from services.recorder.core import SIGNALS, RecorderConfig, RecorderCore, Signal
from shared import codec, keys
from shared.codec import Kind
from shared.service import Rejections


class FakeSink:
    """Records what the core flushes: per entity, the rows, times and seqs."""

    def __init__(self):
        self.rows, self.times, self.seqs, self.values = {}, {}, {}, {}
        self.poses, self.arrow_rows, self.events, self.geoms, self.statics = {}, [], [], [], []
        self.calls = 0

    def scalars(self, path, times_s, seqs, values):
        self.calls += 1
        values = np.asarray(values)
        self.rows[path] = self.rows.get(path, 0) + len(values)
        self.times.setdefault(path, []).extend(np.asarray(times_s).tolist())
        if seqs is not None:
            self.seqs.setdefault(path, []).extend(np.asarray(seqs).tolist())
        self.values.setdefault(path, []).extend(values.tolist())

    def transforms(self, path, times_s, translations, quats_xyzw):
        self.poses.setdefault(path, []).extend(np.asarray(times_s).tolist())

    def arrows(self, path, times_s, origins, vectors):
        self.arrow_rows.append((path, np.asarray(origins).shape, np.asarray(vectors)))

    def event(self, path, time_s, text, level="info"):
        self.events.append((path, time_s, text, level))

    def static_transform(self, path, translation, quat_xyzw):
        self.statics.append(path)

    def geometry(self, path, geom):
        self.geoms.append((path, geom.shape))

    def document(self, path, text):
        self.documents = getattr(self, "documents", []) + [(path, text)]


def make(cfg=None, **kw):
    sink = FakeSink()
    core = RecorderCore(cfg or RecorderConfig(**kw), sink, Rejections(logging.getLogger("test")))
    return core, sink


def state(seq, t, arms=2, epoch=0.0, payload=0.0, q=None):
    q = np.full((arms, 6), 0.1 * seq) if q is None else q
    status = np.zeros((arms, 6))
    status[:, 0], status[:, 1] = epoch, payload
    return codec.encode(Kind.STATE, seq, t, q, q * 2, q * 3, status)


def test_rows_per_entity_equal_messages_and_keep_seq_and_time():
    core, sink = make(pose_rate_hz=0)
    for i in range(100):
        core.handle("s0", "state", state(i, 0.002 * i))
        core.handle("s0", "torque", codec.encode(Kind.TORQUE, i, 0.002 * i, np.full((2, 6), i)))
    core.flush()
    for k in (0, 1):
        for leaf in ("q", "qd", "tau_meas", "status", "tau_cmd"):
            assert sink.rows[f"/s0/arm{k}/{leaf}"] == 100
    assert sink.seqs["/s0/arm1/q"] == list(range(100))
    assert sink.times["/s0/arm0/q"][50] == pytest.approx(0.1)
    # q of seq 7 is 0.7 on every joint; qd = 2 q; tau = 3 q
    assert sink.values["/s0/arm0/q"][7] == pytest.approx([0.7] * 6)
    assert sink.values["/s0/arm0/tau_meas"][7] == pytest.approx([2.1] * 6)
    assert core.samplers["s0"].rows == {"state": 100, "torque": 100}


def test_batching_one_call_per_entity_per_flush():
    core, sink = make(pose_rate_hz=0)
    for i in range(500):
        core.handle("s0", "state", state(i, 0.002 * i))
    assert sink.calls == 0, "nothing is written before a flush"
    core.flush()
    assert sink.calls == 2 * 4   # 2 arms x (q, qd, tau_meas, status)
    core.flush()
    assert sink.calls == 8, "an empty buffer writes nothing"


def test_early_flush_at_max_rows():
    core, sink = make(pose_rate_hz=0, max_rows_per_flush=64)
    for i in range(130):
        core.handle("s0", "state", state(i, 0.002 * i, arms=1))
    assert sink.rows["/s0/arm0/q"] == 128  # two early flushes of 64
    core.flush()
    assert sink.rows["/s0/arm0/q"] == 130


def test_malformed_messages_are_counted_and_ignored():
    core, sink = make(pose_rate_hz=0)
    core.handle("s0", "state", state(0, 0.0))
    good = state(1, 0.002)
    bad = [b"", b"xx", good[:-8], b"ZZ" + good[2:], codec.encode(Kind.TORQUE, 1, 0.0, np.zeros(6)),
           state(2, 0.004, arms=3),  # K changed
           bytes(good[:24]) + np.full(24, np.nan).tobytes() + good[24 + 192:]]
    for raw in bad:
        assert core.handle("s0", "state", raw) is False
    assert core.handle("s0", "sim_stats", b"{not json") is False
    assert core.handle("s0", "sim_stats", b"[1, 2]") is False
    assert core.handle("s0", "torque", b"\x00" * 30) is False
    assert core.rejections.total == len(bad) + 3
    assert core.handle("s0", "state", good)
    core.flush()
    assert sink.rows["/s0/arm0/q"] == 2


def test_commands_take_the_samplers_newest_state_time():
    core, sink = make(pose_rate_hz=0)
    core.handle("s0", "state", state(10, 0.5))
    core.handle("s0", "target", codec.encode(Kind.TARGET, 0, 0.0, np.vstack([np.full(6, 0.3), np.full(6, np.nan)])))
    core.handle("s0", "wrench", codec.encode(Kind.WRENCH, 0, 0.0, np.array([[10.0, 0, 0, 0, 0, 0]] * 2)))
    core.flush()
    assert sink.times["/s0/arm0/target"] == [0.5]
    assert sink.times["/s0/arm1/wrench"] == [0.5]
    assert "/s0/arm0/target" not in sink.seqs
    target_events = [e for e in sink.events if "posture target" in e[2]]
    assert len(target_events) == 1 and target_events[0][2].startswith("arm 0"), "the NaN (hold) row is no event"


def test_state_events_teleport_and_payload():
    core, sink = make(pose_rate_hz=0)
    core.handle("s0", "state", state(0, 0.0))
    core.handle("s0", "state", state(1, 0.002, epoch=1.0))
    core.handle("s0", "state", state(2, 0.004, epoch=1.0, payload=2.5))
    texts = [e[2] for e in sink.events]
    assert texts.count("arm 0: teleported (epoch 1)") == 1 and texts.count("arm 1: teleported (epoch 1)") == 1
    assert any("payload now 2.500 kg" in t for t in texts)


def test_poses_are_decimated_to_pose_rate_in_sim_time():
    core, sink = make(pose_rate_hz=50)
    for i in range(500):   # 1 s of sim time at 500 Hz
        core.handle("s0", "state", state(i, 0.002 * i, arms=2))
    core.flush()
    # 50 Hz over 1 s: poses at t = 0, 0.02, ..., 0.98 -> 50 rows per moving body
    assert len(sink.poses["/s0/world/a0_link3"]) == 50
    assert len(sink.poses["/s1/world/a0_link3"] if "/s1/world/a0_link3" in sink.poses else []) == 0
    assert "/s0/world/a0_base" not in sink.poses, "the base does not move: logged once, statically"
    assert "/s0/world/a0_base" in sink.statics
    assert ("/s0/world/a1_link2/g1", "capsule") in sink.geoms
    path, shape, vec = sink.arrow_rows[0]
    assert path == "/s0/world/wrench" and shape == (50, 2, 3)
    assert sink.rows["/s0/arm0/q"] == 500, "scalars stay at full rate"


def test_pose_max_arms_limits_the_3d_arms():
    core, sink = make(pose_rate_hz=30, pose_max_arms=1)
    core.handle("s0", "state", state(0, 0.0, arms=3))
    core.flush()
    assert "/s0/world/a0_link1" in sink.poses and "/s0/world/a1_link1" not in sink.poses


def test_stats_scalars_and_fault_events():
    core, sink = make(pose_rate_hz=0)
    core.handle("s0", "state", state(0, 1.0))
    core.handle("s0", "sim_stats", json.dumps({"missed_deadlines": 0, "braked": False, "clock_mode": "x"}).encode())
    core.handle("s0", "sim_stats", json.dumps({"missed_deadlines": 3, "braked": True}).encode())
    assert sink.rows["/s0/stats/sim/missed_deadlines"] == 2
    texts = [e[2] for e in sink.events]
    assert "sim: missed_deadlines 0 -> 3" in texts
    assert any("brakes hold" in t for t in texts)


def test_liveliness_joins_and_losses():
    core, sink = make()
    assert core.liveliness(keys.alive("s3", "sim"), True) == "s3"
    assert core.liveliness(keys.alive("s3", "sim"), False) == "s3"
    assert [e[2] for e in sink.events if e[0] == "/events"] == ["s3: sim joined", "s3: sim lost"]
    assert core.liveliness("other/key", True) is None


def test_one_subtree_per_sampler():
    core, sink = make(pose_rate_hz=0)
    core.handle("s0", "state", state(0, 0.0, arms=1))
    core.handle("s1", "state", state(0, 0.0, arms=2))
    core.flush()
    assert {p.split("/")[1] for p in sink.rows} == {"s0", "s1"}
    assert sink.rows["/s1/arm1/q"] == 1


def test_an_extra_signal_is_one_table_entry():
    """How an interaction signal will be added: a key builder, a codec kind, field -> leaf."""
    extra = Signal("prediction", keys.pid_target, Kind.TARGET, (("q", "tau_pred"),))
    core, sink = make(pose_rate_hz=0)
    core.signals["prediction"] = extra
    core.handle("s0", "state", state(0, 0.25, arms=1))
    core.handle("s0", "prediction", codec.encode(Kind.TARGET, 5, 0.25, np.ones(6)))
    core.flush()
    assert sink.rows["/s0/arm0/tau_pred"] == 1 and sink.seqs["/s0/arm0/tau_pred"] == [5]


def test_every_signal_key_comes_from_shared_keys():
    for sig in SIGNALS:
        assert sig.key_fn("s0").startswith("ahl/s0/")


def test_config_validates():
    with pytest.raises(ValueError):
        RecorderConfig(flush_period_s=0)
    with pytest.raises(ValueError):
        RecorderConfig(sampler_ids=("bad/id",))


def test_interaction_signal_with_threshold_band_and_events():
    core, sink = make(pose_rate_hz=0)
    core.handle("s0", "state", state(0, 0.0, arms=1))
    z = np.zeros((1, 6))
    info = np.array([[0.0, 0, 1, -1, 0, 0]])
    for i, active in enumerate((0.0, 1.0, 1.0)):
        thr = np.full((1, 6), 2.0)
        raw = codec.encode(Kind.INTERACTION, i, 0.002 * i, z + 1, z + 0.5, thr, z + active, z, info)
        assert core.handle("s0", "interaction", raw)
    core.flush()
    assert sink.rows["/s0/arm0/tau_pred"] == 3 and sink.values["/s0/arm0/threshold_lo"][0] == [-2.0] * 6
    assert sink.rows["/s0/arm0/update_active"] == 3
    assert [e[2] for e in sink.events if "posture update" in e[2]] == ["arm 0: posture update active"]


def test_valid_but_extreme_messages_are_rejected_not_fatal():
    core, sink = make(pose_rate_hz=30)
    assert core.handle("s0", "state", state(1, 0.5))
    top = 2 ** 64 - 1
    # The codec allows any uint64 seq; Rerun's seq timeline is int64: rejected and counted.
    assert core.handle("s0", "target", codec.encode(Kind.TARGET, top, 0.0, np.zeros((2, 6)))) is False
    assert core.handle("s0", "state", state(top, 0.6)) is False
    assert core.handle("s0", "state", state(2 ** 63 - 1, 0.7))          # the largest int64 is fine
    # Simulator times beyond what an int64-ns timeline holds, or negative.
    for t in (1e10, 1e300, -1.0):
        assert core.handle("s0", "interaction", codec.encode(
            Kind.INTERACTION, 3, t, *[np.zeros((2, 6))] * 6)) is False
    # Finite but absurd values in the fields are recorded (they are what was sent).
    assert core.handle("s0", "wrench", codec.encode(Kind.WRENCH, 0, 0.0, np.full((2, 6), 1e308)))
    assert core.handle("s0", "state", state(3, 0.8, q=np.full((2, 6), 1e300)))
    core.flush()
    assert core.rejections.counts == {"s0/target": 1, "s0/state": 1, "s0/interaction": 3}
    assert sink.seqs["/s0/arm0/q"] == [1, 2 ** 63 - 1, 3]
    assert np.isfinite(np.concatenate([a[2] for a in sink.arrow_rows], axis=None)).all()


def test_stats_json_extremes_are_skipped_not_fatal():
    core, sink = make(pose_rate_hz=0)
    core.handle("s0", "state", state(0, 1.0))
    big = b'{"tick": ' + b"9" * 400 + b', "rejected_total": NaN, "missed_deadlines": 1e999, "ok": 5, ' \
          b'"a/b": 1, "braked": "yes"}'
    assert core.handle("s0", "sim_stats", big)
    assert core.handle("s0", "sim_stats", b"[" * 100000 + b"]" * 100000) is False    # absurdly nested
    many = json.dumps({f"c{i}": i for i in range(1000)}).encode()
    assert core.handle("s0", "pid_stats", many)
    core.flush()
    names = {p.rsplit("/", 1)[-1] for p in sink.rows if "/stats/sim/" in p}
    assert names == {"ok"}      # the huge integer, NaN, inf, a path-like name and a string: skipped
    assert sum("/stats/pid/" in p for p in sink.rows) == 256
    assert not [e for e in sink.events if "brakes" in e[2]]


def test_the_robot_description_is_recorded_once_and_garbage_is_rejected():
    from services.sim.core import SimConfig
    core, sink = make()
    robot = json.dumps(SimConfig(profile="ur5").robot_description()).encode()
    assert core.handle("s0", "robot", robot) and core.handle("s0", "robot", robot)
    assert len(sink.documents) == 1 and sink.documents[0][0] == "/s0/robot"
    assert json.loads(sink.documents[0][1])["profile"]["name"] == "ur5"
    assert any("robot profile ur5" in e[2] for e in sink.events)
    for bad in (b"[]", b"{}", b"\xff", b"[" * 100000):
        assert core.handle("s0", "robot", bad) is False
    assert core.rejections.counts["s0/robot"] == 4


def test_the_payload_estimate_is_recorded_over_time_with_its_uncertainty():
    core, sink = make(pose_rate_hz=0)
    arm = {"arm": 0, "mass_kg": 2.01, "cog_m": [0.08, -0.05, 0.1], "mass_std_kg": 0.02, "cog_std_m": [0.004, 0.003, 0.005],
           "postures": 2, "condition": 40.0, "confident": True, "in_use": True, "in_use_mass_kg": 2.01,
           "in_use_cog_m": [0.08, -0.05, 0.1], "switches": 0, "absorbed": 1}
    none = {"arm": 1, "mass_kg": None, "cog_m": None, "mass_std_kg": None, "cog_std_m": None, "postures": 0,
            "confident": False, "in_use": False, "switches": 0}
    msg = lambda t, **kw: json.dumps({"sampler_id": "s0", "sim_time_s": t, "model_version": 1,   # noqa: E731
                                      "arms": [{**arm, **kw}, none]}).encode()
    assert core.handle("s0", "payload_estimate", msg(1.5))
    assert core.handle("s0", "payload_estimate", msg(2.5, mass_kg=2.005, switches=1))
    base = "/s0/arm0/payload_estimate"
    assert sink.values[f"{base}/mass_kg"] == [[2.01], [2.005]] and sink.times[f"{base}/mass_kg"] == [1.5, 2.5]
    assert sink.values[f"{base}/mass_std_kg"] == [[0.02], [0.02]]
    assert sink.values[f"{base}/cog_y_m"] == [[-0.05], [-0.05]] and sink.values[f"{base}/cog_std_z_m"] == [[0.005], [0.005]]
    assert sink.values[f"{base}/confident"] == [[1.0], [1.0]]
    assert "/s0/arm1/payload_estimate/mass_kg" not in sink.values          # no estimate yet: nothing logged
    assert sink.values["/s0/arm1/payload_estimate/postures"] == [[0.0], [0.0]]
    assert [e[2] for e in sink.events if "switched" in e[2]] == ["arm 0: payload in use switched to the estimate (2.010 kg)"]
    for bad in (b"{}", b"[]", b"\xff", json.dumps({"arms": [], "sim_time_s": -1}).encode(),
                json.dumps({"arms": [], "sim_time_s": "x"}).encode()):
        assert core.handle("s0", "payload_estimate", bad) is False
    assert core.rejections.counts["s0/payload_estimate"] == 5
    assert core.handle("s0", "payload_estimate", json.dumps({"sim_time_s": 3.0, "arms": [{"arm": True}, {"arm": -1}, 7]}).encode())
