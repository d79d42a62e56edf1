"""The sampler's episodes (services/sim/sampling.py): the equilibrium rule tick by tick, the queue,
and the guarantee that a posture's sample does not depend on arm, K, order or what ran before."""
import numpy as np
import pytest

from lab.sampling_reference import sample_in_process
from services.collector.core import CollectorConfig
from services.sim.sampling import Assignment, Episodes
from shared.sampling import SettleRule

P = 0.002


def _episodes(k=2, **rule):
    ep = Episodes(k, P, queue_depth=2, rule=SettleRule(**rule))
    ep.token = 7
    return ep


def test_detect_rule_on_a_synthetic_settling_trace():
    # Arm 0 decays exponentially to rest; arm 1 keeps oscillating. Episode tick e at t = e * 2 ms.
    ep = _episodes(qd_tol_radps=1e-3, dtau_tol_nm=2e-4, window_s=0.01, settle_timeout_s=1.0)
    for pid in (10, 11):
        assert ep.add(Assignment(pid, np.zeros(6), np.zeros(4), 7))
    assert [a for a, _ in ep.due()] == [0, 1]
    done = {}
    for e in range(0, 1000):     # e = 0: the state of the boundary the episode starts at
        t = e * P
        decay = np.exp(-t / 0.05)
        qd = np.vstack([np.full(6, 0.1 * decay), np.full(6, 0.1 * np.cos(40 * t))])
        q = np.vstack([np.full(6, 1e-2 * decay), np.full(6, 1e-2 * np.sin(40 * t))])
        tau = np.vstack([np.full(6, 5.0 + decay), np.full(6, 5.0)])
        fin = ep.observe(q, qd, tau)
        for j in range(len(fin)):
            done[int(fin.posture_id[j])] = (int(fin.ticks[j]), bool(fin.settled[j]))
    # Arm 0: |qd| < 1e-3 once 0.1 e^(-t/0.05) < 1e-3 -> t > 0.05 ln 100 = 0.230 s; the torque change
    # per tick decay (1 - e^(-0.002/0.05)) < 2e-4 -> decay < 0.0051 -> t > 0.0501 ln(1/0.0051) = 0.2642 s,
    # i.e. first quiet at e = 133; settled when 6 observations in a row are quiet (window 5 ticks): e = 138.
    assert done[10] == (138, True)
    # Arm 1 never settles: recorded at the timeout (1 s = 500 ticks), flagged.
    assert done[11] == (500, False)
    assert not ep.busy.any()


def test_fixed_mode_and_the_posture_check():
    ep = _episodes(mode="fixed", fixed_wait_s=3.5)
    ep.add(Assignment(1, np.zeros(6), np.zeros(4), 7))
    ep.add(Assignment(2, np.ones(6), np.zeros(4), 7))    # never reaches its posture
    ep.due()
    rest = np.zeros((2, 6))
    out = {}
    for _ in range(2000):
        fin = ep.observe(rest, rest, rest)
        out.update({int(p): (int(t), bool(s)) for p, t, s in zip(fin.posture_id, fin.ticks, fin.settled)})
    assert out == {1: (1750, True), 2: (1750, False)}      # 3.5 s = 1750 ticks; at rest but off its posture


def test_queue_capacity_tokens_and_abort():
    ep = Episodes(2, P, queue_depth=1)
    a = Assignment(0, np.zeros(6), np.zeros(4), 5)
    assert not ep.add(a)                      # no job yet
    assert ep.set_job(5, SettleRule()) and not ep.set_job(5, SettleRule())
    assert ep.capacity == 3
    assert [ep.add(Assignment(i, np.zeros(6), np.zeros(4), 5)) for i in range(4)] == [True, True, True, False]
    assert not ep.add(Assignment(9, np.zeros(6), np.zeros(4), 6))   # another job's
    assert len(ep.due()) == 2 and ep.free_slots() == 0
    assert ep.set_job(6, SettleRule(window_s=0.02))   # a new job drops the old one's work
    assert not ep.busy.any() and not ep.pending and ep.free_slots() == 3


def test_a_posture_sample_depends_on_nothing_but_the_configuration():
    """In-process: the same 64 postures on 3, 8 and 64 arms and in reverse order give bit-identical
    samples (torque, posture, static torque, settle ticks), with sensor noise on."""
    from services.sim.core import SimConfig
    cfg = CollectorConfig.with_preset({"preset": "fixed_3kg", "values_per_joint": 2})
    noisy = SimConfig(torque_noise_std_nm=1e-5, noise_seed=3)
    ref, _ = sample_in_process(cfg, noisy, arms=3)
    assert len(ref) == 64 and all(r["settled"] for r in ref.values())
    for arms, ids in ((8, None), (64, None), (5, list(reversed(range(64))))):
        rows, _ = sample_in_process(cfg, noisy, arms=arms, ids=ids)
        for pid, r in ref.items():
            for f in ("q", "tau", "tau_static", "payload"):
                np.testing.assert_array_equal(rows[pid][f], r[f], err_msg=f"{f} of {pid}, {arms} arms")
            assert rows[pid]["settle_ticks"] == r["settle_ticks"] and rows[pid]["settled"] == r["settled"]
    # And the samples are equilibria: the PID torque is the static torque to the settle tolerance.
    err = np.array([np.abs(r["tau"] - r["tau_static"]).max() for r in ref.values()])
    assert err.max() < 0.05


def test_settle_rule_validation():
    with pytest.raises(ValueError):
        SettleRule(mode="guess")
    with pytest.raises(ValueError):
        SettleRule(window_s=0.0)
    with pytest.raises(ValueError, match="unknown"):
        SettleRule.from_json({"window": 1})
