"""The friction band: how far apart the equilibrium torques of one posture lie when the arm arrives
there in different ways, measured with the sampler's own code (lab/sampling_reference.py: the
simulator, PID and episode cores in one loop, bit-identical to the services' rows).

Each of N uniform Table I postures is sampled R times under the collector's protocol (entered moving
at approach_speed per joint), with approach masks 0 (every joint arriving moving -), 63 (every joint
+) and R - 2 drawn ones, each repeat under its own noise stream. Per posture and joint the band is
max - min of the recorded torque over the repeats; the noise part is measured alike with R repeats of
one and the same approach (spread from sensor noise alone).

    python -m lab.friction_band --profile ur5 [--postures 256] [--repeats 8] [--out FILE.json]
    python -m lab.friction_band --profile ur5 --where uniform_0kg uniform_5kg ...   # whole presets

The band is the noise floor of this profile's datasets: a learner cannot predict from q alone which
end of the band a sample sits at (a two-sided dataset records the band's centre instead: docs/data.md).
``gravity_slope`` per joint is the regression slope of the recorded torque on the exact static torque
(None where the static torque does not vary): above 1 + the sensing gain error, the recorded torque
leans to the gravity side of the band (as when the PID restarts each posture with its integrator at
zero: the arm first sags and arrives against gravity, whatever the approach velocity; the profiles
with friction restart it holding the static torque instead).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab import add_other_config_args, config_or_exit
from lab.sampling_reference import sample_assignments, sample_in_process
from services.collector.core import CollectorConfig, settle_rule
from services.sim.core import SimConfig
from shared.config import require
from shared.ur5.params import DEFAULT_PAYLOAD_COG_M
from shared.ur5.profiles import PROFILE_NAMES
from shared.ur5.profiles import profile as robot_profile
from shared.workspace import uniform_postures


@dataclass(frozen=True)
class BandConfig:
    """`python -m lab.friction_band`."""
    profile: str = field(default="ur5", metadata={"help": "robot profile"})
    postures: int = field(default=256, metadata={"help": "uniform Table I postures"})
    repeats: int = field(default=8, metadata={"help": "approaches per posture (>= 3)"})
    seed: int = field(default=41, metadata={"help": "seed of the postures and the approach masks"})
    payload_kg: float = field(default=0.0, metadata={"help": "payload at the default CoG"})
    out: Path | None = field(default=None, metadata={
        "help": "JSON file (default runs/experiments/friction_band_PROFILE.json)"})
    where: tuple[str, ...] = field(default=(), metadata={"help": "presets: where in the band their rows sit"})

    def __post_init__(self):
        object.__setattr__(self, "where", tuple(self.where))    # nargs="+" gives a list
        require(self.profile in PROFILE_NAMES, f"profile must be one of {PROFILE_NAMES}, got {self.profile!r}")
        # --where samples whole presets: postures and repeats do not apply
        require(bool(self.where) or (self.repeats >= 3 and self.postures >= 1),
                "need --repeats >= 3 and --postures >= 1")


def band(profile: str, postures: int = BandConfig.postures, repeats: int = BandConfig.repeats,
         seed: int = BandConfig.seed, arms: int = 256,
         approach_speed_radps: float | None = None, payload_kg: float = 0.0) -> dict:
    """The band (and its noise-only part) of `postures` uniform postures, per joint."""
    rule_cfg = CollectorConfig() if approach_speed_radps is None else CollectorConfig(approach_speed_radps=approach_speed_radps)
    rule = settle_rule(rule_cfg)
    q = uniform_postures(postures, seed=seed)
    rng = np.random.default_rng(seed + 1)
    masks = np.column_stack([np.zeros(postures, int), np.full(postures, 63), rng.integers(0, 64, (postures, repeats - 2))])
    same = np.repeat(rng.integers(0, 64, (postures, 1)), repeats, axis=1)
    rows_q = np.repeat(q, 2 * repeats, axis=0)
    approach = np.column_stack([masks, same]).ravel()
    payload = np.tile([payload_kg, *DEFAULT_PAYLOAD_COG_M], (len(rows_q), 1))
    t0 = time.perf_counter()
    rows, _ = sample_assignments(rows_q, payload, approach, rule, SimConfig(profile=profile), arms=arms)
    tau = np.array([rows[i]["tau"] for i in range(len(rows_q))]).reshape(postures, 2, repeats, 6)
    static = np.array([rows[i]["tau_static"] for i in range(len(rows_q))]).reshape(postures, 2, repeats, 6)
    settled = np.array([rows[i]["settled"] for i in range(len(rows_q))])
    width = tau[:, 0].max(axis=1) - tau[:, 0].min(axis=1)              # (N, 6)
    noise = tau[:, 1].max(axis=1) - tau[:, 1].min(axis=1)
    spread_std = tau[:, 0].std(axis=1)
    offset = (tau[:, 0] - static[:, 0]).mean(axis=1)                    # band centre vs exact static torque
    ts, tr = static[:, 0].reshape(-1, 6), tau[:, 0].reshape(-1, 6)
    var = ts.var(axis=0)
    # > 1 + gain error: the recorded torque leans to the gravity side of the band
    slope = np.where(var > 1e-6, ((ts - ts.mean(0)) * (tr - tr.mean(0))).mean(0) / np.maximum(var, 1e-12), np.nan)
    r = lambda a, f: np.round(f(a, axis=0), 4).tolist()                 # noqa: E731
    return dict(profile=profile, postures=postures, repeats=repeats, seed=seed, approach_speed_radps=rule.approach_speed_radps,
                payload_kg=payload_kg, settled_fraction=float(settled.mean()), wall_s=time.perf_counter() - t0,
                band_width_median_nm=r(width, np.median), band_width_p90_nm=r(width, lambda a, axis: np.percentile(a, 90, axis=axis)),
                band_width_max_nm=r(width, np.max), band_std_rms_nm=np.round(np.sqrt((spread_std ** 2).mean(axis=0)), 4).tolist(),
                noise_width_median_nm=r(noise, np.median), centre_minus_static_mean_nm=r(offset, np.mean),
                centre_minus_static_rms_nm=np.round(np.sqrt((offset ** 2).mean(axis=0)), 4).tolist(),
                gravity_slope=[None if not np.isfinite(v) else round(float(v), 4) for v in slope])


def where_rows_sit(profile: str, preset: str, sides: int, arms: int = 256) -> dict:
    """A whole collector preset sampled in process (one-sided or two-sided): simulated time per
    posture, the unsettled share and, per joint over the settled rows, the gravity-side bias (mean of
    (tau - tau_static) sign(tau_static)) and the friction-side bias (the same against what the
    profile's sensing reports of the static torque, (1 + gain) tau_static + offset: the band's centre)."""
    prof = robot_profile(profile)
    cfg = CollectorConfig.with_preset({"preset": preset, "sides": sides})
    rows, wall = sample_in_process(cfg, SimConfig(profile=profile), arms=arms)
    r = [rows[i] for i in sorted(rows)]
    tau, static = np.array([x["tau"] for x in r]), np.array([x["tau_static"] for x in r])
    ok, ticks = np.array([x["settled"] for x in r]), np.array([x["settle_ticks"] for x in r])
    sensed = (1 + np.asarray(prof.torque_gain_error)) * static + np.asarray(prof.torque_offset_nm)
    side = lambda ref: np.round(((tau - ref) * np.sign(static))[ok].mean(axis=0), 4).tolist()  # noqa: E731
    return dict(profile=profile, preset=preset, sides=sides, postures=len(r), loop_wall_s=wall,
                simulated_s_per_posture=float(ticks.mean() * prof.control_period_s),
                unsettled_fraction=float((~ok).mean()), gravity_side_bias_nm=side(static),
                friction_side_bias_nm=side(sensed))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.friction_band", description=__doc__.splitlines()[0])
    p.add_argument("--profile", choices=PROFILE_NAMES, default=BandConfig.profile)
    p.add_argument("--where", nargs="+", metavar="PRESET", default=BandConfig.where,
                   help="instead: where in the band the rows of these whole presets sit, one- and two-sided "
                        "(a markdown table row each; JSON lines with --out)")
    add_other_config_args(p, BandConfig)
    cfg = config_or_exit(p, BandConfig, p.parse_args(argv))
    if cfg.where:
        return print_where(cfg)
    out = cfg.out or Path("runs/experiments") / f"friction_band_{cfg.profile}.json"
    res = band(cfg.profile, cfg.postures, cfg.repeats, cfg.seed, payload_kg=cfg.payload_kg)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1) + "\n")
    print(f"{cfg.profile}: {cfg.postures} postures x {cfg.repeats} approaches ({res['settled_fraction']:.1%} settled, "
          f"{res['wall_s']:.0f} s)")
    for key in ("band_width_median_nm", "band_width_p90_nm", "band_std_rms_nm", "noise_width_median_nm",
                "centre_minus_static_mean_nm", "gravity_slope"):
        print(f"  {key:30s} {res[key]}")
    print(f"-> {out}")
    return 0


def print_where(cfg: BandConfig) -> int:
    """--where: a markdown table row per preset and side count (JSON lines into --out)."""
    print("| preset | sides | simulated s / posture | unsettled | gravity-side bias J2..J5 [Nm] | friction side J2..J5 [Nm] |")
    print("| --- | --- | --- | --- | --- | --- |")
    lines = []
    for preset in cfg.where:
        for sides in (1, 2):
            w = where_rows_sit(cfg.profile, preset, sides)
            lines.append(json.dumps(w))
            f = lambda v: ", ".join(f"{x:.2f}" for x in v[1:5])  # noqa: E731
            print(f"| {preset} | {sides} | {w['simulated_s_per_posture']:.3f} | {100 * w['unsettled_fraction']:.2f} % | "
                  f"{f(w['gravity_side_bias_nm'])} | {f(w['friction_side_bias_nm'])} |", flush=True)
    if cfg.out:
        cfg.out.parent.mkdir(parents=True, exist_ok=True)
        cfg.out.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
