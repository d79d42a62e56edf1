"""shared.models: every kind, the artifact format (files and bytes), provenance, the payload inversion."""
import json

import numpy as np
import pytest

from lab.trainer.solver import fit_readout
from shared import models as M
from shared import payload as P
from shared.elm import ELM, InputScaling
from shared.ur5 import dh
from shared.workspace import uniform_postures


def _elm(n_in, r, seed, x, y, lam):
    return fit_readout(ELM.create(n_in, r, seed), x, y, lam)


def _all_kinds():
    rng = np.random.default_rng(3)
    q = rng.uniform(-1, 1, (40, 6))
    fixed = M.FixedPayloadModel(fit_readout(ELM.create(6, 16, seed=1, scaling=InputScaling.from_data(q)), q,
                                            np.sin(q), 1e-6), 1.0, {"inputs": "q", "R": 16})
    ext = M.InputExtensionModel(_elm(7, 8, 2, rng.random((20, 7)), rng.random((20, 6)), 1e-3))
    pp = M.PayloadPredictorModel(_elm(12, 8, 2, rng.random((20, 12)), rng.random(20), 1e-3))
    spec = ELM.create(6, 10, 4)
    gen = _elm(1, 3, 5, np.array([[0.0], [1.0], [3.0]]), rng.random((3, 60)), 1e-9)
    ms = M.ModelSpaceModel(spec, 6, gen)
    lin = M.AffineModel(spec, 6, rng.random((6, 10)), rng.random((6, 10)))
    nom = M.NominalModel(2.0, (0.0, 0.01, 0.05))
    inertial = M.InertialAffineModel(spec, rng.random((5, 6, 10)))
    ext_i = M.InertialInputExtensionModel(_elm(10, 8, 2, rng.random((20, 10)), rng.random((20, 6)), 1e-3))
    ident = M.InertialIdentificationModel(dh.nominal_parameters(0.5))
    return q, {"fixed": fixed, "ext": ext, "pp": pp, "ms": ms, "lin": lin, "nom": nom, "inertial": inertial,
               "ext_i": ext_i, "ident": ident}


def test_one_registry_names_every_kind():
    inertial = ["inertial_affine", "input_extension_inertial", "inertial_identification"]
    assert sorted(M.KINDS) == sorted(["fixed", "input_extension", "payload_predictor", "model_space",
                                      "model_space_linear", "nominal", "friction_band"] + inertial)
    assert {k for k, c in M.KINDS.items() if c.parameterised} == {"input_extension", "model_space",
                                                                 "model_space_linear", "nominal", "friction_band",
                                                                 *inertial}
    assert {k for k, c in M.KINDS.items() if not c.predicts_torque} == {"payload_predictor", "friction_band"}
    assert {k for k, c in M.KINDS.items() if c.predicts_payload} == {"payload_predictor", "model_space_linear",
                                                                    "nominal", "inertial_affine",
                                                                    "inertial_identification"}


def test_artifact_round_trip_all_kinds_files_and_bytes(tmp_path):
    q, kinds = _all_kinds()
    rng = np.random.default_rng(5)
    p = np.linspace(0, 5, len(q))
    tau = rng.random((len(q), 6))
    for name, model in kinds.items():
        M.save_artifact(tmp_path / name, model, {"metrics": {"mse": 0.5}})
        meta = json.loads((tmp_path / f"{name}.json").read_text())
        assert meta["kind"] == model.kind and meta["version"] == M.ARTIFACT_VERSION
        assert meta["metrics"] == {"mse": 0.5}
        from_file = M.load_artifact(tmp_path / f"{name}.json")
        npz, js = M.artifact_bytes(model)
        from_bytes = M.load_artifact_bytes(npz, js)
        for back in (from_file, from_bytes):
            assert back.kind == model.kind
            if model.predicts_payload:
                np.testing.assert_array_equal(back.predict_payload(q, tau), model.predict_payload(q, tau))
            if not model.predicts_torque:
                with pytest.raises(M.ModelCallError):
                    back.predict_torque(q)
            elif model.kind == "fixed":
                np.testing.assert_array_equal(back.predict_torque(q), model.predict_torque(q))
                np.testing.assert_array_equal(back.predict_torque(q, 1.0), model.predict_torque(q))
                with pytest.raises(M.ModelCallError):
                    back.predict_torque(q, 2.0)
                with pytest.raises(M.ModelCallError):
                    back.predict_payload(q, tau)
            else:
                np.testing.assert_array_equal(back.predict_torque(q, p), model.predict_torque(q, p))
                if model.kind in M.INERTIAL_TERM_KINDS + ("input_extension_inertial",):   # (mass, CoG) rows too
                    rows = np.column_stack([p, np.tile([0.02, -0.03, 0.1], (len(q), 1))])
                    np.testing.assert_array_equal(back.predict_torque(q, rows), model.predict_torque(q, rows))
                if model.kind != "nominal":
                    with pytest.raises(M.ModelCallError):
                        back.predict_torque(q, None)
    # a directory works too, and tampering is detected, in files and in bytes
    d = tmp_path / "dir"
    d.mkdir()
    M.save_artifact(d, kinds["fixed"])
    assert (d / "model.npz").exists() and (d / "model.json").exists()
    npz = (d / "model.npz").read_bytes()
    (d / "model.npz").write_bytes(npz[:-1] + b"x")
    with pytest.raises(ValueError, match="sha256"):
        M.load_artifact(d)
    with pytest.raises(ValueError, match="sha256"):
        M.load_artifact_bytes(npz[:-1] + b"x", (d / "model.json").read_bytes())
    with pytest.raises(ValueError, match="kind"):
        M.load_artifact_bytes(npz, json.dumps({**json.loads((d / "model.json").read_text()), "kind": "x"}))
    with pytest.raises(ValueError, match="object"):
        M.load_artifact_bytes(npz, b"[1, 2]")


def test_model_space_mixed_payloads_equal_per_payload_calls():
    rng = np.random.default_rng(4)
    spec = ELM.create(6, 10, 4)
    gen = _elm(1, 3, 5, np.array([[0.0], [1.0], [3.0]]), rng.random((3, 60)), 1e-9)
    for model in (M.ModelSpaceModel(spec, 6, gen), M.AffineModel(spec, 6, rng.random((6, 10)), rng.random((6, 10)))):
        q = rng.uniform(-1, 1, (30, 6))
        p = rng.choice([0.5, 2.0, 4.0], 30)
        mixed = model.predict_torque(q, p)
        for v in (0.5, 2.0, 4.0):
            m = p == v
            np.testing.assert_allclose(mixed[m], model.predict_torque(q[m], v), rtol=1e-12, atol=1e-12)
            h = spec.hidden(q[m]).numpy()
            np.testing.assert_allclose(mixed[m], h @ model.readout(v).T, rtol=1e-12, atol=1e-12)


def test_precision_float32_except_method_ii():
    rng = np.random.default_rng(4)
    x = rng.uniform(-3, 3, (50, 6))
    m = ELM.create(6, 30, seed=1, scaling=InputScaling.from_data(x))
    m.set_readout(rng.standard_normal((6, 30)))
    fixed = M.FixedPayloadModel(m, 0.0).set_precision("float32")
    assert fixed.precision == "float32"
    np.testing.assert_allclose(fixed.predict_torque(x), m.predict(x, precision="float32"))
    spec = ELM.create(6, 50, seed=2, scaling=InputScaling.from_data(x))
    gen = ELM.create(1, 4, seed=3, scaling=InputScaling.from_data(np.array([[0.0], [5.0]])))
    gen.set_readout(rng.standard_normal((6 * 50, 4)))
    assert M.ModelSpaceModel(spec, 6, gen).set_precision("float32").precision == "float64"
    with pytest.raises(ValueError, match="precision"):
        fixed.set_precision("float16")


def test_least_squares_payload_by_hand():
    # a = (1, 2), b = (1, 1), tau = a + 3 b -> p = 3;  b = 0 -> NaN
    a = np.array([[1.0, 2.0], [0.0, 0.0]])
    b = np.array([[1.0, 1.0], [0.0, 0.0]])
    tau = np.array([[4.0, 5.0], [1.0, 1.0]])
    p = M.least_squares_payload(a, b, tau)
    assert p[0] == pytest.approx(3.0) and np.isnan(p[1])
    # not on the line: (tau - a) = (2, 4) -> b.(tau-a)/b.b = 6 / 2 = 3
    assert M.least_squares_payload(a[:1], b[:1], np.array([[3.0, 6.0]]))[0] == pytest.approx(3.0)


def test_nominal_model_is_the_dh_static_torque_and_inverts_it():
    q = uniform_postures(20, seed=2)
    cog = (0.02, -0.01, 0.06)
    m = M.NominalModel(1.5, cog)
    np.testing.assert_allclose(m.predict_torque(q), dh.static_torque(q, 1.5, cog), atol=1e-9)
    np.testing.assert_allclose(m.predict_torque(q, 4.0), dh.static_torque(q, 4.0, cog), atol=1e-9)
    tau = dh.static_torque(q, 3.25, cog)
    np.testing.assert_allclose(m.predict_payload(q, tau), 3.25, atol=1e-9)
    assert m.robot is not None and m.robot["profile"] is None and not m.profile_matters


def test_provenance_joins_the_datasets():
    prov = M.provenance([{"path": "a", "payload_range_kg": [0.0, 1.0], "payload_cogs_m": [[0, 0, 0.05]]},
                         {"path": "b", "payload_range_kg": [3.0, 5.0], "payload_cogs_m": [[0, 0, 0.05], [0.1, 0, 0]]}],
                        {"hash": "h", "arm_hash": "a"}, {"kind": "fixed"})
    assert prov["payload_range_kg"] == [0.0, 5.0]
    assert prov["payload_cogs_m"] == [[0, 0, 0.05], [0.1, 0, 0]]
    _, kinds = _all_kinds()
    model = kinds["lin"]
    model.metadata["provenance"] = prov
    assert model.payload_range_kg == (0.0, 5.0) and model.robot["hash"] == "h"
    model.metadata["provenance"] = {"payload_range_kg": "junk"}
    assert model.payload_range_kg is None and model.robot is None


# ----------------------------------------------------------------------------------------------------
# Mass and CoG: the inertial kinds and shared.payload
# ----------------------------------------------------------------------------------------------------
def test_inertial_affine_is_a_plus_b_theta_with_masses_at_the_default_cog():
    rng = np.random.default_rng(8)
    q = uniform_postures(25, seed=4)
    spec = ELM.create(6, 12, 3, InputScaling.from_data(q))
    w = rng.standard_normal((5, 6, 12))
    model = M.InertialAffineModel(spec, w)
    h = spec.hidden(q).numpy()
    a, b = model.terms(q)
    np.testing.assert_allclose(a, h @ w[0].T, atol=1e-12)
    for k in range(4):
        np.testing.assert_allclose(b[:, :, k], h @ w[k + 1].T, atol=1e-12)
    rows = np.column_stack([rng.uniform(0, 5, 25), rng.uniform(-0.1, 0.1, (25, 3))])
    theta = np.column_stack([rows[:, 0], rows[:, :1] * rows[:, 1:]])     # (m, m c)
    np.testing.assert_allclose(model.predict_torque(q, rows), a + np.einsum("njk,nk->nj", b, theta), atol=1e-10)
    # masses alone: the CoG is the simulator's default (0, 0, 0.05); one row broadcasts
    cog = np.tile(dh.DEFAULT_PAYLOAD_COG_M, (25, 1))
    np.testing.assert_allclose(model.predict_torque(q, 2.0), model.predict_torque(q, np.column_stack([np.full(25, 2.0), cog])))
    np.testing.assert_allclose(model.predict_torque(q, [[2.0, 0.1, 0.0, 0.0]]),
                               model.predict_torque(q, np.tile([2.0, 0.1, 0.0, 0.0], (25, 1))))
    with pytest.raises(M.ModelCallError):
        model.predict_torque(q, np.zeros((25, 3)))
    with pytest.raises(M.ModelCallError):
        model.predict_torque(q)


def test_nominal_terms_are_the_flange_columns_of_the_gravity_regressor():
    q = uniform_postures(30, seed=6)
    nom = M.NominalModel(1.0)
    a, b = M.inertial_terms(nom, q)
    np.testing.assert_allclose(a, dh.static_torque(q, 0.0), atol=1e-9)
    np.testing.assert_allclose(b, dh.gravity_regressor(q)[..., 20:24], atol=1e-9)
    row = np.array([[2.5, 0.04, -0.08, 0.1]])
    np.testing.assert_allclose(nom.predict_torque(q, row), dh.static_torque(q, 2.5, row[0, 1:]), atol=1e-9)
    np.testing.assert_allclose(nom.predict_torque(q, 2.5), dh.static_torque(q, 2.5, dh.DEFAULT_PAYLOAD_COG_M), atol=1e-9)
    ident = M.InertialIdentificationModel(dh.nominal_parameters(0.0))
    np.testing.assert_allclose(ident.predict_torque(q, row), dh.static_torque(q, 2.5, row[0, 1:]), atol=1e-9)
    # one posture determines the mass (the moment along gravity moves no joint: rank 3)
    np.testing.assert_allclose(ident.predict_payload(q, dh.static_torque(q, 2.5, row[0, 1:])), 2.5, atol=1e-9)
    assert np.linalg.matrix_rank(b[0]) == 3
    with pytest.raises(M.ModelCallError, match="affine"):
        M.inertial_terms(_all_kinds()[1]["fixed"], q)


def test_stacked_least_squares_by_hand():
    # Two "postures" of a 6-joint model: the first sees (m, m cx, m cy) on joints 1-3, the second m cz
    # on joint 4 (and m on joint 5): theta = (2, 0.2, -0.1, 0.3) is recovered exactly.
    b1, b2 = np.zeros((6, 4)), np.zeros((6, 4))
    b1[0, 0] = b1[1, 1] = b1[2, 2] = 1.0
    b2[3, 3], b2[4, 0] = 2.0, 1.0
    theta = np.array([2.0, 0.2, -0.1, 0.3])
    a = np.ones((2, 6))
    tau = a + np.stack([b1 @ theta, b2 @ theta])
    est = P.estimate_theta(a, np.stack([b1, b2]), tau, sigma_nm=0.1)
    np.testing.assert_allclose(est.theta, theta, atol=1e-12)
    # J = B^T W^2 B with W = 10: diag(100 + 100, 100, 100, 400); chi2 = 0 -> k = 1, Cov = J^-1
    np.testing.assert_allclose(est.cov, np.diag([1 / 200, 1 / 100, 1 / 100, 1 / 400]), atol=1e-15)
    assert est.dof == 8 and est.inflation == 1.0
    # residuals 0.5 on one joint: chi2 = 0.5^2 * 100 = 25 > dof 8 -> Cov inflated by 25 / 8
    tau2 = tau.copy()
    tau2[1, 5] += 0.5
    assert P.estimate_theta(a, np.stack([b1, b2]), tau2, 0.1).inflation == pytest.approx(25 / 8)
    # the first posture alone cannot see m cz: refused without a prior, the prior's value with one
    with pytest.raises(ValueError, match="rank"):
        P.estimate_theta(a[:1], b1[None], tau[:1])
    one = P.estimate_theta(a[:1], b1[None], tau[:1], 0.1, prior_theta=[0, 0, 0, 0.05], prior_std=[5, 0.5, 0.5, 0.5])
    assert one.theta[3] == pytest.approx(0.05) and one.theta[0] == pytest.approx(2.0, abs=1e-3)
    assert np.sqrt(one.cov[3, 3]) == pytest.approx(0.5) and not np.isfinite(one.condition)
    # mass and CoG by the delta rule: c = (0.1, -0.05, 0.15); var c_x = (c_x / m)^2 var m + var(m cx) / m^2
    m, c, m_std, c_std, _ = est.mass_cog()
    assert m == pytest.approx(2.0)
    np.testing.assert_allclose(c, [0.1, -0.05, 0.15])
    assert m_std == pytest.approx(np.sqrt(1 / 200))
    assert c_std[0] == pytest.approx(np.sqrt((0.1 / 2) ** 2 / 200 + (1 / 100) / 4))


def test_minimax_fit_finds_the_payload_inside_every_tolerance_that_least_squares_misses():
    # Joints 1-3 see the mass alone (tolerances 0.2, 0.2, 1.0 Nm; measured 0, 0, 1.1 Nm over a), joints
    # 4-6 the three moments exactly. Least squares weighted by 1 / tol: m = 1.1 / 51, leaving 1.08 Nm
    # on joint 3, outside its 1.0. The least largest ratio: m / 0.2 = (1.1 - m) / 1 -> m = 0.1833, 0.917.
    b = np.zeros((1, 6, 4))
    b[0, :3, 0] = 1.0
    b[0, 3, 1] = b[0, 4, 2] = b[0, 5, 3] = 1.0
    a = np.zeros((1, 6))
    tau = np.array([[0.0, 0.0, 1.1, 0.02, -0.01, 0.03]])
    tol = np.array([0.2, 0.2, 1.0, 0.1, 0.1, 0.1])
    prior = dict(prior_theta=[0.0, 0.0, 0.0, 0.0], prior_std=[5.0, 0.5, 0.5, 0.5])
    ls = P.estimate_theta(a, b, tau, tol, **prior)
    assert np.abs(ls.residual_nm[0, 2]) > 1.0
    mm = P.minimax_theta(a, b, tau, tol, **prior)
    ratio = np.abs(mm.residual_nm[0]) / tol
    assert ratio.max() == pytest.approx(1.1 / 1.2 * 1.0, abs=5e-3) and ratio.max() <= 1.0
    assert mm.theta[0] == pytest.approx(1.1 / 6, abs=2e-3)
    # the moments, whose residuals are not the largest, are free within their tolerances (there the
    # minimax fit is not unique): the prior's pull keeps them inside, not on the data
    assert np.all(np.abs(mm.theta[1:] - tau[0, 3:]) <= tol[3:])
    np.testing.assert_array_equal(mm.cov, ls.cov)
    # where no payload lies inside every tolerance, the least largest ratio is still over 1
    tau[0, 2] = 2.0
    assert np.max(np.abs(P.minimax_theta(a, b, tau, tol, **prior).residual_nm[0]) / tol) > 1.0


def test_d_optimal_choice_by_hand():
    # candidates: rank 3 (a), the fourth direction alone (b), twice (a) (c): one posture -> c (log det
    # of eps I + B^T B largest), two -> c and b (det 4^3 * 1 beats c + a's 6^3 * eps).
    a = np.zeros((6, 4))
    a[0, 0] = a[1, 1] = a[2, 2] = 1.0
    b = np.zeros((6, 4))
    b[3, 3] = 1.0
    cands = np.stack([a, b, 2 * a])
    assert P.select_postures(cands, 1, scale=np.ones(4)) == [2]
    assert P.select_postures(cands, 2, scale=np.ones(4)) == [2, 1]
    # on the arm: two postures chosen from Table I determine theta (finite condition), one does not
    q = uniform_postures(300, seed=1)
    _, bq = M.inertial_terms(M.NominalModel(), q)
    idx = P.select_postures(bq, 2)
    info = np.einsum("pji,pjk->ik", bq[idx], bq[idx])
    assert P.condition_number(info) < 1e3
    assert not np.isfinite(P.condition_number(bq[0].T @ bq[0]))


def test_rows_and_theta_round_trip():
    rows = np.array([[2.0, 0.1, -0.2, 0.05], [0.0, 0.3, 0.3, 0.3]])
    th = P.theta_from_rows(rows)
    np.testing.assert_allclose(th, [[2.0, 0.2, -0.4, 0.1], [0.0, 0.0, 0.0, 0.0]])
    back = P.rows_from_theta(th, default_cog_m=(0, 0, 0.05))
    np.testing.assert_allclose(back, [[2.0, 0.1, -0.2, 0.05], [0.0, 0.0, 0.0, 0.05]])
