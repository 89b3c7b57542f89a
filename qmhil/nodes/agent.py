"""The agent's logic (layer 3 of one vehicle): force estimate, admittance and QM force control.

Transport-free: inputs are the vehicle's telemetry, its F/T reading and the latest supervisor command;
outputs are the attitude + thrust setpoint for the autopilot and the arm's joint torques. A missing,
stale or non-finite input never reaches an actuator: the agent then holds its last safe output.

Every supervisor command passes the input gate first (:mod:`qmhil.nodes.gate`: stale, ``seq`` going back,
beyond the vehicle's force, a jump no redistribution explains, a contact point far from the end-effector).
A rejected command is counted (``AgentState.gate``) and the agent acts on the last accepted one while that
is fresh; without one it holds its last output (``AgentOutput.held``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qmhil._fastnew import fast_constructor
from qmhil.config import Scenario
from qmhil.control.qm_force import (
    ControllerOutput,
    ControllerState,
    QMForceController,
    Telemetry,
)
from qmhil.estimation import KalmanForceEstimator, KalmanForceParams, LowPassForceEstimator
from qmhil.nodes.gate import GateParams, GateState, SetpointGate
from qmhil.nodes.supervisor import VehicleCommand

__all__ = ["AgentLogic", "AgentState", "AgentOutput"]

Arr = NDArray[np.float64]
_ZERO3 = np.zeros(3)


@dataclass(frozen=True)
class AgentState:
    ctrl: ControllerState
    est: Any
    baseline: Any  # the paper's LPF on the same measurements (a shadow, for comparison only)
    last: ControllerOutput | None
    rejected_inputs: int = 0
    """Ticks held on invalid telemetry or a non-finite output (the gate counts the commands it rejects)."""
    gate: GateState = GateState()
    """The input gate's state: last accepted command, rejections by reason."""


@dataclass(frozen=True)
class AgentOutput:
    q_d_WB: Arr
    thrust_norm: float
    joint_torque_Nm: Arr
    f_hat_W: Arr
    f_lpf_W: Arr
    ctrl: ControllerOutput
    held: bool = False
    """The last output held: no usable input this tick (a stale, invalid or gated-out command)."""


class AgentLogic:
    def __init__(self, sc: Scenario, index: int) -> None:
        self.index = index
        self.vehicle = sc.vehicles[index]
        self.dt_s = 1.0 / sc.rates.agent_hz
        self.controller = QMForceController(self.vehicle, sc.agent, self.dt_s)
        e = sc.estimator
        self.kf = KalmanForceEstimator(KalmanForceParams(q_N2_s3=e.kf_process_noise, r_ft_N2=e.kf_ft_variance_N2,
                                                         dt_nominal_s=self.dt_s))
        self.lpf = LowPassForceEstimator(e.lpf_T_s)
        self.primary = self.kf if e.kind == "kf" else self.lpf
        self.gate = SetpointGate(GateParams.from_scenario(sc, index))
        self._n_tel = 13 + 2 * self.controller.n_arm  # the telemetry part of the controller's input vector

    def init_state(self, tm: Telemetry, cmd: VehicleCommand) -> AgentState:
        ctrl = self.controller.init_state(tm, cmd.f_e_d_W)
        f0 = np.asarray(cmd.f_e_d_W, dtype=float)
        kf = dataclasses.replace(self.kf.init_state(), f_W=f0.copy())
        lpf = dataclasses.replace(self.lpf.init_state(), y_W=f0.copy(), u_W=f0.copy())
        est, base = (kf, lpf) if self.primary is self.kf else (lpf, lpf)
        return AgentState(ctrl, est, base, None)

    def step(self, st: AgentState, tm: Telemetry, ft_S: Arr, cmd: VehicleCommand) -> tuple[AgentState, AgentOutput]:
        c = self.controller
        if cmd.mode == "idle":  # landed: level, motors idle, arm limp
            return st, self._idle(st, cmd)
        if cmd.mode == "free":  # off the object: no force, the end-effector tracks p_ref / v_ref
            cmd = dataclasses.replace(cmd, f_e_d_W=_ZERO3, a_o_W=_ZERO3, n_W=_ZERO3, v_o_W=_ZERO3)
        x = c.input_vector(tm, cmd)
        if not bool(np.isfinite(x[: self._n_tel]).all()):  # telemetry (the command is the gate's)
            return dataclasses.replace(st, rejected_inputs=st.rejected_inputs + 1), self._hold(st)
        c.kinematics(x)
        # the input gate (qmhil/nodes/gate.py): the command to act on, the held last accepted one, or none
        gate, use = self.gate.step(st.gate, cmd, tm.t_ns, c.qm.data.oMf[c.qm.ee_frame].translation)
        st = _with_gate(st, gate)
        if use is None:  # counted by the gate
            return st, self._hold(st)
        if use is not cmd:
            cmd, x = use, c.input_vector(tm, use)
        if not (bool(np.isfinite(x).all()) and math.isfinite(cmd.yaw_d_rad)):
            return dataclasses.replace(st, rejected_inputs=st.rejected_inputs + 1), self._hold(st)
        # the F/T reading in the world frame (the end-effector's rotation at this state)
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = c.R_ee.tolist()
        s0, s1, s2 = np.asarray(ft_S, dtype=float).reshape(3).tolist()
        z: list[float] | None = [r00 * s0 + r01 * s1 + r02 * s2, r10 * s0 + r11 * s1 + r12 * s2,
                                 r20 * s0 + r21 * s1 + r22 * s2]
        bad = 0
        if not (math.isfinite(z[0]) and math.isfinite(z[1]) and math.isfinite(z[2])):  # type: ignore[index]
            z, bad = None, 1
        est: Any
        base: Any
        if self.primary is self.kf:
            est, f, fdot = self.kf.step_floats(st.est, z, None, bad, self.dt_s)
            base, _, _ = self.lpf.step_floats(st.baseline, z, bad, self.dt_s)
            f_hat, f_lpf = est.f_W, base.y_W
        else:
            est, f, fdot = self.lpf.step_floats(st.est, z, bad, self.dt_s)
            base = est
            f_hat = f_lpf = est.y_W
        ctrl, out, valid = c.tick(st.ctrl, x, float(cmd.yaw_d_rad), f, fdot)
        if not valid:  # a NaN never reaches an actuator
            return dataclasses.replace(st, rejected_inputs=st.rejected_inputs + 1), self._hold(st)
        new = _new_agent_state(ctrl, est, base, out, st.rejected_inputs, st.gate)
        return new, _new_agent_output(out.q_d_WB, out.thrust_norm, out.joint_torque_Nm, f_hat, f_lpf, out, False)

    def _idle(self, st: AgentState, cmd: VehicleCommand) -> AgentOutput:
        yaw = float(cmd.yaw_d_rad)
        q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
        torque = np.zeros(self.controller.n_arm)
        return AgentOutput(q, 0.0, torque, np.zeros(3), np.zeros(3), st.last)  # type: ignore[arg-type]

    def _hold(self, st: AgentState) -> AgentOutput:
        last = st.last
        if last is None:
            raise RuntimeError("agent has no safe output yet")  # only before the first valid tick
        return AgentOutput(last.q_d_WB, last.thrust_norm, last.joint_torque_Nm, np.zeros(3), np.zeros(3), last,
                           held=True)


def _with_gate(st: AgentState, gate: GateState) -> AgentState:
    """``st`` with the gate's new state (the per-tick path: no dataclasses.replace)."""
    return _new_agent_state(st.ctrl, st.est, st.baseline, st.last, st.rejected_inputs, gate)



_new_agent_state = fast_constructor(AgentState)
_new_agent_output = fast_constructor(AgentOutput)
