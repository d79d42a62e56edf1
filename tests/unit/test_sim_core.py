import numpy as np
import pytest

from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig, Simulator
from shared.ur5 import dh
from shared.ur5.params import TORQUE_LIMIT_NM

Q_A = np.array([0.5, -1.2, 2.0, -1.0, 0.3, 0.2])


def _settle(sim, pid, ticks):
    for _ in range(ticks):
        sim.step(pid.update(sim.q, sim.qd, sim.cfg.control_period_s))


def test_teleport_sets_posture_zero_velocity_and_epoch():
    sim = Simulator(SimConfig(arms=3))
    q = np.tile(Q_A, (3, 1))
    q[1] = np.nan
    moved = sim.teleport(q)
    assert moved.tolist() == [True, False, True]
    np.testing.assert_allclose(sim.q[0], Q_A)
    np.testing.assert_allclose(sim.q[1], SimConfig().initial_q_rad)
    assert (sim.qd == 0).all()
    assert sim.status()[:, 0].tolist() == [1, 0, 1]


def test_pid_settles_to_static_torque_with_payload():
    sim = Simulator(SimConfig(arms=2))
    sim.set_payload(np.array([[0.0, 0, 0, 0.05], [4.0, 0, 0, 0.05]]))
    pid = PidCore(PidConfig(), 2)
    sim.teleport(np.tile(Q_A, (2, 1)))
    pid.reset(q=sim.q.copy())
    _settle(sim, pid, 600)  # 1.2 s simulated
    assert np.abs(sim.qd).max() < 1e-3
    np.testing.assert_allclose(sim.q, np.tile(Q_A, (2, 1)), atol=1e-4)
    expected = np.vstack([dh.static_torque(Q_A, 0.0), dh.static_torque(Q_A, 4.0)])
    np.testing.assert_allclose(sim.measured_tau()[:, 1:5], expected[:, 1:5], atol=0.05)


def test_torque_saturates_at_ur5_limits():
    sim = Simulator(SimConfig())
    sim.step(np.full(6, 1000.0))
    np.testing.assert_allclose(sim.applied_tau[0], TORQUE_LIMIT_NM)
    np.testing.assert_allclose(sim.data.ctrl, TORQUE_LIMIT_NM)


def test_wrench_pushes_flange_in_its_direction():
    sim = Simulator(SimConfig())
    pid = PidCore(PidConfig(), 1)
    sim.teleport(Q_A[None])
    pid.reset(q=sim.q.copy())
    _settle(sim, pid, 300)
    start = dh.flange_position(sim.q[0])
    sim.set_wrench(np.array([[0.0, 0.0, -40.0, 0, 0, 0]]))  # push down
    for _ in range(5):
        sim.step(pid.update(sim.q, sim.qd, 0.002))
    moved = dh.flange_position(sim.q[0]) - start
    # The arm is not equally stiff in every direction, but it gives way mostly along the push.
    assert moved[2] < -1e-5
    assert -moved[2] / np.linalg.norm(moved) > 0.7
    assert sim.status()[0, 5] == 40.0


def test_sensor_noise_has_its_std_and_is_seeded():
    a = Simulator(SimConfig(torque_noise_std_nm=0.2, noise_seed=5))
    b = Simulator(SimConfig(torque_noise_std_nm=0.2, noise_seed=5))
    na = np.array([a.measured_tau() for _ in range(2000)])
    nb = np.array([b.measured_tau() for _ in range(2000)])
    np.testing.assert_array_equal(na, nb)
    assert abs(na.std() - 0.2) < 0.01


def test_brake_holds_posture_without_torque():
    sim = Simulator(SimConfig())
    sim.teleport(Q_A[None])
    sim.step(np.zeros(6))
    q = sim.q.copy()
    for _ in range(50):
        sim.brake()
    np.testing.assert_array_equal(sim.q, q)
    assert (sim.qd == 0).all() and (sim.applied_tau == 0).all() and sim.tick == 51
    from shared.codec import braked, wrench_norm
    assert braked(sim.status()).all() and (wrench_norm(sim.status()) == 0).all()
    sim.step(np.zeros(6))
    assert not braked(sim.status()).any()


def test_substeps_follow_control_period():
    sim = Simulator(SimConfig(physics_step_s=0.001, control_period_s=0.004))
    sim.step(np.zeros(6))
    assert sim.cfg.substeps == 4
    np.testing.assert_allclose(sim.data.time, 0.004)
    np.testing.assert_allclose(sim.sim_time_s, 0.004)


def test_prepared_step_is_bit_identical_to_a_plain_step():
    a, b = Simulator(SimConfig(arms=2)), Simulator(SimConfig(arms=2))
    rng = np.random.default_rng(7)
    for n in range(100):
        tau = rng.normal(scale=5.0, size=(2, 6))
        if n % 3 == 0:
            b.prepare()  # computed ahead while the torque is on its way
        a.step(tau)
        b.step(tau)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.qd, b.qd)


def test_attachment_hook_adds_mass_and_joint_forces(monkeypatch):
    from services.sim import attachments
    from shared.ur5.mjcf import Attachment

    class Weight(Attachment):
        """1 kg at the elbow frame's origin and a constant 2 Nm on joint 5."""
        name = "test_weight"

        def frame_xml(self, prefix):
            return {3: f'<body name="{prefix}weight"><inertial pos="0 0 0" mass="1" diaginertia="1e-4 1e-4 1e-4"/></body>'}

        def joint_forces(self, model, data, prefix):
            return np.array([0, 0, 0, 0, 2.0, 0])

    monkeypatch.setitem(attachments.SCENARIOS, "test_weight", Weight)
    plain, loaded = Simulator(SimConfig()), Simulator(SimConfig(scenario="test_weight"))
    q = Q_A[None]
    extra = loaded.static_torque(q, [[0, 0, 0, 0.05]]) - plain.static_torque(q, [[0, 0, 0, 0.05]])
    # 1 kg at DH frame 3 (the wrist-1 joint centre) loads joints 2 and 3 like a point mass there;
    # the external 2 Nm on joint 5 means the motor needs 2 Nm less.
    frames = dh.forward_frames(Q_A)
    lever = lambda j: np.cross(frames[j, :3, 2], frames[3, :3, 3] - frames[j, :3, 3])[2] * 9.81
    np.testing.assert_allclose(extra[0, 1:3], [lever(1), lever(2)], atol=1e-9)
    np.testing.assert_allclose(extra[0, 4], -2.0, atol=1e-9)
    with pytest.raises(ValueError, match="scenario"):
        SimConfig(scenario="nope")


def test_diverged_arm_is_recovered_at_its_last_posture():
    sim = Simulator(SimConfig(arms=2))
    sim.teleport(np.tile(Q_A, (2, 1)))
    sim.step(np.zeros((2, 6)))
    good = sim.q.copy()
    sim.step(np.zeros((2, 6)))
    sim.data.qvel[6] = np.nan  # arm 1 blows up
    bad = sim.diverged()
    assert bad.tolist() == [False, True]
    sim.recover(bad)
    assert np.isfinite(sim.q).all() and (sim.qd[1] == 0).all()
    np.testing.assert_allclose(sim.q[1], good[1], atol=1e-3)


def test_absurd_inputs_are_named():
    from shared.limits import payload_problem, rows_in_joint_limits, wrench_problem
    assert rows_in_joint_limits(np.array([[0.0] * 6, [np.nan] * 6, [7.0] + [0.0] * 5])).tolist() == [True, True, False]
    assert rows_in_joint_limits(np.array([[np.nan] + [0.0] * 5, [np.inf] * 6])).tolist() == [False, False]   # partly NaN, inf
    assert rows_in_joint_limits(np.zeros((3, 6))).tolist() == [True] * 3 and rows_in_joint_limits(np.zeros(6))
    assert payload_problem(np.array([[1e300, 0, 0, 0]])) and payload_problem(np.array([[1.0, 0, 0, 2.0]]))
    assert payload_problem(np.array([[5.0, 0, 0, 0.05], [np.nan] * 4])) is None
    assert wrench_problem(np.array([[1e5, 0, 0, 0, 0, 0]])) and wrench_problem(np.array([[0, 0, 0, 0, 0, 1e4]]))
    assert wrench_problem(np.array([[30.0, 0, 0, 0, 0, 0]])) is None
    from shared.limits import joint_torque_problem
    assert "joints [2]" in joint_torque_problem(np.array([[0, 1e308, 0, 0, 0, 0]]))
    assert joint_torque_problem(np.array([[0, 0, 0, 0, 0, -28.5]]))
    assert joint_torque_problem(np.array([[150.0, -150.0, 150.0, 28.0, -28.0, 28.0]])) is None   # the PID's saturation
