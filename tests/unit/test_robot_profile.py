"""Robot profiles (shared/ur5/profiles.py): the simulator's joint friction and torque sensing against
hand-computed values, and the PID retuned for the ur5 arm."""
import numpy as np
import pytest

from lab.pid_settling import table_one_corners
from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig, Simulator
from services.sim.sampling import approach_velocity
from shared.codec import STATUS_PAYLOAD
from shared.ur5.profiles import PROFILES, profile

Q_A = np.array([0.5, -1.2, 2.0, -1.0, 0.3, 0.2])
UR5 = PROFILES["ur5"]
# The ur5 arm with exact sensing: friction tests read the state, not the noisy torque.
EXACT = dict(torque_gain_error=(0.0,), torque_offset_nm=(0.0,), torque_noise_std_nm=(0.0,),
             torque_quantum_nm=(0.0,), torque_filter_hz=0.0, encoder_counts_per_rev=0, command_latency_s=0.0)


def _hold(sim, q, extra, ticks):
    """Apply the exact static torque of q plus `extra` (6,) for `ticks` ticks; returns the q trace."""
    base = sim.static_torque(np.atleast_2d(q), sim.payload[:1])[0]
    trace = []
    for _ in range(ticks):
        sim.step(np.tile(base + extra, (sim.arms, 1)))
        trace.append(sim.q[0].copy())
    return np.array(trace)


def _at(q, **kw):
    sim = Simulator(SimConfig(profile="ur5", **{**EXACT, **kw}))
    sim.teleport(q[None])
    return sim


def test_ur5_profile_is_the_documented_one():
    assert UR5.viscous_nms_per_rad == (4.75, 10.73, 3.82, 2.95, 1.14, 1.88)
    assert UR5.coulomb_nm == (5.0, 5.0, 5.0, 1.5, 1.5, 1.5)
    np.testing.assert_allclose(np.array(UR5.stiction_nm) / UR5.coulomb_nm, 1.2)
    assert UR5.armature_kgm2 == (1.7, 1.7, 1.7, 0.1, 0.1, 0.1)
    assert (UR5.control_period_s, UR5.command_latency_s) == (0.002, 0.004)
    assert (PROFILES["ur5_cb3"].control_period_s, PROFILES["ur5_cb3"].latency_ticks) == (0.008, 1)
    assert PROFILES["ideal"].has_friction is False and UR5.has_friction


def test_a_profile_with_a_changed_field_is_custom():
    assert SimConfig(profile="ur5").robot.name == "ur5"
    cfg = SimConfig(profile="ur5", coulomb_nm=(4.0,), stiction_nm=(4.8,))
    assert cfg.robot.name == "custom-ur5" and cfg.coulomb_nm == (4.0,) * 6
    assert SimConfig(profile="ur5", control_period_s=0.002).robot.name == "ur5"   # the same value: still ur5
    assert cfg.robot_description() != SimConfig(profile="ur5").robot_description()
    with pytest.raises(ValueError, match="stiction_nm"):
        SimConfig(profile="ur5", stiction_nm=(1.0,))
    with pytest.raises(ValueError, match="whole number of control periods"):
        SimConfig(profile="ur5", control_period_s=0.008)      # 4 ms latency on an 8 ms tick
    with pytest.raises(ValueError, match="profile"):
        SimConfig(profile="ur10")


def test_below_break_away_a_joint_does_not_move_at_all():
    # J1's axis is vertical: gravity gives it no torque, so the motor torque alone meets friction.
    tau_s = UR5.stiction_nm[0]
    for extra in (0.95 * tau_s, -0.95 * tau_s):
        sim = _at(Q_A)
        trace = _hold(sim, Q_A, np.array([extra, 0, 0, 0, 0, 0]), 500)
        assert np.abs(trace - Q_A).max() == 0.0 and np.abs(sim.qd).max() < 1e-20   # rounding only


def test_a_gravity_loaded_joint_sticks_inside_its_band_and_slides_beyond_it():
    tau_s = UR5.stiction_nm[1]
    for extra, moves in ((0.95 * tau_s, False), (-0.95 * tau_s, False), (1.05 * tau_s, True), (-1.05 * tau_s, True)):
        sim = _at(Q_A)
        trace = _hold(sim, Q_A, np.array([0, extra, 0, 0, 0, 0]), 250)
        moved = np.abs(trace[-1, 1] - Q_A[1])
        assert (moved > 1e-3) == moves, (extra, moved)
        if moves:                           # it slides the way the excess torque pushes
            assert np.sign(trace[-1, 1] - Q_A[1]) == np.sign(extra)


def test_sliding_speed_follows_coulomb_and_the_viscous_slope():
    # Constant motor torque u on J1: steady speed (u - tau_c) / b (hand-computed: 1.053 and 2.105 rad/s).
    tau_c, b = UR5.coulomb_nm[0], UR5.viscous_nms_per_rad[0]
    speeds = []
    for u in (10.0, 15.0):
        q0 = Q_A.copy()
        q0[0] = -5.8
        sim = _at(q0)
        _hold(sim, q0, np.array([u, 0, 0, 0, 0, 0]), 3000)      # 6 s: many J1 time constants
        speeds.append(sim.qd[0, 0])
        assert sim.qd[0, 0] == pytest.approx((u - tau_c) / b, rel=0.01)
    assert (speeds[1] - speeds[0]) / 5.0 == pytest.approx(1 / b, rel=0.01)


def test_friction_keeps_every_arm_independent_of_the_others():
    # Three arms, arm 0 as in a one-arm model: its trajectory is bit-identical whatever the others do.
    rng = np.random.default_rng(1)
    pushes = rng.normal(0, 8, (300, 6))
    one, three = _at(Q_A), Simulator(SimConfig(profile="ur5", arms=3, **EXACT))
    three.teleport(np.vstack([Q_A, Q_A + 0.2, Q_A - 0.1]))
    for p in pushes:
        one.step(p[None])
        three.step(np.vstack([p, -p, 2 * p]))
    assert np.array_equal(one.q[0], three.q[0]) and np.array_equal(one.qd[0], three.qd[0])


def test_sensing_gain_and_offset_are_applied_exactly_without_noise():
    sim = _at(Q_A, torque_gain_error=(0.01, -0.02, 0.0, 0.0, 0.0, 0.015), torque_offset_nm=(0.1, 0.0, -0.2, 0, 0, 0))
    tau = np.array([[10.0, 20.0, 5.0, 1.0, 0.5, 2.0]])
    sim.step(tau)
    np.testing.assert_allclose(sim.measured_tau(), [[10.2, 19.6, 4.8, 1.0, 0.5, 2.03]], atol=1e-12)


def test_sensing_noise_has_the_profile_std_and_quantum():
    sim = _at(Q_A, torque_noise_std_nm=UR5.torque_noise_std_nm, torque_quantum_nm=UR5.torque_quantum_nm)
    sim.applied_tau = np.array([[3.0, 30.0, 10.0, 1.0, 0.2, 0.1]])
    samples = np.array([sim.measured_tau()[0] for _ in range(20000)])
    np.testing.assert_allclose(samples.std(axis=0), UR5.torque_noise_std_nm, rtol=0.03)
    np.testing.assert_allclose(samples.mean(axis=0), sim.applied_tau[0], atol=0.02)
    steps = samples / np.array(UR5.torque_quantum_nm)
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)      # whole quanta only


def test_sensing_filter_is_a_first_order_low_pass_restarted_by_a_teleport():
    sim = _at(Q_A, torque_filter_hz=20.0)
    alpha = 1 - np.exp(-2 * np.pi * 20.0 * 0.002)
    sim.applied_tau = np.zeros((1, 6))
    assert sim.measured_tau()[0, 0] == 0.0          # a fresh filter starts at its input
    sim.applied_tau = np.full((1, 6), 10.0)
    y = [sim.measured_tau()[0, 0] for _ in range(5)]
    np.testing.assert_allclose(y, [10 * (1 - (1 - alpha) ** n) for n in range(1, 6)], rtol=1e-12)
    sim.teleport(Q_A[None])
    assert sim.measured_tau()[0, 0] == 10.0
    # The white noise std after the filter: sigma sqrt(alpha / (2 - alpha)).
    noisy = _at(Q_A, torque_filter_hz=20.0, torque_noise_std_nm=(0.5,))
    noisy.applied_tau = np.zeros((1, 6))
    out = np.array([noisy.measured_tau()[0] for _ in range(40000)])[100:]
    np.testing.assert_allclose(out.std(axis=0), 0.5 * np.sqrt(alpha / (2 - alpha)), rtol=0.05)


def test_encoder_reports_whole_counts_and_latency_delays_the_command():
    sim = _at(Q_A, encoder_counts_per_rev=2 ** 20)
    step = 2 * np.pi / 2 ** 20
    counts = sim.measured_q() / step
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.abs(sim.measured_q() - sim.q).max() <= step / 2 + 1e-15
    late = _at(Q_A, command_latency_s=0.004)
    commands = [np.full((1, 6), float(i)) for i in range(1, 5)]
    applied = []
    for c in commands:
        late.step(c)
        applied.append(late.applied_tau[0, 0])
    assert applied == [0.0, 0.0, 1.0, 2.0]           # two ticks late


def test_ur5_pid_gains_are_the_triple_pole_on_its_inertias():
    cfg = PidConfig(profile="ur5")
    inertia, w = np.array(UR5.pid_nominal_inertia_kgm2), UR5.pid_omega_radps
    np.testing.assert_allclose(cfg.kp_nm_per_rad, 3 * inertia * w ** 2)
    np.testing.assert_allclose(cfg.ki_nm_per_rad_s, inertia * w ** 3)
    np.testing.assert_allclose(cfg.kd_nms_per_rad, 3 * inertia * w)
    assert cfg.integral_deadband_rad == UR5.pid_integral_deadband_rad
    assert PidConfig(profile="ur5_cb3").control_period_s == 0.008


def test_integral_deadband_stops_integration_close_to_the_target():
    pid = PidCore(PidConfig(profile="ur5"), 1)
    pid.reset(q=np.zeros((1, 6)))
    q = np.zeros((1, 6))
    q[0, 0] = -1.5e-4           # inside J1's 0.2 mrad deadband: nothing integrated
    q[0, 3] = -2e-3             # outside J4's 1 mrad one: integrated
    pid.update(q, np.zeros((1, 6)), 0.002)
    assert pid.integral[0, 0] == 0.0 and pid.integral[0, 3] == pytest.approx(2e-3 * 0.002)


@pytest.mark.parametrize("name,within_s", [("ur5", 0.5), ("ur5_cb3", 2.5)])
def test_retuned_pid_holds_every_table_one_corner(name, within_s):
    # The 64 corners of the workspace, each entered moving at 0.05 rad/s per joint (signs drawn):
    # every arm reaches its posture (1 mrad, 1 mrad/s) in time, with the full ur5 sensing on.
    q = table_one_corners()
    k, period = len(q), profile(name).control_period_s
    sim, pid = Simulator(SimConfig(profile=name, arms=k)), PidCore(PidConfig(profile=name), k)
    masks = np.random.default_rng(0).integers(0, 64, k)
    sim.start_episodes(np.arange(k), q, np.zeros((k, 4)), np.arange(k),
                       np.array([approach_velocity(int(m), 0.05) for m in masks]))
    # as the PID service restarts an arm: with the payload of its STATE (the profile's entry hold)
    tau = pid.on_state(sim.measured_q(), sim.qd.copy(), np.ones(k, bool), 0.0, sim.status()[:, STATUS_PAYLOAD])
    reached = np.full(k, np.inf)
    for t in range(1, int(round(3.0 / period)) + 1):
        sim.step(tau)
        tau = pid.on_state(sim.measured_q(), sim.qd.copy(), np.zeros(k, bool), period, sim.status()[:, STATUS_PAYLOAD])
        ok = (np.abs(sim.q - q).max(axis=1) < 1e-3) & (np.abs(sim.qd).max(axis=1) < 1e-3)
        reached[ok & np.isinf(reached)] = t * period
    assert np.isfinite(sim.q).all()
    assert reached.max() < within_s, np.sort(reached)[-5:]
    assert np.abs(sim.q - q).max() < 1e-3 and np.abs(sim.qd).max() < 1e-3     # and stays there
