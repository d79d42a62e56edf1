"""lab.handling on robot profiles: settings, per-profile places, the CLI, the result tables."""
import json

import numpy as np
import pytest

from lab.handling import attachments, common, friction, measure, thresholds
from lab.handling.__main__ import build_parser
from shared.config import REPO_ROOT

COMMANDS = ("models", "fig5", "drift", "stability", "friction", "attachments")


@pytest.mark.parametrize("cmd", COMMANDS)
@pytest.mark.parametrize("profile", common.PROFILES)
def test_every_command_takes_the_profile(cmd, profile):
    assert build_parser().parse_args([cmd, "--profile", profile]).profile == profile


@pytest.mark.parametrize("cmd", COMMANDS)
def test_the_default_profile_is_ur5(cmd):
    assert build_parser().parse_args([cmd]).profile == "ur5"


def test_an_unknown_profile_is_refused():
    with pytest.raises(SystemExit):
        build_parser().parse_args(["drift", "--profile", "ur10"])


def test_settings_are_the_demo_files():
    assert common.settings_file("ur5") == REPO_ROOT / "deploy" / "config" / "handling.toml"
    assert common.settings_file("ideal") == REPO_ROOT / "deploy" / "config" / "handling-ideal.toml"
    assert common.handling_settings("ur5")["friction_mode"] == "admittance"
    assert common.handling_settings("ideal")["friction_mode"] == "admittance"
    for p in common.PROFILES:
        assert common.profile_thresholds(p).shape == (6,)


def test_the_friction_experiment_defaults_are_the_ur5_settings():
    thr, gain = friction.default_settings("ur5")
    assert thr == friction.UR5_AWARE_THRESHOLDS_NM and gain == friction.UR5_GAIN_RAD_PER_NM_S


def test_interaction_flags_carry_the_settings_and_the_mode():
    extra = common.interaction_extra("ur5")
    assert extra == ["--settings", common.settings_file("ur5")]
    assert common.interaction_extra("ur5", "off")[-2:] == ["--friction-mode", "off"]


def test_every_output_is_per_profile():
    for p in common.PROFILES:
        for path in (common.data_dir(p, "uniform_0kg"), common.experiment_models(p), common.table4_dir(p),
                     common.attach_models(p)):
            assert p in path.parts
        assert common.run_path("fig5", p).name == f"fig5_{p}.json"
        assert common.img_path("handling_fig5ab", p).name == f"handling_fig5ab_{p}.png"


def test_rule_labels_and_realtime_validity():
    assert measure.rule_label("aware") == "aware"
    assert measure.rule_label("off") == "paper"
    assert measure.rule_label("off", "models/table4/ur5/thresholds_0kg.json") == "paper-table4"
    assert measure.realtime_ok(0.95) and not measure.realtime_ok(0.6) and not measure.realtime_ok(float("nan"))


def test_table4_markdown_puts_the_paper_beside():
    s = {"profile": "ur5", "models": {"uniform_0kg": {"payload_kg": 0.0, "thresholds_nm": [7, 6, 5, 0.4, 0.3, 0.2]}}}
    md = thresholds.markdown(s).splitlines()
    assert md[0] == "| joint | ur5 0 kg | paper 0 kg |"
    assert md[2] == "| 1 | 7.00 | 4.50 |"          # the paper's 0 kg J1: 4.5 Nm
    assert md[7] == "| 6 | 0.20 | 0.20 |"


def test_thresholds_of_takes_the_largest_error_times_the_margin():
    class M:
        metadata = {"weights_sha256": "x"}
    err = np.array([[1.0, 0, 0, 0, 0, 0], [3.0, 1, 0, 0, 0, 0]])
    out = thresholds.thresholds_of(M(), np.zeros((2, 6)), err, 1.5, 0.0, "m")
    assert out["thresholds_nm"][:2] == [4.5, 1.5] and out["median_error_nm"][0] == 2.0


def test_thresholds_per_posture_take_the_margin_the_errors_need_over_the_band():
    from lab.fixtures import constant_band_model
    class M:
        metadata = {"weights_sha256": "x"}
    band = constant_band_model("ur5")           # 6 Nm on J1-J3, 1.8 Nm on the wrists
    # J1: 7 Nm at the first posture, 1 Nm over the band; J4: inside the band everywhere
    err = np.array([[7.0, 2.0, 0, 1.0, 0, 0], [3.0, 6.5, 0, 0.5, 0, 0]])
    out = thresholds.thresholds_of(M(), np.zeros((2, 6)), err, 2.0, 0.0, "m", band, "band")
    np.testing.assert_allclose(out["band_margin_nm"], [2.0, 1.0, 0, 0, 0, 0])      # 2 x the excess
    np.testing.assert_allclose(out["per_posture_thresholds_nm"][0], [8.0, 7.0, 6.0, 1.8, 1.8, 1.8])
    assert out["thresholds_nm"][:2] == [14.0, 13.0] and out["band_model"] == "band"
    md = thresholds.markdown({"profile": "ur5", "models": {"u": {k: out[k] for k in (
        "payload_kg", "thresholds_nm", "band_margin_nm", "per_posture_median_nm", "per_posture_min_nm",
        "per_posture_max_nm")}}}).splitlines()
    assert md[0].startswith("| joint | ur5 0 kg | ur5 0 kg, band + margin: median (min-max) | ur5 0 kg, margin")
    assert md[2].startswith("| 1 | 14.00 | 8.00 (8.00-8.00) | 2.00 |")


def test_stability_bounds_follow_the_friction():
    ideal, ur5 = attachments.stability_bounds("ideal"), attachments.stability_bounds("ur5")
    assert ideal["dq_rad"] == 1e-6 and np.allclose(ideal["tau_nm"], 0.05)
    # ur5: stiction 6 Nm on J1-J3, 1.8 Nm on the wrists (shared/ur5/profiles.py), + 0.05 Nm
    np.testing.assert_allclose(ur5["tau_nm"], [6.05, 6.05, 6.05, 1.85, 1.85, 1.85])
    assert ur5["dq_rad"] == 1e-3


def test_friction_markdown_without_a_floor_gives_forces():
    rule = dict(drift_max_mrad=0.0, drifting_postures=0, ratio_median=np.inf, ratio_p10=np.inf, ratio_p90=np.inf,
                start_never=0, start_force_median_n=2.5, demo_follow_final_m=0.05, demo_stopped=True)
    res = dict(profile="ideal", model="m", drift_postures=[[0] * 6] * 2, drift_s=60, map_postures=[[0] * 6] * 3,
               floor_median_n=0.0, paper_thresholds_nm=[1] * 6, low_thresholds_nm=[1] * 6, gain_rad_per_nm_s=[1] * 6,
               rules={"aware": rule})
    md = friction.markdown(res)
    assert "start force median [N]" in md and "| friction-aware, low thresholds | 0.000 | 0 | 2.50 | 0 | nan | 5.0, yes |" in md


def test_the_attachment_report_sets_profiles_side_by_side(tmp_path, monkeypatch):
    def run(prof):
        t = {"rmse_nm": [0.1] * 6, "max_nm": [1.0] * 6, "over_threshold_frac": 0.5}
        beh = {"drift": {"drift_rad": [0.0, 2e-3], "realtime_factor": 0.97},
               "push": [{"force_n": [3.0, 4.0], "drifting": [False, False]}, {"force_n": [5.0, float("nan")], "drifting": [False, False]}]}
        return {"profile": prof, "thresholds_nm": [1.5] * 6, "floor_n": [[10.0, 11.0], [12.0, 13.0]] if prof == "ur5" else [[0.0, 0.0]] * 2,
                "hose": {"torque": {"n_test": 10, "learned": t, "nominal": t}, "load_avg": "2.0",
                         "offline_start_force_n": {"learned": [[1, 2], [3, 4]], "nominal": [[1, 2], [3, 4]]},
                         "learned": beh, "nominal": beh}}
    for prof in ("ideal", "ur5"):
        (tmp_path / f"attachments_{prof}.json").write_text(json.dumps(run(prof)))
    monkeypatch.setattr(attachments, "run_path", lambda name, prof: tmp_path / f"{name}_{prof}.json")
    md = attachments.report(["ideal", "ur5"])
    assert "| hose | ideal | learned |" in md and "| hose | ur5 | nominal |" in md
    # the second arm drifted at rest (2 mrad): its push result is "drifts"; a push that never started: "-"
    assert "| 0 / 2 | 3.0 / drifts | 5.0 / drifts |" in md
    assert "10.0 / 11.0 ; 12.0 / 13.0" in md and "0 (no friction)" in md
