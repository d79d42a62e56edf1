"""Payload identification by two-sided rests (payload mode estimated; a payload wizard), pure: no
Zenoh, no clock (dt passed in).

On an arm with joint friction a joint at rest holds its torque anywhere in its friction band, on the
side it arrived from: one rest tells a payload only to within the band (on the `ur5` profile about
1 kg). Arriving at a posture once from below and once from above on every joint and taking the
mean of the two rests cancels the band's symmetric part (the collector's two-sided protocol,
docs/data.md). ``Identification`` drives the arms through that: for each of its postures P_i (the
arm's own posture first, then the D-optimal of a few wrist turns about it: ``identify_postures``)

    move   to P_i - approach_rad on every joint   at move_speed_radps
    arrive at P_i                                 at approach_speed_radps   (every joint moving +)
    rest   until every |qd| < rest_qd_radps for rest_s (at most settle_max_s), average q, tau over average_s
    move   to P_i + approach_rad, arrive at P_i moving -, rest, average
    row    q = the mean of the two, tau = the mean of the two, band = half their difference

and back to where it started (``target`` each tick; ``done`` once at rest there). Targets are ramped
linearly, every arm on the same clock (a segment lasts as long as its longest arm needs), so all
arms rest at once. The rows go to PayloadEstimator.identified.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from shared.config import require
from shared.payload import select_postures
from shared.workspace import in_workspace

# Candidate turns about the arm's posture: the wrist joints, where a CoG shows most per radian.
WRIST_TURNS_RAD = 0.8


@dataclass(frozen=True)
class IdentifySettings:
    approach_rad: float = 0.02            # arrive from this far below / above, every joint
    approach_speed_radps: float = 0.05    # the arrival (the collector's approach speed)
    move_speed_radps: float = 0.25        # between postures
    rest_qd_radps: float = 1e-3
    rest_s: float = 0.05
    average_s: float = 0.2
    settle_max_s: float = 3.0             # a rest not reached by then is averaged as it is (unsettled)
    postures: int = 4                     # the arm's own and the D-optimal of the wrist turns

    def __post_init__(self):
        for name in ("approach_rad", "approach_speed_radps", "move_speed_radps", "rest_qd_radps", "rest_s",
                     "average_s", "settle_max_s"):
            v = getattr(self, name)
            require(np.isfinite(v) and v > 0, f"{name} must be finite and > 0, got {v!r}")
        require(self.approach_rad <= 0.1, "approach_rad must be at most 0.1 rad")
        require(1 <= self.postures <= 7, "postures must be 1..7")


REQUEST_SETTINGS = {"postures": int, "approach_rad": float}


def parse_identify_request(raw: bytes, arms: int) -> dict:
    """An identify request, JSON {"arms": [k, ...] (default: every arm), "postures": n (default 4),
    "approach_rad": a (default 0.02)} (an empty payload: {}), checked: {"arms": list or None,
    "settings": {name: value}} for IdentifySettings. ValueError, saying why, for anything else."""
    try:
        req = json.loads(raw) if bytes(raw).strip() else {}
    except (ValueError, RecursionError):
        raise ValueError("the identify request is not JSON") from None
    if not isinstance(req, dict):
        raise ValueError("the identify request is not a JSON object")
    unknown = sorted(set(req) - {"arms", *REQUEST_SETTINGS})
    if unknown:
        raise ValueError(f"unknown identify request fields {unknown}")
    chosen = req.get("arms")
    if chosen is not None:
        if not (isinstance(chosen, list) and chosen and all(type(k) is int and 0 <= k < arms for k in chosen)
                and len(set(chosen)) == len(chosen)):
            raise ValueError(f"arms must be a non-empty list of distinct arm indices 0..{arms - 1}")
    settings = {}
    for name, tp in REQUEST_SETTINGS.items():
        if name in req:
            v = req[name]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or (tp is int and type(v) is not int):
                raise ValueError(f"{name} must be a {tp.__name__}, got {v!r}")
            settings[name] = tp(v)
    IdentifySettings(**settings)          # ValueError where a value is out of range
    return {"arms": chosen, "settings": settings}


def identify_postures(q0, terms, n: int, sigma_nm=None) -> np.ndarray:
    """(K, n, 6): per arm, its posture q0 first, then the n - 1 D-optimal (shared.payload.select_postures
    on the model's B(q)) of q0 with one wrist joint turned by +-WRIST_TURNS_RAD, inside Table I
    (fewer candidates inside it: the nearest turns repeat)."""
    q0 = np.asarray(q0, float).reshape(-1, 6)
    out = np.repeat(q0[:, None, :], n, axis=1)
    for k in range(len(q0)):
        cands = [q0[k]]
        for j in (3, 4, 5):
            for sign in (1.0, -1.0):
                c = q0[k].copy()
                c[j] += sign * WRIST_TURNS_RAD
                if in_workspace(c[None], tol_rad=0.0)[0]:
                    cands.append(c)
        cands = np.array(cands)
        if n == 1 or len(cands) == 1:
            continue
        _, b = terms(cands)
        # q0 first: its information is had anyway (the arm is there); the rest chosen to add most
        chosen = [i for i in select_postures(b, min(n, len(cands)), sigma_nm) if i != 0][:n - 1]
        picks = [0, *chosen]
        out[k, :len(picks)] = cands[picks]
        out[k, len(picks):] = cands[picks[-1]]
    return out


class Identification:
    """The schedule of the module docstring for K arms (mask ``arms``; the others keep q_start)."""

    def __init__(self, s: IdentifySettings, q_start, postures, arms):
        self.s = s
        self.q_start = np.asarray(q_start, float).copy()
        self.postures = np.asarray(postures, float)
        self.arms = np.asarray(arms, bool)
        self.k, self.n = self.postures.shape[0], self.postures.shape[1]
        self.segments = self._plan()
        self.i, self.t_s = 0, 0.0
        self.start_target = self.q_start.copy()
        self.ramp_s = self._ramp_s()
        self.sides = np.zeros((self.k, self.n, 2, 12))   # per arm, posture, side: mean q (6), mean tau (6)
        self.settled = np.ones((self.k, self.n), bool)
        self._rest_reset()
        self.done = False

    def _plan(self) -> list[tuple]:
        """[(kind, posture index, side, goal (K, 6), speed)]: kind "ramp", "rest" or "settle"."""
        a = self.s.approach_rad
        segs = []
        for i in range(self.n):
            p = np.where(self.arms[:, None], self.postures[:, i], self.q_start)
            for side, sign in ((0, -1.0), (1, 1.0)):
                segs.append(("ramp", i, side, p + sign * a * self.arms[:, None], self.s.move_speed_radps))
                segs.append(("ramp", i, side, p, self.s.approach_speed_radps))
                segs.append(("rest", i, side, p, 0.0))
        segs.append(("ramp", -1, 0, self.q_start, self.s.move_speed_radps))
        segs.append(("settle", -1, 0, self.q_start, 0.0))   # done once the arms are at rest there again
        return segs

    def _rest_reset(self) -> None:
        self.still_s = np.zeros(self.k)
        self.avg_n = np.zeros(self.k)
        self.avg = np.zeros((self.k, 12))

    def target(self) -> np.ndarray:
        """The target of every arm now (K, 6)."""
        if self.done:
            return self.q_start.copy()
        kind, _, _, goal, _ = self.segments[self.i]
        if kind != "ramp":
            return goal.copy()
        f = 1.0 if self.ramp_s == 0 else min(1.0, self.t_s / self.ramp_s)
        return self.start_target + f * (goal - self.start_target)

    def _ramp_s(self) -> float:
        """How long the current segment's ramp lasts: its longest joint move of an identified arm at
        the segment's speed (0 for a rest)."""
        kind, _, _, goal, speed = self.segments[self.i]
        if kind != "ramp":
            return 0.0
        return float(np.abs(goal - self.start_target)[self.arms].max(initial=0.0)) / speed

    def _track_still(self, qd, dt_s) -> None:
        self.still_s = np.where(np.abs(qd).max(axis=1) < self.s.rest_qd_radps, self.still_s + dt_s, 0.0)

    def step(self, q, qd, tau, dt_s: float) -> np.ndarray:
        """Advance by dt_s with the measured q, qd, tau (K, 6); the target for the next tick (K, 6)."""
        if self.done:
            return self.q_start.copy()
        kind, i, side, goal, _ = self.segments[self.i]
        self.t_s += dt_s
        if kind == "ramp":
            if self.t_s >= self.ramp_s:
                self._next(goal)
        elif kind == "settle":
            self._track_still(qd, dt_s)
            if ((self.still_s >= self.s.rest_s) | ~self.arms).all() or self.t_s >= self.s.settle_max_s:
                self._next(goal)
        elif self._rest(q, qd, tau, dt_s, i, side):
            self._next(goal)
        return self.target()

    def _rest(self, q, qd, tau, dt_s, i, side) -> bool:
        """One tick of a rest segment; True once every identified arm has averaged average_s."""
        s = self.s
        self._track_still(qd, dt_s)
        late = self.t_s >= s.settle_max_s
        take = self.arms & ((self.still_s >= s.rest_s) | late) & (self.avg_n * dt_s < s.average_s)
        self.avg_n[take] += 1
        self.avg[take] += (np.hstack([q, tau])[take] - self.avg[take]) / self.avg_n[take, None]
        finished = ~self.arms | (self.avg_n * dt_s >= s.average_s)
        if not finished.all():
            return False
        self.sides[:, i, side] = self.avg
        self.settled[:, i] &= ~(late & (self.still_s < s.rest_s))
        self._rest_reset()
        return True

    def _next(self, reached) -> None:
        self.start_target = np.asarray(reached, float).copy()
        self.still_s = np.zeros(self.k)
        self.i += 1
        self.t_s = 0.0
        self.done = self.i >= len(self.segments)
        self.ramp_s = 0.0 if self.done else self._ramp_s()

    def rows(self, k: int) -> list[tuple]:
        """Arm k's rows: (q (6,), tau (6,) the mean of the two sides, band (6,) half their difference,
        settled: both rests reached rest)."""
        out = []
        for i in range(self.n):
            lo, hi = self.sides[k, i, 0], self.sides[k, i, 1]
            out.append(((lo[:6] + hi[:6]) / 2, (lo[6:] + hi[6:]) / 2, np.abs(hi[6:] - lo[6:]) / 2,
                        bool(self.settled[k, i])))
        return out
