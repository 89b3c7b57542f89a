"""``qmhil run``: supervisor, agents, autopilot cores and plant stepped in one process on a simulated clock.

Each node runs at its own rate (defaults 100/200/250/1000 Hz) on integer-nanosecond time; nothing reads
the wall clock except the real-time-factor measurement. The result is deterministic for a given scenario
and seed.
"""

from __future__ import annotations

import dataclasses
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
    """Run ``sc`` to its end (or ``duration_s``). ``sink(topic, t_ns, fields)`` receives the time series."""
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
    metrics = MetricsAccumulator(sc)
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
            metrics.on_supervisor(t_ns, ps, ref, alloc, solve_us, sup_state)
            if sink is not None:
                sink("supervisor/allocation", t_ns, {
                    "feasible": bool(alloc.feasible), "residual": float(alloc.residual),
                    "solve_us": solve_us, "wrench": wrench.tolist(), "m_hat": sup_state.behavior.m_hat,
                    "forces": alloc.forces_W.tolist(),
                })
                sink("object/reference", t_ns, {"p_W": ref.p_W.tolist(), "v_W": ref.v_W.tolist()})
        if due_ag:
            for i in range(n):
                ag_states[i], out = agents[i].step(ag_states[i], _telemetry(sensors[i]), sensors[i].ft_S, commands[i])
                setpoints[i] = (out.q_d_WB, out.thrust_norm)
                torque[i, : m_arm[i]] = out.joint_torque_Nm
                metrics.on_agent(t_ns, i, ps, commands[i], out)
                if sink is not None:
                    sink(f"vehicle/{i}/status", t_ns, {
                        "f_hat_W": out.f_hat_W.tolist(), "f_lpf_W": out.f_lpf_W.tolist(),
                        "f_d_W": commands[i].f_e_d_W.tolist(), "f_true_W": ps.contacts[i].f_e_W.tolist(),
                        "q_d": out.q_d_WB.tolist(), "thrust_norm": out.thrust_norm,
                        "sigma": out.ctrl.sigma, "omega_c": out.ctrl.omega_c,
                        "joint_torque": out.joint_torque_Nm.tolist(),
                        "acc_lpf_W": out.ctrl.acc_lpf_W.tolist(), "feedback_W": out.ctrl.feedback_W.tolist(),
                        "zeta_W": out.ctrl.zeta_W.tolist(), "e_p_W": (out.ctrl.p_e_W - out.ctrl.p_e_d_W).tolist(),
                    })
        if due_ap:
            for i in range(n):
                q_sp, thr = setpoints[i]
                ap_states[i], ao = controller_step(ap_states[i], sensors[i].q_WB, sensors[i].omega_B, thr, ap_params[i],
                                                   periods["autopilot"] * 1e-9, q_sp=q_sp)
                motor[i] = ao.motor_commands_u
        ps = plant.step(ps, motor, torque)
        metrics.on_plant(ps)
        if sink is not None and k % 10 == 0:
            sink("plant/truth", ps.t_ns, _truth(plant, ps))
        if progress is not None and k - last_progress >= 500:
            last_progress = k
            progress(ps.t_ns * 1e-9)
    wall = time.perf_counter() - wall0
    summary = metrics.summary(duration_s=steps * dt_ns * 1e-9, wall_s=wall)
    return RunResult(summary, ps)


def _truth(plant: Plant, ps: PlantState) -> dict[str, Any]:
    o = ps.object
    return {
        "object": {"p_W": o.p_W.tolist(), "v_W": o.v_W.tolist(), "q_WO": o.q_WO.tolist(), "mass_kg": o.mass_kg},
        "vehicles": [{"q": v.q.tolist(), "v": v.v.tolist(), "rotor_thrust_N": v.rotor_thrust_N.tolist()}
                     for v in ps.vehicles],
        "contacts": [dataclasses.asdict(c) | {"anchor_O": c.anchor_O.tolist(), "f_e_W": c.f_e_W.tolist()}
                     for c in ps.contacts],
        "slip_events": ps.slip_events, "contact_losses": ps.contact_losses,
    }
