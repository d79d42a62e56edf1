"""Many arms in several MuJoCo models: the arms split into parts of consecutive arms, each part a
Simulator of its own (its own model and data), stepped one after the other. No Zenoh, no clock.

Why: compiling one model takes time that grows with the square of its arms (0.4 s for 256 arms,
9.6 s for 1024, 40 s for 2048 on the development machine: MuJoCo's XML reader and compiler); the
price is a little Python per model and tick (1024 arms on `ideal`, stepped alone: 1.31 us per
arm-tick in models of 256 against 1.15 in one model). Why it is exact: an arm's trajectory is a function of its own state alone
(services/sim/core.py: each arm is a kinematic tree of its own at the same base, friction and sensor
noise are computed arm by arm, the noise stream keyed by the arm's global index or its posture), so
which model an arm sits in, and beside which arms, changes nothing; tests/unit/test_sim_parts.py
checks that the states are bit-identical to one model of K arms.

    sim = simulator(SimConfig(arms=1024))     # 4 models of 256 arms (SimConfig.arms_per_model)
    sim.step(tau)
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from services.sim.core import SimConfig, Simulator
from shared.ur5.statics import StaticTorque


def simulator(cfg: SimConfig) -> "Simulator | PartedSimulator":
    """The simulator of cfg: one model when cfg.parts() is 1, else the arms in parts."""
    return Simulator(cfg) if cfg.parts() == 1 else PartedSimulator(cfg)


def part_slices(arms: int, parts: int) -> list[slice]:
    """Consecutive arm ranges of nearly equal size (the first ones one larger), in order."""
    size, extra = divmod(arms, parts)
    out, lo = [], 0
    for p in range(parts):
        hi = lo + size + (p < extra)
        out.append(slice(lo, hi))
        lo = hi
    return out


def _joined(name: str) -> property:
    """A (K, ...) attribute: the parts' rows in order."""
    return property(lambda self: np.concatenate([getattr(p, name) for p in self.parts]))


def _joined_call(name: str):
    """A method returning (K, ...): the parts' answers in order."""
    return lambda self: np.concatenate([getattr(p, name)() for p in self.parts])


class PartedSimulator:
    """The Simulator's interface over parts of consecutive arms (arrays (K, ...), rows are arms):
    a tick steps every part; commands split their rows to the parts, states join the parts' rows."""

    def __init__(self, cfg: SimConfig):
        self.cfg = cfg
        self.arms = cfg.arms
        self.slices = part_slices(cfg.arms, cfg.parts())
        self.parts = [Simulator(replace(cfg, arms=s.stop - s.start), first_arm=s.start) for s in self.slices]
        self.robot = cfg.robot
        self.attachment = self.parts[0].attachment
        self.tick = 0

    def close(self) -> None:
        for p in self.parts:
            p.close()

    # --- state, joined from the parts' rows (copies: commands write through the methods below) ------
    q = _joined("q")
    qd = _joined("qd")
    applied_tau = _joined("applied_tau")
    teleport_epoch = _joined("teleport_epoch")
    payload = _joined("payload")
    measured_tau = _joined_call("measured_tau")
    measured_q = _joined_call("measured_q")
    status = _joined_call("status")
    diverged = _joined_call("diverged")

    @property
    def sim_time_s(self) -> float:
        return self.tick * self.cfg.control_period_s

    @property
    def braked(self) -> bool:
        return self.parts[0].braked

    # --- ticks: every part -------------------------------------------------------------------------
    def prepare(self) -> None:
        for p in self.parts:
            p.prepare()

    def step(self, tau: np.ndarray) -> None:
        tau = np.reshape(tau, (self.arms, -1))
        for p, s in zip(self.parts, self.slices):
            p.step(tau[s])
        self.tick += 1

    def brake(self) -> None:
        for p in self.parts:
            p.brake()
        self.tick += 1

    # --- commands: rows split to the parts ----------------------------------------------------------
    def recover(self, arms_mask) -> None:
        mask = np.asarray(arms_mask, bool)
        for p, s in zip(self.parts, self.slices):
            if mask[s].any():
                p.recover(mask[s])

    def teleport(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(self.arms, -1)
        return np.concatenate([p.teleport(q[s]) for p, s in zip(self.parts, self.slices)])

    def set_payload(self, payload: np.ndarray) -> np.ndarray:
        payload = np.asarray(payload, dtype=float).reshape(self.arms, -1)
        return np.concatenate([p.set_payload(payload[s]) for p, s in zip(self.parts, self.slices)])

    def set_wrench(self, wrench: np.ndarray) -> None:
        wrench = np.asarray(wrench, dtype=float).reshape(self.arms, -1)
        for p, s in zip(self.parts, self.slices):
            p.set_wrench(wrench[s])

    def start_episodes(self, arms, q_rows, payload_rows, noise_keys, qd_rows=None) -> None:
        arms = np.asarray(arms, dtype=int)
        for p, s in zip(self.parts, self.slices):
            rows = np.flatnonzero((arms >= s.start) & (arms < s.stop))
            if rows.size:
                p.start_episodes(arms[rows] - s.start, np.asarray(q_rows)[rows], np.asarray(payload_rows)[rows],
                                 np.asarray(noise_keys)[rows], None if qd_rows is None else np.asarray(qd_rows)[rows])

    # --- static torque: every part's arm is the same ------------------------------------------------
    def make_static(self) -> StaticTorque:
        return self.parts[0].make_static()

    def static_torque(self, q: np.ndarray, payload: np.ndarray) -> np.ndarray:
        return self.parts[0].static_torque(q, payload)
