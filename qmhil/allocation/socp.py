"""Exact reference allocator: the second-order-cone program of eq. (9)-(10), solved by Clarabel.

The problem is set up from scratch on every call (the "exact SOCP set up each tick" baseline). Variables
are the local contact forces ``[f_n, f_s1, f_s2]`` per contact in scaled units; the friction cones are
second-order cones ``‖f_s‖ ≤ μ_eff f_n`` exactly.
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from qmhil.allocation._common import FloatArray, Params, Problem, check_params, diagnose, finalize, prepare
from qmhil.allocation.result import AllocationResult

__all__ = ["SocpAllocator"]

# Weight of the wrench error (scaled units) in the best-effort problem solved when the exact one is
# infeasible.
_SOFT_WRENCH_WEIGHT = 1e6

_STATUS = {
    "Solved": "optimal",
    "AlmostSolved": "inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible",
    "MaxIterations": "max_iter",
    "MaxTime": "max_iter",
}


class SocpAllocator:
    """Exact SOCP allocator (Clarabel), set up per call. Holds only parameters."""

    def __init__(
        self,
        n_contacts: int,
        mu: float,
        alpha_s: float,
        alpha_n: float,
        slip_margin: float = 0.0,
        fn_min: float = 0.0,
    ) -> None:
        self._params = check_params(n_contacts, mu, alpha_s, alpha_n, slip_margin, fn_min)

    @property
    def n_contacts(self) -> int:
        return self._params.n_contacts

    @property
    def params(self) -> Params:
        return self._params

    def reset(self) -> None:
        """Nothing to forget: every call is solved from scratch."""

    def solve(
        self,
        wrench_W: ArrayLike,
        contact_points_W: ArrayLike,
        normals_W: ArrayLike,
        com_W: ArrayLike,
        fn_max: ArrayLike | None = None,
    ) -> AllocationResult:
        params = self._params
        prob = prepare(params, wrench_W, contact_points_W, normals_W, com_W, fn_max)
        if not prob.valid:
            return finalize(params, prob, None, "invalid_input", 0)
        if prob.fn_max is not None and np.any(prob.fn_max < params.fn_min):
            i = int(np.argmax(prob.fn_max < params.fn_min))
            return finalize(params, prob, None, "infeasible", 0, f"normal_force_max[{i}]")

        if not np.any(prob.wrench) and params.fn_min == 0.0:
            return finalize(params, prob, np.zeros(3 * params.n_contacts), "optimal", 0)
        x, status, iters, _ = _solve_socp(params, prob, soft=False)
        if status in ("optimal", "inaccurate"):
            return finalize(params, prob, x, status, iters)
        # Best effort: meet the wrench as closely as the constraints allow, and find what blocks it.
        x_soft, status_soft, iters_soft, duals = _solve_socp(params, prob, soft=True)
        hint = None
        if x_soft is not None and duals is not None:
            hint = diagnose(prob, params, x_soft[0::3], *duals)
        reported = status if status != "optimal" else "infeasible"
        if status_soft not in ("optimal", "inaccurate"):
            x_soft = None
        return finalize(params, prob, x_soft, reported, iters + iters_soft, hint)


# --- private helpers -------------------------------------------------------------------------------


def _solve_socp(
    params: Params, prob: Problem, soft: bool
) -> tuple[FloatArray | None, str, int, tuple[FloatArray, FloatArray, FloatArray] | None]:
    """Solve the exact problem (or its wrench-penalised version); returns local forces in newtons."""
    n = params.n_contacts
    nx = 3 * n
    ne = 6 if soft else 0
    weights = np.tile([params.alpha_n, params.alpha_s, params.alpha_s], n)
    weights = 2.0 * weights / np.max(weights)
    p_diag = np.concatenate([weights, np.full(ne, _SOFT_WRENCH_WEIGHT)])
    P = sp.diags(p_diag, format="csc")
    q = np.zeros(nx + ne)

    fn_cols = 3 * np.arange(n)
    fs = prob.force_scale
    blocks: list[sp.spmatrix] = []
    rhs: list[FloatArray] = []
    cones: list[object] = []

    # Wrench equality (zero cone): M_s x - e = w_s.
    eq = sp.csc_matrix(prob.M_scaled)
    if soft:
        eq = sp.hstack([eq, -sp.eye(6)], format="csc")
    blocks.append(eq)
    rhs.append(prob.wrench_scaled)
    cones.append(clarabel.ZeroConeT(6))

    # Normal-force bounds (nonnegative cone): -f_n <= -fn_min and f_n <= fn_max.
    lower = sp.csc_matrix((-np.ones(n), (np.arange(n), fn_cols)), shape=(n, nx + ne))
    blocks.append(lower)
    rhs.append(np.full(n, -params.fn_min / fs))
    upper_idx = np.zeros(0, dtype=int)
    if prob.fn_max is not None:
        upper_idx = np.flatnonzero(np.isfinite(prob.fn_max))
    if upper_idx.size:
        blocks.append(
            sp.csc_matrix(
                (np.ones(upper_idx.size), (np.arange(upper_idx.size), fn_cols[upper_idx])),
                shape=(upper_idx.size, nx + ne),
            )
        )
        assert prob.fn_max is not None
        rhs.append(prob.fn_max[upper_idx] / fs)
    cones.append(clarabel.NonnegativeConeT(n + upper_idx.size))

    # Friction cones: (mu_eff f_n, f_s1, f_s2) in SOC(3).
    cone_scale = np.tile([params.mu_eff, 1.0, 1.0], n)
    blocks.append(sp.csc_matrix((-cone_scale, (np.arange(nx), np.arange(nx))), shape=(nx, nx + ne)))
    rhs.append(np.zeros(nx))
    cones.extend(clarabel.SecondOrderConeT(3) for _ in range(n))

    A = sp.vstack(blocks, format="csc")
    b = np.concatenate(rhs)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.presolve_enable = False
    settings.max_threads = 1  # tiny problems: a thread pool only costs (and keeps spinning afterwards)
    # Tighter than the defaults (1e-8): this is the reference the production path is measured against.
    settings.tol_gap_abs = 1e-10
    settings.tol_gap_rel = 1e-10
    settings.tol_feas = 1e-10
    try:
        solution = clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
    except Exception:  # the solver's own failure is reported, never raised
        return None, "numerical_error", 0, None
    status = _STATUS.get(str(solution.status), "numerical_error")
    iters = int(solution.iterations)
    x = np.asarray(solution.x, dtype=np.float64)[:nx] * fs
    duals = None
    if soft:
        z = np.asarray(solution.z, dtype=np.float64)
        z_lower = z[6 : 6 + n]
        z_upper = np.zeros(n)
        z_upper[upper_idx] = z[6 + n : 6 + n + upper_idx.size]
        z_cone = z[6 + n + upper_idx.size :].reshape(n, 3)[:, 0]
        duals = (z_cone, z_upper, z_lower)
    if not np.all(np.isfinite(x)):
        return None, "numerical_error", iters, None
    return x, status, iters, duals
