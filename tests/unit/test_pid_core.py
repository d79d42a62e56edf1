import numpy as np
import pytest

from services.pid.core import DEFAULT_KD, DEFAULT_KI, DEFAULT_KP, PidConfig, PidCore

GAINS = dict(kp_nm_per_rad=(10.0,) * 6, ki_nm_per_rad_s=(2.0,) * 6, kd_nms_per_rad=(1.0,) * 6)


def _core(k=1, limit=28.0, **kw):
    cfg = PidConfig(**{**GAINS, **kw, "torque_limit_nm": (limit,) * 6})
    return PidCore(cfg, k)


def test_pid_step_by_hand():
    pid = _core()
    pid.set_target(np.full((1, 6), 0.5))
    q, qd = np.zeros((1, 6)), np.full((1, 6), 0.2)
    # error 0.5; integral 0.5 * 0.1 = 0.05; tau = 10*0.5 - 1*0.2 + 2*0.05 = 4.9
    np.testing.assert_allclose(pid.update(q, qd, 0.1), 4.9)
    # integral 0.1 -> tau = 5 - 0.2 + 0.2 = 5.0
    np.testing.assert_allclose(pid.update(q, qd, 0.1), 5.0)


def test_derivative_on_measurement_no_kick_on_target_jump():
    pid = _core()
    q, qd = np.zeros((1, 6)), np.zeros((1, 6))
    pid.set_target(np.zeros((1, 6)))
    pid.update(q, qd, 0.002)
    pid.set_target(np.full((1, 6), 0.1))
    # Only P and I react: 10*0.1 + 2*(0.1*0.002) = 1.0004; a D-on-error term would add 1*0.1/0.002 = 50.
    np.testing.assert_allclose(pid.update(q, qd, 0.002), 1.0004)


def test_saturation_and_anti_windup():
    pid = _core(limit=3.0)
    pid.set_target(np.full((1, 6), 0.5))
    q, qd = np.zeros((1, 6)), np.zeros((1, 6))
    for _ in range(100):
        tau = pid.update(q, qd, 0.1)
    np.testing.assert_allclose(tau, 3.0)
    # 10*0.5 = 5 > 3 and the error pushes further: the integral never grew.
    np.testing.assert_allclose(pid.integral, 0.0)
    # Once the arm is at target, the torque leaves saturation at once (no wound-up integral).
    np.testing.assert_allclose(pid.update(np.full((1, 6), 0.5), qd, 0.1), 0.0)


def test_integral_clamped_to_torque_limit():
    pid = _core(limit=3.0, kp_nm_per_rad=(0.0,) * 6, kd_nms_per_rad=(0.0,) * 6)
    pid.set_target(np.full((1, 6), 1.0))
    for _ in range(1000):
        pid.update(np.zeros((1, 6)), np.zeros((1, 6)), 0.1)
    # Ki * integral_max = limit: integral_max = 3 / 2 = 1.5.
    np.testing.assert_allclose(pid.integral, 1.5)


def test_nan_target_holds_current_posture():
    pid = _core(k=2)
    pid.set_target(np.vstack([np.full(6, 0.4), np.full(6, np.nan)]))
    q = np.full((2, 6), 0.3)
    tau = pid.update(q, np.zeros((2, 6)), 0.0)
    np.testing.assert_allclose(pid.target[1], 0.3)
    np.testing.assert_allclose(tau[1], 0.0)
    np.testing.assert_allclose(tau[0], 10 * 0.1)


def test_target_outside_limits_rejected_and_previous_kept():
    pid = _core(k=2)
    pid.set_target(np.zeros((2, 6)))
    bad = np.zeros((2, 6))
    bad[1, 2] = 7.0  # beyond 2 pi
    ok = pid.set_target(bad + 0.1 * np.array([[1], [1]]))
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(pid.target[0], 0.1)
    np.testing.assert_allclose(pid.target[1], 0.0)


def test_reset_zeroes_integral_and_targets_teleported_posture():
    pid = _core(k=2)
    pid.set_target(np.ones((2, 6)))
    pid.update(np.zeros((2, 6)), np.zeros((2, 6)), 0.1)
    pid.reset(np.array([False, True]), np.full((2, 6), 0.7))
    np.testing.assert_allclose(pid.integral[1], 0.0)
    assert np.all(pid.integral[0] > 0)
    np.testing.assert_allclose(pid.target[1], 0.7)
    np.testing.assert_allclose(pid.target[0], 1.0)


def test_default_gains_are_the_documented_triple_pole():
    i = np.array([1.0, 2.5, 0.65, 0.11, 0.10, 0.10])
    np.testing.assert_allclose(DEFAULT_KP, 3 * i * 40 ** 2)
    np.testing.assert_allclose(DEFAULT_KD, 3 * i * 40)
    np.testing.assert_allclose(DEFAULT_KI, i * 40 ** 3)


@pytest.mark.parametrize("kw", [dict(kp_nm_per_rad=(1.0,) * 5), dict(ki_nm_per_rad_s=(-1.0,) * 6),
                                dict(torque_limit_nm=(200.0,) * 6), dict(watchdog_timeout_s=0.0)])
def test_config_validation(kw):
    with pytest.raises(ValueError):
        PidConfig(**kw)
