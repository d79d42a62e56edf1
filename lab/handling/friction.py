"""Hand guiding on an arm with joint friction, in process: the simulator, PID and interaction cores
in one lockstep loop (the services' own code, no Zenoh, bit-reproducible) for the friction
experiments of docs/handling_results.md: the passive friction floor, the force at which a push
starts the arm, and drift at rest.

The loop's order per tick is the services': the simulator publishes its state (measured q, qd and
measured torque); the PID computes the next torque from it with the targets it has; the interaction
core, on the same state, computes new targets, which the PID applies from the next tick on (one tick
of transport, as over Zenoh on one machine).

Definitions (per posture q and unit push direction d at the flange, world frame):

* passive friction floor F_floor = min_i tau_s,i / |(J(q)^T d)_i|: the flange force at which the
  first joint would break away if the motors held exactly the static torque and nothing helped;
* start force: the ramp force |F| at which the flange has moved ``move_m`` along d from where it
  was when the push began (the arm follows, not merely one tick of target update);
* keep-moving force: after the start the force falls again at the ramp's rate; the force at which
  the flange stops (its speed along d below 1 mm/s over 0.1 s): what a person must keep pushing
  to keep a guided arm moving, against the kinetic floor min_i tau_c,i / |(J(q)^T d)_i|;
* drift: the largest |q(t) - q(0)| over the observation, no force.

Medians and percentiles over postures count an arm that never started as an infinite force
(``quantiles``): a ramp that ends too early cannot make the statistics look better.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from lab.handling.common import experiment_models, handling_settings, load_avg, require_profile, run_path
from lab.handling.geometry import map_grid, passive_floor
from services.interaction.core import InteractionConfig, InteractionCore
from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig, Simulator
from services.sim.sampling import approach_velocity
from shared import models
from shared.codec import STATUS_PAYLOAD
from shared.config import require
from shared.models import inertial_terms
from shared.ur5 import dh
from shared.ur5.params import DEFAULT_PAYLOAD_COG_M
from shared.ur5.profiles import profile as robot_profile
from shared.workspace import Q_BOUNDS_RAD, in_workspace, q3_bounds, uniform_postures


@dataclass
class Trace:
    """What one run recorded, per tick: flange position (T, K, 3), q (T, K, 6), push force (T,)."""
    flange: list = field(default_factory=list)
    q: list = field(default_factory=list)
    force_n: list = field(default_factory=list)

    def arrays(self):
        return np.array(self.flange), np.array(self.q), np.array(self.force_n)


class GuidedArms:
    """K arms at K postures under the interaction core with a torque model, in lockstep.

    Each arm enters its posture moving (approach mask drawn from `seed`, as the collector's protocol),
    the PID alone holds it for settle_s (friction leaves it somewhere in its band), then the
    interaction core latches the posture and runs."""

    def __init__(self, profile: str, model, postures, icfg: InteractionConfig, seed: int = 0,
                 approach_speed_radps: float = 0.05, settle_s: float = 1.0, payload_kg: float = 0.0):
        self.q0 = np.atleast_2d(np.asarray(postures, float))
        k = self.k = len(self.q0)
        self.sim = Simulator(SimConfig(profile=profile, arms=k, noise_seed=seed))
        self.pid = PidCore(PidConfig(profile=profile), k)
        self.core = InteractionCore(replace(icfg, nice=0), k)
        self.core.set_robot_profile(self.sim.cfg.robot_description()["profile"])
        self.model, self.payload_kg = model, payload_kg
        self.period = self.sim.cfg.control_period_s
        masks = np.random.default_rng(seed).integers(0, 64, k)
        pay = np.tile([payload_kg, *DEFAULT_PAYLOAD_COG_M], (k, 1))
        self.sim.start_episodes(np.arange(k), self.q0, pay, np.arange(k),
                                np.array([approach_velocity(int(m), approach_speed_radps) for m in masks]))
        self.tau = self.pid.on_state(self.sim.measured_q(), self.sim.qd.copy(), np.ones(k, bool), 0.0,
                                     self.sim.status()[:, STATUS_PAYLOAD])
        self.target_updates = np.zeros(k, dtype=np.int64)   # per arm: ticks whose target changed
        self.guiding = False
        self.run(settle_s)
        self.guiding = True
        self.core.reset(self.sim.measured_q())

    def rest_error(self) -> np.ndarray:
        """tau_hat - tau_meas (K, 6) now (the arms at rest: the paper's thresholds must exceed it)."""
        q = self.sim.measured_q()
        return self.model.predict_torque(q, np.full(self.k, self.payload_kg)) - self.sim.measured_tau()

    def tick(self, wrench: np.ndarray | None = None) -> None:
        if wrench is not None:
            self.sim.set_wrench(wrench)
        self.sim.step(self.tau)
        q, qd, tau_meas = self.sim.measured_q(), self.sim.qd.copy(), self.sim.measured_tau()
        self.tau = self.pid.on_state(q, qd, np.zeros(self.k, bool), self.period,
                                     self.sim.status()[:, STATUS_PAYLOAD])
        if self.guiding:
            qp = self.core.prediction_posture(q)
            before = self.core.target.copy()
            if self.core.online is not None:   # payload mode estimated: at the payload in use, mass and CoG
                tau_hat = self.model.predict_torque(qp, self.core.online.rows_in_use())
                res = self.core.tick(q, qd, tau_meas, tau_hat, self.period,
                                     terms=lambda x: inertial_terms(self.model, x))
            else:
                tau_hat = self.model.predict_torque(qp, np.full(self.k, self.payload_kg))
                res = self.core.tick(q, qd, tau_meas, tau_hat, self.period)
            self.target_updates += np.any(res.target != before, axis=1)
            self.pid.set_target(res.target)

    def run(self, seconds: float, force_fn=None, direction=(1.0, 0.0, 0.0), trace: Trace | None = None) -> None:
        d = np.asarray(direction, float)
        for n in range(int(round(seconds / self.period))):
            w = None
            f = 0.0
            if force_fn is not None:
                f = force_fn(n * self.period)
                w = np.tile(np.r_[f * d, 0.0, 0.0, 0.0], (self.k, 1))
            self.tick(w)
            if trace is not None:
                trace.flange.append(dh.flange_position(self.sim.q))
                trace.q.append(self.sim.q.copy())
                trace.force_n.append(f)


def start_forces(arms: GuidedArms, direction, rate_n_per_s: float = 5.0, max_n: float = 80.0,
                 move_m: float = 1e-3, pre_s: float = 1.0) -> dict:
    """Ramp push (0 -> max_n at rate_n_per_s) along `direction` on every arm at once; per arm the
    force at which the flange had moved move_m along it. An arm that moved move_m (any direction)
    in the pre_s before the push drifts: reported with force 0."""
    d = np.asarray(direction, float)
    pre = Trace()
    arms.run(pre_s, trace=pre)
    fl_pre, _, _ = pre.arrays()
    start = dh.flange_position(arms.sim.q)
    drifting = np.linalg.norm(fl_pre - fl_pre[:1], axis=2).max(axis=0) > move_m
    tr = Trace()
    arms.run(max_n / rate_n_per_s, force_fn=lambda t: min(rate_n_per_s * t, max_n), direction=d, trace=tr)
    arms.sim.set_wrench(np.zeros((arms.k, 6)))
    fl, _, force = tr.arrays()
    along = np.einsum("tkx,x->tk", fl - start, d)
    out = np.full(arms.k, np.nan)
    for k in range(arms.k):
        hit = np.flatnonzero(along[:, k] >= move_m)
        if hit.size:
            out[k] = force[hit[0]]
    out[drifting] = 0.0
    return dict(force_n=out, drifting=drifting)


def keep_moving_forces(arms: GuidedArms, direction, rate_n_per_s: float = 5.0, max_n: float = 300.0,
                       move_m: float = 1e-3, stop_speed_mps: float = 1e-3, window_s: float = 0.1) -> dict:
    """Per arm, its own force: a ramp up at rate_n_per_s until the flange has moved move_m along
    `direction` (the start force), then down at the same rate until the flange's speed along it,
    over window_s, falls below stop_speed_mps: the force at that moment is the force that still
    kept the guided arm moving (nan: never started / never stopped before the force reached 0)."""
    d = np.asarray(direction, float)
    k, dt = arms.k, arms.period
    n_win = max(1, int(round(window_s / dt)))
    start = dh.flange_position(arms.sim.q)
    f = np.zeros(k)
    phase = np.zeros(k, int)             # 0 ramp up, 1 ramp down, 2 done
    down_ticks = np.zeros(k, int)
    f_start, f_keep = np.full(k, np.nan), np.full(k, np.nan)
    hist = []
    for _ in range(int(round(2 * max_n / rate_n_per_s / dt)) + n_win):
        arms.tick(f[:, None] * np.r_[d, 0.0, 0.0, 0.0][None, :])
        along = (dh.flange_position(arms.sim.q) - start) @ d
        hist = (hist + [along])[-(n_win + 1):]
        up, down = phase == 0, phase == 1
        f[up] += rate_n_per_s * dt
        started = up & (along >= move_m)
        f_start[started], phase[started] = f[started], 1
        phase[up & (f > max_n)] = 2
        down_ticks[down] += 1
        f[down] = np.maximum(f[down] - rate_n_per_s * dt, 0.0)
        if len(hist) > n_win:
            speed = (hist[-1] - hist[0]) / (n_win * dt)
            stopped = down & (down_ticks > n_win) & (speed < stop_speed_mps)
            f_keep[stopped] = f[stopped]
            phase[stopped] = 2
            phase[down & (f <= 0)] = 2
        f[phase == 2] = 0.0
        if (phase == 2).all():
            break
    arms.sim.set_wrench(np.zeros((k, 6)))
    return dict(start_n=f_start, keep_n=f_keep)


def quantiles(x, qs=(10, 50, 90)) -> list:
    """Percentiles of x with nan counted as +inf (nearest rank: no interpolation with inf)."""
    v = np.where(np.isnan(np.asarray(x, float)), np.inf, np.asarray(x, float))
    return [float(np.percentile(v, q, method="nearest")) for q in qs]


def drift(arms: GuidedArms, seconds: float) -> np.ndarray:
    """Largest |q(t) - q(0)| per arm [rad] over `seconds` at rest, no force."""
    q0 = arms.sim.q.copy()
    worst = np.zeros(arms.k)
    for _ in range(int(round(seconds / arms.period))):
        arms.tick()
        worst = np.maximum(worst, np.abs(arms.sim.q - q0).max(axis=1))
    return worst


def demo_push(arms: GuidedArms, force_n: float = 30.0, push_s: float = 1.0, after_s: float = 3.0,
              direction=(1.0, 0.0, 0.0), stop_tol_m: float = 1e-3) -> dict:
    """The hand-guiding demo's push (services.virtual_human step profile) on every arm: how far the
    flange followed along the push, and whether it stopped (moved < stop_tol_m over the last half
    of after_s)."""
    d = np.asarray(direction, float)
    tr = Trace()
    start = dh.flange_position(arms.sim.q)
    arms.run(push_s, force_fn=lambda t: force_n, direction=d, trace=tr)
    arms.sim.set_wrench(np.zeros((arms.k, 6)))
    arms.run(after_s, trace=tr)
    fl, _, _ = tr.arrays()
    n_push = int(round(push_s / arms.period))
    half = int(round(after_s / 2 / arms.period))
    along = np.einsum("tkx,x->tk", fl - start, d)
    late = np.linalg.norm(fl[-1] - fl[-half], axis=1)
    return dict(at_release_m=along[n_push - 1], final_m=along[-1], moved_late_m=late, stopped=late < stop_tol_m)


# --- the experiment -------------------------------------------------------------------------------
RULES = ("paper", "paper_low", "aware")


def fig5_map_postures(n: int = 8, margin_rad: float = 0.15) -> np.ndarray:
    """The postures of the Fig. 5 map grid (q2 x q3, the wrist at FIG5_WRIST) at least margin_rad
    inside the Table I workspace on q2 and q3 (at a bound a push out of the workspace is clamped:
    the target does not follow it)."""
    q = map_grid(n)[2].reshape(-1, 6)
    lo3, hi3 = q3_bounds(q[:, 1])
    inside = (in_workspace(q) & (q[:, 1] > Q_BOUNDS_RAD[1, 0] + margin_rad) & (q[:, 1] < Q_BOUNDS_RAD[1, 1] - margin_rad)
              & (q[:, 2] > lo3 + margin_rad) & (q[:, 2] < hi3 - margin_rad))
    return q[inside]


def rule_config(rule: str, low_nm, paper_nm, gain) -> InteractionConfig:
    thresholds = paper_nm if rule == "paper" else low_nm
    return InteractionConfig(thresholds_nm=tuple(float(x) for x in thresholds), gain_rad_per_nm_s=tuple(gain),
                             friction_mode="aware" if rule == "aware" else "off")


def run_experiment(profile_name: str, model, low_nm, gain, seed: int = 3, drift_postures: int = 20,
                   drift_s: float = 60.0, map_n: int = 8, rate_n_per_s: float = 5.0, max_n: float = 300.0,
                   log=print, rules=RULES) -> dict:
    """Every rule of RULES on the same postures: drift, start force over the Fig. 5 map against the
    passive floor, the demo push. "paper": the paper's rule with the smallest thresholds that hold
    every rest posture here (1.1 x the largest |tau_hat - tau_meas| at rest, the Table IV idea);
    "paper_low": the paper's rule with the friction-aware rule's thresholds."""
    prof = robot_profile(profile_name)
    q_drift = uniform_postures(drift_postures, seed=seed)
    q_map = fig5_map_postures(map_n)
    probe = GuidedArms(profile_name, model, np.vstack([q_drift, q_map]), rule_config("paper_low", low_nm, low_nm, gain), seed=seed)
    rest = np.abs(probe.rest_error())
    paper_nm = np.round(1.1 * rest.max(axis=0), 3)
    floor = passive_floor(q_map, (0, 0, -1), prof.stiction_nm)
    kinetic = passive_floor(q_map, (0, 0, -1), prof.coulomb_nm)
    out = dict(profile=profile_name, seed=seed, low_thresholds_nm=list(low_nm), paper_thresholds_nm=paper_nm.tolist(),
               gain_rad_per_nm_s=list(gain), rest_error_p50_nm=np.round(np.median(rest, axis=0), 3).tolist(),
               drift_postures=q_drift.tolist(), drift_s=drift_s, map_postures=q_map.tolist(),
               floor_n=floor.tolist(), kinetic_floor_n=kinetic.tolist(), max_n=max_n, rules={})
    for rule in rules:
        icfg = rule_config(rule, low_nm, paper_nm, gain)
        dr = drift(GuidedArms(profile_name, model, q_drift, icfg, seed=seed), drift_s)
        sf = start_forces(GuidedArms(profile_name, model, q_map, icfg, seed=seed + 1), (0, 0, -1), rate_n_per_s, max_n)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = sf["force_n"] / floor
            km = keep_moving_forces(GuidedArms(profile_name, model, q_map, icfg, seed=seed + 1), (0, 0, -1),
                                    rate_n_per_s, max_n)
            keep_ratio = km["keep_n"] / kinetic
        p10, p50, p90 = quantiles(ratio)
        k10, k50, k90 = quantiles(keep_ratio)
        demo = demo_push(GuidedArms(profile_name, model, np.array([[1.0, -1.2, 1.9, -1.5, 0.3, 0.2]]), icfg, seed=seed))
        r = dict(drift_rad=dr.tolist(), drift_max_mrad=float(1e3 * dr.max()), drifting_postures=int((dr > 1e-3).sum()),
                 start_force_n=np.where(np.isfinite(sf["force_n"]), sf["force_n"], -1).tolist(),
                 start_drifting=int(sf["drifting"].sum()), start_never=int(np.isnan(sf["force_n"]).sum()),
                 ratio_median=p50, ratio_p10=p10, ratio_p90=p90, start_force_median_n=quantiles(sf["force_n"], (50,))[0],
                 below_floor_frac=float(np.mean(ratio < 1)),
                 keep_force_n=np.where(np.isfinite(km["keep_n"]), km["keep_n"], -1).tolist(),
                 keep_ratio_median=k50, keep_ratio_p10=k10, keep_ratio_p90=k90,
                 keep_force_median_n=quantiles(km["keep_n"], (50,))[0], keep_never=int(np.isnan(km["keep_n"]).sum()),
                 demo_follow_at_release_m=float(demo["at_release_m"][0]), demo_follow_final_m=float(demo["final_m"][0]),
                 demo_stopped=bool(demo["stopped"][0]), demo_moved_late_m=float(demo["moved_late_m"][0]))
        out["rules"][rule] = r
        log(f"{profile_name} {rule:9s}: drift max {r['drift_max_mrad']:.3f} mrad ({r['drifting_postures']}/{len(q_drift)} > 1 mrad); "
            f"start/floor median {r['ratio_median']:.2f} (p10 {r['ratio_p10']:.2f}, p90 {r['ratio_p90']:.2f}; "
            f"{r['start_drifting']} drifting, {r['start_never']} never, of {len(q_map)}); keep-moving/kinetic floor median "
            f"{r['keep_ratio_median']:.2f} (p10 {r['keep_ratio_p10']:.2f}); demo {100 * r['demo_follow_final_m']:.1f} cm, "
            f"{'stopped' if r['demo_stopped'] else 'NOT stopped'}")
    out["floor_median_n"] = float(np.median(floor))
    out["kinetic_floor_median_n"] = float(np.median(kinetic))
    return out


UR5_AWARE_THRESHOLDS_NM = (1.5, 1.5, 1.5, 0.15, 0.15, 0.15)
UR5_GAIN_RAD_PER_NM_S = (0.004, 0.003, 0.006, 0.1, 0.1, 0.1)


def markdown(res: dict) -> str:
    """The experiment's table (docs/handling_results.md)."""
    has_floor = res["floor_median_n"] > 0
    start = (f"against the passive friction floor (median {res['floor_median_n']:.1f} N; kinetic floor "
             f"{res.get('kinetic_floor_median_n', 0):.1f} N)" if has_floor else "in N (no friction: the floor is 0)")
    lines = [f"Robot profile `{res['profile']}`, model `{res.get('model', '?')}`; {len(res['drift_postures'])} random "
             f"Table I postures at rest for {res['drift_s']:g} s; start force: a downward ramp at 5 N/s (up to "
             f"{res.get('max_n', 80):g} N) at {len(res['map_postures'])} Fig. 5 map postures (the flange moved 1 mm down), "
             f"{start}; keep-moving force: the force then falls at 5 N/s until the flange stops (< 1 mm/s). "
             f"Thresholds: paper {res['paper_thresholds_nm']} Nm (1.1 x the largest rest error), low "
             f"{res['low_thresholds_nm']} Nm; beta {res['gain_rad_per_nm_s']} rad/(Nm s). Quantiles count a "
             f"posture that never started as infinite.", ""]
    names = {"paper": "paper, Table IV-like thresholds", "paper_low": "paper, low thresholds", "aware": "friction-aware, low thresholds"}
    if has_floor:
        lines += ["| rule | drift max [mrad] | postures > 1 mrad | start / floor median | p10 | p90 | below floor | never started | "
                  "keep-moving / kinetic floor median | p10 | demo push: followed [cm], stopped |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    else:
        lines += ["| rule | drift max [mrad] | postures > 1 mrad | start force median [N] | never started | keep-moving force median [N] | "
                  "demo push: followed [cm], stopped |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for rule, r in res["rules"].items():
        demo = f"{100 * r['demo_follow_final_m']:.1f}, {'yes' if r['demo_stopped'] else 'no'}"
        if has_floor:
            lines.append(f"| {names.get(rule, rule)} | {r['drift_max_mrad']:.3f} | {r['drifting_postures']} | {r['ratio_median']:.2f} | "
                         f"{r['ratio_p10']:.2f} | {r['ratio_p90']:.2f} | {100 * r.get('below_floor_frac', 0):.0f} % | {r['start_never']} | "
                         f"{r.get('keep_ratio_median', float('nan')):.2f} | {r.get('keep_ratio_p10', float('nan')):.2f} | {demo} |")
        else:
            lines.append(f"| {names.get(rule, rule)} | {r['drift_max_mrad']:.3f} | {r['drifting_postures']} | "
                         f"{r['start_force_median_n']:.2f} | {r['start_never']} | {r.get('keep_force_median_n', float('nan')):.2f} | {demo} |")
    return "\n".join(lines) + "\n"


def default_settings(profile: str) -> tuple[tuple, tuple]:
    """(thresholds, beta) of the experiment on a profile: the profile's hand-guiding settings
    (deploy/config/handling*.toml; for ur5 the values of UR5_AWARE_THRESHOLDS_NM / UR5_GAIN_RAD_PER_NM_S)."""
    s = handling_settings(profile)
    return tuple(s["thresholds_nm"]), tuple(s["gain_rad_per_nm_s"])


@dataclass(frozen=True)
class FrictionConfig:
    """`python -m lab.handling friction`."""
    profile: str = field(default="ur5", metadata={"help": "robot profile"})
    model: str | None = field(default=None, metadata={"help": "default models/experiments/<profile>/uniform_0kg"})
    thresholds_nm: tuple[float, ...] | None = field(default=None, metadata={
        "help": "the low thresholds (friction-aware and paper_low) [Nm], 6 comma-separated (default: the settings')"})
    gain_rad_per_nm_s: tuple[float, ...] | None = field(default=None, metadata={
        "help": "beta of every rule [rad/(Nm s)], 6 comma-separated (default: the settings')"})
    postures: int = field(default=20, metadata={"help": "drift postures"})
    seconds: float = field(default=60.0, metadata={"help": "drift observation"})
    map_n: int = field(default=10, metadata={"help": "Fig. 5 map grid: n values of q2 x 2n of q3"})
    seed: int = field(default=3, metadata={"help": "seed of the postures and the approaches"})
    out: Path | None = field(default=None, metadata={"help": "default runs/experiments/friction_<profile>.json"})

    def __post_init__(self):
        require_profile(self.profile)
        require(self.postures >= 1 and self.map_n >= 1, "postures and map_n must be >= 1")


def cmd_friction(cfg: FrictionConfig) -> int:
    model_path = cfg.model or str(experiment_models(cfg.profile) / "uniform_0kg")
    model = models.load_artifact(model_path)
    thr, gain = default_settings(cfg.profile)
    load0 = load_avg()
    res = run_experiment(cfg.profile, model, cfg.thresholds_nm or thr, cfg.gain_rad_per_nm_s or gain, seed=cfg.seed,
                         drift_postures=cfg.postures, drift_s=cfg.seconds, map_n=cfg.map_n)
    res["model"] = str(model_path)
    res["load_avg"] = [load0, load_avg()]     # in process, lockstep: the load changes the run time only
    out = cfg.out or run_path("friction", cfg.profile)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1) + "\n")
    print(markdown(res))
    print(f"-> {out}")
    aware = res["rules"]["aware"]
    ratio_ok = aware["ratio_median"] <= 1.5 if res["floor_median_n"] > 0 else True
    return 0 if aware["drifting_postures"] == 0 and ratio_ok else 1
