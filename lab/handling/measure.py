"""Measurements on a real-time stack: drift at rest, and the force at which a push starts a posture update."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from lab.handling.common import DEFAULT_T, load_avg
from lab.harness import Stack, Tap
from shared import keys
from shared.codec import STATUS_WRENCH_N, Kind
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


def cmd_drift(a) -> int:
    postures = uniform_postures(a.postures, seed=a.seed)
    load0 = load_avg()
    stack = Stack(arms=len(postures), scenario=a.scenario, model_dir=Path(a.model_dir), sid="d0")
    try:
        stack.start_interaction(DEFAULT_T, model=a.model)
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
