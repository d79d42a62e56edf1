"""The admittance guiding law (services/interaction/admittance.py): by hand, and in the lockstep
loop of the services' cores on the ur5 and ideal profiles (lab/handling/friction.py)."""
import numpy as np
import pytest

from lab.fixtures import hold_band_rad, random_payloads
from lab.handling.friction import GuidedArms, demo_push, drift, passive_floor, start_forces
from lab.handling.guiding import rule_config
from services.interaction.admittance import AdmittanceRule, AdmittanceSettings
from services.interaction.core import InteractionConfig, InteractionCore
from shared.models import NominalModel
from shared.ur5 import dh
from shared.ur5.profiles import PROFILES

UR5 = PROFILES["ur5"]
Q = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2]])
T = np.array([[1.5, 1.5, 1.5, 0.15, 0.15, 0.15]])
BETA = np.array([0.004, 0.003, 0.006, 0.1, 0.1, 0.1])
DT = 0.002
ADMITTANCE = dict(thresholds_nm=tuple(T[0]), gain_rad_per_nm_s=tuple(BETA), friction_mode="admittance",
                  max_rate_radps=(1.0, 1.0, 1.0, 2.0, 2.0, 2.0))


def _rule(**kw):
    return AdmittanceRule(AdmittanceSettings.of_profile("ur5", **kw), 1)


def test_at_rest_the_target_moves_only_inside_the_pid_deadband_whatever_the_error():
    """No joint slips: however large the error (a push friction holds, model error, noise), the arm
    is not guided; the one unload offset stays inside 0.9 of the integral deadband."""
    rule, target = _rule(), Q.copy()
    rng = np.random.default_rng(0)
    for i in range(1000):
        err = np.full((1, 6), 50.0) if i < 500 else 3.0 * rng.standard_normal((1, 6))
        target, active = rule.update(Q, np.zeros((1, 6)), err, T, BETA, target, DT)
        assert not active.any() and not rule.guided.any()
        assert np.all(np.abs(target - Q) <= 0.9 * np.asarray(UR5.pid_integral_deadband_rad) + 1e-15)
    assert rule.unloaded[0]


def test_unload_moves_the_motor_torque_toward_the_model_once():
    rule, target = _rule(unload_after_s=0.1), Q.copy()
    err = np.array([[1.0, -20.0, 0.5, 0.0, 0.2, -0.3]])
    kp, _, _ = UR5.pid_gains()
    for _ in range(int(0.1 / DT) + 2):
        target, _ = rule.update(Q, np.zeros((1, 6)), err, T, BETA, target, DT)
    expected = np.clip(err / np.asarray(kp), -0.9 * np.asarray(UR5.pid_integral_deadband_rad),
                       0.9 * np.asarray(UR5.pid_integral_deadband_rad))
    np.testing.assert_allclose(target - Q, expected, rtol=1e-9, atol=1e-15)
    assert abs(expected[0, 1]) == pytest.approx(0.9 * 2e-4)      # 20 Nm: clipped to the deadband
    held = target.copy()
    for _ in range(100):                                            # once: then it holds
        target, _ = rule.update(Q, np.zeros((1, 6)), err * 2, T, BETA, target, DT)
    np.testing.assert_array_equal(target, held)


def test_the_flange_force_is_the_push_and_the_target_moves_along_it():
    """Every joint slipping with the push: the law's force is the push (compensation aside), the
    virtual body accelerates along it and the target's flange moves along it."""
    rule = _rule(coulomb_fraction=0.0, viscous_fraction=0.0, inertia_fraction=0.0)
    push = np.array([6.0, -3.0, 1.5])               # below the speed and acceleration limits
    jac = dh.flange_jacobian(Q)
    e = np.einsum("kij,i->kj", jac, push)          # J^T F, exactly
    qd = 0.01 * np.sign(e)                         # each joint moving with its push
    t = np.full((1, 6), 1e-6)                      # no deadband: the force comes back exactly
    np.testing.assert_allclose(rule.flange_force(jac, e, np.ones((1, 6))), push[None], rtol=1e-6)
    target = Q.copy()
    for _ in range(50):
        target, active = rule.update(Q, qd, e, t, BETA, target, DT)
    assert rule.guided[0] and active.any()
    np.testing.assert_allclose(rule.force_n[0], push, atol=1e-4)
    moved = dh.flange_position(target) - dh.flange_position(Q)
    cos = moved[0] @ push / np.linalg.norm(moved) / np.linalg.norm(push)
    assert cos > 0.99, cos
    # v obeys M dv/dt = F - D v from rest: v(t) = F / D (1 - exp(-D t / M))
    s = rule.s
    expected = push / s.damping_ns_per_m * (1 - (1 - s.damping_ns_per_m * DT / s.mass_kg) ** 50)
    np.testing.assert_allclose(rule.v[0], expected, rtol=1e-4)


def test_speed_limit_and_release():
    rule = _rule(coulomb_fraction=0.0, viscous_fraction=0.0, inertia_fraction=0.0)
    jac = dh.flange_jacobian(Q)
    e = np.einsum("kij,i->kj", jac, np.array([200.0, 0.0, 0.0]))
    qd = 0.01 * np.sign(e)
    target = Q.copy()
    for _ in range(500):
        target, _ = rule.update(Q, qd, e, T, BETA, target, DT)
    assert np.linalg.norm(rule.v[0]) == pytest.approx(rule.s.max_speed_mps)
    # released: the force against the motion stops the body; no push for guided_hold_s: target = q
    q_now = Q + 0.001
    for _ in range(int(rule.s.guided_hold_s / DT) + 1):
        target, _ = rule.update(q_now, qd, -e, T, BETA, target, DT)
    assert not rule.guided[0] and np.all(rule.v == 0)
    np.testing.assert_array_equal(target, q_now)


def test_a_stuck_joint_inside_its_band_says_nothing_of_the_push():
    """Joint 1 slips with 4 Nm; joint 2 is stuck at 5 Nm, inside its band (1.5 + 6 Nm): it gets no
    weight, so the force is the least-norm one that explains joint 1 alone."""
    rule = _rule(coulomb_fraction=0.0, viscous_fraction=0.0, inertia_fraction=0.0)
    qd = np.array([[0.01, 0, 0, 0, 0, 0]])
    e = np.array([[4.0, 5.0, 0, 0, 0, 0]])
    rule.update(Q, qd, e, T, BETA, Q.copy(), DT)
    jac = dh.flange_jacobian(Q)[0]
    j1 = jac[:, 0]
    np.testing.assert_allclose(rule.force_n[0], j1 * (4.0 - 1.5) / (j1 @ j1), rtol=1e-6)


def _slip(rule, qd, error, ticks, target=None):
    target = Q.copy() if target is None else target
    for _ in range(ticks):
        target, _ = rule.update(Q, qd, error, T, BETA, target, DT)
    return target


def test_a_break_away_from_rest_with_the_push_is_guided_though_the_raw_error_is_below_the_threshold():
    """Joint 2 at rest for breakaway_rest_s, then slipping +: the PID carries its Coulomb friction,
    so the raw error (1 Nm) is below T (1.5 Nm) but the compensated one (1 + 0.8 x 5 Nm) is not."""
    rule = _rule()
    still, slip = np.zeros((1, 6)), np.array([[0.0, 2e-3, 0, 0, 0, 0]])
    err = np.array([[0.0, 1.0, 0, 0, 0, 0]])
    _slip(rule, still, err, int(rule.s.breakaway_rest_s / DT) + 1)
    assert not rule.guided[0]
    _slip(rule, slip, err, 1)
    assert rule.guided[0]


@pytest.mark.parametrize("case", ["reversal", "pid_driven", "after_the_window"])
def test_a_slip_that_is_not_a_break_away_with_the_push_is_not_guided(case):
    """The same compensated error does not guide a joint that reverses (it was moving the other way,
    the PID catching an overshoot), nor a joint the PID breaks loose (motor torque with the motion:
    the error points against it, -tau_s), nor one slipping longer than breakaway_window_s without
    the raw error over T."""
    rule = _rule()
    still, slip = np.zeros((1, 6)), np.array([[0.0, 2e-3, 0, 0, 0, 0]])
    err = np.array([[0.0, 1.0, 0, 0, 0, 0]])
    rest = int(rule.s.breakaway_rest_s / DT) + 1
    if case == "reversal":
        _slip(rule, still, err, rest)
        _slip(rule, -slip, np.array([[0.0, 6.0, 0, 0, 0, 0]]), 5)    # the PID drives it -: error against it
        assert not rule.guided[0]
        _slip(rule, slip, err, 1)
    elif case == "pid_driven":
        _slip(rule, still, err, rest)
        _slip(rule, slip, np.array([[0.0, -6.0, 0, 0, 0, 0]]), 1)
    else:
        _slip(rule, slip, np.zeros((1, 6)), int(rule.s.breakaway_window_s / DT) + 5)
        _slip(rule, slip, err, 1)
    assert not rule.guided[0]


def test_settings_refuse_compensation_that_would_push_the_arm_on_its_own():
    for kw in ({"coulomb_fraction": 1.0}, {"viscous_fraction": 1.2}, {"inertia_fraction": 1.0}, {"mass_kg": 0.0}):
        with pytest.raises(ValueError):
            AdmittanceSettings.of_profile("ur5", **kw)
    with pytest.raises(ValueError):
        InteractionConfig(friction_mode="admittance", admittance_inertia_fraction=1.0)


def test_the_core_builds_the_law_from_the_robot_description():
    core = InteractionCore(InteractionConfig(**ADMITTANCE), 1)
    core.reset(Q)
    core.set_robot_profile({"name": "custom-ur5", "coulomb_nm": [4.0] * 3 + [1.0] * 3})
    assert isinstance(core.friction, AdmittanceRule) and core.friction.tc.tolist() == [4.0] * 3 + [1.0] * 3
    assert core.friction.armature.tolist() == list(UR5.armature_kgm2)


@pytest.mark.parametrize("profile", ["ur5", "ideal"])
def test_in_the_loop_the_arm_holds_still_follows_a_push_and_stops(profile):
    """The services' cores in lockstep, the nominal model (on ur5 off by the sensing gain error),
    sensing noise as the profile has it: no motion at rest; a 30 N push for 1 s moves the flange
    along it by more than 10 cm; after release it stops (< 1 mm in the last 1.5 s)."""
    model = NominalModel()
    postures = np.vstack([Q, [0.5, -1.6, 2.4, -0.8, 0.5, -0.4], [2.0, -0.9, 1.5, -2.0, 0.0, 1.0]])
    cfg = InteractionConfig(**ADMITTANCE)
    assert drift(GuidedArms(profile, model, postures, cfg, seed=2), 3.0).max() < 1e-4
    pushed = demo_push(GuidedArms(profile, model, Q, cfg, seed=2), force_n=30.0)
    assert pushed["at_release_m"][0] > 0.10 and pushed["stopped"][0], pushed
    assert pushed["final_m"][0] - pushed["at_release_m"][0] < 0.015, pushed
    if profile == "ur5":      # the start: near the passive break-away force
        sf = start_forces(GuidedArms(profile, model, Q, cfg, seed=2), (0, 0, -1), rate_n_per_s=10.0, max_n=60.0)
        floor = passive_floor(Q, (0, 0, -1), UR5.stiction_nm)[0]
        assert 0.3 * floor < sf["force_n"][0] < 1.5 * floor, (sf, floor)


def test_a_push_starts_the_arm_at_its_first_break_away_not_after_the_pids_catch():
    """ur5, a posture where the arm's arrival left J1 preloaded (the benchmark's +x push at its 5th
    posture, seed 2): a ramp push breaks J1 away below the passive floor and the PID catches it
    within tens of microradians. Guided at that first break-away the arm starts below 1.2 x the
    floor; without the break-away gate (raw error only) the PID's catch winds up against the push
    and the arm starts only at a second break-away, beyond 2 x the floor."""
    from dataclasses import replace

    from lab.handling.guiding import DIRECTIONS, rule_config
    from shared.workspace import uniform_postures
    q = uniform_postures(12, seed=0)[4:5]
    floor = passive_floor(q, DIRECTIONS["+x"], UR5.stiction_nm)[0]
    ratio = {}
    for gate in (True, False):
        arms = GuidedArms("ur5", NominalModel(), q, rule_config("ur5", "settings"), seed=2)
        if not gate:
            arms.core.friction.s = replace(arms.core.friction.s, breakaway_rest_s=1e9)
        ratio[gate] = start_forces(arms, DIRECTIONS["+x"], rate_n_per_s=10.0, max_n=2.5 * floor)["force_n"][0] / floor
    assert ratio[True] < 1.2 and ratio[False] > 2.0, ratio


@pytest.mark.parametrize("profile", ["ideal", "ur5"])
def test_estimated_payload_mode_absorbs_unannounced_payloads_without_a_target_update(profile):
    """A payload put on starts the arm as a push does (its weight accelerates the arm before the
    measured torque shows it): in the payload modes the law starts only from the raw error, which
    the payload decisions see, hold and absorb. 12 arms, the deploy settings, in the loop."""
    from dataclasses import replace

    from shared.workspace import uniform_postures
    cfg = replace(rule_config(profile, "settings"), payload_mode="estimated", declared_payload_kg=0.0)
    arms = GuidedArms(profile, NominalModel(), uniform_postures(12, seed=7), cfg, seed=1, settle_s=0.6)
    arms.run(1.5)
    before, q_ref = arms.target_updates.copy(), arms.sim.measured_q().copy()
    arms.sim.set_payload(random_payloads(12, seed=11))
    arms.run(3.0)
    assert (arms.target_updates == before).all(), arms.target_updates - before
    dev = np.abs(arms.sim.measured_q() - q_ref)
    assert (dev < np.maximum(hold_band_rad(profile), 1e-3)).all(), dev.max(axis=0)
    assert (arms.core.online.absorbed >= 1).any()       # (a light payload may stay inside the thresholds)
    # A push afterwards is decided a push at its rest and followed from there. On ur5 the band hid
    # some payloads at their rests: guided, their torque shows, and once the push ends it is
    # absorbed in motion (no arm carried on by its payload). Measured: ideal 12 of 12 arms follow,
    # ur5 8 of 12 (four pushes stay inside the rest band, explained by the payload in use).
    start = dh.flange_position(arms.sim.q)
    arms.run(1.0, force_fn=lambda t: 30.0, direction=(1.0, 0.0, 0.0))
    arms.sim.set_wrench(np.zeros((12, 6)))
    arms.run(1.5)
    released = dh.flange_position(arms.sim.q)
    arms.run(1.5)
    end = dh.flange_position(arms.sim.q)
    follow = (end - start)[:, 0]
    assert np.median(follow) > (0.10 if profile == "ideal" else 0.05), follow
    assert (follow > 0.02).sum() >= (12 if profile == "ideal" else 6), follow
    assert np.linalg.norm(end - released, axis=1).max() < 1e-3          # every arm stopped
    if profile == "ur5":
        assert (arms.core.online.absorbed_moving > 0).any()
