"""Attitude and body-rate control of the mock autopilot (pure step functions).

Cascade as in PX4's multicopter controllers (written here from the published control law, not
ported):

* **Attitude → rate setpoint.** Quaternion error ``q_e = q⁻¹ ⊗ q_d`` and
  ``ω_sp = 2 K_att sign(q_e,w) q_e,xyz``, tilt-prioritised: the thrust-axis (reduced) attitude is
  tracked in full and only a fraction ``yaw_weight`` of the remaining yaw rotation is put in the
  intermediate target; the yaw gain is divided by that weight so small yaw errors still see
  ``K_att[2]``. A yaw-rate feed-forward (about world z, rad/s) is added, then rates are limited.
* **Rate → torque.** ``τ_B = J @ (Kp ⊙ e_ω + I − Kd ⊙ ω̇_f)`` with ``e_ω = ω_sp − ω``, the
  integrator ``I = ∫ Ki ⊙ e_ω dt`` (rad/s², clamped to ±``rate_int_limit``) and ``ω̇_f`` the
  low-passed measured angular acceleration (derivative on measurement: no setpoint kick).
  Gains are therefore inertia-normalised: Kp in 1/s, Ki in 1/s², Kd dimensionless, and the output
  is a physical torque in N·m for the vehicle inertia ``J`` (body FRD, about the CoM).

Anti-windup: the integrator is clamped, and while the mixer reported saturation on the previous
step (``saturated=True``) an integrator update is only kept where it shrinks the integrator.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from firmware_mocks.core import quat

__all__ = [
    "AttitudeParams",
    "AttitudeState",
    "attitude_rate_setpoint",
    "attitude_step",
    "rate_step",
]

Vec = NDArray[np.float64]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class AttitudeParams:
    """Gains and limits of the attitude/rate cascade. Axis order is (roll, pitch, yaw), body FRD."""

    k_att: Vec3 = (6.5, 6.5, 2.8)
    """Attitude P gain, 1/s (PX4 MC_ROLL_P, MC_PITCH_P, MC_YAW_P)."""
    yaw_weight: float = 0.4
    """Fraction of the yaw error kept while tilting, in (0, 1]; 1 disables tilt prioritisation."""
    max_rate_rad_s: Vec3 = (3.8, 3.8, 3.5)
    """Body-rate setpoint limits, rad/s."""
    rate_p: Vec3 = (22.0, 22.0, 12.0)
    """Rate P gain, (rad/s²)/(rad/s) = 1/s."""
    rate_i: Vec3 = (15.0, 15.0, 5.0)
    """Rate I gain, 1/s²."""
    rate_d: Vec3 = (0.15, 0.15, 0.0)
    """Rate D gain on measured angular acceleration, dimensionless."""
    rate_int_limit: Vec3 = (10.0, 10.0, 5.0)
    """Integrator clamp, rad/s² (angular-acceleration units)."""
    d_lpf_hz: float = 40.0
    """Cut-off of the first-order low-pass on the measured angular acceleration, Hz."""
    inertia_B: tuple[Vec3, Vec3, Vec3] = ((0.03, 0.0, 0.0), (0.0, 0.03, 0.0), (0.0, 0.0, 0.05))
    """Vehicle inertia about the CoM in body FRD, kg·m²."""

    def __post_init__(self) -> None:
        for name in ("k_att", "max_rate_rad_s", "rate_p", "rate_i", "rate_d", "rate_int_limit"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v < 0.0):
                raise ValueError(f"AttitudeParams.{name} must be 3 finite non-negative numbers, got {v}")
        if not 0.0 < self.yaw_weight <= 1.0:
            raise ValueError(f"AttitudeParams.yaw_weight must be in (0, 1], got {self.yaw_weight}")
        if not self.d_lpf_hz > 0.0:
            raise ValueError(f"AttitudeParams.d_lpf_hz must be positive, got {self.d_lpf_hz}")
        j = np.asarray(self.inertia_B, dtype=float)
        if j.shape != (3, 3) or not np.allclose(j, j.T) or np.any(np.linalg.eigvalsh(j) <= 0.0):
            raise ValueError("AttitudeParams.inertia_B must be a symmetric positive-definite 3×3")

    @property
    def inertia(self) -> Vec:
        return np.asarray(self.inertia_B, dtype=float)

    @functools.cached_property
    def _arrays(self) -> _GainArrays:
        """The gains as read-only float arrays, built once per parameter set (not at every step)."""
        k = np.array(self.k_att, dtype=float)
        k[2] /= self.yaw_weight
        return _GainArrays(*(_readonly(a) for a in (
            k, np.asarray(self.max_rate_rad_s, dtype=float), np.asarray(self.rate_p, dtype=float),
            np.asarray(self.rate_i, dtype=float), np.asarray(self.rate_d, dtype=float),
            np.asarray(self.rate_int_limit, dtype=float), np.asarray(self.inertia_B, dtype=float))))


@dataclass(frozen=True)
class _GainArrays:
    k_att_eff: Vec  # k_att with the yaw gain divided by yaw_weight
    max_rate: Vec
    kp: Vec
    ki: Vec
    kd: Vec
    int_limit: Vec
    inertia: Vec


def _readonly(a: Vec) -> Vec:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _zeros3() -> Vec:
    return np.zeros(3)


@dataclass(frozen=True)
class AttitudeState:
    """Rate-controller memory. Treat the arrays as immutable: steps return new states."""

    integrator: Vec = field(default_factory=_zeros3)
    """Rate integrator I, rad/s²."""
    omega_prev_B: Vec = field(default_factory=_zeros3)
    """Body rate at the previous step, rad/s."""
    omega_dot_filt_B: Vec = field(default_factory=_zeros3)
    """Low-passed measured angular acceleration, rad/s²."""
    initialized: bool = False
    """False until the first step has seen a body rate (no derivative on the first step)."""


def attitude_rate_setpoint(
    q_W_B: ArrayLike,
    q_sp: ArrayLike,
    yaw_rate_ff: float,
    params: AttitudeParams,
) -> Vec:
    """Body-rate setpoint (rad/s, FRD) steering attitude ``q_W_B`` to ``q_sp`` (both body→world).

    ``yaw_rate_ff`` (rad/s, about world down) is added as a feed-forward; NaN means none.
    A zero or non-finite quaternion gives a zero rate setpoint (never an exception in the loop).
    """
    try:
        q = quat.normalize(q_W_B)
        qd = quat.normalize(q_sp)
    except ValueError:
        return np.zeros(3)
    e_z = quat.to_rotation_matrix(q)[:, 2]
    e_z_d = quat.to_rotation_matrix(qd)[:, 2]
    q_tilt = quat.from_two_vectors(e_z, e_z_d)
    # Reduced target: current attitude tilted onto the desired thrust axis (world-frame rotation).
    q_red = qd if q_tilt is None else quat.multiply(q_tilt, q)
    # What is left between q_red and qd is a rotation about the (shared) thrust axis.
    q_mix = quat.canonical(quat.multiply(quat.conjugate(q_red), qd))
    yaw_left = 2.0 * float(np.arctan2(q_mix[3], q_mix[0]))
    w = params.yaw_weight
    q_target = quat.multiply(q_red, quat.from_axis_angle((0.0, 0.0, 1.0), w * yaw_left))

    q_e = quat.canonical(quat.multiply(quat.conjugate(q), q_target))
    arrays = params._arrays
    rate_sp = 2.0 * arrays.k_att_eff * q_e[1:]
    if np.isfinite(yaw_rate_ff):
        # World down axis expressed in body: third row of R.
        rate_sp = rate_sp + quat.to_rotation_matrix(q)[2, :] * float(yaw_rate_ff)
    lim = arrays.max_rate
    return np.clip(rate_sp, -lim, lim)


def rate_step(
    state: AttitudeState,
    omega_B: ArrayLike,
    rate_sp_B: ArrayLike,
    saturated: bool,
    params: AttitudeParams,
    dt_s: float,
) -> tuple[AttitudeState, Vec]:
    """One rate-PID step. Returns ``(state, torque_sp_B)`` with the torque in N·m (body FRD).

    ``saturated`` is the mixer's flag from the previous step (freezes integrator growth).
    Non-finite inputs or ``dt_s <= 0`` return the unchanged state and zero torque.
    """
    omega = np.asarray(omega_B, dtype=float).reshape(3)
    rate_sp = np.asarray(rate_sp_B, dtype=float).reshape(3)
    if not (np.isfinite(omega).all() and np.isfinite(rate_sp).all() and math.isfinite(dt_s) and dt_s > 0):
        return state, np.zeros(3)

    e = rate_sp - omega
    if state.initialized:
        alpha = dt_s / (dt_s + 1.0 / (2.0 * np.pi * params.d_lpf_hz))
        omega_dot_raw = (omega - state.omega_prev_B) / dt_s
        omega_dot = state.omega_dot_filt_B + alpha * (omega_dot_raw - state.omega_dot_filt_B)
    else:
        omega_dot = np.zeros(3)

    arrays = params._arrays
    kp, ki, kd, lim = arrays.kp, arrays.ki, arrays.kd, arrays.int_limit

    i_old = state.integrator
    i_new = i_old + ki * e * dt_s
    if saturated:
        i_new = np.where(np.abs(i_new) < np.abs(i_old), i_new, i_old)
    i_new = np.clip(i_new, -lim, lim)

    accel_sp = kp * e + i_new - kd * omega_dot
    torque = arrays.inertia @ accel_sp
    new_state = AttitudeState(
        integrator=i_new,
        omega_prev_B=omega.copy(),
        omega_dot_filt_B=omega_dot,
        initialized=True,
    )
    return new_state, torque


def attitude_step(
    state: AttitudeState,
    q_W_B: ArrayLike,
    omega_B: ArrayLike,
    q_sp: ArrayLike,
    yaw_rate_ff: float,
    saturated: bool,
    params: AttitudeParams,
    dt_s: float,
) -> tuple[AttitudeState, Vec, Vec]:
    """Attitude + rate cascade. Returns ``(state, torque_sp_B [N·m], rate_sp_B [rad/s])``.

    Thrust does not enter the attitude loop; pass it to the mixer (see ``controller_step``).
    """
    rate_sp = attitude_rate_setpoint(q_W_B, q_sp, yaw_rate_ff, params)
    new_state, torque = rate_step(state, omega_B, rate_sp, saturated, params, dt_s)
    return new_state, torque, rate_sp
