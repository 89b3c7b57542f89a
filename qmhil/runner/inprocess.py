"""``qmhil run``: supervisor, agents, autopilot cores and plant stepped in one process on a simulated clock.

Each node runs at its own rate (defaults 100/200/250/1000 Hz) on integer-nanosecond time; nothing reads
the wall clock except the real-time-factor measurement. The result is deterministic for a given scenario
and seed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_mocks.core.attitude import AttitudeState
from firmware_mocks.core.controller import ControllerState as ApState
from firmware_mocks.core.controller import controller_step
from qmhil.config import Scenario
from qmhil.control.qm_force import Telemetry
from qmhil.nodes.agent import AgentLogic, AgentState
from qmhil.nodes.autopilot import autopilot_params, hover_trim_torque_B
from qmhil.nodes.supervisor import ObjectEstimate, SupervisorLogic, VehicleCommand
from qmhil.plant import Plant, PlantState, VehicleSensors
from qmhil.recording.topics import RunTopics
from qmhil.runner.metrics import MetricsAccumulator

__all__ = ["RunResult", "run_scenario"]

Sink = Callable[[str, int, dict[str, Any]], None]


@dataclass
class RunResult:
    summary: dict[str, Any]
    final_state: PlantState


def _telemetry(s: VehicleSensors) -> Telemetry:
    return Telemetry(s.t_ns, s.q_WB, s.omega_B, s.p_WB, s.v_WB, s.theta, s.theta_dot)


def run_scenario(sc: Scenario, *, duration_s: float | None = None, progress: Callable[[float], None] | None = None,
                 sink: Sink | None = None) -> RunResult:
    """Run ``sc`` to its end (or ``duration_s``). ``sink(topic, t_ns, fields)`` receives the time series.

    Every message goes through one :class:`~qmhil.recording.topics.RunTopics` path to both the sink and the
    metrics, so the summary can be recomputed from the recording.
    """
    rng = np.random.default_rng(sc.random_seed)
    duration = sc.duration_s if duration_s is None else duration_s
    plant = Plant(sc)
    sup = SupervisorLogic(sc)
    agents = [AgentLogic(sc, i) for i in range(len(sc.vehicles))]
    ap_params = [autopilot_params(sc, i) for i in range(len(sc.vehicles))]
    n = len(sc.vehicles)
    m_arm = [len(v.links) for v in sc.vehicles]

    # t = 0: the allocation for holding the object at rest sets the grasp preload
    sup_state = sup.init_state()
    o0 = ObjectEstimate(0, np.asarray(sc.object.initial_position_W_m, float), np.zeros(3),
                        np.array([1.0, 0, 0, 0]), np.zeros(3))
    sup_state, cmds, alloc, ref, wrench = sup.step(sup_state, 0.0, o0)
    preload = np.array([-c.f_e_d_W for c in cmds])
    ps = plant.initial_state(preload)
    sensors, mocap = plant.sense(ps, rng)
    ag_states: list[AgentState] = [agents[i].init_state(_telemetry(sensors[i]), cmds[i]) for i in range(n)]
    ap_states = []
    for i in range(n):  # the run starts from a trimmed hover: each rate integrator holds its arm's moment
        tau_trim = hover_trim_torque_B(plant.vehicles[i].qm, ps.vehicles[i].q, ps.contacts[i].f_e_W)
        integ = np.linalg.solve(ap_params[i].attitude.inertia, tau_trim)
        ap_states.append(ApState(attitude=AttitudeState(integrator=integ)))
    motor = np.array([[0.0] * 4 for _ in range(n)])
    torque = np.zeros((n, max(m_arm)))
    setpoints = [(np.array([1.0, 0, 0, 0]), 0.0) for _ in range(n)]

    dt_ns = plant.dt_ns
    periods = {
        "supervisor": round(1e9 / sc.rates.supervisor_hz),
        "agent": round(1e9 / sc.rates.agent_hz),
        "autopilot": round(1e9 / sc.rates.autopilot_hz),
    }
    metrics = MetricsAccumulator(n)
    topics = RunTopics(plant, sink, metrics)
    steps = int(round(duration * 1e9 / dt_ns))
    wall0 = time.perf_counter()
    last_progress = 0
    commands: list[VehicleCommand] = cmds
    for k in range(steps):
        t_ns = k * dt_ns
        due_sup = t_ns % periods["supervisor"] == 0
        due_ag = t_ns % periods["agent"] == 0
        due_ap = t_ns % periods["autopilot"] == 0
        if due_sup or due_ag or due_ap:
            sensors, mocap = plant.sense(ps, rng)
        if due_sup:
            obj = ObjectEstimate(t_ns, mocap.p_W, mocap.v_W, mocap.q_WO, mocap.omega_W)
            t0 = time.perf_counter_ns()
            sup_state, commands, alloc, ref, wrench = sup.step(sup_state, t_ns * 1e-9, obj)
            solve_us = (time.perf_counter_ns() - t0) * 1e-3
            topics.supervisor(t_ns, ps, ref, alloc, wrench, solve_us, sup_state.behavior.m_hat)
        if due_ag:
            topics.contacts(t_ns, ps)
            for i in range(n):
                ag_states[i], out = agents[i].step(ag_states[i], _telemetry(sensors[i]), sensors[i].ft_S, commands[i])
                setpoints[i] = (out.q_d_WB, out.thrust_norm)
                torque[i, : m_arm[i]] = out.joint_torque_Nm
                topics.agent(t_ns, i, commands[i], out)
        if due_ap:
            for i in range(n):
                q_sp, thr = setpoints[i]
                ap_states[i], ao = controller_step(ap_states[i], sensors[i].q_WB, sensors[i].omega_B, thr, ap_params[i],
                                                   periods["autopilot"] * 1e-9, q_sp=q_sp)
                motor[i] = ao.motor_commands_u
        ps = plant.step(ps, motor, torque)
        topics.plant(k, ps)
        if progress is not None and k - last_progress >= 500:
            last_progress = k
            progress(ps.t_ns * 1e-9)
    wall = time.perf_counter() - wall0
    topics.end(ps.t_ns, duration_s=steps * dt_ns * 1e-9, wall_s=wall, steps=steps)
    summary = metrics.summary()
    return RunResult(summary, ps)
