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


    @functools.cached_property
    def _floats(self) -> _GainFloats:
        """The gains as tuples of Python floats (the step functions' float arithmetic)."""
        a = self._arrays

        def t(x: Vec) -> tuple[float, ...]:
            return tuple(x.tolist())

        return _GainFloats(t(a.k_att_eff), t(a.max_rate), t(a.kp), t(a.ki), t(a.kd), t(a.int_limit),
                           tuple(tuple(r) for r in a.inertia.tolist()), float(self.yaw_weight))


@dataclass(frozen=True)
class _GainFloats:
    k_att_eff: tuple[float, ...]
    max_rate: tuple[float, ...]
    kp: tuple[float, ...]
    ki: tuple[float, ...]
    kd: tuple[float, ...]
    int_limit: tuple[float, ...]
    inertia: tuple[tuple[float, ...], ...]
    yaw_weight: float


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
    rate = _rate_setpoint(np.asarray(q_W_B, dtype=float).tolist(), np.asarray(q_sp, dtype=float).tolist(),
                          float(yaw_rate_ff), params._floats)
    return np.zeros(3) if rate is None else np.array(rate)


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
    omega = np.asarray(omega_B, dtype=float).reshape(3).tolist()
    rate_sp = np.asarray(rate_sp_B, dtype=float).reshape(3).tolist()
    if not (all(map(math.isfinite, omega)) and all(map(math.isfinite, rate_sp)) and math.isfinite(dt_s)
            and dt_s > 0):
        return state, np.zeros(3)
    f = params._floats
    e = [rate_sp[k] - omega[k] for k in range(3)]
    if state.initialized:
        alpha = dt_s / (dt_s + 1.0 / (2.0 * math.pi * params.d_lpf_hz))
        prev = state.omega_prev_B.tolist()
        filt = state.omega_dot_filt_B.tolist()
        omega_dot = [filt[k] + alpha * ((omega[k] - prev[k]) / dt_s - filt[k]) for k in range(3)]
    else:
        omega_dot = [0.0, 0.0, 0.0]
    i_old = state.integrator.tolist()
    i_new = [i_old[k] + f.ki[k] * e[k] * dt_s for k in range(3)]
    if saturated:
        i_new = [i_new[k] if abs(i_new[k]) < abs(i_old[k]) else i_old[k] for k in range(3)]
    i_new = [_clip(i_new[k], f.int_limit[k]) for k in range(3)]
    acc = [f.kp[k] * e[k] + i_new[k] - f.kd[k] * omega_dot[k] for k in range(3)]
    j = f.inertia
    torque = np.array([j[r][0] * acc[0] + j[r][1] * acc[1] + j[r][2] * acc[2] for r in range(3)])
    new_state = AttitudeState(
        integrator=np.array(i_new),
        omega_prev_B=np.array(omega),
        omega_dot_filt_B=np.array(omega_dot),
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


# ------------------------------------------------------------------ float arithmetic (private)
_Q = tuple[float, float, float, float]


def _clip(x: float, lim: float) -> float:
    """``np.clip(x, -lim, lim)`` on one float (NaN passes)."""
    x = -lim if x < -lim else x
    return lim if x > lim else x


def _unit(q: list[float]) -> _Q | None:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-12:
        return None
    return w / n, x / n, y / n, z / n


def _mul(a: _Q, b: _Q) -> _Q:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _canonical(q: _Q) -> _Q:
    return (-q[0], -q[1], -q[2], -q[3]) if q[0] < 0.0 else q


def _rate_setpoint(q_in: list[float], qd_in: list[float], yaw_rate_ff: float, f: _GainFloats
                   ) -> list[float] | None:
    """:func:`attitude_rate_setpoint` on floats (quat's formulas); None for a zero or non-finite quaternion."""
    q = _unit(q_in)
    qd = _unit(qd_in)
    if q is None or qd is None:
        return None
    w, x, y, z = q
    dw, dx, dy, dz = qd
    # thrust axes: third columns of R(q), R(qd)
    u0, u1, u2 = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
    v0, v1, v2 = 2 * (dx * dz + dw * dy), 2 * (dy * dz - dw * dx), 1 - 2 * (dx * dx + dy * dy)
    c = u0 * v0 + u1 * v1 + u2 * v2
    if c < -1.0 + 1e-9:
        q_red = qd
    else:
        t = (1.0 + c, u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0)
        nt = math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2] + t[3] * t[3])
        q_red = _mul((t[0] / nt, t[1] / nt, t[2] / nt, t[3] / nt), q)
    rw, rx, ry, rz = q_red
    q_mix = _canonical(_mul((rw, -rx, -ry, -rz), qd))
    h = 0.5 * (f.yaw_weight * (2.0 * math.atan2(q_mix[3], q_mix[0])))
    q_target = _mul(q_red, (math.cos(h), 0.0, 0.0, math.sin(h)))
    q_e = _canonical(_mul((w, -x, -y, -z), q_target))
    k = f.k_att_eff
    rate = [2.0 * k[0] * q_e[1], 2.0 * k[1] * q_e[2], 2.0 * k[2] * q_e[3]]
    if math.isfinite(yaw_rate_ff):
        # World down axis expressed in body: third row of R.
        row = (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))
        rate = [rate[i] + row[i] * yaw_rate_ff for i in range(3)]
    lim = f.max_rate
    return [_clip(rate[i], lim[i]) for i in range(3)]
