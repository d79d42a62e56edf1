"""The interaction service's online payload estimator (payload mode estimated), through the pure core:
an exact model (the nominal one) and measured torques that are its static torque with a payload."""
import json

import numpy as np
import pytest

from services.interaction.core import InteractionConfig, InteractionCore, model_problem
from services.interaction.estimator import confident, plausible
from shared import models as M
from shared.payload import PayloadEstimate
from shared.ur5 import dh
from shared.workspace import in_workspace

Q0 = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2]])     # inside Table I
Q1 = np.array([[4.87, -0.38, 2.29, -0.08, -0.57, 0.81]])   # inside Table I, another flange orientation
T = (1.0, 1.0, 0.6, 0.3, 0.2, 0.2)
TRUE = np.array([2.0, 0.08, -0.05, 0.1])                # mass kg, CoG m
NOM = M.NominalModel()


def _terms(q):
    return M.inertial_terms(NOM, q)


def _core(**kw):
    cfg = InteractionConfig(payload_mode="estimated", thresholds_nm=T, declared_payload_kg=0.0, quiet_s=0.0, **kw)
    c = InteractionCore(cfg, 1)
    c.reset(Q0)
    # the arm has rested a while with nothing on it (absorb_rest_s: decisions are taken at once)
    for _ in range(60):
        tau = dh.static_torque(Q0, 0.0)
        assert not c.tick(Q0, np.zeros((1, 6)), tau, NOM.predict_torque(Q0, c.online.rows_in_use()), 0.002,
                          terms=_terms).changed
    c.online.reset()
    return c


def _tick(c, q, qd=0.0, tau=None, dt=0.002):
    tau = dh.static_torque(q, TRUE[0], TRUE[1:]) if tau is None else tau
    tau_hat = NOM.predict_torque(q, c.online.rows_in_use())
    return c.tick(q, np.full((1, 6), qd), tau, tau_hat, dt, terms=_terms)


def test_a_payload_put_on_is_absorbed_then_refined_at_a_second_rest_and_switched_without_moving(decided):
    assert in_workspace(np.vstack([Q0, Q1])).all()
    c = _core()
    n, r = decided(lambda: _tick(c, Q0))
    # decided once the arm has been at rest absorb_rest_s (0.1 s) since the error appeared
    assert n == pytest.approx(0.1 / 0.002, abs=1)
    # 2 kg at the flange: ~15 Nm more on joint 2 than the 0 kg in use; at rest and quiet: absorbed.
    assert r.absorbed[0] and not r.changed
    # one posture determines the mass (rank 3: shared.payload) but not the moment along gravity (the
    # decision's fit, weighted by the thresholds against a weak prior: within 1 g)
    assert c.payload_kg[0] == pytest.approx(2.0, abs=1e-3)
    assert not c.online.in_use[0] and not c.online.confident[0]
    np.testing.assert_allclose(r.error, 0.0, atol=1e-3)
    # 0.2 s still at Q0 (100 ticks of 2 ms): one row, not yet confident (one posture)
    for _ in range(100):
        assert not _tick(c, Q0).changed
    assert len(c.online.rows[0]) == 1 and not c.online.confident[0]
    # guided to Q1 (a teleport here: the target is latched there) and still again
    c.reset(Q1)
    changed = [_tick(c, Q1).changed for _ in range(101)]
    assert not any(changed)                                    # no target ever moved
    assert len(c.online.rows[0]) == 2 and c.online.confident[0] and c.online.in_use[0]
    assert c.online.switches[0] == 1
    m, cog, m_std, cog_std, _ = c.online.estimate[0].mass_cog()
    assert m == pytest.approx(2.0, abs=1e-6)
    np.testing.assert_allclose(cog, TRUE[1:], atol=1e-6)
    assert m_std <= 0.05 and np.all(cog_std <= 0.01)
    np.testing.assert_allclose(c.online.rows_in_use()[0], TRUE, atol=1e-6)
    rep = c.online.report()
    json.dumps(rep)
    assert rep[0]["in_use"] and rep[0]["postures"] == 2 and rep[0]["mass_kg"] == pytest.approx(2.0, abs=1e-6)


def test_a_push_no_payload_explains_is_followed(decided):
    # A torque on joint 1 (the vertical axis): gravity, so any payload, moves no joint 1.
    c = _core()
    tau = dh.static_torque(Q0, 0.0) - np.array([[3.0, 0, 0, 0, 0, 0]])
    n, r = decided(lambda: _tick(c, Q0, tau=tau))
    assert not r.absorbed[0] and r.changed and r.active[0, 0]
    np.testing.assert_allclose(r.target[0, 0] - Q0[0, 0], 0.02 * 3.0 * 0.002)   # beta * error * dt
    assert c.payload_kg[0] == 0.0


def test_rows_only_when_still_and_one_per_rest(decided):
    c = _core()
    decided(lambda: _tick(c, Q0))              # absorbs the payload
    for _ in range(150):
        _tick(c, Q0, qd=0.01)                      # above estimate_rest_velocity_radps (0.005): no row
    assert c.online.rows[0] == []
    for _ in range(300):
        _tick(c, Q0)                               # 0.6 s still: still one row (one per rest)
    assert len(c.online.rows[0]) == 1
    _tick(c, Q0, qd=0.01)                          # it moves (a little) and rests at the same posture:
    for _ in range(101):
        _tick(c, Q0)
    assert len(c.online.rows[0]) == 1              # the new row replaced the near one


def test_confidence_rule_by_hand():
    cfg = InteractionConfig(payload_mode="estimated")
    # theta = (2, 0.2, 0, 0.1): c = (0.1, 0, 0.05); Cov = diag(1e-4, 4e-6, 4e-6, 4e-6)
    # -> mass std 0.01 <= 0.05; c std_x = sqrt((0.1/2)^2 1e-4 + 4e-6 / 4) = 1.12e-3 <= 0.01
    est = PayloadEstimate(np.array([2.0, 0.2, 0.0, 0.1]), np.diag([1e-4, 4e-6, 4e-6, 4e-6]), np.zeros((2, 6)),
                          0.0, 8, 1.0, 50.0)
    assert confident(est, 2, cfg)
    assert not confident(est, 1, cfg)                                  # one posture
    ill = PayloadEstimate(est.theta, est.cov, est.residual_nm, 0.0, 8, 1.0, 5e3)
    assert not confident(ill, 2, cfg)                                  # condition 5e3 > 1e3
    # first-moment std 0.03 kg m at 2 kg: c std 0.015 > 0.01
    wide = PayloadEstimate(est.theta, np.diag([1e-4, 9e-4, 4e-6, 4e-6]), est.residual_nm, 0.0, 8, 1.0, 50.0)
    assert not confident(wide, 2, cfg)
    # no payload (0.05 kg): the moments' std against 0.01 m x 0.2 kg = 2e-3 kg m instead
    light = PayloadEstimate(np.array([0.05, 0.0, 0.0, 0.0]), np.diag([1e-4, 1e-6, 1e-6, 1e-6]), est.residual_nm,
                            0.0, 8, 1.0, 50.0)
    assert confident(light, 2, cfg)


def test_estimated_mode_needs_a_model_affine_in_mass_and_cog():
    cfg = InteractionConfig(payload_mode="estimated")
    assert "affine in mass and CoG" in model_problem(cfg, "model_space_linear", True, (0.0, 5.0))
    for kind in ("inertial_affine", "inertial_identification", "nominal"):
        assert model_problem(cfg, kind, True, None) is None
    with pytest.raises(ValueError, match="estimate_torque_std_nm"):
        InteractionConfig(estimate_torque_std_nm=(0.1, 0.1))


def test_an_absorbed_payload_counts_its_own_uncertainty_out_of_the_push(decided):
    c = _core()
    np.testing.assert_array_equal(c.online.torque_uncertainty(Q1, _terms), 0.0)   # the declared payload
    decided(lambda: _tick(c, Q0))                     # absorbed at Q0: the moment along gravity unseen
    cov = c.online.cov_use[0]
    assert np.all(np.linalg.eigvalsh(cov) >= 0) and cov.max() > 0
    u = c.online.torque_uncertainty(Q1, _terms)[0]
    _, b = _terms(Q1)
    np.testing.assert_allclose(u, 3.0 * np.sqrt(np.diag(b[0] @ cov @ b[0].T)))
    assert u.max() > 0.5                              # Nm: one rest leaves that much unknown at Q1
    # At Q1 an error over the threshold but within that uncertainty is no push; beyond it, it is.
    c.reset(Q1)
    tau_hat = NOM.predict_torque(Q1, c.online.rows_in_use())
    j = int(np.argmax(u))
    within = tau_hat.copy()
    within[0, j] -= c.threshold[0, j] + 0.5 * u[j]
    c.pending_s[:] = np.inf                           # decided a push already: only the thresholds count
    assert not _tick(c, Q1, tau=within).active.any()
    beyond = tau_hat.copy()
    beyond[0, j] -= c.threshold[0, j] + u[j] + 0.5
    assert _tick(c, Q1, tau=beyond).active[0, j]


def test_only_a_payload_the_arm_may_carry_is_plausible():
    cfg = InteractionConfig(payload_mode="estimated", estimate_max_mass_kg=6.0, estimate_max_cog_m=0.3)
    assert plausible(TRUE * np.array([1.0, 2.0, 2.0, 2.0]), cfg)            # 2 kg at (0.08, -0.05, 0.1) m
    assert not plausible([6.5, 0.0, 0.0, 0.3], cfg)                          # heavier than 6 kg
    assert plausible([-0.4, 0.0, 0.0, 0.0], cfg)                             # a light payload's estimate
    assert not plausible([-0.6, 0.0, 0.0, 0.0], cfg)
    assert not plausible([2.0, 0.0, 0.0, 0.62], cfg)                         # CoG 0.31 m from the flange
    assert not plausible([2.0, 70.0, 0.0, 0.0], cfg)                         # a push "explained" at 35 m
    # under 0.2 kg the first moment against 0.2 kg x 0.3 m = 0.06 kg m
    assert plausible([0.05, 0.0, 0.05, 0.0], cfg) and not plausible([0.05, 0.0, 0.07, 0.0], cfg)
    with pytest.raises(ValueError, match="estimate_max_cog_m"):
        InteractionConfig(estimate_max_cog_m=0.0)


def _ur5_core(quiet_s=0.0):
    """The admittance law on the ur5 profile (friction), payload mode estimated, 0 kg declared."""
    cfg = InteractionConfig(payload_mode="estimated", thresholds_nm=(1.5, 1.5, 1.5, 0.15, 0.15, 0.15),
                            declared_payload_kg=0.0, friction_mode="admittance", quiet_s=quiet_s)
    c = InteractionCore(cfg, 1)
    c.reset(Q0)
    c.set_robot_profile({"name": "ur5"})
    return c


def _moving_torque(q, qd, theta):
    """What the motor supplies while every joint slips at qd: the static torque of payload theta
    (mass, CoG) plus the profile's Coulomb and viscous friction."""
    from shared.ur5.profiles import PROFILES
    p = PROFILES["ur5"]
    return (dh.static_torque(q, theta[0], theta[1:])
            + np.asarray(p.coulomb_nm) * np.sign(qd) + np.asarray(p.viscous_nms_per_rad) * qd)


def test_on_a_friction_arm_a_payload_the_rests_hid_is_absorbed_while_guided_and_the_arm_stops():
    # The person let go of a guided arm that carries 2 kg its rests could not show (within the
    # band): every joint still slips and the compensated error is the payload's torque.
    c = _ur5_core(quiet_s=0.5)
    c.friction.guided_s[:] = c.friction.s.guided_hold_s
    c.idle_s[:] = 0.0                                  # it has just been guided: no rest decision
    qd = np.full((1, 6), 0.02)
    r = c.tick(Q0, qd, _moving_torque(Q0, qd, TRUE), NOM.predict_torque(Q0, c.online.rows_in_use()), 0.002,
               terms=_terms)
    assert r.absorbed[0] and c.online.absorbed_moving[0] == 1 and not r.active.any()
    # within what the compensation leaves of the friction: (1 - 0.8) x 5 Nm on joints 1-3
    assert c.payload_kg[0] == pytest.approx(TRUE[0], abs=0.3)
    # a push with a torque on joint 1 (the vertical axis: no payload moves it) is still followed
    c = _ur5_core(quiet_s=0.5)
    c.friction.guided_s[:] = c.friction.s.guided_hold_s
    c.idle_s[:] = 0.0
    tau = _moving_torque(Q0, qd, TRUE) - np.array([[6.0, 0, 0, 0, 0, 0]])
    r = c.tick(Q0, qd, tau, NOM.predict_torque(Q0, c.online.rows_in_use()), 0.002, terms=_terms)
    assert not r.absorbed[0] and c.online.absorbed_moving[0] == 0 and r.active[0, 0] and r.changed


def test_on_a_friction_arm_a_push_decided_at_a_rest_starts_the_arm(decided):
    # 12 Nm on joint 1 at a rest, beyond its rest band (threshold + stiction): no payload explains it
    # (a payload moves no joint 1). The PID holds the arm, nothing slips: the decision starts it.
    c = _ur5_core()
    for _ in range(60):
        tau = dh.static_torque(Q0, 0.0)
        c.tick(Q0, np.zeros((1, 6)), tau, NOM.predict_torque(Q0, c.online.rows_in_use()), 0.002, terms=_terms)
    tau = dh.static_torque(Q0, 0.0) - np.array([[12.0, 0, 0, 0, 0, 0]])
    n, r = decided(lambda: _tick(c, Q0, tau=tau))
    assert not r.absorbed[0] and r.changed and np.isinf(c.pending_s[0])
    assert c.friction.guided[0] and r.target[0, 0] > Q0[0, 0]      # along the push on joint 1
