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
import sys
from pathlib import Path

from lab.handling import thresholds
from lab.handling.attachments import cmd_attachments, cmd_report, cmd_stability
from lab.handling.common import add_profile_arg, cmd_models
from lab.handling.friction import cmd_friction
from lab.handling.payloads import cmd_payloads
from lab.handling.measure import cmd_drift
from lab.handling.results import cmd_results
from lab.handling.sensitivity import cmd_fig5
from shared.config import REPO_ROOT


def floats(text: str) -> tuple:
    return tuple(float(x) for x in text.split(",") if x.strip())


def build_parser() -> argparse.ArgumentParser:
    """The commands and their flags (thresholds parses its own: lab/handling/thresholds.py)."""
    p = argparse.ArgumentParser(prog="python -m lab.handling", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    at = sub.add_parser("attachments", help="hose / shield / cable: learned vs nominal model")
    at.add_argument("--scenarios", default="hose,shield,cable")
    at.add_argument("--collect", action="store_true", help="collect anew even when data/attach_NAME exists")
    at.add_argument("--generator", choices=("uniform", "grid"), default="uniform")
    at.add_argument("--count", type=int, default=8000, help="uniform postures")
    at.add_argument("--values-per-joint", type=int, default=4, help="grid: values per joint")
    at.add_argument("--hidden", type=int, default=1500)
    at.add_argument("--postures", type=int, default=4, help="arms / postures of the behaviour test (<= 4)")
    at.add_argument("--seconds", type=float, default=15.0, help="drift observation")
    at.add_argument("--rate", type=float, default=5.0, help="ramp rate [N/s]")
    at.add_argument("--max-force", type=float, default=60.0)
    at.add_argument("--resume", action="store_true", help="skip scenarios already in --out")
    at.add_argument("--out", type=Path, default=None, help="default runs/experiments/attachments_<profile>.json")
    f5 = sub.add_parser("fig5", help="sensitivity map and directional forces")
    f5.add_argument("--model", default=None, help="default models/experiments/<profile>/uniform_1kg")
    f5.add_argument("--table4-thresholds", default=None, help="default models/table4/<profile>/thresholds_1kg.json")
    f5.add_argument("--grid", type=int, default=45)
    f5.add_argument("--vmax", type=float, default=0.0, help="colour scale top [N] (0: 99th percentile)")
    f5.add_argument("--seed", type=int, default=0)
    f5.add_argument("--verify", type=int, default=0, help="postures checked on the real-time stack")
    f5.add_argument("--rate", type=float, default=5.0)
    f5.add_argument("--max-force", type=float, default=60.0)
    f5.add_argument("--out", type=Path, default=None, help="default runs/experiments/fig5_<profile>.json")
    mo = sub.add_parser("models", help="uniform 0 kg / 1 kg datasets and models for drift and fig5")
    mo.add_argument("--collect", action="store_true")
    mo.add_argument("--count", type=int, default=4096, help="collect when fewer rows than this are there")
    mo.add_argument("--hidden", type=int, default=1500)
    dr = sub.add_parser("drift", help="posture change at rest without force")
    dr.add_argument("--postures", type=int, default=20)
    dr.add_argument("--seconds", type=float, default=60.0)
    dr.add_argument("--seed", type=int, default=21)
    dr.add_argument("--model-dir", default=None, help="default models/experiments/<profile>")
    dr.add_argument("--model", default="uniform_0kg")
    dr.add_argument("--scenario", default="")
    dr.add_argument("--arms-per-stack", type=int, default=0,
                    help="arms per real-time simulator, batches one after another (0: all at once)")
    dr.add_argument("--friction-mode", choices=("off", "aware", "admittance"), default=None,
                    help="default: the profile's settings")
    dr.add_argument("--thresholds", type=floats, default=None, help="[Nm], 6 comma-separated (default: the settings')")
    dr.add_argument("--thresholds-file", default="", help="a thresholds JSON (e.g. models/table4/ur5/thresholds_0kg.json)")
    dr.add_argument("--out", type=Path, default=None, help="default runs/experiments/drift_<rule>_<profile>.json")
    pl = sub.add_parser("payloads", help="unannounced payloads in payload mode estimated: absorbed without motion?")
    pl.add_argument("--arms", type=int, default=48)
    pl.add_argument("--seed", type=int, default=3)
    pl.add_argument("--out", type=Path, default=None)
    st = sub.add_parser("stability", help="in-process PID check of every scenario at random postures")
    st.add_argument("--postures", type=int, default=100)
    st.add_argument("--seed", type=int, default=11)
    fr = sub.add_parser("friction", help="drift and start force on an arm with joint friction: paper's rule vs friction-aware")
    fr.add_argument("--model", default=None, help="default models/experiments/<profile>/uniform_0kg")
    fr.add_argument("--thresholds", type=floats, default=None,
                    help="the low thresholds (friction-aware and paper_low) [Nm], 6 comma-separated (default: the settings')")
    fr.add_argument("--gain", type=floats, default=None,
                    help="beta of every rule [rad/(Nm s)], 6 comma-separated (default: the settings')")
    fr.add_argument("--postures", type=int, default=20)
    fr.add_argument("--seconds", type=float, default=60.0)
    fr.add_argument("--map-n", type=int, default=10, help="Fig. 5 map grid: n values of q2 x 2n of q3")
    fr.add_argument("--seed", type=int, default=3)
    fr.add_argument("--out", type=Path, default=None)
    rp = sub.add_parser("report", help="docs/attachments_results.md from runs/experiments/attachments_*.json (no simulation)")
    rp.add_argument("--profiles", default="ideal,ur5", help="comma-separated, side by side in this order")
    rp.add_argument("--out", type=Path, default=REPO_ROOT / "docs" / "attachments_results.md")
    rs = sub.add_parser("results", help="docs/handling_results.md from the JSONs in runs/experiments (no simulation)")
    rs.add_argument("--profiles", default="ideal,ur5", help="comma-separated, side by side in this order")
    rs.add_argument("--out", type=Path, default=REPO_ROOT / "docs" / "handling_results.md")
    rs.add_argument("--run-dir", type=Path, default=None, help="default runs/experiments")
    sub.add_parser("thresholds", help="Table IV thresholds on a running stack (see thresholds --help)", add_help=False)
    for name, sp in sub.choices.items():
        if name not in ("report", "results", "thresholds"):
            add_profile_arg(sp)
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["thresholds"]:
        return thresholds.main(argv[1:])
    a = build_parser().parse_args(argv)
    import signal
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))   # run the finally blocks: stop the stacks
    return {"attachments": cmd_attachments, "fig5": cmd_fig5, "drift": cmd_drift, "models": cmd_models, "report": cmd_report,
            "stability": cmd_stability, "friction": cmd_friction, "results": cmd_results, "payloads": cmd_payloads}[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
