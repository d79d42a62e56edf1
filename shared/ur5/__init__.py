"""The UR5 (CB3) as the project models it: published parameters, a DH reference model, the MJCF."""
from shared.ur5.params import (
    ALPHA_RAD, A_M, D_M, GRAVITY_MPS2, JOINT_NAMES, LINK_COM_M, LINK_INERTIA_DIAG, LINK_MASS_KG,
    N_JOINTS, Q_UPRIGHT, TORQUE_LIMIT_NM, VELOCITY_LIMIT_RADPS, JOINT_LIMIT_RAD,
)

__all__ = [
    "ALPHA_RAD", "A_M", "D_M", "GRAVITY_MPS2", "JOINT_NAMES", "LINK_COM_M", "LINK_INERTIA_DIAG",
    "LINK_MASS_KG", "N_JOINTS", "Q_UPRIGHT", "TORQUE_LIMIT_NM", "VELOCITY_LIMIT_RADPS", "JOINT_LIMIT_RAD",
]
