"""SYNTHETIC datasets and model artifacts for tests, benchmarks and quick demos.

Their torques are the nominal analytic static torque (shared.ur5.dh), which equals the simulator's
exact static torque for the ideal robot (tests/unit/test_model.py), plus optional Gaussian noise.
Seconds to build; the real datasets and models come from the simulator (deploy/datasets.sh,
deploy/build_default_model.sh). Everything made here says so: datasets carry ``"synthetic": true`` in
their manifest's config, models in their metadata, and both carry the ideal robot's description.
``write_synthetic_artifacts`` signs its models with a key it keeps beside them (``<model_dir>/model.key``,
``trust_key(model_dir)``), as deploy/build_default_model.sh does: give that file to the interaction
service (``--trust-key-file``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.trainer.solver import fit_readout, ridge_readout
from services.sim.core import SimConfig
from shared import dataset as ds
from shared import elm, models, trust
from shared.ur5 import dh
from shared.ur5.params import DEFAULT_PAYLOAD_COG_M
from shared.ur5.profiles import profile as robot_profile
from shared.workspace import uniform_postures


def ideal_robot() -> dict:
    """The robot description of the simulator's default (ideal) settings."""
    return robot_of("ideal")


def robot_of(profile: str) -> dict:
    """The robot description of the simulator on a robot profile (what an artifact made for it records)."""
    return SimConfig(profile=profile).robot_description()


def make_synthetic_dataset(dataset_dir, postures, payload_kg, noise_std_nm, seed: int,
                           cog_m=DEFAULT_PAYLOAD_COG_M, sampler: str = "synthetic", split_seed: int | None = None,
                           shard_rows: int = 8192, band_nm=None) -> dict:
    """SYNTHETIC dataset: tau = nominal static torque + N(0, noise_std^2) noise.

    postures (N, 6) [rad]; payload_kg scalar or (N,); noise_std_nm scalar or (6,) per joint [Nm];
    cog_m (3,) or (N, 3); band_nm (N, 6) the rows' friction band half-widths (a two-sided dataset;
    None: one-sided). tau_static = the noise-free nominal static torque. The split uses
    assign_split(posture_id, split_seed if given else seed). Returns the manifest."""
    q = np.asarray(postures, dtype=np.float64)
    n = q.shape[0]
    p = np.broadcast_to(np.asarray(payload_kg, dtype=np.float64), (n,)).copy()
    cog = np.broadcast_to(np.asarray(cog_m, dtype=np.float64), (n, 3)).copy()
    noise = np.broadcast_to(np.asarray(noise_std_nm, dtype=np.float64), (ds.N_JOINTS,))
    rng = np.random.default_rng(seed)
    tau_static = dh.static_torque(q, p, cog[0]) if np.all(cog == cog[0]) else np.stack(
        [dh.static_torque(q[i], p[i], cog[i]) for i in range(n)])
    tau = tau_static + rng.standard_normal((n, ds.N_JOINTS)) * noise
    ids = np.arange(n, dtype=np.int64)
    split_seed = seed if split_seed is None else split_seed
    writer = ds.ShardWriter(dataset_dir, sampler)
    for s in range(0, n, shard_rows):
        sl = slice(s, s + shard_rows)
        batch = {"posture_id": ids[sl], "payload_kg": p[sl], "sampler": np.full(len(ids[sl]), sampler, object),
                 "settle_s": np.zeros(len(ids[sl])), "settled": np.ones(len(ids[sl]), bool),
                 "split": ds.assign_split(ids[sl], split_seed)}
        for j in range(ds.N_JOINTS):
            batch[ds.Q_COLUMNS[j]] = q[sl, j]
            batch[ds.TAU_COLUMNS[j]] = tau[sl, j]
            batch[ds.TAU_STATIC_COLUMNS[j]] = tau_static[sl, j]
        for k, c in enumerate(ds.COG_COLUMNS):
            batch[c] = cog[sl, k]
        if band_nm is not None:
            for j, c in enumerate(ds.BAND_COLUMNS):
                batch[c] = np.asarray(band_nm, np.float64)[sl, j]
        writer.write(batch)
    config = {"synthetic": True, "generator": "lab.fixtures.make_synthetic_dataset",
              "noise_std_nm": noise.tolist(), "payload_kg": "per-row" if np.ptp(p) > 0 else float(p[0]),
              "payload_range_kg": [float(p.min()), float(p.max())] if n else None,
              "cog_m": list(map(float, cog[0])) if n else None, "split_seed": int(split_seed)}
    return ds.write_manifest(dataset_dir, config=config, seed=seed, extra={"robot": ideal_robot()})


# (mass kg, CoG x, y, z m) of the collector's INERTIAL_CONDITIONS presets
INERTIAL_CONDITION_ROWS = ((0.0, 0.0, 0.0, 0.05), (5.0, 0.0, 0.0, 0.05), (5.0, 0.1, 0.0, 0.05),
                           (5.0, 0.0, 0.1, 0.05), (5.0, 0.0, 0.0, 0.15))


def condition_rows(n, seed, noise_nm=0.0, conditions=INERTIAL_CONDITION_ROWS):
    """(q, payload rows, tau) of n uniform postures per payload condition, the exact static torque
    plus Gaussian noise of noise_nm: the inertial learners' training data without a simulator."""
    rng = np.random.default_rng(seed)
    qs, rows, taus = [], [], []
    for i, c in enumerate(conditions):
        q = uniform_postures(n, seed=seed + i)
        qs.append(q), rows.append(np.tile(c, (n, 1)))
        taus.append(dh.static_torque(q, c[0], c[1:]) + noise_nm * rng.standard_normal((n, 6)))
    return np.concatenate(qs), np.concatenate(rows), np.concatenate(taus)


def _postures(n, seed, margin_rad=0.15):
    # A little beyond Table I, so that postures at its edge are not extrapolation.
    q = uniform_postures(n, seed=seed)
    rng = np.random.default_rng(seed + 1)
    return q + rng.uniform(-margin_rad, margin_rad, q.shape)


def _meta(payload_range_kg, profile: str = "ideal") -> dict:
    return {"synthetic": True, "provenance": models.provenance(
        [], robot_of(profile), {"source": "lab.fixtures (nominal static torque, no noise)"}) | {
        "payload_range_kg": list(payload_range_kg), "payload_cogs_m": [list(dh.DEFAULT_PAYLOAD_COG_M)]}}


def fixed_model(payload_kg=0.0, n=8000, hidden=1000, seed=0, ridge=1e-10, profile="ideal") -> models.FixedPayloadModel:
    """Max error ~0.2 Nm over Table I with the defaults (~2 s); made for the robot profile given (its
    torque is the nominal static torque whatever the profile: on ur5 it ignores gain and friction)."""
    q = _postures(n, seed)
    tau = dh.static_torque(q, payload_kg)
    e = fit_readout(elm.ELM.create(6, hidden, seed, elm.InputScaling.from_data(q)), q, tau, ridge)
    return models.FixedPayloadModel(e, payload_kg, _meta((payload_kg, payload_kg), profile))


def param_model(payload_range_kg=(0.0, 5.0), n=8000, hidden=1000, seed=0, ridge=1e-10) -> models.AffineModel:
    """An affine readout W(p) = A + p B (kind model_space_linear): the static torque is linear in the
    payload mass for a fixed CoG, so A fits tau(q, 0) and B fits tau(q, 1) - tau(q, 0)."""
    q = _postures(n, seed)
    t0 = dh.static_torque(q, 0.0)
    t1 = dh.static_torque(q, 1.0)
    spec = elm.ELM.create(6, hidden, seed, elm.InputScaling.from_data(q))
    h = spec.hidden(q)
    a = ridge_readout(h, t0, ridge).numpy()
    b = ridge_readout(h, t1 - t0, ridge).numpy()
    return models.AffineModel(spec, 6, a, b, metadata=_meta(payload_range_kg))


def trust_key(model_dir) -> Path:
    """The signing key file write_synthetic_artifacts keeps in model_dir."""
    return Path(model_dir) / trust.DEFAULT_KEY_NAME


def write_synthetic_artifacts(model_dir, hidden=1000, n=8000, param=True, sign=True, profile="ideal") -> list[Path]:
    """fixed_0kg (+ param) artifacts in model_dir for a robot profile, signed with trust_key(model_dir)
    (made when missing; sign=False: unsigned); returns the JSON paths."""
    d = Path(model_dir)
    out = [models.save_artifact(d / "fixed_0kg", fixed_model(0.0, n=n, hidden=hidden, profile=profile))[1]]
    if param:
        out.append(models.save_artifact(d / "param", param_model(n=n, hidden=hidden))[1])
    if sign:
        if not trust_key(d).exists():
            trust.generate_key(trust_key(d), "synthetic")
        for js in out:
            trust.sign_artifact(js, trust_key(d))
    return out


def constant_band_model(profile: str = "ur5", margin_nm=0.0) -> models.FrictionBandModel:
    """A friction band model that says the band is the profile's break-away torque (stiction) on
    every joint at every posture (+ margin_nm): where a joint at rest can sit at most, made for that
    profile's robot. No data: a stand-in for one learned from a two-sided dataset."""
    net = elm.ELM.create(7, 4, 0)
    net.set_readout(np.zeros((6, 4)))
    band = np.asarray(robot_profile(profile).stiction_nm, float) + margin_nm
    meta = {"synthetic": True, "provenance": models.provenance([], robot_of(profile), {
        "source": "lab.fixtures.constant_band_model (the profile's stiction)"})}
    return models.FrictionBandModel(net, band, np.zeros(6, bool), meta)


def rogue_artifact(model_dir, name="fixed_0kg", readout_scale=1.5, hidden=200, n=1500, key_file=None) -> Path:
    """An artifact an attacker would serve: a fixed-payload model whose readout is scaled (its
    torque off by that factor: a model that moves the arm with nobody pushing), unsigned unless
    key_file is given (e.g. a key of the attacker's own). Returns its JSON path."""
    m = fixed_model(0.0, n=n, hidden=hidden)
    m.elm.set_readout(m.elm.w_out * readout_scale)
    js = models.save_artifact(Path(model_dir) / name, m)[1]
    if key_file is not None:
        trust.sign_artifact(js, key_file)
    return js


# --- unannounced payloads (payload mode estimated) -----------------------------------------------
def hold_band_rad(name: str) -> np.ndarray:
    """(6,) how far from its target the PID leaves a joint at rest: 1 mrad on a rigid arm; with
    friction its integral deadband plus the hop of a break-away, 2 (tau_s - tau_c) / Kp (a wrist of
    ur5: 1 + 1.1 mrad; J1-J3 0.2 + 0.15 mrad)."""
    prof = robot_profile(name)
    if not prof.has_friction:
        return np.full(6, 1e-3)
    kp = np.asarray(prof.pid_gains()[0])
    hop = 2 * (np.asarray(prof.stiction_nm) - np.asarray(prof.coulomb_nm)) / kp
    return np.asarray(prof.pid_integral_deadband_rad) + hop


def random_payloads(n: int, seed: int) -> np.ndarray:
    """(n, 4): mass uniform 0-5 kg, CoG uniform in the ball of 0.15 m; row 0 is 2 kg at (0.05, 0, 0.08) m."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    out = np.column_stack([rng.uniform(0, 5, n), d * 0.15 * rng.uniform(0, 1, (n, 1)) ** (1 / 3)])
    out[0] = (2.0, 0.05, 0.0, 0.08)
    return out
