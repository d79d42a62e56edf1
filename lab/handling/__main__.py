"""Hand-guiding experiments against the real services: thresholds, attachments, Fig. 5, drift, friction.

Every command takes --profile ideal|ur5 (default ur5; shared/ur5/profiles.py): its stacks run the
simulator and the PID on that robot, its interaction services the profile's hand-guiding settings
(deploy/config/handling.toml for ur5: the friction-aware rule; handling-ideal.toml: the paper's rule),
and it writes per-profile outputs (lab/handling/common.py lists the places).

  python -m lab.handling models --profile P
      Fixed ELMs (R = 1500) on the uniform-posture datasets data/P/uniform_0kg and uniform_1kg (the
      collector presets, 15625 postures each, collected through a lockstep stack when missing or
      smaller than --count) into models/experiments/P/.
  python -m lab.handling thresholds --profile P
      The paper's Table IV procedure (lab/handling/thresholds.py) on a lockstep stack of P for both
      models: models/table4/P/thresholds_{0,1}kg.json, runs/experiments/table4_P.json.
  python -m lab.handling fig5 --profile P [--verify 4]
      Sensitivity map (Fig. 5a/b: the rule with the settings' and the Table IV thresholds, and on a
      profile with friction the passive friction floor) and directional forces at two postures with
      the same flange position (Fig. 5c/d), offline; --verify N map postures pushed on the real-time
      stack of P. Writes runs/experiments/fig5_P.json, docs/img/handling_fig5{ab,cd}_P.png.
  python -m lab.handling drift --profile P [--friction-mode off|aware|admittance] [--thresholds-file F]
      Real-time stack of P with one arm per random Table I posture, model server + interaction on P's
      settings (the friction mode and thresholds overridable), no force: the largest posture change per
      posture (goal < 1 mrad in 60 s). Writes runs/experiments/drift_RULE_P.json (RULE: aware, paper,
      paper-table4). Exit 1 when a posture fails.
  python -m lab.handling friction --profile P
      The friction experiment (lab/handling/friction.py), in process on the services' cores: drift at
      rest at 20 random postures and the start force over the Fig. 5 map against the passive friction
      floor, for the paper's rule (Table IV-like and low thresholds) and the friction-aware rule.
      Writes runs/experiments/friction_P.json. Exit 1 unless the friction-aware rule held every
      posture (< 1 mrad) and its median start force is <= 1.5 x the floor.
  python -m lab.handling attachments --profile P [--scenarios hose,shield,cable] [--count 8000]
      For each scenario: a uniform dataset through a lockstep stack of P with --scenario NAME and the
      collector (data/P/attach_NAME_uniform; collected when missing or partial), a fixed ELM in
      models/attach/P/NAME, its test-split torque error against the nominal analytic model, then on
      a real-time stack of P with that scenario: drift at rest over --seconds and the force of a ramp
      push at the first target update, with the learned model and with the nominal one. Writes
      runs/experiments/attachments_P.json, docs/img/attach_{torque_error,behaviour}_P.png.
  python -m lab.handling report [--profiles ideal,ur5] [--out docs/attachments_results.md]
      The attachments page from attachments_P.json, the profiles side by side (no simulation).
  python -m lab.handling results [--profiles ideal,ur5] [--out docs/handling_results.md]
      The results page from the JSONs in runs/experiments (lab/handling/results.py; no simulation):
      Table IV beside the paper's, Fig. 5, drift at rest, the friction experiment, the demo push, the
      attachments' summary; per section the command that writes its JSON, the model and the load.
  python -m lab.handling payloads --profile P [--arms 48] [--seed 3]
      Unannounced payloads under payload mode estimated, in process on the services' cores
      (lab/handling/payloads.py): target updates and posture change from the payload, then a push.
      Writes runs/experiments/payloads_P.json. Exit 1 when a payload moved a target or an arm.
  python -m lab.handling stability --profile P [--postures 100]
      In-process PID check of every scenario at random Table I postures on P.
"""
from __future__ import annotations

import argparse
import dataclasses
import signal
import sys

from lab import add_other_config_args, config_or_exit
from lab.handling import thresholds
from lab.handling.attachments import (AttachmentsConfig, ReportConfig, StabilityConfig, cmd_attachments, cmd_report,
                                      cmd_stability)
from lab.handling.common import ModelsConfig, add_profile_arg, cmd_models
from lab.handling.friction import FrictionConfig, cmd_friction
from lab.handling.measure import DriftConfig, cmd_drift
from lab.handling.payloads import PayloadsConfig, cmd_payloads
from lab.handling.results import ResultsConfig, cmd_results
from lab.handling.sensitivity import Fig5Config, cmd_fig5
from services.collector.core import GENERATORS
from services.interaction.core import FRICTION_MODES


def floats(text: str) -> tuple:
    return tuple(float(x) for x in text.split(",") if x.strip())


def _help(cls, name: str) -> str:
    return next(f.metadata.get("help") for f in dataclasses.fields(cls) if f.name == name)


# The flags that keep a name, choices or action of their own (dest: the config's field, default: its
# default); add_other_config_args adds the rest.
def _ramp_flags(sp, cls) -> None:
    sp.add_argument("--rate", dest="rate_n_per_s", metavar="RATE", type=float, default=cls.rate_n_per_s,
                    help=_help(cls, "rate_n_per_s"))
    sp.add_argument("--max-force", dest="max_force_n", metavar="MAX_FORCE", type=float, default=cls.max_force_n,
                    help=_help(cls, "max_force_n"))


def _attachments_flags(sp, cls) -> None:
    sp.add_argument("--collect", action="store_true", default=cls.collect, help=_help(cls, "collect"))
    sp.add_argument("--generator", choices=GENERATORS, default=cls.generator)
    sp.add_argument("--resume", action="store_true", default=cls.resume, help=_help(cls, "resume"))
    _ramp_flags(sp, cls)


def _fig5_flags(sp, cls) -> None:
    sp.add_argument("--vmax", dest="vmax_n", metavar="VMAX", type=float, default=cls.vmax_n, help=_help(cls, "vmax_n"))
    _ramp_flags(sp, cls)


def _models_flags(sp, cls) -> None:
    sp.add_argument("--collect", action="store_true", default=cls.collect)


def _drift_flags(sp, cls) -> None:
    sp.add_argument("--friction-mode", choices=FRICTION_MODES, default=cls.friction_mode,
                    help=_help(cls, "friction_mode"))
    sp.add_argument("--thresholds", dest="thresholds_nm", metavar="THRESHOLDS", type=floats, default=cls.thresholds_nm,
                    help=_help(cls, "thresholds_nm"))


def _friction_flags(sp, cls) -> None:
    sp.add_argument("--thresholds", dest="thresholds_nm", metavar="THRESHOLDS", type=floats, default=cls.thresholds_nm,
                    help=_help(cls, "thresholds_nm"))
    sp.add_argument("--gain", dest="gain_rad_per_nm_s", metavar="GAIN", type=floats, default=cls.gain_rad_per_nm_s,
                    help=_help(cls, "gain_rad_per_nm_s"))


def _no_flags(sp, cls) -> None:
    pass


# command: (its config, what runs it, its own flags, its one-line help); thresholds parses its own flags
COMMANDS = {
    "attachments": (AttachmentsConfig, cmd_attachments, _attachments_flags,
                    "hose / shield / cable: learned vs nominal model"),
    "fig5": (Fig5Config, cmd_fig5, _fig5_flags, "sensitivity map and directional forces"),
    "models": (ModelsConfig, cmd_models, _models_flags, "uniform 0 kg / 1 kg datasets and models for drift and fig5"),
    "drift": (DriftConfig, cmd_drift, _drift_flags, "posture change at rest without force"),
    "payloads": (PayloadsConfig, cmd_payloads, _no_flags,
                 "unannounced payloads in payload mode estimated: absorbed without motion?"),
    "stability": (StabilityConfig, cmd_stability, _no_flags,
                  "in-process PID check of every scenario at random postures"),
    "friction": (FrictionConfig, cmd_friction, _friction_flags,
                 "drift and start force on an arm with joint friction: paper's rule vs friction-aware"),
    "report": (ReportConfig, cmd_report, _no_flags,
               "docs/attachments_results.md from runs/experiments/attachments_*.json (no simulation)"),
    "results": (ResultsConfig, cmd_results, _no_flags,
                "docs/handling_results.md from the JSONs in runs/experiments (no simulation)"),
}


def build_parser() -> argparse.ArgumentParser:
    """The commands and their flags (thresholds parses its own: lab/handling/thresholds.py)."""
    p = argparse.ArgumentParser(prog="python -m lab.handling", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name, (cls, _, own_flags, text) in COMMANDS.items():
        sp = sub.add_parser(name, help=text)
        if "profile" in {f.name for f in dataclasses.fields(cls)}:
            add_profile_arg(sp, cls)
        own_flags(sp, cls)
        add_other_config_args(sp, cls)
    sub.add_parser("thresholds", help="Table IV thresholds on a running stack (see thresholds --help)", add_help=False)
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["thresholds"]:
        return thresholds.main(argv[1:])
    parser = build_parser()
    a = parser.parse_args(argv)
    cls, run, _, _ = COMMANDS[a.cmd]
    cfg = config_or_exit(parser, cls, a)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))   # run the finally blocks: stop the stacks
    return run(cfg)


if __name__ == "__main__":
    sys.exit(main())
