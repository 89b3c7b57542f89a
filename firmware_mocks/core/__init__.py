"""Pure flight-control core of the mock autopilots: attitude/rate control and motor mixing.

Everything here is a pure function of (state, inputs, params, dt_s); no clocks, sockets or logging.
Conventions: world NED, body FRD, quaternions (w, x, y, z) rotating body→world, SI units.
"""

from firmware_mocks.core.attitude import (
    AttitudeParams,
    AttitudeState,
    attitude_rate_setpoint,
    attitude_step,
    rate_step,
)
from firmware_mocks.core.controller import (
    ControllerOutput,
    ControllerParams,
    ControllerState,
    controller_step,
)
from firmware_mocks.core.mixer import (
    Rotor,
    RotorGeometry,
    command_to_thrust,
    mix,
    quad_x,
    thrust_newtons_to_norm,
    thrust_norm_to_newtons,
    thrust_to_command,
)

__all__ = [
    "AttitudeParams",
    "AttitudeState",
    "ControllerOutput",
    "ControllerParams",
    "ControllerState",
    "Rotor",
    "RotorGeometry",
    "attitude_rate_setpoint",
    "attitude_step",
    "command_to_thrust",
    "controller_step",
    "mix",
    "quad_x",
    "rate_step",
    "thrust_newtons_to_norm",
    "thrust_norm_to_newtons",
    "thrust_to_command",
]
