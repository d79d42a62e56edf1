"""lab.handling.guiding (benchmarks/bench_guiding): the rules' settings and the page it renders (the figures themselves are
the benchmark's, measured, not asserted)."""
import numpy as np

from lab.handling import guiding as bg


def test_each_rule_takes_the_profile_settings_with_its_own_mode():
    for profile in ("ideal", "ur5"):
        s = bg.rule_config(profile, "settings")
        assert s.friction_mode == "admittance" and s.nice == 0
        assert bg.rule_config(profile, "paper").friction_mode == "off"
        aware = bg.rule_config(profile, "aware")
        assert aware.friction_mode == "aware" and aware.thresholds_nm == s.thresholds_nm
    assert bg.rule_config("ur5", "settings").thresholds_nm == (1.5, 1.5, 1.5, 0.15, 0.15, 0.15)


def test_goals_are_judged_in_their_direction():
    assert bg._meets("follow_m", 0.2, 0.15) and not bg._meets("follow_m", 0.1, 0.15)
    assert bg._meets("overshoot_m", 0.004, 0.005) and not bg._meets("start_ratio_p90", 1.6, 1.5)
    assert bg._meets("start_ratio_median", None, 1.2) is None


def test_the_page_shows_every_run_beside_its_goals(tmp_path):
    run = {"profile": "ur5", "rule": "settings", "friction_mode": "admittance", "pushes": 36, "follow_m": 0.177,
           "stopped_fraction": 1.0, "overshoot_m": 0.0036, "start_ratio_median": 1.0, "start_ratio_p90": 1.28,
           "keep_moving_ratio_median": 0.46, "speed_per_newton": 0.013, "drift_max_mrad": 0.0, "wall_s": 270.0,
           "load_avg": (2.0, 2.0, 2.0), "goals": bg.GOALS["ur5"], "trace_dt_s": 0.02,
           "trace_along_p10_p50_p90_m": np.tile([0.1, 0.15, 0.2], (150, 1)).tolist(),
           "realtime": {"follow_m": [0.16, 0.18], "follow_median_m": 0.17, "lockstep_follow_median_m": 0.18,
                        "ratio_to_lockstep": 0.94, "stopped_fraction": 1.0}}
    run["goals_met"] = {k: bg._meets(k, run[k], g) for k, g in run["goals"].items()}
    md = bg.markdown({"command": "python -m benchmarks.bench_guiding --json X", "machine": "2 CPUs",
                      "runs": {"ur5/settings": run}}, "img/x.png")
    row = next(line for line in md.splitlines() if line.startswith("| ur5 | settings"))
    assert "17.7 cm ok" in row and "3.6 mm ok" in row and "1.28 ok" in row and "0.46 ok" in row
    assert "| ur5 | settings | 17.0 cm (16.0, 18.0) | 18.0 cm | 0.94 | 1.00 |" in md
    bg.plot({"runs": {"ur5/settings": run}}, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 1000
