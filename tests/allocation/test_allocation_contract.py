"""Contract tests: every allocator implementation through the same checks and analytic oracles."""

from __future__ import annotations

import numpy as np
import pytest
from alloc_helpers import GRAVITY, check_result, ring_grasp, weight_wrench

from qmhil.allocation import Allocator, distribute, make_allocator, tangent_basis


def test_factory_builds_the_protocol(method: str) -> None:
    allocator = make_allocator(method, 4, mu=0.5, alpha_s=1.0, alpha_n=1.0)
    assert isinstance(allocator, Allocator)
    assert allocator.n_contacts == 4


def test_factory_rejects_unknown_method_and_bad_parameters() -> None:
    with pytest.raises(ValueError):
        make_allocator("simplex", 3, 0.5, 1.0, 1.0)
    with pytest.raises(ValueError):
        make_allocator("osqp", 3, -0.5, 1.0, 1.0)
    with pytest.raises(ValueError):
        make_allocator("clarabel", 3, 0.5, 0.0, 1.0)
    with pytest.raises(ValueError):
        make_allocator("osqp", 3, 0.5, 1.0, 1.0, slip_margin=1.0)


@pytest.mark.parametrize("alphas", [(1.0, 1.0), (0.2, 5.0), (4.0, 0.5)])
@pytest.mark.parametrize("mu", [0.3, 0.8])
def test_three_contacts_at_120_degrees_hold_a_weight(method: str, alphas: tuple[float, float], mu: float) -> None:
    # Symmetry: the normal forces cancel and carry no moment (n_i ∥ r_i), each contact carries a third of
    # the weight as shear straight up, and the objective only asks for as little squeeze as the cone
    # allows: f_n = m g / (3 μ), ‖f_s‖ = m g / 3.
    alpha_s, alpha_n = alphas
    mass = 2.0
    p, n, c = ring_grasp(3)
    result = distribute(weight_wrench(mass), p, n, c, mu, alpha_s, alpha_n, method=method)
    check_result(result, 3, mu)
    assert result.feasible and result.status == "optimal"
    share = mass * GRAVITY / 3.0
    np.testing.assert_allclose(result.f_n, share / mu, rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(result.f_s, axis=1), share, rtol=1e-6)
    for i in range(3):
        t1, t2 = tangent_basis(n[i])
        shear_W = result.f_s[i, 0] * t1 + result.f_s[i, 1] * t2
        np.testing.assert_allclose(shear_W, [0.0, 0.0, -share], atol=1e-6 * share)
    expected = 3.0 * (alpha_s * share**2 + alpha_n * (share / mu) ** 2)
    assert result.objective == pytest.approx(expected, rel=1e-6)
    np.testing.assert_allclose(result.friction_margin, 0.0, atol=1e-6 * share)
    assert result.residual <= 1e-9 * mass * GRAVITY


def test_world_forces_reproduce_the_wrench(method: str) -> None:
    p, n, c = ring_grasp(4)
    wrench = np.array([3.0, -2.0, -20.0, 0.5, -0.3, 0.8])
    result = distribute(wrench, p, n, c, 0.6, 1.0, 1.0, method=method)
    assert result.feasible
    moments = np.cross(p - c, result.forces_W)
    np.testing.assert_allclose(np.concatenate([result.forces_W.sum(axis=0), moments.sum(axis=0)]), wrench, atol=1e-7)
    for i in range(4):
        t1, t2 = tangent_basis(n[i])
        np.testing.assert_allclose(
            result.forces_W[i], result.f_n[i] * n[i] + result.f_s[i, 0] * t1 + result.f_s[i, 1] * t2
        )


def test_slip_margin_shrinks_the_cone_but_the_margin_uses_the_true_mu(method: str) -> None:
    mu, margin = 0.5, 0.2
    mass = 1.5
    p, n, c = ring_grasp(3)
    result = distribute(weight_wrench(mass), p, n, c, mu, 1.0, 1.0, method=method, slip_margin=margin)
    assert result.feasible
    share = mass * GRAVITY / 3.0
    mu_eff = (1.0 - margin) * mu
    np.testing.assert_allclose(result.f_n, share / mu_eff, rtol=1e-6)
    # With the true mu the contacts keep mu f_n - ‖f_s‖ = share (mu / mu_eff - 1) in reserve.
    np.testing.assert_allclose(result.friction_margin, share * (mu / mu_eff - 1.0), rtol=1e-5)


def test_fn_min_raises_the_squeeze(method: str) -> None:
    p, n, c = ring_grasp(3)
    result = distribute(weight_wrench(1.0), p, n, c, 0.8, 1.0, 1.0, method=method, fn_min=20.0)
    assert result.feasible
    np.testing.assert_allclose(result.f_n, 20.0, rtol=1e-6)


def test_fn_max_above_the_need_changes_nothing_and_at_the_need_still_works(method: str) -> None:
    mu, mass = 0.5, 1.0
    p, n, c = ring_grasp(3)
    need = mass * GRAVITY / (3.0 * mu)
    free = distribute(weight_wrench(mass), p, n, c, mu, 1.0, 1.0, method=method)
    loose = distribute(weight_wrench(mass), p, n, c, mu, 1.0, 1.0, method=method, fn_max=np.full(3, 5 * need))
    tight = distribute(weight_wrench(mass), p, n, c, mu, 1.0, 1.0, method=method, fn_max=np.full(3, need))
    assert loose.feasible and tight.feasible
    np.testing.assert_allclose(loose.forces_W, free.forces_W, atol=1e-6)
    np.testing.assert_allclose(tight.f_n, need, rtol=1e-6)
    assert np.all(tight.f_n <= need * (1 + 1e-9))


def test_fn_max_too_small_is_infeasible_and_names_the_limit(method: str) -> None:
    mu, mass = 0.5, 1.0
    p, n, c = ring_grasp(3)
    need = mass * GRAVITY / (3.0 * mu)
    fn_max = np.array([0.5, 2.0, 2.0]) * need
    result = distribute(weight_wrench(mass), p, n, c, mu, 1.0, 1.0, method=method, fn_max=fn_max)
    check_result(result, 3, mu)
    assert not result.feasible
    assert result.status == "infeasible"
    assert result.violated is not None and result.violated.startswith("normal_force_max")
    # Best effort: the returned forces still respect every limit; only the wrench is missed.
    assert np.all(result.f_n <= fn_max * (1 + 1e-6) + 1e-9)
    assert np.all(result.friction_margin >= -1e-6)
    assert result.residual > 1e-3


def test_fn_max_below_fn_min_is_infeasible(method: str) -> None:
    p, n, c = ring_grasp(3)
    result = distribute(weight_wrench(1.0), p, n, c, 0.5, 1.0, 1.0, method=method, fn_min=5.0, fn_max=[10.0, 1.0, 10.0])
    check_result(result, 3, 0.5)
    assert not result.feasible
    assert result.violated == "normal_force_max[1]"


def test_one_sided_grasp_cannot_pull(method: str) -> None:
    # Three contacts under the object pushing up (-z, NED); a downward pull is impossible for any mu.
    p = np.array([[0.3, 0.0, 0.2], [-0.15, 0.26, 0.2], [-0.15, -0.26, 0.2]])
    n = np.tile([0.0, 0.0, -1.0], (3, 1))
    wrench = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])
    result = distribute(wrench, p, n, np.zeros(3), 0.05, 1.0, 1.0, method=method)
    check_result(result, 3, 0.05)
    assert not result.feasible and result.status == "infeasible"
    assert result.violated is not None


def test_no_friction_cannot_hold_a_weight_from_the_side(method: str) -> None:
    p, n, c = ring_grasp(4)
    result = distribute(weight_wrench(1.0), p, n, c, 0.0, 1.0, 1.0, method=method)
    check_result(result, 4, 0.0)
    assert not result.feasible
    assert result.violated is not None and result.violated.startswith(("friction_cone", "wrench"))
    np.testing.assert_allclose(result.f_s, 0.0, atol=1e-9)


def test_zero_wrench_gives_zero_forces(method: str) -> None:
    p, n, c = ring_grasp(5)
    result = distribute(np.zeros(6), p, n, c, 0.5, 1.0, 1.0, method=method)
    assert result.feasible
    np.testing.assert_allclose(result.forces_W, 0.0, atol=1e-9)


def test_non_finite_input_is_reported_not_raised(method: str) -> None:
    p, n, c = ring_grasp(3)
    n = n.copy()
    n[1, 0] = np.nan
    allocator = make_allocator(method, 3, 0.5, 1.0, 1.0)
    result = allocator.solve(weight_wrench(1.0), p, n, c)
    check_result(result, 3, 0.5)
    assert not result.feasible and result.status == "invalid_input"
    bad_wrench = weight_wrench(1.0)
    bad_wrench[2] = np.inf
    result = allocator.solve(bad_wrench, *ring_grasp(3))
    assert not result.feasible and np.all(np.isfinite(result.forces_W))
    # ... and the allocator still works afterwards.
    assert allocator.solve(weight_wrench(1.0), *ring_grasp(3)).feasible


def test_malformed_shapes_raise(method: str) -> None:
    p, n, c = ring_grasp(3)
    allocator = make_allocator(method, 3, 0.5, 1.0, 1.0)
    with pytest.raises(ValueError):
        allocator.solve(np.zeros(5), p, n, c)
    with pytest.raises(ValueError):
        allocator.solve(np.zeros(6), p[:2], n, c)
    with pytest.raises(ValueError):
        allocator.solve(np.zeros(6), p, n[:, :2], c)
    with pytest.raises(ValueError):
        allocator.solve(np.zeros(6), p, n, np.zeros(2))
    with pytest.raises(ValueError):
        allocator.solve(np.zeros(6), p, n, c, fn_max=np.ones(4))
