import numpy as np
import pytest

from services.collector.core import PRESETS, CollectorConfig, SettleTracker, WorkQueue, plan


def test_presets_give_the_six_datasets_and_the_uniform_ones():
    assert set(PRESETS) == {"fixed_0kg", "fixed_1kg", "fixed_3kg", "fixed_5kg", "random_0_5kg", "random_5_10kg",
                            "uniform_0kg", "uniform_1kg", "uniform_3kg", "uniform_5kg"}
    # the uniform presets fix generator and count: flags given with them do not change the dataset
    cfg = CollectorConfig(preset="uniform_5kg", generator="grid", count=10).resolved()
    assert (cfg.generator, cfg.count, cfg.payload_kg_min, cfg.payload_kg_max) == ("uniform", 15625, 5.0, 5.0)
    q, pay = plan(cfg)
    assert q.shape == (15625, 6) and (pay[:, 0] == 5.0).all()
    assert np.unique(q[:, 1]).size == 15625      # uniform: every posture has its own q2 (a grid has 5)
    q, pay = plan(CollectorConfig(preset="fixed_3kg", values_per_joint=2).resolved())
    assert q.shape == (64, 6) and (pay[:, 0] == 3.0).all()
    q, pay = plan(CollectorConfig(preset="random_5_10kg", values_per_joint=3).resolved())
    assert pay[:, 0].min() >= 5.0 and pay[:, 0].max() <= 10.0 and np.unique(pay[:, 0]).size == 729
    np.testing.assert_allclose(pay[:, 1:], np.tile([0, 0, 0.05], (729, 1)))
    # Reproducible: the same config gives the same plan (resume depends on it).
    np.testing.assert_array_equal(plan(CollectorConfig(preset="random_0_5kg", values_per_joint=2).resolved())[1],
                                  plan(CollectorConfig(preset="random_0_5kg", values_per_joint=2).resolved())[1])


def test_work_queue_never_loses_or_duplicates():
    w = WorkQueue(range(6), done=[1])
    assert [w.take("a", 0), w.take("a", 1), w.take("b", 0)] == [0, 2, 3]
    assert w.complete(0, "a", 0)
    assert not w.complete(0, "a", 0)          # twice: refused
    assert not w.complete(2, "b", 0)          # foreign arm: refused
    assert w.release("a") == [2]              # a died holding 2
    assert w.take("b", 1) == 2                # 2 comes back first
    assert not w.complete(2, "a", 1)          # a's late result is refused
    assert w.complete(2, "b", 1) and w.complete(3, "b", 0)
    assert [w.take("b", 0), w.take("b", 1), w.take("b", 2)] == [4, 5, None]
    w.give_back(5)
    assert w.take("b", 1) == 5
    assert w.complete(4, "b", 0) and w.complete(5, "b", 1)
    assert w.finished and w.done == {0, 1, 2, 3, 4, 5}


def _tracker(**kw):
    return SettleTracker(2, CollectorConfig(**kw))


def test_detector_on_a_synthetic_settling_trace():
    # Arm 0 decays exponentially to rest; arm 1 keeps oscillating. 2 ms ticks.
    tr = _tracker(qd_tol_radps=1e-3, dtau_tol_nm=2e-4, window_s=0.01, settle_timeout_s=1.0)
    target = np.zeros((2, 6))
    tr.assign(0, 10, target[0], expected_epoch=1)
    tr.assign(1, 11, target[1], expected_epoch=1)
    done_at = {}
    for n in range(1000):
        t = n * 0.002
        decay = np.exp(-t / 0.05)
        qd = np.vstack([np.full(6, 0.1 * decay), np.full(6, 0.1 * np.cos(40 * t))])
        q = np.vstack([np.full(6, 1e-2 * decay), np.full(6, 1e-2 * np.sin(40 * t))])
        tau = np.vstack([np.full(6, 5.0 + decay), np.full(6, 5.0)])
        epoch = np.array([1.0, 1.0]) if n >= 3 else np.array([0.0, 0.0])  # teleport seen at tick 3
        arms, settled, waited = tr.update(t, q, qd, tau, epoch, n)
        for a, s, w in zip(arms, settled, waited):
            done_at[int(a)] = (t, bool(s), float(w))
            tr.idle(int(a))
    # Arm 0: |qd| < 1e-3 once 0.1 e^(-t/0.05) < 1e-3 -> t > 0.05 ln 100 = 0.230 s; dtau per tick
    # = decay * (1 - e^(-0.002/0.05)) < 2e-4 -> decay < 0.0051 -> t > 0.264 s; then 0.01 s of quiet.
    t0, ok0, w0 = done_at[0]
    assert ok0 and t0 == pytest.approx(0.264 + 0.01, abs=0.005)
    assert w0 == pytest.approx(t0 - 0.006, abs=1e-9)  # waited from arrival (tick 3)
    # Arm 1 never settles: recorded at the timeout, flagged.
    t1, ok1, w1 = done_at[1]
    assert not ok1 and w1 == pytest.approx(1.0, abs=0.002)


def test_detector_fixed_wait_mode_and_target_check():
    tr = _tracker(settle_mode="fixed", fixed_wait_s=3.5)
    tr.assign(0, 1, np.zeros(6), expected_epoch=0)
    tr.assign(1, 2, np.ones(6), expected_epoch=0)  # never reaches its target
    rest = np.zeros((2, 6))
    results = {}
    for n in range(2000):
        arms, settled, waited = tr.update(n * 0.002, rest, rest, rest, np.zeros(2), n)
        for a, s, w in zip(arms, settled, waited):
            results[int(a)] = (n * 0.002, bool(s))
            tr.idle(int(a))
    assert results[0] == (pytest.approx(3.5), True)
    assert results[1] == (pytest.approx(3.5), False)  # at rest but not at its target: unsettled


def test_detector_tolerates_skipped_states():
    tr = _tracker(dtau_tol_nm=1e-3)
    tr.assign(0, 1, np.zeros(6), expected_epoch=0)
    z = np.zeros((2, 6))
    tr.update(0.0, z, z, z, np.zeros(2), 0)
    # 5 ticks later the torque moved 4e-3: 8e-4 per tick, under the 1e-3 tolerance.
    tr.update(0.010, z, z, z + 4e-3, np.zeros(2), 5)
    assert not np.isnan(tr.quiet_since[0])


@pytest.mark.parametrize("kw", [dict(preset="fixed_7kg"), dict(settle_mode="guess"), dict(payload_kg_min=2.0, payload_kg_max=1.0),
                                dict(transition="fly"), dict(window_s=0.0)])
def test_config_validation(kw):
    with pytest.raises(ValueError):
        CollectorConfig(**kw)
