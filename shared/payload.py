"""A payload's inertial parameters from joint torques at rest: the affine model, stacked least squares
with uncertainty, and the choice of well-conditioned postures. Pure numpy.

Shared by the model kinds that are affine in the payload (shared.models), the payload estimation
command (lab.payload_estimate) and the interaction service's online estimator.

The static joint torque of an arm carrying a payload of mass m [kg] with its centre of gravity c [m]
in the flange frame is affine in the payload's inertial parameters theta = (m, m c_x, m c_y, m c_z)
(the potential energy is linear in the mass and first moments of every body, shared.ur5.dh)::

    tau(q, theta) = a(q) + B(q) theta          a (6,) [Nm], B (6, 4) [Nm/kg, Nm/(kg m)]

At one posture B(q) has rank 3: gravity acts along one direction, and the first moment along it
(m c . R(q)^T e_z, R the flange orientation) moves no joint. Postures with other flange
orientations determine theta.

Estimate from P postures, each row's joints weighted by w_j = 1 / sigma_j (sigma_j [Nm]: the torque
error expected on joint j), with an optional prior theta_0 of standard deviations s (diagonal D)::

    J     = sum_p B_p^T W^2 B_p                                    (4, 4) information of the data
    theta = (J + D^-2)^-1 (sum_p B_p^T W^2 (tau_p - a_p) + D^-2 theta_0)
    chi2  = sum_p |W (tau_p - a_p - B_p theta)|^2,    dof = 6 P - 4
    Cov   = k (J + D^-2)^-1,   k = max(1, chi2 / dof)  (dof > 0; else k = 1)

k inflates the covariance when the residuals are larger than the sigmas say (model error, a hand
on the arm), never shrinks it. Without a prior, D^-2 = 0 and J must be invertible (P >= 2 postures
of different flange orientations). A weak prior (s of the order of the payload range) leaves the
observable directions to the data and fixes the unobservable one at theta_0: a single posture then
gives the nearest payload to theta_0 that explains its torques.

Mass and CoG: m = theta_0, c = theta_1:3 / m, with the covariance of c by the first-order
(delta) rule: dc/dtheta = [-c / m, I_3 / m] (3, 4).

Condition: the eigenvalue ratio of D J D (J in the units of the prior, or of ``THETA_SCALE``);
one posture gives about 1e16 (rank 3), well-chosen postures below 1e2.

D-optimal postures (``select_postures``): greedily the candidate that most increases
log det(J + eps I_s) (matrix determinant lemma: det(J + B^T W^2 B) = det(J) det(I_6 + W B J^-1 B^T W)),
then exchange passes (swap a chosen posture for a candidate while log det grows).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The kinds whose torque is affine in theta with a(q), B(q) available (shared.models.inertial_terms).
INERTIAL_TERM_KINDS = ("inertial_affine", "inertial_identification", "nominal")
# Units of theta used to compare its directions: 1 kg and 0.1 kg m (a 1 kg payload 10 cm out).
THETA_SCALE = np.array([1.0, 0.1, 0.1, 0.1])
# Below this mass [kg] the CoG is not defined by the estimate (c = m c / m): it is reported as NaN.
MIN_MASS_FOR_COG_KG = 1e-6


def theta_from_rows(rows) -> np.ndarray:
    """(N, 4) payload rows (mass kg, CoG xyz m) -> theta (N, 4) = (m, m c)."""
    r = np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    return np.column_stack([r[:, 0], r[:, :1] * r[:, 1:4]])


def rows_from_theta(theta, default_cog_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """theta (N, 4) -> rows (N, 4) (mass, CoG); the CoG is default_cog_m where |m| < MIN_MASS_FOR_COG_KG
    (then m c is ~0 too, and a + B theta does not depend on which CoG is named)."""
    t = np.asarray(theta, dtype=np.float64).reshape(-1, 4)
    m = t[:, 0]
    small = np.abs(m) < MIN_MASS_FOR_COG_KG
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(small[:, None], np.asarray(default_cog_m, float)[None, :], t[:, 1:] / np.where(small, 1.0, m)[:, None])
    return np.column_stack([m, c])


def mass_cog_cov(theta, cov) -> tuple[float, np.ndarray, float, np.ndarray, np.ndarray]:
    """(mass, CoG (3,), mass std, CoG std (3,), CoG covariance (3, 3)) from theta (4,) and its
    covariance (4, 4) by the delta rule; CoG and its std NaN when |m| < MIN_MASS_FOR_COG_KG."""
    theta, cov = np.asarray(theta, float), np.asarray(cov, float)
    m = float(theta[0])
    m_std = float(np.sqrt(max(cov[0, 0], 0.0)))
    if abs(m) < MIN_MASS_FOR_COG_KG:
        nan = np.full(3, np.nan)
        return m, nan, m_std, nan, np.full((3, 3), np.nan)
    c = theta[1:] / m
    g = np.column_stack([-c / m, np.eye(3) / m])
    cc = g @ cov @ g.T
    return m, c, m_std, np.sqrt(np.clip(np.diag(cc), 0.0, None)), cc


@dataclass(frozen=True)
class PayloadEstimate:
    """One estimate of theta from P postures (see the module docstring)."""

    theta: np.ndarray        # (4,) (m [kg], m c [kg m])
    cov: np.ndarray          # (4, 4)
    residual_nm: np.ndarray  # (P, 6) tau - a - B theta
    chi2: float
    dof: int
    inflation: float         # k
    condition: float         # eigenvalue ratio of D J D (inf when J is singular)

    @property
    def postures(self) -> int:
        return int(self.residual_nm.shape[0])

    @property
    def mass_kg(self) -> float:
        return float(self.theta[0])

    def mass_cog(self):
        return mass_cog_cov(self.theta, self.cov)

    @property
    def row(self) -> np.ndarray:
        """(4,) payload row (mass kg, CoG xyz m) for a model's predict_torque."""
        return rows_from_theta(self.theta[None])[0]

    def to_json(self) -> dict:
        m, c, m_std, c_std, _ = self.mass_cog()

        def f(x):
            return [None if not np.isfinite(v) else float(v) for v in np.ravel(x)]
        return {"mass_kg": m, "cog_m": f(c), "mass_std_kg": m_std, "cog_std_m": f(c_std),
                "theta": f(self.theta), "theta_std": f(np.sqrt(np.clip(np.diag(self.cov), 0, None))),
                "postures": self.postures, "residual_rms_nm": f(np.sqrt(np.mean(self.residual_nm ** 2, axis=0))),
                "residual_max_nm": float(np.abs(self.residual_nm).max()) if self.residual_nm.size else 0.0,
                "chi2": float(self.chi2), "dof": int(self.dof), "inflation": float(self.inflation),
                "condition": float(self.condition) if np.isfinite(self.condition) else None}


def _weights(sigma_nm, n_joints: int) -> np.ndarray:
    if sigma_nm is None:
        return np.ones(n_joints)
    s = np.broadcast_to(np.asarray(sigma_nm, dtype=np.float64), (n_joints,))
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"sigma_nm must be finite and > 0, got {s}")
    return 1.0 / s


def condition_number(info, scale=THETA_SCALE) -> float:
    """Eigenvalue ratio of D J D for an information matrix J (4, 4), D = diag(scale)."""
    d = np.asarray(scale, float)
    ev = np.linalg.eigvalsh(d[:, None] * np.asarray(info, float) * d[None, :])
    return float(ev[-1] / ev[0]) if ev[0] > ev[-1] * 1e-16 else float("inf")


def estimate_theta(a, b, tau, sigma_nm=None, prior_theta=None, prior_std=None) -> PayloadEstimate:
    """Stacked least squares (module docstring) over P postures: a (P, 6), b (P, 6, 4), tau (P, 6).

    sigma_nm: per-joint torque error [Nm] (scalar or (6,); default 1). prior_theta (4,) with
    prior_std (4,) [kg, kg m]: the prior; without one J must be invertible (else ValueError)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, np.shape(a)[-1])
    p, n_j = a.shape
    b = np.asarray(b, dtype=np.float64).reshape(p, n_j, 4)
    tau = np.asarray(tau, dtype=np.float64).reshape(p, n_j)
    w2 = _weights(sigma_nm, n_j) ** 2
    info = np.einsum("pji,j,pjk->ik", b, w2, b)
    rhs = np.einsum("pji,j,pj->i", b, w2, tau - a)
    prior_info = np.zeros((4, 4))
    if prior_theta is not None:
        s = np.broadcast_to(np.asarray(prior_std, dtype=np.float64), (4,))
        if not np.all(s > 0):
            raise ValueError(f"prior_std must be > 0, got {s}")
        prior_info = np.diag(1.0 / s ** 2)
        rhs = rhs + prior_info @ np.asarray(prior_theta, dtype=np.float64).reshape(4)
    post = info + prior_info
    cond = condition_number(info, THETA_SCALE if prior_std is None else prior_std)
    if prior_theta is None and not np.isfinite(cond):
        raise ValueError("the postures do not determine the payload (their B(q) have rank < 4): "
                         "use postures with other flange orientations")
    theta = np.linalg.solve(post, rhs)
    resid = tau - a - np.einsum("pjk,k->pj", b, theta)
    chi2 = float(np.sum(resid ** 2 * w2))
    dof = p * n_j - 4
    k = max(1.0, chi2 / dof) if dof > 0 else 1.0
    cov = k * np.linalg.inv(post)
    return PayloadEstimate(theta, 0.5 * (cov + cov.T), resid, chi2, dof, k, cond)


def minimax_theta(a, b, tau, tol_nm, prior_theta, prior_std, iterations: int = 80) -> PayloadEstimate:
    """The payload whose largest residual relative to tol_nm is least, max_pj |r_pj| / tol_j (the
    Chebyshev fit, by Lawson's reweighted least squares), over P postures as estimate_theta. Where
    the least-squares fit leaves one joint outside its tolerance, a payload inside every one may still
    exist (a joint held by friction rests anywhere in its band): this finds it if it does. The prior
    (as estimate_theta's) keeps the direction no posture sees at prior_theta; a direction only the
    smaller residuals see is not unique in a minimax fit and stays nearer the prior. The covariance
    is estimate_theta's with sigma = tol_nm: refine with estimate_theta once more postures are in."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, np.shape(a)[-1])
    p, n_j = a.shape
    b = np.asarray(b, dtype=np.float64).reshape(p, n_j, 4)
    tau = np.asarray(tau, dtype=np.float64).reshape(p, n_j)
    tol = np.broadcast_to(np.asarray(tol_nm, dtype=np.float64), (n_j,))
    ls = estimate_theta(a, b, tau, tol, prior_theta=prior_theta, prior_std=prior_std)
    prior_info = np.diag(1.0 / np.broadcast_to(np.asarray(prior_std, dtype=np.float64), (4,)) ** 2)
    prior_rhs = prior_info @ np.asarray(prior_theta, dtype=np.float64).reshape(4)
    u = np.full((p, n_j), 1.0 / (p * n_j))          # Lawson's weights: mass moves to the worst residuals
    best, best_ratio = ls.theta, np.inf
    for _ in range(iterations):
        w2 = u * p * n_j / tol ** 2
        info = np.einsum("pji,pj,pjk->ik", b, w2, b) + prior_info
        rhs = np.einsum("pji,pj,pj->i", b, w2, tau - a) + prior_rhs
        theta = np.linalg.solve(info, rhs)
        ratio = np.abs(tau - a - np.einsum("pjk,k->pj", b, theta)) / tol
        if ratio.max() < best_ratio:
            best, best_ratio = theta, ratio.max()
        u = u * ratio
        total = u.sum()
        if not total > 0:
            break
        u = u / total
    resid = tau - a - np.einsum("pjk,k->pj", b, best)
    return PayloadEstimate(best, ls.cov, resid, ls.chi2, ls.dof, ls.inflation, ls.condition)


def _logdet(m) -> np.ndarray:
    sign, ld = np.linalg.slogdet(m)
    return np.where(sign > 0, ld, -np.inf)


def select_postures(b, n: int, sigma_nm=None, scale=THETA_SCALE, eps: float = 1e-6,
                    exchange_passes: int = 3) -> list[int]:
    """Indices of n of the candidate postures whose B (N, 6, 4) maximise log det(sum B^T W^2 B + eps D^-2)
    (D-optimal; theta in the units ``scale``): greedy, then exchange passes (module docstring)."""
    b = np.asarray(b, dtype=np.float64)
    n_cand, n_j = b.shape[0], b.shape[1]
    if not 1 <= n <= n_cand:
        raise ValueError(f"need 1 <= n <= {n_cand} postures, got {n}")
    w = _weights(sigma_nm, n_j)
    bs = (w[None, :, None] * b) * np.asarray(scale, float)[None, None, :]   # W B D
    per = np.einsum("pji,pjk->pik", bs, bs)                                # (N, 4, 4)
    base = eps * np.eye(4)

    def gain(info):
        # log det(info + per_i) for every candidate i, by the determinant lemma
        inv = np.linalg.inv(info)
        m = np.eye(n_j)[None] + np.einsum("pji,ik,plk->pjl", bs, inv, bs)
        return _logdet(info)[()] + _logdet(m)

    chosen: list[int] = []
    info = base.copy()
    for _ in range(n):
        g = gain(info)
        g[chosen] = -np.inf
        i = int(np.argmax(g))
        chosen.append(i)
        info = info + per[i]
    for _ in range(exchange_passes):
        improved = False
        for slot in range(n):
            rest = base + sum(per[j] for k, j in enumerate(chosen) if k != slot)
            g = gain(rest)
            g[[j for k, j in enumerate(chosen) if k != slot]] = -np.inf
            i = int(np.argmax(g))
            if i != chosen[slot] and g[i] > _logdet(rest + per[chosen[slot]])[()] + 1e-12:
                chosen[slot] = i
                improved = True
        if not improved:
            break
    return chosen
