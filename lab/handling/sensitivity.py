"""The sensitivity of hand guiding (paper Fig. 5), offline from the interaction core's rule.

At rest the measured torque is tau = g(q) - J(q)^T F, so the error is e = r(q) + J^T F with
r = tau_hat(q) - g(q) the model's residual; joint i starts the target when |e_i| > T_i. For a force
F = f d (unit d) the smallest such f is min_i f_i with f_i = (T_i - r_i) / a_i (a_i > 0) or
(T_i + r_i) / -a_i (a_i < 0), a = J^T d.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lab.handling.common import DEFAULT_T, IMG_DIR, load_avg, log
from lab.handling.measure import measure_start_force
from lab.harness import Stack
from shared import models
from shared.ur5 import dh
from shared.workspace import Q_BOUNDS_RAD, in_workspace, q3_bounds, uniform_postures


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
    model = models.load_artifact(a.model)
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
        stack.start_interaction(DEFAULT_T, model=Path(a.model).name)
        r = measure_start_force(stack, pick, (0, 0, -1), a.rate, a.max_force)
    finally:
        stack.close()
    predicted = sensitivity(model, pick, (0, 0, -1), DEFAULT_T, payload)
    log(f"verify: predicted {np.round(predicted, 2).tolist()} N, measured {np.round(r['force_n'], 2).tolist()} N")
    return dict(postures=pick.tolist(), predicted_n=predicted.tolist(), measured_n=r["force_n"], rate_n_per_s=a.rate)
