"""The paper's constrained workspace (Table I) and the posture generators that sample it.

Table I prints q2's and q3's bounds max-first; each printed pair is taken as an interval.
Psi(q2) = q2 - acos(sin(-q2) / 2); q3 lies in [-0.77 - Psi, 0.87 - Psi].
"""
import itertools

import numpy as np

Q_BOUNDS_RAD = np.array([
    [0.0, 6.28],
    [-2.3, -0.1],
    [np.nan, np.nan],  # depends on q2: see q3_bounds
    [-3.14, 0.7],
    [-1.4, 1.57],
    [-1.57, 3.14],
])
Q3_OFFSETS_RAD = (-0.77, 0.87)  # q3 in [offset - Psi(q2)] for these two offsets


def psi(q2):
    """Psi = q2 - acos(sin(-q2) / 2) from Table I."""
    q2 = np.asarray(q2, dtype=float)
    return q2 - np.arccos(np.sin(-q2) / 2.0)


def q3_bounds(q2):
    """(low, high) bounds of q3 for the given q2, each of q2's shape."""
    p = psi(q2)
    return Q3_OFFSETS_RAD[0] - p, Q3_OFFSETS_RAD[1] - p


def bounds_for(q2):
    """Per-posture (..., 6, 2) bounds, q3's filled in from q2."""
    q2 = np.asarray(q2, dtype=float)
    b = np.broadcast_to(Q_BOUNDS_RAD, q2.shape + (6, 2)).copy()
    b[..., 2, 0], b[..., 2, 1] = q3_bounds(q2)
    return b


def in_workspace(q, tol_rad=1e-9):
    """True where posture(s) q (..., 6) lie inside Table I (with a small tolerance)."""
    q = np.asarray(q, dtype=float)
    b = bounds_for(q[..., 1])
    return np.all((q >= b[..., 0] - tol_rad) & (q <= b[..., 1] + tol_rad), axis=-1)


def clamp_to_workspace(q):
    """The nearest posture inside Table I, joint by joint (q2 first, then q3 inside q2's interval)."""
    q = np.array(q, dtype=float)
    for j in (0, 1, 3, 4, 5):
        q[..., j] = np.clip(q[..., j], Q_BOUNDS_RAD[j, 0], Q_BOUNDS_RAD[j, 1])
    lo, hi = q3_bounds(q[..., 1])
    q[..., 2] = np.clip(q[..., 2], lo, hi)
    return q


def grid_postures(values_per_joint=5, seed=0):
    """The paper's grid: n random values per joint, all combinations (n^6 postures, (N, 6)).

    q3 is drawn anew, n values, inside its own interval for each q2 value. Row order is the
    Cartesian product in joint order, so row index = posture id is reproducible from (n, seed).
    """
    if values_per_joint < 1:
        raise ValueError(f"values_per_joint must be >= 1, got {values_per_joint}")
    rng = np.random.default_rng(seed)
    n = values_per_joint
    values = {j: np.sort(rng.uniform(Q_BOUNDS_RAD[j, 0], Q_BOUNDS_RAD[j, 1], n)) for j in (0, 1, 3, 4, 5)}
    lo, hi = q3_bounds(values[1])
    q3_per_q2 = np.sort(rng.uniform(lo[:, None], hi[:, None], (n, n)), axis=1)
    rows = []
    for i1, i2, i3, i4, i5, i6 in itertools.product(range(n), repeat=6):
        rows.append((values[0][i1], values[1][i2], q3_per_q2[i2, i3], values[3][i4], values[4][i5], values[5][i6]))
    return np.array(rows)


def uniform_postures(count, seed=0):
    """count postures drawn uniformly inside Table I (q3 uniform inside its q2-dependent interval)."""
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    rng = np.random.default_rng(seed)
    q = np.empty((count, 6))
    for j in (0, 1, 3, 4, 5):
        q[:, j] = rng.uniform(Q_BOUNDS_RAD[j, 0], Q_BOUNDS_RAD[j, 1], count)
    lo, hi = q3_bounds(q[:, 1])
    q[:, 2] = rng.uniform(lo, hi)
    return q
