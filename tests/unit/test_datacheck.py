"""`ahl-data check`: tau_static against the measurement, unreadable shards and their repair."""
import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lab.datacheck import TAU_STATIC_TOL_NM, check, main, profile_allowance
from lab.fixtures import make_synthetic_dataset
from shared import dataset as ds
from shared.workspace import uniform_postures


@pytest.fixture
def dataset(tmp_path):
    d = tmp_path / "ds"
    make_synthetic_dataset(d, uniform_postures(60, seed=2), 0.0, 0.0, seed=1, shard_rows=20)
    return d


def _rewrite(path, fn):
    """Apply fn(table columns dict) to every shard of a dataset, in place."""
    for p in ds.shard_paths(path):
        t = pq.read_table(p).to_pydict()
        fn(t)
        pq.write_table(pa.Table.from_pydict(t, schema=pq.read_schema(p)), p)


def test_a_clean_dataset_passes(dataset):
    r = check(dataset)
    assert r["ok"], r["problems"]
    assert r["rows"] == 60 and r["tau_static_off_rows"] == 0 and r["unreadable_shards"] == []


def test_rogue_static_torques_fail_the_check(dataset, capsys):
    # A rogue static-torque replier: every tau_static 1234.5 Nm (the attack), on settled rows.
    _rewrite(dataset, lambda t: t.update({c: [1234.5] * len(t[c]) for c in ds.TAU_STATIC_COLUMNS}))
    r = check(dataset)
    assert not r["ok"] and r["tau_static_off_rows"] == 60
    assert any("tau_static off their measured tau" in p and "1234.5000" in p for p in r["problems"])
    with pytest.raises(SystemExit) as e:
        main(["check", str(dataset)])
    assert e.value.code == 1 and "PROBLEMS" in capsys.readouterr().out


def test_the_tolerance_is_an_option_and_unsettled_rows_do_not_count(dataset):
    # measured 0.08 Nm off on joint 2 of five rows: beyond the 0.05 Nm default, within 0.1 Nm.
    def shift(t):
        t["tau2"] = [v + (0.08 if i < 5 else 0.0) for i, v in enumerate(t["tau2"])]
    _rewrite(dataset, shift)
    assert TAU_STATIC_TOL_NM == 0.05
    assert check(dataset)["tau_static_off_rows"] == 15          # 5 rows in each of the 3 shards
    assert check(dataset, tau_static_tol_nm=0.1)["ok"]
    _rewrite(dataset, lambda t: t.update(settled=[False] * len(t["settled"])))
    assert check(dataset)["tau_static_off_rows"] == 0            # no equilibrium claimed: nothing to compare


def test_the_robot_profile_widens_the_tolerance():
    tau_static = np.array([[0.0, 100.0, 0, 0, 0, 0]])
    ideal = {"profile": {"name": "ideal", "coulomb_nm": [0.0] * 6, "torque_noise_std_nm": [0.0] * 6}}
    np.testing.assert_allclose(profile_allowance(ideal, tau_static), 0.0)
    ur5 = {"profile": {"coulomb_nm": [5, 5, 5, 1.5, 1.5, 1.5], "stiction_nm": [6, 6, 6, 1.8, 1.8, 1.8],
                       "torque_offset_nm": 0.1, "torque_gain_error": 0.015, "torque_quantum_nm": 0.01,
                       "torque_noise_std_nm": [0.5, 0.5, 0.5, 0.1, 0.1, 0.1]}}
    # joint 2: stiction 6 + offset 0.1 + quantum 0.01 + 6 x 0.5 noise + 1.5 % of 100 Nm = 10.61 Nm
    np.testing.assert_allclose(profile_allowance(ur5, tau_static)[0, 1], 10.61)
    legacy = {"profile": {"joints": {"frictionloss_nm": 0.2}, "sensing": {"torque_noise_std_nm": 0.01}}}
    np.testing.assert_allclose(profile_allowance(legacy, tau_static), 0.26)


def test_a_truncated_shard_is_reported_and_repaired(dataset, capsys):
    victim = ds.shard_paths(dataset)[1]
    victim.write_bytes(victim.read_bytes()[:200])           # a crash mid-copy, a full disk
    r = check(dataset)
    assert not r["ok"] and r["rows"] == 40 and r["unreadable_shards"] == [str(victim)]
    assert any(f"unreadable shard {victim.name}" in p and "--repair" in p for p in r["problems"])
    assert any("20 of 60 posture ids missing" in p for p in r["problems"])
    with pytest.raises(SystemExit):
        main([str(dataset), "--repair", "--json"])
    out = json.loads(capsys.readouterr().out)[0]
    assert out["quarantined"] == [str(dataset / "quarantine" / victim.name)]
    assert not victim.exists() and (dataset / "quarantine" / victim.name).exists()
    # The shard is out of the readers' sight: the dataset reads (the collector's resume sees 40 rows).
    assert len(ds.read_dataset(dataset)["posture_id"]) == 40
    r = check(dataset)
    assert r["unreadable_shards"] == [] and len(r["problems"]) == 1
    assert r["problems"][0].startswith("20 of 60 posture ids missing")


def _set_sides(path, sides):
    m = json.loads((path / ds.MANIFEST_NAME).read_text())
    m["config"]["sides"] = sides
    (path / ds.MANIFEST_NAME).write_text(json.dumps(m))


def test_the_band_columns_follow_the_sides(dataset):
    # one-sided: band NaN everywhere, and a band value is a problem
    assert check(dataset)["ok"] and check(dataset)["band_half_width_median_nm"] is None
    _rewrite(dataset, lambda t: t.update({"band1": [0.5] * len(t["band1"])}))
    assert any("one-sided" in p for p in check(dataset)["problems"])
    # two-sided: every band finite and >= 0
    _set_sides(dataset, 2)
    _rewrite(dataset, lambda t: t.update({c: [0.5] * len(t[c]) for c in ds.BAND_COLUMNS}))
    r = check(dataset)
    assert r["ok"], r["problems"]
    assert r["band_half_width_median_nm"] == [0.5] * 6
    _rewrite(dataset, lambda t: t.update({"band2": [-0.1] * len(t["band2"])}))
    assert any("negative friction band" in p for p in check(dataset)["problems"])
    _rewrite(dataset, lambda t: t.update({"band2": [float("nan")] * len(t["band2"])}))
    assert any("NaN" in p for p in check(dataset)["problems"])


def test_the_bias_report_says_where_in_the_band_the_rows_sit(dataset):
    # every measured torque 0.3 Nm further along gravity than the static torque
    _rewrite(dataset, lambda t: t.update({f"tau{j}": (np.asarray(t[f"tau_static{j}"]) +
                                                       0.3 * np.sign(t[f"tau_static{j}"])).tolist()
                                          for j in range(2, 6)}))
    r = check(dataset)
    np.testing.assert_allclose(r["gravity_side_bias_nm"][1:5], 0.3, atol=1e-9)
    np.testing.assert_allclose(r["friction_side_bias_nm"][1:5], 0.3, atol=1e-9)   # ideal sensing: the same


def test_the_friction_side_bias_takes_the_sensing_out(dataset):
    # rows measured exactly as a sensor with signed gain errors and offsets reports the static torque
    gain, offset = np.array([0.0, 0.01, -0.02, 0.01, -0.01, 0.0]), np.array([0.0, -0.09, 0.05, 0.02, -0.01, 0.0])
    m = json.loads((dataset / ds.MANIFEST_NAME).read_text())
    m["robot"] = {"profile": {"name": "custom-ur5", "torque_gain_error": gain.tolist(), "torque_offset_nm": offset.tolist()}}
    (dataset / ds.MANIFEST_NAME).write_text(json.dumps(m))
    _rewrite(dataset, lambda t: t.update({f"tau{j + 1}": ((1 + gain[j]) * np.asarray(t[f"tau_static{j + 1}"]) + offset[j])
                                          .tolist() for j in range(6)}))
    r = check(dataset)
    np.testing.assert_allclose(r["friction_side_bias_nm"], 0.0, atol=1e-9)      # the band's centre
    assert abs(r["gravity_side_bias_nm"][2]) > 0.01                            # the sensing, not friction


def _ur5_two_sided(path):
    """The manifest of a two-sided dataset of the ur5 profile (the rows stay the synthetic ones)."""
    from lab.fixtures import robot_of
    m = json.loads((path / ds.MANIFEST_NAME).read_text())
    m["robot"], m["config"]["sides"] = robot_of("ur5"), 2
    (path / ds.MANIFEST_NAME).write_text(json.dumps(m))


def _centred(t, rng):
    """Rows as a two-sided ur5 dataset has them: the sensed static torque, noise of the centre."""
    from lab.datacheck import sensed_static
    from lab.fixtures import robot_of
    static = np.stack([t[c] for c in ds.TAU_STATIC_COLUMNS], axis=1)
    tau = sensed_static(robot_of("ur5"), static) + 0.05 * rng.standard_normal(static.shape)
    t.update({c: tau[:, j].tolist() for j, c in enumerate(ds.TAU_COLUMNS)})
    t.update({c: [0.5] * len(t[c]) for c in ds.BAND_COLUMNS})


def test_forged_rows_fail_the_plausibility_checks(dataset):
    rng = np.random.default_rng(3)
    _ur5_two_sided(dataset)
    _rewrite(dataset, lambda t: _centred(t, rng))
    r = check(dataset)
    assert r["ok"], r["problems"]
    assert r["tau_static_model"] == "checked" and r["tau_static_model_off_rows"] == 0
    assert np.abs(r["centre_bias_nm"]).max() < 0.05
    # Every row 5 Nm off on J2 (within the one-row tolerance of ur5's friction): a constant offset.
    _rewrite(dataset, lambda t: t.update(tau2=(np.asarray(t["tau2"]) + 5.0).tolist()))
    r = check(dataset)
    assert not r["ok"] and r["tau_static_off_rows"] == 0
    assert any("off the centre of the friction band on joint 2" in p for p in r["problems"]), r["problems"]
    # The forger's own static torques: not the robot's.
    _rewrite(dataset, lambda t: t.update(tau_static2=(np.asarray(t["tau_static2"]) + 0.3).tolist()))
    assert any("not the static torque of the manifest's robot" in p for p in check(dataset)["problems"])


def test_identical_torques_and_a_noiseless_residual_are_not_measurements(dataset):
    _ur5_two_sided(dataset)
    # tau = tau_static exactly on every row: on a robot with sensing noise no measurement does that.
    r = check(dataset)
    assert any("the same on every settled row" in p for p in r["problems"]), r["problems"]
    # the same torque vector for every posture
    _rewrite(dataset, lambda t: t.update({c: [1.5] * len(t[c]) for c in ds.TAU_COLUMNS}))
    r = check(dataset)
    assert r["identical_torque_rows"] == 60
    assert any("the very same torque vector" in p for p in r["problems"])
    # without sensing noise two postures that differ only in joint 1 settle to one torque: no problem
    from lab.fixtures import robot_of
    m = json.loads((dataset / ds.MANIFEST_NAME).read_text())
    m["robot"], m["config"]["sides"] = robot_of("ideal"), 1
    (dataset / ds.MANIFEST_NAME).write_text(json.dumps(m))
    _rewrite(dataset, lambda t: t.update({c: [-1.0] * len(t[c]) for c in ds.BAND_COLUMNS}))
    assert not any("the very same torque vector" in p for p in check(dataset)["problems"])


def test_only_a_settled_row_must_lie_in_table1(dataset):
    # an unsettled row is where the settle rule gave up (a heavy payload sagged it out of Table I):
    # the first row of every shard
    n = len(ds.shard_paths(dataset))

    def sag(t):
        t["q2"] = [t["q2"][0] - 3.0] + list(t["q2"][1:])
        t["settled"] = [False] + list(t["settled"][1:])
    _rewrite(dataset, sag)
    r = check(dataset)
    assert r["unsettled_outside_table1"] == n
    assert not any("outside Table I" in p for p in r["problems"]), r["problems"]
    _rewrite(dataset, lambda t: t.update(settled=[True] * len(t["settled"])))
    assert any(f"{n} settled postures outside Table I" in p for p in check(dataset)["problems"])


def test_an_attachment_dataset_is_not_compared_with_the_plain_arm(dataset):
    _rewrite(dataset, lambda t: t.update(tau_static2=(np.asarray(t["tau_static2"]) + 0.01).tolist()))
    assert any("not the static torque" in p for p in check(dataset)["problems"])
    m = json.loads((dataset / ds.MANIFEST_NAME).read_text())
    m["attachment"] = "hose"
    (dataset / ds.MANIFEST_NAME).write_text(json.dumps(m))
    r = check(dataset)
    assert r["ok"] and r["tau_static_model"] == "not checked (attachment 'hose')"
