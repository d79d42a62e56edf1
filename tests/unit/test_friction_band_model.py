"""The friction band as a model (kind friction_band) and the inertial model's cross-validation."""
import json

import numpy as np
import pytest

from lab.fixtures import INERTIAL_CONDITION_ROWS as CONDITIONS, condition_rows, make_synthetic_dataset
from lab.trainer.band import train_friction_band
from lab.trainer.config import ELMConfig, InertialCVConfig
from lab.trainer.inertial_cv import cv_inertial_affine
from lab.trainer.main import main
from shared.models import FrictionBandModel, load_artifact, load_artifact_bytes, artifact_bytes
from shared.workspace import uniform_postures


def _band_rows(n, seed):
    """Half-widths that depend on the posture on J2 (gravity: cos^2 q2) and on the payload on J3,
    constant on the others, plus measurement noise."""
    q = uniform_postures(n, seed=seed)
    rng = np.random.default_rng(seed)
    p = rng.uniform(0.0, 5.0, n)
    band = np.tile([4.0, 0.0, 0.0, 0.13, 0.11, 0.12], (n, 1))
    band[:, 1] = 1.0 + 3.0 * np.cos(q[:, 1]) ** 2
    band[:, 2] = 2.0 + 0.6 * p
    return q, p, band + 0.01 * rng.standard_normal(band.shape)


def test_band_learned_where_it_varies_and_constant_where_it_does_not():
    q, p, band = _band_rows(3000, seed=1)
    m = train_friction_band(q, p, band, ELMConfig(200, 1e-6))
    assert m.learned.tolist() == [False, True, True, False, False, False]
    np.testing.assert_allclose(m.constant_nm[[0, 3, 4, 5]], [4.0, 0.13, 0.11, 0.12], atol=0.01)
    qt, pt, bt = _band_rows(500, seed=2)
    pred = m.predict_band(qt, pt)
    assert pred.shape == (500, 6) and (pred >= 0).all()
    rms = np.sqrt(np.mean((pred - bt) ** 2, axis=0))
    assert rms[1] < 0.1 and rms[2] < 0.1         # the learned joints follow q and payload
    assert (rms[[0, 3, 4, 5]] < 0.03).all()
    held = m.metadata["heldout_rms_nm"]
    assert held["learned"][1] < 0.1 * held["constant"][1]
    # a scalar payload broadcasts; the artifact round trip predicts the same
    npz, js = artifact_bytes(m)
    back = load_artifact_bytes(npz, js)
    assert isinstance(back, FrictionBandModel) and back.learned.tolist() == m.learned.tolist()
    np.testing.assert_allclose(back.predict_band(qt[:5], 2.0), m.predict_band(qt[:5], 2.0))
    assert not back.predicts_torque and not back.predicts_payload


def test_band_refuses_one_sided_rows():
    q, p, band = _band_rows(100, seed=3)
    band[5, 2] = np.nan
    with pytest.raises(ValueError, match="two-sided"):
        train_friction_band(q, p, band, ELMConfig(20, 1e-4))


def test_cli_trains_the_band_from_a_two_sided_dataset_and_refuses_a_one_sided_one(tmp_path, capsys):
    q, p, band = _band_rows(1200, seed=4)
    two, one = tmp_path / "two", tmp_path / "one"
    make_synthetic_dataset(two, q, p, 0.0, seed=0, band_nm=band)
    make_synthetic_dataset(one, q, p, 0.0, seed=0)
    stem = tmp_path / "band"
    assert main(["train", "--kind", "friction_band", "--data", str(two), "--out", str(stem), "--hidden", "150",
                 "--ridge-lambda", "1e-6", "--eval", str(two)]) == 0
    meta = json.loads(stem.with_suffix(".json").read_text())
    assert meta["kind"] == "friction_band" and meta["learned"][1] and not meta["learned"][0]
    assert meta["provenance"]["datasets"][0]["rows"] > 0
    assert max(meta["metrics"]["band_rmse_per_joint_nm"]) < 0.2
    m = load_artifact(stem)
    assert m.predict_band(q[:3], p[:3]).shape == (3, 6)
    with pytest.raises(SystemExit, match="one-sided"):
        main(["train", "--kind", "friction_band", "--data", str(one), "--out", str(tmp_path / "b1")])
    capsys.readouterr()


def _conditions(n, noise_nm=0.0, seed=40):
    return condition_rows(n, seed, noise_nm)


def test_inertial_cv_prefers_the_model_that_estimates_payloads_better():
    """More hidden units and more postures per condition estimate payloads better on smooth,
    lightly noisy torques; the CV's cells and its choice say so in kg and m."""
    q, rows, tau = _conditions(600, noise_nm=0.01)
    cfg = InertialCVConfig(hidden_sizes=(10, 150), lambdas=(1e-8, 1e-2), sizes=(60, 0), n_folds=3)
    res = cv_inertial_affine(q, rows, tau, cfg)
    mass = np.asarray(res["mass_rms_kg"])          # (sizes, R, lambda)
    assert mass.shape == (2, 2, 2)
    assert mass[1, 1, 0] < 0.5 * mass[1, 0, 0]     # R 150 beats R 10
    assert mass[1, 1, 0] < mass[0, 1, 0]           # all 400 training postures beat 60
    best = res["best"][1]
    assert (best["R"], best["lambda"]) == (150, 1e-8) and best["train_rows_per_condition"] == [400] * 5
    assert best["mass_rms_kg"] < 0.4 and best["cog_rms_m"] < 0.06   # from 4 random postures each
    small = res["best"][0]
    assert small["train_rows_per_condition"] == [60] * 5
    assert max(best["torque_rms_nm"]) < 0.5 * max(small["torque_rms_nm"])


def test_cli_cv_inertial(tmp_path, capsys):
    dirs = []
    for i, c in enumerate(CONDITIONS):
        d = tmp_path / f"c{i}"
        make_synthetic_dataset(d, uniform_postures(300, seed=60 + i), c[0], 0.01, seed=i, cog_m=c[1:])
        dirs.append(str(d))
    out = tmp_path / "cv.json"
    assert main(["cv", "--target", "inertial", "--data", *dirs, "--hidden-sizes", "20,80", "--lambdas", "1e-8",
                 "--folds", "2", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["method"] == "inertial_affine" and len(res["datasets"]) == 5
    assert res["best"][0]["R"] in (20, 80) and np.isfinite(res["best"][0]["mass_rms_kg"])
    capsys.readouterr()
