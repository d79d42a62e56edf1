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
flange travel over the last 3 s (an arm that keeps moving after the release). Last, the payload
wizard (services/interaction/identify.py, its default settings) on every arm: the payload in use
against the one put on, before (what the rests absorbed) and after (mass and CoG error RMS and
largest, the CoG over payloads of at least 0.5 kg; arms confident; how far the arms came back).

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
from services.interaction.identify import IdentifySettings
from shared.models import NominalModel, inertial_terms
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
            "late_travel_m": late_m.tolist(), **identification(g, payloads)}


def _payload_errors(g: GuidedArms, payloads, tag: str) -> dict:
    """The payload in use against the one put on: mass error RMS and largest, CoG error RMS and
    largest over the payloads of at least 0.5 kg (a lighter one's CoG moves no joint to speak of)."""
    theta = g.core.online.theta_use
    mass = theta[:, 0]
    err_m = mass - payloads[:, 0]
    err_c = np.linalg.norm(theta[:, 1:] / np.maximum(mass, 1e-9)[:, None] - payloads[:, 1:4], axis=1)
    heavy = payloads[:, 0] >= 0.5
    sure = g.core.online.in_use & g.core.online.confident
    both = heavy & sure
    return {f"{tag}_mass_rms_kg": float(np.sqrt(np.mean(err_m ** 2))), f"{tag}_mass_max_kg": float(np.abs(err_m).max()),
            f"{tag}_cog_rms_m": float(np.sqrt(np.mean(err_c[heavy] ** 2))), f"{tag}_cog_max_m": float(err_c[heavy].max()),
            f"{tag}_in_use_confident": int(sure.sum()),
            # the arms the estimator is confident of: what a user would take
            f"{tag}_confident_mass_rms_kg": float(np.sqrt(np.mean(err_m[sure] ** 2))) if sure.any() else None,
            f"{tag}_confident_cog_rms_m": float(np.sqrt(np.mean(err_c[both] ** 2))) if both.any() else None,
            f"{tag}_mass_error_kg": err_m.tolist(), f"{tag}_cog_error_m": err_c.tolist(), f"{tag}_confident": sure.tolist()}


def identification(g: GuidedArms, payloads, max_s: float = 200.0) -> dict:
    """After the push: the payload wizard (IdentifySettings' defaults: two-sided rests at 4
    postures) on every arm, the payload in use before (what the rests absorbed) and after."""
    before = _payload_errors(g, payloads, "absorbed")
    q_start, updates = g.sim.measured_q().copy(), g.target_updates.copy()
    g.core.start_identification(IdentifySettings(), terms=lambda x: inertial_terms(g.model, x))
    ticks = 0
    while g.core.identifying and ticks * g.period < max_s:
        g.tick()
        ticks += 1
    result = g.core.identify_result or {}
    return {**before, **_payload_errors(g, payloads, "identified"), "identify_s": ticks * g.period,
            "identify_taken": len(result.get("taken", [])), "identify_unsettled_rests": result.get("unsettled_rests"),
            "identify_return_max_rad": float(np.abs(g.sim.measured_q() - q_start).max()),
            "identify_target_updates_max": int((g.target_updates - updates).max())}


def markdown(r: dict) -> str:
    return (f"{r['profile']} ({r['rule']}, estimated, {r['arms']} arms, seed {r['seed']}): "
            f"{r['arms_with_target_updates']} arms with a target update from the payload, largest posture change "
            f"{r['posture_change_over_hold_band_max']:.2f} x the hold band, {r['absorbed_arms']} absorbed; "
            f"30 N push: follow median {100 * r['push_follow_median_m']:.1f} cm (least "
            f"{100 * r['push_follow_min_m']:.1f}, most {100 * r['push_follow_max_m']:.1f}), "
            f"{r['arms_moving_late']} arms still moving {LATE_S:.0f} s after the push "
            f"(largest {1000 * r['late_travel_max_m']:.0f} mm); payload in use after the rests: mass "
            f"{r['absorbed_mass_rms_kg']:.3f} kg RMS, CoG {1000 * r['absorbed_cog_rms_m']:.1f} mm RMS; identified "
            f"({r['identify_s']:.0f} s): mass {r['identified_mass_rms_kg']:.3f} kg RMS (largest "
            f"{r['identified_mass_max_kg']:.3f}), CoG {1000 * r['identified_cog_rms_m']:.1f} mm RMS (largest "
            f"{1000 * r['identified_cog_max_m']:.1f}), {r['identified_in_use_confident']} of {r['arms']} confident, "
            f"back within {1000 * r['identify_return_max_rad']:.1f} mrad")


def cmd_payloads(cfg: PayloadsConfig) -> int:
    r = payload_experiment(cfg.profile, cfg.arms, cfg.seed)
    out = cfg.out or run_path("payloads", cfg.profile)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=1) + "\n")
    print(markdown(r))
    print(f"-> {out}")
    return 0 if r["arms_with_target_updates"] == 0 and r["arms_outside_hold_band"] == 0 else 1
