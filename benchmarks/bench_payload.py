"""Payload estimation benchmark: mass and CoG of random payloads from the joint torques at rest.

    python -m benchmarks.bench_payload --json runs/bench_payload.json [--profiles ideal,ur5] [--payloads 20]
        [--model-dir DIR] [--train collect|synthetic] [--train-count 31250] [--hidden R] [--postures 4]
        [--scenario hose [--append]]

Per robot profile:

1. The model (kind inertial_affine), loaded from ``--model-dir/<profile>/inertial_affine`` when there,
   else trained: ``collect`` (default) records the five (mass, CoG) conditions of the collector's
   INERTIAL_CONDITIONS presets (``--train-count`` uniform postures each) through a lockstep stack of
   that profile (64 arms) and the collector (two-sided on friction profiles: centred rows), and trains with the trainer's CLI (``--hidden``,
   ``--ridge-lambda``; evaluated on a held-out condition set); ``synthetic`` (ideal only) uses the
   nominal static torque, which equals the ideal simulator's. The LS identification baseline
   (inertial_identification) and Method I extended by the CoG (input_extension_inertial: a torque
   model only, not affine in theta, so in the torque figures alone; the paper's R = 1500,
   lambda = 1e-5; from the preset random_cog_0_5kg, random masses and CoGs, as five conditions give it
   nothing to interpolate between) are trained too;
   the nominal model needs none. ``--scenario hose`` (or shield, cable) puts that unmodelled
   attachment on the arms for the data and the estimation: the learned a(q) keeps its torque, the
   analytic models cannot.
2. A fresh lockstep stack (sim + PID of the profile, one arm). For each of ``--payloads`` random
   payloads (mass uniform in 1..5 kg, CoG uniform in the ball |c| <= 0.15 m, seeded) put on the arm,
   the estimation command (lab.payload_estimate) picks its D-optimal postures with the learned
   model's B(q), drives the arm there and estimates; the baselines are evaluated on the same rest
   measurements. Each rest is measured two ways: two-sided (arrived at from ``--approach-rad``
   below and above, the command's default: ``methods``) and teleported (entered as the collector
   enters its postures, the PID restarting with its integrator at zero: ``methods_teleported``;
   ``--no-teleported`` skips it). With joint friction the two differ: a collector's rows lean to
   the gravity side of the friction band (lab.friction_band, ``gravity_slope``), and a model learned
   from them carries that lean.
3. Figures per profile and method: ``mass_err_kg`` and ``cog_err_m`` (RMS over the payloads of
   |m_hat - m| and |c_hat - c|), ``postures``, ``torque_err_ratio`` (RMS over ``--check-postures`` fresh
   Table I postures and the payloads of model(q, estimated payload) - tau_static(q, true payload),
   divided by the same with the true payload; tau_static from the simulator's static-torque
   queryable), ``mass_z`` (RMS of (m_hat - m) / mass_std: ~1 when the stated uncertainty is right).

Goals (the issue): ideal mass <= 0.02 kg, CoG <= 5 mm; ur5 <= 0.1 kg, <= 15 mm; from <= 4 postures;
torque_err_ratio <= 2. Measured, not asserted. ``lab.trainer.report.payload.render`` turns the JSON into
markdown and a plot.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from lab import payload_estimate as pe
from lab.harness import ServiceProcess, Stack
from lab.trainer.config import ELMConfig
from lab.trainer.inertial import train_inertial_affine, train_inertial_identification, train_inertial_input_extension
from lab.trainer.main import main as trainer_main
from services.collector.core import INERTIAL_CONDITIONS, CollectorConfig, plan, random_cogs
from shared.codec import STATUS_COG, STATUS_PAYLOAD_KG
from shared.config import REPO_ROOT
from shared.models import NominalModel, load_artifact, provenance, save_artifact
from shared.ur5.dh import static_torque
from shared.workspace import uniform_postures

TRAINED = ("inertial_affine", "inertial_identification", "input_extension_inertial")
TORQUE_ONLY = ("input_extension_inertial",)    # not affine in theta: no estimate, torque figures only
METHOD_I = (1500, 1e-5)                         # the paper's Method I settings (R, lambda)
# Method I sees theta as 4 more inputs: five conditions leave it nothing to interpolate between
# (measured: 15 Nm off at 2.5 kg on the axis), so it learns from random masses and CoGs.
METHOD_I_PRESET = "random_cog_0_5kg"
# R of inertial_affine per profile, from the trainer's cross-validation (docs/learning.md,
# "Cross-validation of inertial_affine"): on ideal the model's capacity bounds the fit and R = 8000
# is best; on the friction profiles the sensing noise does, and R = 2000 is best.
HIDDEN_BY_PROFILE = {"ideal": 8000, "ur5": 2000, "ur5_cb3": 2000}
GOALS = {"ideal": {"mass_err_kg": 0.02, "cog_err_m": 0.005}, "ur5": {"mass_err_kg": 0.1, "cog_err_m": 0.015}}
TORQUE_RATIO_GOAL = 2.0
RUN_DIR = REPO_ROOT / "runs" / "bench_payload"


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, flush=True)


def random_payloads(n: int, seed: int) -> np.ndarray:
    """(n, 4) rows: mass U(1, 5) kg, CoG uniform in |c| <= 0.15 m (the collector's random_cogs)."""
    mass = np.random.default_rng(np.random.SeedSequence([seed, 0xBA5E])).uniform(1.0, 5.0, n)
    return np.column_stack([mass, random_cogs(n, 0.15, seed + 7)])


# --- models -----------------------------------------------------------------------------------
def collect_presets(profile: str, out: Path, count: int, scenario: str = "", arms: int = 64,
                    presets=INERTIAL_CONDITIONS + (METHOD_I_PRESET,)) -> list[Path]:
    """Datasets of the collector presets (count postures each) of a profile through a lockstep stack
    and the collector; two-sided on an arm with joint friction (every profile but ideal), as
    deploy/collect.sh collects: each row the centre of the friction band."""
    sides = ["--sides", "1" if profile == "ideal" else "2"]
    dirs = [out / p for p in presets]
    stack = Stack(arms=arms, realtime=False, sid=f"col-{profile}", log_dir=out / "logs", profile=profile,
                  scenario=scenario)
    try:
        for preset, d in zip(presets, dirs):
            log(f"[{profile}] collect {preset}: {count} postures")
            col = ServiceProcess("services.collector", "--connect", stack.hub.endpoint, "--preset", preset,
                                 "--count", str(count), "--dataset-dir", str(d), "--min-samplers", "1", *sides,
                                 "--progress-period-s", "0", "--log-level", "WARNING", log_dir=out / "logs")
            col.proc.wait()
            if col.proc.returncode != 0:
                raise RuntimeError(f"collector failed for {preset}:\n{col.output()[-3000:]}")
            col.stop()
    finally:
        stack.close()
    return dirs


def synthetic_presets(count: int, presets=INERTIAL_CONDITIONS):
    """(q, rows, tau) of collector presets' plans (count postures each) with the nominal static torque
    (= the ideal simulator's) as the torque."""
    qs, rows, taus = [], [], []
    for preset in presets:
        q, pay, _ = plan(CollectorConfig.with_preset({"preset": preset, "count": count}))
        qs.append(q), rows.append(pay), taus.append(static_torque(q, pay[:, 0], pay[:, 1:]))
    return np.concatenate(qs), np.concatenate(rows), np.concatenate(taus)


def hidden_size(profile: str, a) -> int:
    """--hidden, else the profile's size of HIDDEN_BY_PROFILE."""
    return a.hidden or HIDDEN_BY_PROFILE.get(profile, HIDDEN_BY_PROFILE["ur5"])


def models_for(profile: str, a) -> dict:
    """{kind: model} of a profile: the three kinds of TRAINED and the nominal model."""
    d = Path(a.model_dir or RUN_DIR / "models") / (profile + (f"-{a.scenario}" if a.scenario else ""))
    stems = {k: d / k for k in TRAINED}
    cached = all(s.with_suffix(".json").exists() for s in stems.values())
    if cached and load_artifact(stems["inertial_affine"]).metadata.get("R") != hidden_size(profile, a):
        log(f"[{profile}] the models in {d} are of another R: trained again")
        cached = False
    if not cached:
        d.mkdir(parents=True, exist_ok=True)
        if a.train == "synthetic":
            if profile != "ideal" or a.scenario:
                raise SystemExit("--train synthetic stands in for the ideal simulator without attachment only")
            from lab.fixtures import ideal_robot
            q, rows, tau = synthetic_presets(a.train_count)
            meta = {"synthetic": True, "provenance": provenance([], ideal_robot(), {"source": "nominal static torque"})}
            r = hidden_size(profile, a)
            log(f"[{profile}] train inertial_affine on {len(q)} SYNTHETIC rows, R = {r}")
            save_artifact(stems["inertial_affine"],
                          train_inertial_affine(q, rows, tau, ELMConfig(r, a.ridge_lambda), meta))
            save_artifact(stems["inertial_identification"], train_inertial_identification(q, rows, tau, meta))
            save_artifact(stems["input_extension_inertial"], train_inertial_input_extension(
                *synthetic_presets(a.train_count, (METHOD_I_PRESET,)), ELMConfig(*METHOD_I), meta))
        else:
            *dirs, random_dir = collect_presets(profile, Path(a.data_dir or RUN_DIR / "data") / d.name,
                                                a.train_count, a.scenario)
            for kind, stem in stems.items():
                log(f"[{profile}] train {kind}")
                method_i = kind == "input_extension_inertial"
                r, lam = METHOD_I if method_i else (hidden_size(profile, a), a.ridge_lambda)
                data = [random_dir] if method_i else dirs
                args = ["train", "--kind", kind, "--data", *map(str, data), "--out", str(stem),
                        "--hidden", str(r), "--ridge-lambda", str(lam), "--eval", str(dirs[2])]
                if trainer_main(args) != 0:
                    raise RuntimeError(f"training {kind} failed")
    out = {k: load_artifact(s) for k, s in stems.items()}
    out["nominal"] = NominalModel()
    return out


# --- the run ----------------------------------------------------------------------------------
def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


PROTOCOLS = ("two_sided", "teleported")   # how each rest is entered (lab.payload_estimate, step 2)


def _estimate_row(name, model, meas, cfg, robot, check_q, truth, row) -> dict:
    r = pe.result(model, meas, cfg, robot)
    est_row = np.array([r["mass_kg"], *[np.nan if v is None else v for v in r["cog_m"]]])
    err_est = model.predict_torque(check_q, est_row[None]) - truth
    err_true = model.predict_torque(check_q, row[None]) - truth
    return {"true": row.tolist(), "mass_kg": r["mass_kg"], "cog_m": r["cog_m"],
            "mass_std_kg": r["mass_std_kg"], "cog_std_m": r["cog_std_m"],
            "mass_err_kg": r["mass_kg"] - row[0],
            "cog_err_m": float(np.linalg.norm(np.asarray(est_row[1:]) - row[1:])),
            "torque_rms_est_nm": _rms(err_est), "torque_rms_true_nm": _rms(err_true),
            "residual_max_nm": r["residual_max_nm"], "condition": r["condition"],
            "robot_problem": r["robot_problem"]}


def _summary(rows: list, postures: int) -> dict:
    m_err = np.array([r["mass_err_kg"] for r in rows])
    c_err = np.array([r["cog_err_m"] for r in rows])
    te, tt = np.array([r["torque_rms_est_nm"] for r in rows]), np.array([r["torque_rms_true_nm"] for r in rows])
    std = np.array([r["mass_std_kg"] for r in rows])
    return {"mass_err_kg": _rms(m_err), "cog_err_m": _rms(c_err), "postures": postures,
            "mass_err_max_kg": float(np.abs(m_err).max()), "cog_err_max_m": float(c_err.max()),
            "torque_err_est_nm": _rms(te), "torque_err_true_nm": _rms(tt),
            # an exact model (nominal, identification on ideal) has no error to compare with
            "torque_err_ratio": _rms(te) / _rms(tt) if _rms(tt) > 1e-6 else None,
            "mass_z": _rms(m_err / np.maximum(std, 1e-12)), "per_payload": rows}


def run_profile(profile: str, a) -> dict:
    """Every method on the same rests, entered both ways: ``methods`` from the two-sided rests (the
    estimation command's default), ``methods_teleported`` from rests entered as the collector enters
    its postures (teleported, the PID restarting with its integrator at zero)."""
    t0 = time.perf_counter()
    models = models_for(profile, a)
    learned = models["inertial_affine"]
    payloads = random_payloads(a.payloads, a.seed)
    check_q = uniform_postures(a.check_postures, a.seed + 1000)
    cfgs = {"two_sided": pe.EstimateConfig(sampler_id=f"pl-{profile}", postures=a.postures, candidates=a.candidates,
                                           seed=a.seed, approach_rad=a.approach_rad)}
    if a.approach_rad > 0 and a.teleported:
        cfgs["teleported"] = pe.EstimateConfig(sampler_id=f"pl-{profile}", postures=a.postures,
                                               candidates=a.candidates, seed=a.seed, approach_rad=0.0)
    targets = pe.plan_postures(learned, cfgs["two_sided"])   # the learned model's choice, for every method
    per = {proto: {m: [] for m in models} for proto in cfgs}
    hunting = {proto: 0 for proto in cfgs}       # rests averaged while the PID still hunted (ur5)
    stack = Stack(arms=1, realtime=False, sid=f"pl-{profile}", log_dir=RUN_DIR / "logs", profile=profile,
                  scenario=a.scenario)
    try:
        robot = pe.sim_robot(stack.session, f"pl-{profile}")
        for i, row in enumerate(payloads):
            stack.client.payload(row[None])
            stack.client.wait_state(timeout_s=30, predicate=lambda m, row=row: np.allclose(
                np.r_[m["status"][0, STATUS_PAYLOAD_KG], m["status"][0, STATUS_COG]], row))
            truth = stack.client.static_torque(check_q, np.tile(row, (len(check_q), 1)))
            for proto, cfg in cfgs.items():
                meas = pe.measure_postures(stack.session, cfg, targets)
                hunting[proto] += sum(not m.at_rest for m in meas)
                for name, model in models.items():
                    if name in TORQUE_ONLY:
                        err = model.predict_torque(check_q, row[None]) - truth
                        per[proto][name].append({"true": row.tolist(), "torque_rms_true_nm": _rms(err)})
                    else:
                        per[proto][name].append(_estimate_row(name, model, meas, cfg, robot, check_q, truth, row))
            msg = ", ".join(f"{proto} {per[proto]['inertial_affine'][-1]['mass_kg']:.3f} kg / "
                            f"{per[proto]['inertial_affine'][-1]['cog_err_m'] * 1e3:.1f} mm" for proto in cfgs)
            log(f"[{profile}] payload {i + 1}/{len(payloads)}: m {row[0]:.3f} kg -> learned {msg}")
    finally:
        stack.close()
    methods = {}
    for proto in cfgs:
        methods[proto] = {}
        for name, rows in per[proto].items():
            methods[proto][name] = ({"torque_err_true_nm": _rms([r["torque_rms_true_nm"] for r in rows]), "per_payload": rows}
                                    if name in TORQUE_ONLY else _summary(rows, a.postures))
    out = {"profile": profile, "scenario": a.scenario, "payloads": len(payloads), "postures_q": np.asarray(targets).tolist(),
           "goals": {**GOALS.get(profile, {}), "postures": pe.MAX_POSTURES, "torque_err_ratio": TORQUE_RATIO_GOAL},
           "model": {k: learned.metadata.get(k) for k in ("R", "lambda", "method", "residual_rms_nm", "synthetic")},
           "train": a.train, "train_count": a.train_count, "approach_rad": a.approach_rad,
           "rests": len(payloads) * len(targets), "rests_hunting": hunting["two_sided"],
           "rests_hunting_teleported": hunting.get("teleported"), "wall_s": time.perf_counter() - t0,
           "load_avg": os.getloadavg(), "methods": methods["two_sided"]}
    if "teleported" in methods:
        out["methods_teleported"] = methods["teleported"]
    out.update({k: methods["two_sided"]["inertial_affine"][k] for k in ("mass_err_kg", "cog_err_m", "postures", "torque_err_ratio")})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="write the figures here")
    ap.add_argument("--profiles", default="ideal,ur5")
    ap.add_argument("--payloads", type=int, default=20)
    ap.add_argument("--postures", type=int, default=4)
    ap.add_argument("--candidates", type=int, default=2000)
    ap.add_argument("--check-postures", type=int, default=200, help="fresh postures of the torque error ratio")
    ap.add_argument("--model-dir", default="", help="models per profile (<dir>/<profile>/inertial_affine...); "
                                                    "trained there when missing")
    ap.add_argument("--data-dir", default="", help="where collect writes the condition datasets")
    ap.add_argument("--train", choices=("collect", "synthetic"), default="collect")
    ap.add_argument("--train-count", type=int, default=31250, help="postures per condition")
    ap.add_argument("--hidden", type=int, default=0, help="R of inertial_affine (0: the profile's, HIDDEN_BY_PROFILE)")
    ap.add_argument("--ridge-lambda", type=float, default=1e-8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--approach-rad", type=float, default=pe.EstimateConfig.approach_rad, help="two-sided rests: arrival from this far below "
                                                                      "and above (lab.payload_estimate)")
    ap.add_argument("--no-teleported", dest="teleported", action="store_false",
                    help="skip the teleported rests (entered as the collector enters its postures)")
    ap.add_argument("--scenario", default="", help="unmodelled attachment on the arms (hose, shield, cable)")
    ap.add_argument("--append", action="store_true", help="add to the entries already in --json")
    a = ap.parse_args(argv)
    log(f"{os.cpu_count()} CPUs, load {os.getloadavg()}")
    # --append adds to (or replaces entries of) an existing JSON, e.g. a run with an attachment
    # beside the plain one; entries are keyed "<profile>" or "<profile>+<scenario>".
    out = Path(a.json)
    results = json.loads(out.read_text()) if a.append and out.exists() else {}
    for profile in [p for p in a.profiles.split(",") if p]:
        label = profile + (f"+{a.scenario}" if a.scenario else "")
        results[label] = r = run_profile(profile, a)
        r["command"] = "python -m benchmarks.bench_payload " + shlex.join(sys.argv[1:] if argv is None else argv)
        log(f"[{label}] mass {r['mass_err_kg']:.4f} kg, CoG {r['cog_err_m'] * 1e3:.2f} mm RMS from {r['postures']} "
            f"postures; torque error ratio {r['torque_err_ratio']}")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
