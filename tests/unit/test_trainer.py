"""services.trainer: fast CV == reference CV, Method II, baselines, end to end, CLI."""
import json

import numpy as np
import pytest

from lab.fixtures import INERTIAL_CONDITION_ROWS as CONDITIONS, condition_rows, make_synthetic_dataset
from shared import dataset as ds
from shared.models import load_artifact
from shared.ur5.dh import static_torque
from shared.workspace import uniform_postures
from lab.trainer.baselines import GravityIdentification, nominal_payload, nominal_torque
from lab.trainer.config import TRAINING_PAYLOADS_KG, CurveConfig, CVConfig, ELMConfig
from lab.trainer.curves import PAYLOAD_METHODS, EvalSet, training_curves
from lab.trainer.cv import cv_fast, cv_reference, nested_cholesky
from lab.trainer.fit import mse_per_output, noise_floor, train_fixed
from lab.trainer.inertial import train_inertial_affine, train_inertial_identification, train_inertial_input_extension
from lab.trainer.model_space import fit_specialists, train_model_space, train_model_space_pair
from lab.trainer.main import main


@pytest.fixture(scope="module")
def torque_data():
    q = uniform_postures(700, seed=5)
    rng = np.random.default_rng(0)
    return q, static_torque(q, 1.0) + 0.05 * rng.standard_normal((700, 6))


def test_fast_cv_equals_reference(torque_data):
    q, tau = torque_data
    cfg = CVConfig(hidden_sizes=(10, 40, 120, 300), lambdas=(1e-9, 1e-6, 1e-3, 1e-1, 10.0), n_folds=5)
    fast, ref = cv_fast(q, tau, cfg), cv_reference(q, tau, cfg)
    assert fast.best == ref.best
    np.testing.assert_allclose(fast.mse, ref.mse, rtol=1e-6)
    np.testing.assert_allclose(fast.euclid, ref.euclid, rtol=1e-6)
    assert fast.mse.shape == (4, 5, 6)


def test_fast_cv_fallback_path_agrees(torque_data):
    """Force pivot failures (lambda = 0 on a Gram with more units than rows): eigh fallback."""
    q, tau = torque_data
    cfg = CVConfig(hidden_sizes=(20, 150), lambdas=(0.0, 1e-2), n_folds=3, weight_scale=0.05,
                        bias_scale=0.05)
    fast, ref = cv_fast(q[:120], tau[:120], cfg), cv_reference(q[:120], tau[:120], cfg)
    assert fast.fallbacks > 0
    np.testing.assert_allclose(fast.mse[:, 1], ref.mse[:, 1], rtol=1e-6)
    assert np.all(np.isfinite(fast.mse))


def test_nested_cholesky_reports_failing_pivot():
    a = np.diag([4.0, 1.0, -1.0, 2.0])
    assert nested_cholesky(a.copy(), block=2) == 2
    rng = np.random.default_rng(0)
    m = rng.standard_normal((600, 600))
    g = m @ m.T + 600 * np.eye(600)
    lo = g.copy()
    assert nested_cholesky(lo, block=256) == 600
    np.testing.assert_allclose(np.tril(lo), np.linalg.cholesky(g), rtol=1e-9, atol=1e-9)


def _per_payload(seed=0, n=400, noise=0.0, payloads=TRAINING_PAYLOADS_KG):
    out = {}
    for i, p in enumerate(payloads):
        q = uniform_postures(n, seed=seed + i)
        out[p] = (q, static_torque(q, p) + noise * np.random.default_rng(i).standard_normal((n, 6)))
    return out


def test_method_ii_reproduces_specialists_at_training_payloads():
    data = _per_payload(n=300, noise=0.01)
    q = np.concatenate([v[0] for v in data.values()])
    tau = np.concatenate([v[1] for v in data.values()])
    p = np.concatenate([np.full(300, k) for k in data])
    spec = ELMConfig(100, 1e-5)
    m2, lin = train_model_space_pair(q, p, tau, spec, ELMConfig(20, 1e-9))
    hidden, readouts = fit_specialists({k: v[0] for k, v in data.items()},
                                            {k: v[1] for k, v in data.items()}, spec)
    qt = uniform_postures(200, seed=99)
    for k in data:
        w = readouts[k]
        # the generalist (R_G = 20 >= 4 payloads, lambda = 1e-9) interpolates the specialist readouts
        assert np.abs(m2.readout(k) - w).max() <= 1e-3 * np.abs(w).max()
        spec_pred = hidden.hidden(qt).numpy() @ w.T
        assert np.abs(m2.predict_torque(qt, k) - spec_pred).max() <= 1e-3 * np.abs(spec_pred).max()
    # baseline (b) is the least-squares line through the same readouts: residuals sum to zero and
    # are orthogonal to the payload
    resid = np.stack([readouts[k] - lin.readout(k) for k in data])
    scale = np.abs(resid).max() + 1e-30
    np.testing.assert_allclose(resid.sum(axis=0) / scale, 0.0, atol=1e-8)
    np.testing.assert_allclose(np.tensordot(np.array(list(data)), resid, 1) / scale, 0.0, atol=1e-7)


def test_gravity_identification_exact_on_noise_free_data():
    data = _per_payload(n=60)
    q = np.concatenate([v[0] for v in data.values()])
    tau = np.concatenate([v[1] for v in data.values()])
    p = np.concatenate([np.full(60, k) for k in data])
    ident = GravityIdentification.fit(q, tau, p)
    qt = uniform_postures(100, seed=50)
    np.testing.assert_allclose(ident.predict_torque(qt, 7.5), static_torque(qt, 7.5), atol=1e-8)
    np.testing.assert_allclose(ident.predict_payload(qt, static_torque(qt, 7.5)), 7.5, atol=1e-6)
    np.testing.assert_allclose(nominal_torque(qt, 2.0), static_torque(qt, 2.0))
    np.testing.assert_allclose(nominal_payload(qt, static_torque(qt, 4.0)), 4.0, atol=1e-9)


def test_end_to_end_dataset_to_model_below_noise_floor_bound(tmp_path):
    noise = 0.4
    make_synthetic_dataset(tmp_path / "d", uniform_postures(5000, seed=3), 1.0, noise, seed=2)
    data = ds.read_dataset(tmp_path / "d")
    tr, te = ds.select(data, data["split"] == "train"), ds.select(data, data["split"] == "test")
    floor = noise_floor(ds.get_tau(te), ds.get_tau_static(te))
    np.testing.assert_allclose(floor, noise ** 2, rtol=0.1)
    cfg = ELMConfig(600, 1e-6)
    model = train_fixed(ds.get_q(tr), ds.get_tau(tr), 1.0, cfg,
                             {"dataset_manifest_hash": ds.manifest_hash(tmp_path / "d")})
    mse = mse_per_output(model.predict_torque(ds.get_q(te)), ds.get_tau(te))
    # Bound: noise floor + estimation variance (about R / N_train of the floor) + a small model error:
    # within 2x the floor on every joint.
    assert np.all(mse <= 2.0 * floor), (mse, floor)


def test_cli_train_cv_and_artifact(tmp_path, capsys):
    d = tmp_path / "fixed"
    make_synthetic_dataset(d, uniform_postures(800, seed=1), 3.0, 0.05, seed=1)
    stem = tmp_path / "models" / "fixed_3kg"
    assert main(["train", "--kind", "fixed", "--data", str(d), "--out", str(stem), "--hidden", "80",
                 "--eval", str(d)]) == 0
    meta = json.loads(stem.with_suffix(".json").read_text())
    assert meta["kind"] == "fixed" and meta["R"] == 80 and meta["payload_kg"] == 3.0
    (source,) = meta["provenance"]["datasets"]
    assert source["path"] == str(d) and source["content_hash"] == ds.content_hash(ds.select(
        ds.read_dataset(d), ds.read_dataset(d)["settled"]))
    assert meta["provenance"]["payload_range_kg"] == [3.0, 3.0]
    assert meta["provenance"]["robot"] == ds.read_manifest(d)["robot"]
    assert meta["provenance"]["training"]["R"] == 80
    assert len(meta["metrics"]["test_mse_per_joint_nm2"]) == 6
    m = load_artifact(stem)
    assert m.predict_torque(uniform_postures(5, seed=9)).shape == (5, 6)
    out = tmp_path / "cv.json"
    assert main(["cv", "--data", str(d), "--hidden-sizes", "20,60", "--lambdas", "1e-6,1e-2",
                 "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["best"]["R"] in (20, 60) and np.array(res["mse"]).shape == (2, 2, 6)
    # the affine model from two payloads; evaluated on a third, it also reports its payload RMSE
    d0, d5 = tmp_path / "p0", tmp_path / "p5"
    make_synthetic_dataset(d0, uniform_postures(2000, seed=2), 0.0, 0.0, seed=2)
    make_synthetic_dataset(d5, uniform_postures(2000, seed=3), 5.0, 0.0, seed=3)
    lin = tmp_path / "models" / "lin"
    assert main(["train", "--kind", "model_space_linear", "--data", str(d0), str(d5), "--out", str(lin),
                 "--hidden", "600", "--ridge-lambda", "1e-9", "--eval", str(d)]) == 0
    meta = json.loads(lin.with_suffix(".json").read_text())
    assert meta["kind"] == "model_space_linear" and meta["metrics"]["payload_rmse_kg"] < 0.3, meta["metrics"]
    capsys.readouterr()


def test_config_validation():
    with pytest.raises(ValueError, match="n_hidden"):
        ELMConfig(0)
    with pytest.raises(ValueError, match="ridge_lambda"):
        ELMConfig(10, -1.0)
    with pytest.raises(ValueError, match="n_folds"):
        CVConfig(n_folds=1)
    with pytest.raises(ValueError, match="n_trials"):
        CurveConfig(n_trials=0)


def test_training_curves_small():
    data = _per_payload(n=150, noise=0.02)
    evals = []
    for name, lo, hi in (("in", 0.0, 5.0), ("out", 5.0, 10.0)):
        q = uniform_postures(200, seed=hash(name) % 1000)
        p = np.random.default_rng(1).uniform(lo, hi, 200)
        evals.append(EvalSet(name, q, static_torque(q, p), p))
    cfg = CurveConfig((50, 150), 2, ELMConfig(60, 1e-5), ELMConfig(60, 1e-4),
                           ELMConfig(60, 1e-5), ELMConfig(20, 1e-9))
    res = training_curves(data, evals, cfg)
    assert res.torque_mse["method_II"]["in"].shape == (2, 2, 6)
    assert np.all(np.isfinite(res.torque_mse["method_I"]["out"]))
    # the exact model class (baseline c) is near-perfect on noise-level data
    assert res.torque_mse["ls_identification"]["in"][-1].mean() < 0.01
    assert set(res.payload_mse) == set(PAYLOAD_METHODS)
    assert np.all(np.isfinite(res.payload_mse["affine_inversion"]["out"]))
    json.dumps(res.to_json())


def test_affine_inversion_recovers_payload_and_extrapolates():
    """Noise-free static torques at 0 and 3 kg train the affine model (baseline b); tau is affine in the
    payload, so inverting the learned model recovers payloads inside and far outside 0..3 kg."""
    data = _per_payload(n=1500)
    q = np.concatenate([data[p][0] for p in (0.0, 3.0)])
    tau = np.concatenate([data[p][1] for p in (0.0, 3.0)])
    p = np.repeat([0.0, 3.0], 1500)
    lin = train_model_space(q, p, tau, ELMConfig(300, 1e-9), linear=True)
    qt = uniform_postures(300, seed=77)
    for true_kg in (0.5, 2.0, 8.0):
        est = lin.predict_payload(qt, static_torque(qt, true_kg))
        assert abs(np.median(est) - true_kg) < 0.05 * max(true_kg, 1.0), (true_kg, np.median(est))


def test_report_end_to_end_on_small_synthetic_presets(tmp_path):
    """The report command on SYNTHETIC stand-ins of the ten presets (3^6 postures each, tiny grids)."""
    from lab.trainer.report.config import ReportConfig
    from lab.trainer.report.generate import generate
    from lab.trainer.report.synthetic import make_synthetic_presets
    make_synthetic_presets(tmp_path / "data", noise_std_nm=0.01, seed=1, values_per_joint=3)
    small = ELMConfig(40, 1e-6)
    cfg = ReportConfig(
        table_ii_repeats=2, table_ii_train_samples=200, cv_sample_sizes=(100, 200),
        cv=CVConfig(hidden_sizes=(10, 40), lambdas=(1e-6, 1e-3)),
        curve=CurveConfig((50, 100), 1, small, small, small, ELMConfig(5, 1e-9)))
    res = generate(tmp_path / "data", tmp_path / "docs" / "results.md", cfg, progress=lambda s: None)
    text = (tmp_path / "docs" / "results.md").read_text()
    assert "SYNTHETIC DATA" in text and "uniform postures" in text
    for fig in ("fig4_cv_fixed_0kg", "fig6_cv_parameterised", "fig7_cv_model_space",
                "fig8_payload_prediction", "fig9_parameterised_torque"):
        assert (tmp_path / "docs" / "figures" / f"{fig}.png").stat().st_size > 1000
    assert set(res["torque_goals_met"]) == {"grid", "uniform"}
    by = res["payload_rmse_kg_by_method"]
    # 0.01 Nm noise on nominal torques: the exact model class identifies the payload to ~0.01 kg
    assert by["ls_identification"]["random_0_5kg"] < 0.05, by


# ----------------------------------------------------------------------------------------------------
# Mass and CoG
# ----------------------------------------------------------------------------------------------------
def _conditions(n=300, seed=20, conditions=CONDITIONS):
    return condition_rows(n, seed, conditions=conditions)


def test_inertial_affine_interpolates_the_condition_specialists():
    """Five affinely independent conditions: W(theta) = W_0 + sum theta_k W_k passes through every
    condition's own ridge readout (5 unknown blocks, 5 readouts), and the Kronecker fit of the same
    rows agrees (the same function class; ridge aside)."""
    q, rows, tau = _conditions()
    cfg = ELMConfig(60, 1e-8)
    m = train_inertial_affine(q, rows, tau, cfg, method="conditions")
    assert m.metadata["theta_design"]["rank"] == 5 and m.metadata["method"] == "conditions"
    group = np.repeat(np.arange(5), 300)      # rows of condition i
    hidden, readouts = fit_specialists({i: q[group == i] for i in range(5)},
                                            {i: tau[group == i] for i in range(5)}, cfg)
    qt = uniform_postures(50, seed=70)
    h = hidden.hidden(qt).numpy()
    for i, c in enumerate(CONDITIONS):
        np.testing.assert_allclose(m.predict_torque(qt, np.array([c])), h @ readouts[i].T, atol=1e-8)
    k = train_inertial_affine(q, rows, tau, cfg, method="kronecker")
    row = np.array([[2.5, 0.05, -0.05, 0.08]])
    pk, pc = k.predict_torque(qt, row), m.predict_torque(qt, row)
    assert np.sqrt(np.mean((pk - pc) ** 2)) < 0.1 * np.sqrt(np.mean(pc ** 2))
    assert len(m.metadata["residual_rms_nm"]) == 6


def test_inertial_affine_refuses_payloads_on_the_flange_axis_only():
    q, rows, tau = _conditions(n=50, conditions=CONDITIONS[:2] + ((3.0, 0.0, 0.0, 0.05),))
    with pytest.raises(ValueError, match="directions"):
        train_inertial_affine(q, rows, tau, ELMConfig(20, 1e-8))


def test_inertial_identification_is_exact_and_estimates_mass_and_cog():
    q, rows, tau = _conditions(n=40)
    ident = train_inertial_identification(q, rows, tau)
    qt = uniform_postures(100, seed=51)
    true = np.array([[3.2, -0.06, 0.04, 0.12]])
    np.testing.assert_allclose(ident.predict_torque(qt, true), static_torque(qt, 3.2, true[0, 1:]), atol=1e-8)
    from shared.payload import estimate_theta, select_postures
    a, b = ident.terms(qt)
    idx = select_postures(b, 3)
    est = estimate_theta(a[idx], b[idx], static_torque(qt[idx], 3.2, true[0, 1:]))
    m, c, *_ = est.mass_cog()
    assert m == pytest.approx(3.2, abs=1e-8)
    np.testing.assert_allclose(c, true[0, 1:], atol=1e-8)
    ext = train_inertial_input_extension(q, rows, tau, ELMConfig(80, 1e-6))
    assert ext.kind == "input_extension_inertial" and ext.predict_torque(qt, true).shape == (100, 6)


def test_cli_trains_the_inertial_kinds_from_condition_datasets(tmp_path, capsys):
    dirs = []
    for i, c in enumerate(CONDITIONS):
        d = tmp_path / f"c{i}"
        make_synthetic_dataset(d, uniform_postures(300, seed=30 + i), c[0], 0.0, seed=i, cog_m=c[1:])
        dirs.append(str(d))
    for kind in ("inertial_affine", "input_extension_inertial", "inertial_identification"):
        stem = tmp_path / "models" / kind
        assert main(["train", "--kind", kind, "--data", *dirs, "--out", str(stem), "--hidden", "60",
                     "--ridge-lambda", "1e-8", "--eval", dirs[2]]) == 0
        meta = json.loads(stem.with_suffix(".json").read_text())
        assert meta["kind"] == kind and meta["theta_design"]["rank"] == 5
        assert meta["provenance"]["payload_range_kg"] == [0.0, 5.0]
        assert [0.1, 0.0, 0.05] in meta["provenance"]["payload_cogs_m"]
        assert len(meta["metrics"]["test_mse_per_joint_nm2"]) == 6
        m = load_artifact(stem)
        assert m.predict_torque(uniform_postures(4, seed=9), np.array([[1.0, 0.0, 0.1, 0.0]])).shape == (4, 6)
    capsys.readouterr()
