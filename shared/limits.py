"""What the simulator accepts as physically meaningful input; anything else is rejected, counted.

Finite but absurd values (a teleport to 1e300 rad, a 1e300 kg payload) pass the codec; MuJoCo then
declares the simulation unstable or fills the state with NaN. These bounds stop them at the port.
"""
import numpy as np

from shared.ur5.params import JOINT_LIMIT_RAD, TORQUE_LIMIT_NM

MAX_PAYLOAD_KG = 50.0    # ten times the UR5's rated payload
MAX_COG_OFFSET_M = 1.0   # payload CoG distance from the flange
MAX_FORCE_N = 1e4        # external wrench at the flange
MAX_TORQUE_NM = 1e3


def rows_in_joint_limits(q: np.ndarray) -> np.ndarray:
    """Per row: True where every joint of a finite row lies within the joint limits, or the row is all NaN."""
    q = np.asarray(q, dtype=float)
    # NaN compares false without a warning: a NaN joint is outside, unless the whole row is NaN.
    inside = (np.abs(q) <= JOINT_LIMIT_RAD).all(axis=-1)
    if inside.all():                     # the common case, in one pass less
        return inside
    return inside | np.isnan(q).all(axis=-1)


def payload_problem(rows: np.ndarray) -> str | None:
    """Why payload rows (mass kg, CoG xyz m; NaN rows = leave) are unacceptable, or None."""
    rows = np.asarray(rows, dtype=float)
    finite = rows[np.isfinite(rows).all(axis=-1)]
    if (finite[:, 0] < 0).any() or (finite[:, 0] > MAX_PAYLOAD_KG).any():
        return f"payload mass outside 0..{MAX_PAYLOAD_KG:g} kg"
    if (np.linalg.norm(finite[:, 1:4], axis=-1) > MAX_COG_OFFSET_M).any():
        return f"payload CoG more than {MAX_COG_OFFSET_M:g} m from the flange"
    return None


def wrench_problem(rows: np.ndarray) -> str | None:
    rows = np.asarray(rows, dtype=float)
    if (np.linalg.norm(rows[:, :3], axis=-1) > MAX_FORCE_N).any():
        return f"external force above {MAX_FORCE_N:g} N"
    if (np.linalg.norm(rows[:, 3:6], axis=-1) > MAX_TORQUE_NM).any():
        return f"external torque above {MAX_TORQUE_NM:g} Nm"
    return None


def joint_torque_problem(tau: np.ndarray) -> str | None:
    """Why commanded joint torques (K, 6) are unacceptable (beyond the UR5's motor limits, which the
    PID saturates at), or None."""
    over = np.abs(np.asarray(tau, dtype=float)) > TORQUE_LIMIT_NM * (1 + 1e-9)
    if over.any():
        return f"joint torque beyond the motor limits {TORQUE_LIMIT_NM.tolist()} Nm on joints {(np.flatnonzero(over.any(axis=0)) + 1).tolist()}"
    return None
