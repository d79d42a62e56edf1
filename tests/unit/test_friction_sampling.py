"""Sampling an arm with friction: the PID's entry hold, a joint held by stiction counts as at rest,
two-sided rests, and what they give on the ur5 profile (rows centred in the friction band)."""
import numpy as np
import pytest

from lab.sampling_reference import sample_in_process
from services.collector.core import CollectorConfig
from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig
from services.sim.sampling import Assignment, Episodes, opposite
from shared.sampling import SettleRule
from shared.ur5.profiles import profile
from shared.ur5.statics import StaticTorque

P = 0.002
Q = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2], [0.5, -0.8, 1.2, -2.0, 1.0, 0.0]])
PAYLOAD = np.array([[2.0, 0.05, 0.0, 0.08], [0.0, 0.0, 0.0, 0.05]])


def test_entry_hold_restarts_the_integral_at_the_static_torque():
    pid = PidCore(PidConfig(profile="ur5"), 2)
    pid.integral[:] = 7.0
    pid.reset(np.array([True, False]), Q, PAYLOAD)
    np.testing.assert_allclose(pid.ki * pid.integral[0], StaticTorque()(Q[:1], PAYLOAD[:1])[0], atol=1e-9)
    assert (pid.integral[1] == 7.0).all()                     # the other arm's loop is untouched
    # at the posture and at rest, the first command is the static torque: no sag
    tau = pid.update(Q, np.zeros((2, 6)), P)
    np.testing.assert_allclose(tau[0], StaticTorque()(Q[:1], PAYLOAD[:1])[0], atol=1e-6)


def test_the_entry_holds_static_model_is_built_with_the_controller(monkeypatch):
    # Built in the loop, at the first teleport, it stalled a real-time torque loop ~100 ms.
    import shared.ur5.statics as statics
    built = []
    monkeypatch.setattr(statics, "StaticTorque", lambda: built.append(1) or StaticTorque())
    pid = PidCore(PidConfig(profile="ur5"), 2)
    assert len(built) == 1
    pid.reset(np.array([True, True]), Q, PAYLOAD)
    assert len(built) == 1 and np.abs(pid.integral).max() > 0
    PidCore(PidConfig(profile="ideal"), 2)                    # no entry hold: nothing built
    assert len(built) == 1


def test_without_the_entry_hold_the_integral_restarts_at_zero():
    assert not PidConfig(profile="ideal").entry_hold and PidConfig(profile="ur5").entry_hold
    for cfg in (PidConfig(profile="ideal"), PidConfig(profile="ur5", entry_hold=False)):
        pid = PidCore(cfg, 2)
        pid.integral[:] = 7.0
        pid.reset(None, Q, PAYLOAD)
        assert (pid.integral == 0).all()


def _rest_trace(ep, tau_of_e, ticks=40):
    """Observe an arm at rest (q at its posture, qd 0) whose motor torque is tau_of_e(e)."""
    out = []
    for e in range(ticks):
        u = np.full((1, 6), tau_of_e(e))
        fin = ep.observe(np.zeros((1, 6)), np.zeros((1, 6)), u, u)
        out += [(int(fin.ticks[j]), bool(fin.settled[j]), fin.tau[j].copy(), fin.band[j].copy(), int(fin.approach[j]))
                for j in range(len(fin))]
        if out:
            return out
    return out


@pytest.mark.parametrize("friction,expect", [(True, (7, True)), (False, None)])
def test_a_joint_held_by_stiction_is_at_rest(friction, expect):
    # Encoder still, torque ramping 1e-3 Nm per tick (an integrator pushing against stiction): at
    # rest on an arm with friction (first quiet at e = 2, window 5 -> e = 7); never on one without.
    ep = Episodes(1, P, rule=SettleRule(settle_timeout_s=1.0), friction=friction)
    ep.token = 3
    ep.add(Assignment(0, np.zeros(6), np.zeros(4), 3))
    ep.due()
    got = _rest_trace(ep, lambda e: 5.0 + 1e-3 * e)
    if expect is None:
        assert got == []
    else:
        assert got[0][:2] == expect
        assert got[0][2] == pytest.approx(np.full(6, 5.0 + 1e-3 * np.mean(np.arange(2, 8))))


def test_two_sided_rests_record_the_centre_and_the_half_width():
    ep = Episodes(1, P, rule=SettleRule(approach_speed_radps=0.05, sides=2, settle_timeout_s=1.0))
    ep.token = 3
    ep.add(Assignment(0, np.zeros(6), np.zeros(4), 3, approach=0b101001))
    assert [(a, x.approach) for a, x in ep.due()] == [(0, 0b101001)]
    assert _rest_trace(ep, lambda e: 6.0) == []              # the first rest: no sample yet
    again = ep.due()                                          # the same arm, the other side, next boundary
    assert [(a, x.posture_id, x.approach) for a, x in again] == [(0, 0, opposite(0b101001))] == [(0, 0, 0b010110)]
    ticks, settled, tau, band, approach = _rest_trace(ep, lambda e: 4.0)[0]
    assert settled and ticks == 2 * 7 and approach == 0b101001   # the row names the approach it was assigned
    np.testing.assert_allclose(tau, 5.0)
    np.testing.assert_allclose(band, 1.0)
    assert not ep.busy.any()


def test_two_sides_need_an_approach():
    with pytest.raises(ValueError):
        SettleRule(sides=2, approach_speed_radps=0.0)
    with pytest.raises(ValueError):
        CollectorConfig(sides=2, approach_speed_radps=0.0)


def _rows(preset, sides, n=256):
    cfg = CollectorConfig.with_preset({"preset": preset, "generator": "uniform", "count": n, "sides": sides})
    rows = sample_in_process(cfg, SimConfig(profile="ur5"), arms=128)[0]
    r = [rows[i] for i in sorted(rows)]
    return (np.array([x["tau"] for x in r]), np.array([x["tau_static"] for x in r]), np.array([x["settled"] for x in r]),
            np.array([x["band"] for x in r]))


@pytest.mark.parametrize("preset", ["uniform_0kg", "uniform_5kg"])
def test_ur5_rows_sit_in_the_centre_of_the_friction_band(preset):
    """Where in the band the rows sit: (tau - what the current sensor reports of the static torque)
    signed along gravity, per joint. Two-sided: the centre; one-sided with the entry hold: either
    end, as the approach decides, with no gravity side (the mean within 4 standard errors of 0;
    before the entry hold it was +4 Nm on J2, about 25 standard errors); every posture settles."""
    prof = profile("ur5")
    gain, offset = 1 + np.asarray(prof.torque_gain_error), np.asarray(prof.torque_offset_nm)
    for sides in (1, 2):
        tau, static, settled, band = _rows(preset, sides)
        side = (tau - (gain * static + offset)) * np.sign(static)
        bias, stderr = side.mean(axis=0), side.std(axis=0) / np.sqrt(len(side))
        bound = 4 * stderr if sides == 1 else 0.02
        assert (np.abs(bias[1:5]) < bound[1:5] if sides == 1 else np.abs(bias[1:5]) < bound).all(), (sides, bias, bound)
        assert settled.mean() >= 0.99, (sides, settled.mean())
        if sides == 2:
            assert (band >= 0).all() and np.median(band[:, 0]) > 2.0     # J1: no gravity, the band wide open
            # the centre lies within the sensing error of the static torque on every joint
            assert np.median(np.abs(tau - (gain * static + offset)), axis=0).max() < 0.3
        else:
            assert (band == -1).all()
