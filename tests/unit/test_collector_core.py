"""Collector core: presets and their flags, the plan, the work queue."""
import dataclasses

import numpy as np
import pytest

from services.collector.core import (
    INERTIAL_CONDITIONS, POSTURE_TOL_RAD, PRESETS, CollectorConfig, WorkQueue, plan, sample_matches_plan, settle_rule,
)
from shared.sampling import SettleRule
from shared.workspace import uniform_postures


def test_presets_give_the_six_datasets_and_the_uniform_ones():
    assert set(PRESETS) == {"fixed_0kg", "fixed_1kg", "fixed_3kg", "fixed_5kg", "random_0_5kg", "random_5_10kg",
                            "uniform_0kg", "uniform_1kg", "uniform_3kg", "uniform_5kg",
                            "random_cog_0_5kg", "cond_5kg_x", "cond_5kg_y", "cond_5kg_z"}
    cfg = CollectorConfig.with_preset({"preset": "uniform_5kg"})
    assert (cfg.generator, cfg.count, cfg.payload_kg_min, cfg.payload_kg_max, cfg.seed) == ("uniform", 15625, 5.0, 5.0, 115)
    q, pay, _ = plan(cfg)
    assert q.shape == (15625, 6) and (pay[:, 0] == 5.0).all()
    assert np.unique(q[:, 1]).size == 15625      # uniform: every posture has its own q2 (a grid has 5)
    q, pay, _ = plan(CollectorConfig.with_preset({"preset": "fixed_3kg", "values_per_joint": 2}))
    assert q.shape == (64, 6) and (pay[:, 0] == 3.0).all()
    q, pay, _ = plan(CollectorConfig.with_preset({"preset": "random_5_10kg", "values_per_joint": 3}))
    assert pay[:, 0].min() >= 5.0 and pay[:, 0].max() <= 10.0 and np.unique(pay[:, 0]).size == 729
    np.testing.assert_allclose(pay[:, 1:], np.tile([0, 0, 0.05], (729, 1)))
    # Reproducible: the same config gives the same plan.
    a = plan(CollectorConfig.with_preset({"preset": "random_0_5kg", "values_per_joint": 2}))
    b = plan(CollectorConfig.with_preset({"preset": "random_0_5kg", "values_per_joint": 2}))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])


def test_approach_masks_cover_every_direction_pattern_and_switch_off():
    _, _, approach = plan(CollectorConfig(generator="uniform", count=6400, seed=3))
    assert approach.min() == 0 and approach.max() == 63
    counts = np.bincount(approach, minlength=64)
    assert counts.min() > 60 and counts.max() < 145          # ~100 each
    bits = (approach[:, None] >> np.arange(6)) & 1
    np.testing.assert_allclose(bits.mean(axis=0), 0.5, atol=0.03)   # each joint: + or - half the time
    _, _, at_rest = plan(CollectorConfig(generator="uniform", count=10, seed=3, approach_speed_radps=0.0))
    assert (at_rest == -1).all()
    with pytest.raises(ValueError, match="approach_speed_radps"):
        CollectorConfig(approach_speed_radps=2.0)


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


def test_the_collectors_settle_defaults_are_the_settle_rules():
    # one place for the defaults: the collector's settings name SettleRule's fields
    assert settle_rule(CollectorConfig()) == SettleRule()
    assert CollectorConfig().approach_speed_radps == SettleRule().approach_speed_radps == 0.05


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


def test_a_timed_out_id_goes_to_another_sampler_not_back_to_its_holder():
    w = WorkQueue(range(3))
    assert [w.take("silent", 0.0) for _ in range(3)] == [0, 1, 2]
    assert w.expire(100.0, timeout_s=60.0) == [0, 1, 2]
    assert w.take("silent", 100.0) is None            # it holds them all: not its turn again
    assert [w.take("good", 100.0) for _ in range(3)] == [0, 1, 2]
    assert all(w.answer("good", i) == "new" for i in range(3)) and w.finished


@pytest.mark.parametrize("kw", [dict(preset="fixed_7kg"), dict(settle_mode="guess"), dict(payload_kg_min=2.0, payload_kg_max=1.0),
                                dict(window_s=0.0), dict(assign_timeout_s=0.0), dict(min_samplers=0)])
def test_config_validation(kw):
    with pytest.raises(ValueError):
        CollectorConfig(**kw)


def test_random_cog_leaves_postures_and_masses_as_they_were():
    """A CoG radius adds a stream of its own: the postures and masses of the same config without it are
    unchanged bit for bit, and those are what the plan always gave (postures from the seed, masses from
    seed + 1, the fixed CoG)."""
    base = CollectorConfig(generator="uniform", count=4000, seed=9, payload_kg_min=0.0, payload_kg_max=5.0,
                           payload_cog_m=(0.0, 0.0, 0.0))
    q0, pay0, _ = plan(base)
    np.testing.assert_array_equal(q0, uniform_postures(4000, 9))
    np.testing.assert_array_equal(pay0[:, 0], np.random.default_rng(10).uniform(0.0, 5.0, 4000))
    assert (pay0[:, 1:] == 0.0).all()
    q1, pay1, _ = plan(dataclasses.replace(base, payload_cog_max_m=0.15))
    np.testing.assert_array_equal(q1, q0)
    np.testing.assert_array_equal(pay1[:, 0], pay0[:, 0])
    r = np.linalg.norm(pay1[:, 1:], axis=1)
    assert r.max() <= 0.15 and np.unique(r).size == 4000
    # uniform in the ball: P(r <= R/2) = 1/8 (500 of 4000, binomial sd ~21), mean ~ centre
    assert 430 < np.sum(r <= 0.075) < 570
    np.testing.assert_allclose(pay1[:, 1:].mean(axis=0), 0.0, atol=0.006)
    np.testing.assert_array_equal(plan(dataclasses.replace(base, payload_cog_max_m=0.15))[1], pay1)
    assert base.identity() != dataclasses.replace(base, payload_cog_max_m=0.15).identity()
    with pytest.raises(ValueError, match="payload_cog_max_m"):
        CollectorConfig(payload_cog_max_m=-0.1)


def test_mass_and_cog_presets():
    cfg = CollectorConfig.with_preset({"preset": "random_cog_0_5kg", "count": 500})
    _, pay, _ = plan(cfg)
    assert (cfg.payload_cog_max_m, cfg.payload_cog_m, cfg.generator) == (0.15, (0.0, 0.0, 0.0), "uniform")
    assert pay[:, 0].min() >= 0 and pay[:, 0].max() <= 5 and np.linalg.norm(pay[:, 1:], axis=1).max() <= 0.15
    # the condition design: five conditions with (1, m, m c) affinely independent (rank 5)
    rows = [plan(CollectorConfig.with_preset({"preset": p, "count": 3}))[1][0] for p in INERTIAL_CONDITIONS]
    ext = np.array([[1.0, r[0], *(r[0] * r[1:])] for r in rows])
    assert np.linalg.matrix_rank(ext) == 5
    np.testing.assert_allclose(rows[2], [5.0, 0.1, 0.0, 0.05])   # cond_5kg_x


def test_a_settled_sample_off_its_posture_is_refused_an_unsettled_one_is_kept():
    q_plan = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2], [0.5, -1.6, 2.4, -0.8, 0.5, -0.4]])
    payload_plan = np.array([[7.0, 0.0, 0.0, 0.05], [9.0, 0.0, 0.0, 0.05]])
    approach_plan = np.array([0.0, 5.0])
    one = -np.ones(6)

    def ok(pid=1.0, dq=0.0, settled=True, payload=(9.0, 0.0, 0.0, 0.05), approach=5.0, band=one, sides=1):
        return sample_matches_plan(pid, q_plan[1] + dq, np.array(payload), approach, band, settled,
                                   q_plan, payload_plan, approach_plan, sides)

    assert ok() and ok(dq=0.9 * POSTURE_TOL_RAD)
    assert not ok(dq=2 * POSTURE_TOL_RAD)                       # settled elsewhere: not the posture asked for
    assert ok(dq=0.2, settled=False)                             # 9 kg sagged 0.2 rad: the arm's measurement
    assert not ok(dq=np.nan, settled=False)
    assert not ok(pid=1.5) and not ok(pid=2.0) and not ok(pid=-1.0) and not ok(pid=np.nan)
    assert not ok(payload=(7.0, 0.0, 0.0, 0.05)) and not ok(approach=0.0)
    assert not ok(band=np.zeros(6)) and ok(band=np.zeros(6), sides=2) and not ok(band=one, sides=2)


def test_assignments_fill_arms_then_queues_in_even_shares_and_chunks():
    from services.collector.core import assignments_due
    # A big dataset: each of two samplers (512 arms, capacity 1024) gets its arms, then its queue.
    assert assignments_due(0, 512, 1024, 15625, 2, running=True) == 512
    assert assignments_due(512, 512, 1024, 15000, 2, running=False) == 512
    # A small one is split: 729 postures, two samplers -> 365 each (not 512 and 217).
    assert assignments_due(0, 512, 1024, 729, 2, running=True) == 365
    assert assignments_due(0, 512, 1024, 364, 2, running=True) == 182
    assert assignments_due(365, 512, 1024, 0, 2, running=False) == 0
    # Refills come in chunks of an eighth of the capacity, except the last of the work.
    assert assignments_due(1000, 512, 1024, 5000, 2, running=False) == 0          # 24 free < 128
    assert assignments_due(896, 512, 1024, 5000, 2, running=False) == 128
    assert assignments_due(1000, 512, 1024, 10, 2, running=False) == 5            # the last postures, shared
    # A sampler that gave no arm count is filled to its capacity.
    assert assignments_due(0, 0, 8, 100, 1, running=True) == 8
