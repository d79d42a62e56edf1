"""Published UR5 (CB3) parameters: Universal Robots' DH table and the ROS 2 description's masses.

Every number here comes from ../shared/ur5.md; nothing else in the project writes them again.
"""
import numpy as np

N_JOINTS = 6
JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")

# Standard DH, UR conventions: q = 0 is stretched out horizontally.
D_M = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
A_M = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
ALPHA_RAD = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])

# Link i's mass and centre of mass in DH frame i.
LINK_MASS_KG = np.array([3.7, 8.393, 2.33, 1.219, 1.219, 0.1879])
LINK_COM_M = np.array([
    [0.0, -0.02561, 0.00193],
    [0.2125, 0.0, 0.11336],
    [0.15, 0.0, 0.0265],
    [0.0, -0.0018, 0.01634],
    [0.0, 0.0018, 0.01634],
    [0.0, 0.0, -0.001159],
])
# Cylinder-approximation diagonal inertia (ixx = iyy, izz) in kg m^2; no effect on static torque.
LINK_INERTIA_DIAG = np.array([
    [0.014972, 0.014972, 0.010406],
    [0.133886, 0.133886, 0.015107],
    [0.031217, 0.031217, 0.004095],
    [0.0020139, 0.0020139, 0.0021942],
    [0.0018310, 0.0018310, 0.0021942],
    [8.06e-5, 8.06e-5, 1.321e-4],
])

TORQUE_LIMIT_NM = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
# The CoG of a payload nobody specified, in the flange frame [m]: 5 cm out along the tool axis.
DEFAULT_PAYLOAD_COG_M = (0.0, 0.0, 0.05)
VELOCITY_LIMIT_RADPS = np.full(N_JOINTS, np.pi)
JOINT_LIMIT_RAD = np.full(N_JOINTS, 2 * np.pi)  # symmetric: -limit .. +limit
GRAVITY_MPS2 = 9.81

Q_UPRIGHT = np.array([0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])
