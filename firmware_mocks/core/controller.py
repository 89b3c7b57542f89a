"""The whole mock flight core in one pure step: attitude (or rate) loop, then the mixer.

This is what a mock autopilot runs at its control rate (PX4: 250 Hz): setpoint + estimated state
in, motor commands out, with the mixer's saturation flag fed back to the rate integrator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from firmware_mocks.core.attitude import AttitudeParams, AttitudeState, attitude_step, rate_step
from firmware_mocks.core.mixer import RotorGeometry, mix, quad_x, thrust_norm_to_newtons

__all__ = ["ControllerOutput", "ControllerParams", "ControllerState", "controller_step"]

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class ControllerParams:
    attitude: AttitudeParams = field(default_factory=AttitudeParams)
    geometry: RotorGeometry = field(default_factory=quad_x)
    allow_thrust_increase: bool = True
    """Mixer may raise the collective to keep roll/pitch authority (PX4 airmode roll/pitch)."""


@dataclass(frozen=True)
class ControllerState:
    attitude: AttitudeState = field(default_factory=AttitudeState)
    saturated: bool = False
    """Mixer saturation flag of the previous step."""


@dataclass(frozen=True)
class ControllerOutput:
    motor_commands_u: Vec
    """Per-motor command in [0, 1], geometry order."""
    rotor_thrusts_N: Vec
    """Per-rotor thrust the commands produce through the thrust curve, N."""
    torque_sp_B: Vec
    """Torque requested by the rate loop (before saturation), N·m, body FRD."""
    rate_sp_B: Vec
    """Body-rate setpoint, rad/s."""
    thrust_sp_N: float
    """Collective thrust requested, N (before saturation)."""
    saturated: bool


def controller_step(
    state: ControllerState,
    q_W_B: ArrayLike,
    omega_B: ArrayLike,
    thrust_norm: float,
    params: ControllerParams,
    dt_s: float,
    *,
    q_sp: ArrayLike | None = None,
    rate_sp_B: ArrayLike | None = None,
    yaw_rate_ff: float = float("nan"),
) -> tuple[ControllerState, ControllerOutput]:
    """Run one control step for an attitude setpoint ``q_sp`` or (exclusively) a body-rate setpoint.

    ``thrust_norm`` is the collective normalised thrust in [0, 1] (SET_ATTITUDE_TARGET ``thrust``).
    """
    if (q_sp is None) == (rate_sp_B is None):
        raise ValueError("give exactly one of q_sp or rate_sp_B")
    thrust_N = thrust_norm_to_newtons(float(thrust_norm), params.geometry) if math.isfinite(thrust_norm) else 0.0
    if q_sp is not None:
        att, torque, rate_sp = attitude_step(
            state.attitude, q_W_B, omega_B, q_sp, yaw_rate_ff, state.saturated, params.attitude, dt_s
        )
    else:
        rate_sp = np.asarray(rate_sp_B, dtype=float).reshape(3)
        lim = np.asarray(params.attitude.max_rate_rad_s, dtype=float)
        rate_sp = np.clip(rate_sp, -lim, lim)
        att, torque = rate_step(state.attitude, omega_B, rate_sp, state.saturated, params.attitude, dt_s)
    thrusts, commands, saturated = mix(
        thrust_N, torque, params.geometry, allow_thrust_increase=params.allow_thrust_increase
    )
    out = ControllerOutput(
        motor_commands_u=commands,
        rotor_thrusts_N=thrusts,
        torque_sp_B=torque,
        rate_sp_B=rate_sp,
        thrust_sp_N=thrust_N,
        saturated=saturated,
    )
    return ControllerState(attitude=att, saturated=saturated), out
