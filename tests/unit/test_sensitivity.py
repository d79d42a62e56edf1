"""lab.handling.sensitivity: the offline start-force rule (paper Fig. 5) against the closed loop."""
import numpy as np
import pytest

from lab.handling.common import DEFAULT_T
from lab.handling.sensitivity import sensitivity, start_force
from services.interaction.core import InteractionConfig, InteractionCore
from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig, Simulator
from shared.models import NominalModel


def test_start_force_by_hand():
    # r = (0.5, 0), a = (2, -1), T = (1.5, 0.5): joint 1 at f = (1.5 - 0.5) / 2 = 0.5, joint 2 at
    # f = (0.5 + 0) / 1 = 0.5 (a < 0: (T + r) / -a), the smaller of the two.
    assert start_force([0.5, 0.0], [2.0, -1.0], [1.5, 0.5]) == pytest.approx(0.5)
    assert start_force([0.5, 0.0], [2.0, -1.0], [1.5, 2.0]) == pytest.approx(0.5)   # joint 1 first
    assert start_force([0.5, 0.0], [4.0, -1.0], [1.5, 2.0]) == pytest.approx(0.25)
    assert start_force([2.0, 0.0], [1.0, 1.0], [1.5, 2.0]) == 0.0     # already above: it drifts
    assert start_force([0.0, 0.0], [0.0, 0.0], [1.0, 1.0]) == np.inf  # no lever on any joint


def test_offline_sensitivity_rule_matches_the_closed_loop():
    """Sim + PID + interaction core in-process, 1 kg payload, exact (nominal) model: a slow downward
    ramp at the flange starts the target at the force the offline rule predicts."""
    q0 = np.array([1.0, -1.2, 1.9, -1.5, 0.3, 0.2])
    model = NominalModel(1.0)
    predicted = sensitivity(model, q0, (0, 0, -1), DEFAULT_T, 1.0)[0]
    sim = Simulator(SimConfig(payload_kg=1.0))
    pid, core = PidCore(PidConfig(), 1), InteractionCore(InteractionConfig(), 1)
    sim.teleport(q0[None])
    dt = sim.cfg.control_period_s
    for _ in range(600):
        sim.step(pid.update(sim.q, sim.qd, dt))
    core.reset(sim.q)
    rate, force = 5.0, None
    for n in range(int(3 * predicted / rate / dt)):
        f = rate * n * dt
        sim.set_wrench(np.array([[0, 0, -f, 0, 0, 0]]))
        sim.step(pid.update(sim.q, sim.qd, dt))
        r = core.tick(sim.q, sim.qd, sim.measured_tau(), model.predict_torque(sim.q), dt)
        if r.active.any():
            force = f
            break
    assert force is not None
    assert force == pytest.approx(predicted, rel=0.03, abs=0.05)
