"""Threshold estimation (paper Sec. V-A, Table IV) against a running sampler stack (lockstep is best).

The simulator's payload is set to the model's payload, the arm is brought to ten fixed postures
(teleport, then the PID settles), the measured torque is compared with the model's prediction at the
measured posture, and the maximum absolute error per joint becomes the threshold (times --margin).
Writes a JSON thresholds file that `python -m services.interaction --thresholds-file FILE` reads:

  python -m lab.handling thresholds --connect tcp/127.0.0.1:7447 --sampler-id s0 \
      --model models/default/fixed_0kg --out models/default/thresholds_0kg.json
"""
import argparse
import json
from pathlib import Path

import numpy as np
import zenoh

from shared import models
from shared.stack_client import StackClient
from shared.workspace import clamp_to_workspace, uniform_postures
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args


def fixed_postures(n: int = 10, seed: int = 7) -> np.ndarray:
    """The ten postures: eight uniform in Table I plus two extreme ones (upper arm and forearm near
    horizontal; arm near vertical), where the paper saw the largest errors."""
    extreme = clamp_to_workspace(np.array([[1.0, -0.1, 0.2, -1.5, 0.0, 0.0],
                                           [2.0, -2.3, 3.0, 0.7, 1.57, 0.0]]))
    return np.vstack([uniform_postures(max(n - 2, 0), seed=seed), extreme])[:n]


def settle(client: StackClient, after_seq: int, ticks: int = 300, timeout_s: float = 60.0):
    first = client.wait_state(timeout_s=timeout_s, predicate=lambda m: m.seq > after_seq)
    return client.wait_state(timeout_s=timeout_s,
                             predicate=lambda m: m.seq > first.seq + ticks and np.abs(m["qd"]).max() < 1e-4)


def measure_errors(client: StackClient, model, postures, payload_kg: float, cog_m=(0.0, 0.0, 0.05)):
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.handling thresholds", description=__doc__.splitlines()[0])
    add_zenoh_args(p)
    p.add_argument("--sampler-id", default="s0")
    p.add_argument("--model", required=True, help="artifact path (stem, .json or directory)")
    p.add_argument("--payload-kg", type=float, default=None, help="default: the fixed model's payload")
    p.add_argument("--postures", type=int, default=10)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--margin", type=float, default=1.0, help="threshold = margin * max error")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    model = models.load_artifact(a.model)
    payload = a.payload_kg if a.payload_kg is not None else float(model.metadata.get("model", {}).get("payload_kg", 0.0))
    with zenoh.open(zenoh_config_from_args(a)) as session:
        client = StackClient(session, a.sampler_id)
        try:
            qs, err = measure_errors(client, model, fixed_postures(a.postures, a.seed), payload)
        finally:
            client.close()
    out = {"thresholds_nm": (a.margin * err.max(axis=0)).tolist(), "max_error_nm": err.max(axis=0).tolist(),
           "margin": a.margin, "payload_kg": payload, "model": str(a.model),
           "model_sha256": model.metadata.get("weights_sha256"), "postures": qs.tolist(), "errors_nm": err.tolist()}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=2))
    print(json.dumps({k: out[k] for k in ("payload_kg", "thresholds_nm")}))
    return 0
