"""Flange geometry that the friction experiment and the sensitivity map share: the passive friction
floor of a push and the postures of the Fig. 5 map."""
from __future__ import annotations

import numpy as np

from shared.ur5 import dh
from shared.workspace import Q_BOUNDS_RAD, q3_bounds

FIG5_WRIST = (1.0, -1.5, 0.3, 0.2)   # q1, q4, q5, q6 of the map (q1 does not matter for a vertical force)


def passive_floor(q, direction, stiction_nm) -> np.ndarray:
    """F_floor [N] per posture (N,): the push along `direction` at which the first joint breaks away
    with the motors holding the static torque (inf where no joint feels the push)."""
    q = np.atleast_2d(np.asarray(q, float))
    a = np.abs(np.einsum("nki,k->ni", dh.flange_jacobian(q), np.asarray(direction, float)))
    s = np.broadcast_to(np.asarray(stiction_nm, float), a.shape)
    # a joint the push does not load (J6 for a force at the flange origin) never breaks away
    return np.where(a > 0, s / np.where(a > 0, a, 1.0), np.inf).min(axis=1)


def map_grid(n):
    """The Fig. 5 map: q2 (n values over Table I), q3 (2n over its widest range) and the postures
    (n, 2n, 6) with the wrist at FIG5_WRIST."""
    q2 = np.linspace(Q_BOUNDS_RAD[1, 0], Q_BOUNDS_RAD[1, 1], n)
    lo, hi = q3_bounds(q2)
    q3 = np.linspace(lo.min(), hi.max(), 2 * n)
    g2, g3 = np.meshgrid(q2, q3, indexing="ij")
    q = np.zeros(g2.shape + (6,))
    q[..., 0], q[..., 3], q[..., 4], q[..., 5] = FIG5_WRIST
    q[..., 1], q[..., 2] = g2, g3
    return q2, q3, q
