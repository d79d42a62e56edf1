"""Arms split into several MuJoCo models (services/sim/parts.py) behave bit for bit as one model."""
import numpy as np
import pytest

from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig, Simulator
from services.sim.parts import PartedSimulator, part_slices, simulator
from services.sim.sampling import Assignment, Episodes
from shared import deploy_defaults
from shared.sampling import SettleRule


def test_part_slices_cover_the_arms_in_order_in_near_equal_parts():
    for arms, parts in [(7, 3), (1024, 4), (5, 5), (1000, 3)]:
        s = part_slices(arms, parts)
        assert len(s) == parts and s[0].start == 0 and s[-1].stop == arms
        assert all(a.stop == b.start for a, b in zip(s, s[1:]))
        sizes = [x.stop - x.start for x in s]
        assert max(sizes) - min(sizes) <= 1 and min(sizes) >= 1


def test_the_models_hold_at_most_arms_per_model_arms():
    assert SimConfig(arms=1024).parts() == 4          # default: 256 arms per model
    assert SimConfig(arms=1024, arms_per_model=300).parts() == 4
    assert SimConfig(arms=256).parts() == 1 and isinstance(simulator(SimConfig(arms=3)), Simulator)
    sim = simulator(SimConfig(arms=7, arms_per_model=3))
    assert isinstance(sim, PartedSimulator) and [p.arms for p in sim.parts] == [3, 2, 2]
    with pytest.raises(ValueError):
        SimConfig(arms_per_model=0)


@pytest.mark.parametrize("name", ["ideal", "ur5", "ur5_cb3"])
def test_parted_arms_are_bit_identical_to_one_model(name):
    """Teleports, payloads, wrenches, sampling episodes, sensor noise and the PID's loop: every state
    of 7 arms in models of 3, 2 and 2 equals that of one model of 7, to the bit."""
    k = 7
    noise = dict(torque_noise_std_nm=(0.1,) * 6) if name == "ideal" else {}
    one = Simulator(SimConfig(profile=name, arms=k, **noise))
    parted = simulator(SimConfig(profile=name, arms=k, arms_per_model=3, **noise))
    pids = PidCore(PidConfig(profile=name), k), PidCore(PidConfig(profile=name), k)
    rng = np.random.default_rng(1)
    taus = np.zeros((k, 6)), np.zeros((k, 6))
    for t in range(300):
        if t == 40:
            q = one.q + rng.normal(0, 0.2, (k, 6))
            q[2] = np.nan
            assert (one.teleport(q) == parted.teleport(q)).all()
        if t == 60:
            p = np.tile([2.0, 0.01, 0.02, 0.1], (k, 1))
            p[0] = np.nan
            assert (one.set_payload(p) == parted.set_payload(p)).all()
        if t == 90:
            w = np.zeros((k, 6))
            w[3, 0], w[5, 4] = 30.0, 2.0
            one.set_wrench(w)
            parted.set_wrench(w)
        if t == 150:     # episodes on arms of two parts, with noise keys and approach velocities
            arms, keys = [1, 4, 6], np.array([11, 12, 13])
            q, pay = one.q[arms] + 0.1, np.tile([1.0, 0.0, 0.0, 0.05], (3, 1))
            for s in (one, parted):
                s.start_episodes(arms, q, pay, keys, np.full((3, 6), 0.05))
        for s, tau in zip((one, parted), taus):
            s.step(tau)
        assert np.array_equal(one.measured_tau(), parted.measured_tau()), t
        assert np.array_equal(one.q, parted.q) and np.array_equal(one.qd, parted.qd), t
        assert np.array_equal(one.measured_q(), parted.measured_q())
        assert np.array_equal(one.status(), parted.status()) and np.array_equal(one.applied_tau, parted.applied_tau)
        assert parted.tick == one.tick and parted.sim_time_s == one.sim_time_s
        taus = tuple(pid.on_state(s.measured_q(), s.qd.copy(), np.zeros(k, bool), s.cfg.control_period_s,
                                  s.status()[:, 1]) for pid, s in zip(pids, (one, parted)))
        one.prepare()
        parted.prepare()
    q = one.q[:3]
    np.testing.assert_array_equal(one.static_torque(q, one.payload[:3]), parted.static_torque(q, parted.payload[:3]))
    parted.close()


def test_a_part_keys_its_idle_arms_noise_by_their_global_index():
    whole = Simulator(SimConfig(arms=5))
    part = Simulator(SimConfig(arms=2), first_arm=3)
    np.testing.assert_array_equal(part.noise_key, whole.noise_key[3:])


def test_divergence_and_recovery_of_one_part_leave_the_others_alone():
    sim = simulator(SimConfig(arms=4, arms_per_model=2))
    pid = PidCore(PidConfig(), 4)
    for _ in range(5):
        sim.step(pid.update(sim.q, sim.qd, 0.002))
    sim.step(pid.update(sim.q, sim.qd, 0.002))
    good = sim.q.copy()
    sim.parts[1].data.qvel[0] = np.nan            # arm 2 (the first of part 1) blows up
    bad = sim.diverged()
    assert bad[2] and not bad[:2].any()
    sim.recover(bad)
    assert np.isfinite(sim.q).all() and (sim.qd[2] == 0).all()
    np.testing.assert_allclose(sim.q[2], good[2], atol=1e-3)


def test_a_sampler_is_out_of_work_only_with_a_job_and_nothing_of_it_left():
    ep = Episodes(2, 0.002)
    assert not ep.out_of_work                      # no job: it ticks at full speed (lockstep clients)
    ep.set_job(5, SettleRule())
    assert ep.out_of_work
    ep.add(Assignment(0, np.zeros(6), np.array([0.0, 0, 0, 0.05]), 5, -1))
    assert not ep.out_of_work                      # queued
    ep.due()
    assert not ep.out_of_work and ep.busy.any()    # running
    ep.abort()
    assert ep.out_of_work


def test_the_deploy_layout_is_read_from_collect_toml(capsys):
    samplers, arms = deploy_defaults.collect_layout()
    assert 1 <= samplers <= 64 and 1 <= arms <= 4096
    assert deploy_defaults.collect_sides("ur5") == 2 and deploy_defaults.collect_sides("ideal") == 1
    deploy_defaults.main(["ideal"])               # what deploy/collect.sh reads

    assert capsys.readouterr().out.split() == [str(samplers), str(arms), "1"]
