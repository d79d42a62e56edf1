"""The interaction service's mode machine (services/interaction/modes.py), transition by transition."""
import numpy as np
import pytest

from services.interaction.modes import (
    BRAKED_REASON, NO_MODEL_REASON, NO_PREDICTION, RELEASED_REASON, WAITING_ROBOT_REASON, Facts, Mode, ModeMachine,
    StateTracker, decide_mode,
)

OK = Facts(has_model=True)


@pytest.mark.parametrize("facts, mode, reason", [
    (Facts(has_model=False), Mode.NO_MODEL, NO_MODEL_REASON),
    (Facts(has_model=False, refused="model m refused: x"), Mode.MODEL_REFUSED, "model m refused: x"),
    (Facts(has_model=True, source_problem="model server gone"), Mode.SOURCE_LOST, "model server gone"),
    (Facts(has_model=True, robot_known=False), Mode.WAITING_ROBOT, WAITING_ROBOT_REASON),
    (Facts(has_model=True, robot_problem="arm hash differs"), Mode.ROBOT_REFUSED, "model refused: arm hash differs"),
    (Facts(has_model=True, braked=True), Mode.BRAKED, BRAKED_REASON),
    (Facts(has_model=True, released=True), Mode.RELEASED, RELEASED_REASON),
    (Facts(has_model=True, settling=True), Mode.SETTLING, "settling"),
    (OK, Mode.GUIDING, ""),
])
def test_each_fact_decides_its_mode(facts, mode, reason):
    assert decide_mode(facts) == (mode, reason)


def test_the_first_matching_fact_wins():
    everything = Facts(has_model=True, source_problem="model server gone", robot_known=False, robot_problem="x",
                       braked=True, settling=True)
    assert decide_mode(everything)[0] is Mode.SOURCE_LOST
    assert decide_mode(Facts(has_model=True, robot_known=False, braked=True))[0] is Mode.WAITING_ROBOT
    assert decide_mode(Facts(has_model=True, robot_problem="x", braked=True))[0] is Mode.ROBOT_REFUSED
    assert decide_mode(Facts(has_model=True, braked=True, settling=True))[0] is Mode.BRAKED
    # switched off, the service holds whatever else is true (a program owns the target)
    assert decide_mode(Facts(has_model=True, released=True, braked=True, identifying=True))[0] is Mode.RELEASED
    # without a model nothing else is asked
    assert decide_mode(Facts(has_model=False, braked=True))[0] is Mode.NO_MODEL


def test_starting_holds_and_leaving_it_for_another_hold_is_no_hold_event():
    m = ModeMachine(settle_s=0.6)
    assert m.holding and m.mode is Mode.STARTING
    t = m.update(Facts(has_model=False))
    assert t.before is Mode.STARTING and t.after is Mode.NO_MODEL and not t.hold_event and not t.resumed
    assert m.holding and m.reason == NO_MODEL_REASON


def test_guiding_after_a_hold_resumes_and_a_hold_after_guiding_is_a_hold_event():
    m = ModeMachine(settle_s=0.6)
    m.update(Facts(has_model=False))
    t = m.update(OK)
    assert t.resumed and not t.hold_event and t.previous_reason == NO_MODEL_REASON and not m.holding
    t = m.update(Facts(has_model=True, source_problem="model server gone"))
    assert t.hold_event and not t.resumed and t.after is Mode.SOURCE_LOST and m.holding


def test_the_same_facts_again_change_nothing_and_a_new_reason_is_no_hold_event():
    m = ModeMachine(settle_s=0.6)
    m.update(OK)
    assert m.update(OK) is None
    m.update(Facts(has_model=True, robot_problem="a"))
    assert m.update(Facts(has_model=True, robot_problem="a")) is None
    t = m.update(Facts(has_model=True, robot_problem="b"))
    assert t is not None and not t.hold_event and m.reason == "model refused: b"


def test_settling_lasts_settle_s_from_the_settle_call():
    m = ModeMachine(settle_s=0.6)
    assert not m.settling(0.0)
    m.settle(10.0)
    assert m.settling(10.0) and m.settling(10.59) and not m.settling(10.6)
    m.update(Facts(has_model=True, settling=m.settling(10.1)))
    assert m.mode is Mode.SETTLING
    assert m.update(Facts(has_model=True, settling=m.settling(10.7))).resumed


def test_stale_is_always_a_hold_event_once_and_the_next_facts_decide_again():
    m = ModeMachine(settle_s=0.6)
    m.update(Facts(has_model=True, settling=True))         # holding already (settling)
    t = m.stale()
    assert t.hold_event and t.after is Mode.STALE and t.previous_reason == "settling"
    assert m.stale() is None                              # still stale: nothing new
    t = m.update(Facts(has_model=True, settling=True))    # a state again: the recovery settles
    assert t.after is Mode.SETTLING and not t.hold_event
    assert m.update(OK).resumed


def test_a_model_that_cannot_predict_holds_until_the_next_facts():
    m = ModeMachine(settle_s=0.6)
    m.update(OK)
    t = m.hold(Mode.PREDICT_FAILED, "model cannot predict: NaN")
    assert t.hold_event and m.mode is Mode.PREDICT_FAILED
    assert m.update(OK).resumed


def test_no_prediction_where_the_model_or_the_robot_is_not_settled():
    assert NO_PREDICTION == {Mode.STARTING, Mode.NO_MODEL, Mode.MODEL_REFUSED, Mode.WAITING_ROBOT,
                             Mode.ROBOT_REFUSED}
    # the model is evaluated (and reported) while braked, settling, stale or without its server
    assert not {Mode.BRAKED, Mode.SETTLING, Mode.SOURCE_LOST, Mode.STALE, Mode.GUIDING} & NO_PREDICTION


def test_state_tracker_tells_first_teleport_recovery_and_a_new_simulator():
    tr = StateTracker(state_timeout_s=0.5)
    e = np.zeros(2)
    assert not tr.stale(100.0)                            # nothing before the first state
    a = tr.arrive(0.0, 1.0, e)
    assert a.first and a.dt_s == 0.0 and not (a.teleported or a.recovered or a.new_simulator)
    a = tr.arrive(0.002, 1.002, e)
    assert not a.first and a.dt_s == pytest.approx(0.002) and not (a.teleported or a.recovered)
    a = tr.arrive(0.004, 1.004, np.array([0.0, 1.0]))
    assert a.teleported and not a.recovered
    assert not tr.stale(0.4) and tr.stale(0.6)
    a = tr.arrive(0.7, 1.006, np.array([0.0, 1.0]))
    assert a.recovered and not a.teleported
    a = tr.arrive(0.702, 0.0, np.array([0.0, 1.0]))
    assert a.new_simulator and a.dt_s == pytest.approx(-1.006)


def test_an_identification_moves_the_arm_without_a_hold_event_and_the_brakes_end_it():
    m = ModeMachine(settle_s=0.6)
    m.update(OK)
    t = m.update(Facts(has_model=True, identifying=True))
    assert t.after is Mode.IDENTIFYING and not t.hold_event and not t.resumed and not m.holding
    # the brakes outrank it (and a hold from it is a hold event); settling does not
    assert decide_mode(Facts(has_model=True, identifying=True, braked=True))[0] is Mode.BRAKED
    assert decide_mode(Facts(has_model=True, identifying=True, settling=True))[0] is Mode.IDENTIFYING
    assert m.update(Facts(has_model=True, braked=True)).hold_event
    m.update(Facts(has_model=True, identifying=True))
    t = m.update(OK)                                      # done: guiding again, nothing to log as a resume
    assert t.after is Mode.GUIDING and not t.resumed and not t.hold_event
