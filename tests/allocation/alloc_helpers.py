"""Shared grasps and result checks for the allocation tests (imported by the test modules)."""

from __future__ import annotations

import numpy as np

from qmhil.allocation.result import AllocationResult

GRAVITY = 9.81


def ring_grasp(n: int = 3, radius: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` contacts evenly spaced on a horizontal circle round the CoM (origin), inward normals."""
    angles = 2.0 * np.pi * np.arange(n) / n
    radial = np.stack([np.cos(angles), np.sin(angles), np.zeros(n)], axis=1)
    return radius * radial, -radial, np.zeros(3)


def weight_wrench(mass: float) -> np.ndarray:
    """Hold ``mass`` kg against gravity (NED: down is +z), so the contacts push up: F = -m g e_z."""
    return np.array([0.0, 0.0, -mass * GRAVITY, 0.0, 0.0, 0.0])


def check_result(result: AllocationResult, n: int, mu: float) -> None:
    """Invariants that hold for every result, feasible or not."""
    assert result.forces_W.shape == (n, 3)
    assert result.f_n.shape == (n,)
    assert result.f_s.shape == (n, 2)
    assert result.friction_margin.shape == (n,)
    assert np.all(np.isfinite(result.forces_W))
    assert np.all(np.isfinite(result.f_n)) and np.all(np.isfinite(result.f_s))
    assert np.isfinite(result.objective)
    assert isinstance(result.feasible, bool)
    assert isinstance(result.status, str) and result.status
    assert isinstance(result.iterations, int)
    np.testing.assert_allclose(result.friction_margin, mu * result.f_n - np.linalg.norm(result.f_s, axis=1))
    if result.feasible:
        assert result.violated is None
    else:
        assert isinstance(result.violated, str) and result.violated
