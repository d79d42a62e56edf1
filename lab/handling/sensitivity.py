"""The sensitivity of hand guiding (paper Fig. 5), offline from the interaction core's rule.

At rest the measured torque is tau = g(q) - J(q)^T F, so the error is e = r(q) + J^T F with
r = tau_hat(q) - g(q) the model's residual; joint i starts the target when |e_i| > T_i. For a force
F = f d (unit d) the smallest such f is min_i f_i with f_i = (T_i - r_i) / a_i (a_i > 0) or
(T_i + r_i) / -a_i (a_i < 0), a = J^T d.

On an arm with joint friction (the ur5 profile) a push is first absorbed by the joints' stiction:
the measured torque does not change until a joint breaks away, so no rule can start the arm below
the passive friction floor min_i tau_s,i / |a_i| (lab/handling/friction.py), and the measured torque
at rest is not g(q) but anywhere in the band, so the rule above does not give the start force. On
such a profile the map is that floor, beside the start force measured in process
(runs/experiments/friction_<profile>.json), and --verify pushes on the real-time stack.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.handling.common import (IMG_DIR, experiment_models, interaction_extra, img_path, load_avg, log,
                                 profile_thresholds, require_profile, run_path, table4_dir)
from lab.handling.geometry import FIG5_WRIST, map_grid, passive_floor
from lab.handling.measure import measure_start_force, realtime_ok
from lab.harness import Stack
from shared import models
from shared.config import require
from shared.ur5 import dh
from shared.ur5.profiles import profile as robot_profile
from shared.workspace import Q_BOUNDS_RAD, in_workspace, q3_bounds, uniform_postures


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
    jt = np.einsum("nki,k->ni", dh.flange_jacobian(q), np.asarray(direction, float))
    return start_force(r, jt, thresholds)


def solve_position(q_init, target_xyz, free=(1, 2, 3), iters=50):
    """Gauss-Newton on the free joints so the flange sits at target_xyz (a small IK)."""
    q = np.array(q_init, float)
    free = list(free)
    for _ in range(iters):
        err = dh.flange_position(q) - target_xyz
        if np.linalg.norm(err) < 1e-10:
            break
        j = dh.flange_jacobian(q)[:, free]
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


# --- Fig. 5 ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Fig5Config:
    """`python -m lab.handling fig5`."""
    profile: str = field(default="ur5", metadata={"help": "robot profile"})
    model: str | None = field(default=None, metadata={"help": "default models/experiments/<profile>/uniform_1kg"})
    table4_thresholds: str | None = field(default=None, metadata={
        "help": "default models/table4/<profile>/thresholds_1kg.json"})
    grid: int = field(default=45, metadata={"help": "map grid: n values of q2 x 2n of q3"})
    vmax_n: float = field(default=0.0, metadata={"help": "colour scale top [N] (0: 99th percentile)"})
    seed: int = field(default=0, metadata={"help": "seed of the redundant pair and of the verified postures"})
    verify: int = field(default=0, metadata={"help": "postures checked on the real-time stack"})
    rate_n_per_s: float = field(default=5.0, metadata={"help": "verify: ramp rate [N/s]"})
    max_force_n: float = field(default=60.0, metadata={"help": "verify: ramp top [N]"})
    out: Path | None = field(default=None, metadata={"help": "default runs/experiments/fig5_<profile>.json"})

    def __post_init__(self):
        require_profile(self.profile)
        require(self.grid >= 2, f"grid must be >= 2, got {self.grid}")
        require(self.verify >= 0, f"verify must be >= 0, got {self.verify}")


def sensitivity_grid(model, n, thresholds, payload_kg):
    q2, q3, q = map_grid(n)
    f = sensitivity(model, q.reshape(-1, 6), (0, 0, -1), thresholds, payload_kg).reshape(q.shape[:2])
    f = np.where(in_workspace(q), f, np.nan)
    return q2, q3, f


def floor_grid(n, stiction_nm):
    """The passive friction floor (downward push) over the map grid of sensitivity_grid."""
    q2, q3, q = map_grid(n)
    f = passive_floor(q.reshape(-1, 6), (0, 0, -1), stiction_nm).reshape(q.shape[:2])
    return q2, q3, np.where(in_workspace(q), f, np.nan)


def _map_stats(q3, f):
    stats = {}
    for sign in (1, -1):
        mask = (np.sign(np.sin(q3))[None, :] == sign)
        v = np.where(mask, f, np.nan)
        v = v[np.isfinite(v)]
        stats["pos" if sign > 0 else "neg"] = dict(n=int(v.size), min_n=float(v.min()), median_n=float(np.median(v)),
                                                  max_n=float(v.max()), zero_frac=float((v == 0).mean()))
    return stats


def _pyplot():
    # matplotlib only where a figure is drawn
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def cmd_fig5(cfg: Fig5Config) -> int:
    model_path = cfg.model or str(experiment_models(cfg.profile) / "uniform_1kg")
    model = models.load_artifact(model_path)
    payload = float(model.metadata.get("model", {}).get("payload_kg", 1.0))
    stiction = np.asarray(robot_profile(cfg.profile).stiction_nm, float)
    settings_t = profile_thresholds(cfg.profile)
    # With friction the measured torque at rest is not g(q) (it sits in the stiction band), so the
    # offline rule does not apply: the map is the passive floor, beside the start force measured in
    # process (python -m lab.handling friction, runs/experiments/friction_<profile>.json).
    friction = stiction.max() > 0
    measured = run_path("friction", cfg.profile)
    measured = json.loads(measured.read_text()) if friction and measured.exists() else None
    out = {"profile": cfg.profile, "model": str(model_path), "payload_kg": payload, "wrist": FIG5_WRIST,
           "settings_thresholds_nm": settings_t.tolist(), "stiction_nm": stiction.tolist(), "load_avg": load_avg()}
    IMG_DIR.mkdir(parents=True, exist_ok=True)
    plot_maps(out, model, model_path, payload, cfg, map_rows(cfg, friction, settings_t, stiction), measured)
    plot_pair(out, model, payload, cfg, friction, settings_t, stiction)
    if cfg.verify:
        out["verify"] = verify_fig5(model, model_path, cfg, payload, settings_t, stiction)
    path = cfg.out or run_path("fig5", cfg.profile)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    log(json.dumps({k: v for k, v in out.items() if not k.startswith("grid")}, indent=1))
    return 0


def map_rows(cfg: Fig5Config, friction: bool, settings_t, stiction) -> dict:
    """The rows of Fig. 5a/b, {name: (kind, thresholds)}: the rule with the settings' and the Table IV
    thresholds (when that file is there), or on a profile with friction the passive floor."""
    if friction:
        return {"friction floor": ("floor", stiction)}
    table4 = (cfg.table4_thresholds if cfg.table4_thresholds is not None
              else str(table4_dir(cfg.profile) / "thresholds_1kg.json"))
    rows = {"settings": ("rule", settings_t)}
    if table4 and Path(table4).exists():
        rows["table4"] = ("rule", np.asarray(json.loads(Path(table4).read_text())["thresholds_nm"]))
    return rows


def plot_maps(out: dict, model, model_path, payload: float, cfg: Fig5Config, rows: dict, measured) -> None:
    """Fig. 5a/b (and e/f: the measured start force) into docs/img; their figures into out."""
    plt = _pyplot()
    n_rows = len(rows) + (measured is not None)
    fig, axes = plt.subplots(n_rows, 2, figsize=(11, 4.2 * n_rows), squeeze=False)
    for row, (tname, (kind, thr)) in enumerate(rows.items()):
        if kind == "rule":
            q2, q3, f = sensitivity_grid(model, cfg.grid, thr, payload)
            what = f"rule, thresholds {tname}"
        else:
            q2, q3, f = floor_grid(cfg.grid, thr)
            what = "passive friction floor"
        vmax = float(np.nanpercentile(f, 99)) if cfg.vmax_n <= 0 else cfg.vmax_n
        _plot_map_row(fig, axes[row], q2, q3, f, vmax, what)
        key = "floor" if kind == "floor" else tname
        out[f"map_{key}"] = dict(thresholds_nm=np.asarray(thr).tolist(), **_map_stats(q3, f))
        out[f"grid_{key}"] = dict(q2=q2.tolist(), q3=q3.tolist(), force_n=np.where(np.isfinite(f), f, -1).tolist())
    if measured is not None:
        out["measured"] = plot_measured(fig, axes[len(rows)], measured, vmax)
    fig.suptitle(f"Fig. 5a/b, profile {cfg.profile}: downward force at the flange that starts a posture update "
                 f"({Path(model_path).name}, {payload:g} kg payload; q1,q4,q5,q6 = {FIG5_WRIST})", fontsize=9)
    fig.tight_layout()
    fig.savefig(img_path("handling_fig5ab", cfg.profile), dpi=110)
    plt.close(fig)


def _plot_map_row(fig, axes, q2, q3, f, vmax: float, what: str) -> None:
    """One row of Fig. 5a/b: the map over q2 x q3, sin q3 > 0 left and < 0 right."""
    for col, (sign, title) in enumerate(((1, "sin q3 > 0 (q3 in (0, pi))"), (-1, "sin q3 < 0 (q3 in (pi, 4.36], i.e. q3 - 2pi < 0)"))):
        ax = axes[col]
        mask = (np.sign(np.sin(q3))[None, :] == sign)
        fm = np.where(mask, f, np.nan)
        q3_plot = q3 if sign > 0 else q3 - 2 * np.pi
        im = ax.pcolormesh(q2, q3_plot, np.clip(fm, 0, vmax).T, shading="nearest", cmap="viridis", vmin=0, vmax=vmax)
        cols = mask[0]
        ax.set_ylim(q3_plot[cols].min() - 0.05, q3_plot[cols].max() + 0.05)
        ax.set_xlabel("q2 [rad]")
        ax.set_ylabel("q3 [rad]")
        ax.set_title(f"({'ab'[col]}) {what}: {title}", fontsize=8)
        fig.colorbar(im, ax=ax, label="downward flange force [N]")


def plot_pair(out: dict, model, payload: float, cfg: Fig5Config, friction: bool, settings_t, stiction) -> None:
    """Fig. 5c/d: directional forces at a redundant pair, in the horizontal plane and in the vertical
    plane through the base, into docs/img; their figures into out["pair"]."""
    plt = _pyplot()
    qa, qb = redundant_pair(cfg.seed)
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
            if not friction:
                f = np.array([sensitivity(model, q, d, settings_t, payload)[0] for d in dirs])
                ax.plot(angles, np.clip(f, 0, 1e3), label=f"{lab}: rule")
                stats = dict(min_n=float(f.min()), median_n=float(np.median(f)), max_n=float(np.max(f[np.isfinite(f)])))
            else:
                f = np.array([passive_floor(q, d, stiction)[0] for d in dirs])
                ax.plot(angles, np.clip(f, 0, 1e3), label=f"{lab}: passive friction floor")
                stats = dict(floor_min_n=float(f.min()), floor_median_n=float(np.median(f)),
                             floor_max_n=float(np.max(f[np.isfinite(f)])))
            rmax = max(rmax, float(np.max(f[np.isfinite(f)])))
            out["pair"][f"{pname}:{lab}"] = stats
        ax.set_rmax(1.1 * rmax)
        ax.set_title(f"({'cd'[list(planes).index(pname)]}) {pname}: force to start [N]", fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
    what = "passive friction floor" if friction else f"rule, thresholds {settings_t.tolist()} Nm"
    fig.suptitle(f"Fig. 5c/d, profile {cfg.profile} ({what}): same flange position "
                 f"{np.round(p, 3).tolist()} m; A = {np.round(qa, 2).tolist()}, B = {np.round(qb, 2).tolist()}", fontsize=8)
    fig.tight_layout()
    fig.savefig(img_path("handling_fig5cd", cfg.profile), dpi=110)
    plt.close(fig)


def plot_measured(fig, axes, res: dict, vmax: float) -> dict:
    """The in-process start force of the friction-aware rule at the friction experiment's map
    postures (left) and its ratio to the passive floor (right)."""
    q = np.asarray(res["map_postures"])
    r = res["rules"].get("aware") or next(iter(res["rules"].values()))
    f = np.asarray(r["start_force_n"], float)
    f = np.where(f < 0, np.nan, f)
    ratio = f / np.asarray(res["floor_n"])
    for ax, v, top, label in ((axes[0], f, vmax, "start force [N]"), (axes[1], ratio, 3.0, "start force / passive floor")):
        sc = ax.scatter(q[:, 1], q[:, 2], c=np.clip(v, 0, top), cmap="viridis", vmin=0, vmax=top, s=60, edgecolors="k")
        ax.scatter(q[np.isnan(v), 1], q[np.isnan(v), 2], marker="x", c="r", s=60)
        ax.set_xlabel("q2 [rad]")
        ax.set_ylabel("q3 [rad]")
        fig.colorbar(sc, ax=ax, label=label)
    axes[0].set_title("(e) friction-aware rule, measured in process: downward 5 N/s ramp, flange moved 1 mm", fontsize=8)
    axes[1].set_title(f"(f) the same / passive friction floor (median {r['ratio_median']:.2f})", fontsize=8)
    return dict(rule="aware" if "aware" in res["rules"] else next(iter(res["rules"])), ratio_median=r["ratio_median"],
                ratio_p10=r["ratio_p10"], ratio_p90=r["ratio_p90"], n=int(len(q)))


def verify_fig5(model, model_path, cfg: Fig5Config, payload, thresholds, stiction):
    """A few map postures on the real-time stack of the profile, the interaction service on the
    profile's settings: downward ramp, force at the first target update; beside the offline rule
    and the passive friction floor."""
    rng = np.random.default_rng(cfg.seed)
    cand = []
    for q in uniform_postures(400, seed=cfg.seed + 1):
        q[[0, 3, 4, 5]] = FIG5_WRIST
        if in_workspace(q):
            cand.append(q)
    cand = np.array(cand)
    if stiction.max() > 0:     # the start force lies between 0.5 and 2.5 x the floor (in process)
        pred = passive_floor(cand, (0, 0, -1), stiction)
        ok = np.flatnonzero((pred > 3) & (pred < cfg.max_force_n / 2.5))
    else:
        pred = sensitivity(model, cand, (0, 0, -1), thresholds, payload)
        ok = np.flatnonzero((pred > 1.5) & (pred < 0.7 * cfg.max_force_n))
    if ok.size == 0:
        raise RuntimeError("no map posture to verify in the force range")
    pick = cand[rng.choice(ok, size=min(cfg.verify, ok.size), replace=False)]
    load0 = load_avg()
    stack = Stack(arms=len(pick), payload_kg=payload, model_dir=Path(model_path).parent, sid="f5", profile=cfg.profile)
    try:
        stack.start_interaction(thresholds, model=Path(model_path).name, extra=interaction_extra(cfg.profile))
        t0, s0 = time.monotonic(), stack.client.newest().sim_time_s
        r = measure_start_force(stack, pick, (0, 0, -1), cfg.rate_n_per_s, cfg.max_force_n)
        factor = (stack.client.newest().sim_time_s - s0) / (time.monotonic() - t0)
    finally:
        stack.close()
    predicted = sensitivity(model, pick, (0, 0, -1), thresholds, payload) if stiction.max() == 0 else np.full(len(pick), np.nan)
    floor = passive_floor(pick, (0, 0, -1), stiction)
    log(f"verify {cfg.profile}: rule {np.round(predicted, 2).tolist()} N, floor {np.round(floor, 2).tolist()} N, "
        f"measured {np.round(r['force_n'], 2).tolist()} N (real-time factor {factor:.2f})")
    return dict(postures=pick.tolist(), predicted_n=np.where(np.isfinite(predicted), predicted, -1).tolist(),
                floor_n=floor.tolist(), measured_n=r["force_n"],
                drifting=r["drifting"], rate_n_per_s=cfg.rate_n_per_s, realtime_factor=factor, realtime_valid=realtime_ok(factor),
                load_avg=[load0, load_avg()])
