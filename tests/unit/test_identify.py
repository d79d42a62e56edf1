"""Payload identification by two-sided rests (services/interaction/identify.py): the schedule on a
synthetic arm, the request's checks, and on the simulated arms of both profiles in process."""
import json
from dataclasses import replace

import numpy as np
import pytest

from lab.fixtures import random_payloads
from lab.handling.friction import GuidedArms
from lab.handling.guiding import rule_config
from services.interaction.identify import IdentifySettings, Identification, identify_postures, parse_identify_request
from shared.models import NominalModel, inertial_terms
from shared.workspace import in_workspace, uniform_postures

DT = 0.002
Q0 = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2], [4.87, -0.38, 2.29, -0.08, -0.57, 0.81]])


def _run(ident, torque, max_ticks=100_000):
    """A perfectly tracking arm (q = the target) whose joints rest 0 ticks after it stops: the torque
    is torque(q, side), side +1 after arriving moving +, -1 after moving -."""
    q, prev, side, ticks = ident.target(), ident.target(), np.zeros((2, 6)), 0
    while not ident.done and ticks < max_ticks:
        qd = (q - prev) / DT
        side = np.where(qd > 0, 1.0, np.where(qd < 0, -1.0, side))
        prev, q = q, ident.step(q, qd, torque(q, side), DT)
        ticks += 1
    return ticks


def test_the_two_sides_cancel_a_symmetric_band_and_the_arms_come_back():
    band = np.array([5.0, 5.0, 5.0, 1.5, 1.5, 1.5])
    static = lambda q: 10 * np.sin(q)                           # any torque of the posture
    postures = np.stack([Q0, Q0 + np.array([0, 0, 0, 0.3, 0, 0])], axis=1)
    ident = Identification(IdentifySettings(), Q0, postures, np.array([True, True]))
    ticks = _run(ident, lambda q, side: static(q) - side * band)   # the motor holds less after moving up
    assert ident.done and 0 < ticks < 100_000
    np.testing.assert_array_equal(ident.target(), Q0)
    for k in range(2):
        rows = ident.rows(k)
        assert len(rows) == 2 and all(r[3] for r in rows)          # both rests settled
        for i, (q, tau, half, _) in enumerate(rows):
            np.testing.assert_allclose(q, postures[k, i], atol=1e-12)
            np.testing.assert_allclose(tau, static(postures[k, i]), atol=1e-9)   # the band cancels
            np.testing.assert_allclose(half, band, atol=1e-9)


def test_an_arm_left_out_is_never_moved():
    postures = np.stack([Q0, Q0 + 0.2], axis=1)
    ident = Identification(IdentifySettings(), Q0, postures, np.array([True, False]))
    targets = []
    q = Q0.copy()
    while not ident.done:
        q = ident.step(q, np.zeros((2, 6)), np.zeros((2, 6)), DT)
        targets.append(q[1].copy())
    assert np.array_equal(np.array(targets), np.tile(Q0[1], (len(targets), 1)))


def test_postures_start_at_the_arm_and_stay_inside_the_workspace():
    model = NominalModel()
    p = identify_postures(Q0, lambda x: inertial_terms(model, x), 4)
    assert p.shape == (2, 4, 6)
    np.testing.assert_array_equal(p[:, 0], Q0)
    assert in_workspace(p.reshape(-1, 6), tol_rad=0.0).all()
    turned = np.abs(p[:, 1:] - Q0[:, None]) > 0
    assert (turned[..., :3] == 0).all() and (turned.sum(axis=-1) == 1).all()   # one wrist joint each


@pytest.mark.parametrize("raw, why", [
    (b"[1]", "not a JSON object"), (b"{", "not JSON"), (b'{"arm": [0]}', "unknown"),
    (b'{"arms": [5]}', "arm indices"), (b'{"arms": []}', "arm indices"), (b'{"arms": [0, 0]}', "arm indices"),
    (b'{"postures": 2.5}', "must be a int"), (b'{"postures": 9}', "postures must be 1..7"),
    (b'{"approach_rad": 0.5}', "at most 0.1"), (b'{"approach_rad": true}', "must be a float"),
])
def test_a_bad_request_is_refused_saying_why(raw, why):
    with pytest.raises(ValueError, match=why):
        parse_identify_request(raw, arms=2)


def test_a_good_request_and_the_empty_one():
    assert parse_identify_request(b"", 2) == {"arms": None, "settings": {}}
    got = parse_identify_request(json.dumps({"arms": [1], "postures": 2, "approach_rad": 0.03}).encode(), 2)
    assert got == {"arms": [1], "settings": {"postures": 2, "approach_rad": 0.03}}


@pytest.mark.parametrize("profile, mass_kg, cog_m", [("ideal", 0.005, 0.002), ("ur5", 0.2, 0.03)])
def test_identification_finds_an_unannounced_payload_on_the_simulated_arm(profile, mass_kg, cog_m):
    # In process on the services' cores (lockstep): four arms absorb random payloads (0-5 kg, CoG
    # within 0.15 m) put on unannounced, then identify them at 4 postures. On ur5 one rest leaves
    # the payload ~1 kg off (the friction band); the two-sided rests bring it within the goals.
    cfg = replace(rule_config(profile, "settings"), payload_mode="estimated", declared_payload_kg=0.0)
    model = NominalModel()
    arms = GuidedArms(profile, model, uniform_postures(4, seed=3), cfg, seed=3, settle_s=0.6)
    arms.run(1.5)
    truth = random_payloads(4, seed=4)
    arms.sim.set_payload(truth)
    arms.run(4.0)
    q_start = arms.sim.measured_q().copy()
    started = arms.core.start_identification(IdentifySettings(), terms=lambda x: inertial_terms(model, x))
    assert started.all() and arms.core.identifying
    for _ in range(60_000):
        if not arms.core.identifying:
            break
        arms.tick()
    result = arms.core.identify_result
    assert not arms.core.identifying and not result["aborted"] and result["taken"] == [0, 1, 2, 3], result
    theta = arms.core.online.theta_use
    mass = theta[:, 0]
    cog = theta[:, 1:] / mass[:, None]
    assert np.abs(mass - truth[:, 0]).max() < mass_kg, mass - truth[:, 0]
    heavy = truth[:, 0] > 0.5
    assert (np.linalg.norm(cog - truth[:, 1:4], axis=1)[heavy] < cog_m).all()
    assert arms.core.online.in_use.sum() >= 3
    # back where it started, within the PID's hold band (ur5: a wrist's hop of a few mrad)
    assert np.abs(arms.sim.measured_q() - q_start).max() < (1e-3 if profile == "ideal" else 8e-3)
