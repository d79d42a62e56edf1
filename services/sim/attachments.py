"""Unmodelled attachments: named simulator scenarios (SimConfig.scenario / --scenario).

Each scenario is an ``shared.ur5.mjcf.Attachment`` subclass registered in SCENARIOS by name; the
simulator mounts it on every arm. The learned model sees its effect in the data; the nominal
analytic model (shared/ur5/dh.py) knows nothing of it.

Scenarios (all without contacts; forces bounded; numbers in docs/attachments_results.md):

``hose``    a dress pack / hose package: point masses along the upper arm (0.8 kg), the forearm
            (0.6 kg) and at wrist 1 (0.3 kg), each 8 cm off the link axis, plus the hose's
            elasticity: a tension-only nonlinear spring between a site on the upper arm and a site on
            the wrist-2 body, force  F = min(k1 s + k3 s^3, F_max)  of the stretch s = max(L - L0, 0),
            k1 = 40 N/m, k3 = 600 N/m^3, L0 = 0.30 m, F_max = 60 N; mapped to joint torques with the
            site Jacobians:  tau = -F dL/dq = F (J_A - J_B)^T u,  u = (p_B - p_A) / L.
``shield``  a protective shield: a 1.5 kg rigid plate whose centre of mass is 12 cm off the forearm
            axis (DH frame 3: 0.2 m from the wrist towards the elbow, 0.12 m along y).
``cable``   a stiff supply cable from a world anchor near the base to the flange, slack-aware linear
            spring: F = min(k max(L - L0, 0), F_max), k = 60 N/m, L0 = 0.3 m, F_max = 45 N, anchor
            0.3 m behind the base (-x) on the floor.

``physics`` helpers (``spring_torque``, ``site_positions``) are used by the tests to check the forces
independently of the simulator (finite differences of the spring potential through shared/ur5/dh).
"""
import mujoco
import numpy as np

from shared.ur5.mjcf import NO_ATTACHMENT, Attachment

SCENARIOS: dict[str, type[Attachment]] = {}


def register(cls: type[Attachment]) -> type[Attachment]:
    SCENARIOS[cls.name] = cls
    return cls


def attachment_for(name: str) -> Attachment:
    """The attachment of a scenario name ("" or "none": nothing attached)."""
    if name in ("", "none"):
        return NO_ATTACHMENT
    try:
        return SCENARIOS[name]()
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {sorted(SCENARIOS)}") from None


def _point_mass(name: str, pos, mass: float, radius: float = 0.03, rgba: str = "0.2 0.2 0.2 1") -> str:
    inertia = 0.4 * mass * radius ** 2
    p = " ".join(f"{x:.6g}" for x in pos)
    return (f'<body name="{name}" pos="{p}"><inertial pos="0 0 0" mass="{mass:.6g}" '
            f'diaginertia="{inertia:.6g} {inertia:.6g} {inertia:.6g}"/>'
            f'<geom type="sphere" size="{radius:.3g}" rgba="{rgba}"/></body>')


class _SiteCache:
    """Site ids and the arm's dof columns per (model, prefix), looked up once."""

    def __init__(self):
        self._cache = {}

    def get(self, model, prefix: str, sites: tuple[str, ...]):
        key = (id(model), prefix)
        hit = self._cache.get(key)
        if hit is None or hit[0] is not model:
            ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, prefix + s) for s in sites]
            if min(ids) < 0:
                raise KeyError(f"sites {sites} of {prefix!r} missing from the model")
            j1 = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, prefix + "joint1")
            dof0 = int(model.jnt_dofadr[j1])
            hit = (model, ids, slice(dof0, dof0 + 6), np.zeros((3, model.nv)), np.zeros((3, model.nv)))
            self._cache[key] = hit
        return hit[1:]


def spring_joint_torque(model, data, site_a: int, site_b: int, dofs: slice, force_of_length, jac_a, jac_b):
    """Joint torques (6,) of a spring between two sites pulling them together with force F(L) >= 0.

    tau = -F dL/dq = F (J_A - J_B)^T u with u = (p_B - p_A) / L (translational site Jacobians)."""
    pa, pb = data.site_xpos[site_a], data.site_xpos[site_b]
    d = pb - pa
    length = float(np.linalg.norm(d))
    f = float(force_of_length(length))
    if f == 0.0 or length < 1e-9:
        return np.zeros(6)
    u = d / length
    mujoco.mj_jacSite(model, data, jac_a, None, site_a)
    mujoco.mj_jacSite(model, data, jac_b, None, site_b)
    return f * ((jac_a[:, dofs] - jac_b[:, dofs]).T @ u)


@register
class Hose(Attachment):
    """Hose package: masses on links 2-4 and a tension-only cubic spring upper arm -> wrist."""
    name = "hose"
    # (DH frame, position in that frame [m], mass [kg]). Frame 2 sits at the elbow, the upper arm runs
    # along +x (to x = 0.425); frame 3 at wrist 1, the forearm along +x (to x = 0.392); frame 4 at wrist 2.
    MASSES = ((2, (0.21, 0.0, 0.20), 0.8), (3, (0.20, 0.0, 0.10), 0.6), (4, (0.0, 0.08, 0.0), 0.3))
    SITE_A = (2, (0.30, 0.0, 0.20))     # on the upper arm, 0.125 m from the shoulder axis, off-axis
    SITE_B = (5, (0.0, 0.0, 0.0))       # wrist-2 centre (DH frame 5 origin)
    K1_N_PER_M, K3_N_PER_M3, L0_M, F_MAX_N = 40.0, 600.0, 0.30, 60.0

    def __init__(self):
        self._cache = _SiteCache()

    @classmethod
    def force(cls, length_m: float) -> float:
        s = max(length_m - cls.L0_M, 0.0)
        return min(cls.K1_N_PER_M * s + cls.K3_N_PER_M3 * s ** 3, cls.F_MAX_N)

    def frame_xml(self, prefix):
        out = {}
        for n, (frame, pos, mass) in enumerate(self.MASSES):
            out[frame] = out.get(frame, "") + _point_mass(f"{prefix}hose_mass{n}", pos, mass)
        for tag, (frame, pos) in (("a", self.SITE_A), ("b", self.SITE_B)):
            p = " ".join(f"{x:.6g}" for x in pos)
            out[frame] = out.get(frame, "") + f'<site name="{prefix}hose_{tag}" pos="{p}" size="0.015" rgba="0.1 0.1 0.1 1"/>'
        return out

    def joint_forces(self, model, data, prefix):
        (a, b), dofs, ja, jb = self._cache.get(model, prefix, ("hose_a", "hose_b"))
        return spring_joint_torque(model, data, a, b, dofs, self.force, ja, jb)


@register
class Shield(Attachment):
    """A protective shield: 1.5 kg rigid plate, CoM 12 cm off the forearm axis."""
    name = "shield"
    FRAME, POS_M, MASS_KG, SIZE_M = 3, (0.20, 0.12, 0.0), 1.5, (0.12, 0.005, 0.08)

    def frame_xml(self, prefix):
        p = " ".join(f"{x:.6g}" for x in self.POS_M)
        sx, sy, sz = self.SIZE_M
        m = self.MASS_KG
        ixx, iyy, izz = m / 3 * (sy ** 2 + sz ** 2), m / 3 * (sx ** 2 + sz ** 2), m / 3 * (sx ** 2 + sy ** 2)
        return {self.FRAME: f'<body name="{prefix}shield" pos="{p}"><inertial pos="0 0 0" mass="{m:g}" '
                            f'diaginertia="{ixx:.6g} {iyy:.6g} {izz:.6g}"/>'
                            f'<geom type="box" size="{sx} {sy} {sz}" rgba="0.9 0.8 0.1 0.7"/></body>'}


@register
class Cable(Attachment):
    """A stiff cable from a floor anchor behind the base to the flange (slack-aware linear spring)."""
    name = "cable"
    ANCHOR_OFFSET_M = (-0.3, 0.0, 0.0)   # from the arm's base position
    K_N_PER_M, L0_M, F_MAX_N = 60.0, 0.3, 45.0

    def __init__(self):
        self._cache = _SiteCache()

    @classmethod
    def force(cls, length_m: float) -> float:
        return min(cls.K_N_PER_M * max(length_m - cls.L0_M, 0.0), cls.F_MAX_N)

    def frame_xml(self, prefix):
        return {6: f'<site name="{prefix}cable_flange" size="0.012" rgba="0.1 0.1 0.1 1"/>'}

    def world_xml(self, prefix, base_pos):
        p = " ".join(f"{b + o:.6g}" for b, o in zip(base_pos, self.ANCHOR_OFFSET_M))
        return f'<site name="{prefix}cable_anchor" pos="{p}" size="0.02" rgba="0.1 0.1 0.1 1"/>'

    def joint_forces(self, model, data, prefix):
        # Site A = the world anchor (Jacobian zero), site B = the flange: tau = -F J_B^T u.
        (a, b), dofs, ja, jb = self._cache.get(model, prefix, ("cable_anchor", "cable_flange"))
        return spring_joint_torque(model, data, a, b, dofs, self.force, ja, jb)
