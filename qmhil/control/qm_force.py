"""Per-vehicle force control: admittance (12) and QM force control (13), (20)-(21) (CONTROL.md).

The agent cannot command base torques on a real autopilot: τ_L^d becomes an attitude setpoint (its
direction, with the desired yaw) plus a normalised collective thrust (its magnitude through the
thrust curve), and the arm's joint torques realise the rest of (21) given the measured base motion.

Pure: :class:`QMForceController` holds parameters (the agent's own model of its vehicle, with its
inertia error, and the gains); :meth:`QMForceController.step` maps (state, inputs) → (state, outputs).
A tick is Pinocchio's calls (:meth:`QMForceController.kinematics`) then one compiled kernel for all the
arithmetic (:meth:`QMForceController.tick`, qmhil/control/_kernel.py: the decomposition's block algebra
and the laws below); the agent calls the two directly.

Sign note (ours): the cross term enters the end-effector acceleration as ``+γ(e_f + ε∫e_f)``, the sign
that makes V̇2 of Theorem 1 cancel the ė_pᵀK_o(e_f + εe_fI) term (paper eq. (18)); the text of (13) as
extracted shows a minus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qmhil._fastnew import fast_constructor
from qmhil.config import AgentGains, VehicleConfig
from qmhil.control import _kernel as K
from qmhil.model.qm import Decomposition, QMModel, build_qm_model, decompose, model_terms
from qmhil.model.rotors import RotorLayout, rotor_layout

__all__ = [
    "Telemetry",
    "ForceSetpoint",
    "ControllerState",
    "ControllerOutput",
    "QMForceController",
    "zyx_rates_from_body_rates",
]

Arr = NDArray[np.float64]


@dataclass(frozen=True)
class Telemetry:
    """What the agent knows of its vehicle: autopilot telemetry plus the arm's encoders."""

    t_ns: int
    q_WB: Arr  # attitude (w, x, y, z), body FRD → world NED
    omega_B: Arr  # body rates, rad/s
    p_WB: Arr  # base position NED, m
    v_WB: Arr  # base velocity NED, m/s
    theta: Arr  # arm joint angles, rad
    theta_dot: Arr  # arm joint rates, rad/s


@dataclass(frozen=True)
class ForceSetpoint:
    """From the supervisor: the desired contact force and where the contact point is."""

    f_e_d_W: Arr  # desired force of the object on the end-effector, N (= −f_o,i)
    p_o_W: Arr  # undeformed contact point on the object, m
    v_o_W: Arr  # its velocity, m/s
    a_o_W: Arr  # its acceleration, m/s²
    yaw_d_rad: float
    n_W: Arr  # inward contact normal (unit, world)
    p_ref_W: Arr  # where the contact point should be (object reference pose), m
    v_ref_W: Arr  # its velocity, m/s


@dataclass(frozen=True)
class ControllerState:
    p_e_d_W: Arr  # admittance target for the end-effector
    int_e_f: Arr  # ∫ e_f dt
    lpf_acc: Arr  # LPF_ωc(σ) of p̈̂_e^d
    f_d_prev: Arr  # previous desired force (for ḟ_e^d)
    fdot_d: Arr  # filtered ḟ_e^d
    phi_dot_prev: Arr  # previous base ZYX-rate vector (roll, pitch, yaw order) for φ̈
    phi_ddot: Arr  # filtered φ̈
    thrust_N: float  # last commanded collective thrust
    d_nom_W: Arr  # nominal centroid → end-effector vector the sub-task ζ(r) holds


@dataclass(frozen=True)
class ControllerOutput:
    q_d_WB: Arr  # attitude setpoint (w, x, y, z)
    thrust_norm: float  # collective thrust, 0..1
    thrust_N: float
    joint_torque_Nm: Arr
    e_f_W: Arr
    p_e_W: Arr
    p_e_d_W: Arr
    sigma: float
    omega_c: float
    tau_L_d_W: Arr
    acc_lpf_W: Arr  # LPF_ωc(σ)(p̈̂_e^d)
    feedback_W: Arr  # −β ė_p − k_p e_p
    zeta_W: Arr  # posture sub-task ζ(r)


def zyx_rates_from_body_rates(rpy: Arr, omega_B: Arr) -> Arr:
    """[roll_dot, pitch_dot, yaw_dot] from body rates (ZYX Euler kinematics)."""
    roll, pitch = float(rpy[0]), float(rpy[1])
    p, q, r = float(omega_B[0]), float(omega_B[1]), float(omega_B[2])
    sr, cr = math.sin(roll), math.cos(roll)
    cp = math.cos(pitch)
    cp = cp if abs(cp) > 1e-6 else math.copysign(1e-6, cp)
    tp = math.sin(pitch) / cp
    return np.array([p + (q * sr + r * cr) * tp, q * cr - r * sr, (q * sr + r * cr) / cp])


class QMForceController:
    """Layer 3 for one vehicle. ``dt_s`` is the agent period."""

    def __init__(self, vehicle: VehicleConfig, gains: AgentGains, dt_s: float) -> None:
        self.vehicle = vehicle
        self.gains = gains
        self.dt_s = dt_s
        self.qm: QMModel = build_qm_model(vehicle, inertia_scale=vehicle.controller_inertia_scale)
        self.rotors: RotorLayout = rotor_layout(vehicle.rotors)
        self.thrust_max_N = 4.0 * self.rotors.max_thrust_N
        self.n_arm = self.qm.n_arm
        self._torque_limits = np.array([lk.torque_limit_Nm for lk in vehicle.links])
        # σ_max: the best manipulability over a grid of arm postures (level base)
        self.sigma_max = self._sigma_max()
        # the compiled tick (qmhil/control/_kernel.py): its parameter vector and Pinocchio's (q, v) buffers
        g = gains
        prm = np.zeros(K.P_SIZE + self.n_arm)
        prm[K.P_DT] = dt_s
        prm[K.P_A_F] = 1.0 - math.exp(-2.0 * math.pi * g.fdot_filter_hz * dt_s)
        prm[K.P_A_PHI] = 1.0 - math.exp(-2.0 * math.pi * 15.0 * dt_s)
        prm[K.P_K1], prm[K.P_K2] = g.k1_m_per_Ns, g.k2_m_per_Ns2
        prm[K.P_BETA], prm[K.P_GAMMA], prm[K.P_EPS] = g.beta_per_s, g.gamma_m_per_Ns2, g.epsilon_per_s
        prm[K.P_KP] = g.position_gain_per_s2
        prm[K.P_OM_MIN], prm[K.P_OM_MAX] = g.omega_c_min_rad_s, g.omega_c_max_rad_s
        prm[K.P_KS], prm[K.P_KD] = g.posture_stiffness, g.posture_damping
        prm[K.P_MAX_TILT] = g.max_tilt_rad
        prm[K.P_SIN_TILT], prm[K.P_COS_TILT] = math.sin(g.max_tilt_rad), math.cos(g.max_tilt_rad)
        prm[K.P_TANGENT_HOLD] = g.tangent_hold_per_s
        prm[K.P_CFU] = 1.0 if g.centroid_feedback_unactuated else 0.0
        prm[K.P_YAW_GAIN], prm[K.P_YAW_MAX] = g.yaw_tangent_gain, g.yaw_tangent_max_rad
        prm[K.P_SIGMA_MAX] = self.sigma_max
        prm[K.P_THRUST_MAX] = self.thrust_max_N
        prm[K.P_ROTOR_MAX] = self.rotors.max_thrust_N
        prm[K.P_CURVE_A] = self.rotors.curve_quadratic_frac
        prm[K.P_GRAV_X:K.P_GRAV_Z + 1] = np.asarray(self.qm.model.gravity.linear, dtype=float)
        prm[K.P_SIZE:] = self._torque_limits
        self._prm = prm
        self._x_cmd, self.x_size = K.x_layout(self.n_arm)
        self._out_size = K.out_size(self.n_arm)
        qv = np.zeros((2, self.qm.nv))
        self._q, self._v = qv[0], qv[1]
        self._zero_v = np.zeros(self.qm.nv)
        self._last: tuple[ControllerState, Arr] | None = None  # the last tick's state and its vector
        K.load_kernels()

    # --------------------------------------------------------------------------------------------
    def generalized_state(self, tm: Telemetry) -> tuple[Arr, Arr]:
        """Pinocchio's (q, v) of the telemetry: ZYX angles of the attitude, their rates, the arm."""
        x = np.concatenate([tm.q_WB, tm.omega_B, tm.p_WB, tm.v_WB, tm.theta, tm.theta_dot]).astype(float)
        if x.shape != (13 + 2 * self.n_arm,):
            raise ValueError(f"telemetry of {x.size} values for a {self.n_arm}-joint arm")
        q, v = np.empty(self.qm.nv), np.empty(self.qm.nv)
        K.generalized_state(x, self.n_arm, q, v)
        return q, v

    def input_vector(self, tm: Telemetry, sp: ForceSetpoint | Any) -> Arr:
        """Telemetry and setpoint as the compiled tick takes them (any object with ForceSetpoint's fields
        will do, e.g. the supervisor's VehicleCommand); not checked for finiteness."""
        x = np.concatenate((tm.q_WB, tm.omega_B, tm.p_WB, tm.v_WB, tm.theta, tm.theta_dot, sp.f_e_d_W, sp.p_o_W,
                            sp.v_o_W, sp.a_o_W, sp.n_W, sp.p_ref_W, sp.v_ref_W))
        if x.dtype != np.float64:
            x = x.astype(np.float64)
        if x.shape != (self.x_size,):
            raise ValueError(f"telemetry and setpoint of {x.size} values, expected {self.x_size}")
        return x

    def ee_rotation(self) -> Arr:
        """World rotation of the end-effector frame at the last :meth:`kinematics` call."""
        return np.array(self.qm.data.oMf[self.qm.ee_frame].rotation)

    def init_state(self, tm: Telemetry, f_e_d_W: Arr | None = None) -> ControllerState:
        q, v = self.generalized_state(tm)
        d = decompose(self.qm, q, v)
        f0 = np.zeros(3) if f_e_d_W is None else np.asarray(f_e_d_W, dtype=float)
        return ControllerState(
            p_e_d_W=d.p_e_W.copy(),
            int_e_f=np.zeros(3),
            lpf_acc=np.zeros(3),
            f_d_prev=f0,
            fdot_d=np.zeros(3),
            phi_dot_prev=d.rdot[:3].copy(),
            phi_ddot=np.zeros(3),
            thrust_N=d.m_L * 9.81,
            d_nom_W=d.p_e_W - d.p_L_W,
        )

    def decompose(self, tm: Telemetry) -> Decomposition:
        q, v = self.generalized_state(tm)
        return decompose(self.qm, q, v)

    def step(self, st: ControllerState, tm: Telemetry, sp: ForceSetpoint, f_hat_W: Arr, fdot_hat_W: Arr
             ) -> tuple[ControllerState, ControllerOutput]:
        """One agent tick. ``f_hat_W`` / ``fdot_hat_W``: the force estimator's output (world frame); the tick
        evaluates Pinocchio's model at ``tm`` itself."""
        x = self.input_vector(tm, sp)
        self.kinematics(x)
        f = np.asarray(f_hat_W, dtype=float).reshape(3).tolist()
        fdot = np.asarray(fdot_hat_W, dtype=float).reshape(3).tolist()
        new, out, _ = self.tick(st, x, float(sp.yaw_d_rad), f, fdot)
        return new, out

    def kinematics(self, x: Arr) -> None:
        """Pinocchio's kinematics and dynamics at the telemetry part of ``x`` (see :meth:`input_vector`),
        into the model's data (read by :meth:`tick` and :meth:`ee_rotation`): :func:`qmhil.model.qm.model_terms`,
        as :func:`qmhil.model.qm.decompose` evaluates them."""
        K.generalized_state(x, self.n_arm, self._q, self._v)
        t = model_terms(self.qm, self._q, self._v, self._zero_v)
        self._M, self._h, self._g = t.M_upper, t.h, t.g
        self._com, self._vcom, self._acom, self._Jcom = t.com, t.vcom, t.acom, t.J_com
        self._Je, self._ae, self._pe, self.R_ee, self._Rwb = t.J_e, t.a_e, t.p_e, t.R_ee, t.R_WB

    def tick(self, st: ControllerState, x: Arr, yaw_d: float, f_hat: list[float], fdot_hat: list[float]
             ) -> tuple[ControllerState, ControllerOutput, bool]:
        """The law on the model evaluated by :meth:`kinematics` (at the same ``x``): new state, outputs and
        whether the outputs (attitude, thrust, joint torques) are all finite."""
        last = self._last
        s = last[1] if last is not None and last[0] is st else _state_vector(st)
        o = np.empty(self._out_size)
        valid = K.tick(x, yaw_d, self._q, self._v, self._M, self._h, self._g, self._com, self._vcom, self._acom,
                       self._Jcom, self._Je, self._ae, self._pe, self._Rwb, np.array(f_hat + fdot_hat), s,
                       self._prm, o)
        thrust, _, _, _, _, _, _, _, thrust_norm, sigma, omega_c = o[K.S_THRUST:K.O_E_F].tolist()
        p_e_d, lpf = o[K.S_P_E_D:K.S_P_E_D + 3], o[K.S_LPF:K.S_LPF + 3]
        new = _new_controller_state(p_e_d, o[K.S_INT_E_F:K.S_INT_E_F + 3], lpf, o[K.S_F_D_PREV:K.S_F_D_PREV + 3],
                              o[K.S_FDOT_D:K.S_FDOT_D + 3], o[K.S_PHI_DOT_PREV:K.S_PHI_DOT_PREV + 3],
                              o[K.S_PHI_DDOT:K.S_PHI_DDOT + 3], thrust, o[K.S_D_NOM:K.S_D_NOM + 3])
        out = _new_controller_output(o[K.O_Q_D:K.O_Q_D + 4], thrust_norm, thrust, o[K.O_TAU_JOINT:],
                               o[K.O_E_F:K.O_E_F + 3], o[K.O_P_E:K.O_P_E + 3], p_e_d, sigma, omega_c,
                               o[K.O_TAU_L_D:K.O_TAU_L_D + 3], lpf, o[K.O_FB:K.O_FB + 3], o[K.O_ZETA:K.O_ZETA + 3])
        self._last = (new, o)
        return new, out, bool(valid)

    # --------------------------------------------------------------------------------------------
    def _yaw_correction(self, B_th: Arr, e_p: Arr, r_BE_W: Arr) -> float:
        """Yaw offset (rad) realising a tangential compliance of the end-effector along the one direction
        its arm cannot move it (ours).

        There the centroid feedback above leaves the end-effector's swing unregulated, and the admittance
        target holds it to the reference contact point: an object turning in the grasp (fig4's pushed
        sphere, a 0.5 Hz yaw mode) meets a stiff end-effector, and the tangential force errors grow. The
        base yaw moves the end-effector directly (no tilt first): turning by δψ moves it by
        δψ·(e_z × r_BE). δψ = k·(u·e_p) / (u·(e_z × r_BE)) lets it yield by k times its error along u,
        clipped to ``yaw_tangent_max_rad``. (The tick's :func:`qmhil.control._kernel.yaw_correction`.)
        """
        e0, e1, e2 = np.asarray(e_p, dtype=float).tolist()
        r0, r1, _ = np.asarray(r_BE_W, dtype=float).tolist()
        g = self.gains
        return float(K.yaw_correction(np.ascontiguousarray(B_th, dtype=float), e0, e1, e2, r0, r1,
                                      g.yaw_tangent_gain, g.yaw_tangent_max_rad))

    @staticmethod
    def _unactuated_projector(B_th: Arr) -> Arr:
        """Projector onto the world directions the arm's joint columns of B(r) do not span (the tick's
        :func:`qmhil.control._kernel.unactuated_projector`)."""
        return np.asarray(K.unactuated_projector(np.ascontiguousarray(B_th, dtype=float)))

    def _sigma_max(self) -> float:
        best = 0.0
        grid = np.linspace(-2.5, 2.5, 21)
        q = np.zeros(self.qm.nq)
        v = np.zeros(self.qm.nv)
        for t1 in grid:
            for t2 in grid if self.n_arm > 1 else [0.0]:
                q[6] = t1
                if self.n_arm > 1:
                    q[7] = t2
                best = max(best, decompose(self.qm, q, v).sigma)
        return max(best, 1e-6)


_new_controller_state = fast_constructor(ControllerState)
_new_controller_output = fast_constructor(ControllerOutput)


def _state_vector(st: ControllerState) -> Arr:
    """The state as the compiled tick takes it (see qmhil/control/_kernel.py, S_*)."""
    return np.concatenate((st.p_e_d_W, st.int_e_f, st.lpf_acc, st.f_d_prev, st.fdot_d, st.phi_dot_prev,
                           st.phi_ddot, [st.thrust_N], st.d_nom_W)).astype(np.float64)
