"""What robot a simulator simulates, as data: recorded in dataset manifests and model artifacts.

A robot description is a JSON-ready dict::

    {"arm":     {"name", "dh": {d_m, a_m, alpha_rad}, "link_mass_kg", "link_com_m", "torque_limit_nm",
                 "gravity_mps2"},
     "profile": {"name", "joints": {...}, "sensing": {...}, "timing": {...}},
     "arm_hash": sha256 of the arm part, "hash": sha256 of arm + profile}

The arm is the rigid body (the published parameters); the profile is how the simulated joints and
sensors behave (friction, armature, torque-sensing noise, the control period). The payload and an
attachment scenario are not part of it: the learned model is meant to absorb them.

``compatibility(model_robot, sim_robot, profile_matters)`` says why a model may not run on a
simulator: a learned model must come from data of the same arm *and* profile; the nominal analytic
model knows only the arm.
"""
from __future__ import annotations

import hashlib
import json

from shared.ur5.params import A_M, ALPHA_RAD, D_M, GRAVITY_MPS2, LINK_COM_M, LINK_MASS_KG, TORQUE_LIMIT_NM

ARM_NAME = "UR5 (CB3), published DH table and masses"


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def arm_description() -> dict:
    return {"name": ARM_NAME,
            "dh": {"d_m": D_M.tolist(), "a_m": A_M.tolist(), "alpha_rad": ALPHA_RAD.tolist()},
            "link_mass_kg": LINK_MASS_KG.tolist(), "link_com_m": LINK_COM_M.tolist(),
            "torque_limit_nm": TORQUE_LIMIT_NM.tolist(), "gravity_mps2": GRAVITY_MPS2}


def describe(profile: dict | None) -> dict:
    """The full description of the arm with this profile (None: the arm only, e.g. a nominal model)."""
    arm = arm_description()
    out = {"arm": arm, "arm_hash": _hash(arm), "profile": profile}
    out["hash"] = _hash({"arm": arm, "profile": profile}) if profile is not None else None
    return out


def compatibility(model_robot: dict | None, sim_robot: dict, profile_matters: bool = True) -> str | None:
    """None when a model of model_robot may run on the simulator of sim_robot, else the reason."""
    if not isinstance(model_robot, dict) or "arm_hash" not in model_robot:
        return "the model records no robot description (retrain it from datasets that carry one)"
    if not isinstance(sim_robot, dict) or "arm_hash" not in sim_robot:
        return "the simulator gave no robot description"
    if model_robot["arm_hash"] != sim_robot["arm_hash"]:
        return (f"the model was made for another arm ({model_robot.get('arm', {}).get('name')!r}, "
                f"arm hash {str(model_robot['arm_hash'])[:12]}) than the simulator's "
                f"(arm hash {str(sim_robot['arm_hash'])[:12]})")
    if profile_matters and model_robot.get("hash") != sim_robot.get("hash"):
        mp = (model_robot.get("profile") or {}).get("name")
        sp = (sim_robot.get("profile") or {}).get("name")
        return (f"the model was learned on robot profile {mp!r} (hash {str(model_robot.get('hash'))[:12]}), "
                f"the simulator runs {sp!r} (hash {str(sim_robot.get('hash'))[:12]})")
    return None
