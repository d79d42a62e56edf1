"""ur_rtde's control program as the RTDE endpoint carries it out (services/rtde/program.py): the
register handshake, the moves it makes of the commands, and what it refuses."""
import numpy as np
import pytest

from services.rtde.core import Controller, flange_pose
from services.rtde.program import (DONE, MAX_JOINT_SPEED_RADPS, MOVEJ, READY, SERVOJ, SPEEDJ, STOPJ, TEACH_MODE,
                                   END_TEACH_MODE, ControlProgram, is_rtde_control_script, register_offset)

Q0 = np.array([0.0, -1.5708, 0.0, -1.5708, 0.0, 0.0])
DT = 0.002


def _command(c, cmd, doubles=(), ints=(), offset=0):
    c.inputs[f"input_int_register_{offset}"] = cmd
    for i, v in enumerate(doubles):
        c.inputs[f"input_double_register_{i + offset}"] = float(v)
    for i, v in enumerate(ints, start=1):
        c.inputs[f"input_int_register_{i + offset}"] = int(v)


def _run(prog, c, ticks, q=None, signals=None):
    """Tick the program with an arm that follows its target exactly; the steps (and, into
    signals, output_int_register_0 after each tick)."""
    out = []
    for _ in range(ticks):
        here = prog.target if q is None else q
        out.append(prog.tick(c, here, np.zeros(6), flange_pose))
        if signals is not None:
            signals.append(c.output_int[prog.offset])
    return out


def test_movej_runs_one_trapezoid_and_answers_done_then_ready():
    c, prog = Controller(), ControlProgram(DT)
    prog.start(c, Q0)
    assert c.output_int[0] == READY
    goal = Q0 + np.array([0.8, -0.2, 0.5, 0.0, -0.4, 0.1])
    _command(c, MOVEJ, [*goal, 1.0, 2.0], [0])
    signals = []
    steps = _run(prog, c, 800, signals=signals)
    targets = np.array([s.target for s in steps])
    lead = np.abs(targets[:, 0] - Q0[0])
    speed = np.diff(lead) / DT
    assert speed.max() == pytest.approx(1.0, abs=1e-6) and (np.diff(lead) >= -1e-12).all()
    # 0.8 rad at 1 rad/s, 2 rad/s^2: 0.8 / 1 + 1 / 2 = 1.3 s; the arm still at once: done then
    at_goal = int(np.argmax(np.all(targets == goal, axis=1)))       # step i is at (i + 1) ticks
    assert (at_goal + 1) * DT == pytest.approx(1.3, abs=1.5 * DT)
    assert set(signals[:at_goal]) == {READY} and signals.index(DONE) in (at_goal, at_goal + 1)
    np.testing.assert_allclose(targets[-1], goal)
    # the joints move together: every joint's share of its way is the lead joint's
    share = (targets - Q0) / (goal - Q0 + (goal == Q0))
    np.testing.assert_allclose(share[:, [1, 2, 4, 5]], np.repeat(share[:, :1], 4, axis=1), atol=1e-12)
    _command(c, 0)
    _run(prog, c, 1)
    assert c.output_int[0] == READY


def test_servoj_is_taken_every_tick_no_faster_than_the_joints_turn():
    c, prog = Controller(), ControlProgram(DT)
    prog.start(c, Q0)
    far = Q0 + np.array([1.0, 0, 0, 0, 0, 0])
    _command(c, SERVOJ, [*far, 0.5, 0.5, 0.002, 0.1, 300])
    steps = _run(prog, c, 10)
    assert c.output_int[0] == READY                      # real time: never "done"
    assert steps[-1].target[0] - Q0[0] == pytest.approx(10 * MAX_JOINT_SPEED_RADPS * DT)
    near = Q0 + 0.001
    _command(c, SERVOJ, [*near, 0.5, 0.5, 0.002, 0.1, 300])
    np.testing.assert_allclose(_run(prog, c, 30)[-1].target, near)


def test_speedj_ramps_and_stopj_brings_it_to_rest():
    c, prog = Controller(), ControlProgram(DT)
    prog.start(c, Q0)
    _command(c, SPEEDJ, [0.2, 0, 0, 0, 0, 0, 1.0, 0.002])
    _run(prog, c, 400)                                   # 0.2 s to reach 0.2 rad/s at 1 rad/s^2
    assert prog.speed_now[0] == pytest.approx(0.2)
    before = prog.target[0]
    _command(c, STOPJ, [2.0], [0])
    steps = _run(prog, c, 100)
    assert c.output_int[0] == DONE and not prog.speed_now.any()
    # from 0.2 rad/s at 2 rad/s^2: 0.1 s and 0.01 rad to rest
    assert steps[-1].target[0] - before == pytest.approx(0.01, abs=1e-3)


def test_teach_mode_waits_for_guiding_publishes_no_target_and_end_holds_where_the_arm_is():
    c, prog = Controller(), ControlProgram(DT)
    prog.start(c, Q0)
    _command(c, TEACH_MODE)
    (step,) = _run(prog, c, 1)
    assert step.guiding is True and step.target is None and c.output_int[0] == READY
    assert _run(prog, c, 5)[-1].target is None           # the person moves the arm, nobody else
    prog.guiding_switched(c, True)
    assert c.output_int[0] == DONE
    _command(c, 0)
    _run(prog, c, 1, q=Q0)
    moved = Q0 + 0.3
    _command(c, END_TEACH_MODE)
    (step,) = _run(prog, c, 1, q=moved)
    assert step.guiding is False
    prog.guiding_switched(c, True)
    np.testing.assert_allclose(_run(prog, c, 1, q=moved)[-1].target, moved)
    # no interaction service to guide: teach mode stops the program with the reason
    c2, p2 = Controller(), ControlProgram(DT)
    p2.start(c2, Q0)
    _command(c2, TEACH_MODE)
    _run(p2, c2, 1)
    assert p2.guiding_switched(c2, False, "no interaction service").stopped == "no interaction service"
    assert not p2.running


@pytest.mark.parametrize("cmd, doubles, why", [
    (MOVEJ, [7.0, 0, 0, 0, 0, 0, 1.0, 1.0], "outside the joint limits"),
    (SERVOJ, [np.nan, 0, 0, 0, 0, 0, 1.0, 1.0, 0.002, 0.1, 300], "outside the joint limits"),
    (3, [], "command 3 is not implemented"),                    # moveL: refused, the program stops
])
def test_what_the_program_refuses_stops_it_with_the_reason(cmd, doubles, why):
    c, prog = Controller(), ControlProgram(DT)
    prog.start(c, Q0)
    _command(c, cmd, doubles, [0])
    (step,) = _run(prog, c, 1)
    assert why in step.stopped and not prog.running
    assert _run(prog, c, 1)[0].target is None             # a stopped program asks nothing


def test_async_movej_reports_progress_in_register_2_and_the_upper_range_offset():
    c, prog = Controller(), ControlProgram(DT, offset=24)
    prog.start(c, Q0)
    goal = Q0 + 0.2
    _command(c, MOVEJ, [*goal, 1.0, 2.0], [1], offset=24)
    _run(prog, c, 1)
    assert c.output_int[24] == DONE and c.output_int[26] & 32768     # answered at once, running
    _command(c, 0, offset=24)
    _run(prog, c, 600)
    assert c.output_int[24] == READY and not c.output_int[26] & 32768 and c.output_int[26] >> 24 == 1
    np.testing.assert_allclose(prog.target, goal)


def test_the_control_script_is_recognised_with_its_register_offset():
    script = "def rtde_control():\n    global reg_offset_float = 24\n    global reg_offset_int = 24\n" \
             "    textmsg(\"RTDE Control Script Loaded\")\nend\n"
    assert is_rtde_control_script(script) and register_offset(script) == 24
    assert not is_rtde_control_script("def prog():\n  movej([0,0,0,0,0,0])\nend\n")
