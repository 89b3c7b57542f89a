"""Physical rotor layout of a vehicle: rotor positions, spin directions and the thrust curve.

Rotor order follows PX4's quad-X: 1 front-right (CCW), 2 back-left (CCW), 3 front-left (CW), 4 back-right (CW).
Each rotor pushes along body −z (FRD); a CCW rotor's drag torque turns the body clockwise seen from above,
i.e. positive about +z (down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qmhil.config import RotorConfig

__all__ = ["RotorLayout", "rotor_layout", "command_to_thrust", "thrust_to_command"]

Arr = NDArray[np.float64]


@dataclass(frozen=True)
class RotorLayout:
    positions_B_m: Arr  # (4, 2) x, y in FRD
    spin_ccw: Arr  # (4,) +1 CCW, −1 CW
    max_thrust_N: float  # per rotor
    curve_quadratic_frac: float
    yaw_moment_coeff_m: float
    time_constant_s: float
    wrench_matrix: Arr  # (4, 4): [thrust_total; τx; τy; τz] = W @ rotor_thrusts

    def wrench(self, rotor_thrusts_N: Arr) -> Arr:
        return self.wrench_matrix @ rotor_thrusts_N


def rotor_layout(cfg: RotorConfig) -> RotorLayout:
    a = cfg.arm_length_m / np.sqrt(2.0)
    pos = np.array([[a, a], [-a, -a], [a, -a], [-a, a]])
    spin = np.array([1.0, 1.0, -1.0, -1.0])
    W = np.vstack([np.ones(4), -pos[:, 1], pos[:, 0], spin * cfg.yaw_moment_coeff_m])
    return RotorLayout(
        positions_B_m=pos,
        spin_ccw=spin,
        max_thrust_N=cfg.max_thrust_per_rotor_N,
        curve_quadratic_frac=cfg.thrust_curve_quadratic_frac,
        yaw_moment_coeff_m=cfg.yaw_moment_coeff_m,
        time_constant_s=cfg.motor_time_constant_s,
        wrench_matrix=W,
    )


def command_to_thrust(u: Arr | float, layout: RotorLayout) -> Arr:
    """Static thrust (N) of a motor command u ∈ [0, 1]: T = T_max (a u² + (1 − a) u)."""
    a = layout.curve_quadratic_frac
    if isinstance(u, np.ndarray) and u.ndim == 1 and u.dtype == np.float64:
        # the plant's per-step call on its four commands: the same operations on Python floats
        # (clipped as np.clip clips, NaN kept), without a dozen tiny numpy temporaries
        t_max, b = layout.max_thrust_N, 1.0 - a
        out = []
        for x in u.tolist():
            x = 0.0 if x < 0.0 else x
            x = 1.0 if x > 1.0 else x
            out.append(t_max * (a * x * x + b * x))
        return np.array(out)
    u = np.clip(u, 0.0, 1.0)
    return np.asarray(layout.max_thrust_N * (a * u * u + (1.0 - a) * u))


def thrust_to_command(thrust_N: Arr | float, layout: RotorLayout) -> Arr:
    """Inverse of :func:`command_to_thrust`, clipped to [0, 1]."""
    x = np.clip(np.asarray(thrust_N, dtype=float) / layout.max_thrust_N, 0.0, 1.0)
    a = layout.curve_quadratic_frac
    if a < 1e-9:
        return x
    b = 1.0 - a
    return np.asarray((-b + np.sqrt(b * b + 4.0 * a * x)) / (2.0 * a))
