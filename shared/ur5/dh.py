"""An independent numpy model of the UR5 straight from the DH table (no MuJoCo).

Used as the reference the MuJoCo model is tested against, and as the *nominal analytic model* an
industrial controller computes (learning baseline (a)). The static torque is the gradient of the
potential energy U(q) = sum_i m_i g z_ci(q); it is linear in the inertial parameters
theta = (m_i, m_i c_ix, m_i c_iy, m_i c_iz) of every body, which gives the gravity regressor Y(q).
"""
import numpy as np

from shared.ur5 import params
from shared.ur5.params import (
    A_M, ALPHA_RAD, D_M, GRAVITY_MPS2, LINK_COM_M, LINK_INERTIA_DIAG, LINK_MASS_KG, N_JOINTS,
)

# Default payload CoG: on the flange axis, 5 cm out (matches the measured facts in ur5.md).
DEFAULT_PAYLOAD_COG_M = np.array(params.DEFAULT_PAYLOAD_COG_M)


def forward_frames(q):
    """Homogeneous transforms of DH frames 0..6 for postures q (..., 6) -> (..., 7, 4, 4)."""
    q = np.asarray(q, dtype=float)
    batch = q.shape[:-1]
    ct, st = np.cos(q), np.sin(q)
    ca, sa = np.broadcast_to(np.cos(ALPHA_RAD), q.shape), np.broadcast_to(np.sin(ALPHA_RAD), q.shape)
    zero, one = np.zeros(q.shape), np.ones(q.shape)
    # all six DH transforms at once: A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)
    a = np.stack([ct, -st * ca, st * sa, A_M * ct,
                  st, ct * ca, -ct * sa, A_M * st,
                  zero, sa, ca, np.broadcast_to(D_M, q.shape),
                  zero, zero, zero, one], axis=-1).reshape(batch + (N_JOINTS, 4, 4))
    frames = np.empty(batch + (N_JOINTS + 1, 4, 4))
    frames[..., 0, :, :] = np.eye(4)
    for i in range(N_JOINTS):
        frames[..., i + 1, :, :] = frames[..., i, :, :] @ a[..., i, :, :]
    return frames


def flange_position(q):
    """Flange (DH frame 6) origin in the base frame, (..., 3) metres."""
    return forward_frames(q)[..., N_JOINTS, :3, 3]


def _cross(a, b):
    """a x b over the last axis (3): numpy's cross is slow for small arrays."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def flange_jacobian(q, frames=None):
    """Translational Jacobian of the flange origin, (..., 3, 6) [m/rad]: joint i turns about the z
    axis of DH frame i-1, so its column is z_(i-1) x (p_flange - p_(i-1)). ``frames``: forward_frames(q)
    when the caller has them."""
    f = forward_frames(q) if frames is None else frames
    z, p = f[..., :N_JOINTS, :3, 2], f[..., :N_JOINTS, :3, 3]
    return np.swapaxes(_cross(z, f[..., N_JOINTS:, :3, 3] - p), -1, -2)


_LOWER = np.tril(np.ones((N_JOINTS, N_JOINTS)))   # [link i, joint j]: joint j moves link i (j <= i)


def mass_matrix(q, armature_kgm2=0.0, frames=None):
    """Joint-space inertia matrix M(q) (..., 6, 6) [kg m^2] of the links (masses, CoMs and the
    diagonal inertias of shared.ur5.params, principal axes along each link's DH frame), no payload,
    plus the reflected rotor inertia ``armature_kgm2`` (6,) on the diagonal:
    M = sum_i m_i Jv_i^T Jv_i + Jw_i^T R_i I_i R_i^T Jw_i, Jv_i / Jw_i the Jacobians of link i's CoM
    (column j: z_j x (c_i - p_j) and z_j, for the joints j that move link i)."""
    f = forward_frames(q) if frames is None else frames
    z, p = f[..., :N_JOINTS, :3, 2], f[..., :N_JOINTS, :3, 3]          # (..., joint j, 3)
    rot = f[..., 1:, :3, :3]                                            # (..., link i, 3, 3)
    com = np.einsum("...iab,ib->...ia", rot, LINK_COM_M) + f[..., 1:, :3, 3]
    jv = _cross(z[..., None, :, :], com[..., :, None, :] - p[..., None, :, :]) * _LOWER[..., None]  # (..., i, j, 3)
    m = np.einsum("...ija,...ila,i->...jl", jv, jv, LINK_MASS_KG)
    inertia = np.einsum("...iab,ib,...icb->...iac", rot, LINK_INERTIA_DIAG, rot)            # R I R^T per link
    zaz = np.einsum("...ja,...iab,...lb->...ijl", z, inertia, z)                             # z_j^T A_i z_l
    m += np.einsum("...ijl,ij,il->...jl", zaz, _LOWER, _LOWER)
    return m + np.diag(np.broadcast_to(np.asarray(armature_kgm2, float), (N_JOINTS,)))


def nominal_parameters(payload_kg=0.0, payload_cog_m=DEFAULT_PAYLOAD_COG_M):
    """Raw inertial parameters theta (24,) = per link (m, m cx, m cy, m cz), payload lumped into link 6."""
    theta = np.empty((N_JOINTS, 4))
    theta[:, 0] = LINK_MASS_KG
    theta[:, 1:] = LINK_MASS_KG[:, None] * LINK_COM_M
    theta[5, 0] += payload_kg
    theta[5, 1:] += payload_kg * np.asarray(payload_cog_m, dtype=float)
    return theta.reshape(-1)


def gravity_regressor(q, frames=None):
    """Y(q) with static torque tau = Y(q) @ theta, shape (..., 6, 24). ``frames``: forward_frames(q)
    when the caller has them.

    For body i (rigidly in frame i) and joint j <= i (axis z_{j-1} through o_{j-1}):
    dU/dq_j = g e_z . (z_{j-1} x (m_i o_i + R_i (m_i c_i) - m_i o_{j-1})), linear in (m_i, m_i c_i).
    All pairs (j, i) in one pass: the control loops evaluate it every tick.
    """
    f = forward_frames(q) if frames is None else frames
    batch = f.shape[:-3]
    z, p = f[..., :N_JOINTS, :3, 2], f[..., :N_JOINTS, :3, 3]                 # (..., joint j, 3)
    rot, origin = f[..., 1:, :3, :3], f[..., 1:, :3, 3]                        # (..., body i, ...)

    def vertical(axis, v):    # e_z . (axis x v)
        return axis[..., 0] * v[..., 1] - axis[..., 1] * v[..., 0]

    y = np.empty(batch + (N_JOINTS, N_JOINTS, 4))
    # coefficient of m_i: g e_z . (z_j x (o_i - o_j)); of m_i c_ik: g e_z . (z_j x R_i e_k)
    y[..., 0] = vertical(z[..., :, None, :], origin[..., None, :, :] - p[..., :, None, :])
    columns = np.swapaxes(rot, -1, -2)                                         # (..., i, k, 3)
    y[..., 1:] = vertical(z[..., :, None, None, :], columns[..., None, :, :, :])
    y *= GRAVITY_MPS2 * _LOWER.T[..., None]                                    # joint j moves body i >= j only
    return y.reshape(batch + (N_JOINTS, N_JOINTS * 4))


def static_torque(q, payload_kg=0.0, payload_cog_m=DEFAULT_PAYLOAD_COG_M, frames=None):
    """Joint torque that holds posture q still against gravity, (..., 6) Nm.

    payload_kg may be a scalar or broadcast against q's batch shape; payload_cog_m is in the flange
    frame. ``frames``: forward_frames(q) when the caller has them.
    """
    q = np.asarray(q, dtype=float)
    y = gravity_regressor(q, frames)
    links = nominal_parameters(0.0).reshape(N_JOINTS, 4)
    tau = y @ links.reshape(-1)
    payload_kg = np.asarray(payload_kg, dtype=float)
    cog = np.broadcast_to(np.asarray(payload_cog_m, dtype=float), q.shape[:-1] + (3,))
    payload_theta = np.concatenate([np.ones(q.shape[:-1] + (1,)), cog], axis=-1)  # per unit mass
    tau_payload = np.einsum("...jk,...k->...j", y[..., 20:24], payload_theta)
    return tau + payload_kg[..., None] * tau_payload
