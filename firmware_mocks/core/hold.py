"""Level-and-hold / land-in-place law the mock runs outside OFFBOARD (Hold, Land, failsafes).

No RC and no navigator: the vehicle is kept level at a fixed yaw and its vertical velocity is
controlled — towards the hold altitude (Hold and the position/altitude fallbacks) or down at a
constant speed (Land). The output is the same (attitude, collective thrust) pair an offboard
setpoint carries, so it goes through the same attitude core and mixer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from firmware_mocks.core import quat
from firmware_mocks.core.mixer import RotorGeometry, thrust_newtons_to_norm, thrust_norm_to_newtons

__all__ = ["HoldParams", "hold_setpoint"]

Vec = NDArray[np.float64]
_G = 9.81


@dataclass(frozen=True)
class HoldParams:
    hover_thrust_norm: float = 0.5
    """Collective normalised thrust that balances the weight (PX4 MPC_THR_HOVER)."""
    kp_z: float = 1.0
    """Altitude error → vertical velocity setpoint, 1/s."""
    kv_z: float = 3.0
    """Vertical velocity error → vertical acceleration, 1/s."""
    max_vz_m_s: float = 1.0
    """Limit of the hold velocity setpoint, m/s."""
    max_accel_m_s2: float = 4.0
    """Limit of the commanded vertical acceleration, m/s²."""
    max_thrust_norm: float = 0.9


def hold_setpoint(
    q_W_B: Vec,
    p_W: Vec,
    v_W: Vec,
    yaw_rad: float,
    z_hold_m: float | None,
    descend_m_s: float,
    geometry: RotorGeometry,
    params: HoldParams,
) -> tuple[Vec, float]:
    """Level attitude at ``yaw_rad`` and the collective thrust for the vertical law.

    ``z_hold_m`` (NED down) holds an altitude; with ``None`` the vehicle descends at ``descend_m_s``.
    Returns ``(q_sp, thrust_norm)``.
    """
    q_sp = quat.from_axis_angle((0.0, 0.0, 1.0), yaw_rad)
    if z_hold_m is None:
        vz_sp = float(descend_m_s)
    else:
        vz_sp = float(np.clip(params.kp_z * (z_hold_m - float(p_W[2])), -params.max_vz_m_s, params.max_vz_m_s))
    a_down = float(np.clip(params.kv_z * (vz_sp - float(v_W[2])), -params.max_accel_m_s2, params.max_accel_m_s2))
    hover_N = thrust_norm_to_newtons(params.hover_thrust_norm, geometry)
    # Thrust (per unit weight) to get a downward acceleration a_down: (g − a_down) / g, tilt-compensated.
    r = quat.to_rotation_matrix(q_W_B)
    cos_tilt = max(float(r[2, 2]), 0.5)
    thrust_N = hover_N * (_G - a_down) / _G / cos_tilt
    thrust_norm = float(np.clip(thrust_newtons_to_norm(thrust_N, geometry), 0.0, params.max_thrust_norm))
    return q_sp, thrust_norm
