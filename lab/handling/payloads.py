"""Unannounced payloads under payload mode estimated, in process on the services' cores (lockstep,
bit-reproducible): what a payload put on the flange does to a guided arm, and whether a push is still
followed after it.

K arms at random Table I postures (``uniform_postures(K, seed)``) run the profile's deploy hand-guiding
settings (deploy/config/, the admittance law) in payload mode estimated with the nominal model,
declared payload 0 kg. After they rest, every arm gets a payload of 0-5 kg with its CoG within 0.15 m
of the flange (``lab.fixtures.random_payloads``), telling nobody; for ``payload_s`` the interaction
core may absorb it. Counted: the arms whose target moved, and each arm's largest posture change over
the PID's own hold band (``lab.fixtures.hold_band_rad``). Then a 30 N push along +x for 1 s and
``after_s`` without force: the flange's travel along the push (median, least), and the largest
flange travel over the last 3 s (an arm that keeps moving after the release).

    python -m lab.handling payloads --profile ur5 [--arms 48] [--seed 3]
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from lab.fixtures import hold_band_rad, random_payloads
from lab.handling.common import require_profile, run_path
from lab.handling.friction import GuidedArms
from lab.handling.guiding import rule_config
from shared.config import require
from shared.models import NominalModel
from shared.ur5 import dh
from shared.workspace import uniform_postures

PUSH_N = 30.0
LATE_S = 3.0


@dataclass(frozen=True)
class PayloadsConfig:
    """`python -m lab.handling payloads`."""
    profile: str = field(default="ur5", metadata={"help": "robot profile"})
    arms: int = field(default=48, metadata={"help": "arms at random Table I postures"})
    seed: int = field(default=3, metadata={"help": "seed of the postures and the payloads"})
    out: Path | None = field(default=None, metadata={"help": "default runs/experiments/payloads_<profile>.json"})

    def __post_init__(self):
        require_profile(self.profile)
        require(self.arms >= 1, f"arms must be >= 1, got {self.arms}")


def payload_experiment(profile: str, arms: int = 48, seed: int = 3, payload_s: float = 4.0,
                       after_s: float = 5.0) -> dict:
    cfg = replace(rule_config(profile, "settings"), payload_mode="estimated", declared_payload_kg=0.0)
    g = GuidedArms(profile, NominalModel(), uniform_postures(arms, seed=seed), cfg, seed=seed, settle_s=0.6)
    g.run(1.5)
    before, q_ref = g.target_updates.copy(), g.sim.measured_q().copy()
    payloads = random_payloads(arms, seed=seed + 1)
    g.sim.set_payload(payloads)
    g.run(payload_s)
    moved_target = g.target_updates - before
    over_band = (np.abs(g.sim.measured_q() - q_ref) / np.maximum(hold_band_rad(profile), 1e-3)).max(axis=1)
    start = dh.flange_position(g.sim.q)
    g.run(1.0, force_fn=lambda t: PUSH_N, direction=(1.0, 0.0, 0.0))
    g.sim.set_wrench(np.zeros((arms, 6)))             # released
    g.run(after_s - LATE_S)
    late = dh.flange_position(g.sim.q)
    g.run(LATE_S)
    end = dh.flange_position(g.sim.q)
    along = (end - start)[:, 0]
    late_m = np.linalg.norm(end - late, axis=1)
    return {"profile": profile, "arms": arms, "seed": seed, "rule": cfg.friction_mode,
            "payloads": payloads.tolist(),
            "arms_with_target_updates": int((moved_target > 0).sum()), "target_updates": moved_target.tolist(),
            "posture_change_over_hold_band_max": float(over_band.max()),
            "arms_outside_hold_band": int((over_band >= 1.0).sum()),
            "absorbed_arms": int((g.core.online.absorbed > 0).sum()),
            "push_follow_median_m": float(np.median(along)), "push_follow_min_m": float(along.min()),
            "push_follow_max_m": float(along.max()),
            "late_travel_max_m": float(late_m.max()), "arms_moving_late": int((late_m > 1e-3).sum()),
            "absorbed": (g.core.online.absorbed > 0).tolist(), "push_follow_m": along.tolist(),
            "late_travel_m": late_m.tolist()}


def markdown(r: dict) -> str:
    return (f"{r['profile']} ({r['rule']}, estimated, {r['arms']} arms, seed {r['seed']}): "
            f"{r['arms_with_target_updates']} arms with a target update from the payload, largest posture change "
            f"{r['posture_change_over_hold_band_max']:.2f} x the hold band, {r['absorbed_arms']} absorbed; "
            f"30 N push: follow median {100 * r['push_follow_median_m']:.1f} cm (least "
            f"{100 * r['push_follow_min_m']:.1f}, most {100 * r['push_follow_max_m']:.1f}), "
            f"{r['arms_moving_late']} arms still moving {LATE_S:.0f} s after the push "
            f"(largest {1000 * r['late_travel_max_m']:.0f} mm)")


def cmd_payloads(cfg: PayloadsConfig) -> int:
    r = payload_experiment(cfg.profile, cfg.arms, cfg.seed)
    out = cfg.out or run_path("payloads", cfg.profile)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=1) + "\n")
    print(markdown(r))
    print(f"-> {out}")
    return 0 if r["arms_with_target_updates"] == 0 and r["arms_outside_hold_band"] == 0 else 1
