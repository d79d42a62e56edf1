"""Unmodelled attachments (hose, shield, cable): the learned model against the nominal analytic one.

For each scenario: a uniform dataset through a lockstep stack with --scenario NAME and the collector,
a fixed ELM, its test-split torque error against the nominal model, then on a real-time stack with
that scenario (sim + PID + model server + interaction): drift at rest and the force of a ramp push at
the first target update, with the learned model and with the nominal one (--model-source nominal).
"""
from __future__ import annotations

import json

import numpy as np

from lab.handling.common import DEFAULT_T, IMG_DIR, _rows, collect, load_avg, log, train_fixed
from lab.handling.measure import measure_drift, measure_start_force
from lab.handling.sensitivity import flange_jacobian, start_force
from lab.harness import Stack
from shared import models
from shared.config import REPO_ROOT
from shared.ur5 import dh
from shared.workspace import uniform_postures


ATTACH_POSTURES = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2],
                            [3.0, -0.6, 1.5, -2.0, -0.5, 1.0],
                            [4.5, -1.8, 3.2, -0.5, 1.0, 0.0],
                            [2.0, -2.0, 2.6, -2.5, 0.0, 2.0]])


def torque_errors(model_path, data_dir, thresholds=DEFAULT_T) -> dict:
    from shared import dataset as ds
    d = ds.read_dataset(data_dir)
    test = ds.select(d, d["split"] == "test")
    q, tau = ds.get_q(test), ds.get_tau(test)
    out = {"n_test": int(len(q))}
    for name, pred in (("learned", models.load_artifact(model_path).predict_torque(q)), ("nominal", dh.static_torque(q))):
        e = pred - tau
        out[name] = dict(rmse_nm=np.sqrt((e ** 2).mean(0)).tolist(), max_nm=np.abs(e).max(0).tolist(),
                         over_threshold_frac=float((np.abs(e) > thresholds).any(axis=1).mean()))
    return out


def predicted_start_forces(scenario: str, model, postures, directions=((1, 0, 0), (-1, 0, 0)), thresholds=DEFAULT_T):
    """The offline rule with the model's residual against the simulator's exact static torque
    (attachment included): force per direction and posture that starts an update (0: drifts)."""
    from services.sim.core import SimConfig, Simulator
    sim = Simulator(SimConfig(scenario="" if scenario == "none" else scenario))
    q = np.asarray(postures, float)
    r = model.predict_torque(q) - sim.static_torque(q, np.tile([0.0, 0.0, 0.0, 0.05], (len(q), 1)))
    jac = flange_jacobian(q)
    return [start_force(r, np.einsum("nki,k->ni", jac, np.asarray(d, float)), thresholds).tolist() for d in directions]


def cmd_attachments(a) -> int:
    scenarios = [s for s in a.scenarios.split(",") if s]
    results = json.loads(a.out.read_text()) if a.out.exists() else {}   # merged: one scenario at a time is fine
    results["load_avg_start"] = load_avg()
    model_dir = REPO_ROOT / "models" / "attach"
    model_dir.mkdir(parents=True, exist_ok=True)
    postures = ATTACH_POSTURES[:a.postures]
    for sc in scenarios:
        if sc in results and a.resume:
            continue
        data = REPO_ROOT / "data" / (f"attach_{sc}" if a.generator == "grid" else f"attach_{sc}_uniform")
        want = a.count if a.generator == "uniform" else a.values_per_joint ** 6
        if a.collect or _rows(data) < want:   # the collector resumes a partial dataset
            log(f"{sc}: collect ({a.generator})")
            collect(data, "" if sc == "none" else sc, "fixed_0kg", a.generator, a.count, a.values_per_joint)
        log(f"{sc}: train")
        train_fixed(data, model_dir / sc, a.hidden)
        res = {"torque": torque_errors(model_dir / sc, data)}
        res["offline_start_force_n"] = {"learned": predicted_start_forces(sc, models.load_artifact(model_dir / sc), postures),
                                        "nominal": predicted_start_forces(sc, models.NominalModel(), postures)}
        log(f"{sc}: torque errors {json.dumps(res['torque'])}")
        stack = Stack(arms=len(postures), scenario="" if sc == "none" else sc, model_dir=model_dir, sid=f"a{sc}")
        try:
            for label, kw in (("learned", dict(model=sc)), ("nominal", dict(nominal=True))):
                stack.start_interaction(DEFAULT_T, **kw)
                r = {"drift": measure_drift(stack, postures, a.seconds)}
                log(f"{sc}/{label}: drift mrad {np.round(1e3 * np.array(r['drift']['drift_rad']), 3).tolist()}")
                r["push"] = [measure_start_force(stack, postures, d, a.rate, a.max_force) for d in ((1, 0, 0), (-1, 0, 0))]
                log(f"{sc}/{label}: start force {[p['force_n'] for p in r['push']]}")
                res[label] = r
        finally:
            stack.close()
        res["load_avg"] = load_avg()
        results[sc] = res
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(results, indent=1))
    results["postures"] = postures.tolist()
    a.out.write_text(json.dumps(results, indent=1))
    plot_attachments(results, [s for s in ("none", "hose", "shield", "cable") if s in results])
    return 0


def plot_attachments(results, scenarios):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    IMG_DIR.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5 * len(scenarios), 3.8), sharey=True)
    for ax, sc in zip(np.atleast_1d(axes), scenarios):
        t = results[sc]["torque"]
        x = np.arange(6)
        ax.bar(x - 0.2, t["learned"]["rmse_nm"], 0.4, label="learned ELM")
        ax.bar(x + 0.2, t["nominal"]["rmse_nm"], 0.4, label="nominal analytic")
        ax.plot(x, DEFAULT_T, "k_", ms=20, label="threshold T")
        ax.set_yscale("log")
        ax.set_xticks(x, [f"J{i + 1}" for i in x])
        ax.set_title(f"{sc}: test RMSE (n = {t['n_test']})")
    np.atleast_1d(axes)[0].set_ylabel("torque RMSE [Nm]")
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(IMG_DIR / "attach_torque_error.png", dpi=110)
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
    axes[0].set_title("drift at rest, one point per posture", fontsize=9)
    axes[1].set_ylabel("force at the first target update [N]")
    axes[1].set_title("ramp push 5 N/s along +-x (0 N: moving before the push)", fontsize=9)
    for ax in axes:
        ax.set_xticks(np.arange(len(scenarios)), scenarios)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(IMG_DIR / "attach_behaviour.png", dpi=110)
    plt.close(fig)


def cmd_stability(a) -> int:
    """In-process (sim core + PID core, default gains): every scenario at N random Table I postures at
    once, 3 s from a teleport; the posture error, the speed over the last second and |PID torque -
    exact static torque| at the end."""
    from services.pid.core import PidConfig, PidCore
    from services.sim.core import SimConfig, Simulator
    from services.sim.attachments import SCENARIOS
    q = uniform_postures(a.postures, seed=a.seed)
    ok = True
    for name in SCENARIOS:
        sim, pid = Simulator(SimConfig(arms=len(q), scenario=name)), PidCore(PidConfig(), len(q))
        sim.teleport(q)
        late = 0.0
        for n in range(1500):
            sim.step(pid.update(sim.q, sim.qd, sim.cfg.control_period_s))
            if n >= 1000:
                late = max(late, float(np.abs(sim.qd).max()))
        err = float(np.abs(sim.applied_tau - sim.static_torque(sim.q, sim.payload)).max())
        dq = float(np.abs(sim.q - q).max())
        good = late < 1e-6 and dq < 1e-6 and err < 0.05
        ok &= good
        print(f"{name}: {len(q)} postures, max |q - q0| {dq:.1e} rad, max |qd| in the last 1 s {late:.1e} rad/s, "
              f"max |tau - static| {err:.1e} Nm, peak |tau| {np.abs(sim.applied_tau).max(axis=0).round(1).tolist()} Nm: "
              f"{'stable' if good else 'NOT SETTLED'}")
    return 0 if ok else 1


def cmd_report(a) -> int:
    """Markdown tables of runs/experiments/attachments.json (pasted into docs/attachments_results.md)."""
    r = json.loads(a.out.read_text())
    post = np.asarray(r.get("postures", ATTACH_POSTURES.tolist()))
    scen = [s for s in ("none", "hose", "shield", "cable") if s in r]
    print("| scenario | model | RMSE J1..J5 [Nm] | max J1..J5 [Nm] | test postures with an error above T |")
    print("| --- | --- | --- | --- | --- |")
    for sc in scen:
        t = r[sc]["torque"]
        for m in ("learned", "nominal"):
            print(f"| {sc} | {m} | {' / '.join(f'{x:.3f}' for x in t[m]['rmse_nm'][:5])} | "
                  f"{' / '.join(f'{x:.2f}' for x in t[m]['max_nm'][:5])} | {100 * t[m]['over_threshold_frac']:.1f} % of {t['n_test']} |")
    print()
    print("| scenario | model | drift in 15 s per posture [mrad] | force at first update +x [N] | -x [N] | offline rule +x / -x [N] |")
    print("| --- | --- | --- | --- | --- | --- |")
    for sc in scen:
        off = r[sc].get("offline_start_force_n")
        if off is None:
            off = {"learned": predicted_start_forces(sc, models.load_artifact(REPO_ROOT / "models" / "attach" / sc), post),
                   "nominal": predicted_start_forces(sc, models.NominalModel(), post)}
        for m in ("learned", "nominal"):
            d = r[sc][m]
            drift = " / ".join(f"{1e3 * x:.3g}" for x in d["drift"]["drift_rad"])
            # An arm that drifted in the drift test (same posture and model) drifts at rest: its push
            # result (taken after re-teleporting, possibly once it had run into a workspace bound) is moot.
            at_rest = np.asarray(d["drift"]["drift_rad"]) > 1e-3
            fp, fm = (" / ".join("drifts" if dr or ar else f"{x:.1f}" for x, dr, ar in zip(p["force_n"], p["drifting"], at_rest))
                      for p in d["push"])
            o = " ; ".join(" / ".join(f"{x:.1f}" for x in v) for v in off[m])
            print(f"| {sc} | {m} | {drift} | {fp} | {fm} | {o} |")
    return 0
