"""How the PID settles on each robot profile, in process (the services' simulator and PID cores):

* the 64 corners of the Table I workspace, each entered moving at 0.05 rad/s per joint (signs
  drawn): finite, the largest overshoot, and when every arm is within 1 mrad and 1 mrad/s of its
  posture (and stays);
* N uniform postures sampled under the collector's protocol (lab/sampling_reference.py): the
  settled fraction and the settle-time distribution of the equilibrium rule.

    python -m lab.pid_settling [--profiles ideal ur5 ur5_cb3] [--postures 512]
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys
from dataclasses import dataclass, field

import numpy as np

from lab import add_other_config_args, config_or_exit
from lab.sampling_reference import sample_in_process
from services.collector.core import CollectorConfig
from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig, Simulator
from services.sim.sampling import approach_velocity
from shared.codec import STATUS_PAYLOAD
from shared.config import require
from shared.ur5.profiles import PROFILE_NAMES, profile
from shared.workspace import Q_BOUNDS_RAD, q3_bounds


@dataclass(frozen=True)
class SettlingConfig:
    """`python -m lab.pid_settling`."""
    profiles: tuple[str, ...] = field(default=PROFILE_NAMES, metadata={"help": "robot profiles, one table row each"})
    postures: int = field(default=512, metadata={"help": "uniform postures sampled under the collector's protocol"})
    json: str = field(default="", metadata={"help": "also write the figures to this JSON file"})

    def __post_init__(self):
        object.__setattr__(self, "profiles", tuple(self.profiles))    # nargs="+" gives a list
        require(all(p in PROFILE_NAMES for p in self.profiles),
                f"profiles must be of {PROFILE_NAMES}, got {self.profiles}")
        require(self.postures >= 1, f"postures must be >= 1, got {self.postures}")


def table_one_corners() -> np.ndarray:
    out = []
    for bits in itertools.product((0, 1), repeat=6):
        q = np.array([Q_BOUNDS_RAD[j, b] if j != 2 else 0.0 for j, b in enumerate(bits)])
        q[2] = q3_bounds(q[1])[bits[2]]
        out.append(q)
    return np.array(out)


def corners(name: str, seconds: float = 3.0, seed: int = 0) -> dict:
    q = table_one_corners()
    k, period = len(q), profile(name).control_period_s
    sim, pid = Simulator(SimConfig(profile=name, arms=k)), PidCore(PidConfig(profile=name), k)
    masks = np.random.default_rng(seed).integers(0, 64, k)
    sim.start_episodes(np.arange(k), q, np.zeros((k, 4)), np.arange(k),
                       np.array([approach_velocity(int(m), 0.05) for m in masks]))
    tau = pid.on_state(sim.measured_q(), sim.qd.copy(), np.ones(k, bool), 0.0, sim.status()[:, STATUS_PAYLOAD])
    inside = np.zeros(k, bool)
    since = np.full(k, np.nan)
    overshoot = np.zeros(k)
    for t in range(1, int(round(seconds / period)) + 1):
        sim.step(tau)
        tau = pid.on_state(sim.measured_q(), sim.qd.copy(), np.zeros(k, bool), period, sim.status()[:, STATUS_PAYLOAD])
        dev = np.abs(sim.q - q).max(axis=1)
        overshoot = np.maximum(overshoot, dev)
        ok = (dev < 1e-3) & (np.abs(sim.qd).max(axis=1) < 1e-3)
        since[ok & ~inside] = t * period        # (re)entered: the time it stays from
        inside = ok
    since[~inside] = np.inf
    return dict(corners=k, finite=bool(np.isfinite(sim.q).all()), max_overshoot_mrad=float(1e3 * overshoot.max()),
                reached_p50_s=float(np.median(since)), reached_max_s=float(since.max()),
                final_error_max_mrad=float(1e3 * np.abs(sim.q - q).max()))


def uniform(name: str, postures: int = SettlingConfig.postures, seed: int = 5) -> dict:
    rows, _ = sample_in_process(CollectorConfig(generator="uniform", count=postures, seed=seed), SimConfig(profile=name),
                                arms=min(postures, 256))
    period = profile(name).control_period_s
    settle = np.array([r["settle_ticks"] for r in rows.values()]) * period
    settled = np.array([r["settled"] for r in rows.values()])
    return dict(postures=postures, settled_fraction=float(settled.mean()),
                settle_p50_s=float(np.median(settle[settled])), settle_p90_s=float(np.percentile(settle[settled], 90)),
                settle_max_s=float(settle[settled].max()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.pid_settling", description=__doc__.splitlines()[0])
    p.add_argument("--profiles", nargs="+", default=list(SettlingConfig.profiles), choices=PROFILE_NAMES)
    add_other_config_args(p, SettlingConfig)
    cfg = config_or_exit(p, SettlingConfig, p.parse_args(argv))
    out = {}
    print("| profile | Table I corners: reach 1 mrad (p50 / max) | max overshoot | uniform postures settled | settle p50 / p90 / max |")
    print("| --- | --- | --- | --- | --- |")
    for name in cfg.profiles:
        c, u = corners(name), uniform(name, cfg.postures)
        out[name] = dict(corners=c, uniform=u)
        print(f"| `{name}` | {c['reached_p50_s']:.3f} / {c['reached_max_s']:.3f} s (all {c['corners']}, finite: {c['finite']}) | "
              f"{c['max_overshoot_mrad']:.1f} mrad | {100 * u['settled_fraction']:.1f} % of {u['postures']} | "
              f"{u['settle_p50_s']:.2f} / {u['settle_p90_s']:.2f} / {u['settle_max_s']:.2f} s |", flush=True)
    if cfg.json:
        with open(cfg.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0 if all(v["corners"]["finite"] and np.isfinite(v["corners"]["reached_max_s"]) for v in out.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
