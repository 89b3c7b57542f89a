"""Exact polish: Newton on the KKT system of the friction-cone problem for a guessed active set.

Given a near-solution (from a pyramid QP, or the previous tick) and a guess of which constraints are
active, solve the equality-constrained problem

    min ½ xᵀ diag(p) x   s.t.   M x = w,
                              μ f_n,i − ‖f_s,i‖ = 0   for i in ``cone`` (shear on the exact cone),
                              f_n,i = lo_i / hi_i     for i in ``lower`` / ``upper``,
                              x_i = 0                 for i in ``apex`` (contact unloaded, lo_i = 0),

by Newton's method (SQP with the exact cone curvature), then check every KKT condition of the full
problem: multiplier signs, the cone and bounds of the contacts left out, and for unloaded contacts that
the objective gradient lies in the dual cone. Since the problem is convex, a point that passes is the
exact optimum. When a check fails, the active set is corrected and Newton continues, a few times at
most; then the caller falls back to its safe (inscribed-pyramid) answer.

Everything is in the allocators' scaled units; ``x`` is the local contact forces ``[f_n, f_s1, f_s2]``
stacked over contacts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_NEWTON_TOL = 1e-11
_SIGN_TOL = 1e-9
_FEAS_TOL = 1e-10
_APEX_FN = 1e-7


@dataclass(frozen=True)
class ActiveSet:
    cone: BoolArray  # (N,) shear on the cone boundary
    lower: BoolArray  # (N,) f_n at its lower bound (and loaded)
    upper: BoolArray  # (N,) f_n at its upper bound
    apex: BoolArray  # (N,) contact unloaded: x_i = 0


@dataclass(frozen=True)
class KKTPoint:
    x: FloatArray  # (3N,) optimum, scaled
    lam: FloatArray  # (6,) wrench multipliers
    active: ActiveSet
    iterations: int  # Newton iterations spent


def active_set_from_point(
    x: FloatArray, mu: float, lo: FloatArray, hi: FloatArray, cone_ratio: float, tol: float = 1e-6
) -> ActiveSet:
    """Guess the active set from a near-solution: shear within ``cone_ratio`` of the cone is "on it"."""
    X = x.reshape(-1, 3)
    fn = X[:, 0]
    shear = np.hypot(X[:, 1], X[:, 2])
    apex = (lo <= 0.0) & (fn <= tol)
    cone = ~apex & (shear >= cone_ratio * mu * fn) & (shear > tol)
    lower = ~apex & (fn - lo <= tol)
    upper = ~apex & ~lower & (hi - fn <= tol)
    return ActiveSet(cone, lower, upper, apex)


def solve_kkt(
    M: FloatArray,
    w: FloatArray,
    p: FloatArray,
    mu: float,
    lo: FloatArray,
    hi: FloatArray,
    x0: FloatArray,
    active: ActiveSet,
    max_newton: int = 15,
    max_changes: int = 5,
) -> KKTPoint | None:
    """Exact optimum near ``x0`` for the active set ``active`` (corrected as needed), or None."""
    n = lo.shape[0]
    x = x0.astype(np.float64, copy=True)
    sets = _Sets(active.cone.copy(), active.lower.copy(), active.upper.copy(), active.apex.copy())
    x.reshape(n, 3)[sets.apex] = 0.0
    total = 0
    for _ in range(max_changes + 1):
        out = _newton(M, w, p, mu, lo, hi, x, sets, max_newton)
        total += out.iterations
        x = out.x
        if out.collapsed is not None:
            _collapse(x, lo, sets, out.collapsed)
            continue
        if not out.converged:
            return None
        if not _correct_active_set(out, p, mu, lo, hi, sets):
            return KKTPoint(x, out.lam, ActiveSet(sets.cone, sets.lower, sets.upper, sets.apex), total)
    return None


# --- private helpers -------------------------------------------------------------------------------


@dataclass
class _Sets:
    cone: BoolArray
    lower: BoolArray
    upper: BoolArray
    apex: BoolArray


@dataclass(frozen=True)
class _NewtonOut:
    x: FloatArray
    lam: FloatArray  # (6,)
    nu: FloatArray  # (N,) cone multipliers (0 off the cone set)
    kappa_b: FloatArray  # (N,) bound multipliers (>= 0 lower, <= 0 upper)
    kappa_z: FloatArray  # (N, 3) apex multipliers = objective gradient there
    iterations: int
    converged: bool
    collapsed: BoolArray | None  # cone contacts driven to f_n = 0


def _newton(
    M: FloatArray,
    w: FloatArray,
    p: FloatArray,
    mu: float,
    lo: FloatArray,
    hi: FloatArray,
    x: FloatArray,
    sets: _Sets,
    max_newton: int,
) -> _NewtonOut:
    """Damped Newton (SQP) on the equality-constrained problem of the current sets."""
    n = lo.shape[0]
    nx = 3 * n
    x = x.copy()
    ci = np.flatnonzero(sets.cone)
    bi = np.flatnonzero(sets.lower | sets.upper)
    zi = np.flatnonzero(sets.apex)
    b_val = np.where(sets.lower[bi], lo[bi], hi[bi])
    nc, nb, nz = ci.size, bi.size, zi.size
    m = 6 + nc + nb + 3 * nz
    # Constraint Jacobian A (m, nx): wrench rows, cone rows (updated per iteration), bound rows, apex rows.
    A = np.zeros((m, nx))
    A[0:6] = M
    A[6 + nc + np.arange(nb), 3 * bi] = 1.0
    z_cols = (3 * zi[:, None] + np.arange(3)[None, :]).reshape(-1)
    A[6 + nc + nb + np.arange(3 * nz), z_cols] = 1.0
    cone_rows = 6 + np.arange(nc)
    c0, c1, c2 = 3 * ci, 3 * ci + 1, 3 * ci + 2
    K = np.zeros((nx + m, nx + m))
    rhs = np.empty(nx + m)
    h = np.empty(m)
    diag_idx = np.arange(nx)
    X = x.reshape(n, 3)

    def cone_rows_at(X: FloatArray) -> FloatArray | None:
        shear = np.hypot(X[ci, 1], X[ci, 2])
        if np.any(shear <= 1e-12):
            return None
        A[cone_rows, c0] = mu
        A[cone_rows, c1] = -X[ci, 1] / shear
        A[cone_rows, c2] = -X[ci, 2] / shear
        return shear

    def failed(iterations: int, converged: bool = False, collapsed: BoolArray | None = None) -> _NewtonOut:
        return _NewtonOut(x, np.zeros(6), np.zeros(n), np.zeros(n), np.zeros((n, 3)), iterations, converged,
                          collapsed)

    shear = cone_rows_at(X)
    if shear is None:
        return failed(0)
    # First-order multipliers at x (least squares on stationarity): the first step sees the curvature.
    kappa, *_ = np.linalg.lstsq(A.T, p * x, rcond=None)

    def constraint_values(x: FloatArray, X: FloatArray, shear: FloatArray) -> FloatArray:
        h[0:6] = M @ x - w
        h[6 : 6 + nc] = mu * X[ci, 0] - shear
        h[6 + nc : 6 + nc + nb] = X[bi, 0] - b_val
        h[6 + nc + nb :] = x[z_cols]
        return h

    converged = False
    penalty = 0.0
    it = 0
    constraint_values(x, X, shear)
    for it in range(1, max_newton + 1):
        stationarity = p * x - A.T @ kappa
        kkt_error = max(float(np.max(np.abs(stationarity))), float(np.max(np.abs(h))))
        if kkt_error <= _NEWTON_TOL:
            converged = True
            break
        # KKT matrix [[H, -Aᵀ], [A, 0]], H = diag(p) + Σ nu_i (I − û ûᵀ)/‖f_s,i‖ on the shear blocks
        # (negative multiplier estimates are clipped so that H stays positive definite).
        K[:nx, :nx] = 0.0
        K[diag_idx, diag_idx] = p
        if nc:
            scale = np.maximum(kappa[6 : 6 + nc], 0.0) / shear
            u1 = -A[cone_rows, c1]
            u2 = -A[cone_rows, c2]
            K[c1, c1] += scale * (1.0 - u1 * u1)
            K[c2, c2] += scale * (1.0 - u2 * u2)
            K[c1, c2] -= scale * u1 * u2
            K[c2, c1] -= scale * u1 * u2
        K[:nx, nx:] = -A.T
        K[nx:, :nx] = A
        rhs[:nx] = -p * x
        rhs[nx:] = -h
        try:
            sol = np.linalg.solve(K, rhs)
        except np.linalg.LinAlgError:
            sol, *_ = np.linalg.lstsq(K, rhs, rcond=None)
        if not np.all(np.isfinite(sol)):
            return failed(it)
        step = sol[:nx]
        kappa_new = sol[nx:]
        # Step length: fraction to the boundary (cone contacts keep f_n > 0, the cone's apex is not
        # smooth), then backtracking on the l1 merit f + ρ‖h‖₁ unless the KKT error halves anyway.
        alpha = 1.0
        if nc:
            d_fn = step[c0]
            shrinking = d_fn < 0.0
            if np.any(shrinking):
                alpha = min(1.0, 0.99 * float(np.min(-X[ci[shrinking], 0] / d_fn[shrinking])))
        penalty = max(penalty, 2.0 * float(np.max(np.abs(kappa_new))))
        h_l1 = float(np.sum(np.abs(h)))
        merit = 0.5 * float(np.sum(p * x * x)) + penalty * h_l1
        slope = float(np.sum(p * x * step)) - penalty * h_l1
        x_old, kappa_old = x, kappa
        for _ in range(12):
            x = x_old + alpha * step
            X = x.reshape(n, 3)
            kappa = alpha * kappa_new + (1.0 - alpha) * kappa_old
            new_shear = np.hypot(X[ci, 1], X[ci, 2])
            if np.all(new_shear > 1e-12):
                constraint_values(x, X, new_shear)
                new_merit = 0.5 * float(np.sum(p * x * x)) + penalty * float(np.sum(np.abs(h)))
                if new_merit <= merit + 1e-4 * alpha * min(slope, 0.0) or alpha < 1e-3:
                    break
            alpha *= 0.5
        else:
            return failed(it)
        if nc:
            collapsing = X[ci, 0] <= _APEX_FN
            if np.any(collapsing):
                mask = np.zeros(n, dtype=bool)
                mask[ci[collapsing]] = True
                return failed(it, collapsed=mask)
        shear = cone_rows_at(X)
        if shear is None:
            return failed(it)
        constraint_values(x, X, shear)
    if not converged:
        return failed(it)
    nu_out = np.zeros(n)
    nu_out[ci] = kappa[6 : 6 + nc]
    kb = np.zeros(n)
    kb[bi] = kappa[6 + nc : 6 + nc + nb]
    kz = np.zeros((n, 3))
    kz[zi] = kappa[6 + nc + nb :].reshape(nz, 3)
    return _NewtonOut(x, kappa[0:6].copy(), nu_out, kb, kz, it, True, None)


def _collapse(x: FloatArray, lo: FloatArray, sets: _Sets, mask: BoolArray) -> None:
    """Cone contacts whose normal force vanished: unloaded (apex) if allowed, else at the lower bound."""
    X = x.reshape(-1, 3)
    to_apex = mask & (lo <= 0.0)
    to_lower = mask & ~to_apex
    sets.apex[to_apex] = True
    sets.cone[to_apex] = False
    sets.lower[to_apex] = False
    sets.upper[to_apex] = False
    X[to_apex] = 0.0
    sets.lower[to_lower] = True
    X[to_lower, 0] = lo[to_lower]


def _correct_active_set(out: _NewtonOut, p: FloatArray, mu: float, lo: FloatArray, hi: FloatArray,
                        sets: _Sets) -> bool:
    """Apply the KKT checks to a converged Newton point; fix the sets (and x) in place.

    Returns True if anything changed (then Newton runs again), False if the point is the optimum.
    """
    X = out.x.reshape(-1, 3)
    fn = X[:, 0]
    shear = np.hypot(X[:, 1], X[:, 2])
    mult_tol = _SIGN_TOL * (1.0 + float(np.max(np.abs(out.lam))))

    # Multiplier signs: leave constraints that pull the wrong way.
    bad_nu = sets.cone & (out.nu < -mult_tol)
    bad_lower = sets.lower & (out.kappa_b < -mult_tol)
    bad_upper = sets.upper & (out.kappa_b > mult_tol)
    # Unloaded contacts: the objective gradient g there must lie in the dual cone {g_n >= mu ‖g_s‖}.
    g = out.kappa_z
    bad_apex = sets.apex & (g[:, 0] < mu * np.hypot(g[:, 1], g[:, 2]) - mult_tol)
    if np.any(bad_nu | bad_lower | bad_upper | bad_apex):
        sets.cone[bad_nu] = False
        sets.lower[bad_lower] = False
        sets.upper[bad_upper] = False
        if np.any(bad_apex):
            # Load such a contact, first without its cone (a smooth problem); the primal checks below
            # put it on the cone if it ends up outside.
            sets.apex[bad_apex] = False
            X[bad_apex] = _project_cone(-g[bad_apex] / p.reshape(-1, 3)[bad_apex], mu)
        return True

    # Primal feasibility of what was left out.
    free = ~sets.apex
    outside = free & ~sets.cone & (shear > mu * fn + _FEAS_TOL)
    if np.any(outside):
        idx = np.flatnonzero(outside)
        projected = _project_cone(X[idx], mu)
        vanishing = (np.abs(projected[:, 0]) <= _APEX_FN) & (lo[idx] <= 0.0)
        X[idx] = projected
        sets.cone[idx[~vanishing]] = True
        if np.any(vanishing):
            _collapse(out.x, lo, sets, np.isin(np.arange(lo.shape[0]), idx[vanishing]))
        return True
    unloaded = sets.cone & (lo <= 0.0) & (fn <= _APEX_FN)
    if np.any(unloaded):
        _collapse(out.x, lo, sets, unloaded)
        return True
    below = free & ~sets.lower & (fn < lo - _FEAS_TOL)
    above = free & ~sets.upper & (fn > hi + _FEAS_TOL)
    if np.any(below | above):
        sets.lower[below] = True
        sets.upper[above] = True
        X[below, 0] = lo[below]
        X[above, 0] = hi[above]
        return True
    return False


def _project_cone(v: FloatArray, mu: float) -> FloatArray:
    """Euclidean projection of local forces (k, 3) onto ``‖f_s‖ ≤ μ f_n``."""
    out = v.copy()
    vn = v[:, 0]
    vs = np.hypot(v[:, 1], v[:, 2])
    inside = vs <= mu * vn
    polar = mu * vs <= -vn
    edge = ~inside & ~polar
    out[polar] = 0.0
    if np.any(edge):
        t = (vn[edge] + mu * vs[edge]) / (1.0 + mu * mu)
        out[edge, 0] = t
        out[edge, 1:3] = (mu * t / np.maximum(vs[edge], 1e-300))[:, None] * v[edge, 1:3]
    return out
