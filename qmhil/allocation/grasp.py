"""Grasp geometry for contact-force distribution: tangent bases and the grasp map of eq. (9).

All vectors are in the world frame (NED), SI units. A contact i at ``p_W[i]`` with inward unit normal
``n_W[i]`` (the direction in which a positive normal force pushes the object) carries the force
``f_i = f_n,i n_i + f_s1,i t1_i + f_s2,i t2_i`` on the object.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "contact_frames",
    "grasp_matrix",
    "local_wrench_matrix",
    "tangent_basis",
]

FloatArray = NDArray[np.float64]


def tangent_basis(n: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Deterministic orthonormal tangents ``(t1, t2)`` with ``t1 × t2 = n`` (right-handed ``(t1, t2, n)``).

    ``n`` is one unit normal ``(3,)`` or a stack ``(..., 3)``; it is normalised here. ``t1`` is the world
    axis least aligned with ``n`` (lowest index on ties) with its ``n`` component removed, ``t2 = n × t1``.
    """
    n_arr = np.asarray(n, dtype=np.float64)
    if n_arr.ndim == 0 or n_arr.shape[-1] != 3:
        raise ValueError(f"normal must have a trailing dimension of 3, got shape {n_arr.shape}")
    flat = n_arr.reshape(-1, 3)
    norm = np.sqrt((flat * flat).sum(axis=1))
    if not (np.isfinite(norm).all() and norm.min(initial=1.0) > 0.0):
        raise ValueError("normals must be finite and non-zero")
    t1, t2 = _tangents(flat / norm[:, None])
    return t1.reshape(n_arr.shape), t2.reshape(n_arr.shape)


def contact_frames(normals_W: ArrayLike) -> FloatArray:
    """Per-contact rotation ``R_i = [n_i, t1_i, t2_i]`` (columns), shape ``(N, 3, 3)``.

    ``R_i @ [f_n, f_s1, f_s2]`` is the contact force in the world frame.
    """
    n_arr = np.asarray(normals_W, dtype=np.float64)
    if n_arr.ndim != 2 or n_arr.shape[1] != 3:
        raise ValueError(f"normals_W must have shape (N, 3), got {n_arr.shape}")
    n_unit = n_arr / np.sqrt((n_arr * n_arr).sum(axis=1))[:, None]
    return _frames(n_unit)


def grasp_matrix(contact_points_W: ArrayLike, com_W: ArrayLike) -> FloatArray:
    """Grasp map ``G`` (6, 3N) with ``[F; T] = G @ concat(f_i)`` for world-frame contact forces ``f_i``.

    Column block i is ``[I_3; [p_i − c]×]``: the force and its moment about the centre of mass ``c``.
    """
    p = np.asarray(contact_points_W, dtype=np.float64)
    c = np.asarray(com_W, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"contact_points_W must have shape (N, 3), got {p.shape}")
    if c.shape != (3,):
        raise ValueError(f"com_W must have shape (3,), got {c.shape}")
    n_contacts = p.shape[0]
    r = p - c
    G = np.zeros((6, 3 * n_contacts))
    for i in range(n_contacts):
        G[0:3, 3 * i : 3 * i + 3] = np.eye(3)
        G[3:6, 3 * i : 3 * i + 3] = _skew(r[i])
    return G


def local_wrench_matrix(contact_points_W: ArrayLike, normals_W: ArrayLike, com_W: ArrayLike) -> FloatArray:
    """Map (6, 3N) from the local contact forces ``[f_n, f_s1, f_s2]`` per contact to the wrench ``[F; T]``.

    Equals ``grasp_matrix(p, c) @ blockdiag(R_i)`` with ``R_i`` from :func:`contact_frames`; computed
    vectorised because the allocators rebuild it every tick.
    """
    p = np.asarray(contact_points_W, dtype=np.float64)
    c = np.asarray(com_W, dtype=np.float64)
    frames = contact_frames(normals_W)
    return _local_wrench_from_frames(p - c, frames)


# --- private helpers -------------------------------------------------------------------------------

# cross(a, b) = a[_P1] * b[_P2] - a[_P2] * b[_P1] along the vector axis.
_P1 = np.array([1, 2, 0])
_P2 = np.array([2, 0, 1])
_EYE3 = np.eye(3)


def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _tangents(n_unit: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Tangents of unit normals (N, 3): t1 = e_a − n_a n normalised (a = least aligned axis), t2 = n × t1.

    Written with ``take`` rather than fancy indexing: this runs every tick and numpy's 2-D fancy
    indexing costs microseconds per call.
    """
    axis = np.abs(n_unit).argmin(axis=1)
    helper = _EYE3.take(axis, axis=0)
    n_a = n_unit.reshape(-1).take(3 * np.arange(n_unit.shape[0]) + axis)
    t1 = helper - n_a[:, None] * n_unit
    t1 *= (1.0 / np.sqrt((t1 * t1).sum(axis=1)))[:, None]
    t2 = n_unit.take(_P1, axis=1) * t1.take(_P2, axis=1) - n_unit.take(_P2, axis=1) * t1.take(_P1, axis=1)
    return t1, t2


def _frames(n_unit: FloatArray) -> FloatArray:
    """Columns (n, t1, t2) per contact, (N, 3, 3)."""
    t1, t2 = _tangents(n_unit)
    frames = np.empty((n_unit.shape[0], 3, 3))
    frames[:, :, 0] = n_unit
    frames[:, :, 1] = t1
    frames[:, :, 2] = t2
    return frames


def _local_wrench_from_frames(r: FloatArray, frames: FloatArray) -> FloatArray:
    """``[R_i; r_i × R_i]`` stacked over contacts as a (6, 3N) matrix; ``frames`` is (N, 3, 3)."""
    n_contacts = frames.shape[0]
    torque = r.take(_P1, axis=1)[:, :, None] * frames.take(_P2, axis=1) - r.take(_P2, axis=1)[:, :, None] * (
        frames.take(_P1, axis=1)
    )
    out = np.empty((6, 3 * n_contacts))
    out[0:3] = frames.transpose(1, 0, 2).reshape(3, 3 * n_contacts)
    out[3:6] = torque.transpose(1, 0, 2).reshape(3, 3 * n_contacts)
    return out
