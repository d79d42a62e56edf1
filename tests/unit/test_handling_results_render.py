"""lab.handling.results (docs/handling_results.md) and the attachments page, rendered from small
hand-made result dicts: each number lands in its row, a missing JSON names its command. No simulation."""
import json

from lab.handling import attachments, results
from lab.handling.__main__ import main


def table4(profile, j1, j6):
    def model(payload, scale):
        thr = [j1 * scale, 2.0, 1.0, 0.5, 0.3, j6 * scale]
        return {"payload_kg": payload, "thresholds_nm": thr, "max_error_nm": thr, "median_error_nm": [0.1] * 6,
                "file": f"models/table4/{profile}/thresholds_{payload:g}kg.json"}
    return {"profile": profile, "postures": 10, "seed": 7, "margin": 1.0, "load_avg": ["2.5", "3.5"],
            "models": {"uniform_0kg": model(0.0, 1.0), "uniform_1kg": model(1.0, 2.0)}}


def drift(profile, rule, drift_mrad, valid=True, sim_s=62.0):
    return {"profile": profile, "rule": rule, "friction_mode": "aware" if rule == "aware" else "off",
            "thresholds_nm": [1.5, 1.5, 1.5, 0.15, 0.15, 0.15], "postures": [[0.0] * 6] * len(drift_mrad),
            "seconds": 64.0, "model": f"models/experiments/{profile}/uniform_0kg", "load_avg": ["4.0", "5.0"],
            "drift_rad": [x * 1e-3 for x in drift_mrad], "flange_mm": [0.01] * len(drift_mrad), "sim_s": sim_s, "realtime_factor": 0.97 if valid else 0.8,
            "realtime_valid": valid, "target_updates": 0,
            "sim_events": {"brake_events": 0, "stale_torque": 0, "missed_deadlines": 3, "overload_events": 0}}


def friction_run(profile="ur5"):
    rule = dict(drift_rad=[0.0] * 20, drift_max_mrad=0.2, drifting_postures=0, start_force_n=[10.0], start_drifting=0,
                start_never=0, ratio_median=1.25, ratio_p10=0.6, ratio_p90=2.0, start_force_median_n=20.0,
                below_floor_frac=0.3, keep_ratio_median=1.1, keep_ratio_p10=0.5, keep_force_median_n=15.0, keep_never=0,
                demo_follow_at_release_m=0.021, demo_follow_final_m=0.024, demo_stopped=True, demo_moved_late_m=0.0)
    return {"profile": profile, "seed": 3, "low_thresholds_nm": [1.5] * 6, "paper_thresholds_nm": [9.0] * 6,
            "gain_rad_per_nm_s": [0.004] * 6, "drift_postures": [[0.0] * 6] * 20, "drift_s": 60.0,
            "map_postures": [[0.0] * 6] * 58, "floor_n": [16.0] * 58, "kinetic_floor_n": [13.0] * 58, "max_n": 300.0,
            "rules": {"aware": rule}, "floor_median_n": 16.0, "kinetic_floor_median_n": 13.0,
            "model": "/nowhere/models/experiments/ur5/uniform_0kg", "load_avg": ["6.0", "5.0"]}


def fig5(profile):
    stats = lambda n, med: {"n": n, "min_n": 1.0, "median_n": med, "max_n": 30.0, "zero_frac": 0.0}  # noqa: E731
    return {"profile": profile, "model": f"models/experiments/{profile}/uniform_1kg", "payload_kg": 1.0,
            "wrist": [1.0, -1.5, 0.3, 0.2], "settings_thresholds_nm": [1.0, 1.0, 0.6, 0.3, 0.2, 0.2],
            "stiction_nm": [0.0] * 6, "load_avg": "1.9",
            "map_settings": {"thresholds_nm": [1.0, 1.0, 0.6, 0.3, 0.2, 0.2], "pos": stats(1554, 1.96), "neg": stats(321, 4.32)},
            "pair": {"q_a": [0.0] * 6, "q_b": [0.0] * 6, "flange_m": [0.1, 0.2, 0.3],
                     "horizontal (x-y):posture A": {"min_n": 1.7, "median_n": 2.46, "max_n": 3.8}},
            "verify": {"postures": [[1.0, -2.115, 3.881, -1.5, 0.3, 0.2]], "predicted_n": [3.29], "floor_n": [float("nan")],
                       "measured_n": [3.32], "drifting": [False], "rate_n_per_s": 5.0, "realtime_factor": 0.97,
                       "realtime_valid": True, "load_avg": ["2.1", "3.4"]}}


def attach_run(profile, drift_mrad=(0.0, 2.0)):
    t = {"rmse_nm": [0.1] * 6, "max_nm": [1.0] * 6, "over_threshold_frac": 0.25}
    beh = {"drift": {"drift_rad": [x * 1e-3 for x in drift_mrad], "realtime_factor": 0.97},
           "push": [{"direction": [1, 0, 0], "force_n": [3.0, 4.0], "drifting": [False, False]},
                    {"direction": [-1, 0, 0], "force_n": [5.0, 9.0], "drifting": [False, False]}]}
    return {"profile": profile, "thresholds_nm": [1.5] * 6, "load_avg_start": "2.0", "postures": [[1.0] * 6, [2.0] * 6],
            "floor_n": [[10.0, 11.0], [12.0, 13.0]] if profile == "ur5" else [[0.0, 0.0]] * 2,
            "hose": {"torque": {"n_test": 10, "learned": t, "nominal": t}, "load_avg": "3.0", "model": f"models/attach/{profile}/hose",
                     "offline_start_force_n": {"learned": [[1, 2], [3, 4]], "nominal": [[1, 2], [3, 4]]},
                     "learned": beh, "nominal": beh}}


def row_with(md, *cells):
    """The table row that contains every cell, in order."""
    for line in md.splitlines():
        if line.startswith("|"):
            parts = [c.strip() for c in line.strip("|").split("|")]
            pos = 0
            for c in cells:
                try:
                    pos = parts.index(c, pos) + 1
                except ValueError:
                    break
            else:
                return line
    raise AssertionError(f"no row with {cells}")


def test_table4_sits_beside_the_papers_values():
    md = "\n".join(results.section_table4({"table4_ideal": table4("ideal", 0.003, 5e-5), "table4_ur5": table4("ur5", 7.0, 0.05)},
                                          ("ideal", "ur5")))
    # joint 1: ideal 0 kg 0.003 (median 0.1), ideal 1 kg 0.006, ur5 0 kg 7.00, ur5 1 kg 14.00, paper 4.5 / 5.2
    row_with(md, "1", "0.003 (0.10)", "0.006 (0.10)", "7.00 (0.10)", "14.00 (0.10)", "4.5", "5.2")
    row_with(md, "6", "5e-05 (0.10)", "0.0001 (0.10)", "0.05 (0.10)", "0.10 (0.10)", "0.2", "0.2")
    # J1 ratio on ur5: 7 / 4.5 = 1.56, 14 / 5.2 = 2.69
    assert "`ur5`: J1 7.00-14.00 Nm" in md and "J1 1.56-2.69" in md
    assert "`python -m lab.handling thresholds --profile ur5`" in md and "load average 2.5 -> 3.5" in md


def test_drift_rows_give_max_p90_and_count_over_one_mrad():
    runs = {"drift_aware_ur5": drift("ur5", "aware", [0.0] * 17 + [0.5, 2.0, 3.0]),
            "drift_paper_ideal": drift("ideal", "paper", [0.0] * 20)}
    md = "\n".join(results.section_drift(runs, ("ideal", "ur5")))
    # sorted 17 x 0, 0.5, 2, 3: p90 (linear) at index 17.1 -> 0.5 + 0.1 * 1.5 = 0.65
    row_with(md, "`ur5`", "friction-aware rule, the settings' thresholds", "`models/experiments/ur5/uniform_0kg`",
             "3.000", "0.650", "2 of 20", "0.010", "62.0", "20", "0", "0.97")
    row_with(md, "`ideal`", "paper's rule, the settings' thresholds", "0.000", "0.000", "0 of 20")
    assert "`python -m lab.handling drift --profile ur5 --friction-mode aware --seconds 64`" in md
    batched = dict(drift("ur5", "aware", [0.0] * 20), arms_per_stack=5)
    assert results.cmd_drift("ur5", "aware", batched).endswith("--seconds 64 --arms-per-stack 5")
    # the two ur5 paper runs are not there: each is a line naming its command
    assert "`python -m lab.handling drift --profile ur5 --friction-mode off --seconds 64`" not in md
    assert ("drift_paper-table4_ur5.json` is not there; `python -m lab.handling drift --profile ur5 --friction-mode off "
            "--thresholds-file models/table4/ur5/thresholds_0kg.json` writes it") in md


def test_goals_say_met_or_not_from_the_numbers():
    runs = {"drift_aware_ur5": drift("ur5", "aware", [0.1] * 20), "friction_ur5": friction_run()}
    md = "\n".join(results.section_goals(runs, ("ideal", "ur5")))
    row_with(md, "drift at rest < 1 mrad, 60 s, 20 random postures (real-time stack)", "friction-aware")
    assert "| met |" in row_with(md, "drift at rest < 1 mrad, 60 s, 20 random postures (real-time stack)")
    assert "1.25 x (start 20.0 N, floor 16.0 N, 58 postures)" in md
    assert "`python -m lab.handling friction --profile ur5`, model `/nowhere/models/experiments/ur5/uniform_0kg`" in md
    assert "p10 0.60 x, 30 % of the postures start below the floor; the median does not get below it" in md
    bad = drift("ur5", "aware", [0.1] * 19 + [5.0], valid=False, sim_s=50.0)
    assert results.drift_verdict(bad).startswith("not met (run not valid")
    assert results.drift_verdict(drift("ur5", "aware", [0.1] * 20, sim_s=50.0)) == "met for 50.0 s simulated only"


def test_fig5_section_embeds_the_images_and_the_map_medians():
    md = "\n".join(results.section_fig5({"fig5_ideal": fig5("ideal")}, ("ideal", "ur5")))
    assert "![Fig. 5a/b, ideal](img/handling_fig5ab_ideal.png)" in md and "(img/handling_fig5cd_ideal.png)" in md
    row_with(md, "rule, the settings' thresholds", "sin q3 > 0", "1554", "1.00", "1.96", "30.00", "0.0 %")
    row_with(md, "rule, the settings' thresholds", "sin q3 < 0", "321", "1.00", "4.32")
    row_with(md, "horizontal (x-y)", "posture A", "1.70", "2.46", "3.80")
    row_with(md, "q2 = -2.115, q3 = 3.881", "3.29", "-", "3.32", "no")
    assert "`python -m lab.handling fig5 --profile ideal --verify 1`" in md and "load average 1.9" in md
    assert "fig5_ur5.json` is not there; `python -m lab.handling fig5 --profile ur5 --verify 4` writes it" in md


def test_friction_demo_and_attachments_sections():
    runs = {"friction_ur5": friction_run(), "attachments_ur5": attach_run("ur5"), "attachments_ideal": attach_run("ideal")}
    fr = "\n".join(results.section_friction(runs, ("ideal", "ur5")))
    row_with(fr, "friction-aware, low thresholds", "0.200", "0", "1.25", "0.60", "2.00", "30 %")
    assert "model `/nowhere/models/experiments/ur5/uniform_0kg`" in fr and "load average 6.0 -> 5.0" in fr
    assert "friction_ideal.json` is not there; `python -m lab.handling friction --profile ideal` writes it" in fr
    demo = "\n".join(results.section_demo(runs, ("ur5",)))
    row_with(demo, "`ur5`", "friction-aware", "2.1", "2.4", "yes", "0.00")
    att = "\n".join(results.section_attachments(runs, ("ideal", "ur5")))
    assert "[attachments_results.md](attachments_results.md)" in att
    # the second posture drifted 2 mrad: its pushes are left out, the median is of 3.0 and 5.0
    row_with(att, "`ur5`", "hose", "learned", "1 of 2", "2.000", "4.0", "25.0 %", "3.0")


def test_everything_missing_renders_lines_not_errors():
    md = results.render({}, ("ideal", "ur5"))
    for cmd in ("python -m lab.handling thresholds --profile ideal", "python -m lab.handling fig5 --profile ur5 --verify 4",
                "python -m lab.handling drift --profile ur5 --friction-mode aware", "python -m lab.handling friction --profile ur5",
                "python -m lab.handling attachments --profile ideal"):
        assert f"`{cmd}` writes it" in md, cmd
    assert "\n\n\n" not in md


def test_the_results_command_writes_the_page_from_a_run_directory(tmp_path):
    (tmp_path / "table4_ur5.json").write_text(json.dumps(table4("ur5", 7.0, 0.05)))
    (tmp_path / "broken.json").write_text("{")
    out = tmp_path / "docs" / "page.md"
    assert main(["results", "--profiles", "ur5", "--run-dir", str(tmp_path), "--out", str(out)]) == 0
    md = out.read_text()
    row_with(md, "1", "7.00 (0.10)", "14.00 (0.10)", "4.5", "5.2")
    assert "table4_ideal" not in md      # only the profiles asked for


def test_the_attachments_page_sets_both_profiles_side_by_side():
    res = {"ideal": attach_run("ideal"), "ur5": attach_run("ur5")}
    md = attachments.report_document(res, ("ideal", "ur5"))
    row_with(md, "`ideal`", "hose", "nominal", "1 of 2", "2.000", "4.0", "25.0 %", "3.0")
    row_with(md, "hose", "ur5", "learned", "0 / 2", "3.0 / drifts", "5.0 / drifts", "n/a (friction)", "10.0 / 11.0 ; 12.0 / 13.0")
    row_with(md, "hose", "ideal", "learned", "0 / 2", "3.0 / drifts", "5.0 / drifts", "1.0 / 2.0 ; 3.0 / 4.0", "0 (no friction)")
    assert "![behaviour, ur5](img/attach_behaviour_ur5.png)" in md and "`models/attach/ur5/hose`" in md
    only = attachments.report_document({"ur5": attach_run("ur5")}, ("ideal", "ur5"))
    assert "attachments_ideal.json` is not there; `python -m lab.handling attachments --profile ideal` writes it" in only
