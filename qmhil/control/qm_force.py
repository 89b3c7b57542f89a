"""Per-vehicle force control: admittance (12) and QM force control (13), (20)-(21) (CONTROL.md).

The agent cannot command base torques on a real autopilot: τ_L^d becomes an attitude setpoint (its
direction, with the desired yaw) plus a normalised collective thrust (its magnitude through the
thrust curve), and the arm's joint torques realise the rest of (21) given the measured base motion.

Pure: :class:`QMForceController` holds parameters (the agent's own model of its vehicle, with its
inertia error, and the gains); :meth:`QMForceController.step` maps (state, inputs) → (state, outputs).

Sign note (ours): the cross term enters the end-effector acceleration as ``+γ(e_f + ε∫e_f)``, the sign
that makes V̇2 of Theorem 1 cancel the ė_pᵀK_o(e_f + εe_fI) term (paper eq. (18)); the text of (13) as
extracted shows a minus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qmhil.config import AgentGains, VehicleConfig
from qmhil.model.qm import Decomposition, QMModel, build_qm_model, decompose
from qmhil.model.rotors import RotorLayout, rotor_layout, thrust_to_command
from qmhil.rotations import cross3, quat_to_rot, rot_to_quat, rot_to_rpy, vec_norm

__all__ = [
    "Telemetry",
    "ForceSetpoint",
    "ControllerState",
    "ControllerOutput",
    "QMForceController",
    "zyx_rates_from_body_rates",
]

Arr = NDArray[np.float64]
_E3 = np.array([0.0, 0.0, 1.0])
_G_W = np.array([0.0, 0.0, 9.81])
_I3 = np.eye(3)
_I3.flags.writeable = False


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
        self._eye_arm = np.eye(self.n_arm)
        # σ_max: the best manipulability over a grid of arm postures (level base)
        self.sigma_max = self._sigma_max()

    # --------------------------------------------------------------------------------------------
    def generalized_state(self, tm: Telemetry) -> tuple[Arr, Arr]:
        R = quat_to_rot(tm.q_WB)
        rpy = rot_to_rpy(R)
        rates = zyx_rates_from_body_rates(rpy, tm.omega_B)
        q = np.concatenate([tm.p_WB, [rpy[2], rpy[1], rpy[0]], tm.theta])
        v = np.concatenate([tm.v_WB, [rates[2], rates[1], rates[0]], tm.theta_dot])
        return q, v

    def ee_rotation(self) -> Arr:
        """World rotation of the end-effector frame at the last :func:`decompose` call."""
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

    def step(self, st: ControllerState, tm: Telemetry, sp: ForceSetpoint, f_hat_W: Arr, fdot_hat_W: Arr,
             d: Decomposition | None = None) -> tuple[ControllerState, ControllerOutput]:
        """One agent tick. ``f_hat_W`` / ``fdot_hat_W``: the force estimator's output (world frame)."""
        g = self.gains
        dt = self.dt_s
        if d is None:
            d = self.decompose(tm)
        m_L = d.m_L
        # desired-force rate, filtered finite difference of the received setpoints
        a_f = 1.0 - math.exp(-2.0 * math.pi * g.fdot_filter_hz * dt)
        fdot_d = st.fdot_d + a_f * ((sp.f_e_d_W - st.f_d_prev) / dt - st.fdot_d)
        # admittance (12)
        e_f = f_hat_W - sp.f_e_d_W
        # Tangential impedance (ours): in the contact's tangent plane the admittance keeps its force
        # feedback k1·e_f but drops the integral and adds a pull toward the contact point of the object's
        # *reference* pose, i.e. a spring of stiffness k_h/k1 around it with the desired force as
        # feed-forward. Force-controlled point contacts squeezing an object give it a negative rotational
        # stiffness (≈ Σ f_n r); without a tangential spring the object's attitude is not held.
        # Along the normal the law is the paper's PI admittance (12). Zero gain = (12) everywhere.
        n = sp.n_W
        if g.tangent_hold_per_s > 0.0:
            P_n = np.outer(n, n)
            P_t = _I3 - P_n
        else:
            P_n, P_t = np.eye(3), np.zeros((3, 3))
        e_f_n = P_n @ e_f
        int_e_f = np.clip(st.int_e_f + e_f_n * dt, -20.0, 20.0)
        v_e_d = g.k1_m_per_Ns * e_f + g.k2_m_per_Ns2 * int_e_f + P_n @ sp.v_o_W
        acc_hat = g.k1_m_per_Ns * (fdot_hat_W - fdot_d) + g.k2_m_per_Ns2 * e_f_n + P_n @ sp.a_o_W
        if g.tangent_hold_per_s > 0.0:
            v_e_d = v_e_d + P_t @ (g.tangent_hold_per_s * (sp.p_ref_W - st.p_e_d_W) + sp.v_ref_W)
            acc_hat = acc_hat + P_t @ sp.a_o_W
        p_e_d = st.p_e_d_W + v_e_d * dt
        e_p = d.p_e_W - p_e_d
        e_p_dot = d.v_e_W - v_e_d
        B = d.B
        B_th = B[:, 3:]
        d_int = d.p_e_W - d.p_L_W
        d_int_dot = B @ d.rdot  # d/dt (p_e − p_L)
        e_p_raw = e_p
        if g.centroid_feedback_unactuated:
            # Directions the arm cannot actuate (for a 2-DOF planar arm: normal to its plane) — ours.
            # There the end-effector moves relative to the centroid only through the base attitude, and
            # the attitude is the very actuator of the centroid's lateral force: tilting to push one way
            # first swings an end-effector hanging below the base the other way. Feeding that swing back
            # through τ_L^d is non-minimum phase; it drove a ~1.3 Hz roll/yaw mode of team and object
            # that caused every slip we saw. There the feedback sees p_L + d_nom, the end-effector
            # where the posture sub-task ζ(r) holds it; the admittance and the force loop are unchanged.
            P_u = self._unactuated_projector(B_th)
            e_p = e_p - P_u @ (d_int - st.d_nom_W)
            e_p_dot = e_p_dot - P_u @ d_int_dot
        # manipulability-adaptive split (20)
        sigma = min(max(d.sigma, 0.0), self.sigma_max)
        omega_c = g.omega_c_min_rad_s + (g.omega_c_max_rad_s - g.omega_c_min_rad_s) * (1.0 - sigma / self.sigma_max)
        lpf = st.lpf_acc + (1.0 - math.exp(-omega_c * dt)) * (acc_hat - st.lpf_acc)
        # ζ(r) (ours): hold the internal displacement p_e − p_L (a function of r only) at its nominal
        # value in the world: keeps the arm's posture, away from singularity, and the base at its
        # standoff from the object, whichever way the attitude loop has tilted the base.
        zeta = g.posture_stiffness * (st.d_nom_W - d_int) - g.posture_damping * d_int_dot
        fb = -g.beta_per_s * e_p_dot - g.position_gain_per_s2 * e_p
        tau_L_d = d.g_L + m_L * (lpf + fb - zeta) - f_hat_W
        # attitude + thrust from τ_L^d
        R = d.R_WB
        yaw_cmd = sp.yaw_d_rad
        if g.yaw_tangent_gain > 0.0:
            yaw_cmd += self._yaw_correction(B_th, e_p_raw, d.p_e_W - tm.p_WB)
        R_d = self._attitude_from_thrust(tau_L_d, yaw_cmd)
        thrust = float(max(-tau_L_d @ (R @ _E3), 0.0))
        thrust = min(thrust, self.thrust_max_N)
        thrust_norm = float(thrust_to_command(thrust / 4.0, self.rotors))
        # arm (21): B r̈ = a_E given the thrust actually applied and the measured base motion
        a_e = acc_hat + fb + g.gamma_m_per_Ns2 * (e_f + g.epsilon_per_s * int_e_f)
        tau_L = -st.thrust_N * (R @ _E3)
        a_E = a_e - (tau_L + f_hat_W - d.g_L) / m_L - d.Bdot_rdot
        phi_dot = d.rdot[:3]
        a_phi = 1.0 - math.exp(-2.0 * math.pi * 15.0 * dt)
        phi_ddot = st.phi_ddot + a_phi * ((phi_dot - st.phi_dot_prev) / dt - st.phi_ddot)
        rhs = a_E - B[:, :3] @ phi_ddot
        lam2 = 1e-4
        theta_ddot = np.linalg.solve(B_th.T @ B_th + lam2 * self._eye_arm, B_th.T @ rhs)
        r_ddot = np.concatenate([phi_ddot, theta_ddot])
        f_E = B.T @ f_hat_W
        tau_E = d.M_E @ r_ddot + d.C_E_rdot - f_E
        tau_joint = tau_E[3:] + d.J_com_r[:, 3:].T @ tau_L
        tau_joint = np.clip(tau_joint, -self._torque_limits, self._torque_limits)
        new = ControllerState(p_e_d, int_e_f, lpf, np.asarray(sp.f_e_d_W, dtype=float), fdot_d,
                              phi_dot.copy(), phi_ddot, thrust, st.d_nom_W)
        out = ControllerOutput(rot_to_quat(R_d), thrust_norm, thrust, tau_joint, e_f, d.p_e_W, p_e_d, sigma,
                               omega_c, tau_L_d, lpf, fb, zeta)
        return new, out

    # --------------------------------------------------------------------------------------------
    def _yaw_correction(self, B_th: Arr, e_p: Arr, r_BE_W: Arr) -> float:
        """Yaw offset (rad) realising a tangential compliance of the end-effector along the one direction
        its arm cannot move it (ours).

        There the centroid feedback above leaves the end-effector's swing unregulated, and the admittance
        target holds it to the reference contact point: an object turning in the grasp (fig4's pushed
        sphere, a 0.5 Hz yaw mode) meets a stiff end-effector, and the tangential force errors grow. The
        base yaw moves the end-effector directly (no tilt first): turning by δψ moves it by
        δψ·(e_z × r_BE). δψ = k·(u·e_p) / (u·(e_z × r_BE)) lets it yield by k times its error along u,
        clipped to ``yaw_tangent_max_rad``.
        """
        u = self._arm_plane_normal(B_th)
        if u is None:
            return 0.0
        lever = float(u @ cross3(_E3, r_BE_W))
        if abs(lever) < 0.05:
            return 0.0
        g = self.gains
        dpsi = g.yaw_tangent_gain * float(u @ e_p) / lever
        return float(np.clip(dpsi, -g.yaw_tangent_max_rad, g.yaw_tangent_max_rad))

    @staticmethod
    def _arm_plane_normal(B_th: Arr) -> Arr | None:
        """Unit normal of the plane a 2-joint arm's columns of B(r) span (None: not 2 joints, or singular)."""
        if B_th.shape[1] != 2:
            return None
        u = cross3(B_th[:, 0], B_th[:, 1])
        nu = vec_norm(u)
        return u / nu if nu > 1e-9 else None

    @staticmethod
    def _unactuated_projector(B_th: Arr) -> Arr:
        """Projector onto the world directions the arm's joint columns of B(r) do not span."""
        m = B_th.shape[1]
        if m == 0:
            return np.eye(3)
        if (u := QMForceController._arm_plane_normal(B_th)) is not None:
            return np.outer(u, u)
        q, rr = np.linalg.qr(B_th)
        qk = q[:, np.abs(np.diag(rr)) > 1e-9]
        return np.eye(3) - qk @ qk.T

    def _attitude_from_thrust(self, tau_L_d: Arr, yaw_d: float) -> Arr:
        n = vec_norm(tau_L_d)
        b3 = -tau_L_d / n if n > 1e-6 else _E3.copy()
        if b3[2] < 1e-3:  # never point the thrust downward
            b3 = _E3.copy()
        tilt = math.acos(min(1.0, float(b3[2])))
        if tilt > self.gains.max_tilt_rad:
            h = np.array([b3[0], b3[1], 0.0])
            h /= vec_norm(h)
            b3 = math.sin(self.gains.max_tilt_rad) * h + math.cos(self.gains.max_tilt_rad) * _E3
        b1c = np.array([math.cos(yaw_d), math.sin(yaw_d), 0.0])
        b2 = cross3(b3, b1c)
        b2 /= vec_norm(b2)
        b1 = cross3(b2, b3)
        return np.column_stack([b1, b2, b3])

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
