"""The stateful allocator reused over changing problems (the warm-start path) equals fresh solves."""

from __future__ import annotations

import numpy as np
import pytest
from alloc_helpers import check_result, ring_grasp, weight_wrench

from qmhil.allocation import PyramidAllocator, SocpAllocator, distribute
from qmhil.allocation.scenarios import grasp_sequence, random_grasp


@pytest.mark.parametrize("n_contacts", [3, 6, 12])
def test_warm_started_sequence_equals_one_shot(n_contacts: int) -> None:
    rng = np.random.default_rng(100 + n_contacts)
    sequence = grasp_sequence(rng, n_contacts, 150, rotation_step=0.02, wrench_step=0.02)
    mu = sequence[0].mu
    persistent = PyramidAllocator(n_contacts, mu, 1.0, 0.5)
    for k, problem in enumerate(sequence):
        args = (problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W)
        warm = persistent.solve(*args)
        check_result(warm, n_contacts, mu)
        if k % 10:
            continue
        fresh = distribute(*args, mu, 1.0, 0.5, method="osqp")
        exact = SocpAllocator(n_contacts, mu, 1.0, 0.5).solve(*args)
        assert warm.feasible == fresh.feasible == exact.feasible
        if warm.feasible:
            scale = float(np.linalg.norm(problem.wrench_W))
            np.testing.assert_allclose(warm.forces_W, fresh.forces_W, atol=1e-6 * scale)
            assert warm.objective == pytest.approx(fresh.objective, rel=1e-6)
            assert warm.objective == pytest.approx(exact.objective, rel=1e-6)


def test_reuse_across_unrelated_problems_infeasible_ones_and_limits() -> None:
    rng = np.random.default_rng(5)
    allocator = PyramidAllocator(6, 0.6, 1.0, 1.0)
    for k in range(120):
        problem = random_grasp(rng, 6, mu_range=(0.6, 0.6), fn_max_probability=0.3)
        args = (problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W, problem.fn_max)
        if k % 7 == 3:
            result = allocator.solve(np.full(6, np.nan), *args[1:])  # garbage tick in between
            assert not result.feasible
            continue
        warm = allocator.solve(*args)
        fresh = PyramidAllocator(6, 0.6, 1.0, 1.0).solve(*args)
        check_result(warm, 6, 0.6)
        assert warm.feasible == fresh.feasible
        if warm.feasible:
            assert warm.objective == pytest.approx(fresh.objective, rel=1e-6)


def test_reset_forgets_the_warm_start() -> None:
    p, n, c = ring_grasp(4)
    allocator = PyramidAllocator(4, 0.5, 1.0, 1.0)
    first = allocator.solve(weight_wrench(1.0), p, n, c)
    allocator.reset()
    again = allocator.solve(weight_wrench(1.0), p, n, c)
    np.testing.assert_allclose(first.forces_W, again.forces_W, atol=1e-9)
