"""SYNTHETIC model artifacts for tests and quick demos: ELMs fitted to the nominal analytic static
torque (shared.ur5.dh), which equals the simulator's static torque (tests/test_model.py). Seconds to
build; the real models come from collected data (deploy/build_default_model.sh)."""
from pathlib import Path

import numpy as np

from shared import elm
from shared.ur5 import dh
from shared.workspace import uniform_postures


def _postures(n, seed, margin_rad=0.15):
    # A little beyond Table I, so that postures at its edge are not extrapolation.
    q = uniform_postures(n, seed=seed)
    rng = np.random.default_rng(seed + 1)
    return q + rng.uniform(-margin_rad, margin_rad, q.shape)


def fixed_model(payload_kg=0.0, n=8000, hidden=1000, seed=0, ridge=1e-10):
    """Max error ~0.2 Nm over Table I with the defaults (~2 s)."""
    q = _postures(n, seed)
    tau = dh.static_torque(q, payload_kg)
    e = elm.ELM.create(6, hidden, seed, elm.InputScaling.from_data(q)).fit(q, tau, ridge)
    return elm.FixedPayloadModel(e, payload_kg, {"synthetic": True})


def param_model(payload_range_kg=(0.0, 5.0), n=8000, hidden=1000, seed=0, ridge=1e-10):
    """Method II with an affine readout W(p) = A + p B (kind model_space_linear): the static torque is
    linear in the payload mass for a fixed CoG, so A fits tau(q, 0) and B fits tau(q, 1) - tau(q, 0)."""
    q = _postures(n, seed)
    t0 = dh.static_torque(q, 0.0)
    t1 = dh.static_torque(q, 1.0)
    spec = elm.ELM.create(6, hidden, seed, elm.InputScaling.from_data(q))
    h = spec.hidden(q)
    a = elm.ridge_readout(h, t0, ridge).numpy()
    b = elm.ridge_readout(h, t1 - t0, ridge).numpy()
    return elm.ModelSpaceModel(spec, 6, affine=(a, b),
                               metadata={"synthetic": True, "payload_range_kg": list(payload_range_kg)})


def write_synthetic_artifacts(model_dir, hidden=1000, n=8000, param=True) -> list[Path]:
    """fixed_0kg (+ param) artifacts in model_dir; returns the JSON paths."""
    d = Path(model_dir)
    out = [elm.save_artifact(d / "fixed_0kg", fixed_model(0.0, n=n, hidden=hidden))[1]]
    if param:
        out.append(elm.save_artifact(d / "param", param_model(n=n, hidden=hidden))[1])
    return out
