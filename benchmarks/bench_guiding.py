"""Guiding benchmark: what a person feels, per robot profile and guiding rule.

    python -m benchmarks.bench_guiding --json runs/bench_guiding.json [--profiles ideal ur5]
        [--rules settings|paper|aware|admittance ...] [--postures 12] [--realtime-postures 4]
        [--realtime-only] [--markdown docs/guiding_results.md [--plot docs/img/guiding_push.png]] [--from-json]

In lockstep, in process, on the services' own cores (lab.handling.friction.GuidedArms: simulator,
PID and interaction core in the services' order; bit-reproducible), with the nominal analytic
model as the torque model (on the friction profiles its error is the sensing gain error) and each
rule's settings from the profile's deploy/config file (``settings``: the file as it stands; the
other rules: the file with that friction mode and, where the file is for another rule, the rule's
own defaults). ``--postures`` postures uniform in Table I (seeded), each pushed along +x, +y and -z
(one arm per push), every arm entered moving and left to settle for 1 s first. Figures per profile
and rule:

* ``follow_m``: median flange travel along a 30 N step push held 1 s, 3 s after it began;
* ``stopped_fraction``: share of pushes after which the flange moves < 1 mm over the last 1.5 s of
  the 3 s; ``overshoot_m``: median travel along the push after the release;
* ``start_ratio_median`` / ``_p90``: ramp force (5 N/s) at which the flange has moved 1 mm along the
  push, over the passive friction floor (min_i tau_s,i / |J_i^T d|: lab.handling.friction); the ramp
  goes to twice the highest floor of its direction (at least 80 N), and an arm that has not started
  by then counts as infinite; None on a profile without friction;
* ``keep_moving_ratio_median``: force that still keeps a started arm moving (the ramp turned down
  at the same rate until the flange stops) over the kinetic floor (tau_c instead of tau_s);
* ``speed_per_newton``: median flange speed along the push over the last 0.3 s of the step push,
  per N above the floor [m/s/N];
* ``drift_max_mrad``: the largest joint motion of 20 other postures in 60 s at rest, no force,
  sensing noise as the profile has it.

``--realtime-postures N`` (``--realtime-only``: added to the runs of an existing ``--json``; the
real-time stack wants a quiet machine): the same step push on N of the postures along +x on a real-time stack
(simulator, PID, interaction with the rule's settings in services, the virtual human service's push),
``follow_m`` and ``stopped_fraction`` beside the lockstep figures of the same pushes.

Goals (the issue; measured, not asserted): ur5 follow >= 0.15 m, stopped 1.0 with overshoot <= 5 mm,
start ratio median <= 1.2 and p90 <= 1.5, keep-moving ratio <= 0.5, drift <= 1 mrad; ideal follow
>= 0.18 m, stopped 1.0, drift <= 1 mrad; real time within 20 % of lockstep.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
from pathlib import Path

import numpy as np

from lab.handling.guiding import DIRECTIONS, RULES, log, markdown, plot, realtime_check, run_rule


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--profiles", nargs="+", default=["ideal", "ur5"])
    ap.add_argument("--rules", nargs="+", default=["settings"], choices=RULES)
    ap.add_argument("--postures", type=int, default=12)
    ap.add_argument("--drift-postures", type=int, default=20)
    ap.add_argument("--drift-s", type=float, default=60.0)
    ap.add_argument("--realtime-postures", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--markdown", default="", help="write the results page here (e.g. docs/guiding_results.md)")
    ap.add_argument("--plot", default="docs/img/guiding_push.png", help="with --markdown: the plot")
    ap.add_argument("--from-json", action="store_true", help="only render --markdown from an existing --json")
    ap.add_argument("--realtime-only", action="store_true",
                    help="add the real-time check (--realtime-postures) to the runs of an existing --json")
    a = ap.parse_args(argv)
    if a.from_json:
        return render(json.loads(Path(a.json).read_text()), a)
    if a.realtime_only:
        results = json.loads(Path(a.json).read_text())
        for r in results["runs"].values():
            postures = np.asarray(r["per_push"]["q"])[:: len(DIRECTIONS)][: a.realtime_postures]
            r["realtime"] = realtime_check(r["profile"], r["rule"], postures, r["per_push"])
            Path(a.json).write_text(json.dumps(results, indent=1, default=float))
        results["command_realtime"] = "python -m benchmarks.bench_guiding " + shlex.join(sys.argv[1:] if argv is None else argv)
        Path(a.json).write_text(json.dumps(results, indent=1, default=float))
        return render(results, a)
    log(f"{os.cpu_count()} CPUs, load {os.getloadavg()}")
    results = {"command": "python -m benchmarks.bench_guiding " + shlex.join(sys.argv[1:] if argv is None else argv),
               "machine": f"{os.cpu_count()} CPUs, {platform.processor() or platform.machine()}", "runs": {}}
    out = Path(a.json)
    for profile in a.profiles:
        for rule in a.rules:
            r = run_rule(profile, rule, a)
            results["runs"][f"{profile}/{rule}"] = r
            log(f"[{profile} {rule}] " + ", ".join(f"{k} {r[k]:.4g}" if isinstance(r[k], float) else f"{k} {r[k]}"
                                                   for k in ("follow_m", "stopped_fraction", "overshoot_m",
                                                             "start_ratio_median", "start_ratio_p90",
                                                             "keep_moving_ratio_median", "speed_per_newton",
                                                             "drift_max_mrad", "wall_s")))
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(results, indent=1, default=float))
    return render(results, a) if a.markdown else 0


def render(results: dict, a) -> int:
    if not a.markdown:
        return 0
    from shared.config import REPO_ROOT
    md = Path(a.markdown)
    img = Path(a.plot)
    plot(results, img if img.is_absolute() else REPO_ROOT / img)
    rel = os.path.relpath(img if img.is_absolute() else REPO_ROOT / img, (md if md.is_absolute() else REPO_ROOT / md).parent)
    md.write_text(markdown(results, rel))
    log(f"wrote {md} and {img}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
