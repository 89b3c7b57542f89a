"""The production allocator against the exact SOCP on many random grasps (seeded).

Contract, for every grasp: the exact friction cones are never exceeded by more than 1e-6 N, the wrench
is met to 1e-4 ‖w‖ + 1e-6, the objective is within 2 % of the exact optimum, and the problem is reported
feasible whenever the exact SOCP with μ shrunk by 1 % is feasible.
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp
from alloc_helpers import check_result

from qmhil.allocation import PyramidAllocator, SocpAllocator, local_wrench_matrix
from qmhil.allocation.result import AllocationResult
from qmhil.allocation.scenarios import GraspProblem, random_grasp

N_GRASPS = 1000


def _contract_failures(
    problem: GraspProblem, result: AllocationResult, alpha_s: float, alpha_n: float, slip_margin: float
) -> list[str]:
    n = problem.n_contacts
    check_result(result, n, problem.mu)
    mu_eff = (1.0 - slip_margin) * problem.mu
    failures = []
    exact = SocpAllocator(n, problem.mu, alpha_s, alpha_n, slip_margin).solve(
        problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W, problem.fn_max
    )
    shrunk = SocpAllocator(n, 0.99 * problem.mu, alpha_s, alpha_n, slip_margin).solve(
        problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W, problem.fn_max
    )
    if result.feasible:
        slip = float(np.max(np.linalg.norm(result.f_s, axis=1) - mu_eff * result.f_n))
        if slip > 1e-6:
            failures.append(f"cone exceeded by {slip:.3g} N")
        if result.residual > 1e-4 * np.linalg.norm(problem.wrench_W) + 1e-6:
            failures.append(f"wrench residual {result.residual:.3g}")
        if problem.fn_max is not None and np.any(result.f_n > problem.fn_max + 1e-6):
            failures.append("fn_max exceeded")
        if not exact.feasible:
            failures.append(f"feasible but the exact SOCP is not ({exact.status})")
        elif result.objective > 1.02 * exact.objective + 1e-9:
            failures.append(f"objective {result.objective / exact.objective:.4f} x the optimum")
    elif shrunk.feasible:
        failures.append(f"reported {result.status} ({result.violated}) but SOCP(0.99 mu) is feasible")
    return failures


def test_pyramid_matches_exact_socp_on_random_grasps() -> None:
    rng = np.random.default_rng(20240611)
    failures = []
    for k in range(N_GRASPS):
        n = int(rng.integers(3, 13))
        problem = random_grasp(rng, n, mu_range=(0.2, 1.2), fn_max_probability=0.2)
        alpha_s, alpha_n = np.exp(rng.uniform(np.log(0.2), np.log(5.0), size=2))
        slip_margin = float(rng.choice([0.0, 0.0, 0.1]))
        result = PyramidAllocator(n, problem.mu, alpha_s, alpha_n, slip_margin).solve(
            problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W, problem.fn_max
        )
        failures += [
            f"grasp {k} (N={n}): {msg}" for msg in _contract_failures(problem, result, alpha_s, alpha_n, slip_margin)
        ]
    assert not failures, "\n".join(failures)


def test_pyramid_is_feasible_right_at_the_boundary() -> None:
    # Normal-force limits scaled to just above the smallest that the SOCP with μ shrunk by 1 % accepts:
    # the inscribed pyramids alone would call most of these infeasible.
    rng = np.random.default_rng(7)
    failures = []
    count = 0
    while count < 150:
        n = int(rng.integers(3, 9))
        problem = random_grasp(rng, n, kind=str(rng.choice(["ring", "box"])))
        limits = rng.uniform(0.5, 2.0, size=n)
        scale = _smallest_limit_scale(problem, 0.99 * problem.mu, limits)
        if scale is None:
            continue
        count += 1
        fn_max = scale * limits * (1.0 + rng.uniform(0.0, 0.02))
        problem = GraspProblem(
            problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W, problem.mu, fn_max
        )
        result = PyramidAllocator(n, problem.mu, 1.0, 1.0).solve(
            problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W, fn_max
        )
        failures += [f"boundary grasp {count}: {msg}" for msg in _contract_failures(problem, result, 1.0, 1.0, 0.0)]
    assert not failures, "\n".join(failures)


def _smallest_limit_scale(problem: GraspProblem, mu: float, limits: np.ndarray) -> float | None:
    """min t such that the wrench is feasible with f_n,i <= t limits_i and cones of slope mu (Clarabel)."""
    n = problem.n_contacts
    nx = 3 * n + 1
    M = local_wrench_matrix(problem.contact_points_W, problem.normals_W, problem.com_W)
    fn_cols = 3 * np.arange(n)
    A_eq = sp.hstack([sp.csc_matrix(M), sp.csc_matrix((6, 1))])
    rows = np.concatenate([np.arange(n), np.arange(n)])
    cols = np.concatenate([fn_cols, np.full(n, nx - 1)])
    A_up = sp.csc_matrix((np.concatenate([np.ones(n), -limits]), (rows, cols)), shape=(n, nx))
    A_lo = sp.csc_matrix((-np.ones(n), (np.arange(n), fn_cols)), shape=(n, nx))
    cone = np.tile([mu, 1.0, 1.0], n)
    A_soc = sp.csc_matrix((-cone, (np.arange(3 * n), np.arange(3 * n))), shape=(3 * n, nx))
    A = sp.vstack([A_eq, A_up, A_lo, A_soc], format="csc")
    b = np.concatenate([problem.wrench_W, np.zeros(2 * n), np.zeros(3 * n)])
    q = np.zeros(nx)
    q[-1] = 1.0
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    cones = [clarabel.ZeroConeT(6), clarabel.NonnegativeConeT(2 * n)] + [clarabel.SecondOrderConeT(3)] * n
    solution = clarabel.DefaultSolver(sp.csc_matrix((nx, nx)), q, A, b, cones, settings).solve()
    if str(solution.status) != "Solved":
        return None
    return float(solution.x[-1])
