"""Hand-guiding experiments against the real services: thresholds, attachments, Fig. 5, drift.

  python -m lab.handling models
      Uniform-posture datasets at 0 kg and 1 kg (lockstep stack + collector presets uniform_0kg and
      uniform_1kg, 15625 postures each, into data/uniform_{0,1}kg, shared with the learning report) and
      fixed ELMs (R = 1500) in models/experiments/ for `drift` and `fig5`. (A model on the paper's 4^6
      grid is accurate only at the grid values; docs/handling_results.md.)
  python -m lab.handling attachments [--scenarios none,hose,shield,cable] [--count 8000]
      For each scenario: a uniform dataset through a lockstep stack with --scenario NAME and the
      collector (data/attach_NAME_uniform; collected when missing or partial), a fixed ELM
      (lab.trainer) in models/attach/NAME, its test-split torque error against the nominal
      analytic model (shared/ur5/dh.static_torque), then on a real-time stack with that scenario (sim +
      PID + model server + interaction, one arm per posture): drift at rest over --seconds and the force
      of a ramp push at the first target update, with the learned model and with the nominal one
      (the interaction service with --model-source nominal). Writes runs/experiments/attachments.json, docs/img/attach_*.png.
  python -m lab.handling report
      Markdown tables of attachments.json (docs/attachments_results.md).
  python -m lab.handling stability [--postures 100]
      In-process PID check (default gains) of every scenario at random Table I postures.
  python -m lab.handling fig5 [--verify 4]
      Sensitivity map (Fig. 5a/b) and directional forces at two postures with the same flange position
      (Fig. 5c/d), offline from the interaction core's rule; --verify N map postures checked on the
      real-time stack. Writes runs/experiments/fig5.json, docs/img/handling_fig5*.png.
  python -m lab.handling drift --postures 20 --seconds 64
      Real-time stack with one arm per random Table I posture, model server + interaction, no force:
      the largest posture change per posture (goal < 1 mrad in 60 s). Exit 1 when a posture fails.

  python -m lab.handling thresholds --connect HUB --sampler-id s0 --model models/default/fixed_0kg --out T.json
      The paper's Table IV procedure (lab/handling/thresholds.py).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lab.handling import thresholds
from lab.handling.attachments import cmd_attachments, cmd_report, cmd_stability
from lab.handling.common import RUN_DIR, cmd_models
from lab.handling.measure import cmd_drift
from lab.handling.sensitivity import cmd_fig5
from shared.config import REPO_ROOT


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.handling", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    at = sub.add_parser("attachments", help="hose / shield / cable: learned vs nominal model")
    at.add_argument("--scenarios", default="hose,shield,cable")
    at.add_argument("--collect", action="store_true", help="collect anew even when data/attach_NAME exists")
    at.add_argument("--generator", choices=("uniform", "grid"), default="uniform")
    at.add_argument("--count", type=int, default=4096, help="uniform postures")
    at.add_argument("--values-per-joint", type=int, default=4, help="grid: values per joint")
    at.add_argument("--hidden", type=int, default=1500)
    at.add_argument("--postures", type=int, default=4, help="arms / postures of the behaviour test (<= 4)")
    at.add_argument("--seconds", type=float, default=15.0, help="drift observation")
    at.add_argument("--rate", type=float, default=5.0, help="ramp rate [N/s]")
    at.add_argument("--max-force", type=float, default=40.0)
    at.add_argument("--resume", action="store_true", help="skip scenarios already in --out")
    at.add_argument("--out", type=Path, default=RUN_DIR / "attachments.json")
    f5 = sub.add_parser("fig5", help="sensitivity map and directional forces")
    f5.add_argument("--model", default=str(REPO_ROOT / "models" / "experiments" / "uniform_1kg"))
    f5.add_argument("--table4-thresholds", default=str(REPO_ROOT / "models" / "table4" / "thresholds_1kg.json"))
    f5.add_argument("--grid", type=int, default=45)
    f5.add_argument("--vmax", type=float, default=0.0, help="colour scale top [N] (0: 99th percentile)")
    f5.add_argument("--seed", type=int, default=0)
    f5.add_argument("--verify", type=int, default=0, help="postures checked on the real-time stack")
    f5.add_argument("--rate", type=float, default=5.0)
    f5.add_argument("--max-force", type=float, default=60.0)
    f5.add_argument("--out", type=Path, default=RUN_DIR / "fig5.json")
    mo = sub.add_parser("models", help="uniform 0 kg / 1 kg datasets and models for drift and fig5")
    mo.add_argument("--collect", action="store_true")
    mo.add_argument("--count", type=int, default=4096, help="collect when fewer rows than this are there")
    mo.add_argument("--hidden", type=int, default=1500)
    dr = sub.add_parser("drift", help="posture change at rest without force")
    dr.add_argument("--postures", type=int, default=20)
    dr.add_argument("--seconds", type=float, default=60.0)
    dr.add_argument("--seed", type=int, default=21)
    dr.add_argument("--model-dir", default=str(REPO_ROOT / "models" / "experiments"))
    dr.add_argument("--model", default="uniform_0kg")
    dr.add_argument("--scenario", default="")
    dr.add_argument("--out", type=Path, default=RUN_DIR / "drift.json")
    st = sub.add_parser("stability", help="in-process PID check of every scenario at random postures")
    st.add_argument("--postures", type=int, default=100)
    st.add_argument("--seed", type=int, default=11)
    rp = sub.add_parser("report", help="markdown tables of the attachments results")
    rp.add_argument("--out", type=Path, default=RUN_DIR / "attachments.json")
    sub.add_parser("thresholds", help="Table IV thresholds on a running stack (see thresholds --help)", add_help=False)
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["thresholds"]:
        return thresholds.main(argv[1:])
    a = p.parse_args(argv)
    import signal
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))   # run the finally blocks: stop the stacks
    return {"attachments": cmd_attachments, "fig5": cmd_fig5, "drift": cmd_drift, "models": cmd_models, "report": cmd_report,
            "stability": cmd_stability}[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
