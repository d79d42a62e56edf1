"""The interaction service's mode, pure: no Zenoh, no clock (time passed in).

The service is in exactly one mode; every mode but GUIDING and IDENTIFYING holds the posture (the
target frozen). What the service knows each tick (``Facts``) decides the mode (``decide_mode``),
first match wins:

    NO_MODEL        no model yet (none offered, or the server unreachable)
    MODEL_REFUSED   the newest model offered does not fit this configuration (and none is in use)
    SOURCE_LOST     the model source says the model in use is not vouched for now (server gone)
    WAITING_ROBOT   the simulator's robot description is not known yet
    ROBOT_REFUSED   the model (or the band model) was made for another robot
    RELEASED        hand guiding switched off (a program moves the arm): the target is the program's,
                    this service publishes none
    BRAKED          the simulator's brakes hold the arm
    IDENTIFYING     a payload identification drives the arms (identify.py): no push is followed
    SETTLING        SETTLE_S after the first state, a teleport, a stale-state recovery or the brakes:
                    the PID's integrator is still settling
    GUIDING         none of the above: the target follows the push

Two modes are entered by events rather than facts: STALE (no valid state for state_timeout_s,
``ModeMachine.stale``) and PREDICT_FAILED (the model raised on this state, ``ModeMachine.hold``);
the next state's facts decide again. ``Transition`` says what the service does about a change:
entering a hold from GUIDING is a hold event (counted, logged, the current target published once
so the PID holds it, but for RELEASED: the target is the program's); STALE is always one (it starts a recovery); leaving a hold for GUIDING is
logged; a change between holds, or between GUIDING and IDENTIFYING, only updates the reason.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass


class Mode(enum.Enum):
    STARTING = "starting"
    NO_MODEL = "no model"
    MODEL_REFUSED = "model refused"
    SOURCE_LOST = "model source lost"
    WAITING_ROBOT = "waiting for the robot"
    ROBOT_REFUSED = "robot refused"
    RELEASED = "guiding off"
    BRAKED = "braked"
    IDENTIFYING = "identifying"
    SETTLING = "settling"
    STALE = "stale state"
    PREDICT_FAILED = "model cannot predict"
    GUIDING = "guiding"


# Modes in which the model cannot be evaluated for this robot: the tick neither predicts nor reports.
NO_PREDICTION = frozenset({Mode.STARTING, Mode.NO_MODEL, Mode.MODEL_REFUSED, Mode.WAITING_ROBOT, Mode.ROBOT_REFUSED})
MOVING = frozenset({Mode.GUIDING, Mode.IDENTIFYING})   # the modes that move the target
NO_MODEL_REASON = "no model yet (model server unreachable?)"
WAITING_ROBOT_REASON = "waiting for the simulator's robot description"
BRAKED_REASON = "the simulator's brakes hold the arm"
RELEASED_REASON = "hand guiding switched off"


@dataclass(frozen=True)
class Facts:
    """What the service knows at a state. Reasons are texts for the log and stats, None when fine."""
    has_model: bool
    refused: str | None = None          # why the newest model offered was not taken
    source_problem: str | None = None   # the model source's hold reason
    robot_known: bool = True            # the simulator's robot description is known
    robot_problem: str | None = None    # why the model does not fit that robot
    released: bool = False              # hand guiding switched off
    braked: bool = False
    identifying: bool = False           # a payload identification is running
    settling: bool = False


def decide_mode(f: Facts) -> tuple[Mode, str]:
    """The mode these facts put the service in, with its reason (the module docstring's order)."""
    if not f.has_model:
        return (Mode.MODEL_REFUSED, f.refused) if f.refused else (Mode.NO_MODEL, NO_MODEL_REASON)
    if f.source_problem is not None:
        return Mode.SOURCE_LOST, f.source_problem
    if not f.robot_known:
        return Mode.WAITING_ROBOT, WAITING_ROBOT_REASON
    if f.robot_problem is not None:
        return Mode.ROBOT_REFUSED, f"model refused: {f.robot_problem}"
    if f.released:
        return Mode.RELEASED, RELEASED_REASON
    if f.braked:
        return Mode.BRAKED, BRAKED_REASON
    if f.identifying:
        return Mode.IDENTIFYING, "identifying the payload"
    if f.settling:
        return Mode.SETTLING, "settling"
    return Mode.GUIDING, ""


@dataclass(frozen=True)
class Transition:
    before: Mode
    after: Mode
    reason: str               # the new mode's reason ("" when guiding)
    previous_reason: str
    hold_event: bool          # a hold began: count it, log it, publish the target once (if a state is at hand)
    resumed: bool             # guiding again after a hold


class ModeMachine:
    """The current mode and its reason; ``settle_until_s`` is when SETTLING ends (monotonic s)."""

    def __init__(self, settle_s: float):
        self.settle_s = float(settle_s)
        self.mode, self.reason = Mode.STARTING, "starting"
        self.settle_until_s: float | None = None

    @property
    def holding(self) -> bool:
        return self.mode not in MOVING

    def settle(self, now_s: float) -> None:
        """The PID latched a new posture (start, teleport, recovery, brakes): settle from now."""
        self.settle_until_s = now_s + self.settle_s

    def settling(self, now_s: float) -> bool:
        return self.settle_until_s is not None and now_s < self.settle_until_s

    def update(self, facts: Facts) -> Transition | None:
        """Enter the mode the facts decide; the transition, or None when the mode and reason stay."""
        return self._enter(*decide_mode(facts))

    def hold(self, mode: Mode, reason: str) -> Transition | None:
        """An event-entered hold (PREDICT_FAILED)."""
        return self._enter(mode, reason)

    def stale(self) -> Transition | None:
        """No valid state for state_timeout_s: STALE, always a hold event (unless already stale)."""
        if self.mode is Mode.STALE:
            return None
        t = Transition(self.mode, Mode.STALE, "stale state", self.reason, hold_event=True, resumed=False)
        self.mode, self.reason = Mode.STALE, "stale state"
        return t

    def _enter(self, mode: Mode, reason: str) -> Transition | None:
        if mode is self.mode and reason == self.reason:
            return None
        was_holding = self.holding
        t = Transition(self.mode, mode, reason, self.reason, hold_event=mode not in MOVING and not was_holding,
                       resumed=mode is Mode.GUIDING and was_holding)
        self.mode, self.reason = mode, reason
        return t


@dataclass(frozen=True)
class Arrival:
    """What a state says about the stream (StateTracker.arrive)."""
    dt_s: float               # simulated time since the previous state (0 for the first)
    new_simulator: bool       # simulated time went back: another simulator answers now
    teleported: bool          # an arm's epoch changed (a teleport)
    recovered: bool           # the state came after more than state_timeout_s without one
    first: bool               # the first state


class StateTracker:
    """The stream of states: epochs, simulated time, wall-clock gaps (now_s passed in)."""

    def __init__(self, state_timeout_s: float):
        self.state_timeout_s = float(state_timeout_s)
        self.epochs = None
        self.last_sim_time_s: float | None = None
        self.last_wall_s: float | None = None

    def wall_gap_s(self, now_s: float) -> float:
        return 0.0 if self.last_wall_s is None else now_s - self.last_wall_s

    def stale(self, now_s: float) -> bool:
        """No state for more than state_timeout_s (never before the first)."""
        return self.last_wall_s is not None and self.wall_gap_s(now_s) > self.state_timeout_s

    def arrive(self, now_s: float, sim_time_s: float, epochs) -> Arrival:
        first = self.epochs is None
        teleported = not first and bool((epochs != self.epochs).any())
        recovered = not first and self.wall_gap_s(now_s) > self.state_timeout_s
        new_simulator = self.last_sim_time_s is not None and sim_time_s < self.last_sim_time_s
        dt = 0.0 if self.last_sim_time_s is None else sim_time_s - self.last_sim_time_s
        self.epochs = epochs.copy()
        self.last_sim_time_s, self.last_wall_s = sim_time_s, now_s
        return Arrival(dt, new_simulator, teleported, recovered, first)
