"""lab.trainer.report.payload on a small hand-made results dict: the table's figures and the plot file."""
from lab.trainer.report.payload import FIGURE, render


def _method(mass, cog, ratio):
    rows = [{"mass_err_kg": mass, "cog_err_m": cog}, {"mass_err_kg": -mass, "cog_err_m": cog / 2}]
    return {"mass_err_kg": mass, "cog_err_m": cog, "postures": 4, "mass_err_max_kg": mass, "cog_err_max_m": cog,
            "torque_err_est_nm": 0.06, "torque_err_true_nm": 0.05, "torque_err_ratio": ratio, "mass_z": 1.1,
            "per_payload": rows}


def test_render_writes_the_table_and_the_figure(tmp_path):
    res = {"ideal": {"profile": "ideal", "payloads": 2, "postures": 4, "train_count": 100, "wall_s": 3.0,
                     "load_avg": [1.0, 1.0, 1.0], "model": {"R": 2000, "lambda": 1e-8, "synthetic": True},
                     "goals": {"mass_err_kg": 0.02, "cog_err_m": 0.005, "postures": 4, "torque_err_ratio": 2.0},
                     "mass_err_kg": 0.012, "cog_err_m": 0.004, "torque_err_ratio": 1.2,
                     "methods": {"inertial_affine": _method(0.012, 0.004, 1.2), "nominal": _method(1e-5, 1e-6, None)}}}
    text = render(res, tmp_path)
    assert (tmp_path / FIGURE).stat().st_size > 1000
    assert "| learned (inertial_affine) | 0.012 | 0.012 | 4 | 4 | 0.06 / 0.05 | 1.2 | 1.1 |" in text
    assert "| nominal analytic | 1e-05 |" in text and "| - |" in text            # no ratio for an exact model
    assert "mass met, CoG met, postures met, torque ratio met" in text and "SYNTHETIC" in text


def test_both_rest_protocols_and_an_attachment_entry_are_rendered(tmp_path):
    base = {"payloads": 2, "postures": 4, "train_count": 100, "wall_s": 3.0, "load_avg": [1.0, 1.0, 1.0],
            "model": {"R": 2000, "lambda": 1e-8}, "goals": {}, "rests": 8, "rests_hunting": 1,
            "mass_err_kg": 0.05, "cog_err_m": 0.01, "torque_err_ratio": 2.5}
    res = {"ideal+hose": {**base, "profile": "ideal", "scenario": "hose",
                          "methods": {"inertial_affine": _method(0.05, 0.01, 2.5)},
                          "methods_teleported": {"inertial_affine": _method(0.07, 0.02, 2.7)}}}
    text = render(res, tmp_path)
    assert "### Profile `ideal`, attachment `hose`" in text
    assert "--profiles ideal --payloads 2 --train-count 100 --scenario hose --append" in text
    assert "| learned (inertial_affine), two-sided rests | 0.05 |" in text
    assert "| learned (inertial_affine), teleported rests | 0.07 |" in text
    assert "1 of the 16 two-sided arrivals" in text
