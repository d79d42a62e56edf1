import argparse

import pytest

from services.pid.core import PidConfig
from services.sim.core import SimConfig
from shared.config import add_config_args, config_from_args


def _parse(cls, argv):
    p = argparse.ArgumentParser()
    add_config_args(p, cls)
    return config_from_args(cls, p.parse_args(argv))


def test_defaults_file_then_flags(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[sim]\narms = 8\nclock_mode = "realtime"\npayload_cog_m = [0.0, 0.0, 0.1]\n[pid]\nwatchdog_timeout_s = 0.2\n')
    cfg = _parse(SimConfig, ["--settings", str(f), "--arms", "4"])
    assert (cfg.arms, cfg.clock_mode, cfg.payload_cog_m) == (4, "realtime", (0.0, 0.0, 0.1))
    assert _parse(PidConfig, ["--settings", str(f)]).watchdog_timeout_s == 0.2
    assert _parse(SimConfig, []).arms == 1


def test_tuple_and_bool_flags():
    cfg = _parse(PidConfig, ["--kp-nm-per-rad", "1,2,3,4,5,6"])
    assert cfg.kp_nm_per_rad == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)


def test_unknown_setting_in_file_is_an_error(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[sim]\narmz = 3\n")
    with pytest.raises(ValueError, match="armz"):
        _parse(SimConfig, ["--settings", str(f)])


@pytest.mark.parametrize("kw, field", [
    (dict(control_period_s=0.003), "whole multiple"), (dict(clock_mode="fast"), "clock_mode"),
    (dict(arms=0), "arms"), (dict(torque_noise_std_nm=-1.0), "torque_noise"), (dict(payload_cog_m=(0, 0)), "payload_cog_m"),
])
def test_sim_config_validation(kw, field):
    with pytest.raises(ValueError, match=field):
        SimConfig(**kw)


def test_deploy_config_files_load():
    from shared.config import DEPLOY_DIR
    files = sorted((DEPLOY_DIR / "config").glob("*.toml"))
    assert files, "deploy/config holds the per-service settings"
    for f in files:
        for cls in (SimConfig, PidConfig):
            _parse(cls, ["--settings", str(f)])


def test_every_service_config_renders_its_help():
    """--help of every service: its fields' help texts go through argparse's %-formatting (a literal
    % in one, '+1 %', once made `python -m services.sim --help` fail)."""
    from services.collector.core import CollectorConfig
    from services.interaction.core import InteractionConfig
    from services.virtual_human.core import PushConfig
    for cls in (SimConfig, PidConfig, CollectorConfig, InteractionConfig, PushConfig):
        parser = argparse.ArgumentParser()
        add_config_args(parser, cls)
        text = parser.format_help()
        assert "--sampler-id" in text or cls is CollectorConfig, cls
    parser = argparse.ArgumentParser()
    add_config_args(parser, SimConfig)
    assert "(0.01 = +1 %)" in parser.format_help()
