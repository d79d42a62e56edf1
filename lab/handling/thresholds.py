"""Threshold estimation (paper Sec. V-A, Table IV) against a running sampler stack (lockstep is best).

The simulator's payload is set to the model's payload, the arm is brought to ten fixed postures
(teleport, then the PID settles), the measured torque is compared with the model's prediction at the
measured posture, and the maximum absolute error per joint becomes the threshold (times --margin).
Writes a JSON thresholds file that `python -m services.interaction --thresholds-file FILE` reads.

With a friction band model (``--band-model``, kind friction_band; on its own stack the profile's
models/experiments/<profile>/friction_band when there) the same errors also give thresholds per
posture: band(q, payload) + margin, the margin per joint = --margin x the largest excess of an
error over the band at its posture (0 where every error lies inside the band). The file then holds
``band_margin_nm`` and ``band_model`` beside ``thresholds_nm``: the interaction service with
``--band-model`` and this file takes the margin from it. Table IV is reported both ways.

On a stack of its own (a lockstep sim + PID on the robot profile), for the profile's experiment
models (models/experiments/<profile>/uniform_0kg and uniform_1kg, `python -m lab.handling models`):

  python -m lab.handling thresholds --profile ur5
      -> models/table4/ur5/thresholds_{0,1}kg.json, runs/experiments/table4_ur5.json

On a running stack:

  python -m lab.handling thresholds --connect tcp/127.0.0.1:7447 --sampler-id s0 \
      --model models/default/fixed_0kg --out models/default/thresholds_0kg.json
"""
import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from lab import add_other_config_args, config_or_exit
from lab.handling.common import PROFILES, experiment_models, load_avg, log, require_profile, run_path, table4_dir
from lab.harness import Stack
from shared import models
from shared.config import require
from shared.stack_client import StackClient
from shared.ur5.params import DEFAULT_PAYLOAD_COG_M
from shared.workspace import clamp_to_workspace, uniform_postures
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args


@dataclass(frozen=True)
class ThresholdsConfig:
    """`python -m lab.handling thresholds`."""
    profile: str = field(default="ur5", metadata={"help": "robot profile of the stack started here"})
    models: str = field(default="uniform_0kg,uniform_1kg", metadata={
        "help": "without --connect: models of models/experiments/<profile>, comma-separated"})
    sampler_id: str = field(default="s0", metadata={"help": "with --connect: the sampler stack"})
    model: str | None = field(default=None, metadata={
        "help": "with --connect: artifact path (stem, .json or directory)"})
    payload_kg: float | None = field(default=None, metadata={"help": "default: the fixed model's payload"})
    postures: int = field(default=10, metadata={"help": "fixed postures (eight uniform + two extreme ones)"})
    seed: int = field(default=7, metadata={"help": "seed of the uniform postures"})
    margin: float = field(default=1.0, metadata={"help": "threshold = margin * max error"})
    band_model: str = field(default="", metadata={
        "help": "friction_band artifact: thresholds per posture too "
                "(default on its own stack: models/experiments/<profile>/friction_band when there)"})
    out: str | None = field(default=None, metadata={
        "help": "with --connect: the thresholds file; without: the summary "
                "(default runs/experiments/table4_<profile>.json)"})

    def __post_init__(self):
        require_profile(self.profile)
        require(self.postures >= 1, f"postures must be >= 1, got {self.postures}")


def fixed_postures(n: int = ThresholdsConfig.postures, seed: int = ThresholdsConfig.seed) -> np.ndarray:
    """The ten postures: eight uniform in Table I plus two extreme ones (upper arm and forearm near
    horizontal; arm near vertical), where the paper saw the largest errors."""
    extreme = clamp_to_workspace(np.array([[1.0, -0.1, 0.2, -1.5, 0.0, 0.0],
                                           [2.0, -2.3, 3.0, 0.7, 1.57, 0.0]]))
    return np.vstack([uniform_postures(max(n - 2, 0), seed=seed), extreme])[:n]


def settle(client: StackClient, after_seq: int, ticks: int = 300, timeout_s: float = 60.0):
    first = client.wait_state(timeout_s=timeout_s, predicate=lambda m: m.seq > after_seq)
    return client.wait_state(timeout_s=timeout_s,
                             predicate=lambda m: m.seq > first.seq + ticks and np.abs(m["qd"]).max() < 1e-4)


def measure_errors(client: StackClient, model, postures, payload_kg: float, cog_m=DEFAULT_PAYLOAD_COG_M):
    """(postures, |tau_hat(q) - tau| per posture (N, 6)) with the model evaluated at measured q."""
    m = client.wait_state()
    arms = m.arms
    client.payload(np.tile(np.r_[payload_kg, cog_m], (arms, 1)))
    errors, qs = [], []
    for q in postures:
        before = client.wait_state()
        epoch = before["status"][0, 0]
        client.teleport(np.tile(q, (arms, 1)))
        client.wait_state(timeout_s=30, predicate=lambda s: s["status"][0, 0] > epoch)
        s = settle(client, client.newest().seq)
        pk = None if model.kind == "fixed" else payload_kg
        tau_hat = model.predict_torque(s["q"][:1], pk)[0]
        errors.append(np.abs(tau_hat - s["tau"][0]))
        qs.append(s["q"][0].copy())
    return np.array(qs), np.array(errors)


def thresholds_of(model, qs, err, margin: float, payload: float, model_path, band=None, band_path=None) -> dict:
    out = {"thresholds_nm": (margin * err.max(axis=0)).tolist(), "max_error_nm": err.max(axis=0).tolist(),
           "median_error_nm": np.median(err, axis=0).tolist(), "margin": margin, "payload_kg": payload,
           "model": str(model_path), "model_sha256": model.metadata.get("weights_sha256"),
           "postures": qs.tolist(), "errors_nm": err.tolist()}
    if band is not None:
        out.update(band_thresholds(band, qs, err, margin, payload, band_path))
    return out


def band_thresholds(band, qs, err, margin: float, payload: float, band_path) -> dict:
    """Per-posture thresholds from a friction band model: the margin over the band that the errors
    need (margin x the largest excess per joint), the band and the thresholds at each posture."""
    b = band.predict_band(qs, payload)
    band_margin = margin * np.maximum(err - b, 0.0).max(axis=0)
    per_posture = b + band_margin
    return {"band_model": str(band_path), "band_model_sha256": band.metadata.get("weights_sha256"),
            "band_margin_nm": band_margin.tolist(), "band_nm": b.tolist(),
            "per_posture_thresholds_nm": per_posture.tolist(),
            "per_posture_median_nm": np.median(per_posture, axis=0).tolist(),
            "per_posture_min_nm": per_posture.min(axis=0).tolist(),
            "per_posture_max_nm": per_posture.max(axis=0).tolist()}


def load_band(path):
    band = models.load_artifact(path)
    if not isinstance(band, models.FrictionBandModel):
        raise SystemExit(f"{path}: --band-model needs a friction_band artifact, got {band.kind!r}")
    return band


def run_on_own_stack(cfg: ThresholdsConfig) -> int:
    """Every --models model on one lockstep stack of the profile (its payload set per model)."""
    names = [n for n in cfg.models.split(",") if n]
    out_dir = table4_dir(cfg.profile)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {"profile": cfg.profile, "postures": cfg.postures, "seed": cfg.seed, "margin": cfg.margin,
               "load_avg": [load_avg()], "models": {}}
    band_path = cfg.band_model or (experiment_models(cfg.profile) / "friction_band")
    band = load_band(band_path) if (cfg.band_model or Path(f"{band_path}.json").exists()) else None
    stack = Stack(arms=1, realtime=False, sid="t4", profile=cfg.profile)
    try:
        for name in names:
            path = experiment_models(cfg.profile) / name
            model = models.load_artifact(path)
            payload = float(model.metadata.get("model", {}).get("payload_kg", 0.0))
            qs, err = measure_errors(stack.client, model, fixed_postures(cfg.postures, cfg.seed), payload)
            out = thresholds_of(model, qs, err, cfg.margin, payload, path, band, band_path)
            out["profile"] = cfg.profile
            target = out_dir / f"thresholds_{payload:g}kg.json"
            target.write_text(json.dumps(out, indent=2))
            summary["models"][name] = {k: out[k] for k in ("payload_kg", "thresholds_nm", "max_error_nm", "median_error_nm",
                                                           "band_margin_nm", "per_posture_median_nm",
                                                           "per_posture_min_nm", "per_posture_max_nm") if k in out}
            summary["models"][name]["file"] = str(target)
            log(f"{cfg.profile} {name}: thresholds {np.round(out['thresholds_nm'], 3).tolist()} Nm -> {target}")
    finally:
        stack.close()
    summary["load_avg"].append(load_avg())
    out = Path(cfg.out) if cfg.out else run_path("table4", cfg.profile)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=1))
    print(markdown(summary))
    return 0


PAPER_TABLE4 = {0.0: (4.5, 2.7, 1.0, 0.5, 0.3, 0.2), 1.0: (5.2, 3.5, 1.2, 0.7, 0.4, 0.2),
                3.0: (5.2, 5.5, 2.0, 1.0, 0.6, 0.3), 5.0: (6.0, 6.0, 2.5, 1.3, 1.0, 0.5)}


def markdown(*summaries) -> str:
    """Table IV beside the paper's: one column per profile and payload; with a band model also the
    per-posture thresholds (median over the postures, min-max) and the margin over the band."""
    cols = []
    for s in summaries:
        for m in s["models"].values():
            cols.append((f"{s['profile']} {m['payload_kg']:g} kg", m["thresholds_nm"]))
            if "per_posture_median_nm" in m:
                cols.append((f"{s['profile']} {m['payload_kg']:g} kg, band + margin: median (min-max)",
                             [f"{md:.2f} ({lo:.2f}-{hi:.2f})" for md, lo, hi in
                              zip(m["per_posture_median_nm"], m["per_posture_min_nm"], m["per_posture_max_nm"])]))
                cols.append((f"{s['profile']} {m['payload_kg']:g} kg, margin over the band", m["band_margin_nm"]))
    payloads = sorted({m["payload_kg"] for s in summaries for m in s["models"].values()})
    cols += [(f"paper {p:g} kg", PAPER_TABLE4[p]) for p in payloads if p in PAPER_TABLE4]
    lines = ["| joint | " + " | ".join(c[0] for c in cols) + " |", "| --- |" + " --- |" * len(cols)]
    for j in range(6):
        lines.append(f"| {j + 1} | " + " | ".join(c[1][j] if isinstance(c[1][j], str) else f"{c[1][j]:.2f}"
                                                  for c in cols) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.handling thresholds", description=__doc__.splitlines()[0])
    add_zenoh_args(p)
    p.add_argument("--profile", choices=PROFILES, default=ThresholdsConfig.profile,
                   help="robot profile of the stack started here")
    add_other_config_args(p, ThresholdsConfig)
    args = p.parse_args(argv)
    cfg = config_or_exit(p, ThresholdsConfig, args)
    if not args.connect:
        return run_on_own_stack(cfg)
    if not cfg.model or not cfg.out:
        p.error("--connect needs --model and --out")
    return run_on_running_stack(cfg, zenoh_config_from_args(args))


def run_on_running_stack(cfg: ThresholdsConfig, conf: zenoh.Config) -> int:
    """The --model on the running stack --sampler-id: the thresholds file --out."""
    model = models.load_artifact(cfg.model)
    payload = cfg.payload_kg if cfg.payload_kg is not None else float(model.metadata.get("model", {}).get("payload_kg", 0.0))
    with zenoh.open(conf) as session:
        client = StackClient(session, cfg.sampler_id)
        try:
            qs, err = measure_errors(client, model, fixed_postures(cfg.postures, cfg.seed), payload)
        finally:
            client.close()
    band = load_band(cfg.band_model) if cfg.band_model else None
    out = thresholds_of(model, qs, err, cfg.margin, payload, cfg.model, band, cfg.band_model or None)
    Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
    Path(cfg.out).write_text(json.dumps(out, indent=2))
    print(json.dumps({k: out[k] for k in ("payload_kg", "thresholds_nm", "band_margin_nm") if k in out}))
    return 0
