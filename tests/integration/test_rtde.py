"""The RTDE endpoint under UR's own client, ``ur_rtde``, on a real-time stack over loopback, on an
e-Series (ur5, 500 Hz) and a CB3 (ur5_cb3, 125 Hz) arm:

- RTDEReceiveInterface and DashboardClient read the arm as they read a controller, and what they read
  is the Zenoh STATE of the same ticks;
- an unmodified ur_rtde program (lab/rtde_example.py: RTDEControlInterface.moveJ, a servoJ loop,
  teachMode while the virtual human pushes, endTeachMode) moves the arm, is hand-guided by the
  interaction service and holds where it was left;
- bad requests get a controller's answers.

Each test listens on a loopback address of its own (ur_rtde's RTDE port is fixed at 30004)."""
import json
import socket
import struct
import subprocess
import sys

import numpy as np
import pytest

from lab.harness import StatsWatch
from lab.rtde_example import HOME
from services.virtual_human.core import PushConfig
from services.virtual_human.main import push
from services.rtde.main import TORQUE_CONSTANT_NM_PER_A
from services.rtde.protocol import Cmd, PackageReader, package
from shared import codec, keys
from shared.codec import Kind
from shared.config import REPO_ROOT
from shared.stack_client import StackClient, wait_alive

pytestmark = pytest.mark.integration
Q0 = np.array([0.4, -1.3, 1.5, -1.7, -1.4, 0.3])


def _stack(services, session, sid, profile, host):
    services("services.sim", "--sampler-id", sid, "--clock-mode", "realtime", "--profile", profile, name=f"sim-{sid}")
    services("services.pid", "--sampler-id", sid, "--profile", profile, name=f"pid-{sid}")
    rtde = services("services.rtde", "--sampler-id", sid, "--host", host, name=f"rtde-{sid}")
    for key in (keys.sim_alive(sid), keys.pid_alive(sid), keys.rtde_alive(sid)):
        wait_alive(session, key, 60)
    return rtde


def _read(host, samples, tmp_path, *extra):
    out = tmp_path / f"read-{host}.jsonl"
    run = subprocess.run([sys.executable, "-m", "lab.rtde_read", "--host", host, "--samples", str(samples),
                          "--out", str(out), *extra], cwd=REPO_ROOT, capture_output=True, text=True, timeout=90)
    assert run.returncode == 0, run.stderr[-3000:]
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    return lines[-1], lines[:-1]


@pytest.mark.parametrize("profile,host,major,step_s", [("ur5", "127.0.0.21", 5, 0.002), ("ur5_cb3", "127.0.0.22", 3, 0.008)])
def test_ur_rtde_reads_the_state_stream_of_the_same_ticks(services, session, tmp_path, profile, host, major, step_s):
    sid = f"rt{major}"
    _stack(services, session, sid, profile, host)
    client = StackClient(session, sid, keep_states=True)
    client.wait_state(timeout_s=30)
    client.teleport(Q0[None])
    client.wait_state(timeout_s=30, predicate=lambda m: m["status"][0, codec.STATUS_EPOCH] >= 1)
    summary, rows = _read(host, 200, tmp_path)
    # The Zenoh states the stack published meanwhile, by simulator time.
    states = {}
    while not client.kept.empty():
        m = codec.decode(client.kept.get(), Kind.STATE)
        states[round(m.sim_time_s, 9)] = m
    head = summary["summary"]
    assert head["polyscope"].startswith(f"{major}.") and head["robotmode"] == "Robotmode: RUNNING", head
    assert head["connected"] and summary["ticks"] == len(rows) >= 150, summary
    # ur_rtde took the controller's rate from its version: one package per tick of the profile
    assert summary["smallest_step_s"] == pytest.approx(step_s), summary
    matched = [(r, states[round(r["timestamp"], 9)]) for r in rows if round(r["timestamp"], 9) in states]
    assert len(matched) >= 0.9 * len(rows), (len(matched), len(rows))
    for row, m in matched:
        np.testing.assert_array_equal(row["actual_q"], m["q"][0])          # the same float64: well within a count
        np.testing.assert_array_equal(row["actual_qd"], m["qd"][0])
        np.testing.assert_allclose(np.asarray(row["actual_current"]) * TORQUE_CONSTANT_NM_PER_A, m["tau"][0],
                                   rtol=1e-12, atol=1e-12)
        # RUNNING, or IDLE at a tick where the simulator's brakes held the arm (a torque stream late under load)
        held = bool(codec.braked(m["status"][0]))
        assert (row["robot_mode"], row["joint_mode"]) == ((5, [255] * 6) if held else (7, [253] * 6))
        assert row["safety_mode"] == 1
    # at rest at Q0 (the teleport): the current-based wrench is within the sensing's band, the pose is Q0's
    last = rows[-1]
    np.testing.assert_allclose(last["actual_q"], Q0, atol=2e-3)
    assert np.linalg.norm(last["actual_TCP_force"][:3]) < 60.0


SETTINGS = {"ur5": "deploy/config/handling.toml", "ur5_cb3": "deploy/config/handling-ur5_cb3.toml"}


@pytest.mark.parametrize("profile,host,rate_hz", [("ur5", "127.0.0.24", 500), ("ur5_cb3", "127.0.0.25", 125)])
def test_a_ur_rtde_program_moves_servos_and_is_hand_guided(services, session, tmp_path, profile, host, rate_hz):
    sid = f"rp{rate_hz}"
    services("services.interaction", "--sampler-id", sid, "--model-source", "nominal", "--settings",
             REPO_ROOT / SETTINGS[profile], name=f"interaction-{sid}")
    _stack(services, session, sid, profile, host)
    wait_alive(session, keys.interaction_alive(sid), 90)
    rtde_stats = StatsWatch(session, keys.rtde_stats(sid))
    guiding = StatsWatch(session, keys.interaction_stats(sid))
    client = StackClient(session, sid, keep_states=True)
    out = tmp_path / "guided.jsonl"
    program = subprocess.Popen([sys.executable, "-m", "lab.rtde_example", "--host", host, "--rate-hz", str(rate_hz),
                                "--teach-s", "8", "--out", str(out)], cwd=REPO_ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        # while the program is in teach mode and the interaction service guides: a 30 N push along +y
        rtde_stats.wait(lambda s: s["teach_mode"], timeout_s=90)
        guiding.wait(lambda s: s["mode"] == "guiding", timeout_s=20)
        report = push(session, PushConfig(sampler_id=sid, arm=0, direction=(0.0, 1.0, 0.0), force_n=30.0,
                                          delay_s=0.1, hold_s=1.0, after_s=1.0))
        stdout, stderr = program.communicate(timeout=90)
    finally:
        if program.poll() is None:
            program.kill()
            program.communicate()
    assert program.returncode == 0, stderr[-3000:]
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["moveJ"] and summary["teachMode"] and summary["endTeachMode"] and summary["program_running"], summary
    # moveJ reached HOME: within the PID's hold band on the friction arm (its integral deadband)
    np.testing.assert_allclose(summary["after_moveJ_q"], HOME, atol=5e-3)
    # the servoJ loop swung the base 0.1 rad
    assert 0.08 < summary["servo_peak_rad"] < 0.12, summary
    # teach mode: the push moved the flange (the learned guiding is the freedrive); the force was seen
    assert report["along_push_final_m"] > 0.01 and summary["teach_travel_m"] > 0.01, (report, summary)
    assert summary["teach_peak_force_n"] > 10.0, summary
    # endTeachMode: held where the person left it
    assert summary["held_drift_rad"] < 2e-3, summary
    s = rtde_stats.wait(lambda s: not s["program_running"], timeout_s=20)
    assert s["guiding_switches"] >= 2 and s["last_program_stop"] == "stopScript", s
    assert guiding.wait(timeout_s=10, fresh=True)["mode"] == "guiding off"
    # what the program recorded is the Zenoh STATE of the same ticks
    states = {}
    while not client.kept.empty():
        m = codec.decode(client.kept.get(), Kind.STATE)
        states[round(m.sim_time_s, 9)] = m["q"][0]
    rows = [r for r in map(json.loads, out.read_text().splitlines()) if r["one_tick"]]
    matched = [(r, states[round(r["t"], 9)]) for r in rows if round(r["t"], 9) in states]
    assert len(rows) >= 100 and len(matched) >= 0.9 * len(rows), (len(matched), len(rows))
    for row, q in matched:
        np.testing.assert_array_equal(row["q"], q)


def test_bad_requests_get_a_controllers_answers(services, session, tmp_path):
    sid, host = "rtbad", "127.0.0.23"
    rtde = _stack(services, session, sid, "ur5", host)
    stats = StatsWatch(session, keys.rtde_stats(sid))
    # An unknown field: ur_rtde raises what it raises on a controller (NOT_FOUND).
    run = subprocess.run([sys.executable, "-c", f"import rtde_receive; rtde_receive.RTDEReceiveInterface('{host}', "
                          "-1.0, ['actual_q', 'joint_torques'])"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
    assert run.returncode != 0 and "joint_torques" in run.stderr and "not found by the controller" in run.stderr, run.stderr

    def connect():
        s = socket.create_connection((host, 30004), timeout=5)
        s.sendall(package(Cmd.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)))
        return s, PackageReader()

    def ask(conn, cmd, payload=b""):
        s, reader = conn
        s.sendall(package(cmd, payload))
        got = []
        while not any(c == cmd for c, _ in got):
            got += reader.feed(s.recv(4096))
        return [b for c, b in got if c == cmd][-1]

    a, b = connect(), connect()
    assert ask(a, Cmd.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_24,input_double_register_24") == b"\x01INT32,DOUBLE"
    # a second controlling client: the registers are IN_USE (ur_rtde refuses to go on), its recipe id 0
    assert ask(b, Cmd.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_24") == b"\x00IN_USE"
    # a rate above the controller's: no recipe
    assert ask(b, Cmd.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", 2000.0) + b"actual_q")[0] == 0
    # garbage: that connection is closed, the endpoint goes on
    b[0].sendall(b"\x00\x01\x00garbage")
    b[0].settimeout(5)
    assert b[0].recv(4096) is not None
    a[0].close()
    b[0].close()
    s = stats.wait(lambda s: s["rejected_total"] >= 1 and s["refused"] >= 3, timeout_s=20)
    assert rtde.alive() and s["rtde_connections"] >= 3, s
    # the first client gone, its registers are free again
    c = connect()
    assert ask(c, Cmd.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_24") == b"\x01INT32"
    c[0].close()
