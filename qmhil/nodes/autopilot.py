"""Glue from a scenario to the mock autopilot's flight core (firmware_mocks.core)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from firmware_mocks.core.attitude import AttitudeParams
from firmware_mocks.core.controller import ControllerParams
from firmware_mocks.core.mixer import quad_x
from qmhil.config import Scenario
from qmhil.model.qm import BASE_JOINT, build_qm_model, decompose

__all__ = ["autopilot_params", "hover_trim_integrator", "hover_trim_torque_B"]


def autopilot_params(sc: Scenario, index: int) -> ControllerParams:
    """Attitude/rate gains from the scenario, tuned (as one tunes PX4) to the vehicle's inertia."""
    v = sc.vehicles[index]
    ap = sc.autopilot
    qm = build_qm_model(v)
    q = np.zeros(qm.nq)
    for k, link in enumerate(v.links):
        q[6 + k] = link.initial_rad if link.initial_rad else (-0.6 if k == 0 else -0.9)
    d = decompose(qm, q, np.zeros(qm.nv))
    J = d.M_E[:3, :3]  # composite base inertia about the CoM, roll/pitch/yaw
    J = 0.5 * (J + J.T)
    r = v.rotors
    geometry = quad_x(r.arm_length_m, r.max_thrust_per_rotor_N, r.yaw_moment_coeff_m, r.thrust_curve_quadratic_frac)
    # the integrator must be able to hold the arm's static moment about the base
    arm_moment = qm.mass_kg * 9.81 * float(np.linalg.norm(d.p_L_W[:2] - q[:2]))
    int_lim = max(10.0, 3.0 * arm_moment / float(min(J[0, 0], J[1, 1])))
    att = AttitudeParams(
        k_att=ap.attitude_p, rate_p=ap.rate_p, rate_i=ap.rate_i, rate_d=ap.rate_d, max_rate_rad_s=ap.max_rate_rad_s,
        rate_int_limit=(int_lim, int_lim, 5.0), inertia_B=tuple(map(tuple, J)),  # type: ignore[arg-type]
    )  # fmt: skip
    return ControllerParams(attitude=att, geometry=geometry)


def hover_trim_torque_B(qm: Any, q: np.ndarray, f_e_W: np.ndarray) -> np.ndarray:
    """Body torque (FRD, N·m) that holds the base still at configuration ``q`` with the arm at rest and
    the end-effector loaded by ``f_e_W``: what a trimmed hover's rate integrator holds."""
    model, data = qm.model, qm.data
    nv = model.nv
    fext = pin.StdVec_Force()
    for _ in range(model.njoints):
        fext.append(pin.Force.Zero())
    pin.framesForwardKinematics(model, data, q)
    j = qm.ee_joint
    R_j = data.oMi[j].rotation
    p_e = data.oMf[qm.ee_frame].translation
    f_loc = R_j.T @ f_e_W
    r_loc = R_j.T @ (p_e - data.oMi[j].translation)
    fext[j] = pin.Force(f_loc, np.cross(r_loc, f_loc))
    tau = pin.rnea(model, data, q, np.zeros(nv), np.zeros(nv), fext)  # generalized forces for rest
    # base rows are ZYX-angle generalized torques: τ_zyx = Sᵀ τ_B with S = ∂ω_B/∂(ZYX rates)
    S = np.zeros((3, 3))
    for k in range(3):
        v = np.zeros(nv)
        v[3 + k] = 1.0
        pin.forwardKinematics(model, data, q, v)
        S[:, k] = data.v[BASE_JOINT].angular
    # the thrust acts at the base origin, so only the rotational rows need a body torque
    return np.linalg.solve(S.T, tau[3:6])


def hover_trim_integrator(params: ControllerParams, qm: Any, q: np.ndarray, f_e_W: np.ndarray
                          ) -> tuple[float, float, float]:
    """The rate integrator (rad/s², body FRD) of a flight core with ``params`` holding the trimmed hover
    of :func:`hover_trim_torque_B`: what the mock's ``bench_rate_integrator`` starts a run with."""
    tau = hover_trim_torque_B(qm, q, f_e_W)
    integ = np.linalg.solve(np.asarray(params.attitude.inertia, dtype=float), tau)
    return (float(integ[0]), float(integ[1]), float(integ[2]))
