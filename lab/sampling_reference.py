"""A dataset sampled in one process: the simulator core, the PID core and the episodes of the
sampler (services/sim/sampling.py) stepped in one loop, no Zenoh, no collector.

It is two things: the baseline the services are measured against (benchmarks/bench_collect.py: the
same settle rule, the same K), and the reference their rows must equal bit for bit
(tests/integration/test_collector_integration.py), since a row is a function of the configuration
alone: the PID restarts an arm's loop at each teleport and integrates with the control period, as the
PID service does (PidCore.on_state).
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from services.collector.core import CollectorConfig, plan, settle_rule
from services.pid.core import PidConfig, PidCore
from services.sim.core import SimConfig
from services.sim.parts import simulator
from services.sim.sampling import Assignment, Episodes, start_due
from shared.codec import STATUS_PAYLOAD

TOKEN = 1


def sample_in_process(cfg: CollectorConfig, sim_cfg: SimConfig = SimConfig(), arms: int = 64,
                      pid_cfg: PidConfig | None = None, ids=None, timing: dict | None = None) -> tuple[dict, float]:
    """(rows, wall s of the loop, models built): rows maps posture id -> dict(q, tau, tau_static,
    settle_ticks, settled, payload, approach) for every posture of cfg's plan (or the ids given),
    sampled by `arms` arms of one simulator (in models of SimConfig.arms_per_model arms, as the
    simulator service holds them)."""
    q_plan, pay_plan, approach = plan(cfg)
    todo = list(range(len(q_plan)) if ids is None else ids)
    return sample_assignments(q_plan, pay_plan, approach, settle_rule(cfg), sim_cfg, arms, pid_cfg, todo, timing)


def sample_assignments(q_rows, payload_rows, approach, rule, sim_cfg: SimConfig = SimConfig(), arms: int = 64,
                       pid_cfg: PidConfig | None = None, ids=None, timing: dict | None = None) -> tuple[dict, float]:
    """As sample_in_process, for explicit rows: posture id i is (q_rows[i], payload_rows[i],
    approach[i]) under the settle rule (shared.sampling.SettleRule); its id is also its noise key.
    timing, when given, gets the loop's wall_s and cpu_s (the models built before are not in them)."""
    sim_cfg = replace(sim_cfg, arms=arms, clock_mode="lockstep")
    pid_cfg = pid_cfg or PidConfig(profile=sim_cfg.profile)
    q_plan, pay_plan = np.asarray(q_rows, float), np.asarray(payload_rows, float)
    todo = list(range(len(q_plan)) if ids is None else ids)
    sim, pid = simulator(sim_cfg), PidCore(pid_cfg, arms)
    ep = Episodes(arms, sim_cfg.control_period_s, sim_cfg.sampling_queue_depth, friction=sim_cfg.robot.has_friction)
    ep.set_job(TOKEN, rule)
    period = sim_cfg.control_period_s
    rows, nxt = {}, 0

    def refill():
        nonlocal nxt
        while nxt < len(todo) and ep.free_slots() > 0:
            i = todo[nxt]
            ep.add(Assignment(i, q_plan[i], pay_plan[i], TOKEN, int(approach[i])))
            nxt += 1

    refill()
    epochs = sim.teleport_epoch.copy()
    tau_meas = sim.measured_tau()   # the state of tick 0, as the service publishes it
    tau = pid.on_state(sim.measured_q(), sim.qd.copy(), np.zeros(arms, bool), 0.0, sim.status()[:, STATUS_PAYLOAD])
    t0, c0 = time.perf_counter(), time.process_time()      # the loop only (the models are built)
    while len(rows) < len(todo):
        sim.step(tau)
        tau_meas = sim.measured_tau()
        # The service's order: start due episodes at the boundary, publish (here: the PID's turn),
        # then observe the published state.
        start_due(sim, ep)
        moved = sim.teleport_epoch != epochs
        epochs = sim.teleport_epoch.copy()
        q_meas = sim.measured_q()
        tau = pid.on_state(q_meas, sim.qd.copy(), moved, period, sim.status()[:, STATUS_PAYLOAD])
        fin = ep.observe(q_meas, sim.qd, tau_meas, sim.applied_tau)
        if len(fin):
            static = sim.static_torque(fin.q, fin.payload)
            for j in range(len(fin)):
                rows[int(fin.posture_id[j])] = dict(q=fin.q[j], tau=fin.tau[j], tau_static=static[j],
                                                    settle_ticks=int(fin.ticks[j]), settled=bool(fin.settled[j]),
                                                    payload=fin.payload[j], approach=int(fin.approach[j]), band=fin.band[j])
        refill()
    wall = time.perf_counter() - t0
    if timing is not None:
        timing.update(wall_s=wall, cpu_s=time.process_time() - c0)
    return rows, wall
