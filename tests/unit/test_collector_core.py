"""Collector core: presets and their flags, the plan, the work queue."""
import numpy as np
import pytest

from services.collector.core import PRESETS, CollectorConfig, WorkQueue, plan, settle_rule


def test_presets_give_the_six_datasets_and_the_uniform_ones():
    assert set(PRESETS) == {"fixed_0kg", "fixed_1kg", "fixed_3kg", "fixed_5kg", "random_0_5kg", "random_5_10kg",
                            "uniform_0kg", "uniform_1kg", "uniform_3kg", "uniform_5kg"}
    cfg = CollectorConfig.with_preset({"preset": "uniform_5kg"})
    assert (cfg.generator, cfg.count, cfg.payload_kg_min, cfg.payload_kg_max, cfg.seed) == ("uniform", 15625, 5.0, 5.0, 115)
    q, pay = plan(cfg)
    assert q.shape == (15625, 6) and (pay[:, 0] == 5.0).all()
    assert np.unique(q[:, 1]).size == 15625      # uniform: every posture has its own q2 (a grid has 5)
    q, pay = plan(CollectorConfig.with_preset({"preset": "fixed_3kg", "values_per_joint": 2}))
    assert q.shape == (64, 6) and (pay[:, 0] == 3.0).all()
    q, pay = plan(CollectorConfig.with_preset({"preset": "random_5_10kg", "values_per_joint": 3}))
    assert pay[:, 0].min() >= 5.0 and pay[:, 0].max() <= 10.0 and np.unique(pay[:, 0]).size == 729
    np.testing.assert_allclose(pay[:, 1:], np.tile([0, 0, 0.05], (729, 1)))
    # Reproducible: the same config gives the same plan.
    a = plan(CollectorConfig.with_preset({"preset": "random_0_5kg", "values_per_joint": 2}))
    b = plan(CollectorConfig.with_preset({"preset": "random_0_5kg", "values_per_joint": 2}))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_an_explicit_flag_wins_over_the_preset():
    cfg = CollectorConfig.with_preset({"preset": "uniform_0kg", "count": 100, "seed": 7})
    assert (cfg.generator, cfg.count, cfg.seed) == ("uniform", 100, 7)
    assert plan(cfg)[0].shape == (100, 6)
    np.testing.assert_array_equal(plan(cfg)[0], plan(CollectorConfig(generator="uniform", count=100, seed=7))[0])
    with pytest.raises(ValueError, match="preset"):
        CollectorConfig.with_preset({"preset": "fixed_7kg"})


def test_settle_rule_and_identity_carry_the_settings():
    cfg = CollectorConfig(settle_mode="fixed", fixed_wait_s=3.5, window_s=0.02)
    rule = settle_rule(cfg)
    assert (rule.mode, rule.fixed_wait_s, rule.window_s) == ("fixed", 3.5, 0.02)
    assert rule.ticks(0.002) == (10, 1500, 1750)
    assert cfg.identity()["payload_cog_m"] == [0.0, 0.0, 0.05]
    assert cfg.identity() != CollectorConfig(seed=1).identity()
    assert cfg.identity() == CollectorConfig(settle_mode="fixed", window_s=0.02, shard_rows=7).identity()


def test_work_queue_never_loses_or_duplicates():
    w = WorkQueue(range(6), done=[1])
    assert [w.take("a", 0.0), w.take("a", 0.0), w.take("b", 0.0)] == [0, 2, 3]
    assert w.held("a") == 2
    assert w.answer("a", 0) == "new"
    assert w.answer("a", 0) == "foreign"      # twice: a no longer holds it
    assert w.answer("b", 2) == "foreign"      # b never held 2
    assert w.release("a") == [2]              # a died holding 2
    assert w.take("b", 1.0) == 2              # 2 comes back first
    assert w.answer("b", 2) == "new" and w.answer("b", 3) == "new"
    assert [w.take("b", 2.0), w.take("b", 2.0), w.take("b", 2.0)] == [4, 5, None]
    # 4 and 5 are not answered in time: back in the queue; c takes 5 only. b answers both after all:
    # b's answers count, c's for 5 (the same row) is a duplicate, and 4 is no longer wanted.
    assert w.expire(100.0, timeout_s=60.0) == [4, 5]
    assert w.pending[0] == 4
    w.pending.rotate(-1)                       # (c happens to take 5 first)
    assert w.take("c", 100.0) == 5
    assert w.answer("b", 5) == "new" and w.answer("c", 5) == "duplicate"
    assert w.answer("b", 4) == "new"
    assert w.take("c", 101.0) is None
    assert w.finished and w.done == {0, 1, 2, 3, 4, 5} and w.held("b") == 0 and w.held("c") == 0


@pytest.mark.parametrize("kw", [dict(preset="fixed_7kg"), dict(settle_mode="guess"), dict(payload_kg_min=2.0, payload_kg_max=1.0),
                                dict(window_s=0.0), dict(assign_timeout_s=0.0), dict(min_samplers=0)])
def test_config_validation(kw):
    with pytest.raises(ValueError):
        CollectorConfig(**kw)
