"""lab.handling drift on a robot profile: the real-time stack as processes (hub, sim, PID, model
server, interaction), started by the command itself and awaited on their liveliness tokens."""
import json

import pytest

from lab.fixtures import write_synthetic_artifacts
from lab.handling.__main__ import main

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("handling-results-models")
    write_synthetic_artifacts(d, hidden=800, n=5000, param=False, profile="ur5")
    return d


def _drift(tmp_path, model_dir, *flags):
    out = tmp_path / "drift.json"
    rc = main(["drift", "--postures", "2", "--seconds", "2", "--model-dir", str(model_dir), "--model", "fixed_0kg",
               "--out", str(out), *flags])
    return rc, json.loads(out.read_text())


def test_drift_on_ur5_runs_the_deploy_settings(tmp_path, model_dir):
    rc, r = _drift(tmp_path, model_dir, "--profile", "ur5")
    assert r["profile"] == "ur5" and r["rule"] == "admittance"
    assert r["thresholds_nm"] == [1.5, 1.5, 1.5, 0.15, 0.15, 0.15]       # deploy/config/handling.toml
    stats = r["interaction_stats"]
    assert stats["friction_mode"] == "admittance" and stats["friction_aware"]
    # At rest the admittance law moves a target once per arm, inside the PID's deadband (the
    # unload), whatever the model's error; no arm moves.
    assert r["target_updates"] <= 2 and rc == 0 and r["max_mrad"] < 1.0


def test_drift_on_ur5_with_the_friction_aware_rule(tmp_path, model_dir):
    rc, r = _drift(tmp_path, model_dir, "--profile", "ur5", "--friction-mode", "aware")
    assert r["rule"] == "aware" and r["interaction_stats"]["friction_mode"] == "aware"
    # At rest the friction-aware rule never moves a target, whatever the model's error.
    assert r["target_updates"] == 0 and rc == 0 and r["max_mrad"] < 1.0


def test_drift_on_ur5_with_the_paper_rule(tmp_path, model_dir):
    _, r = _drift(tmp_path, model_dir, "--profile", "ur5", "--friction-mode", "off", "--thresholds", "9,9,9,2,2,2")
    assert r["rule"] == "paper" and r["interaction_stats"]["friction_mode"] == "off"
    assert not r["interaction_stats"]["friction_aware"] and r["thresholds_nm"] == [9, 9, 9, 2, 2, 2]
