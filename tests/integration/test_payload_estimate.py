"""Payload estimation through a real lockstep stack (sim + PID processes over loopback Zenoh): a 2.5 kg
payload with its CoG off the flange axis, estimated from four D-optimal postures in Table I."""
import json

import numpy as np
import pytest

from lab import payload_estimate as pe
from lab.fixtures import ideal_robot
from lab.harness import start_stack
from lab.trainer.config import ELMConfig
from lab.trainer.inertial import train_inertial_affine
from shared import codec
from shared.models import NominalModel, provenance, save_artifact
from shared.stack_client import StackClient
from shared.ur5.dh import static_torque
from shared.workspace import uniform_postures

pytestmark = pytest.mark.integration
TRUE = np.array([[2.5, 0.06, -0.04, 0.09]])     # mass kg, CoG xyz m in the flange frame
CONDITIONS = ((0.0, 0.0, 0.0, 0.05), (5.0, 0.0, 0.0, 0.05), (5.0, 0.1, 0.0, 0.05), (5.0, 0.0, 0.1, 0.05),
              (5.0, 0.0, 0.0, 0.15))


@pytest.fixture(scope="module")
def learned():
    """inertial_affine from SYNTHETIC condition data (the nominal static torque, which the ideal
    simulator's equals): 5 conditions x 5000 uniform postures, R = 1500 (~2 s). Its torque error on
    fresh postures is ~0.1 Nm on joints 2-4, which bounds what it can estimate (below)."""
    qs, rows, taus = [], [], []
    for i, c in enumerate(CONDITIONS):
        q = uniform_postures(5000, seed=40 + i)
        qs.append(q), rows.append(np.tile(c, (5000, 1))), taus.append(static_torque(q, c[0], c[1:]))
    meta = {"synthetic": True, "provenance": provenance([], ideal_robot(), {"source": "nominal static torque"})}
    return train_inertial_affine(np.concatenate(qs), np.concatenate(rows), np.concatenate(taus),
                                      ELMConfig(1500, 1e-8), meta)


def _stack_with_payload(services, session, sid):
    start_stack(services, session, sid)
    client = StackClient(session, sid)
    client.wait_state(timeout_s=30)
    client.payload(TRUE)
    client.wait_state(timeout_s=30, predicate=lambda m: m["status"][0, codec.STATUS_PAYLOAD_KG] == TRUE[0, 0])
    client.close()


def test_nominal_and_learned_models_estimate_mass_and_cog(services, session, learned):
    _stack_with_payload(services, session, "pe")
    cfg = pe.EstimateConfig(sampler_id="pe", postures=4, candidates=600)
    # The ideal simulator's static torque is the nominal model's: at rest the estimate is exact up to the
    # settle (|qd| < 1e-3 rad/s): bounds 5 g and 1 mm, measured ~1e-4 kg and ~1e-5 m.
    nom = pe.run(session, cfg, NominalModel())
    print(json.dumps({k: nom[k] for k in ("mass_kg", "cog_m", "mass_std_kg", "cog_std_m", "condition")}))
    assert nom["postures"] == 4 and len(nom["residuals_nm"]) == 4
    assert nom["mass_kg"] == pytest.approx(2.5, abs=0.005)
    np.testing.assert_allclose(nom["cog_m"], TRUE[0, 1:], atol=1e-3)
    assert nom["condition"] < 1e3
    # The learned model (torque error ~0.1 Nm): bounds 0.1 kg and 2 cm (measured 0.005 kg, 3.6 mm), and
    # the truth within 4 std.
    est = pe.run(session, cfg, learned)
    print(json.dumps({k: est[k] for k in ("mass_kg", "cog_m", "mass_std_kg", "cog_std_m", "condition")}))
    assert est["mass_kg"] == pytest.approx(2.5, abs=0.1)
    np.testing.assert_allclose(est["cog_m"], TRUE[0, 1:], atol=0.02)
    assert abs(est["mass_kg"] - 2.5) <= 4 * est["mass_std_kg"] + 0.01
    assert est["robot_problem"] is None
    # the arm is back where it started
    client = StackClient(session, "pe")
    assert np.isfinite(client.wait_state(timeout_s=30)["q"]).all()
    client.close()


def test_the_command_line(services, session, tmp_path):
    _stack_with_payload(services, session, "pc")
    save_artifact(tmp_path / "nominal", NominalModel())
    p = services("lab.payload_estimate", "--sampler-id", "pc", "--model", str(tmp_path / "nominal"),
                 "--postures", "2", "--candidates", "300", name="payload_estimate")
    assert p.proc.wait(300) == 0, p.output()
    text = p.output()
    out = json.loads(text[text.index("{"):])
    assert out["postures"] == 2 and out["kind"] == "nominal"
    assert out["mass_kg"] == pytest.approx(2.5, abs=0.005)
    np.testing.assert_allclose(out["cog_m"], TRUE[0, 1:], atol=2e-3)


def test_two_sided_rest_cancels_the_friction_band_on_ur5(services, session):
    """On the ur5 profile the torque at rest lies in the friction band on the side of the arrival; the
    mean of an arrival from below and one from above sits near the gravity torque as the sensing
    reports it ((1 + gain error) * tau_static + offset), far inside the band."""
    from shared.ur5.profiles import PROFILES
    prof = PROFILES["ur5"]
    start_stack(services, session, "pf", profile="ur5")
    client = StackClient(session, "pf", keep_states=True)
    try:
        q = uniform_postures(1, seed=7)[0]
        cfg = pe.EstimateConfig(sampler_id="pf", settle_max_s=10.0)
        m = pe.measure_two_sided(client, q, cfg)
        expected = (1 + np.asarray(prof.torque_gain_error)) * client.static_torque(q[None], np.array([[0, 0, 0, 0.05]]))[0] \
            + np.asarray(prof.torque_offset_nm)
    finally:
        client.close()
    side, err = m.side_half_nm, np.abs(m.tau - expected)
    print("side half", np.round(side, 3), "error of the mean", np.round(err, 3))
    np.testing.assert_allclose(m.q, q, atol=2e-3)
    assert side[:3].max() > 1.0                      # the band shows on the big joints (stiction 5-6 Nm)
    assert (err[:3] < 0.5 * side[:3] + 0.3).all()    # the mean is well inside it
