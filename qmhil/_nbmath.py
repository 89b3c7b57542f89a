"""Small numba helpers shared by the compiled kernels (plant, agent controller)."""

from __future__ import annotations

import math

from numba import njit

__all__ = ["rot_to_quat_wxyz"]


@njit(cache=True, error_model="numpy", inline="always")
def rot_to_quat_wxyz(m00: float, m01: float, m02: float, m10: float, m11: float, m12: float, m20: float,
                     m21: float, m22: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z), w ≥ 0, of the rotation matrix ``m`` (Shepperd's method; the same
    operations as :func:`qmhil.rotations.rot_to_quat`)."""
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        qw, qx, qy, qz = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        qw, qx, qy, qz = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        qw, qx, qy, qz = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        qw, qx, qy, qz = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw / nq, qx / nq, qy / nq, qz / nq
    if not qw >= 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    return qw, qx, qy, qz
