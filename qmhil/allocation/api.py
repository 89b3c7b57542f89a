"""One-shot distribution and the allocator factory (paper III-B, eq. (9)-(10))."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from qmhil.allocation.pyramid import PyramidAllocator
from qmhil.allocation.result import AllocationResult, Allocator
from qmhil.allocation.socp import SocpAllocator

__all__ = ["METHODS", "distribute", "make_allocator"]

METHODS = ("osqp", "clarabel")
"""``"osqp"``: :class:`PyramidAllocator` (production); ``"clarabel"``: :class:`SocpAllocator` (exact
reference)."""


def make_allocator(
    method: str,
    n_contacts: int,
    mu: float,
    alpha_s: float,
    alpha_n: float,
    slip_margin: float = 0.0,
    fn_min: float = 0.0,
    pyramid_facets: int = 8,
) -> Allocator:
    """An allocator for ``n_contacts`` contacts with friction ``mu`` (used as ``(1 − slip_margin) μ``),
    objective weights ``alpha_s`` (shear) and ``alpha_n`` (normal), normal forces ``>= fn_min`` N.

    ``pyramid_facets`` is only used by ``"osqp"``. ``ValueError`` for an unknown method or bad values.
    """
    if method == "osqp":
        return PyramidAllocator(n_contacts, mu, alpha_s, alpha_n, slip_margin, fn_min, pyramid_facets)
    if method == "clarabel":
        return SocpAllocator(n_contacts, mu, alpha_s, alpha_n, slip_margin, fn_min)
    raise ValueError(f"unknown allocation method {method!r}; expected one of {METHODS}")


def distribute(
    wrench_W: ArrayLike,
    contact_points_W: ArrayLike,
    normals_W: ArrayLike,
    com_W: ArrayLike,
    mu: float,
    alpha_s: float,
    alpha_n: float,
    method: str = "osqp",
    slip_margin: float = 0.0,
    fn_max: ArrayLike | None = None,
    fn_min: float = 0.0,
) -> AllocationResult:
    """Distribute ``wrench_W = [F; T]`` (6,) over the contacts, once (no warm start).

    ``contact_points_W`` (N, 3) and ``normals_W`` (N, 3, inward unit normals) in the world frame,
    torques about ``com_W`` (3,); optional per-contact normal-force limit ``fn_max`` (N,), N. For a
    control loop keep an allocator from :func:`make_allocator` instead: it is set up once and
    warm-started.
    """
    points = np.asarray(contact_points_W, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 1:
        raise ValueError(f"contact_points_W must have shape (N, 3) with N >= 1, got {points.shape}")
    allocator = make_allocator(method, points.shape[0], mu, alpha_s, alpha_n, slip_margin, fn_min)
    return allocator.solve(wrench_W, points, normals_W, com_W, fn_max)
