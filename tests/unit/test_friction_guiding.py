"""Friction-aware hand guiding (services/interaction/friction.py): the rule by hand, and in the
lockstep loop of the services' cores on the ur5 profile (lab/handling/friction.py)."""
import numpy as np
import pytest

from lab.handling.friction import GuidedArms, demo_push, drift, passive_floor, start_forces
from services.interaction.core import InteractionConfig, InteractionCore
from services.interaction.friction import FrictionAwareRule, FrictionSettings
from shared.models import NominalModel
from shared.ur5.profiles import PROFILES, profile

UR5 = PROFILES["ur5"]
Q = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2]])
T = np.array([1.5, 1.5, 1.5, 0.15, 0.15, 0.15])
BETA = np.array([0.004, 0.003, 0.006, 0.1, 0.1, 0.1])
ARMED = dict(thresholds_nm=tuple(T), gain_rad_per_nm_s=tuple(BETA), friction_mode="aware")


def _rule():
    return FrictionAwareRule(FrictionSettings.of_profile("ur5"), 1, UR5.pid_integral_deadband_rad)


def test_at_rest_the_target_never_moves_whatever_the_error():
    rule, target = _rule(), Q.copy()
    for _ in range(500):
        new, active = rule.update(Q, np.zeros((1, 6)), np.full((1, 6), 50.0), np.ones((1, 6), bool), BETA, target, 0.002)
        assert np.array_equal(new, target) and not active.any()
    assert not rule.guided.any()


def test_a_joint_moving_with_its_push_is_followed_with_a_clipped_lead():
    rule = _rule()
    qd = np.array([[0.05, 0, 0, 0, 0, 0]])
    err = np.array([[4.0, 0, 0, 0, 0, 0]])
    over = np.abs(err) > T
    new, active = rule.update(Q, qd, err, over, BETA, Q.copy(), 0.002)
    kp, _, kd = UR5.pid_gains()
    lead = min((0.8 * 5.0 + 0.8 * kd[0] * 0.05) / kp[0], 0.9 * UR5.pid_integral_deadband_rad[0])
    assert lead == pytest.approx(0.9 * 2e-4)        # the clip: inside the PID's deadband
    assert new[0, 0] - Q[0, 0] == pytest.approx(BETA[0] * 4.0 * 0.002 + lead)
    assert np.array_equal(new[0, 1:], Q[0, 1:]) and active[0, 0] and rule.guided[0]


def test_a_joint_moving_against_its_error_is_not_a_push_and_guiding_ends():
    rule = _rule()
    qd, err = np.array([[0.05, 0, 0, 0, 0, 0]]), np.array([[4.0, 0, 0, 0, 0, 0]])
    rule.update(Q, qd, err, np.abs(err) > T, BETA, Q.copy(), 0.002)
    q_now = Q + 0.001
    target = Q.copy()
    for _ in range(int(0.2 / 0.002) + 1):          # moving the other way: no push for guided_hold_s
        target, active = rule.update(q_now, -qd, err, np.abs(err) > T, BETA, target, 0.002)
    assert not rule.guided[0]
    np.testing.assert_array_equal(target, q_now)   # at rest again: hold the measured posture


def test_the_core_uses_the_rule_once_it_knows_the_robot():
    core = InteractionCore(InteractionConfig(**ARMED), 1)
    core.reset(Q)
    core.set_robot_profile({"name": "custom-ur5", "coulomb_nm": [4.0] * 3 + [1.0] * 3})
    assert core.friction is not None and core.friction.tc.tolist() == [4.0] * 3 + [1.0] * 3
    assert core.robot.coulomb_nm == (4.0,) * 3 + (1.0,) * 3 and core.robot.stiction_nm == profile("ur5").stiction_nm
    r = core.tick(Q, np.zeros((1, 6)), np.zeros((1, 6)), np.full((1, 6), 30.0), 0.002)
    assert not r.changed                            # at rest: no update, however large the error
    off = InteractionCore(InteractionConfig(thresholds_nm=tuple(T), gain_rad_per_nm_s=tuple(BETA)), 1)
    off.reset(Q)
    off.set_robot_profile({"name": "ur5"})
    assert off.friction is None and off.tick(Q, np.zeros((1, 6)), np.zeros((1, 6)), np.full((1, 6), 30.0), 0.002).changed
    with pytest.raises(ValueError, match="unknown robot profile"):
        core.set_robot_profile({"name": "ur10"})
    with pytest.raises(ValueError, match="stiction_nm"):       # friction above its break-away: refused
        core.set_robot_profile({"name": "custom-ur5", "coulomb_nm": [9.0] * 6})


def test_passive_floor_is_the_first_break_away():
    # At Q a vertical push loads J2 and J3 through the flange Jacobian: the floor is tau_s / |J^T d|.
    from shared.ur5.dh import flange_jacobian
    a = np.abs(flange_jacobian(Q[0]).T @ np.array([0, 0, -1.0]))
    assert passive_floor(Q, (0, 0, -1), UR5.stiction_nm)[0] == pytest.approx(min(6.0 / a[1], 6.0 / a[2], 1.8 / a[3]))
    # Without friction nothing holds the arm: the floor is 0 (J6, unloaded by any flange force, too).
    assert passive_floor(Q, (1, 0, 0), np.zeros(6))[0] == 0.0


def test_on_ur5_the_aware_rule_holds_still_and_follows_a_push():
    model = NominalModel()
    postures = np.vstack([Q, [0.5, -1.6, 2.4, -0.8, 0.5, -0.4], [2.0, -0.9, 1.5, -2.0, 0.0, 1.0]])
    arms = GuidedArms("ur5", model, postures, InteractionConfig(**ARMED), seed=2)
    assert drift(arms, 5.0).max() < 1e-4                   # 5 s at rest: not a count of motion
    pushed = demo_push(GuidedArms("ur5", model, Q, InteractionConfig(**ARMED), seed=2), force_n=30.0)
    assert pushed["at_release_m"][0] > 0.015 and pushed["stopped"][0], pushed
    # The start force of a slow ramp lies near the passive floor (friction first absorbs the push).
    sf = start_forces(GuidedArms("ur5", model, Q, InteractionConfig(**ARMED), seed=2), (0, 0, -1), max_n=60.0)
    floor = passive_floor(Q, (0, 0, -1), UR5.stiction_nm)[0]
    assert 0.3 * floor < sf["force_n"][0] < 2.0 * floor, (sf, floor)
