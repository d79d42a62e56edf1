"""Online payload estimation (mass and CoG) while a person guides the arm, pure: no Zenoh, no clock.

Payload mode ``estimated``: the torque model is affine in the payload's theta = (m, m c),
tau = a(q) + B(q) theta (kinds in shared.payload.INERTIAL_TERM_KINDS), and the service predicts with
the payload in use, ``theta_use`` per arm (at start: declared_payload_kg at payload_cog_m). Per arm:

Rows. While the arm is still (every |qd| < estimate_rest_velocity_radps), quiet (no target update
for quiet_s) and no joint error is above its threshold, q and tau are averaged; after
estimate_window_s one row (q, tau) is taken at that rest (one per rest: the arm must move, or be
somewhere else, before the next). A posture within estimate_distinct_rad on every joint of a row held replaces that row; at
most estimate_max_postures rows are kept (the oldest dropped).

Estimate. Stacked least squares over the rows (shared.payload.estimate_theta) with a weak prior at
theta_use (PRIOR_STD: 5 kg, 0.5 kg m), so that a direction no row sees stays where it was; joint
weights 1 / sigma_j, sigma = estimate_torque_std_nm, or (empty) the model's recorded torque error
(shared.models.recorded_torque_error_nm) and at least SIGMA_FLOOR_NM. The covariance grows with the
residuals where they exceed sigma (shared.payload: k = max(1, chi2 / dof)): sigma is a floor, the
rows say how well the model explains them (a model error, friction, a hand on the arm).

Confidence rule: rows from at least estimate_min_postures distinct rest postures, the data's
condition (shared.payload: eigenvalue ratio in units of 1 kg and 0.1 kg m) at most
estimate_max_condition, mass std <= estimate_mass_std_kg, and every CoG std <= estimate_cog_std_m
(for a payload under COG_MIN_MASS_KG, whose CoG moves no joint to speak of, every first-moment std
<= estimate_cog_std_m x COG_MIN_MASS_KG instead).

Switch. When a new row makes the estimate confident and the estimate explains the torque measured
now within every joint's threshold, theta_use becomes the estimate (``in_use``; counted in
``switches``). The error at that tick is then below the thresholds: the switch alone never moves the
arm.

Payload change (as the inferred mode): an error above a threshold that appears while the arm is quiet
is held (at most confirm_max_s) until the arm has been at rest (|qd| < rest_velocity_radps) for
absorb_rest_s since it appeared (InteractionCore.undecided: a payload's sag has to be over, or its
transient torque suggests a wrong payload); then, if the
rows held and this posture are explained within the thresholds by one payload, that payload is
adopted (the same payload, seen at a new posture); else, if this posture alone is explained by a
payload (the nearest to theta_use), it is adopted and the rows are dropped (a new payload); either way
the target does not move (``absorbed``) and the estimate is marked not confident until the rule
holds again. Otherwise the error is a push, and the arm follows it. Only a plausible payload
explains anything (``plausible``: mass in [-MASS_SLACK_KG, estimate_max_mass_kg], CoG within
estimate_max_cog_m of the flange): within a friction band a push is often "explained" by 2 kg at
35 m. The fits tried: least squares weighted by 1 / sigma, by 1 / tolerance, then the least largest
residual relative to the tolerance (shared.payload.minimax_theta: a joint held by friction rests
anywhere in its band, and least squares may leave one joint outside it where a payload inside
every band exists).

In motion (an arm with friction, the admittance law). A joint held by stiction rests anywhere in its
band, so a payload whose torque lies inside the band is not seen at a rest (the payload in use
explains the torque there). Guided, the joints slip and the band shrinks to what the compensation
leaves of the friction (AdmittanceRule.unpushed_band_nm); the payload's torque then shows, and once
the person lets go it would carry the arm on. So while a guided arm's push is seen only on slipping
joints, it is fitted as a payload within that band, as at a rest (``absorb_in_motion``): a plausible
payload that explains it is adopted (absorbed, rows dropped, not confident), and the arm, pushed by
nothing now, stops. A push that such a payload explains (pressing down at the flange, along
gravity) is taken for one: the arm stops under it.

Uncertainty. The payload in use carries the covariance of the estimate it came from (0 for the
declared payload): guiding counts only error beyond UNCERTAINTY_SIGMAS standard deviations of the
torque it predicts (torque_uncertainty), so an absorbed payload that one rest could not pin down
does not push the arm elsewhere.

Limit: until the arm has rested at a second posture after a payload change, the first moment along
gravity at the first rest is the old payload's; guided far from that posture the torque error of
that moment beyond its uncertainty is followed as a push would be, until the arm rests again.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.payload import (
    MIN_MASS_FOR_COG_KG, PayloadEstimate, estimate_theta, mass_cog_cov, minimax_theta, rows_from_theta,
    theta_from_rows,
)
from shared.ur5.params import DEFAULT_PAYLOAD_COG_M

PRIOR_STD = np.array([5.0, 0.5, 0.5, 0.5])   # kg, kg m: of the order of the payload range
SIGMA_FLOOR_NM = 0.02                          # least torque error assumed per joint
COG_MIN_MASS_KG = 0.2
MASS_SLACK_KG = 0.5                            # an estimate of a light payload may fall this far below 0
UNCERTAINTY_SIGMAS = 3.0                       # guiding ignores error within this many std of the payload in use
BAND_TRUST = 0.7                               # identification: a two-sided band under this share of the expected one is suspect


def plausible(theta, cfg) -> bool:
    """A payload the arm may carry: mass in [-MASS_SLACK_KG, estimate_max_mass_kg] and its CoG within
    estimate_max_cog_m of the flange (for a mass under COG_MIN_MASS_KG, whose CoG no torque pins down,
    the first moment within COG_MIN_MASS_KG x estimate_max_cog_m). A push at a rest is often
    "explained" within a friction band by a payload of absurd size (2 kg at 35 m): it stays a push."""
    m, moment = float(theta[0]), np.asarray(theta[1:], float)
    if not -MASS_SLACK_KG <= m <= cfg.estimate_max_mass_kg:
        return False
    return bool(np.linalg.norm(moment) <= max(abs(m), COG_MIN_MASS_KG) * cfg.estimate_max_cog_m)


def confident(est: PayloadEstimate, n_rows: int, cfg) -> bool:
    """The confidence rule of the module docstring."""
    if est is None or n_rows < cfg.estimate_min_postures or not est.condition <= cfg.estimate_max_condition:
        return False
    m, _, m_std, c_std, _ = est.mass_cog()
    if m_std > cfg.estimate_mass_std_kg:
        return False
    if abs(m) >= COG_MIN_MASS_KG:
        return bool(np.all(c_std <= cfg.estimate_cog_std_m))
    moment_std = np.sqrt(np.clip(np.diag(est.cov)[1:], 0, None))
    return bool(np.all(moment_std <= cfg.estimate_cog_std_m * COG_MIN_MASS_KG))


@dataclass
class EstimatorUpdate:
    """What one estimator call tells the tick (the estimator writes nothing of the core's)."""
    tau_hat: np.ndarray       # (K, 6) the prediction at the payload in use after the call [Nm]
    explained: np.ndarray     # (K,) bool: the error is explained by a payload, no push on this arm now
    absorbed: np.ndarray      # (K,) bool: a payload change was absorbed
    pushes: np.ndarray        # (K,) bool: decided at a settled rest: no payload explains it, a push
    payload_kg: np.ndarray    # (K,) the mass of the payload in use [kg]
    estimate_kg: np.ndarray   # (K,) the mass of the newest estimate [kg]; NaN: none (or not reported)


class _Window:
    """Running mean of (q, tau) over one rest."""

    def __init__(self):
        self.clear()

    def clear(self):
        self.n, self.t_s, self.q, self.tau, self.taken = 0, 0.0, np.zeros(6), np.zeros(6), False

    def add(self, q, tau, dt):
        self.n += 1
        self.t_s += dt
        self.q += (q - self.q) / self.n
        self.tau += (tau - self.tau) / self.n


class PayloadEstimator:
    """Per-arm rows, estimates and the payload in use (module docstring). ``step`` is called from
    InteractionCore.tick; ``rows_in_use()`` is what the service predicts with."""

    def __init__(self, cfg, arms: int, thresholds_nm, default_cog_m=DEFAULT_PAYLOAD_COG_M):
        self.cfg, self.arms = cfg, arms
        self.threshold = np.broadcast_to(np.asarray(thresholds_nm, float), (arms, 6)).copy()
        self.default_cog_m = np.asarray(default_cog_m, float)
        start = np.concatenate([[cfg.declared_payload_kg], np.asarray(cfg.payload_cog_m, float)])
        self.theta_use = np.tile(theta_from_rows(start[None])[0], (arms, 1))
        self.cov_use = np.zeros((arms, 4, 4))   # the uncertainty of theta_use (0: the declared payload)
        self.sigma = np.full(6, SIGMA_FLOOR_NM)
        self.set_model_error(None)
        self.rows = [[] for _ in range(arms)]          # per arm: [(q, a, B, tau)]
        self.estimate: list[PayloadEstimate | None] = [None] * arms
        self.confident = np.zeros(arms, bool)
        self.in_use = np.zeros(arms, bool)
        self.switches = np.zeros(arms, np.int64)
        self.absorbed = np.zeros(arms, np.int64)
        self.absorbed_moving = np.zeros(arms, np.int64)   # of them: while guided (absorb_in_motion)
        self.identified = np.zeros(arms, np.int64)        # identifications taken (identify.py)
        # rows of an identification in use: no rest row is added to them (on an arm with friction a
        # rest's row is off by where in its band it stopped) until the next payload change
        self.rows_identified = np.zeros(arms, bool)
        self.version = 0                                # counts changes of what report() says
        self._win = [_Window() for _ in range(arms)]

    def set_model_error(self, error_nm) -> None:
        """The torque model's own error per joint (6,) [Nm] or None: sigma (module docstring)."""
        if self.cfg.estimate_torque_std_nm:
            self.sigma = np.asarray(self.cfg.estimate_torque_std_nm, float)
        else:
            err = np.zeros(6) if error_nm is None else np.asarray(error_nm, float).reshape(6)
            self.sigma = np.maximum(err, SIGMA_FLOOR_NM)

    def reset(self) -> None:
        """Forget the rows and estimates (a new model: its a, B differ); the payload in use stays."""
        for k in range(self.arms):
            self.rows[k] = []
            self.estimate[k] = None
            self._win[k].clear()
        self.confident[:] = False
        self.rows_identified[:] = False
        self.in_use[:] = False
        self.version += 1

    def torque_uncertainty(self, q, terms) -> np.ndarray:
        """(K, 6) [Nm]: UNCERTAINTY_SIGMAS x the std of the torque the payload in use predicts at q,
        sqrt(diag(B Sigma_use B^T)): what an absorbed payload whose CoG one rest could not tell
        apart may be off by elsewhere. Guiding counts only error beyond it (InteractionCore.tick),
        so a payload estimated wrong within its own uncertainty never pushes the arm; it shrinks
        as rests at other postures make the estimate confident. 0 for the declared payload."""
        out = np.zeros((self.arms, 6))
        arms = np.flatnonzero(np.abs(self.cov_use).reshape(self.arms, -1).max(axis=1) > 0)
        if arms.size:
            _, b = terms(np.asarray(q, float)[arms])
            var = np.einsum("kij,kjl,kil->ki", b, self.cov_use[arms], b)
            out[arms] = UNCERTAINTY_SIGMAS * np.sqrt(np.maximum(var, 0.0))
        return out

    def rows_in_use(self) -> np.ndarray:
        """(K, 4) payload rows (mass, CoG) of theta_use, for the model's predict_torque."""
        return rows_from_theta(self.theta_use, self.default_cog_m)

    # --- estimation ----------------------------------------------------------------------------
    def _stacked(self, k: int, extra=(), with_rows: bool = True):
        """(a, B, tau) of the rows held (unless not with_rows) and extra ones, or None without any."""
        rows = (list(self.rows[k]) if with_rows else []) + list(extra)
        if not rows:
            return None
        return (np.array([r[1] for r in rows]), np.array([r[2] for r in rows]), np.array([r[3] for r in rows]))

    def _fit(self, k: int, extra=(), sigma=None, with_rows: bool = True) -> PayloadEstimate | None:
        """The rows held (unless not with_rows) and extra ones, weighted by 1 / sigma (default: the
        estimator's sigma)."""
        stacked = self._stacked(k, extra, with_rows)
        if stacked is None:
            return None
        return estimate_theta(*stacked, self.sigma if sigma is None else sigma, prior_theta=self.theta_use[k],
                              prior_std=PRIOR_STD)

    def _explaining_fit(self, k: int, extra, tol_nm, with_rows: bool = True) -> PayloadEstimate | None:
        """A fit of a plausible payload whose every residual lies within tol_nm, or None: least
        squares weighted by 1 / sigma, by 1 / tol_nm, else the least largest residual relative to
        tol_nm (minimax_theta)."""
        fits = (lambda: self._fit(k, extra, with_rows=with_rows),
                lambda: self._fit(k, extra, sigma=tol_nm, with_rows=with_rows),
                lambda: minimax_theta(*self._stacked(k, extra, with_rows), tol_nm, prior_theta=self.theta_use[k],
                                      prior_std=PRIOR_STD))
        for fit in fits:
            est = fit()
            if bool(np.all(np.abs(est.residual_nm) <= tol_nm)) and plausible(est.theta, self.cfg):
                return est
        return None

    def _take_row(self, k: int, q, tau, terms) -> None:
        a, b = terms(q[None])
        row = (q.copy(), a[0], b[0], tau.copy())
        held = self.rows[k]
        near = [i for i, r in enumerate(held) if np.abs(r[0] - q).max() < self.cfg.estimate_distinct_rad]
        for i in reversed(near):
            held.pop(i)                      # the fresh measurement of that posture replaces it
        held.append(row)
        del held[:-self.cfg.estimate_max_postures]
        self.estimate[k] = self._fit(k)
        self.confident[k] = confident(self.estimate[k], len(held), self.cfg)
        self.version += 1

    # --- the tick --------------------------------------------------------------------------------
    def _update(self, tau_hat) -> EstimatorUpdate:
        k = self.arms
        return EstimatorUpdate(np.array(tau_hat, float), np.zeros(k, bool), np.zeros(k, bool), np.zeros(k, bool),
                               self.theta_use[:, 0].copy(), np.full(k, np.nan))

    def step(self, qp, q, qd, tau_meas, tau_hat, over, quiet, decide, tol_nm, dt, terms) -> EstimatorUpdate:
        """Absorb payload changes, take rows, switch (module docstring). qp: the prediction posture
        (K, 6); over (K, 6): errors above their thresholds; quiet (K,): no target update for quiet_s;
        decide: the arms whose error is to be decided now (payload or push; InteractionCore.undecided)
        and tol_nm (len(decide), 6) how far a payload may leave each joint's torque at that rest.
        Changes nothing outside the estimator: returns what the tick is to take (EstimatorUpdate)."""
        u = self._update(tau_hat)
        over = over.copy()                   # the rows are taken where nothing is over after the decisions
        for k, tol in zip(decide, tol_nm):
            self._decide(k, qp, tau_meas, tol, terms, u)
            over[k] &= ~(u.explained[k] | u.absorbed[k])
        self._take_rows(qp, q, qd, tau_meas, quiet & ~over.any(axis=1), dt, terms, u)
        u.payload_kg[:] = self.theta_use[:, 0]
        for k in range(self.arms):
            if self.estimate[k] is not None:
                u.estimate_kg[k] = self.estimate[k].mass_kg
        return u

    def _decide(self, k, qp, tau_meas, tol, terms, u: EstimatorUpdate) -> None:
        """A payload or a push, at a settled rest of arm k (module docstring, "Payload change")."""
        a, b = terms(qp[k:k + 1])
        if np.all(np.abs(a[0] + b[0] @ self.theta_use[k] - tau_meas[k]) <= tol):
            u.explained[k] = True            # the payload in use explains it: at rest in the band
            return
        # Is there a payload within tol? The fit weighted by 1 / sigma (the estimate's own), else by
        # 1 / tol (each joint's share of its allowance) - with the rows held, else this rest alone.
        now = (qp[k].copy(), a[0], b[0], tau_meas[k].copy())
        est = self._explaining_fit(k, [now], tol)
        if est is None:                      # not the same payload as the rows': a new one?
            est = self._explaining_fit(k, [now], tol, with_rows=False)
            if est is None:
                u.pushes[k] = True           # no payload explains it at a settled rest: a push
                return
            self.rows[k] = []
        self._absorb(k, est, a[0], b[0], u)

    def _take_rows(self, qp, q, qd, tau_meas, still, dt, terms, u: EstimatorUpdate) -> None:
        """One row per rest (module docstring, "Rows"), and the switch to a confident estimate."""
        take = (np.abs(qd).max(axis=1) < self.cfg.estimate_rest_velocity_radps) & still & ~self.rows_identified
        for k in range(self.arms):
            w = self._win[k]
            if not take[k] or (w.n and np.abs(q[k] - w.q).max() > self.cfg.estimate_distinct_rad / 2):
                w.clear()                    # moving, or somewhere else (a teleport): a new rest
                if not take[k]:
                    continue
            w.add(q[k], tau_meas[k], dt)
            if w.taken or w.t_s < self.cfg.estimate_window_s:
                continue
            w.taken = True
            self._take_row(k, w.q, w.tau, terms)
            if self.confident[k] and plausible(self.estimate[k].theta, self.cfg):
                a, b = terms(qp[k:k + 1])
                tau_new = a[0] + b[0] @ self.estimate[k].theta
                if np.all(np.abs(tau_new - tau_meas[k]) <= self.threshold[k]):
                    self._use(k, self.estimate[k].theta, a[0], b[0], u, in_use=True, cov=self.estimate[k].cov)
                    self.switches[k] += 1

    def absorb_in_motion(self, qp, arms, e_c, band_nm, tau_hat, terms) -> EstimatorUpdate:
        """Guided arms whose push a payload explains (module docstring, "In motion"): for each of
        arms (indices), the compensated error e_c (the push the guiding law sees) is fitted as a
        payload change within band_nm (the error a joint holds with no push on it); a plausible
        payload within every joint's band is adopted as at a payload change (rows dropped, not
        confident). Returns what the tick is to take (no estimate_kg: the one reported stays)."""
        u = self._update(tau_hat)
        for k in arms:
            a, b = terms(qp[k:k + 1])
            # the static torque the arm would need for the error to vanish: tau_hat - e_c
            now = (qp[k].copy(), a[0], b[0], tau_hat[k] - e_c[k])
            est = self._explaining_fit(k, [now], band_nm[k], with_rows=False)
            if est is None:
                continue
            self.rows[k] = []
            self._absorb(k, est, a[0], b[0], u)
            self.absorbed_moving[k] += 1
        u.payload_kg[:] = self.theta_use[:, 0]
        return u

    def _absorb(self, k, est, a, b, u: EstimatorUpdate) -> None:
        """A payload change: est becomes the payload in use, not confident until the rule holds."""
        self._use(k, est.theta, a, b, u, in_use=False, cov=est.cov)
        self.estimate[k], self.confident[k] = est, False
        self.rows_identified[k] = False
        self.absorbed[k] += 1
        u.absorbed[k] = True

    def _use(self, k, theta, a, b, u: EstimatorUpdate, in_use: bool, cov) -> None:
        self.theta_use[k] = theta
        self.cov_use[k] = cov
        self.in_use[k] = in_use
        u.tau_hat[k] = a + b @ theta
        u.explained[k] = True                # explained by the payload: nothing to follow
        self.version += 1

    # --- identification (identify.py) ---------------------------------------------------------
    def take_identification(self, k: int, rows, terms, expected_band_nm=None) -> bool:
        """Arm k's two-sided rows (q, tau, band, settled) of an identification: they replace the rows
        held (a rest's row is off by where in its band it stopped; these are not), and a plausible
        fit becomes the payload in use, in use as confident where the confidence rule holds. False
        (nothing changes) when no plausible payload fits them.

        expected_band_nm (6,): the half-width a joint with friction shows between its two rests (its
        Coulomb friction). A joint whose two rests lie closer than BAND_TRUST of it stopped on the
        same side twice (a wrist's stick-slip hop), and its mean is off by up to the band: that
        joint of that row tells nothing (its equation is dropped)."""
        q = np.array([r[0] for r in rows])
        a, b = terms(q)
        tau = np.array([np.asarray(r[1], float) for r in rows])
        if expected_band_nm is not None:
            band = np.array([np.asarray(r[2], float) for r in rows])
            expected = np.asarray(expected_band_nm, float)
            untrusted = (expected > 0) & (band < BAND_TRUST * expected)
            b = np.where(untrusted[..., None], 0.0, b)
            tau = np.where(untrusted, a, tau)       # 0 = 0: no information from that equation
        held = [(q[i].copy(), a[i], b[i], tau[i].copy()) for i in range(len(rows))]
        stacked = (a, b, tau)
        est = estimate_theta(*stacked, self.sigma, prior_theta=self.theta_use[k], prior_std=PRIOR_STD)
        if not plausible(est.theta, self.cfg):
            return False
        distinct = {tuple(np.round(r[0], 3)) for r in held}
        self.rows[k], self.rows_identified[k] = held, True
        self.estimate[k] = est
        self.confident[k] = confident(est, len(distinct), self.cfg)
        self.theta_use[k], self.cov_use[k], self.in_use[k] = est.theta, est.cov, bool(self.confident[k])
        self.switches[k] += int(self.confident[k])
        self.identified[k] += 1
        self.version += 1
        return True

    # --- what the service publishes -------------------------------------------------------------
    def report(self) -> list[dict]:
        """Per arm: the newest estimate (value, std, postures, condition), whether it is confident and
        in use, and the payload in use."""
        out = []
        use = self.rows_in_use()
        for k in range(self.arms):
            est = self.estimate[k]
            d = {"arm": k, "postures": len(self.rows[k]), "confident": bool(self.confident[k]),
                 "in_use": bool(self.in_use[k]), "in_use_mass_kg": float(use[k, 0]),
                 "in_use_cog_m": use[k, 1:].tolist(), "switches": int(self.switches[k]),
                 "absorbed": int(self.absorbed[k]), "identified": int(self.identified[k])}
            if est is None:
                d.update(mass_kg=None, cog_m=None, mass_std_kg=None, cog_std_m=None, condition=None)
            else:
                m, c, m_std, c_std, _ = mass_cog_cov(est.theta, est.cov)
                fin = abs(m) >= MIN_MASS_FOR_COG_KG
                d.update(mass_kg=m, cog_m=c.tolist() if fin else None, mass_std_kg=m_std,
                         cog_std_m=c_std.tolist() if fin else None,
                         condition=float(est.condition) if np.isfinite(est.condition) else None)
            out.append(d)
        return out
