"""The guiding benchmark's measurements (benchmarks/bench_guiding.py is the command and says what each
figure is): step pushes, start and keep-moving ramps and drift at rest in lockstep on the services'
cores (GuidedArms), the same pushes on a real-time stack, and the results page with its plot."""
from __future__ import annotations

import os
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from lab.handling.common import handling_settings, interaction_extra, profile_thresholds
from lab.handling.friction import GuidedArms, drift, keep_moving_forces, passive_floor, quantiles, start_forces
from lab.harness import Stack
from services.interaction.core import InteractionConfig
from services.virtual_human.core import PushConfig
from services.virtual_human.main import push
from shared.models import NominalModel
from shared.ur5 import dh
from shared.ur5.profiles import profile as robot_profile
from shared.workspace import uniform_postures

DIRECTIONS = {"+x": (1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "-z": (0.0, 0.0, -1.0)}
RULES = ("settings", "paper", "aware", "admittance")
FRICTION_MODE = {"paper": "off", "aware": "aware", "admittance": "admittance"}
PUSH_N, HOLD_S, WINDOW_S, SETTLE_S = 30.0, 1.0, 3.0, 1.0
RAMP_MAX_N = 80.0
GOALS = {"ur5": {"follow_m": 0.15, "stopped_fraction": 1.0, "overshoot_m": 0.005, "start_ratio_median": 1.2,
                 "start_ratio_p90": 1.5, "keep_moving_ratio_median": 0.5, "drift_max_mrad": 1.0},
         "ideal": {"follow_m": 0.18, "stopped_fraction": 1.0, "drift_max_mrad": 1.0}}


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, flush=True)


def rule_config(profile: str, rule: str) -> InteractionConfig:
    """The profile's deploy settings for the rule (see the module docstring)."""
    s = handling_settings(profile)
    names = {f.name for f in fields(InteractionConfig)}
    given = {k: tuple(v) if isinstance(v, list) else v for k, v in s.items() if k in names}
    if rule != "settings" and given.get("friction_mode") != FRICTION_MODE[rule]:
        own = {k: v for k, v in given.items() if not k.startswith(("admittance_", "friction_"))}
        given = {**own, "friction_mode": FRICTION_MODE[rule]}
    return replace(InteractionConfig(**given), nice=0)


def _arms(profile, rule, postures, seed):
    return GuidedArms(profile, NominalModel(), postures, rule_config(profile, rule), seed=seed, settle_s=SETTLE_S)


def step_pushes(profile: str, rule: str, postures, seed: int) -> dict:
    """One arm per (posture, direction): a 30 N step push held 1 s, observed 3 s."""
    dirs = np.array(list(DIRECTIONS.values()))
    q = np.repeat(postures, len(dirs), axis=0)
    d = np.tile(dirs, (len(postures), 1))
    arms = _arms(profile, rule, q, seed)
    start = dh.flange_position(arms.sim.q)
    n = int(round(WINDOW_S / arms.period))
    n_push = int(round(HOLD_S / arms.period))
    along, flange = np.zeros((n, arms.k)), np.zeros((n, arms.k, 3))
    for i in range(n):
        f = PUSH_N if i < n_push else 0.0
        arms.tick(np.column_stack([f * d, np.zeros((arms.k, 3))]))
        flange[i] = dh.flange_position(arms.sim.q)
        along[i] = np.einsum("kx,kx->k", flange[i] - start, d)
    floor = np.array([passive_floor(q[k], d[k], robot_profile(profile).stiction_nm)[0] for k in range(arms.k)])
    w = int(round(0.3 / arms.period))
    speed = (along[n_push - 1] - along[n_push - 1 - w]) / (w * arms.period)
    last = int(round(1.5 / arms.period))
    moved_late = np.linalg.norm(flange[-1] - flange[-last], axis=1)
    return {"follow_m": along[-1], "at_release_m": along[n_push - 1], "overshoot_m": along[-1] - along[n_push - 1],
            "stopped": moved_late < 1e-3, "speed_mps": speed,
            "speed_per_newton": speed / np.maximum(PUSH_N - np.where(np.isfinite(floor), floor, 0.0), 1e-9),
            "floor_n": floor, "direction": d, "q": q, "trace_dt_s": 10 * arms.period,
            "trace_along_m": np.percentile(along[::10], [10, 50, 90], axis=1).T}


def ramps(profile: str, rule: str, postures, seed: int) -> dict:
    """Start and keep-moving forces per (posture, direction), over the passive and kinetic floors."""
    p = robot_profile(profile)
    start, keep, floor_s, floor_k = [], [], [], []
    for name, d in DIRECTIONS.items():
        floor_s.append(passive_floor(postures, d, p.stiction_nm))
        floor_k.append(passive_floor(postures, d, p.coulomb_nm))
        # the ramp goes to twice the highest floor (at least RAMP_MAX_N): an arm that cannot start
        # below its floor does not count as one that never starts
        finite = floor_s[-1][np.isfinite(floor_s[-1])]
        max_n = max(RAMP_MAX_N, 2.0 * float(finite.max())) if finite.size else RAMP_MAX_N
        arms = _arms(profile, rule, postures, seed)
        start.append(start_forces(arms, d, max_n=max_n)["force_n"])
        arms = _arms(profile, rule, postures, seed)
        keep.append(keep_moving_forces(arms, d, max_n=max_n)["keep_n"])
    start, keep, floor_s, floor_k = (np.concatenate(x) for x in (start, keep, floor_s, floor_k))
    frictionless = not np.any(p.stiction_nm)
    start_ratio = None if frictionless else start / floor_s
    keep_ratio = None if frictionless else keep / floor_k
    return {"start_n": start, "keep_n": keep, "floor_static_n": floor_s, "floor_kinetic_n": floor_k,
            "start_ratio": start_ratio, "keep_ratio": keep_ratio}


def drift_at_rest(profile: str, rule: str, n: int, seconds: float, seed: int) -> np.ndarray:
    arms = _arms(profile, rule, uniform_postures(n, seed=seed + 500), seed + 1)
    return drift(arms, seconds)


def realtime_check(profile: str, rule: str, postures, lockstep: dict) -> dict:
    """The step pushes along +x at these postures on a real-time stack (simulator, PID, the
    interaction service with the rule's settings file and the nominal model), pushed by the
    virtual human's push (services.virtual_human.main.push); beside the lockstep figures of the
    same pushes (lockstep: step_pushes' result)."""
    mode = FRICTION_MODE.get(rule)
    stack = Stack(arms=1, realtime=True, sid=f"bg-{profile}", profile=profile)
    reports = []
    try:
        stack.start_interaction(profile_thresholds(profile), nominal=True,
                                extra=interaction_extra(profile, None if rule == "settings" else mode))
        for q in postures:
            stack.teleport_and_wait_active(q[None])
            reports.append(push(stack.session, PushConfig(sampler_id=stack.sid, profile="step", direction=DIRECTIONS["+x"],
                                                          force_n=PUSH_N, delay_s=1.0, hold_s=HOLD_S,
                                                          after_s=WINDOW_S - HOLD_S)))
            log(f"[{profile} {rule}] real time: {reports[-1]['along_push_final_m']:.4f} m, stopped {reports[-1]['stopped']}")
    finally:
        stack.close()
    rt = np.array([r["along_push_final_m"] for r in reports])
    ls = np.asarray(lockstep["follow_m"]).reshape(-1, len(DIRECTIONS))[: len(postures), 0]
    return {"postures": np.asarray(postures).tolist(), "follow_m": rt.tolist(), "lockstep_follow_m": ls.tolist(),
            "follow_median_m": float(np.median(rt)), "lockstep_follow_median_m": float(np.median(ls)),
            "ratio_to_lockstep": float(np.median(rt) / max(np.median(ls), 1e-9)),
            "stopped_fraction": float(np.mean([r["stopped"] for r in reports])),
            "stopped_rule": "the virtual human's: < 1 mm over the last 1 s of the 2 s after release"}


def _median(x):
    return None if x is None else float(np.median(np.where(np.isnan(x), np.inf, x)))


def run_rule(profile: str, rule: str, a) -> dict:
    t0 = time.perf_counter()
    postures = uniform_postures(a.postures, seed=a.seed)
    steps = step_pushes(profile, rule, postures, a.seed)
    r = ramps(profile, rule, postures, a.seed)
    d = drift_at_rest(profile, rule, a.drift_postures, a.drift_s, a.seed)
    rt = realtime_check(profile, rule, postures[: a.realtime_postures], steps) if a.realtime_postures else None
    sr = r["start_ratio"]
    out = {"profile": profile, "rule": rule, "friction_mode": rule_config(profile, rule).friction_mode,
           "pushes": int(len(steps["follow_m"])),
           "follow_m": float(np.median(steps["follow_m"])), "follow_min_m": float(np.min(steps["follow_m"])),
           "stopped_fraction": float(np.mean(steps["stopped"])),
           "overshoot_m": float(np.median(steps["overshoot_m"])), "overshoot_max_m": float(np.max(steps["overshoot_m"])),
           "start_ratio_median": None if sr is None else quantiles(sr, (50,))[0],
           "start_ratio_p90": None if sr is None else quantiles(sr, (90,))[0],
           "start_force_median_n": quantiles(r["start_n"], (50,))[0],
           "keep_moving_ratio_median": _median(r["keep_ratio"]),
           "keep_moving_force_median_n": _median(r["keep_n"]),
           "speed_per_newton": float(np.median(steps["speed_per_newton"])),
           "drift_max_mrad": float(1e3 * d.max()), "drift_postures": int(len(d)), "drift_s": a.drift_s,
           "per_push": {k: np.asarray(v).tolist() for k, v in steps.items() if k not in ("trace_along_m", "trace_dt_s")},
           "trace_along_p10_p50_p90_m": steps["trace_along_m"].tolist(), "trace_dt_s": steps["trace_dt_s"],
           "ramps": {k: (None if v is None else np.asarray(v).tolist()) for k, v in r.items()},
           "realtime": rt, "wall_s": time.perf_counter() - t0, "load_avg": os.getloadavg()}
    goals = GOALS.get(profile, {})
    out["goals"] = goals
    out["goals_met"] = {k: _meets(k, out[k], g) for k, g in goals.items()}
    return out


def _meets(name, value, goal) -> bool | None:
    if value is None:
        return None
    if name in ("follow_m", "stopped_fraction"):
        return bool(value >= goal)
    return bool(value <= goal)


SHOWN = ("follow_m", "stopped_fraction", "overshoot_m", "start_ratio_median", "start_ratio_p90",
         "keep_moving_ratio_median", "speed_per_newton", "drift_max_mrad")


def _cell(v, name):
    if v is None:
        return "-"
    if name in ("follow_m", "overshoot_m"):
        return f"{100 * v:.1f} cm" if name == "follow_m" else f"{1000 * v:.1f} mm"
    if name == "speed_per_newton":
        return f"{1000 * v:.1f} mm/s/N"
    return f"{v:.2f}" if np.isfinite(v) else "inf"


def plot(results: dict, path: Path) -> None:
    """Force and flange travel along the push over time (median and p10-p90 over the pushes), one
    panel per profile, one curve per rule."""
    import matplotlib   # only where a figure is drawn
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    profiles = sorted({r["profile"] for r in results["runs"].values()}, key=["ideal", "ur5", "ur5_cb3"].index)
    fig, axes = plt.subplots(1, len(profiles), figsize=(6 * len(profiles), 4), squeeze=False)
    for ax, prof in zip(axes[0], profiles):
        for name, r in results["runs"].items():
            if r["profile"] != prof:
                continue
            tr = np.asarray(r["trace_along_p10_p50_p90_m"]) * 100
            t = np.arange(len(tr)) * r["trace_dt_s"]
            line, = ax.plot(t, tr[:, 1], label=f"{r['rule']} ({r['friction_mode']}): median")
            ax.fill_between(t, tr[:, 0], tr[:, 2], color=line.get_color(), alpha=0.15)
        f = ax.twinx()
        t = np.linspace(0, WINDOW_S, 301)
        f.plot(t, np.where(t < HOLD_S, PUSH_N, 0.0), "k:", lw=1)
        f.set_ylabel("push [N] (dotted)")
        f.set_ylim(0, 2 * PUSH_N)
        ax.set_title(f"{prof}: {PUSH_N:g} N step push for {HOLD_S:g} s")
        ax.set_xlabel("time since the push began [s]")
        ax.set_ylabel("flange travel along the push [cm] (band: p10-p90)")
        ax.legend(loc="upper left", fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def markdown(results: dict, img: str) -> str:
    """The guiding page: every run's figures beside the goals, the real-time check, the plot."""
    lines = ["# Guiding feel: what a person feels, per robot profile and rule", "",
             f"Generated by `{results['command']}` (benchmarks/bench_guiding.py says what each figure is"
             + (f"; the real-time table by `{results['command_realtime']}`" if results.get("command_realtime") else "")
             + "). "
             "In lockstep, in process, on the services' own cores, with the nominal analytic model; "
             f"{results['runs'][next(iter(results['runs']))]['pushes']} pushes per run (postures uniform in Table I, "
             "+x, +y and -z each). Machine: " + results.get("machine", "-") + ".", ""]
    head = ["profile", "rule", *SHOWN, "wall s", "load"]
    lines += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in results["runs"].values():
        cells = [r["profile"], f"{r['rule']} ({r['friction_mode']})"]
        for k in SHOWN:
            c = _cell(r[k], k)
            met = r["goals_met"].get(k)
            cells.append(c + ("" if met is None else (" ok" if met else " **missed**")))
        cells += [f"{r['wall_s']:.0f}", f"{r['load_avg'][0]:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Goals: " + "; ".join(f"`{p}`: " + ", ".join(f"{k} {'>=' if k in ('follow_m', 'stopped_fraction') else '<='} {v:g}"
                                                        for k, v in g.items()) for p, g in GOALS.items()) + ".", ""]
    rts = [(r, r["realtime"]) for r in results["runs"].values() if r.get("realtime")]
    if rts:
        lines += ["## The same pushes on a real-time stack", "",
                  "Along +x at the first postures: simulator, PID and interaction service as processes (the rule's "
                  "settings file, the nominal model), the virtual human service's push; the arm is teleported "
                  "there (it enters held by the PID, not moving as in lockstep, so it rests elsewhere in its band).", "",
                  "| profile | rule | real time: follow median | lockstep, same pushes | ratio | stopped |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for r, rt in rts:
            lines.append(f"| {r['profile']} | {r['rule']} | {100 * rt['follow_median_m']:.1f} cm "
                         f"({', '.join(f'{100 * x:.1f}' for x in rt['follow_m'])}) | {100 * rt['lockstep_follow_median_m']:.1f} cm "
                         f"| {rt['ratio_to_lockstep']:.2f} | {rt['stopped_fraction']:.2f} |")
        lines.append("")
    lines += [f"![flange travel and push force over time]({img})", ""]
    return "\n".join(lines)


