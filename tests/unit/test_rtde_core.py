"""The RTDE endpoint's protocol and controller logic (services/rtde/core.py, protocol.py), without
sockets: packages in, packages out, as UR's RTDE guide specifies them."""
import struct

import numpy as np
import pytest

from services.rtde.core import (CB3_VERSION, E_SERIES_VERSION, JOINT_RUNNING, OUTPUTS, ROBOT_MODE, RUNTIME_PLAYING,
                                ArmTick, Controller, RtdeSession, Snapshot, dashboard_reply, rotation_vector)
from services.rtde.protocol import Cmd, PackageReader, ProtocolError, package, struct_of, unflatten
from shared.ur5 import dh

Q = np.array([0.3, -1.2, 1.4, -1.9, -1.5, 0.4])


def _tick(seq=1, q=Q, tau=None, braked=False):
    tau = dh.static_torque(q) if tau is None else tau
    return ArmTick(seq, seq * 0.002, np.asarray(q, float), np.full(6, 0.01), np.asarray(tau, float),
                   np.asarray(q, float) + 0.01, np.arange(6.0), braked)


def _replies(session, cmd, payload=b""):
    reader = PackageReader()
    return reader.feed(b"".join(session.handle(cmd, payload)))


def _setup_outputs(session, names, freq=500.0):
    ((cmd, body),) = _replies(session, Cmd.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", freq) + ",".join(names).encode())
    assert cmd == Cmd.CONTROL_PACKAGE_SETUP_OUTPUTS
    return body[0], body[1:].decode().split(",")


def test_packages_are_split_from_a_fragmented_stream_and_garbage_is_refused():
    stream = package(Cmd.CONTROL_PACKAGE_START) + package(Cmd.TEXT_MESSAGE, b"abc") + package(Cmd.CONTROL_PACKAGE_PAUSE)
    reader, got = PackageReader(), []
    for i in range(len(stream)):                       # one byte at a time
        got += reader.feed(stream[i:i + 1])
    assert got == [(Cmd.CONTROL_PACKAGE_START, b""), (Cmd.TEXT_MESSAGE, b"abc"), (Cmd.CONTROL_PACKAGE_PAUSE, b"")]
    with pytest.raises(ProtocolError):
        PackageReader().feed(b"\x00\x01U")              # a size below the header's
    with pytest.raises(ProtocolError):
        PackageReader().feed(b"\xff\xffU")              # larger than any package


def test_protocol_version_and_controller_version():
    s = RtdeSession(Controller(version=CB3_VERSION), 125.0)
    assert _replies(s, Cmd.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 3)) == [(Cmd.REQUEST_PROTOCOL_VERSION, b"\x00")]
    assert s.version == 1 and s.counts["refused"] == 1
    assert _replies(s, Cmd.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) == [(Cmd.REQUEST_PROTOCOL_VERSION, b"\x01")]
    ((cmd, body),) = _replies(s, Cmd.GET_URCONTROL_VERSION)
    assert struct.unpack(">IIII", body) == CB3_VERSION
    with pytest.raises(ProtocolError):
        s.handle(Cmd.REQUEST_PROTOCOL_VERSION, b"\x02")
    with pytest.raises(ProtocolError):
        s.handle(42, b"")


def test_output_setup_answers_types_and_refuses_unknown_fields_and_rates():
    s = RtdeSession(Controller(), 500.0)
    s.handle(Cmd.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
    rid, types = _setup_outputs(s, ["timestamp", "actual_q", "joint_mode", "robot_mode", "payload_cog", "runtime_state"])
    assert rid == 1 and types == ["DOUBLE", "VECTOR6D", "VECTOR6INT32", "INT32", "VECTOR3D", "UINT32"]
    rid, types = _setup_outputs(s, ["actual_q", "joint_torques_bogus"])
    assert rid == 0 and types == ["VECTOR6D", "NOT_FOUND"] and "joint_torques_bogus" in s.last_refusal
    rid, _ = _setup_outputs(s, ["actual_q"], freq=1000.0)          # above an e-Series' 500 Hz
    assert rid == 0 and "frequency" in s.last_refusal
    cb3 = RtdeSession(Controller(version=CB3_VERSION), 125.0)
    cb3.handle(Cmd.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
    assert _setup_outputs(cb3, ["actual_q"], freq=500.0)[0] == 0   # a CB3 sends at most 125 Hz
    assert _setup_outputs(cb3, ["actual_q"], freq=125.0)[0] == 1
    # version 1: no frequency in the request, no recipe id in the answer
    v1 = RtdeSession(Controller(), 500.0)
    ((_, body),) = _replies(v1, Cmd.CONTROL_PACKAGE_SETUP_OUTPUTS, b"actual_q,timestamp")
    assert body == b"VECTOR6D,DOUBLE" and 1 in v1.outputs


def test_data_packages_carry_the_tick_at_the_recipe_frequency():
    c = Controller()
    s = RtdeSession(c, 500.0)
    s.handle(Cmd.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
    names = ["timestamp", "actual_q", "actual_qd", "actual_moment", "target_q", "robot_mode", "joint_mode"]
    rid, types = _setup_outputs(s, names, freq=125.0)
    assert s.due(Snapshot(_tick(), c, None, 0.002), 1) == []        # not started: nothing
    assert _replies(s, Cmd.CONTROL_PACKAGE_START) == [(Cmd.CONTROL_PACKAGE_START, b"\x01")]
    sent = {t: s.due(Snapshot(_tick(t), c, None, 0.002), t) for t in range(1, 17)}
    assert [t for t, p in sent.items() if p] == [4, 8, 12, 16]      # 125 of 500 Hz: every 4th tick
    ((cmd, body),) = PackageReader().feed(sent[8][0])
    assert cmd == Cmd.DATA_PACKAGE and body[0] == rid
    values = dict(zip(names, unflatten(types, struct_of(types).unpack(body[1:]))))
    tick = _tick(8)
    assert values["timestamp"] == tick.sim_time_s
    np.testing.assert_array_equal(values["actual_q"], tick.q)
    np.testing.assert_array_equal(values["actual_qd"], tick.qd)
    np.testing.assert_array_equal(values["actual_moment"], tick.tau)
    np.testing.assert_array_equal(values["target_q"], tick.target_q)
    assert values["robot_mode"] == ROBOT_MODE["RUNNING"] and values["joint_mode"] == (JOINT_RUNNING,) * 6
    # braked: the arm is IDLE; paused: no packages
    braked = dict(zip(names, unflatten(types, struct_of(types).unpack(
        PackageReader().feed(s.due(Snapshot(_tick(20, braked=True), c, None, 0.002), 20)[0])[0][1][1:]))))
    assert braked["robot_mode"] == ROBOT_MODE["IDLE"]
    s.handle(Cmd.CONTROL_PACKAGE_PAUSE, b"")
    assert s.due(Snapshot(_tick(24), c, None, 0.002), 24) == []


def test_input_registers_are_claimed_by_one_connection_and_read_back():
    c = Controller()
    a, b = RtdeSession(c, 500.0), RtdeSession(c, 500.0)
    for s in (a, b):
        s.handle(Cmd.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
    ((_, body),) = _replies(a, Cmd.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_24,input_double_register_24")
    assert body == b"\x01INT32,DOUBLE"
    ((_, body),) = _replies(b, Cmd.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_24,input_int_register_25")
    assert body == b"\x00IN_USE,INT32" and "IN_USE" in b.last_refusal   # a second client, as a controller answers
    ((_, body),) = _replies(b, Cmd.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_48")   # past the 48 registers
    assert body == b"\x00NOT_FOUND"
    a.handle(Cmd.CONTROL_PACKAGE_START, b"")
    a.handle(Cmd.DATA_PACKAGE, b"\x01" + struct.pack(">id", 7, 2.5))
    assert c.inputs["input_int_register_24"] == 7 and c.inputs["input_double_register_24"] == 2.5
    snap = Snapshot(_tick(), c, None, 0.002)
    assert snap.value("input_int_register_24") == 7 and snap.value("input_double_register_24") == 2.5
    a.handle(Cmd.DATA_PACKAGE, b"\x01" + b"\x00" * 3)              # wrong size: refused, nothing written
    assert a.counts["refused"] == 1 and c.inputs["input_int_register_24"] == 7
    a.close()                                                       # the connection goes: registers free
    ((_, body),) = _replies(b, Cmd.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_24")
    assert body == b"\x01INT32"


def test_tcp_pose_speed_and_wrench_follow_the_arm():
    c = Controller()
    q = Q
    frames = dh.forward_frames(q)
    wrench = np.array([10.0, -5.0, 20.0, 1.0, 0.5, -0.3])           # pushed at the flange, base frame
    jac = np.vstack([dh.flange_jacobian(q), frames[:6, :3, 2].T])
    tau = dh.static_torque(q) - jac.T @ wrench                      # the joints hold gravity and the push
    snap = Snapshot(_tick(q=q, tau=tau), c, None, 0.002)
    pose = np.asarray(snap.value("actual_TCP_pose"))
    np.testing.assert_allclose(pose[:3], frames[6, :3, 3])
    angle = np.linalg.norm(pose[3:])
    axis = pose[3:] / angle
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rodrigues = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    np.testing.assert_allclose(rodrigues, frames[6, :3, :3], atol=1e-12)
    np.testing.assert_allclose(snap.value("actual_TCP_force"), wrench, atol=1e-9)
    np.testing.assert_allclose(snap.value("actual_TCP_speed")[:3], dh.flange_jacobian(q) @ np.full(6, 0.01))
    np.testing.assert_allclose(snap.value("actual_current_as_torque"), tau - dh.static_torque(q))
    np.testing.assert_allclose(np.asarray(snap.value("actual_current")) * c.torque_constant_nm_per_a, tau)
    # at rest the accelerometer reads +g, 9.82 m/s^2
    assert np.linalg.norm(snap.value("actual_tool_accelerometer")) == pytest.approx(9.82)


@pytest.mark.parametrize("axis_angle", [(0, 0, 1, 0.0), (1, 0, 0, np.pi), (0, 1, 1, np.pi - 1e-8), (1, 2, 3, 1.0)])
def test_rotation_vector_inverts_rodrigues(axis_angle):
    *axis, angle = axis_angle
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    r = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    v = rotation_vector(r)
    assert np.linalg.norm(v) == pytest.approx(angle, abs=1e-7)
    if angle > 0:
        assert abs(abs(v @ a) - angle) < 1e-6                      # the same axis (either sign at pi)


def test_every_output_field_has_a_value_of_its_type():
    c = Controller()
    snap = Snapshot(_tick(), c, np.zeros(6), 0.002)
    for name, (ur_type, _) in OUTPUTS.items():
        struct_of([ur_type]).pack(*(v if isinstance(v := snap.value(name), tuple) else (v,)))


def test_dashboard_commands_change_the_modes_a_program_reads():
    c = Controller(version=E_SERIES_VERSION)
    assert dashboard_reply("PolyscopeVersion", c)[0].startswith("URSoftware 5.23.0.0")
    assert dashboard_reply("power off", c) == ("Powering off", False)
    assert dashboard_reply("robotmode", c)[0] == "Robotmode: POWER_OFF"
    assert dashboard_reply("brake release", c)[0].startswith("Brake release failed")
    assert dashboard_reply("power on", c)[0] == "Powering on" and dashboard_reply("robotmode", c)[0] == "Robotmode: IDLE"
    assert dashboard_reply("brake release", c)[0] == "Brake releasing"
    assert dashboard_reply("play", c)[0] == "Failed to execute: play"           # no program loaded
    c.program_loaded = True
    assert dashboard_reply("play", c)[0] == "Starting program" and c.runtime_state == RUNTIME_PLAYING
    assert dashboard_reply("running", c)[0] == "Program running: true"
    assert dashboard_reply("stop", c)[0] == "Stopped" and dashboard_reply("programState", c)[0].startswith("STOPPED")
    assert dashboard_reply("is in remote control", c)[0] == "true"
    assert dashboard_reply("safetymode", c)[0] == "Safetymode: NORMAL"
    assert dashboard_reply("fly away", c)[0] == "could not understand: 'fly away'"
    assert dashboard_reply("quit", c) == ("Disconnected", True)
