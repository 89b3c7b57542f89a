"""Small quaternion helpers for the mock flight core.

Quaternions are numpy arrays (w, x, y, z), Hamilton product, and a quaternion ``q_W_B`` rotates
body-frame vectors into the world frame: ``v_W = R(q_W_B) @ v_B``. In NED/FRD this is the same
quaternion MAVLink calls "rotation from NED to body FRD" (the attitude of the body).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "canonical",
    "conjugate",
    "euler_zyx",
    "from_axis_angle",
    "from_euler_zyx",
    "from_two_vectors",
    "multiply",
    "norm",
    "normalize",
    "to_rotation_matrix",
]

Vec = NDArray[np.float64]


def multiply(a: ArrayLike, b: ArrayLike) -> Vec:
    """Hamilton product a ⊗ b."""
    aw, ax, ay, az = np.asarray(a, dtype=float).tolist()  # Python floats: the same arithmetic, faster
    bw, bx, by, bz = np.asarray(b, dtype=float).tolist()
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def conjugate(q: ArrayLike) -> Vec:
    """Conjugate (the inverse for a unit quaternion)."""
    w, x, y, z = np.asarray(q, dtype=float).tolist()
    return np.array([w, -x, -y, -z])


def normalize(q: ArrayLike) -> Vec:
    """Unit quaternion in the direction of ``q``; raises ValueError for a zero or non-finite input."""
    qa = np.asarray(q, dtype=float)
    n = norm(qa)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"cannot normalise quaternion {qa!r}")
    return qa / n


def canonical(q: ArrayLike) -> Vec:
    """The same rotation with a non-negative scalar part (shortest-path representative)."""
    qa = np.asarray(q, dtype=float)
    return -qa if qa[0] < 0.0 else qa.copy()


def to_rotation_matrix(q: ArrayLike) -> Vec:
    """Rotation matrix R with v_W = R @ v_B for q = q_W_B (unit quaternion)."""
    w, x, y, z = np.asarray(q, dtype=float).tolist()
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def from_axis_angle(axis: ArrayLike, angle_rad: float) -> Vec:
    """Rotation of ``angle_rad`` about the unit vector ``axis``."""
    ax = np.asarray(axis, dtype=float)
    ax = ax / norm(ax)
    h = 0.5 * angle_rad
    return np.concatenate([[np.cos(h)], np.sin(h) * ax])


def from_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Vec:
    """q = Rz(yaw) Ry(pitch) Rx(roll), the aerospace (3-2-1) convention used by MAVLink ATTITUDE."""
    qz = from_axis_angle((0.0, 0.0, 1.0), yaw_rad)
    qy = from_axis_angle((0.0, 1.0, 0.0), pitch_rad)
    qx = from_axis_angle((1.0, 0.0, 0.0), roll_rad)
    return multiply(multiply(qz, qy), qx)


def euler_zyx(q: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of q = Rz(yaw) Ry(pitch) Rx(roll)."""
    w, x, y, z = np.asarray(q, dtype=float)
    roll = float(np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
    pitch = float(np.arcsin(np.clip(2 * (w * y - x * z), -1.0, 1.0)))
    yaw = float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    return roll, pitch, yaw


def from_two_vectors(u: ArrayLike, v: ArrayLike) -> Vec | None:
    """Shortest rotation taking unit vector u onto unit vector v, or None if they are antiparallel."""
    ua = np.asarray(u, dtype=float)
    va = np.asarray(v, dtype=float)
    c = float(ua @ va)
    if c < -1.0 + 1e-9:
        return None
    u0, u1, u2 = ua.tolist()
    v0, v1, v2 = va.tolist()
    # u × v written out (the same products and differences as np.cross, without its overhead)
    q = np.array([1.0 + c, u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0])
    return q / norm(q)


def norm(x: Vec) -> float:
    """``np.linalg.norm`` of a float64 vector without its Python overhead: the same ``ravel``, dot product and
    (correctly rounded) square root, so the same number; anything else goes to numpy."""
    if type(x) is np.ndarray and x.ndim == 1 and x.dtype == np.float64:
        y = x.ravel(order="K")
        return math.sqrt(y.dot(y))
    return float(np.linalg.norm(x))
