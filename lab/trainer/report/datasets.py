"""The datasets of one profile as the report reads them: the rows used (the unsettled-row policy),
the splits, and what the rows say of the robot (friction, the gravity-side bias)."""
from __future__ import annotations

import numpy as np

from lab.trainer.report.config import UNSETTLED_POLICIES
from shared import dataset as ds
from shared.config import require


def has_friction(manifest: dict) -> bool:
    """Whether the robot that recorded a dataset has joint friction (Coulomb or stiction > 0)."""
    prof = (manifest.get("robot") or {}).get("profile") or {}
    return any(v > 0 for k in ("coulomb_nm", "stiction_nm") for v in prof.get(k, ()))


def profile_name(manifest: dict) -> str:
    """The robot profile named in a dataset's manifest ("" when it names none)."""
    return ((manifest.get("robot") or {}).get("profile") or {}).get("name", "")


def keep_unsettled(policy: str, manifest: dict) -> bool:
    """Whether the unsettled rows of a dataset are used under policy (ReportConfig.unsettled)."""
    require(policy in UNSETTLED_POLICIES, f"unsettled must be one of {UNSETTLED_POLICIES}, got {policy!r}")
    return policy == "keep" or (policy == "auto" and has_friction(manifest))


def _rms(x, axis=0):
    x = np.asarray(x, float)
    return np.sqrt(np.mean(x ** 2, axis=axis)) if x.size else np.full(x.shape[1:], np.nan)


def load_split(path, keep_unsettled: bool = False):
    """Train/test/all arrays (q, tau, payload, tau_static) of the rows used: the settled ones, and the
    unsettled ones too with keep_unsettled. Also the counts (rows, unsettled, used) and, per joint,
    the RMS of tau - tau_static over the settled and over the unsettled rows (the evidence for the
    unsettled policy)."""
    data = ds.read_dataset(path)
    settled = np.asarray(data["settled"], bool)
    dev = ds.get_tau(data) - ds.get_tau_static(data)
    out = {"n_rows": int(len(settled)), "n_unsettled": int((~settled).sum()),
           "dev_rms_settled": _rms(dev[settled]), "dev_rms_unsettled": _rms(dev[~settled]),
           "content_hash": ds.content_hash(data)}
    data = data if keep_unsettled else ds.select(data, settled)
    out["n_used"] = int(len(data["posture_id"]))
    for split in ds.SPLITS:
        d = ds.select(data, data["split"] == split)
        out[split] = (ds.get_q(d), ds.get_tau(d), np.asarray(d["payload_kg"], float), ds.get_tau_static(d))
    out["all"] = (ds.get_q(data), ds.get_tau(data), np.asarray(data["payload_kg"], float), ds.get_tau_static(data))
    return out


def sag_bias(tau, tau_static) -> np.ndarray:
    """Per joint mean of (tau - tau_static) * sign(tau_static) [Nm]: < 0 when the recorded torque is
    smaller in magnitude than the static one (friction carries part of the gravity load: the arm
    rests on the sag side of the band), > 0 when larger (the arm arrived against gravity)."""
    return np.mean((np.asarray(tau) - tau_static) * np.sign(tau_static), axis=0)
