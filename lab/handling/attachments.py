"""Unmodelled attachments (hose, shield, cable): the learned model against the nominal analytic one.

For each scenario, on one robot profile: a uniform dataset through a lockstep stack of the profile
with --scenario NAME and the collector (data/<profile>/attach_NAME_uniform), a fixed ELM
(models/attach/<profile>/NAME), its test-split torque error against the nominal model, then on a
real-time stack of the profile with that scenario (sim + PID + model server + interaction on the
profile's settings, deploy/config/handling*.toml): drift at rest and the force of a ramp push at the
first target update, with the learned model and with the nominal one (--model-source nominal).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.handling.common import (IMG_DIR, _rows, attach_models, collect, data_dir, img_path, interaction_extra,
                                 load_avg, log, profile_thresholds, require_profile, run_path, train_fixed)
from lab.handling.geometry import passive_floor
from lab.handling.measure import measure_drift, measure_start_force
from lab.handling.sensitivity import start_force
from lab.harness import Stack
from services.collector.core import GENERATORS
from services.pid.core import PidConfig, PidCore
from services.sim.attachments import SCENARIOS
from services.sim.core import SimConfig, Simulator
from shared import dataset as ds
from shared import models
from shared.config import REPO_ROOT, require
from shared.ur5 import dh
from shared.ur5.params import DEFAULT_PAYLOAD_COG_M
from shared.ur5.profiles import profile as robot_profile
from shared.workspace import uniform_postures


ATTACH_POSTURES = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2],
                            [3.0, -0.6, 1.5, -2.0, -0.5, 1.0],
                            [4.5, -1.8, 3.2, -0.5, 1.0, 0.0],
                            [2.0, -2.0, 2.6, -2.5, 0.0, 2.0]])


@dataclass(frozen=True)
class AttachmentsConfig:
    """`python -m lab.handling attachments`."""
    profile: str = field(default="ur5", metadata={"help": "robot profile"})
    scenarios: str = field(default="hose,shield,cable", metadata={"help": "comma-separated simulator scenarios"})
    collect: bool = field(default=False, metadata={"help": "collect anew even when data/attach_NAME exists"})
    generator: str = field(default="uniform", metadata={"help": "postures of the datasets"})
    count: int = field(default=8000, metadata={"help": "uniform postures"})
    values_per_joint: int = field(default=4, metadata={"help": "grid: values per joint"})
    hidden: int = field(default=1500, metadata={"help": "hidden units of the fixed ELMs"})
    postures: int = field(default=4, metadata={"help": "arms / postures of the behaviour test (<= 4)"})
    seconds: float = field(default=15.0, metadata={"help": "drift observation"})
    rate_n_per_s: float = field(default=5.0, metadata={"help": "ramp rate [N/s]"})
    max_force_n: float = field(default=60.0, metadata={"help": "ramp top [N]"})
    resume: bool = field(default=False, metadata={"help": "skip scenarios already in --out"})
    out: Path | None = field(default=None, metadata={"help": "default runs/experiments/attachments_<profile>.json"})

    def __post_init__(self):
        require_profile(self.profile)
        require(self.generator in GENERATORS, f"generator must be one of {GENERATORS}, got {self.generator!r}")
        require(self.postures >= 1, f"postures must be >= 1, got {self.postures}")


@dataclass(frozen=True)
class StabilityConfig:
    """`python -m lab.handling stability`."""
    profile: str = field(default="ur5", metadata={"help": "robot profile"})
    postures: int = field(default=100, metadata={"help": "random Table I postures"})
    seed: int = field(default=11, metadata={"help": "seed of the postures"})

    def __post_init__(self):
        require_profile(self.profile)
        require(self.postures >= 1, f"postures must be >= 1, got {self.postures}")


@dataclass(frozen=True)
class ReportConfig:
    """`python -m lab.handling report`."""
    profiles: str = field(default="ideal,ur5", metadata={"help": "comma-separated, side by side in this order"})
    out: Path = field(default=REPO_ROOT / "docs" / "attachments_results.md", metadata={"help": "the page"})


def torque_errors(model_path, data, thresholds) -> dict:
    d = ds.read_dataset(data)
    test = ds.select(d, d["split"] == "test")
    q, tau = ds.get_q(test), ds.get_tau(test)
    out = {"n_test": int(len(q))}
    for name, pred in (("learned", models.load_artifact(model_path).predict_torque(q)), ("nominal", dh.static_torque(q))):
        e = pred - tau
        out[name] = dict(rmse_nm=np.sqrt((e ** 2).mean(0)).tolist(), max_nm=np.abs(e).max(0).tolist(),
                         over_threshold_frac=float((np.abs(e) > thresholds).any(axis=1).mean()))
    return out


DIRECTIONS = ((1, 0, 0), (-1, 0, 0))


def predicted_start_forces(scenario: str, model, postures, thresholds, directions=DIRECTIONS, profile="ideal"):
    """The offline rule with the model's residual against the simulator's exact static torque
    (attachment included): force per direction and posture that starts an update (0: drifts)."""
    sim = Simulator(SimConfig(profile=profile, scenario="" if scenario == "none" else scenario))
    q = np.asarray(postures, float)
    r = model.predict_torque(q) - sim.static_torque(q, np.tile([0.0, *DEFAULT_PAYLOAD_COG_M], (len(q), 1)))
    jac = dh.flange_jacobian(q)
    return [start_force(r, np.einsum("nki,k->ni", jac, np.asarray(d, float)), thresholds).tolist() for d in directions]


def friction_floors(postures, profile, directions=DIRECTIONS):
    """The passive friction floor per direction and posture (0 on a frictionless profile)."""
    stiction = np.asarray(robot_profile(profile).stiction_nm, float)
    if stiction.max() == 0:
        return [[0.0] * len(postures) for _ in directions]
    return [passive_floor(postures, d, stiction).tolist() for d in directions]


def cmd_attachments(cfg: AttachmentsConfig) -> int:
    scenarios = [s for s in cfg.scenarios.split(",") if s]
    out_path = cfg.out or run_path("attachments", cfg.profile)
    results = json.loads(out_path.read_text()) if out_path.exists() else {}   # merged: one scenario at a time is fine
    results["load_avg_start"] = load_avg()
    results["profile"] = cfg.profile
    thresholds = profile_thresholds(cfg.profile)
    results["thresholds_nm"] = thresholds.tolist()
    model_dir = attach_models(cfg.profile)
    model_dir.mkdir(parents=True, exist_ok=True)
    postures = ATTACH_POSTURES[:cfg.postures]
    results["floor_n"] = friction_floors(postures, cfg.profile)
    for sc in scenarios:
        if sc in results and cfg.resume:
            continue
        data = data_dir(cfg.profile, f"attach_{sc}" if cfg.generator == "grid" else f"attach_{sc}_uniform")
        want = cfg.count if cfg.generator == "uniform" else cfg.values_per_joint ** 6
        if cfg.collect or _rows(data) < want:   # the collector resumes a partial dataset
            log(f"{cfg.profile}/{sc}: collect ({cfg.generator})")
            collect(data, "" if sc == "none" else sc, "fixed_0kg", cfg.generator, cfg.count, cfg.values_per_joint,
                    profile=cfg.profile)
        log(f"{cfg.profile}/{sc}: train")
        train_fixed(data, model_dir / sc, cfg.hidden)
        res = {"torque": torque_errors(model_dir / sc, data, thresholds), "data": str(data), "model": str(model_dir / sc)}
        res["offline_start_force_n"] = {
            "learned": predicted_start_forces(sc, models.load_artifact(model_dir / sc), postures, thresholds, profile=cfg.profile),
            "nominal": predicted_start_forces(sc, models.NominalModel(), postures, thresholds, profile=cfg.profile)}
        log(f"{cfg.profile}/{sc}: torque errors {json.dumps(res['torque'])}")
        stack = Stack(arms=len(postures), scenario="" if sc == "none" else sc, model_dir=model_dir, sid=f"a{sc}",
                      profile=cfg.profile)
        try:
            for label, kw in (("learned", dict(model=sc)), ("nominal", dict(nominal=True))):
                stack.start_interaction(thresholds, extra=interaction_extra(cfg.profile), **kw)
                r = {"drift": measure_drift(stack, postures, cfg.seconds)}
                r["drift"]["realtime_factor"] = r["drift"]["sim_s"] / r["drift"]["wall_s"]
                log(f"{cfg.profile}/{sc}/{label}: drift mrad {np.round(1e3 * np.array(r['drift']['drift_rad']), 3).tolist()} "
                    f"(real-time factor {r['drift']['realtime_factor']:.2f})")
                r["push"] = [measure_start_force(stack, postures, d, cfg.rate_n_per_s, cfg.max_force_n) for d in DIRECTIONS]
                log(f"{cfg.profile}/{sc}/{label}: start force {[p['force_n'] for p in r['push']]}")
                res[label] = r
        finally:
            stack.close()
        res["load_avg"] = load_avg()
        results[sc] = res
        out_path.parent.mkdir(parents=True, exist_ok=True)
        out_path.write_text(json.dumps(results, indent=1))
    results["postures"] = postures.tolist()
    out_path.write_text(json.dumps(results, indent=1))
    plot_attachments(results, [s for s in ("none", "hose", "shield", "cable") if s in results], cfg.profile)
    return 0


def plot_attachments(results, scenarios, profile):
    import matplotlib   # only where a figure is drawn
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    IMG_DIR.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5 * len(scenarios), 3.8), sharey=True)
    for ax, sc in zip(np.atleast_1d(axes), scenarios):
        t = results[sc]["torque"]
        x = np.arange(6)
        ax.bar(x - 0.2, t["learned"]["rmse_nm"], 0.4, label="learned ELM")
        ax.bar(x + 0.2, t["nominal"]["rmse_nm"], 0.4, label="nominal analytic")
        ax.plot(x, results["thresholds_nm"], "k_", ms=20, label="threshold T")
        ax.set_yscale("log")
        ax.set_xticks(x, [f"J{i + 1}" for i in x])
        ax.set_title(f"{profile} {sc}: test RMSE (n = {t['n_test']})")
    np.atleast_1d(axes)[0].set_ylabel("torque RMSE [Nm]")
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(img_path("attach_torque_error", profile), dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    colors = {"learned": "tab:blue", "nominal": "tab:orange"}
    for label, off in (("learned", -0.15), ("nominal", 0.15)):
        for i, sc in enumerate(scenarios):
            drift = 1e3 * np.asarray(results[sc][label]["drift"]["drift_rad"])
            axes[0].scatter(np.full(drift.size, i + off), np.maximum(drift, 1e-3), color=colors[label],
                            label=label if i == 0 else None)
            for p, marker in zip(results[sc][label]["push"], ("o", "s")):
                f = np.asarray(p["force_n"], float)
                axes[1].scatter(np.full(f.size, i + off), f, color=colors[label], marker=marker, facecolors="none",
                                label=f"{label}, push {'+x' if p['direction'][0] > 0 else '-x'}" if i == 0 else None)
    axes[0].set_yscale("log")
    axes[0].axhline(1.0, color="k", lw=0.8, ls="--")
    axes[0].set_ylabel("max posture change at rest [mrad] (1e-3 = none)")
    axes[0].set_title(f"{profile}: drift at rest, one point per posture", fontsize=9)
    axes[1].set_ylabel("force at the first target update [N]")
    axes[1].set_title(f"{profile}: ramp push 5 N/s along +-x (0 N: moving before the push)", fontsize=9)
    for ax in axes:
        ax.set_xticks(np.arange(len(scenarios)), scenarios)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(img_path("attach_behaviour", profile), dpi=110)
    plt.close(fig)


def stability_bounds(profile: str) -> dict:
    """What "settled" means on the profile. Frictionless: at rest (|qd| in the last second below
    1e-6 rad/s), at the posture (1e-6 rad) and the PID's torque at the exact static torque (0.05 Nm).
    With friction the joints stop anywhere in their stiction band and a few postures keep a small
    stick-slip cycle inside the PID's integral deadband: bounded is what counts, the posture within
    1 mrad of the teleported one (the drift goal) and the torque within the band (+ 0.05 Nm); the
    arms still moving in the last second are counted, not failed."""
    stiction = np.asarray(robot_profile(profile).stiction_nm, float)
    if stiction.max() == 0:
        return dict(qd_radps=1e-6, dq_rad=1e-6, tau_nm=np.full(6, 0.05))
    return dict(qd_radps=np.inf, dq_rad=1e-3, tau_nm=stiction + 0.05)


def cmd_stability(cfg: StabilityConfig) -> int:
    """In-process (sim core + PID core on the profile): every scenario at N random Table I postures
    at once, 3 s from a teleport; the posture error, the speed over the last second and |PID torque -
    exact static torque| at the end, against stability_bounds."""
    q = uniform_postures(cfg.postures, seed=cfg.seed)
    bounds = stability_bounds(cfg.profile)
    ok = True
    for name in SCENARIOS:
        sim = Simulator(SimConfig(profile=cfg.profile, arms=len(q), scenario=name))
        pid = PidCore(PidConfig(profile=cfg.profile), len(q))
        sim.teleport(q)
        late = np.zeros(len(q))
        for n in range(1500):
            sim.step(pid.update(sim.measured_q(), sim.qd, sim.cfg.control_period_s))
            if n >= 1000:
                late = np.maximum(late, np.abs(sim.qd).max(axis=1))
        dev = np.abs(sim.applied_tau - sim.static_torque(sim.q, sim.payload))
        dq = float(np.abs(sim.q - q).max())
        good = late.max() < bounds["qd_radps"] and dq < bounds["dq_rad"] and bool((dev <= bounds["tau_nm"]).all())
        ok &= good
        print(f"{cfg.profile}/{name}: {len(q)} postures, max |q - q0| {dq:.1e} rad, max |qd| in the last 1 s "
              f"{late.max():.1e} rad/s ({int((late > 1e-6).sum())} arms moving), max |tau - static| "
              f"{np.round(dev.max(axis=0), 3).tolist()} Nm, peak |tau| {np.abs(sim.applied_tau).max(axis=0).round(1).tolist()} Nm: "
              f"{'stable' if good else 'NOT SETTLED'}")
    return 0 if ok else 1


def _fmt_push(p, at_rest):
    return " / ".join("drifts" if dr or ar else ("-" if not np.isfinite(x) else f"{x:.1f}")
                      for x, dr, ar in zip(np.asarray(p["force_n"], float), p["drifting"], at_rest))


def load_results(profiles) -> dict:
    """{profile: attachments_<profile>.json} of the profiles whose JSON is there."""
    res = {}
    for prof in profiles:
        path = run_path("attachments", prof)
        if path.exists():
            res[prof] = json.loads(path.read_text())
    return res


def _has_friction(r: dict) -> bool:
    return any(x for v in r.get("floor_n", []) for x in v)


def report_tables(res: dict) -> str:
    """Markdown tables of {profile: attachments JSON}, the profiles side by side."""
    lines = ["| scenario | profile | model | RMSE J1..J5 [Nm] | max J1..J5 [Nm] | test postures with an error above T |",
             "| --- | --- | --- | --- | --- | --- |"]
    scen = [s for s in ("none", "hose", "shield", "cable") if any(s in r for r in res.values())]
    for sc in scen:
        for prof, r in res.items():
            if sc not in r:
                continue
            t = r[sc]["torque"]
            for m in ("learned", "nominal"):
                lines.append(f"| {sc} | {prof} | {m} | {' / '.join(f'{x:.3f}' for x in t[m]['rmse_nm'][:5])} | "
                             f"{' / '.join(f'{x:.2f}' for x in t[m]['max_nm'][:5])} | "
                             f"{100 * t[m]['over_threshold_frac']:.1f} % of {t['n_test']} |")
    lines += ["", "| scenario | profile | model | drift per posture [mrad] | force at first update +x [N] | -x [N] | "
                  "offline rule +x ; -x [N] | friction floor +x ; -x [N] |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for sc in scen:
        for prof, r in res.items():
            if sc not in r:
                continue
            off = r[sc]["offline_start_force_n"]
            floor = " ; ".join(" / ".join(f"{x:.1f}" for x in v) for v in r.get("floor_n", []))
            if not _has_friction(r):
                floor = "0 (no friction)"
            for m in ("learned", "nominal"):
                d = r[sc][m]
                drift = " / ".join(f"{1e3 * x:.3g}" for x in d["drift"]["drift_rad"])
                # An arm that drifted in the drift test (same posture and model) drifts at rest: its push
                # result (taken after re-teleporting, possibly once it had run into a workspace bound) is moot.
                at_rest = np.asarray(d["drift"]["drift_rad"]) > 1e-3
                fp, fm = (_fmt_push(p, at_rest) for p in d["push"])
                # With friction the offline rule does not give the start force (the measured torque at
                # rest lies in the stiction band): not shown.
                o = ("n/a (friction)" if _has_friction(r)
                     else " ; ".join(" / ".join(f"{x:.1f}" for x in v) for v in off[m]))
                lines.append(f"| {sc} | {prof} | {m} | {drift} | {fp} | {fm} | {o} | {floor} |")
    meta = []
    for prof, r in res.items():
        loads = [r[sc].get("load_avg") for sc in scen if sc in r]
        rtf = [r[sc][m]["drift"].get("realtime_factor") for sc in scen if sc in r for m in ("learned", "nominal")]
        rtf = [x for x in rtf if x is not None]
        meta.append(f"{prof}: thresholds {r.get('thresholds_nm')} Nm, load average at the start {r.get('load_avg_start', '?')} "
                    f"and after each scenario {loads}" + (f", real-time factor {min(rtf):.2f}-{max(rtf):.2f}" if rtf else ""))
    return "\n".join(lines) + "\n\n" + "\n".join(f"* {m}" for m in meta) + "\n"


def report(profiles) -> str:
    """Markdown tables of runs/experiments/attachments_<profile>.json, the profiles side by side."""
    return report_tables(load_results(profiles))


def summary_rows(res: dict) -> list:
    """Per profile, scenario and model: postures drifting > 1 mrad, the largest drift [mrad], the
    median force at the first update of the pushes that started [N], the share of test postures with
    an error above a threshold, the load average after the scenario."""
    rows = []
    for prof, r in res.items():
        for sc in ("none", "hose", "shield", "cable"):
            if sc not in r:
                continue
            for m in ("learned", "nominal"):
                d = r[sc][m]
                dr = 1e3 * np.asarray(d["drift"]["drift_rad"], float)
                # Pushes at the postures that held still in the drift test and did not move before the push.
                forces = [x for push in d["push"] for x, dri, at in zip(push["force_n"], push["drifting"], dr)
                          if not dri and at < 1.0 and x is not None and np.isfinite(x)]
                rows.append(dict(profile=prof, scenario=sc, model=m, drifting=int((dr >= 1.0).sum()), postures=int(dr.size),
                                 max_drift_mrad=float(dr.max()), median_force_n=float(np.median(forces)) if forces else None,
                                 over_threshold_frac=float(r[sc]["torque"][m]["over_threshold_frac"]),
                                 load_avg=r[sc].get("load_avg")))
    return rows


SCENARIO_TABLE = """| name | what | physics (services/sim/attachments.py) |
| --- | --- | --- |
| `hose` | hose package (dress pack) | point masses 0.8 kg (upper arm), 0.6 kg (forearm), 0.3 kg (wrist 1), each 8 cm off the link axis, plus a tension-only spring from an upper-arm site to the wrist-2 body, `F = min(k1 s + k3 s^3, 60 N)`, `s = max(L - 0.30 m, 0)`, k1 = 40 N/m, k3 = 600 N/m^3 |
| `shield` | protective shield on the forearm | rigid 1.5 kg plate, centre of mass 12 cm off the forearm axis (DH frame 3: 0.2 m from the wrist towards the elbow, 0.12 m along y) |
| `cable` | stiff supply cable from the floor to the flange | slack-aware linear spring `F = min(60 N/m max(L - 0.3 m, 0), 45 N)` from an anchor on the floor 0.3 m behind the base |
"""


def report_document(res: dict, profiles, img: str = "img") -> str:
    """The attachments page (docs/attachments_results.md) from {profile: attachments JSON}."""
    lines = _report_procedure(profiles)
    missing = [p for p in profiles if p not in res]
    if res:
        lines += _report_results(res, img)
    for p in missing:
        lines.append(f"*`runs/experiments/attachments_{p}.json` is not there; "
                     f"`python -m lab.handling attachments --profile {p}` writes it.*")
    lines += ["", "## Files", "",
              "* scenarios: services/sim/attachments.py; tests: tests/unit/test_attachments.py",
              "* the experiment: lab/handling/attachments.py (`attachments`, `report`)",
              "* results: runs/experiments/attachments_<profile>.json; data data/<profile>/attach_<name>_uniform; "
              "models models/attach/<profile>/<name>"]
    text = "\n".join(lines).rstrip() + "\n"
    while "\n\n\n" in text:
        text = text.replace("\n\n\n", "\n\n")
    return text


def _report_procedure(profiles) -> list:
    """The page's head: the scenarios and the procedure."""
    return ["# Unmodelled attachments: learned model against nominal gravity compensation", "",
             "Three attachments the nominal analytic model (`shared/ur5/dh.static_torque`: the DH table and the "
             "published masses) knows nothing of, as simulator scenarios (`--scenario NAME`), on the robot profiles "
             + ", ".join(f"`{p}`" for p in profiles) + " side by side. No contacts; the forces are bounded "
             "(tests/unit/test_attachments.py checks each scenario's static torque against an independent "
             "computation).", "", SCENARIO_TABLE,
             "## Procedure", "",
             "Per profile P and scenario NAME (`python -m lab.handling attachments --profile P`; this page: "
             "`python -m lab.handling report`, no simulation):", "",
             "1. **Collect** through the real services: a lockstep stack of P with `--scenario NAME` and the collector "
             "(`--preset fixed_0kg --generator uniform --count 8000`) into data/P/attach_NAME_uniform (collected when "
             "missing or partial).",
             "2. **Train** a fixed ELM (R = 1500, lambda = 1e-5, `python -m lab.trainer train --kind fixed`) on the "
             "train split into models/attach/P/NAME.",
             "3. **Torque error** of the learned and of the nominal model on the test split, against the torque the "
             "dataset measured at rest.",
             "4. **Behaviour** on a real-time stack of P with the scenario (sim at 500 Hz, PID, model server, "
             "interaction on P's settings, deploy/config/handling*.toml), four arms at the postures below: drift = "
             "the largest |q(t) - q(0)| without force; then a ramp push of 5 N/s along +x and along -x (up to 60 N) "
             "and the force at the first target update; with the learned model and with the nominal one "
             "(`--model-source nominal`). \"Offline rule\": the paper's rule evaluated from the model's residual "
             "against the simulator's exact static torque (attachment included) and the flange Jacobian; it gives "
             "the start force on a frictionless arm only.", "",
             "On `ur5` the interaction runs the friction-aware rule (docs/handling.md, \"Friction-aware guiding\"): "
             "at rest it does not move the target whatever the model error, so drift at rest does not show the "
             "model error there; it shows in the push forces. The measured torque at rest lies anywhere in the "
             "stiction band (6 Nm on J1-J3, 1.8 Nm on the wrists), and the torque errors on `ur5` include it.", ""]


def _report_results(res: dict, img: str) -> list:
    """The page's results: the postures, the summary, the tables and per profile its figures."""
    def fmt(x, digits=1):
        return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"

    first = next(iter(res.values()))
    post = first.get("postures") or ATTACH_POSTURES.tolist()
    lines = ["Postures: " + ", ".join(f"P{i} = {tuple(np.round(q, 2).tolist())}" for i, q in enumerate(post)) + ".", ""]
    lines += ["## Summary", "",
              "| profile | scenario | model | postures drifting > 1 mrad | max drift [mrad] | median force at the first "
              "update, postures at rest [N] | test postures with an error above T | load average |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in summary_rows(res):
        lines.append(f"| `{r['profile']}` | {r['scenario']} | {r['model']} | {r['drifting']} of {r['postures']} | "
                     f"{fmt(r['max_drift_mrad'], 3)} | {fmt(r['median_force_n'])} | {100 * r['over_threshold_frac']:.1f} % | "
                     f"{r['load_avg'] if r['load_avg'] is not None else 'not recorded'} |")
    lines += ["", "## Torque error and behaviour", "", report_tables(res)]
    for prof, r in res.items():
        lines += [f"### `{prof}`", "",
                  f"Command: `python -m lab.handling attachments --profile {prof}`; models "
                  + ", ".join(f"`{rel_path(r[sc]['model'])}`" for sc in ("none", "hose", "shield", "cable") if sc in r)
                  + f"; thresholds {r.get('thresholds_nm')} Nm; load average at the start {r.get('load_avg_start', '?')}.", "",
                  f"![torque error, {prof}]({img}/attach_torque_error_{prof}.png)", "",
                  f"![behaviour, {prof}]({img}/attach_behaviour_{prof}.png)", ""]
    return lines


def rel_path(path) -> str:
    p, root = str(path), str(REPO_ROOT).rstrip("/") + "/"
    return p[len(root):] if p.startswith(root) else p


def cmd_report(cfg: ReportConfig) -> int:
    """docs/attachments_results.md (or --out) from the profiles' JSONs, no simulation."""
    profiles = [p for p in cfg.profiles.split(",") if p]
    out = cfg.out
    img = os.path.relpath(IMG_DIR, out.resolve().parent)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report_document(load_results(profiles), profiles, img=img))
    print(f"-> {out}")
    return 0
