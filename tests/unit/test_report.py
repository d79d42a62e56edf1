"""lab.trainer.report: the multi-profile report's tables on tiny SYNTHETIC datasets, the unsettled-row policy
and the sag-side bias."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from lab.fixtures import ideal_robot, make_synthetic_dataset
from lab.trainer.config import CurveConfig, CVConfig, ELMConfig
from lab.trainer.report.config import PRESETS, ReportConfig
from lab.trainer.report.datasets import has_friction, keep_unsettled, load_split, profile_name, sag_bias
from lab.trainer.report.discussion import _two_sided, _two_sided_bias_text
from lab.trainer.report.figures import FIGURES
from lab.trainer.report.generate import generate
from lab.trainer.report.synthetic import make_synthetic_presets
from lab.trainer.report.tables import fmt
from shared import dataset as ds
from shared.workspace import uniform_postures

SMALL = ELMConfig(40, 1e-6)
CFG = ReportConfig(
    table_ii_repeats=2, table_ii_train_samples=200, cv_sample_sizes=(100, 200), select="cv",
    cv=CVConfig(hidden_sizes=(10, 40), lambdas=(1e-6, 1e-3)), generalist_hidden_sizes=(2, 5),
    curve=CurveConfig((50, 100), 1, SMALL, SMALL, SMALL, ELMConfig(5, 1e-9), SMALL),
    band_postures=4, band_repeats=3)
NOISE_NM = {"ideal": 0.01, "ur5": 1.0}     # per-joint Gaussian noise std of each profile's stand-ins
# A friction band for ur5 only (injected: no simulator in a unit test)
FAKE_BAND = {"postures": 4, "repeats": 3, "payload_kg": 0.0, "approach_speed_radps": 0.05, "settled_fraction": 0.9,
             "wall_s": 1.0, "band_width_median_nm": [6.0, 7.0, 5.0, 1.0, 0.5, 0.1],
             "band_width_p90_nm": [9.0] * 6, "band_std_rms_nm": [2.0, 2.0, 2.0, 0.5, 0.25, 0.05],
             "noise_width_median_nm": [0.3] * 6, "centre_minus_static_mean_nm": [0.0, -2.5, -2.0, 0, 0, 0]}


FRICTION_ROBOT = {**ideal_robot(), "profile": {**ideal_robot()["profile"], "name": "ur5", "stiction_nm": [6.0] * 6}}


@pytest.fixture(scope="module")
def two_profiles(tmp_path_factory):
    """The report of two profiles' SYNTHETIC stand-ins (3^6 postures per set), one noisier."""
    root = tmp_path_factory.mktemp("rep")
    for prof, noise in NOISE_NM.items():
        make_synthetic_presets(root / "data" / prof, noise_std_nm=noise, seed=1, values_per_joint=3)
    for d in (root / "data" / "ur5").iterdir():      # the noisy stand-in says it has joint friction
        m = ds.read_manifest(d)
        ds.write_manifest(d, config=m["config"], seed=m["seed"], extra={"robot": FRICTION_ROBOT})
    out = root / "docs" / "results.md"
    calls = []

    def band_fn(profile, postures, repeats):
        calls.append((profile, postures, repeats))
        return FAKE_BAND if profile == "ur5" else None
    res = generate(root / "data", out, CFG, progress=lambda s: None, profiles=list(NOISE_NM), band_fn=band_fn)
    return root, out.read_text(), res, calls


def test_two_profiles_side_by_side(two_profiles):
    root, text, res, calls = two_profiles
    assert set(res["profiles"]) == {"ideal", "ur5"}
    assert calls == [("ideal", 4, 3), ("ur5", 4, 3)]
    assert "python -m lab.trainer report --profiles ideal,ur5" in text and "SYNTHETIC DATA" in text
    for fig in FIGURES:       # one figure per profile, each linked from the markdown
        for prof in NOISE_NM:
            assert (root / "docs" / "figures" / f"{fig}_{prof}.png").stat().st_size > 1000
            assert f"figures/{fig}_{prof}.png" in text
    for n in PRESETS:         # every dataset row once per profile: datasets + noise-floor tables
        for prof in NOISE_NM:
            assert text.count(f"| {n} | {prof} | ") >= 2, (n, prof)
    # Table II: per joint a paper row and one row per profile, in both posture sources
    assert text.count("| 2 | paper | 0.06367 (0.1273) |") == 2
    lines = text.splitlines()
    assert sum(line.startswith("| 2 | ur5 | ") for line in lines) == 2
    assert sum(line.startswith("| 2 | ideal | ") for line in lines) == 2
    assert "## Discussion" in text and "## Fig 9" in text
    # the friction profile gets the friction discussion and keeps its unsettled rows; the other not
    assert "What changes on ur5: the friction band" in text and "What changes on ideal" not in text
    assert "ideal: no friction, exact torques" in text
    assert res["profiles"]["ur5"]["unsettled_kept"] and not res["profiles"]["ideal"]["unsettled_kept"]


def test_noise_floor_is_the_noise_variance(two_profiles):
    """tau = tau_static + N(0, s^2): the floor E[(tau - tau_static)^2] is s^2 per joint (ur5 stand-in
    s = 1 Nm: 1 Nm^2, ideal s = 0.01 Nm: 1e-4 Nm^2); 3^6 = 729 rows, about half in the test split:
    chi^2 with ~360 dof, 3 sigma = 3 x sqrt(2/360) = 22 %."""
    res = two_profiles[2]
    for prof, s in NOISE_NM.items():
        floor = np.array(res["profiles"][prof]["noise_floor"]["uniform_0kg"])
        assert np.allclose(floor, s ** 2, rtol=0.25), (prof, floor)


def test_band_table_and_band_columns(two_profiles):
    """With a band the noise-floor section gets its table and Table II the ours / band^2 column, for
    that profile only."""
    text, res = two_profiles[1], two_profiles[2]
    assert res["profiles"]["ideal"]["friction_band"] is None and res["profiles"]["ur5"]["friction_band"] == FAKE_BAND
    assert "| ur5 | band width, median | 6 | 7 | 5 | 1 | 0.5 | 0.1 |" in text
    assert "| ur5 | band std^2 [Nm^2] | 4 | 4 | 4 | 0.25 | 0.0625 | 0.0025 |" in text    # 2^2, 0.5^2, ...
    assert "ur5: / band^2" in text and "ideal: / band^2" not in text
    # the 0 kg joint 2 row of the grid table: ideal's 3 cells, then ur5's ours, / paper, / floor, / band^2
    ours = res["profiles"]["ur5"]["table_ii"]["grid"]["0.0"]["mean"][1]
    row = next(line for line in text.splitlines() if line.startswith("| 0 kg | 2 | "))
    assert row.split(" | ")[-1].rstrip(" |") == fmt(ours / 4.0, 3)           # ours / 2^2


def _with_unsettled(src, dst, unsettled_ids, robot):
    """Copy of a synthetic dataset with the given rows flagged unsettled and another robot entry."""
    data = ds.read_dataset(src)
    data["settled"] = ~np.isin(data["posture_id"], unsettled_ids)
    shutil.rmtree(dst, ignore_errors=True)
    ds.ShardWriter(dst, "synthetic").write({k: v for k, v in data.items()})
    ds.write_manifest(dst, config=ds.read_manifest(src)["config"], seed=0, extra={"robot": robot})
    return data


def test_unsettled_policy(tmp_path):
    frictionless, friction = ideal_robot(), FRICTION_ROBOT
    assert not has_friction({"robot": frictionless}) and has_friction({"robot": friction})
    assert keep_unsettled("auto", {"robot": friction}) and not keep_unsettled("auto", {"robot": frictionless})
    assert keep_unsettled("keep", {"robot": frictionless}) and not keep_unsettled("drop", {"robot": friction})
    with pytest.raises(ValueError):
        ReportConfig(unsettled="sometimes")

    q = uniform_postures(100, seed=3)
    make_synthetic_dataset(tmp_path / "src", q, 1.0, 0.5, seed=4)
    data = _with_unsettled(tmp_path / "src", tmp_path / "d", np.arange(10), friction)
    dev = ds.get_tau(data) - ds.get_tau_static(data)
    drop, keep = load_split(tmp_path / "d", False), load_split(tmp_path / "d", True)
    assert drop["n_rows"] == keep["n_rows"] == 100 and drop["n_unsettled"] == 10
    assert drop["n_used"] == 90 and keep["n_used"] == 100
    assert len(keep["train"][0]) + len(keep["test"][0]) == 100
    np.testing.assert_allclose(keep["dev_rms_unsettled"], np.sqrt((dev[:10] ** 2).mean(axis=0)))
    np.testing.assert_allclose(keep["dev_rms_settled"], np.sqrt((dev[10:] ** 2).mean(axis=0)))
    assert profile_name(ds.read_manifest(tmp_path / "d")) == "ur5"


def test_sag_bias_by_hand():
    """Two rows: static (+10, -10) Nm, recorded (+8, -7): (8 - 10) x +1 = -2, (-7 + 10) x -1 = -3,
    per joint; a row of static torque 0 contributes 0 (sign 0)."""
    ts = np.array([[10.0, -10.0], [0.0, 0.0]])
    tau = np.array([[8.0, -7.0], [5.0, 5.0]])
    np.testing.assert_allclose(sag_bias(tau, ts), [-1.0, -1.5])     # (-2 + 0) / 2, (-3 + 0) / 2


def test_two_sided_rows_at_the_band_centre_are_said_to_sit_there():
    # Rows exactly at what the ur5 sensing reports of the static torque (the band's centre): the
    # bias against the static torque is the sensing's gain error and offset, 0 from the centre.
    from types import SimpleNamespace

    from lab.datacheck import sensed_static
    from lab.fixtures import robot_of
    from shared.ur5 import dh
    q = uniform_postures(200, seed=5)
    static = dh.static_torque(q, 0.0)
    robot = robot_of("ur5")
    tau = sensed_static(robot, static)
    r = SimpleNamespace(manifests={"uniform_0kg": {"config": {"sides": 2}, "robot": robot}},
                        sets={"uniform_0kg": {"all": (q, tau, np.zeros(len(q)), static)}})
    assert _two_sided(r)
    bias = sag_bias(tau, static)
    assert bias[1] > 0.1                       # J2: 0.92 % gain error x |tau|
    text = _two_sided_bias_text(r, bias)
    assert "sit 0 / 0 / 0 / 0 Nm from the band's centre" in text, text
    assert not _two_sided(SimpleNamespace(manifests={"uniform_0kg": {"config": {"sides": 1}}}))
