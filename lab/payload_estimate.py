"""Payload estimation: the mass and CoG of what the arm carries, with their uncertainty, from the joint
torques at a few postures at rest, like a robot's payload wizard but from the learned model (its a(q)
keeps the torques of unmodelled attachments, a hose or a cable, which an analytic model cannot).

    python -m lab.payload_estimate --connect tcp/127.0.0.1:7447 --sampler-id s0 --model models/inertial [--postures 4]

``--model``: an artifact of a kind affine in the payload's theta = (m, m c) (inertial_affine,
inertial_identification, nominal; shared.payload), or ``nominal`` for the analytic model of the
published parameters. Steps:

1. Postures: ``--candidates`` postures drawn uniformly inside Table I (shared.workspace, ``--seed``);
   the ``--postures`` (at most 4) that maximise log det of sum_p B_p^T W^2 B_p of the model's B(q)
   (D-optimal, shared.payload.select_postures; W = 1 / sigma, below).
2. At each, twice: teleport the arm to the posture minus ``approach_rad`` on every joint, ramp the
   PID's target to the posture at ``approach_speed_radps`` (targets scheduled on the stack's ticks),
   wait until every |qd| < ``rest_qd_radps`` has held for ``rest_s`` of simulated time, average q and
   tau over ``average_s`` of simulated time; then the same arriving from above. With joint friction
   the torque at rest lies in a band around the gravity torque, on the side of the arrival: the mean
   of the two sides cancels its symmetric part (``side_half_nm``: half their difference, per joint).
   ``approach_rad`` 0 measures once, teleported onto the posture. The per-joint spread of tau gives
   its noise. An arm with joint friction may never come to rest: its PID hunts in the stick-slip
   band; after ``settle_max_s`` of simulated time it is averaged as it is (``at_rest`` false).
3. theta by stacked least squares over the postures, its covariance from the residuals
   (shared.payload.estimate_theta), mass and CoG by the delta rule. The torque error expected per
   joint is sigma_j = sqrt(e_j^2 + s_j^2 / n + floor^2): e_j the model's own error (its metadata:
   the test MSE when it was evaluated, else the training residual; 0 for the nominal model), s_j
   the spread of the n averaged torques, floor ``sigma_floor_nm``.
4. The arm goes back to where it started (``return_to_start``).

Prints one JSON object: mass_kg, cog_m, mass_std_kg, cog_std_m, postures (the number used),
postures_q, residuals_nm (per posture and joint), residual_rms_nm, condition, chi2, dof, inflation,
theta, theta_std, sigma_nm, settle_s (simulated time to rest per posture), at_rest, side_half_nm, model, kind,
robot_problem
(why the model's robot differs from the simulator's, or null).
"""
from __future__ import annotations

import argparse
import json
import math
import queue
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from shared import codec, keys
from shared.codec import STATUS_EPOCH, Kind
from shared.config import add_config_args, config_from_args, require
from shared.models import (
    Model, NominalModel, inertial_terms, load_artifact, recorded_torque_error_nm,
)
from shared.payload import PayloadEstimate, estimate_theta, select_postures
from shared.stack_client import StackClient
from shared.ur5.description import compatibility
from shared.workspace import uniform_postures
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args

MAX_POSTURES = 4
RAMP_STEP_TICKS = 10        # one ramp target every so many ticks
RAMP_MAX_TARGETS = 60       # the PID keeps at most 64 pending


@dataclass(frozen=True)
class EstimateConfig:
    SECTION = "payload_estimate"
    sampler_id: str = field(default="s0", metadata={"help": "sampler stack (simulator + PID) to drive"})
    model: str = field(default="nominal", metadata={"help": "artifact (inertial_affine, inertial_identification, nominal) or 'nominal'"})
    arm: int = field(default=0, metadata={"help": "arm of the stack"})
    postures: int = field(default=4, metadata={"help": f"postures used (1..{MAX_POSTURES}; one determines the mass and only part of the CoG)"})
    candidates: int = field(default=2000, metadata={"help": "candidate postures drawn inside Table I"})
    seed: int = field(default=0, metadata={"help": "seed of the candidates"})
    rest_qd_radps: float = field(default=1e-3, metadata={"help": "at rest: every |qd| below this"})
    rest_s: float = field(default=0.3, metadata={"help": "at rest for this long (simulated time) before averaging"})
    average_s: float = field(default=0.2, metadata={"help": "q and tau averaged over this long (simulated time)"})
    sigma_floor_nm: float = field(default=0.005, metadata={"help": "least torque error assumed per joint [Nm]"})
    approach_rad: float = field(default=0.02, metadata={"help": "each posture is measured twice, arrived at by this much from below and from above on every joint (0: once, teleported)"})
    approach_speed_radps: float = field(default=0.05, metadata={"help": "speed of the approach ramp"})
    settle_max_s: float = field(default=10.0, metadata={"help": "simulated time after which an arm still hunting in its friction band is averaged as it is"})
    posture_timeout_s: float = field(default=60.0, metadata={"help": "wall time allowed per posture"})
    return_to_start: bool = field(default=True, metadata={"help": "teleport the arm back to where it started"})

    def __post_init__(self):
        require(1 <= self.postures <= MAX_POSTURES, f"postures must be in 1..{MAX_POSTURES}, got {self.postures}")
        require(self.candidates >= self.postures, "candidates must be >= postures")
        require(self.arm >= 0, "arm must be >= 0")
        require(self.approach_rad >= 0, "approach_rad must be >= 0")
        for name in ("rest_qd_radps", "rest_s", "average_s", "sigma_floor_nm", "settle_max_s", "approach_speed_radps",
                     "posture_timeout_s"):
            require(getattr(self, name) > 0, f"{name} must be > 0")


def load_model(name: str) -> Model:
    return NominalModel() if name == "nominal" else load_artifact(name)


def model_error_nm(model: Model) -> np.ndarray:
    """The model's own torque error per joint [Nm] as its metadata records it (0 if none)."""
    err = recorded_torque_error_nm(model)
    return np.zeros(6) if err is None else err


def plan_postures(model: Model, cfg: EstimateConfig) -> np.ndarray:
    """The D-optimal postures (cfg.postures, 6) among cfg.candidates drawn inside Table I."""
    cand = uniform_postures(cfg.candidates, cfg.seed)
    _, b = inertial_terms(model, cand)
    sigma = np.sqrt(model_error_nm(model) ** 2 + cfg.sigma_floor_nm ** 2)
    return cand[select_postures(b, cfg.postures, sigma)]


@dataclass
class RestMeasurement:
    q: np.ndarray          # (6,) mean posture [rad]
    tau: np.ndarray        # (6,) mean torque [Nm]
    tau_std: np.ndarray    # (6,) spread of the averaged torques [Nm]
    n: int                 # states averaged
    settle_s: float        # simulated time from the teleport to the start of the average
    at_rest: bool = True   # False: averaged while still hunting, after settle_max_s
    side_half_nm: np.ndarray | None = None   # two-sided: half the difference of the sides' torques [Nm]


def measure_at_rest(client: StackClient, q_target, cfg: EstimateConfig, approach=None) -> RestMeasurement:
    """Teleport cfg.arm to q_target - approach, ramp its target to q_target at cfg.approach_speed_radps
    (scheduled on the stack's ticks; none without approach), then average q and tau once it has been
    at rest (module docstring). The client must keep states (StackClient(keep_states=True))."""
    first = client.wait_state(timeout_s=cfg.posture_timeout_s)
    k = first.arms
    require(cfg.arm < k, f"arm {cfg.arm}: the stack has {k} arms")
    epoch = first["status"][cfg.arm, STATUS_EPOCH]
    q_target = np.asarray(q_target, float)
    q_from = q_target if approach is None else q_target - np.asarray(approach, float)
    _teleport_afresh(client, k, cfg.arm, q_from)
    deadline = time.monotonic() + cfg.posture_timeout_s
    t_teleport = rest_since = None
    hunting_since = None                 # set once settle_max_s passed without rest
    ramp_end_seq = None                  # states before the ramp's last target do not count
    seen = None                          # (seq, sim time) of the first state after the teleport
    qs, taus = [], []
    while time.monotonic() < deadline:
        try:
            raw = client.kept.get(timeout=min(1.0, max(0.01, deadline - time.monotonic())))
        except queue.Empty:
            continue
        msg = codec.decode(raw, Kind.STATE)
        if msg["status"][cfg.arm, STATUS_EPOCH] <= epoch:
            continue                     # still the state before the teleport
        t = msg.sim_time_s
        if ramp_end_seq is None:
            ramp_end_seq, seen = _ramp_start(client, k, cfg, q_from, q_target, approach, msg, seen)
            if approach is not None:
                continue
        if msg.seq < ramp_end_seq:
            continue
        if t_teleport is None:
            t_teleport = t
        if hunting_since is None and rest_since is None and t - t_teleport >= cfg.settle_max_s:
            hunting_since, qs, taus = t, [], []
        if hunting_since is not None:
            qs.append(msg["q"][cfg.arm].copy())
            taus.append(msg["tau"][cfg.arm].copy())
            if t - hunting_since >= cfg.average_s:
                return _averaged(qs, taus, hunting_since - t_teleport, at_rest=False)
            continue
        if np.abs(msg["qd"][cfg.arm]).max() >= cfg.rest_qd_radps:
            rest_since, qs, taus = None, [], []
            continue
        if rest_since is None:
            rest_since = t
        if t - rest_since < cfg.rest_s:
            continue
        qs.append(msg["q"][cfg.arm].copy())
        taus.append(msg["tau"][cfg.arm].copy())
        if t - rest_since >= cfg.rest_s + cfg.average_s:
            return _averaged(qs, taus, rest_since + cfg.rest_s - t_teleport)
    raise TimeoutError(f"arm {cfg.arm} not at rest at {np.round(q_target, 3).tolist()} within {cfg.posture_timeout_s} s")


def _teleport_afresh(client: StackClient, k: int, arm: int, q) -> None:
    """Forget the states kept so far (what came before the teleport is of no use), teleport arm to q."""
    rows = np.full((k, 6), np.nan)
    rows[arm] = q
    while True:
        try:
            client.kept.get_nowait()
        except queue.Empty:
            break
    client.teleport(rows)


def _ramp_start(client: StackClient, k: int, cfg: EstimateConfig, q_from, q_target, approach, msg, seen):
    """(the tick from which states count, None while unknown; the first state after the teleport as
    (seq, sim time)): without approach this state's tick; with one, at the second state (two states
    give the tick length; the PID has reset by now) the approach ramp is sent, counting from its end."""
    if approach is None:
        return msg.seq, seen
    if seen is None or msg.seq <= seen[0]:
        return None, (msg.seq, msg.sim_time_s)
    tick_s = (msg.sim_time_s - seen[1]) / (msg.seq - seen[0])
    return _send_ramp(client, k, cfg, q_from, q_target, msg.seq, tick_s), seen


def _averaged(qs, taus, settle_s: float, at_rest: bool = True) -> RestMeasurement:
    tau = np.array(taus)
    return RestMeasurement(np.mean(qs, axis=0), tau.mean(axis=0), tau.std(axis=0), len(taus), settle_s, at_rest=at_rest)


def _send_ramp(client: StackClient, k: int, cfg: EstimateConfig, q_from, q_to, seq: int, tick_s: float) -> int:
    """Targets from q_from to q_to at cfg.approach_speed_radps, one every RAMP_STEP_TICKS ticks after
    seq (the PID applies each at its tick); returns the tick of the last."""
    span = float(np.abs(q_to - q_from).max())
    ticks = max(1, math.ceil(span / cfg.approach_speed_radps / max(tick_s, 1e-6)))
    steps = max(1, min(RAMP_MAX_TARGETS, ticks // RAMP_STEP_TICKS))
    rows = np.full((k, 6), np.nan)
    for i in range(1, steps + 1):
        rows[cfg.arm] = q_from + (q_to - q_from) * i / steps
        client.target(rows, seq=seq + round(ticks * i / steps))
    return seq + ticks


def measure_two_sided(client: StackClient, q_target, cfg: EstimateConfig) -> RestMeasurement:
    """The rest measurement at q_target arrived at from below and from above (every joint by
    cfg.approach_rad): with joint friction the torque at rest lies in a band around the gravity torque
    whose side is that of the arrival; the mean of the two sides cancels the symmetric part."""
    if cfg.approach_rad <= 0:
        return measure_at_rest(client, q_target, cfg)
    step = np.full(6, cfg.approach_rad)
    lo, hi = measure_at_rest(client, q_target, cfg, step), measure_at_rest(client, q_target, cfg, -step)
    return RestMeasurement((lo.q + hi.q) / 2, (lo.tau + hi.tau) / 2,
                           np.sqrt((lo.tau_std ** 2 + hi.tau_std ** 2) / 2), lo.n + hi.n,
                           max(lo.settle_s, hi.settle_s), lo.at_rest and hi.at_rest,
                           np.abs(hi.tau - lo.tau) / 2)


def estimate_from(model: Model, meas: list[RestMeasurement], cfg: EstimateConfig) -> tuple[PayloadEstimate, np.ndarray]:
    """(estimate, sigma (6,)) from the rest measurements (module docstring, step 3)."""
    q = np.array([m.q for m in meas])
    tau = np.array([m.tau for m in meas])
    noise2 = np.mean([m.tau_std ** 2 / max(m.n, 1) for m in meas], axis=0)
    sigma = np.sqrt(model_error_nm(model) ** 2 + noise2 + cfg.sigma_floor_nm ** 2)
    a, b = inertial_terms(model, q)
    if len(meas) == 1:   # one posture: the moment along gravity comes from a weak prior at zero
        est = estimate_theta(a, b, tau, sigma, prior_theta=np.zeros(4), prior_std=[50.0, 5.0, 5.0, 5.0])
    else:
        est = estimate_theta(a, b, tau, sigma)
    return est, sigma


def sim_robot(session: zenoh.Session, sampler_id: str, timeout_s: float = 5.0) -> dict | None:
    for reply in session.get(keys.sim_robot(sampler_id), timeout=timeout_s):
        if reply.ok is not None:
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                return None
    return None


def measure_postures(session: zenoh.Session, cfg: EstimateConfig, targets) -> list[RestMeasurement]:
    """Steps 2 and 4 of the module docstring: the rest measurements at targets (P, 6)."""
    client = StackClient(session, cfg.sampler_id, keep_states=True)
    try:
        start = client.wait_state(timeout_s=cfg.posture_timeout_s)["q"][cfg.arm].copy()
        meas = [measure_two_sided(client, q, cfg) for q in np.asarray(targets, float).reshape(-1, 6)]
        if cfg.return_to_start:
            rows = np.full((client.newest().arms, 6), np.nan)
            rows[cfg.arm] = start
            client.teleport(rows)
    finally:
        client.close()
    return meas


def result(model: Model, meas: list[RestMeasurement], cfg: EstimateConfig, robot: dict | None = None) -> dict:
    """Step 3 and the printed JSON (module docstring) for a model and the rest measurements."""
    est, sigma = estimate_from(model, meas, cfg)
    out = est.to_json()
    out.update({"model": cfg.model, "kind": model.kind, "sampler_id": cfg.sampler_id, "arm": cfg.arm,
                "postures_q": [m.q.tolist() for m in meas], "residuals_nm": est.residual_nm.tolist(),
                "sigma_nm": sigma.tolist(), "settle_s": [m.settle_s for m in meas],
                "at_rest": [m.at_rest for m in meas],
                "side_half_nm": [None if m.side_half_nm is None else m.side_half_nm.tolist() for m in meas],
                "states_averaged": [m.n for m in meas],
                "robot_problem": None if robot is None else compatibility(model.robot, robot, model.profile_matters)})
    return out


def run(session: zenoh.Session, cfg: EstimateConfig, model: Model | None = None) -> dict:
    """Drive the stack through the chosen postures and estimate (the command, minus the parsing)."""
    model = model or load_model(cfg.model)
    targets = plan_postures(model, cfg)
    robot = sim_robot(session, cfg.sampler_id)
    return result(model, measure_postures(session, cfg, targets), cfg, robot)


def _clean(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_clean(v) for v in o]
    return o


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lab.payload_estimate", description=__doc__.splitlines()[0])
    add_zenoh_args(ap)
    add_config_args(ap, EstimateConfig)
    a = ap.parse_args(argv)
    cfg = config_from_args(EstimateConfig, a)
    with zenoh.open(zenoh_config_from_args(a)) as session:
        out = run(session, cfg)
    print(json.dumps(_clean(out), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
