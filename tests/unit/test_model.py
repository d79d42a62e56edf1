"""Our MJCF against the DH table, straight from ../shared/ur5.md, with independent numpy code."""
import mujoco
import numpy as np
import pytest

from services.sim.core import SimConfig, Simulator
from shared.ur5 import dh
from shared.ur5.mjcf import build_mjcf
from shared.ur5.params import LINK_MASS_KG, TORQUE_LIMIT_NM


def _potential_gradient(q, payload_kg, cog):
    """Central differences of U(q) = sum m g z_com: independent of the regressor's algebra."""
    def potential(qq):
        frames = dh.forward_frames(qq)
        u = 0.0
        coms = list(zip(LINK_MASS_KG, dh.LINK_COM_M)) + [(payload_kg, np.asarray(cog))]
        for i, (m, c) in enumerate(coms):
            f = frames[min(i, 5) + 1]
            u += m * 9.81 * (f[:3, :3] @ c + f[:3, 3])[2]
        return u
    h = 1e-6
    return np.array([(potential(q + h * e) - potential(q - h * e)) / (2 * h) for e in np.eye(6)])


@pytest.mark.parametrize("payload_kg, cog", [(0.0, (0, 0, 0.05)), (3.0, (0, 0, 0.05)), (5.0, (0.03, -0.02, 0.08))])
def test_static_torque_matches_dh_over_random_postures(payload_kg, cog):
    sim = Simulator(SimConfig(payload_kg=payload_kg, payload_cog_m=cog))
    rng = np.random.default_rng(42)
    q = rng.uniform(-np.pi, np.pi, (50, 6))
    pay = np.tile([payload_kg, *cog], (50, 1))
    tau = sim.static_torque(q, pay)
    np.testing.assert_allclose(tau, dh.static_torque(q, payload_kg, cog), atol=1e-6)
    for n in range(5):
        np.testing.assert_allclose(tau[n], _potential_gradient(q[n], payload_kg, cog), atol=1e-5)


def test_published_facts_hold():
    # ur5.md: arm horizontal (q = 0) with 5 kg at 5 cm: -93.9 Nm shoulder, -34.9 Nm elbow.
    tau = dh.static_torque(np.zeros(6), 5.0)
    np.testing.assert_allclose(tau[1:3], [-93.9, -34.9], atol=0.05)
    # Joints 1 and 6 carry no gravity torque with the CoG on the flange axis.
    q = np.random.default_rng(1).uniform(-3, 3, (200, 6))
    t = dh.static_torque(q, 5.0)
    assert np.abs(t[:, [0, 5]]).max() < 1e-9
    # Largest |tau_g| at 0 kg over random postures: 55.1 / 17.1 / 1.5 / 0.3 Nm on joints 2-5.
    t0 = np.abs(dh.static_torque(np.random.default_rng(2).uniform(-np.pi, np.pi, (20000, 6)))).max(0)
    np.testing.assert_allclose(t0[1:5], [55.1, 17.1, 1.5, 0.3], atol=0.1)


def test_ur_joint_conventions():
    # q = 0: stretched out horizontally along -x (a2 + a3 = -0.81725 m), flange at shoulder height minus d5.
    p0 = dh.flange_position(np.zeros(6))
    np.testing.assert_allclose(p0, [-0.81725, -0.19145, 0.089159 - 0.09465], atol=1e-9)
    # Upright: the flange straight above the base at d1 + a2 + a3 + d5 height.
    pu = dh.flange_position(np.array([0, -np.pi / 2, 0, -np.pi / 2, 0, 0]))
    np.testing.assert_allclose(pu[2], 0.089159 + 0.81725 + 0.09465, atol=1e-9)
    # MuJoCo's flange site agrees with DH forward kinematics.
    m = mujoco.MjModel.from_xml_string(build_mjcf(1))
    d = mujoco.MjData(m)
    for q in np.random.default_rng(3).uniform(-3, 3, (10, 6)):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.site("a0_flange").xpos, dh.flange_position(q), atol=1e-9)


def test_model_settings():
    m = mujoco.MjModel.from_xml_string(build_mjcf(2))
    assert m.nu == 12 and m.nq == 12
    np.testing.assert_allclose(m.actuator_ctrlrange[:6, 1], TORQUE_LIMIT_NM)
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    np.testing.assert_allclose(m.dof_armature, 0.1)


def test_gravity_regressor_is_linear_in_parameters():
    q = np.random.default_rng(4).uniform(-3, 3, (30, 6))
    y = dh.gravity_regressor(q)
    np.testing.assert_allclose(y @ dh.nominal_parameters(2.0), dh.static_torque(q, 2.0), atol=1e-10)
    # ur5.md: the six links' gravity regressor has rank 10.
    stacked = y[..., :24].reshape(-1, 24)
    assert np.linalg.matrix_rank(stacked, tol=1e-8) == 10


def _pairwise_regressor(q):
    """Y(q) term by term, one joint-body pair at a time (the derivation in dh.gravity_regressor)."""
    f = dh.forward_frames(q)
    y = np.zeros((6, 6, 4))
    for j in range(6):
        z, o_j = f[j, :3, 2], f[j, :3, 3]
        for i in range(j, 6):
            y[j, i, 0] = dh.GRAVITY_MPS2 * np.cross(z, f[i + 1, :3, 3] - o_j)[2]
            for k in range(3):
                y[j, i, 1 + k] = dh.GRAVITY_MPS2 * np.cross(z, f[i + 1, :3, k])[2]
    return y.reshape(6, 24)


@pytest.mark.parametrize("payload_kg, cog", [(0.0, (0.0, 0.0, 0.05)), (3.5, (0.08, -0.05, 0.1))])
def test_the_vectorised_regressor_is_the_pairwise_one(payload_kg, cog):
    q = np.random.default_rng(9).uniform(-3, 3, (40, 6))
    y = dh.gravity_regressor(q)
    for row, yq in zip(q, y):
        np.testing.assert_allclose(yq, _pairwise_regressor(row), rtol=0, atol=1e-12)
    tau = dh.static_torque(q, payload_kg, cog)
    np.testing.assert_array_equal(dh.static_torque(q, payload_kg, cog, dh.forward_frames(q)), tau)
    np.testing.assert_allclose(dh.static_torque(q[0], payload_kg, cog), tau[0], rtol=0, atol=1e-12)
