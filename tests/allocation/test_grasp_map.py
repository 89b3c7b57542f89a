"""Grasp geometry: tangent bases and the grasp map against hand-built matrices."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from qmhil.allocation import contact_frames, grasp_matrix, local_wrench_matrix, tangent_basis


def test_grasp_matrix_two_contacts_by_hand() -> None:
    p = np.array([[1.0, 2.0, 3.0], [0.0, -1.0, 0.5]])
    c = np.array([0.5, 0.0, 1.0])
    # r1 = (0.5, 2, 2), r2 = (-0.5, -1, -0.5); [r]x = [[0, -rz, ry], [rz, 0, -rx], [-ry, rx, 0]].
    expected = np.array(
        [
            [1, 0, 0, 1, 0, 0],
            [0, 1, 0, 0, 1, 0],
            [0, 0, 1, 0, 0, 1],
            [0, -2.0, 2.0, 0, 0.5, -1.0],
            [2.0, 0, -0.5, -0.5, 0, 0.5],
            [-2.0, 0.5, 0, 1.0, -0.5, 0],
        ]
    )
    np.testing.assert_allclose(grasp_matrix(p, c), expected)


def test_grasp_matrix_gives_force_and_moment() -> None:
    # A 2 N push along +x at (0, 1, 0) about the origin is F = (2, 0, 0), T = r x f = (0, 0, -2).
    G = grasp_matrix(np.array([[0.0, 1.0, 0.0]]), np.zeros(3))
    np.testing.assert_allclose(G @ np.array([2.0, 0.0, 0.0]), [2, 0, 0, 0, 0, -2])


@pytest.mark.parametrize(
    "n",
    [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0], [1, 1, 1], [0.3, -0.2, 0.9], [1e-9, 1.0, 0.0]],
)
def test_tangent_basis_is_orthonormal_right_handed(n: list[float]) -> None:
    n_unit = np.asarray(n) / np.linalg.norm(n)
    t1, t2 = tangent_basis(n)
    R = np.column_stack([t1, t2, n_unit])
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(np.cross(t1, t2), n_unit, atol=1e-12)


def test_tangent_basis_is_deterministic_and_batched() -> None:
    rng = np.random.default_rng(3)
    normals = rng.normal(size=(20, 3))
    t1, t2 = tangent_basis(normals)
    for i in range(20):
        s1, s2 = tangent_basis(normals[i])
        np.testing.assert_array_equal(s1, t1[i])
        np.testing.assert_array_equal(s2, t2[i])
    # Vertical normal: the helper axis is x (lowest index among the least aligned).
    t1, t2 = tangent_basis([0.0, 0.0, -1.0])
    np.testing.assert_allclose(t1, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(t2, [0.0, -1.0, 0.0])


def test_local_wrench_matrix_is_grasp_matrix_times_frames() -> None:
    rng = np.random.default_rng(4)
    p = rng.normal(size=(5, 3))
    n = rng.normal(size=(5, 3))
    c = rng.normal(size=3)
    frames = contact_frames(n)
    np.testing.assert_allclose(
        local_wrench_matrix(p, n, c), grasp_matrix(p, c) @ scipy.linalg.block_diag(*frames), atol=1e-12
    )


def test_bad_shapes_raise() -> None:
    with pytest.raises(ValueError):
        grasp_matrix(np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ValueError):
        grasp_matrix(np.zeros((3, 3)), np.zeros(2))
    with pytest.raises(ValueError):
        tangent_basis([0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        tangent_basis([1.0, 0.0])
