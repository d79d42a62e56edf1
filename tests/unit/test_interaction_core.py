"""Interaction core on synthetic data: updates derived by hand (arithmetic in the comments)."""
import numpy as np
import pytest

from services.interaction.core import InteractionConfig, InteractionCore, clamp_target, fit_payload_grid
from services.virtual_human.core import PushConfig, scale, wrench
from shared import codec
from shared.codec import Kind
from shared.workspace import in_workspace

Q0 = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2]])   # inside Table I
T = (1.0, 1.0, 0.5, 0.3, 0.2, 0.2)
BETA = (0.02, 0.02, 0.04, 0.2, 0.2, 0.2)
RATE = (0.5, 0.5, 0.5, 1.0, 1.0, 1.0)


def _core(**kw):
    cfg = InteractionConfig(thresholds_nm=T, gain_rad_per_nm_s=BETA, max_rate_radps=RATE, **kw)
    c = InteractionCore(cfg, 1)
    c.reset(Q0)
    return c


def test_below_threshold_nothing_moves():
    c = _core()
    tau_hat = np.array([[0.0, -20.0, -5.0, -1.0, 0.1, 0.0]])
    tau = tau_hat - np.array([[0.9, -0.99, 0.4, 0.29, -0.19, 0.0]])   # every |error| < T
    r = c.tick(Q0, np.zeros((1, 6)), tau, tau_hat, 0.002)
    assert not r.changed and not r.active.any()
    np.testing.assert_array_equal(r.target, Q0)


def test_update_is_beta_error_dt_with_the_push_sign():
    c = _core()
    tau_hat = np.zeros((1, 6))
    # measured = tau_hat - error; error = (2, -3, 0.4, 0.5, 0, 0): joints 1, 2, 4 exceed T (1, 1, 0.3).
    err = np.array([[2.0, -3.0, 0.4, 0.5, 0.0, 0.0]])
    r = c.tick(Q0, np.zeros((1, 6)), tau_hat - err, tau_hat, 0.002)
    # dq = beta * error * dt: j1 0.02*2*0.002 = 8e-5; j2 0.02*-3*0.002 = -1.2e-4; j4 0.2*0.5*0.002 = 2e-4
    np.testing.assert_allclose(r.target - Q0, [[8e-5, -1.2e-4, 0.0, 2e-4, 0.0, 0.0]], atol=1e-15)
    np.testing.assert_array_equal(r.active, [[True, True, False, True, False, False]])
    np.testing.assert_allclose(r.error, err)
    assert r.changed


def test_rate_limit():
    c = _core()
    err = np.array([[100.0, 0, 0, -50.0, 0, 0]])
    r = c.tick(Q0, np.zeros((1, 6)), -err, np.zeros((1, 6)), 0.002)
    # beta*e*dt = 0.02*100*0.002 = 4e-3 > rate*dt = 0.5*0.002 = 1e-3 -> 1e-3; j4: 0.2*50*0.002=0.02 -> 2e-3
    np.testing.assert_allclose(r.target - Q0, [[1e-3, 0, 0, -2e-3, 0, 0]], atol=1e-15)


def test_long_gaps_count_as_max_dt():
    c = _core(max_dt_s=0.01)
    err = np.array([[2.0, 0, 0, 0, 0, 0]])
    r = c.tick(Q0, np.zeros((1, 6)), -err, np.zeros((1, 6)), 5.0)
    np.testing.assert_allclose(r.target[0, 0] - Q0[0, 0], 0.02 * 2.0 * 0.01)   # dt clipped to 0.01 s


def test_workspace_and_lead_clamp():
    # q1 at its lower bound 0 in Table I: a push towards negative q1 leaves it at 0.
    q = Q0.copy()
    q[0, 0] = 0.0
    c = _core()
    c.reset(q)
    for _ in range(10):
        r = c.tick(q, np.zeros((1, 6)), np.array([[50.0, 0, 0, 0, 0, 0]]), np.zeros((1, 6)), 0.002)
    assert r.target[0, 0] == 0.0 and in_workspace(r.target).all()
    # Lead: the target never runs more than max_lead from the measured posture (arm blocked).
    c = _core(max_lead_rad=0.01)
    for _ in range(1000):
        r = c.tick(Q0, np.zeros((1, 6)), np.array([[0, 0, 0, -50.0, 0, 0]]), np.zeros((1, 6)), 0.002)
    assert r.target[0, 3] - Q0[0, 3] == pytest.approx(0.01)
    np.testing.assert_allclose(clamp_target(Q0 + 1.0, Q0, 0.1), clamp_target(Q0 + 0.1, Q0, 0.1))


def test_outside_workspace_arm_is_frozen():
    q = np.array([[0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0]])   # upright: q3 outside Table I
    c = _core()
    c.reset(q)
    r = c.tick(q, np.zeros((1, 6)), np.full((1, 6), -50.0), np.zeros((1, 6)), 0.002)
    assert not r.changed
    np.testing.assert_array_equal(r.target, q)


def test_predict_at_target_or_measured():
    c = _core(predict_at="target")
    q_meas = Q0 + 0.01
    np.testing.assert_array_equal(c.prediction_posture(q_meas), Q0)
    c = _core()
    np.testing.assert_array_equal(c.prediction_posture(q_meas), q_meas)


def _linear_model(q, p):
    # Synthetic parameterised model: tau = base + p * slope (linear in the payload, like gravity).
    slope = np.array([0.0, -10.0, -4.0, -1.0, 0.5, 0.0])
    return np.zeros((np.shape(q)[0], 6)) + np.asarray(p, float).reshape(-1, 1) * slope


def test_fit_payload_grid_recovers_linear_payload():
    tau = _linear_model(Q0, [1.37])[0]
    p = fit_payload_grid(_linear_model, Q0[0], tau, 0.0, 5.0, np.ones(6))
    assert p == pytest.approx(1.37, abs=1e-9)   # quadratic cost: the parabola step is exact


def _at_rest(c, seconds=0.2, dt=0.002):
    """The arm still and explained for a while (as it is before anything happens to it)."""
    for _ in range(int(round(seconds / dt))):
        tau = _linear_model(Q0, c.payload_kg)
        assert not c.tick(Q0, np.zeros((1, 6)), tau, tau, dt, predict=_linear_model).changed
    return c


def test_inferred_payload_change_is_absorbed_push_is_not(decided):
    c = _at_rest(_core(payload_mode="inferred", declared_payload_kg=0.0, payload_range_kg=(0.0, 5.0), quiet_s=0.0))
    tau_2kg = _linear_model(Q0, [2.0])
    n, r = decided(lambda: c.tick(Q0, np.zeros((1, 6)), tau_2kg, _linear_model(Q0, c.payload_kg), 0.002,
                                      predict=_linear_model))
    # error = 0 - (-20) = 20 Nm on joint 2 > T, but a 2 kg payload explains it exactly: absorbed, once
    # the arm has been at rest absorb_rest_s (0.1 s) since the error appeared.
    assert n == pytest.approx(50, abs=1)
    assert r.absorbed[0] and not r.changed and c.payload_kg[0] == pytest.approx(2.0, abs=1e-6)
    # A push on joint 1 (no payload explains joint 1 torque: slope 0) is followed.
    push = tau_2kg - np.array([[3.0, 0, 0, 0, 0, 0]])
    n, r = decided(lambda: c.tick(Q0, np.zeros((1, 6)), push, _linear_model(Q0, c.payload_kg), 0.002,
                                      predict=_linear_model))
    assert not r.absorbed[0] and r.changed and r.active[0, 0]
    np.testing.assert_allclose(r.target[0, 0] - Q0[0, 0], 0.02 * 3.0 * 0.002)


def test_a_nan_payload_estimate_is_not_acted_on(decided):
    """An estimator that cannot answer (NaN, as the affine inversion where no joint feels the payload)
    falls back to the search in the torque model's payload space: the 2 kg payload is still absorbed."""
    c = _at_rest(_core(payload_mode="inferred", declared_payload_kg=0.0, payload_range_kg=(0.0, 5.0), quiet_s=0.0))
    tau_2kg = _linear_model(Q0, [2.0])
    n, r = decided(lambda: c.tick(Q0, np.zeros((1, 6)), tau_2kg, _linear_model(Q0, c.payload_kg), 0.002,
                                      predict=_linear_model, estimate=lambda q, tau: float("nan")))
    assert r.absorbed[0] and not r.changed and c.payload_kg[0] == pytest.approx(2.0, abs=0.05)


def test_inference_waits_for_quiet(decided):
    c = _at_rest(_core(payload_mode="inferred", quiet_s=0.3))
    push = np.array([[-3.0, 0, 0, 0, 0, 0]])
    decided(lambda: c.tick(Q0, np.zeros((1, 6)), push, np.zeros((1, 6)), 0.002, predict=_linear_model))  # moves
    tau_1kg = _linear_model(Q0, [1.0])
    r = c.tick(Q0, np.zeros((1, 6)), tau_1kg, np.zeros((1, 6)), 0.002, predict=_linear_model)
    assert not r.absorbed[0] and r.changed   # right after a push: treated as a push


def test_interaction_message_round_trip():
    rows = [np.arange(6.0) + i for i in range(6)]
    raw = codec.encode(Kind.INTERACTION, 7, 1.5, *rows)
    m = codec.decode(raw, Kind.INTERACTION)
    assert m.seq == 7 and m.sim_time_s == 1.5
    for i, name in enumerate(("tau_hat", "error", "threshold", "active", "target", "info")):
        np.testing.assert_array_equal(m[name][0], rows[i])
    req = codec.encode(Kind.PREDICT_REQUEST, 1, 0.0, np.zeros((3, 6)), np.zeros((3, 6)))
    assert codec.decode(req, Kind.PREDICT_REQUEST).arms == 3
    with pytest.raises(codec.CodecError):
        codec.decode(req[:-1], Kind.PREDICT_REQUEST)
    # Existing kinds keep their ids.
    assert (Kind.STATE, Kind.STATIC_REPLY, Kind.PREDICT_REQUEST, Kind.INTERACTION) == (1, 8, 9, 11)


def test_push_profiles():
    step = PushConfig(profile="step", hold_s=1.0)
    assert scale(step, -0.1) == 0 and scale(step, 0.0) == 1 and scale(step, 0.99) == 1 and scale(step, 1.0) == 0
    ramp = PushConfig(profile="ramp_release", ramp_s=0.5, hold_s=1.0)
    assert scale(ramp, 0.25) == pytest.approx(0.5) and scale(ramp, 1.0) == 1 and scale(ramp, 1.75) == pytest.approx(0.5)
    assert ramp.duration_s == 2.0
    w = wrench(PushConfig(direction=(0, 3, 4), force_n=10.0, arm=1), 0.1, 2)
    np.testing.assert_allclose(w, [[0] * 6, [0, 6, 8, 0, 0, 0]])


def test_config_validation():
    with pytest.raises(ValueError):
        InteractionConfig(payload_mode="guess")
    with pytest.raises(ValueError):
        InteractionConfig(thresholds_nm=(1, 2, 3))
    with pytest.raises(ValueError):
        InteractionConfig(gain_rad_per_nm_s=(-1, 0, 0, 0, 0, 0))


def test_inferred_mode_decides_only_once_the_sag_has_settled():
    # A new payload makes the arm sag first: while it moves, the service neither follows nor
    # absorbs; nor in the first absorb_rest_s at rest, where the torque of the sag's end (here one no
    # payload explains: a joint 1 torque) is no equilibrium; then the payload explains it: absorbed.
    c = _at_rest(_core(payload_mode="inferred", declared_payload_kg=0.0, payload_range_kg=(0.0, 5.0), quiet_s=0.0,
                       rest_velocity_radps=0.02, confirm_max_s=0.5, absorb_rest_s=0.05))
    tau_2kg = _linear_model(Q0, [2.0])
    transient = tau_2kg + np.array([[4.0, 0, 0, 0, 0, 0]])
    sagging = np.full((1, 6), 0.1)
    for _ in range(10):
        r = c.tick(Q0, sagging, tau_2kg, _linear_model(Q0, c.payload_kg), 0.002, predict=_linear_model)
        assert not r.changed and not r.absorbed[0]
    assert c.pending_s[0] == pytest.approx(0.02)   # 10 ticks of 2 ms waited
    for n in range(24):                           # at rest for 0.048 s: still waiting
        r = c.tick(Q0, np.zeros((1, 6)), transient if n < 5 else tau_2kg, _linear_model(Q0, c.payload_kg), 0.002,
                   predict=_linear_model)
        assert not r.changed and not r.absorbed[0], n
    r = c.tick(Q0, np.zeros((1, 6)), tau_2kg, _linear_model(Q0, c.payload_kg), 0.002, predict=_linear_model)
    assert r.absorbed[0] and not r.changed and c.payload_kg[0] == pytest.approx(2.0, abs=1e-6)


def test_inferred_mode_follows_a_moving_push_after_the_confirm_time():
    c = _at_rest(_core(payload_mode="inferred", quiet_s=0.0, confirm_max_s=0.01, absorb_rest_s=0.005))
    push = np.array([[-3.0, 0, 0, 0, 0, 0]])   # joint 1: no payload explains it
    moving = np.full((1, 6), 0.1)
    changed = [c.tick(Q0, moving, push, np.zeros((1, 6)), 0.002, predict=_linear_model).changed for _ in range(8)]
    # 0.01 s of waiting = 5 ticks held, then followed.
    assert changed == [False] * 5 + [True] * 3


def test_a_push_at_rest_is_decided_after_the_rest_time_and_followed(decided):
    # At rest from the start, a push: nothing moves for absorb_rest_s (the arm might be at the turn
    # of a payload's sag), then joint 1's torque, which no payload explains, is followed.
    c = _at_rest(_core(payload_mode="inferred", quiet_s=0.0, payload_range_kg=(0.0, 5.0), absorb_rest_s=0.02))
    push = np.array([[-3.0, 0, 0, 0, 0, 0]])
    n, r = decided(lambda: c.tick(Q0, np.zeros((1, 6)), push, np.zeros((1, 6)), 0.002, predict=_linear_model))
    assert n == 10 and r.changed and r.active[0, 0] and not r.absorbed[0]
    assert c.tick(Q0, np.zeros((1, 6)), push, np.zeros((1, 6)), 0.002, predict=_linear_model).changed   # and on


def test_per_posture_thresholds_gate_the_update_and_replace_the_robot_rest_band():
    """set_thresholds (a friction band model's band(q, payload) + margin): the gate follows them,
    scaled by threshold_scale; they already hold the band, so the payload decisions add no robot
    rest band on top; invalid thresholds are refused and leave the old ones."""
    c = _core(threshold_scale=2.0)
    c.set_robot_profile({"name": "ur5"})
    tau0 = np.array([-1.0, -40.0, -10.0, -1.0, 0.1, 0.0])
    with_robot_band = c.rest_tolerance_nm(0, tau0)
    assert with_robot_band[1] > 2 * T[1] + 1.0        # ur5 stiction (6 Nm on J2) and gain on 40 Nm
    err = np.array([[2.5, 0, 0, 0, 0, 0]])
    c.set_thresholds([1.5, 1.5, 1.5, 0.2, 0.2, 0.2])     # J1 threshold 3.0 after the scale: 2.5 is below
    np.testing.assert_allclose(c.threshold, [[3.0, 3.0, 3.0, 0.4, 0.4, 0.4]])
    assert not c.tick(Q0, np.zeros((1, 6)), -err, np.zeros((1, 6)), 0.002).changed
    np.testing.assert_allclose(c.rest_tolerance_nm(0, tau0), [3.0, 3.0, 3.0, 0.4, 0.4, 0.4])
    c.set_thresholds(np.array([[1.0, 1.5, 1.5, 0.2, 0.2, 0.2]]))   # 2.0 on J1: now 2.5 is a push
    r = c.tick(Q0, np.zeros((1, 6)), -err, np.zeros((1, 6)), 0.002)
    assert r.changed and r.active[0, 0]
    np.testing.assert_allclose(r.target[0, 0] - Q0[0, 0], 0.02 * 2.5 * 0.002)
    with pytest.raises(ValueError):
        c.set_thresholds([np.nan, 1, 1, 1, 1, 1])
    assert c.threshold[0, 0] == 2.0
