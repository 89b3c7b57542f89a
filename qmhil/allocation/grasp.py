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
    if n_arr.shape[-1:] != (3,):
        raise ValueError(f"normal must have a trailing dimension of 3, got shape {n_arr.shape}")
    norm = np.linalg.norm(n_arr, axis=-1, keepdims=True)
    if np.any(~np.isfinite(norm)) or np.any(norm <= 0.0):
        raise ValueError("normals must be finite and non-zero")
    n_unit = n_arr / norm
    helper_axis = np.argmin(np.abs(n_unit), axis=-1)
    helper = np.zeros_like(n_unit)
    np.put_along_axis(helper, helper_axis[..., None], 1.0, axis=-1)
    t1 = helper - np.sum(helper * n_unit, axis=-1, keepdims=True) * n_unit
    t1 = t1 / np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(n_unit, t1)
    return t1, t2


def contact_frames(normals_W: ArrayLike) -> FloatArray:
    """Per-contact rotation ``R_i = [n_i, t1_i, t2_i]`` (columns), shape ``(N, 3, 3)``.

    ``R_i @ [f_n, f_s1, f_s2]`` is the contact force in the world frame.
    """
    n_arr = np.asarray(normals_W, dtype=np.float64)
    if n_arr.ndim != 2 or n_arr.shape[1] != 3:
        raise ValueError(f"normals_W must have shape (N, 3), got {n_arr.shape}")
    n_unit = n_arr / np.linalg.norm(n_arr, axis=1, keepdims=True)
    t1, t2 = tangent_basis(n_unit)
    return np.stack([n_unit, t1, t2], axis=2)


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


def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _local_wrench_from_frames(r: FloatArray, frames: FloatArray) -> FloatArray:
    """``[R_i; r_i × R_i]`` stacked over contacts as a (6, 3N) matrix; ``frames`` is (N, 3, 3)."""
    n_contacts = frames.shape[0]
    torque = np.cross(r[:, :, None], frames, axis=1)  # (N, 3, 3): column j is r_i × R_i[:, j]
    out = np.empty((6, 3 * n_contacts))
    out[0:3] = frames.transpose(1, 0, 2).reshape(3, 3 * n_contacts)
    out[3:6] = torque.transpose(1, 0, 2).reshape(3, 3 * n_contacts)
    return out
