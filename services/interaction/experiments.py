"""Hand-guiding experiments against the real services (issue items 5-7): attachments, Fig. 5, drift.

  python -m services.interaction.experiments models
      Uniform-posture datasets at 0 kg and 1 kg (lockstep stack + collector presets uniform_0kg and
      uniform_1kg, 15625 postures each, into data/uniform_{0,1}kg, shared with the learning report) and
      fixed ELMs (R = 1500) in models/experiments/ for `drift` and `fig5`. (A model on the paper's 4^6
      grid is accurate only at the grid values; docs/handling_results.md.)
  python -m services.interaction.experiments attachments [--scenarios none,hose,shield,cable] [--count 8000]
      For each scenario: a uniform dataset through a lockstep stack with --scenario NAME and the
      collector (data/attach_NAME_uniform; collected when missing or partial), a fixed ELM
      (services.trainer) in models/attach/NAME, its test-split torque error against the nominal
      analytic model (shared/ur5/dh.static_torque), then on a real-time stack with that scenario (sim +
      PID + model server + interaction, one arm per posture): drift at rest over --seconds and the force
      of a ramp push at the first target update, with the learned model and with the nominal one
      (services.interaction.nominal). Writes runs/experiments/attachments.json, docs/img/attach_*.png.
  python -m services.interaction.experiments report
      Markdown tables of attachments.json (docs/attachments_results.md).
  python -m services.interaction.experiments stability [--postures 100]
      In-process PID check (default gains) of every scenario at random Table I postures.
  python -m services.interaction.experiments fig5 [--verify 4]
      Sensitivity map (Fig. 5a/b) and directional forces at two postures with the same flange position
      (Fig. 5c/d), offline from the interaction core's rule; --verify N map postures checked on the
      real-time stack. Writes runs/experiments/fig5.json, docs/img/handling_fig5*.png.
  python -m services.interaction.experiments drift --postures 20 --seconds 64
      Real-time stack with one arm per random Table I posture, model server + interaction, no force:
      the largest posture change per posture (goal < 1 mrad in 60 s). Exit 1 when a posture fails.

Offline sensitivity rule (services/interaction/core.py): at rest the measured torque is
tau = g(q) - J(q)^T F, so the error is e = r(q) + J^T F with r = tau_hat(q) - g(q) the model's residual;
joint i starts the target when |e_i| > T_i. For a force F = f d (unit d) the smallest such f is
min_i f_i with f_i = (T_i - r_i) / a_i (a_i > 0) or (T_i + r_i) / -a_i (a_i < 0), a = J^T d.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from services.interaction.core import DEFAULT_THRESHOLDS_NM
from shared import codec, keys
from shared.codec import STATUS_EPOCH, STATUS_WRENCH_N, Kind
from shared.config import REPO_ROOT
from shared.procs import ServiceProcess, free_port, wait_port
from shared.ur5 import dh
from shared.workspace import Q_BOUNDS_RAD, in_workspace, q3_bounds, uniform_postures

RUN_DIR = REPO_ROOT / "runs" / "experiments"
IMG_DIR = REPO_ROOT / "docs" / "img"
REALTIME = REPO_ROOT / "deploy" / "config" / "realtime.toml"
SAMPLER = REPO_ROOT / "deploy" / "config" / "sampler.toml"
DEFAULT_T = np.asarray(DEFAULT_THRESHOLDS_NM)


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, flush=True)


def load_avg() -> str:
    try:
        return Path("/proc/loadavg").read_text().split()[0]
    except OSError:
        return "?"


# --- stacks ---------------------------------------------------------------------------------------
class Stack:
    """A hub, one sim + PID (any clock), optionally a model server; interactions started on demand."""

    def __init__(self, arms=1, scenario="", payload_kg=0.0, model_dir=None, realtime=True, sid="x0",
                 log_dir=RUN_DIR / "logs"):
        self.arms, self.sid, self.log_dir = arms, sid, Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        port = free_port()
        self.hub = f"tcp/127.0.0.1:{port}"
        self.procs = [self._start("services.router", "--listen", self.hub, connect=False)]
        wait_port(port)
        sim = ["--settings", REALTIME if realtime else SAMPLER, "--sampler-id", sid, "--arms", arms,
               "--payload-kg", payload_kg]
        if scenario:
            sim += ["--scenario", scenario]
        self.procs.append(self._start("services.sim", *sim))
        self.procs.append(self._start("services.pid", "--settings", REALTIME if realtime else SAMPLER, "--sampler-id", sid))
        if model_dir is not None:
            self.procs.append(self._start("services.model_server", "--model-dir", model_dir))
        import zenoh
        from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config
        self.session = zenoh.open(zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[self.hub]))
        from shared.stack_client import StackClient, wait_alive
        for k in (keys.alive(sid, "sim"), keys.alive(sid, "pid")) + ((keys.model_alive(),) if model_dir else ()):
            wait_alive(self.session, k, 90)
        self.client = StackClient(self.session, sid)
        self.client.wait_state(timeout_s=30)
        self.interaction = None

    def _start(self, module, *args, connect=True):
        args = (["--connect", self.hub] if connect else []) + [str(a) for a in args]
        return ServiceProcess(module, *args, log_dir=self.log_dir)

    def start_interaction(self, model="", nominal=False, thresholds=DEFAULT_T, nominal_payload_kg=0.0):
        from shared.stack_client import wait_alive
        self.stop_interaction()
        common = ["--sampler-id", self.sid, "--thresholds-nm", ",".join(f"{t:g}" for t in thresholds)]
        if nominal:
            self.interaction = self._start("services.interaction.nominal", *common, "--nominal-payload-kg", nominal_payload_kg)
        else:
            self.interaction = self._start("services.interaction", *common, "--torque-model", model)
        wait_alive(self.session, keys.interaction_alive(self.sid), 90)
        return self.interaction

    def stop_interaction(self):
        if self.interaction is not None:
            self.interaction.stop()
            self.interaction = None

    def teleport_and_wait_active(self, postures, timeout_s=90.0):
        """Teleport every arm and wait until the interaction service has re-latched the posture and
        settled (stats: one more teleport reset, not holding). Stats come once a second and the settle
        takes 0.6 s, so a stats message showing the new reset and no hold comes after the settle."""
        from shared.stats_watch import StatsWatch
        postures = np.asarray(postures, float).reshape(self.arms, 6)
        watch = StatsWatch(self.session, keys.interaction_stats(self.sid))
        try:
            before = watch.wait(lambda x: True, timeout_s)["teleport_resets"]
            epoch = self.client.newest()["status"][:, STATUS_EPOCH].copy()
            self.client.wrench(np.zeros((self.arms, 6)))
            self.client.teleport(postures)
            self.client.wait_state(timeout_s=30, predicate=lambda s: (s["status"][:, STATUS_EPOCH] > epoch).all())
            watch.wait(lambda x: x["teleport_resets"] > before and not x["holding"], timeout_s)
        finally:
            watch._sub.undeclare()

    def close(self):
        try:
            self.client.wrench(np.zeros((self.arms, 6)))
            self.client.close()
            self.session.close()
        except Exception:  # noqa: BLE001 - best effort on teardown
            pass
        self.stop_interaction()
        for p in reversed(self.procs):
            p.stop()


class Tap:
    """Raw messages of one key while switched on (decoded afterwards, off the hot path)."""

    def __init__(self, session, key):
        self.raw, self.on = [], False
        self._sub = session.declare_subscriber(key, self._cb)

    def _cb(self, sample):
        if self.on:
            self.raw.append(sample.payload.to_bytes())

    def decoded(self, kind):
        out = []
        for r in self.raw:
            try:
                out.append(codec.decode(r, kind))
            except codec.CodecError:
                pass
        return out

    def close(self):
        self._sub.undeclare()


def measure_drift(stack: Stack, postures, seconds: float, period_s: float = 0.05) -> dict:
    """Max |q(t) - q(0)| per arm over `seconds` of no force (after the interaction is active)."""
    stack.teleport_and_wait_active(postures)
    q0 = stack.client.newest()["q"].copy()
    t0_sim, t0 = stack.client.newest().sim_time_s, time.monotonic()
    drift = np.zeros(stack.arms)
    while time.monotonic() - t0 < seconds:
        m = stack.client.newest()
        drift = np.maximum(drift, np.abs(m["q"] - q0).max(axis=1))
        time.sleep(period_s)
    m = stack.client.newest()
    flange = np.linalg.norm(dh.flange_position(m["q"]) - dh.flange_position(q0), axis=1)
    sim_s = m.sim_time_s - t0_sim
    return dict(drift_rad=drift.tolist(), flange_mm=(1000 * flange).tolist(), wall_s=time.monotonic() - t0,
                sim_s=sim_s, q0=q0.tolist(), q_end=m["q"].tolist())


def measure_start_force(stack: Stack, postures, direction, rate_n_per_s=5.0, max_n=50.0, pre_s=1.0) -> dict:
    """Ramp push on every arm at once (services.virtual_human's ramp profile), force at each arm's first
    target update: |F| (from the simulator's STATE status) of the STATE the first active tick answered.
    An arm already updating in the pre_s before the push drifts on its own: reported as 0 N, drifting."""
    from services.virtual_human.core import PushConfig, wrench
    stack.teleport_and_wait_active(postures)
    k = stack.arms
    status, states = Tap(stack.session, keys.interaction_status(stack.sid)), Tap(stack.session, keys.sim_state(stack.sid))
    status.on = states.on = True
    time.sleep(pre_s)
    at_push = stack.client.newest()
    push_seq = at_push.seq
    # Moved off the teleported posture before any force (the PID holds it to < 1e-5 rad at rest): it
    # drifts, even if it has meanwhile come to rest against a workspace bound.
    moved_before = np.abs(at_push["q"] - np.asarray(postures, float).reshape(k, 6)).max(axis=1) > 1e-3
    cfg = PushConfig(sampler_id=stack.sid, profile="ramp", direction=tuple(direction), force_n=max_n,
                     ramp_s=max_n / rate_n_per_s, hold_s=0.5)
    t0 = time.monotonic()
    first = {}
    while (t := time.monotonic() - t0) < cfg.duration_s:
        rows = np.vstack([wrench(cfg, t, 1)] * k)
        stack.client.wrench(rows)
        time.sleep(0.01)
    stack.client.wrench(np.zeros((k, 6)))
    time.sleep(0.2)
    status.on = states.on = False
    force_at = {m.seq: m["status"][:, STATUS_WRENCH_N].copy() for m in states.decoded(Kind.STATE)}
    drifting = moved_before.copy()
    for m in status.decoded(Kind.INTERACTION):
        act = m["active"].astype(bool).any(axis=1)
        for a in np.flatnonzero(act):
            if m.seq <= push_seq:
                drifting[a] = True
            elif a not in first and m.seq in force_at:
                first[a] = float(force_at[m.seq][a])
    status.close(), states.close()
    force = [0.0 if drifting[a] else first.get(a, float("nan")) for a in range(k)]
    return dict(direction=list(direction), force_n=force, drifting=drifting.tolist(), max_n=max_n,
                rate_n_per_s=rate_n_per_s)


# --- offline sensitivity (the interaction core's rule) --------------------------------------------
def flange_jacobian(q, h=1e-6):
    """Translational Jacobian of the flange origin (..., 3, 6) by central differences of dh."""
    q = np.asarray(q, float)
    cols = [(dh.flange_position(q + h * e) - dh.flange_position(q - h * e)) / (2 * h) for e in np.eye(6)]
    return np.stack(cols, axis=-1)


def start_force(residual, jt_dir, thresholds):
    """Smallest f >= 0 with |r_i + f a_i| > T_i on some joint (0 when already above; inf if never)."""
    r, a, t = np.broadcast_arrays(np.asarray(residual, float), np.asarray(jt_dir, float), np.asarray(thresholds, float))
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(a > 1e-12, (t - r) / a, np.where(a < -1e-12, (t + r) / -a, np.inf))
    f = np.where(np.abs(r) > t, 0.0, f)
    return np.maximum(f.min(axis=-1), 0.0)


def sensitivity(model, q, direction, thresholds, payload_kg):
    """Force [N] along `direction` (world) at the flange that starts a posture update, per posture."""
    q = np.atleast_2d(q)
    r = model.predict_torque(q) - dh.static_torque(q, payload_kg)
    jt = np.einsum("nki,k->ni", flange_jacobian(q), np.asarray(direction, float))
    return start_force(r, jt, thresholds)


def solve_position(q_init, target_xyz, free=(1, 2, 3), iters=50):
    """Gauss-Newton on the free joints so the flange sits at target_xyz (a small IK)."""
    q = np.array(q_init, float)
    free = list(free)
    for _ in range(iters):
        err = dh.flange_position(q) - target_xyz
        if np.linalg.norm(err) < 1e-10:
            break
        j = flange_jacobian(q)[:, free]
        q[free] -= np.linalg.lstsq(j, err, rcond=None)[0]
    return q, float(np.linalg.norm(dh.flange_position(q) - target_xyz))


def elbow_flip(q):
    """The other elbow solution for the same flange position: same q1, q5, q6 and q2 + q3 + q4 (so
    the wrist keeps its orientation); the planar 2-link (upper arm, forearm) reflected about the line
    from the shoulder to wrist 1: q2' = 2 phi - q2, q3' = -q3. Angles wrapped into Table I where
    possible (q3' + 2 pi puts a negative q3 into Table I's q3 > pi part)."""
    q = np.array(q, float)
    w = 0.425 * np.array([np.cos(q[1]), np.sin(q[1])]) + 0.39225 * np.array([np.cos(q[1] + q[2]), np.sin(q[1] + q[2])])
    phi = np.arctan2(w[1], w[0])
    b = q.copy()
    b[1] = 2 * phi - q[1]
    b[2] = -q[2]
    b[3] = q[1] + q[2] + q[3] - b[1] - b[2]
    for j in (1, 2, 3):
        lo, hi = Q_BOUNDS_RAD[j] if j != 2 else q3_bounds(b[1])
        for k in (-2, -1, 0, 1, 2):
            if lo <= b[j] + 2 * np.pi * k <= hi:
                b[j] += 2 * np.pi * k
                break
    return b


def redundant_pair(seed=0, candidates=120, min_reach_m=0.45):
    """Two Table I postures with the same flange position and different arm configurations.

    The elbow flip (elbow_flip) leaves Table I except at a folded elbow (q3 ~ pi, |sin q3| < 0.05:
    281 of 20000 uniform postures have an in-workspace flip, all there), so the pair differs in the
    wrist-1 angle instead: same q1, q5, q6, q4 moved, q2 and q3 solved for the same flange position
    (the UR5's self-motion with the wrist orientation free). The pair with the largest
    |dq2| + |dq3| whose flange is at least min_reach_m from the base axis is taken."""
    best, best_score = None, 0.0
    for a in uniform_postures(candidates, seed=seed):
        target = dh.flange_position(a)
        for q4 in np.linspace(Q_BOUNDS_RAD[3, 0], Q_BOUNDS_RAD[3, 1], 7):
            b0 = a.copy()
            b0[3] = q4
            b, err = solve_position(b0, target, free=(1, 2), iters=20)
            if err > 1e-8 or not in_workspace(b) or np.linalg.norm(target[:2]) < min_reach_m:
                continue
            score = abs(b[1] - a[1]) + abs(b[2] - a[2])
            if score > best_score:
                best, best_score = (a, b), score
    if best is None:
        raise RuntimeError("no redundant pair found")
    return best


# --- attachments ----------------------------------------------------------------------------------
ATTACH_POSTURES = np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2],
                            [3.0, -0.6, 1.5, -2.0, -0.5, 1.0],
                            [4.5, -1.8, 3.2, -0.5, 1.0, 0.0],
                            [2.0, -2.0, 2.6, -2.5, 0.0, 2.0]])


def _py(*args):
    return subprocess.run([sys.executable, *map(str, args)], cwd=REPO_ROOT, check=True)


def collect(out: Path, scenario: str = "", preset: str = "fixed_0kg", generator: str = "uniform", count: int = 4096,
            values_per_joint: int = 4, arms: int = 64) -> Path:
    """A dataset through the real services: lockstep sim (+ scenario) + PID + the collector."""
    stack = Stack(arms=arms, scenario=scenario, realtime=False, sid=f"c{scenario or 'none'}")
    try:
        _py("-m", "services.collector", "--connect", stack.hub, "--preset", preset, "--generator", generator,
            "--count", count, "--values-per-joint", values_per_joint, "--dataset-dir", out, "--min-samplers", 1,
            "--progress-period-s", 10)
    finally:
        stack.close()
    return out


def _rows(data: Path) -> int:
    try:
        return int(json.loads((data / "manifest.json").read_text())["counts"]["rows"])
    except (OSError, KeyError, ValueError):
        return 0


def train_fixed(data: Path, out: Path, hidden=1500, ridge_lambda=1e-5):
    _py("-m", "services.trainer", "train", "--kind", "fixed", "--data", data, "--out", out,
        "--hidden", hidden, "--ridge-lambda", ridge_lambda)


def cmd_models(a) -> int:
    """Uniform-posture datasets and fixed models for the drift and Fig. 5 experiments (no attachment)."""
    out_dir = REPO_ROOT / "models" / "experiments"
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in ("uniform_0kg", "uniform_1kg"):   # the collector presets, shared with the learning report
        data = REPO_ROOT / "data" / name
        if a.collect or _rows(data) < a.count:
            log(f"collect {name} (preset: uniform postures)")
            collect(data, "", name, "uniform", a.count)
        train_fixed(data, out_dir / name, a.hidden)
    return 0


def torque_errors(model_path, data_dir, thresholds=DEFAULT_T) -> dict:
    from shared import dataset as ds
    from shared import elm
    d = ds.read_dataset(data_dir)
    test = ds.select(d, d["split"] == "test")
    q, tau = ds.get_q(test), ds.get_tau(test)
    out = {"n_test": int(len(q))}
    for name, pred in (("learned", elm.load_artifact(model_path).predict_torque(q)), ("nominal", dh.static_torque(q))):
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
        from shared import elm
        from services.interaction.nominal import NominalModel
        res["offline_start_force_n"] = {"learned": predicted_start_forces(sc, elm.load_artifact(model_dir / sc), postures),
                                        "nominal": predicted_start_forces(sc, NominalModel(), postures)}
        log(f"{sc}: torque errors {json.dumps(res['torque'])}")
        stack = Stack(arms=len(postures), scenario="" if sc == "none" else sc, model_dir=model_dir, sid=f"a{sc}")
        try:
            for label, kw in (("learned", dict(model=sc)), ("nominal", dict(nominal=True))):
                stack.start_interaction(**kw)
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
    from shared.attachments import SCENARIOS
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
    from shared import elm
    from services.interaction.nominal import NominalModel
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
            off = {"learned": predicted_start_forces(sc, elm.load_artifact(REPO_ROOT / "models" / "attach" / sc), post),
                   "nominal": predicted_start_forces(sc, NominalModel(), post)}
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


# --- Fig. 5 ---------------------------------------------------------------------------------------
FIG5_WRIST = (1.0, -1.5, 0.3, 0.2)   # q1, q4, q5, q6 of the map (q1 does not matter for a vertical force)


def sensitivity_grid(model, n, thresholds, payload_kg):
    q2 = np.linspace(Q_BOUNDS_RAD[1, 0], Q_BOUNDS_RAD[1, 1], n)
    lo, hi = q3_bounds(q2)
    q3 = np.linspace(lo.min(), hi.max(), 2 * n)
    g2, g3 = np.meshgrid(q2, q3, indexing="ij")
    q = np.zeros(g2.shape + (6,))
    q[..., 0], q[..., 3], q[..., 4], q[..., 5] = FIG5_WRIST
    q[..., 1], q[..., 2] = g2, g3
    f = sensitivity(model, q.reshape(-1, 6), (0, 0, -1), thresholds, payload_kg).reshape(g2.shape)
    f = np.where(in_workspace(q), f, np.nan)
    return q2, q3, f


def cmd_fig5(a) -> int:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from shared import elm
    model = elm.load_artifact(a.model)
    payload = float(model.metadata.get("model", {}).get("payload_kg", 1.0))
    sets = {"default": DEFAULT_T}
    if a.table4_thresholds and Path(a.table4_thresholds).exists():
        sets["table4"] = np.asarray(json.loads(Path(a.table4_thresholds).read_text())["thresholds_nm"])
    out = {"model": str(a.model), "payload_kg": payload, "wrist": FIG5_WRIST, "load_avg": load_avg()}
    IMG_DIR.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(sets), 2, figsize=(11, 4.2 * len(sets)), squeeze=False)
    for row, (tname, thr) in enumerate(sets.items()):
        q2, q3, f = sensitivity_grid(model, a.grid, thr, payload)
        vmax = float(np.nanpercentile(f, 99)) if a.vmax <= 0 else a.vmax
        stats = {}
        for col, (sign, title) in enumerate(((1, "sin q3 > 0 (q3 in (0, pi))"), (-1, "sin q3 < 0 (q3 in (pi, 4.36], i.e. q3 - 2pi < 0)"))):
            ax = axes[row, col]
            mask = (np.sign(np.sin(q3))[None, :] == sign)
            fm = np.where(mask, f, np.nan)
            q3_plot = q3 if sign > 0 else q3 - 2 * np.pi
            im = ax.pcolormesh(q2, q3_plot, np.clip(fm, 0, vmax).T, shading="nearest", cmap="viridis", vmin=0, vmax=vmax)
            cols = mask[0]
            ax.set_ylim(q3_plot[cols].min() - 0.05, q3_plot[cols].max() + 0.05)
            ax.set_xlabel("q2 [rad]")
            ax.set_ylabel("q3 [rad]")
            ax.set_title(f"({'ab'[col]}) thresholds {tname}: {title}", fontsize=8)
            fig.colorbar(im, ax=ax, label="extra downward flange force [N]")
            v = fm[np.isfinite(fm)]
            stats["pos" if sign > 0 else "neg"] = dict(n=int(v.size), min_n=float(v.min()), median_n=float(np.median(v)),
                                                      max_n=float(v.max()), zero_frac=float((v == 0).mean()))
        out[f"map_{tname}"] = dict(thresholds_nm=np.asarray(thr).tolist(), **stats)
        out[f"grid_{tname}"] = dict(q2=q2.tolist(), q3=q3.tolist(), force_n=np.where(np.isfinite(f), f, -1).tolist())
    fig.suptitle(f"Fig. 5a/b: downward force at the flange that starts a posture update "
                 f"({Path(a.model).name}, {payload:g} kg payload; q1,q4,q5,q6 = {FIG5_WRIST})", fontsize=9)
    fig.tight_layout()
    fig.savefig(IMG_DIR / "handling_fig5ab.png", dpi=110)
    plt.close(fig)
    # (c, d): directional forces at a redundant pair, horizontal plane and vertical plane through base.
    qa, qb = redundant_pair(a.seed)
    angles = np.linspace(0, 2 * np.pi, 145)
    p = dh.flange_position(qa)
    radial = np.r_[p[:2] / np.linalg.norm(p[:2]), 0.0]
    planes = {"horizontal (x-y)": [(np.cos(t), np.sin(t), 0.0) for t in angles],
              "vertical (radial-z)": [tuple(np.cos(t) * radial + np.sin(t) * np.array([0, 0, 1.0])) for t in angles]}
    fig, axes = plt.subplots(1, 2, subplot_kw={"projection": "polar"}, figsize=(11, 5))
    out["pair"] = dict(q_a=qa.tolist(), q_b=qb.tolist(), flange_m=p.tolist(),
                       flange_b_m=dh.flange_position(qb).tolist())
    for ax, (pname, dirs) in zip(axes, planes.items()):
        rmax = 0.0
        for q, lab in ((qa, "posture A"), (qb, "posture B")):
            f = np.array([sensitivity(model, q, d, DEFAULT_T, payload)[0] for d in dirs])
            rmax = max(rmax, float(np.max(f[np.isfinite(f)])))
            ax.plot(angles, np.clip(f, 0, 1e3), label=lab)
            out["pair"][f"{pname}:{lab}"] = dict(min_n=float(f.min()), median_n=float(np.median(f)),
                                                 max_n=float(np.max(f[np.isfinite(f)])))
        ax.set_rmax(1.1 * rmax)
        ax.set_title(f"({'cd'[list(planes).index(pname)]}) {pname}: force to start [N]", fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Fig. 5c/d (thresholds default): same flange position {np.round(p, 3).tolist()} m; A = {np.round(qa, 2).tolist()}, "
                 f"B = {np.round(qb, 2).tolist()}", fontsize=8)
    fig.tight_layout()
    fig.savefig(IMG_DIR / "handling_fig5cd.png", dpi=110)
    plt.close(fig)
    if a.verify:
        out["verify"] = verify_fig5(model, a, payload)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1))
    log(json.dumps({k: v for k, v in out.items() if not k.startswith("grid")}, indent=1))
    return 0


def verify_fig5(model, a, payload):
    """A few map postures on the real-time stack: downward ramp, force at the first target update."""
    rng = np.random.default_rng(a.seed)
    cand = []
    for q in uniform_postures(400, seed=a.seed + 1):
        q[[0, 3, 4, 5]] = FIG5_WRIST
        if in_workspace(q):
            cand.append(q)
    cand = np.array(cand)
    pred = sensitivity(model, cand, (0, 0, -1), DEFAULT_T, payload)
    ok = np.flatnonzero((pred > 3) & (pred < 0.7 * a.max_force))
    pick = cand[rng.choice(ok, size=min(a.verify, ok.size), replace=False)]
    stack = Stack(arms=len(pick), payload_kg=payload, model_dir=Path(a.model).parent, sid="f5")
    try:
        stack.start_interaction(model=Path(a.model).name)
        r = measure_start_force(stack, pick, (0, 0, -1), a.rate, a.max_force)
    finally:
        stack.close()
    predicted = sensitivity(model, pick, (0, 0, -1), DEFAULT_T, payload)
    log(f"verify: predicted {np.round(predicted, 2).tolist()} N, measured {np.round(r['force_n'], 2).tolist()} N")
    return dict(postures=pick.tolist(), predicted_n=predicted.tolist(), measured_n=r["force_n"], rate_n_per_s=a.rate)


# --- drift ----------------------------------------------------------------------------------------
def cmd_drift(a) -> int:
    postures = uniform_postures(a.postures, seed=a.seed)
    load0 = load_avg()
    stack = Stack(arms=len(postures), scenario=a.scenario, model_dir=Path(a.model_dir), sid="d0")
    try:
        stack.start_interaction(model=a.model)
        r = measure_drift(stack, postures, a.seconds)
    finally:
        stack.close()
    d = np.asarray(r["drift_rad"])
    out = dict(postures=postures.tolist(), seconds=a.seconds, model=a.model, load_avg=[load0, load_avg()], **r,
               max_mrad=float(1e3 * d.max()), all_below_1mrad=bool((d < 1e-3).all()),
               realtime_factor=r["sim_s"] / r["wall_s"])
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1))
    for i, (q, dd) in enumerate(zip(postures, d)):
        print(f"posture {i:2d} {np.round(q, 2).tolist()}: max |dq| {1e3 * dd:.4f} mrad, flange {r['flange_mm'][i]:.4f} mm")
    print(f"max {1e3 * d.max():.4f} mrad over {len(d)} postures, {r['sim_s']:.1f} s sim / {r['wall_s']:.1f} s wall; "
          f"goal < 1 mrad: {'PASS' if out['all_below_1mrad'] else 'FAIL'}; load {load0} -> {load_avg()}")
    return 0 if out["all_below_1mrad"] else 1


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.interaction.experiments", description=__doc__.splitlines()[0])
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
    a = p.parse_args(argv)
    import signal
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))   # run the finally blocks: stop the stacks
    return {"attachments": cmd_attachments, "fig5": cmd_fig5, "drift": cmd_drift, "models": cmd_models, "report": cmd_report,
            "stability": cmd_stability}[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
