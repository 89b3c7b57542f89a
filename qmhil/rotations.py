"""Rotation helpers in the project's conventions: quaternions (w, x, y, z), body→world, NED/FRD."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from firmware_mocks.core.quat import norm as _quat_norm

__all__ = [
    "cross3",
    "vec_norm",
    "skew",
    "vee",
    "quat_to_rot",
    "rot_to_quat",
    "quat_mul",
    "quat_conj",
    "rpy_to_rot",
    "rot_to_rpy",
    "yaw_of",
]

Vec = NDArray[np.float64]


def cross3(a: Vec, b: Vec) -> Vec:
    """a × b for 3-vectors (numpy.cross costs ~20× more on small arrays)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


vec_norm = _quat_norm
"""``np.linalg.norm`` of a float64 vector without its Python overhead (the mock core's, the same number)."""


def skew(v: Vec) -> Vec:
    """Cross-product matrix: skew(a) @ b == a × b."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def vee(m: Vec) -> Vec:
    """Inverse of :func:`skew` for a skew-symmetric 3×3 matrix."""
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def quat_to_rot(q: Vec) -> Vec:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = _floats(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_to_quat(r: Vec) -> Vec:
    """Unit quaternion (w, x, y, z) with w ≥ 0 of a rotation matrix (Shepperd's method)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = _rows(r)  # Python floats: same arithmetic
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s])
    elif m00 > m11 and m00 > m22:
        s = 2.0 * np.sqrt(1.0 + m00 - m11 - m22)
        q = np.array([(m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s])
    elif m11 > m22:
        s = 2.0 * np.sqrt(1.0 + m11 - m00 - m22)
        q = np.array([(m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m22 - m00 - m11)
        q = np.array([(m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s])
    q = q / vec_norm(q)
    return q if q[0] >= 0.0 else -q


def quat_mul(a: Vec, b: Vec) -> Vec:
    """Hamilton product a ⊗ b."""
    aw, ax, ay, az = _floats(a)
    bw, bx, by, bz = _floats(b)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: Vec) -> Vec:
    w, x, y, z = _floats(q)
    return np.array([w, -x, -y, -z])


def rpy_to_rot(roll: float, pitch: float, yaw: float) -> Vec:
    """R = Rz(yaw) Ry(pitch) Rx(roll), the aerospace ZYX convention."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rot_to_rpy(r: Vec) -> Vec:
    """Roll, pitch, yaw (ZYX) of a rotation matrix."""
    (r00, _, _), (r10, _, _), (r20, r21, r22) = _rows(r)
    s = -1.0 if r20 < -1.0 else r20  # np.clip(r20, -1, 1), NaN kept
    s = 1.0 if s > 1.0 else s
    pitch = -np.arcsin(s)
    roll = np.arctan2(r21, r22)
    yaw = np.arctan2(r10, r00)
    return np.array([roll, pitch, yaw])


def yaw_of(r: Vec) -> float:
    return float(np.arctan2(r[1, 0], r[0, 0]))


def _floats(v: Vec) -> list[float]:
    """The elements as Python floats: the same IEEE arithmetic as on numpy scalars, several times faster."""
    return v.tolist() if isinstance(v, np.ndarray) else list(v)


def _rows(r: Vec) -> list[list[float]]:
    return r.tolist() if isinstance(r, np.ndarray) else [list(row) for row in r]
