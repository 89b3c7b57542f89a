"""One vehicle's loads for ``qmhil check``: thrust, rotor split, tilt and arm joint torques (Pinocchio).

The QM sits in its nominal grasp posture: the level base facing the object with the arm on its grasp point, as
the plant places it at t = 0 (:func:`qmhil.plant.initial_configuration`). Carried rigidly along the reference
(every body accelerating with a = p̈_d, no rotation), the generalised force the actuators must supply is

    τ = M(q₀)[:, :3] a + g(q₀) + J_eᵀ f_o,

with f_o the force the contact applies to the object (the end-effector feels −f_o) and J_e the end-effector's
translational Jacobian in world-aligned axes. Its rows are: the force on the base (the thrust vector:
m_L (a − g_W) + f_o, the vehicle's own weight and acceleration plus its share of the object's), the torques about
the base axes (the trim moment of the arm and the contact, which the rotors supply by differential thrust) and
the arm's joint torques (gravity and inertia of the links plus J_e,θᵀ f_o). The trim moment and the joint
torques are evaluated at the level base: the tilt needed to accelerate turns them by its cosine (≤ 5 % at a
0.3 rad tilt).

The rotors split the thrust and the roll/pitch trim (a quad-X cannot fly without those); the yaw part of the
trim is reported apart, as the yaw torque the rotor drag can still make at that split, because autopilot
mixers give yaw up first when the rotors saturate (the vehicle then turns under the grasp's lateral force
rather than losing thrust or attitude).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from qmhil.config import Scenario, VehicleConfig
from qmhil.model.qm import build_qm_model
from qmhil.model.rotors import rotor_layout

__all__ = ["VehicleLoads", "VehicleStatics", "vehicle_loads", "vehicle_statics"]

Arr = NDArray[np.float64]
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class VehicleStatics:
    """What the loads are linear in, at the nominal grasp posture."""

    name: str
    mass_kg: float  # Pinocchio's total mass m_L
    thrust_max_N: float  # 4 × max_thrust_per_rotor
    rotor_max_N: float
    max_tilt_rad: float
    torque_limit_Nm: Arr  # (m,)
    A: Arr  # (nv, 3) M(q₀)[:, :3]: generalised force per m/s² of common acceleration
    g: Arr  # (nv,) generalised gravity
    Jt: Arr  # (nv, 3) J_eᵀ (translational, world-aligned)
    mixer_inv: Arr  # (4, 4) rotor thrusts from [T, τx, τy, τz]
    spin_ccw: Arr  # (4,) +1 CCW (positive yaw torque per newton), −1 CW
    yaw_coeff_m: float  # yaw torque per newton of rotor thrust
    q0: Arr  # the nominal configuration
    base_W: Arr  # (3,) base position at t = 0
    hubs_W: Arr  # (4, 3) rotor hubs at t = 0
    reach_required_m: float  # mount → grasp distance in the arm's plane
    reach_available_m: float  # sum of the link lengths


@dataclass(frozen=True)
class VehicleLoads:
    """Over K samples."""

    thrust_N: Arr  # (K,) ‖thrust vector‖
    tilt_rad: Arr  # (K,) angle of the thrust vector from the vertical
    rotor_N: Arr  # (K, 4) rotor thrusts for the thrust and the roll/pitch trim
    yaw_Nm: Arr  # (K,) yaw torque of the trim (about the base's z)
    yaw_available_Nm: Arr  # (K,) yaw torque the rotors can add in that direction at that split
    joint_Nm: Arr  # (K, m) arm joint torques


def vehicle_statics(sc: Scenario, i: int) -> VehicleStatics:
    """The nominal-posture terms of vehicle ``i`` of ``sc`` (the object at its initial pose)."""
    from qmhil.plant.physics import initial_configuration

    v: VehicleConfig = sc.vehicles[i]
    qm = build_qm_model(v)
    model, data = qm.model, qm.data
    n = np.asarray(v.grasp_normal_O, dtype=float)
    n = n / np.linalg.norm(n)
    target = np.asarray(sc.object.initial_position_W_m, dtype=float) + np.asarray(v.grasp_point_O_m, dtype=float)
    q0 = initial_configuration(v, qm, target, n)
    M = pin.crba(model, data, q0)
    M = np.triu(M) + np.triu(M, 1).T
    g = np.array(pin.computeGeneralizedGravity(model, data, q0))
    pin.computeJointJacobians(model, data, q0)
    pin.updateFramePlacements(model, data)
    J = np.array(pin.getFrameJacobian(model, data, qm.ee_frame, _LWA)[:3])
    lay = rotor_layout(v.rotors)
    yaw = float(q0[3])
    c, s = math.cos(yaw), math.sin(yaw)
    hubs = np.array([[q0[0] + c * x - s * y, q0[1] + s * x + c * y, q0[2]] for x, y in lay.positions_B_m])
    mount = np.asarray(v.arm_mount_B_m, dtype=float)
    reach = math.hypot(v.standoff_m - mount[0], v.base_above_grasp_m - mount[2])
    return VehicleStatics(
        name=v.name,
        mass_kg=float(pin.computeTotalMass(model)),
        thrust_max_N=4.0 * v.rotors.max_thrust_per_rotor_N,
        rotor_max_N=v.rotors.max_thrust_per_rotor_N,
        max_tilt_rad=sc.agent.max_tilt_rad,
        torque_limit_Nm=np.array([lk.torque_limit_Nm for lk in v.links]),
        A=M[:, :3].copy(),
        g=g,
        Jt=J.T.copy(),
        mixer_inv=np.asarray(np.linalg.inv(lay.wrench_matrix), dtype=np.float64),
        spin_ccw=np.asarray(lay.spin_ccw, dtype=float),
        yaw_coeff_m=float(lay.yaw_moment_coeff_m),
        q0=q0,
        base_W=np.array(q0[:3]),
        hubs_W=hubs,
        reach_required_m=reach,
        reach_available_m=float(sum(lk.length_m for lk in v.links)),
    )


def vehicle_loads(vs: VehicleStatics, a_W: Arr, f_o_W: Arr) -> VehicleLoads:
    """Loads over K samples of the common acceleration ``a_W`` (K, 3) and the contact force ``f_o_W`` (K, 3)."""
    tau = a_W @ vs.A.T + vs.g + f_o_W @ vs.Jt.T  # (K, nv)
    F = tau[:, :3]
    T = np.linalg.norm(F, axis=1)
    tilt = np.arccos(np.clip(-F[:, 2] / np.maximum(T, 1e-12), -1.0, 1.0))
    # SphericalZYX rows (yaw, pitch, roll) are the torques about the level base's z, y, x axes
    wrench = np.stack([T, tau[:, 5], tau[:, 4], np.zeros_like(T)], axis=1)
    rotors = wrench @ vs.mixer_inv.T
    yaw = tau[:, 3]
    # +δ on the CCW pair and −δ on the CW pair keeps thrust, roll and pitch and adds 4 c δ of yaw torque
    ccw = vs.spin_ccw > 0
    up, down = vs.rotor_max_N - rotors, rotors
    d_pos = np.minimum(up[:, ccw].min(axis=1), down[:, ~ccw].min(axis=1))
    d_neg = np.minimum(down[:, ccw].min(axis=1), up[:, ~ccw].min(axis=1))
    yaw_avail = 4.0 * vs.yaw_coeff_m * np.maximum(np.where(yaw >= 0.0, d_pos, d_neg), 0.0)
    return VehicleLoads(T, tilt, rotors, yaw, yaw_avail, tau[:, 6:])
