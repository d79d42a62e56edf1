"""Measurements on a real-time stack: drift at rest, and the force at which a push starts a posture update."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.handling.common import (experiment_models, handling_settings, interaction_extra, load_avg, log,
                                 profile_thresholds, require_profile, run_path, settings_file)
from lab.harness import Stack, StatsWatch, Tap
from services.interaction.core import FRICTION_MODES
from services.virtual_human.core import PushConfig, wrench
from shared import keys
from shared.codec import STATUS_WRENCH_N, Kind
from shared.config import require
from shared.ur5 import dh
from shared.workspace import uniform_postures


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


SIM_EVENTS = ("brake_events", "stale_torque", "missed_deadlines", "overload_events")


def sim_events(before: dict, after: dict) -> dict:
    """How often the loaded machine disturbed the simulator between two of its stats messages: brakes
    (no torque command for command_timeout_s), stale torques, missed deadlines, overloads."""
    return {k: int(after.get(k, 0)) - int(before.get(k, 0)) for k in SIM_EVENTS}


def interaction_stats(stack: Stack, timeout_s: float = 20.0, key=None) -> dict:
    """The interaction service's (or `key`'s) stats, published after this call (counters, holding,
    friction state): everything before the call is counted in them."""
    watch = StatsWatch(stack.session, key or keys.interaction_stats(stack.sid))
    try:
        return watch.wait(timeout_s=timeout_s, fresh=True)
    finally:
        watch.close()


def rule_label(friction_mode: str, thresholds_file: str = "") -> str:
    """How outputs name a rule: paper | aware | admittance, + "-table4" with a thresholds file."""
    return ("paper" if friction_mode == "off" else friction_mode) + ("-table4" if thresholds_file else "")


def realtime_ok(factor: float, min_factor: float = 0.9) -> bool:
    """A real-time measurement is valid when the simulator kept at least min_factor of wall time
    (below it the loaded machine stretched the control period the services see)."""
    return bool(np.isfinite(factor) and factor >= min_factor)


@dataclass(frozen=True)
class DriftConfig:
    """`python -m lab.handling drift`."""
    profile: str = field(default="ur5", metadata={"help": "robot profile"})
    postures: int = field(default=20, metadata={"help": "random Table I postures, one arm each"})
    seconds: float = field(default=60.0, metadata={"help": "observation at rest"})
    seed: int = field(default=21, metadata={"help": "seed of the postures"})
    model_dir: str | None = field(default=None, metadata={"help": "default models/experiments/<profile>"})
    model: str = field(default="uniform_0kg", metadata={"help": "model in model_dir"})
    scenario: str = field(default="", metadata={"help": "simulator scenario (an attachment)"})
    arms_per_stack: int = field(default=0, metadata={
        "help": "arms per real-time simulator, batches one after another (0: all at once)"})
    friction_mode: str | None = field(default=None, metadata={"help": "default: the profile's settings"})
    thresholds_nm: tuple[float, ...] | None = field(default=None, metadata={
        "help": "[Nm], 6 comma-separated (default: the settings')"})
    thresholds_file: str = field(default="", metadata={
        "help": "a thresholds JSON (e.g. models/table4/ur5/thresholds_0kg.json)"})
    out: Path | None = field(default=None, metadata={"help": "default runs/experiments/drift_<rule>_<profile>.json"})

    def __post_init__(self):
        require_profile(self.profile)
        require(self.postures >= 1, f"postures must be >= 1, got {self.postures}")
        require(self.arms_per_stack >= 0, f"arms_per_stack must be >= 0, got {self.arms_per_stack}")
        require(self.friction_mode is None or self.friction_mode in FRICTION_MODES,
                f"friction_mode must be one of {FRICTION_MODES}, got {self.friction_mode!r}")


def drift_thresholds(cfg: DriftConfig) -> np.ndarray:
    """The thresholds of a drift run: the file's, the flag's or the profile's settings'."""
    if cfg.thresholds_file:
        return np.asarray(json.loads(Path(cfg.thresholds_file).read_text())["thresholds_nm"], float)
    if cfg.thresholds_nm:
        return np.asarray(cfg.thresholds_nm, float)
    return profile_thresholds(cfg.profile)


def drift_batches(cfg: DriftConfig, postures, per: int, thr, mode: str, model_dir: Path) -> tuple[list, list, dict]:
    """measure_drift in batches of `per` arms, one real-time stack after another: (the batches'
    results, the interaction stats after each, the simulator's events summed)."""
    parts, stats_all, events = [], [], {k: 0 for k in SIM_EVENTS}
    for lo in range(0, len(postures), per):
        batch = postures[lo:lo + per]
        stack = Stack(arms=len(batch), scenario=cfg.scenario, model_dir=model_dir, sid="d0", profile=cfg.profile)
        try:
            stack.start_interaction(thr, model=cfg.model, extra=interaction_extra(cfg.profile, mode))
            sim0 = interaction_stats(stack, key=keys.sim_stats(stack.sid))
            parts.append(measure_drift(stack, batch, cfg.seconds))
            stats_all.append(interaction_stats(stack))
            ev = sim_events(sim0, interaction_stats(stack, key=keys.sim_stats(stack.sid)))
            events = {k: events[k] + ev[k] for k in SIM_EVENTS}
        finally:
            stack.close()
    return parts, stats_all, events


def cmd_drift(cfg: DriftConfig) -> int:
    settings = handling_settings(cfg.profile)
    mode = cfg.friction_mode or settings["friction_mode"]
    thr = drift_thresholds(cfg)
    label = rule_label(mode, cfg.thresholds_file)
    postures = uniform_postures(cfg.postures, seed=cfg.seed)
    model_dir = Path(cfg.model_dir) if cfg.model_dir else experiment_models(cfg.profile)
    load0 = load_avg()
    log(f"drift {cfg.profile} {label}: {len(postures)} postures, {cfg.seconds:g} s, thresholds {thr.tolist()} Nm, "
        f"model {model_dir / cfg.model}, load {load0}")
    per = max(1, min(cfg.arms_per_stack or len(postures), len(postures)))
    parts, stats_all, events = drift_batches(cfg, postures, per, thr, mode, model_dir)
    r = {k: sum((p[k] for p in parts), []) for k in ("drift_rad", "flange_mm", "q0", "q_end")}
    r["sim_s"], r["wall_s"] = min(p["sim_s"] for p in parts), max(p["wall_s"] for p in parts)
    stats = stats_all[-1]
    d = np.asarray(r["drift_rad"])
    factor = min(p["sim_s"] / p["wall_s"] for p in parts)
    out = dict(profile=cfg.profile, rule=label, friction_mode=mode, thresholds_nm=thr.tolist(),
               settings=str(settings_file(cfg.profile)), postures=postures.tolist(), seconds=cfg.seconds,
               model=str(model_dir / cfg.model), load_avg=[load0, load_avg()], **r,
               max_mrad=float(1e3 * d.max()), median_mrad=float(1e3 * np.median(d)),
               postures_over_1mrad=int((d >= 1e-3).sum()), all_below_1mrad=bool((d < 1e-3).all()),
               realtime_factor=factor, realtime_valid=realtime_ok(factor) and events["brake_events"] == 0, sim_events=events,
               arms_per_stack=per, target_updates=int(sum(x.get("target_updates", 0) for x in stats_all)),
               stale_events=int(sum(x.get("stale_events", 0) for x in stats_all)), interaction_stats=stats)
    path = cfg.out or run_path(f"drift_{label}", cfg.profile)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    for i, (q, dd) in enumerate(zip(postures, d)):
        print(f"posture {i:2d} {np.round(q, 2).tolist()}: max |dq| {1e3 * dd:.4f} mrad, flange {r['flange_mm'][i]:.4f} mm")
    print(f"{cfg.profile} {label}: max {1e3 * d.max():.4f} mrad over {len(d)} postures, {r['sim_s']:.1f} s sim / "
          f"{r['wall_s']:.1f} s wall (real-time factor {factor:.2f}, sim {events}{'' if out['realtime_valid'] else ': INVALID, rerun'}); "
          f"goal < 1 mrad: {'PASS' if out['all_below_1mrad'] else 'FAIL'}; load {load0} -> {load_avg()} -> {path}")
    return 0 if out["all_below_1mrad"] else 1
