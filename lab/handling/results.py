"""The hand-guiding results page (docs/handling_results.md), rendered from runs/experiments/*.json.

No simulation: every number on the page comes from a JSON that one of the experiment commands wrote
(python -m lab.handling thresholds | fig5 | drift | friction | attachments), the robot profiles side by
side. Each section names the command that writes its JSON, the model and the machine load recorded
in it; a JSON that is not there renders as a line naming the command that writes it.

    python -m lab.handling results [--profiles ideal,ur5] [--out docs/handling_results.md]

The renderers take a dict {file stem: parsed JSON or None} (``load_runs``), so the tests feed them
hand-made dicts.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.handling.attachments import summary_rows
from lab.handling.common import IMG_DIR, RUN_DIR
from lab.handling.friction import markdown as friction_markdown
from shared.config import REPO_ROOT

# Paper Table IV [Nm], per payload [kg]: joints 1..6.
PAPER_TABLE4 = {0.0: (4.5, 2.7, 1.0, 0.5, 0.3, 0.2), 1.0: (5.2, 3.5, 1.2, 0.7, 0.4, 0.2),
                3.0: (5.2, 5.5, 2.0, 1.0, 0.6, 0.3), 5.0: (6.0, 6.0, 2.5, 1.3, 1.0, 0.5)}
DRIFT_RULES = {"paper": "paper's rule, the settings' thresholds",
               "paper-table4": "paper's rule, Table IV thresholds (0 kg)",
               "aware": "friction-aware rule, the settings' thresholds",
               "admittance": "admittance law, the settings' thresholds"}
# The drift runs the page expects per profile (others found in the run directory are shown too).
EXPECTED_DRIFT = {"ideal": ("paper",), "ur5": ("paper", "paper-table4", "aware")}
MAP_NAMES = {"settings": "rule, the settings' thresholds", "table4": "rule, Table IV 1 kg thresholds",
             "floor": "passive friction floor"}
DEMO_POSTURE = (1.0, -1.2, 1.9, -1.5, 0.3, 0.2)


@dataclass(frozen=True)
class ResultsConfig:
    """`python -m lab.handling results`."""
    profiles: str = field(default="ideal,ur5", metadata={"help": "comma-separated, side by side in this order"})
    out: Path = field(default=REPO_ROOT / "docs" / "handling_results.md", metadata={"help": "the page"})
    run_dir: Path | None = field(default=None, metadata={"help": "default runs/experiments"})


# --- small helpers --------------------------------------------------------------------------------
def rel(path) -> str:
    """A path as the page shows it: relative to the repository when inside it."""
    p = str(path)
    root = str(REPO_ROOT).rstrip("/") + "/"
    return p[len(root):] if p.startswith(root) else p


def fmt(x, digits: int = 2) -> str:
    """A number for a table cell ("-" for None / nan, "inf" for infinity)."""
    if x is None:
        return "-"
    x = float(x)
    if math.isnan(x):
        return "-"
    if math.isinf(x):
        return "inf"
    return f"{x:.{digits}f}"


def fmt_nm(x) -> str:
    """A threshold or torque error [Nm]: 2 decimals, 3 significant digits below 0.1."""
    x = float(x)
    return f"{x:.2f}" if abs(x) >= 0.1 or x == 0 else f"{x:.2g}"


def load_text(load) -> str:
    """The recorded 1-min load average: "4.1" or "4.1 -> 5.2" (start and end of the run)."""
    if load is None:
        return "not recorded"
    if isinstance(load, (list, tuple)):
        return " -> ".join(str(x) for x in load) if load else "not recorded"
    return str(load)


def profile_sections(out: list, runs: dict, profiles, stem: str, command):
    """Append each profile's heading to out and yield (profile, JSON) where runs has <stem>_<profile>;
    where it has not, append the line naming command(profile) instead."""
    for p in profiles:
        r = runs.get(f"{stem}_{p}")
        out += [f"### `{p}`", ""]
        if not r:
            out += [missing(f"{stem}_{p}", command(p)), ""]
            continue
        yield p, r


def missing(stem: str, command: str) -> str:
    return f"*`runs/experiments/{stem}.json` is not there; `{command}` writes it.*\n"


def table(header, rows) -> list:
    return ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"] + \
           ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]


def load_runs(run_dir: Path = RUN_DIR) -> dict:
    """{stem: parsed JSON} of every *.json in run_dir (a file that does not parse: None)."""
    runs = {}
    for path in sorted(Path(run_dir).glob("*.json")):
        try:
            runs[path.stem] = json.loads(path.read_text())
        except (OSError, ValueError):
            runs[path.stem] = None
    return runs


# --- commands ---------------------------------------------------------------------------------------
def cmd_table4(profile: str) -> str:
    return f"python -m lab.handling thresholds --profile {profile}"


def cmd_fig5(profile: str, verify: int = 4) -> str:
    return f"python -m lab.handling fig5 --profile {profile}" + (f" --verify {verify}" if verify else "")


def cmd_drift(profile: str, rule: str, d: dict | None = None) -> str:
    """The command that writes drift_<rule>_<profile>.json; with the JSON, its non-default flags
    (--postures, --seconds, --arms-per-stack: the JSON records them)."""
    mode = "off" if rule.startswith("paper") else rule.split("-")[0]
    c = f"python -m lab.handling drift --profile {profile} --friction-mode {mode}"
    if rule.endswith("-table4"):
        c += f" --thresholds-file models/table4/{profile}/thresholds_0kg.json"
    if d:
        if len(d.get("postures", [])) not in (0, 20):
            c += f" --postures {len(d['postures'])}"
        if d.get("seconds", 60.0) != 60.0:
            c += f" --seconds {d['seconds']:g}"
        per = d.get("arms_per_stack")
        if per and per < len(d.get("postures", [])):
            c += f" --arms-per-stack {per}"
    return c


def cmd_friction(profile: str, r: dict | None = None) -> str:
    """The command that writes friction_<profile>.json; with the JSON, its non-default flags."""
    c = f"python -m lab.handling friction --profile {profile}"
    if r:
        if r.get("seed", 3) != 3:
            c += f" --seed {r['seed']}"
        if len(r.get("drift_postures", [])) not in (0, 20):
            c += f" --postures {len(r['drift_postures'])}"
        if r.get("drift_s", 60.0) != 60.0:
            c += f" --seconds {r['drift_s']:g}"
    return c


def cmd_attachments(profile: str) -> str:
    return f"python -m lab.handling attachments --profile {profile}"


def drift_verdict(d: dict, goal_mrad: float = 1.0, goal_s: float = 60.0) -> str:
    """met / not met against < goal_mrad at every posture over goal_s simulated seconds; a run whose
    simulator fell below 0.9 of real time or braked is said to be not valid."""
    dr = 1e3 * np.asarray(d["drift_rad"], float)
    valid = bool(d.get("realtime_valid"))
    why = "" if valid else " (run not valid: real-time factor below 0.9 or brake events)"
    if (dr >= goal_mrad).any():
        return "not met" + why
    if d.get("sim_s", 0.0) < goal_s:
        return f"met for {d.get('sim_s', 0.0):.1f} s simulated only" + why
    return "met" + why


# --- sections -------------------------------------------------------------------------------------
def section_goals(runs: dict, profiles) -> list:
    """The friction goals on ur5 (drift < 1 mrad in 60 s at 20 postures; median start force over the
    Fig. 5 map <= 1.5 x the passive floor), met or not, from the drift and friction JSONs."""
    if "ur5" not in profiles:
        return []
    out = ["## Goals on `ur5` (friction, current-based torque sensing with noise)", ""]
    rows = []
    d = runs.get("drift_aware_ur5")
    if d:
        dr = 1e3 * np.asarray(d["drift_rad"], float)
        rows.append(["drift at rest < 1 mrad, 60 s, 20 random postures (real-time stack)", "friction-aware",
                     f"max {fmt(dr.max(), 3)} mrad, {int((dr >= 1.0).sum())} of {dr.size} postures > 1 mrad, "
                     f"{fmt(d.get('sim_s'), 1)} s simulated, {d.get('target_updates', '-')} target updates, real-time "
                     f"factor {fmt(d.get('realtime_factor'))}", drift_verdict(d)])
    else:
        rows.append(["drift at rest (real-time stack)", "friction-aware", missing("drift_aware_ur5", cmd_drift("ur5", "aware")).strip(), "-"])
    f = runs.get("friction_ur5")
    if f and "aware" in f.get("rules", {}):
        a = f["rules"]["aware"]
        rows.append(["drift at rest < 1 mrad, 60 s, 20 random postures (in process)", "friction-aware",
                     f"max {fmt(a['drift_max_mrad'], 3)} mrad, {a['drifting_postures']} of {len(f['drift_postures'])} "
                     f"postures > 1 mrad, {f['drift_s']:g} s", "met" if a["drifting_postures"] == 0 else "not met"])
        rows.append(["median start force over the Fig. 5 map <= 1.5 x passive floor (in process)", "friction-aware",
                     f"{fmt(a['ratio_median'])} x (start {fmt(a['start_force_median_n'], 1)} N, floor "
                     f"{fmt(f['floor_median_n'], 1)} N, {len(f['map_postures'])} postures)",
                     "met" if a["ratio_median"] <= 1.5 else "not met"])
        rows.append(["how far below the floor", "friction-aware",
                     f"p10 {fmt(a['ratio_p10'])} x, {100 * a.get('below_floor_frac', 0):.0f} % of the postures start below "
                     f"the floor; the median does {'' if a['ratio_median'] < 1 else 'not '}get below it", "-"])
    else:
        rows.append(["start force / passive floor", "friction-aware", missing("friction_ur5", cmd_friction("ur5")).strip(), "-"])
    out += table(["goal", "rule", "measured", "verdict"], rows)
    src = []
    if d:
        src.append(f"runs/experiments/drift_aware_ur5.json (`{cmd_drift('ur5', 'aware', d)}`, model "
                   f"`{rel(d.get('model', '?'))}`, load average {load_text(d.get('load_avg'))})")
    if f:
        src.append(f"runs/experiments/friction_ur5.json (`{cmd_friction('ur5', f)}`, model `{rel(f.get('model', '?'))}`, "
                   f"load average {load_text(f.get('load_avg'))})")
    if src:
        out += ["", "From " + " and ".join(src) + "; the sections below have the details."]
    return out + [""]


def section_table4(runs: dict, profiles) -> list:
    out = ["## Table IV: thresholds", "",
           "The paper's procedure (lab/handling/thresholds.py): a lockstep stack of the profile, the simulator's "
           "payload = the model's, ten fixed postures (eight uniform in Table I, seed 7, one with upper arm and "
           "forearm near horizontal, one with the arm near vertical), the PID settles (|qd| < 1e-4 rad/s for "
           "300 ticks), threshold = the largest |tau_hat(q) - tau| per joint. Cells: threshold (median over "
           "the ten postures) [Nm].", ""]
    have = {p: runs.get(f"table4_{p}") for p in profiles}
    cols, getters = [], []
    for p in profiles:
        r = have[p]
        if not r:
            continue
        for name, m in sorted(r["models"].items(), key=lambda kv: kv[1]["payload_kg"]):
            cols.append(f"{p} {m['payload_kg']:g} kg")
            getters.append((m["thresholds_nm"], m.get("median_error_nm")))
    payloads = sorted({m["payload_kg"] for r in have.values() if r for m in r["models"].values()} & set(PAPER_TABLE4)) or [0.0, 1.0]
    if cols:
        rows = []
        for j in range(6):
            row = [str(j + 1)]
            for thr, med in getters:
                row.append(fmt_nm(thr[j]) + (f" ({fmt_nm(med[j])})" if med else ""))
            row += [f"{PAPER_TABLE4[pk][j]:g}" for pk in payloads]
            rows.append(row)
        out += table(["joint", *cols, *(f"paper {pk:g} kg" for pk in payloads)], rows)
        out.append("")
        lines = []
        for p in profiles:
            r = have[p]
            if not r:
                continue
            thr = np.array([m["thresholds_nm"] for m in r["models"].values()], float)
            paper = np.array([PAPER_TABLE4[m["payload_kg"]] for m in r["models"].values() if m["payload_kg"] in PAPER_TABLE4], float)
            j1, j6 = thr[:, 0], thr[:, 5]
            text = (f"`{p}`: J1 {fmt_nm(j1.min())}-{fmt_nm(j1.max())} Nm, J6 {fmt_nm(j6.min())}-{fmt_nm(j6.max())} Nm "
                    f"(paper: J1 4.5-6 Nm, J6 0.2-0.5 Nm)")
            if len(paper) == len(thr):
                ratio = thr / paper
                text += (f"; ours / paper per joint and payload: J1 {fmt_nm(ratio[:, 0].min())}-{fmt_nm(ratio[:, 0].max())}, "
                         f"J2-J5 {fmt_nm(ratio[:, 1:5].min())}-{fmt_nm(ratio[:, 1:5].max())}, J6 {fmt_nm(ratio[:, 5].min())}-"
                         f"{fmt_nm(ratio[:, 5].max())}")
            models_ = ", ".join(f"`models/experiments/{p}/{n}`" for n in r["models"])
            text += (f". Models {models_} (fixed ELMs, `python -m lab.handling models --profile {p}`); "
                     f"thresholds files {', '.join('`' + rel(m['file']) + '`' for m in r['models'].values() if m.get('file'))}; "
                     f"load average {load_text(r.get('load_avg'))}. Command: `{cmd_table4(p)}`.")
            lines.append("* " + text)
        out += lines
        out += _table4_per_posture(have, profiles)
    for p in profiles:
        if not have[p]:
            out.append(missing(f"table4_{p}", cmd_table4(p)).strip())
    return out + [""]


def _table4_per_posture(have: dict, profiles) -> list:
    """Table IV the other way: thresholds per posture from the friction band model (when the run
    had one): band(q, payload) + the margin the errors needed over it."""
    cols = [(p, m) for p in profiles if have[p] for m in sorted(have[p]["models"].values(), key=lambda m: m["payload_kg"])
            if "per_posture_median_nm" in m]
    if not cols:
        return []
    out = ["", "Per posture (`--band-model`, the profile's `models/experiments/<profile>/friction_band`): threshold = "
           "band(q, payload) + margin, the margin per joint the largest excess of an error over the band at its "
           "posture. Cells: median over the ten postures (min-max); margin.", ""]
    rows = []
    for j in range(6):
        row = [str(j + 1)]
        for p, m in cols:
            row.append(f"{fmt_nm(m['per_posture_median_nm'][j])} ({fmt_nm(m['per_posture_min_nm'][j])}-"
                       f"{fmt_nm(m['per_posture_max_nm'][j])}); {fmt_nm(m['band_margin_nm'][j])}")
        rows.append(row)
    out += table(["joint", *(f"{p} {m['payload_kg']:g} kg: band + margin; margin" for p, m in cols)], rows)
    return out


def _map_rows(res: dict) -> list:
    rows = []
    for key, m in res.items():
        if not key.startswith("map_") or not isinstance(m, dict):
            continue
        name = key[4:]
        thr = ", ".join(fmt_nm(x) for x in m.get("thresholds_nm", []))
        for part, label in (("pos", "sin q3 > 0"), ("neg", "sin q3 < 0")):
            s = m.get(part)
            if s:
                rows.append([MAP_NAMES.get(name, name), thr, label, s["n"], fmt(s["min_n"]), fmt(s["median_n"]),
                             fmt(s["max_n"]), f"{100 * s.get('zero_frac', 0):.1f} %"])
    return rows


def section_fig5(runs: dict, profiles, img: str = "img") -> list:
    out = ["## Fig. 5: sensitivity", "",
           "Downward force at the flange that starts a posture update over a 45 x 90 grid of (q2, q3) inside "
           "Table I, q1, q4, q5, q6 fixed, the 1 kg model with 1 kg in the simulator (a, b), and the force per "
           "direction at two postures with the same flange position (c, d). Frictionless, the force follows "
           "offline from the interaction core's rule (the model's residual against the exact static torque and "
           "the flange Jacobian: lab/handling/sensitivity.py), checked by pushes on the real-time stack. With "
           "friction the measured torque at rest lies anywhere in the stiction band, so no offline rule gives "
           "the start force: the map is the passive friction floor min_i tau_s,i / |(J^T d)_i|, and the start "
           "force is measured in process (section \"Friction\").", ""]
    for p, r in profile_sections(out, runs, profiles, "fig5", cmd_fig5):
        verify = r.get("verify") or {}
        out += [f"Command: `{cmd_fig5(p, len(verify.get('postures', [])))}`; model `{rel(r.get('model', '?'))}` "
                f"({r.get('payload_kg', '?')} kg), wrist q1, q4, q5, q6 = {r.get('wrist')}, settings' thresholds "
                f"{r.get('settings_thresholds_nm')} Nm, stiction {r.get('stiction_nm')} Nm; load average "
                f"{load_text(r.get('load_avg'))}.", "",
                f"![Fig. 5a/b, {p}]({img}/handling_fig5ab_{p}.png)", ""]
        rows = _map_rows(r)
        if rows:
            out += table(["map", "thresholds [Nm]", "part", "postures", "min [N]", "median [N]", "max [N]", "moves at 0 N"], rows)
            out.append("")
        friction = max(r.get("stiction_nm") or [0]) > 0
        if friction and any(k in r for k in ("map_settings", "map_table4")):
            out += ["(On this profile the rule's rows ignore the stiction band: they are not start forces.)", ""]
        meas = r.get("measured")
        if meas:
            fr = runs.get(f"friction_{p}") or {}
            out += [f"Panels (e, f): the start force measured in process (friction experiment, runs/experiments/friction_{p}.json, "
                    f"model `{rel(fr.get('model', '?'))}`, rule `{meas.get('rule')}`, {meas.get('n')} map postures): "
                    f"start force / passive floor median {fmt(meas.get('ratio_median'))}, p10 {fmt(meas.get('ratio_p10'))}, "
                    f"p90 {fmt(meas.get('ratio_p90'))}.", ""]
        pair = r.get("pair") or {}
        prow = []
        for key, s in pair.items():
            if ":" not in key or not isinstance(s, dict):
                continue
            plane, posture = key.split(":", 1)
            prow.append([plane, posture, fmt(s.get("min_n")), fmt(s.get("median_n")), fmt(s.get("max_n")),
                         fmt(s.get("floor_min_n")), fmt(s.get("floor_median_n"))])
        if prow:
            qa, qb = np.round(pair.get("q_a", []), 2).tolist(), np.round(pair.get("q_b", []), 2).tolist()
            out += [f"![Fig. 5c/d, {p}]({img}/handling_fig5cd_{p}.png)", "",
                    f"Postures A = {qa}, B = {qb}, flange at {np.round(pair.get('flange_m', []), 3).tolist()} m.", ""]
            out += table(["plane", "posture", "rule min [N]", "median [N]", "max [N]", "floor min [N]", "floor median [N]"], prow)
            out.append("")
        if verify:
            vrow = []
            for q, pr, fl, me, dr in zip(verify["postures"], verify.get("predicted_n", []), verify.get("floor_n", []),
                                         verify.get("measured_n", []), verify.get("drifting", [])):
                vrow.append([f"q2 = {q[1]:.3f}, q3 = {q[2]:.3f}", fmt(pr if pr is None or pr >= 0 else None),
                             fmt(fl), fmt(me), "yes" if dr else "no"])
            out += [f"Real-time stack: {len(vrow)} map postures pushed down at {verify.get('rate_n_per_s', '?')} N/s, force at "
                    f"the first target update; real-time factor {fmt(verify.get('realtime_factor'))}"
                    f"{'' if verify.get('realtime_valid') else ' (below 0.9)'}, load average {load_text(verify.get('load_avg'))}.", ""]
            out += table(["posture", "offline rule [N]", "passive floor [N]", "real-time stack [N]", "moved before the push"], vrow)
            out.append("")
    return out


def drift_row(d: dict) -> list:
    dr = 1e3 * np.asarray(d["drift_rad"], float)
    thr = ", ".join(fmt_nm(x) for x in d.get("thresholds_nm", []))
    valid = "" if d.get("realtime_valid") else " (not valid)"
    ev = d.get("sim_events")
    events = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in ev.items()) if ev else "not recorded"
    return [f"`{d['profile']}`", DRIFT_RULES.get(d.get("rule"), d.get("rule")), thr, f"`{rel(d.get('model', '?'))}`",
            fmt(dr.max(), 3), fmt(float(np.percentile(dr, 90)), 3), f"{int((dr >= 1.0).sum())} of {dr.size}",
            fmt(max(d.get("flange_mm") or [float("nan")]), 3),
            fmt(d.get("sim_s"), 1), d.get("arms_per_stack", dr.size), d.get("target_updates", "-"),
            fmt(d.get("realtime_factor")) + valid, events, load_text(d.get("load_avg"))]


def section_drift(runs: dict, profiles) -> list:
    out = ["## Drift at rest", "",
           "Real-time stack of the profile at 500 Hz with one arm per random Table I posture "
           "(`uniform_postures(20, seed=21)`), all in one simulator or in batches one after another "
           "(`--arms-per-stack`), the PID, the model server and one interaction service on the profile's settings (deploy/config/handling.toml for `ur5`, handling-ideal.toml for "
           "`ideal`), no force; the largest |q(t) - q(0)| per posture over the observation (`--seconds` of wall time; "
           "the simulated time is in the table; lab/handling/measure.py). "
           "A run is valid when the simulator kept >= 0.9 of wall time and had no brake events.", ""]
    rows, cmds, missed = [], [], []
    for p in profiles:
        rules = list(EXPECTED_DRIFT.get(p, ("paper",)))
        rules += sorted(k[len("drift_"):-len(p) - 1] for k in runs if k.startswith("drift_") and k.endswith(f"_{p}")
                        and k[len("drift_"):-len(p) - 1] not in rules)
        for rule in rules:
            d = runs.get(f"drift_{rule}_{p}")
            if d:
                rows.append(drift_row(d))
                cmds.append(f"* `{p}`, {DRIFT_RULES.get(rule, rule)}: `{cmd_drift(p, rule, d)}`")
            else:
                missed.append(missing(f"drift_{rule}_{p}", cmd_drift(p, rule)).strip())
    if rows:
        out += table(["profile", "rule", "thresholds [Nm]", "model", "max [mrad]", "p90 [mrad]", "postures > 1 mrad",
                      "flange moved, end vs start, max [mm]", "simulated [s]", "arms per simulator", "target updates", "real-time factor", "simulator events",
                      "load average"], rows)
        out += ["", "Commands:", ""] + cmds
    out += missed
    return out + [""]


def _relativized(res: dict) -> dict:
    return dict(res, model=rel(res.get("model", "?")))


def section_friction(runs: dict, profiles) -> list:
    out = ["## Friction: the paper's rule against the friction-aware rule", "",
           "In process (lab/handling/friction.py): the simulator, PID and interaction cores of the services in one "
           "lockstep loop, the same postures for every rule: drift at rest at 20 random postures, the start force "
           "of a downward ramp at the Fig. 5 map postures against the passive friction floor, the keep-moving "
           "force against the kinetic floor, and the demo push. \"paper, Table IV-like thresholds\": the paper's "
           "rule with 1.1 x the largest rest error over these postures (the Table IV idea); \"paper, low "
           "thresholds\": the paper's rule with the friction-aware rule's thresholds.", ""]
    for p, r in profile_sections(out, runs, profiles, "friction", cmd_friction):
        out += [friction_markdown(_relativized(r)),
                f"Command: `{cmd_friction(p, r)}`; load average {load_text(r.get('load_avg'))} (in process, lockstep: the "
                f"load changes the run time only).", ""]
    return out


def section_demo(runs: dict, profiles) -> list:
    out = ["## Hand-guiding demo push", "",
           "The demo's push (deploy/config/handling*.toml `[push]`: a 30 N step along +x for 1 s, then 3 s "
           f"without force) at the demo posture {list(DEMO_POSTURE)}, in process on the profile (friction "
           "experiment): how far the flange followed along the push and whether it stopped (moved < 1 mm over "
           "the last 1.5 s). The same push on the real-time stack: `deploy/demo_handling.sh` (`AHL_PROFILE=ideal` "
           "for the ideal arm; exit 0 when the arm followed >= 2 cm and stopped; it writes no JSON).", ""]
    rows, missed = [], []
    names = {"paper": "paper, Table IV-like thresholds", "paper_low": "paper, low thresholds", "aware": "friction-aware"}
    for p in profiles:
        r = runs.get(f"friction_{p}")
        if not r:
            missed.append(missing(f"friction_{p}", cmd_friction(p)).strip())
            continue
        for rule, x in r.get("rules", {}).items():
            rows.append([f"`{p}`", names.get(rule, rule), fmt(100 * x["demo_follow_at_release_m"], 1),
                         fmt(100 * x["demo_follow_final_m"], 1), "yes" if x["demo_stopped"] else "no",
                         fmt(1e3 * x.get("demo_moved_late_m", float("nan")), 2), f"`{rel(r.get('model', '?'))}`",
                         load_text(r.get("load_avg"))])
    if rows:
        out += table(["profile", "rule", "followed at release [cm]", "followed, end [cm]", "stopped",
                      "moved in the last 1.5 s [mm]", "model", "load average"], rows)
        out.append("")
    out += missed
    return out + [""]


def section_attachments(runs: dict, profiles) -> list:
    out = ["## Attachments (hose, shield, cable)", "",
           "Learned model against the nominal analytic gravity compensation, per profile: "
           "[attachments_results.md](attachments_results.md) (`python -m lab.handling report`; the JSONs: "
           "`python -m lab.handling attachments --profile P`). Summary, four postures per scenario on the real-time "
           "stack; learned = models/attach/<profile>/<scenario> (fixed ELM on data/<profile>/attach_<scenario>_uniform), "
           "nominal = the analytic model without the attachment:", ""]
    res = {p: runs[f"attachments_{p}"] for p in profiles if runs.get(f"attachments_{p}")}
    missed = [missing(f"attachments_{p}", cmd_attachments(p)).strip() for p in profiles if p not in res]
    rows = [[f"`{r['profile']}`", r["scenario"], r["model"], f"{r['drifting']} of {r['postures']}", fmt(r["max_drift_mrad"], 3),
             fmt(r["median_force_n"], 1), f"{100 * r['over_threshold_frac']:.1f} %", load_text(r["load_avg"])]
            for r in summary_rows(res)]
    if rows:
        out += table(["profile", "scenario", "model", "postures drifting > 1 mrad", "max drift [mrad]",
                      "median force at the first update, postures at rest [N]", "test postures with an error above T",
                      "load average after the scenario"], rows)
        out.append("")
    out += missed
    return out + [""]


def section_benchmarks(runs: dict) -> list:
    b = runs.get("bench_handling")
    out = ["## Benchmarks", ""]
    cmd = "python -m benchmarks.bench_handling --out runs/experiments/bench_handling.json"
    if not b:
        return out + [missing("bench_handling", cmd), ""]
    rows = []
    ql = b.get("query_latency") or {}
    if ql:
        rows.append(["model-server query, one posture, p50 / p99 [us]", f"{fmt(ql.get('model_server_p50_us'), 0)} / "
                     f"{fmt(ql.get('model_server_p99_us'), 0)}"])
        rows.append(["raw Zenoh query round trip, p50 / p99 [us]", f"{fmt(ql.get('raw_zenoh_p50_us'), 0)} / "
                     f"{fmt(ql.get('raw_zenoh_p99_us'), 0)}"])
        if ql.get("raw_zenoh_p50_us") and ql.get("model_server_p50_us"):
            rows.append(["model server p50 / raw p50", fmt(ql["model_server_p50_us"] / ql["raw_zenoh_p50_us"], 2)])
        if ql.get("server_handle_p50_us") is not None:
            rows.append(["the server's own time per query (its stats), p50 / p99 [us]",
                         f"{fmt(ql.get('server_handle_p50_us'), 0)} / {fmt(ql.get('server_handle_p99_us'), 0)}"])
    aip = b.get("answer_in_process") or {}
    if aip:
        rows.append(["the same answer in process, back to back / with 0.3 ms pauses, p50 [us]",
                     f"{fmt(aip.get('back_to_back_p50_us'), 0)} / {fmt(aip.get('paused_p50_us'), 0)}"])
    ip = b.get("in_process") or {}
    for k, v in ip.items():
        rows.append([f"in process: {k}", fmt(v, 3) if isinstance(v, (int, float)) else str(v)])
    pu = b.get("push_to_first_update") or {}
    if pu:
        rows.append([f"push onset -> first target, {pu.get('pushes')} pushes of {pu.get('force_n')} N: wall median / max [ms]",
                     f"{fmt(pu.get('wall_ms_median'), 1)} / {fmt(pu.get('wall_ms_max'), 1)}"])
        rows.append(["the same, simulated time median / max [ms]", f"{fmt(pu.get('sim_ms_median'), 1)} / {fmt(pu.get('sim_ms_max'), 1)}"])
    st = b.get("interaction_stats") or {}
    if st:
        rows.append(["interaction tick p50 / p99 [us]", f"{fmt(st.get('tick_p50_us'), 0)} / {fmt(st.get('tick_p99_us'), 0)}"])
    out += table(["measure", "result"], rows)
    return out + ["", f"Command: `{cmd}`; model `{b.get('models', 'models/default/fixed_0kg')}`; load average "
                      f"{load_text(b.get('load_avg'))}.", ""]


def render(runs: dict, profiles=("ideal", "ur5"), img: str = "img") -> str:
    """The whole page from {stem: JSON}."""
    profiles = tuple(profiles)
    head = ["# Adaptive handling: results", "",
            f"Robot profiles {', '.join(f'`{p}`' for p in profiles)} side by side (shared/ur5/profiles.py: `ideal` is "
            "frictionless with near-noiseless torques; `ur5` has joint Coulomb, stiction and viscous friction, "
            "current-based torque sensing with noise, quantisation and a filter, and command latency). Every number "
            "below comes from a JSON in runs/experiments/ that the named command writes; this page is rendered from "
            "them by `python -m lab.handling results` (no simulation). Machine: 2 shared cores; the load average "
            "(1 min) recorded by each run is given with it. Method and settings: docs/handling.md.", ""]
    parts = (head + section_goals(runs, profiles) + section_table4(runs, profiles) + section_fig5(runs, profiles, img)
             + section_drift(runs, profiles) + section_friction(runs, profiles) + section_demo(runs, profiles)
             + section_attachments(runs, profiles) + section_benchmarks(runs))
    text = "\n".join(parts).rstrip() + "\n"
    while "\n\n\n" in text:
        text = text.replace("\n\n\n", "\n\n")
    return text


def cmd_results(cfg: ResultsConfig) -> int:
    profiles = [p for p in cfg.profiles.split(",") if p]
    out = Path(cfg.out)
    img = os.path.relpath(IMG_DIR, out.resolve().parent)
    text = render(load_runs(Path(cfg.run_dir) if cfg.run_dir else RUN_DIR), profiles, img=img)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"-> {out}")
    return 0
