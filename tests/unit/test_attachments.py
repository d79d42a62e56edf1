"""Unmodelled attachments (shared/attachments.py): each scenario's static torque against an independent
computation (shared/ur5/dh frames, point masses, finite differences of the spring potential), bounded
forces over the Table I workspace, and the PID's settled torque equal to the exact static torque."""
import numpy as np
import pytest

from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig, Simulator
from services.sim.attachments import SCENARIOS, Cable, Hose, Shield, attachment_for
from shared.ur5 import dh
from shared.ur5.params import GRAVITY_MPS2, TORQUE_LIMIT_NM
from shared.workspace import uniform_postures

PAYLOAD = np.array([[0.0, 0.0, 0.0, 0.05]])
POSTURES = uniform_postures(6, seed=3)


def _point(q, frame, pos):
    """World position of a point fixed in DH frame `frame` (arm 0 at the origin)."""
    f = dh.forward_frames(q)[frame]
    return f[:3, :3] @ np.asarray(pos, float) + f[:3, 3]


def _mass_torque(q, frame, pos, mass):
    """Static torque of a point mass fixed in DH frame `frame`: joint j (<= frame) turns about z_{j-1}."""
    frames = dh.forward_frames(q)
    p = _point(q, frame, pos)
    tau = np.zeros(6)
    for j in range(frame):
        tau[j] = mass * GRAVITY_MPS2 * np.cross(frames[j, :3, 2], p - frames[j, :3, 3])[2]
    return tau


def _spring_torque(q, length_fn, force_fn, h=1e-6):
    """Motor torque added by a spring of length L(q) and tension F(L): dV/dq = F(L) dL/dq (central FD)."""
    grad = np.array([(length_fn(q + h * e) - length_fn(q - h * e)) / (2 * h) for e in np.eye(6)])
    return force_fn(length_fn(q)) * grad


def _extra(name, q):
    plain, loaded = Simulator(SimConfig()), Simulator(SimConfig(scenario=name))
    q = np.atleast_2d(q)
    pay = np.repeat(PAYLOAD, len(q), axis=0)
    return loaded.static_torque(q, pay) - plain.static_torque(q, pay)


def test_scenarios_are_registered_and_selectable():
    assert {"hose", "shield", "cable"} <= set(SCENARIOS)
    for name in ("hose", "shield", "cable"):
        assert attachment_for(name).name == name
        SimConfig(scenario=name)
    with pytest.raises(ValueError):
        attachment_for("nope")


def test_shield_is_a_point_mass_off_the_forearm_axis():
    extra = _extra("shield", POSTURES)
    for q, e in zip(POSTURES, extra):
        np.testing.assert_allclose(e, _mass_torque(q, Shield.FRAME, Shield.POS_M, Shield.MASS_KG), atol=1e-9)
    # 1.5 kg anywhere on the forearm: at most 1.5 g x reach (~0.9 m) on the shoulder, never on the wrist.
    assert np.abs(extra[:, 1]).max() < 1.5 * GRAVITY_MPS2 * 0.95
    assert np.abs(extra[:, 3:]).max() < 1e-9
    # Off-axis: 12 cm from the forearm axis; the CoM is not on the elbow-wrist line.
    assert np.hypot(*Shield.POS_M[1:]) == pytest.approx(0.12)


def _hose_length(q):
    return np.linalg.norm(_point(q, *Hose.SITE_B) - _point(q, *Hose.SITE_A))


def test_hose_masses_plus_nonlinear_spring():
    qs = np.vstack([POSTURES, uniform_postures(30, seed=4)])
    lengths = np.array([_hose_length(q) for q in qs])
    taut = lengths > Hose.L0_M + 0.05
    assert taut.sum() >= 5 and (~taut).sum() >= 1, "postures must cover a taut and a slack hose"
    extra = _extra("hose", qs)
    for q, e in zip(qs, extra):
        expect = sum(_mass_torque(q, f, p, m) for f, p, m in Hose.MASSES) + _spring_torque(q, _hose_length, Hose.force)
        np.testing.assert_allclose(e, expect, atol=2e-6)
    # The spring is nonlinear (cubic term matters at 0.2 m stretch) and bounded.
    assert Hose.force(Hose.L0_M + 0.2) > 1.3 * Hose.K1_N_PER_M * 0.2
    assert Hose.force(Hose.L0_M - 0.1) == 0.0 and Hose.force(10.0) == Hose.F_MAX_N
    # An internal force between links 2 and 5 exerts no torque about the vertical base axis.
    np.testing.assert_allclose(extra[:, 0], 0.0, atol=1e-9)


def _cable_length(q):
    return np.linalg.norm(dh.flange_position(q) - np.asarray(Cable.ANCHOR_OFFSET_M))


def test_cable_is_a_slack_aware_spring_to_a_world_anchor():
    qs = np.vstack([POSTURES, uniform_postures(20, seed=5)])
    extra = _extra("cable", qs)
    for q, e in zip(qs, extra):
        np.testing.assert_allclose(e, _spring_torque(q, _cable_length, Cable.force), atol=2e-6)
    assert Cable.force(Cable.L0_M - 0.01) == 0.0
    assert Cable.force(Cable.L0_M + 0.1) == pytest.approx(Cable.K_N_PER_M * 0.1)
    # The pull acts at the flange: it loads the wrist joints too (the masses above do not reach joint 6).
    assert np.abs(extra[:, 4]).max() > 0.1


@pytest.mark.parametrize("name", ["hose", "shield", "cable"])
def test_forces_bounded_over_the_workspace(name):
    qs = uniform_postures(200, seed=6)
    extra = _extra(name, qs)
    # Bounded: the attachment never takes more than a quarter of any joint's torque limit.
    assert np.all(np.abs(extra) < 0.25 * TORQUE_LIMIT_NM)
    # And it matters: well above the interaction thresholds on some joint (docs/handling.md).
    assert np.abs(extra).max() > 2.0


@pytest.mark.parametrize("name", ["hose", "shield", "cable"])
def test_pid_settles_to_the_exact_static_torque(name):
    """K arms at once (checks every arm's dof columns and anchors), default PID gains, 2 s."""
    k = 6
    qs = uniform_postures(k, seed=8)
    sim = Simulator(SimConfig(arms=k, scenario=name))
    pid = PidCore(PidConfig(), k)
    sim.teleport(qs)
    for _ in range(1000):
        sim.step(pid.update(sim.q, sim.qd, sim.cfg.control_period_s))
    assert np.abs(sim.qd).max() < 1e-4
    np.testing.assert_allclose(sim.q, qs, atol=1e-5)
    exact = sim.static_torque(sim.q, sim.payload)
    np.testing.assert_allclose(sim.applied_tau, exact, atol=0.05)
    # Every arm's anchor sits at its own base: arm k feels the same as arm 0 would.
