"""Our own MJCF of the UR5, generated from the published DH table (no downloads).

Each body ``a{k}_link{i}`` has its origin at DH frame i-1 turned by q_i (the joint is its local z
axis); its child sits at (a_i, 0, d_i) turned by Rx(alpha_i), so child frames are the DH frames and
UR's joint conventions hold: q = 0 stretched out, (0, -pi/2, 0, -pi/2, 0, 0) upright. A payload body
``a{k}_payload`` sits at the flange (DH frame 6) with settable mass and CoG. K arms share one model
(one mj_step for all). Contacts are off and geoms are visual, so the arms do not interact; by default
they all stand at the same base position: an arm's floating-point arithmetic is then the same in every
slot of every model (with bases apart, world coordinates round differently: torques differed by
1e-14 Nm between slot 0 and slot 6, measured), so a posture's trajectory does not depend on which arm
of which simulator ran it. A display may spread them out (``arm_spacing_m``, the recorder does).
"""
from dataclasses import dataclass

import numpy as np

from shared.ur5.params import (
    A_M, ALPHA_RAD, DEFAULT_PAYLOAD_COG_M, D_M, GRAVITY_MPS2, JOINT_LIMIT_RAD, LINK_COM_M, LINK_INERTIA_DIAG,
    LINK_MASS_KG, N_JOINTS, TORQUE_LIMIT_NM,
)

ARM_SPACING_M = 0.0          # the physics: every arm at the same base (see the module docstring)
DISPLAY_ARM_SPACING_M = 1.5  # the recorder's 3D view: arms side by side along y
BASE_MASS_KG = 4.0
LINK_RADIUS_M = (0.06, 0.054, 0.04, 0.035, 0.035, 0.03)
# Payload inertia: a solid sphere of this radius (no effect on static torque).
PAYLOAD_RADIUS_M = 0.04


class Attachment:
    """Something mounted on the arm that nobody modelled (a hose package, a shield, a cable).

    Scenarios live in services/sim/attachments.py; the defaults add nothing. ``prefix`` is the arm's name
    prefix (``a{k}_``): every name an attachment creates must start with it."""
    name = "none"

    def frame_xml(self, prefix: str) -> dict:
        """MJCF inside DH frame i's body (rigid with link i), keyed by i = 1..6."""
        return {}

    def world_xml(self, prefix: str, base_pos) -> str:
        """MJCF in the worldbody (fixed anchors); base_pos is the arm's base position (x, y, z)."""
        return ""

    def model_xml(self, prefix: str) -> str:
        """Top-level MJCF sections (e.g. <tendon>, <equality>) for this arm."""
        return ""

    def joint_forces(self, model, data, prefix: str):
        """Extra joint torques (6,) at the current kinematics (e.g. a nonlinear spring), or None.

        Called after the positions are computed, each physics step; added to qfrc_applied."""
        return None


NO_ATTACHMENT = Attachment()


@dataclass(frozen=True)
class JointSettings:
    """Joint mechanics in MuJoCo's terms, one value or one per joint. Armature models the geared
    rotor's reflected inertia (see ur5.md); the simulator models friction itself and leaves MuJoCo's
    damping and frictionloss at 0."""
    damping_nms_per_rad: float | tuple = 0.0
    armature_kgm2: float | tuple = 0.1
    frictionloss_nm: float | tuple = 0.0

    def of(self, name: str, joint: int) -> float:
        return float(np.broadcast_to(np.asarray(getattr(self, name), float), (N_JOINTS,))[joint])


def arm_prefix(k: int) -> str:
    return f"a{k}_"


def payload_inertia_kgm2(mass_kg: float) -> float:
    """Diagonal inertia of the payload, a solid sphere of PAYLOAD_RADIUS_M (no effect on static torque)."""
    return max(float(mass_kg), 1e-9) * 0.4 * PAYLOAD_RADIUS_M ** 2


def set_payload(model, body: int, row) -> None:
    """Set a payload body's mass [kg] and CoG [m] (row: mass, x, y, z in the flange frame) in a model."""
    model.body_mass[body] = float(row[0])
    model.body_ipos[body] = row[1:4]
    model.body_inertia[body] = payload_inertia_kgm2(row[0])


def _quat_rx(alpha):
    return (np.cos(alpha / 2), np.sin(alpha / 2), 0.0, 0.0)


def _fmt(v):
    return " ".join(f"{x:.10g}" for x in np.ravel(v))


def _rx(alpha):
    c, s = np.cos(alpha), np.sin(alpha)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def base_position(k: int, arm_spacing_m: float = ARM_SPACING_M) -> tuple:
    return (0.0, k * arm_spacing_m, 0.0)


def _arm_xml(k: int, joints: JointSettings, payload_kg: float, payload_cog_m, attachment: Attachment,
             arm_spacing_m: float) -> tuple[str, str]:
    p = arm_prefix(k)
    extras = attachment.frame_xml(p)
    body = [f'<body name="{p}base" pos="0 {k * arm_spacing_m:.6g} 0">',
            f'<inertial pos="0 0 0.03" mass="{BASE_MASS_KG}" diaginertia="0.0072 0.0072 0.0072"/>',
            '<geom type="cylinder" size="0.075 0.045" pos="0 0 0.045" rgba="0.3 0.3 0.35 1"/>']
    closing = ["</body>"]
    for i in range(N_JOINTS):
        rot = _rx(ALPHA_RAD[i])
        child = np.array([A_M[i], 0.0, D_M[i]])
        com = child + rot @ LINK_COM_M[i]  # CoM given in DH frame i = child frame
        r = LINK_RADIUS_M[i]
        body.append(f'<body name="{p}link{i + 1}" pos="0 0 0">')
        body.append(
            f'<joint name="{p}joint{i + 1}" axis="0 0 1" range="{-JOINT_LIMIT_RAD[i]:.10g} {JOINT_LIMIT_RAD[i]:.10g}"'
            f' damping="{joints.of("damping_nms_per_rad", i):g}" armature="{joints.of("armature_kgm2", i):g}"'
            f' frictionloss="{joints.of("frictionloss_nm", i):g}"/>')
        body.append(f'<inertial pos="{_fmt(com)}" quat="{_fmt(_quat_rx(ALPHA_RAD[i]))}" '
                    f'mass="{LINK_MASS_KG[i]:.10g}" diaginertia="{_fmt(LINK_INERTIA_DIAG[i])}"/>')
        # Visual: a shaft along the joint axis and a capsule to the next frame.
        body.append(f'<geom type="cylinder" size="{r:.3g} {r:.3g}" rgba="0.55 0.65 0.8 1"/>')
        if np.linalg.norm(child) > 1e-9:
            body.append(f'<geom type="capsule" fromto="0 0 0 {_fmt(child)}" size="{0.8 * r:.3g}" rgba="0.75 0.78 0.82 1"/>')
        body.append(f'<body name="{p}frame{i + 1}" pos="{_fmt(child)}" quat="{_fmt(_quat_rx(ALPHA_RAD[i]))}">')
        if extras.get(i + 1):
            body.append(extras[i + 1])
        closing = ["</body>", "</body>"] + closing
    cog = np.asarray(payload_cog_m, dtype=float)
    body.append(f'<site name="{p}flange" size="0.01"/>')
    inertia = payload_inertia_kgm2(payload_kg)
    body.append(f'<body name="{p}payload"><inertial pos="{_fmt(cog)}" mass="{payload_kg:.10g}" '
                f'diaginertia="{inertia:.6g} {inertia:.6g} {inertia:.6g}"/>'
                f'<geom type="sphere" size="{PAYLOAD_RADIUS_M}" pos="{_fmt(cog)}" rgba="0.9 0.5 0.1 0.8"/></body>')
    actuators = "\n".join(
        f'<motor name="{p}motor{i + 1}" joint="{p}joint{i + 1}" ctrllimited="true" '
        f'ctrlrange="{-TORQUE_LIMIT_NM[i]:g} {TORQUE_LIMIT_NM[i]:g}"/>' for i in range(N_JOINTS))
    return "\n".join(body + closing), actuators


def build_mjcf(arms: int = 1, timestep_s: float = 0.002, joints: JointSettings = JointSettings(),
               payload_kg: float = 0.0, payload_cog_m=DEFAULT_PAYLOAD_COG_M, attachment: Attachment = NO_ATTACHMENT,
               arm_spacing_m: float = ARM_SPACING_M) -> str:
    """MJCF text of K UR5 arms, each carrying the same attachment (none by default)."""
    if arms < 1:
        raise ValueError(f"arms must be >= 1, got {arms}")
    bodies, acts = zip(*(_arm_xml(k, joints, payload_kg, payload_cog_m, attachment, arm_spacing_m) for k in range(arms)))
    extra_worldbody = "\n".join(attachment.world_xml(arm_prefix(k), base_position(k, arm_spacing_m)) for k in range(arms))
    extra_model = "\n".join(attachment.model_xml(arm_prefix(k)) for k in range(arms))
    return f"""<mujoco model="ur5_x{arms}">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{timestep_s:.10g}" gravity="0 0 {-GRAVITY_MPS2}" integrator="implicitfast">
    <flag contact="disable"/>
  </option>
  <default><geom contype="0" conaffinity="0" group="1"/></default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="{2 + arms * arm_spacing_m} {2 + arms * arm_spacing_m} 0.01" rgba="0.9 0.9 0.9 1" group="0"/>
{chr(10).join(bodies)}
{extra_worldbody}
  </worldbody>
  <actuator>
{chr(10).join(acts)}
  </actuator>
{extra_model}
</mujoco>
"""
