"""Exact polish: Newton on the KKT system of the friction-cone problem for a guessed active set.

Given a near-solution (from a pyramid QP, or the previous tick) and a guess of each contact's state,

- ``INTERIOR``: shear strictly inside the cone, normal force strictly inside its bounds,
- ``CONE``: shear on the cone, ``f = f_n (1, μ cos θ, μ sin θ)`` with unknowns ``(f_n, θ)``,
- ``CONE_LOWER`` / ``CONE_UPPER``: on the cone with ``f_n`` at its lower / upper bound, unknown ``θ``,
- ``LOWER`` / ``UPPER``: ``f_n`` at a bound, shear inside, unknowns ``(f_s1, f_s2)``,
- ``APEX``: unloaded, ``x_i = 0`` (only when the lower bound is 0),

the cone and bound constraints are built into the parametrisation, which leaves

    min ½ xᵀ diag(p) x(z)   s.t.   M x(z) = w

over the reduced unknowns z. The parametrisation stays smooth where a contact's load goes to zero
(unlike ``‖f_s‖ − μ f_n``, whose curvature blows up at the apex), and Newton's method with the exact
second derivatives and an ℓ1-merit line search converges in a few dense solves of size ``dim z + 6``.
Then every KKT condition of the full problem is checked (cone and bound multiplier signs, primal
feasibility of the contacts left free, the dual-cone condition at unloaded contacts). The problem is
convex, so a point that passes is the exact optimum. A failed check changes the offending contacts'
states and Newton resumes, a few times at most; then the caller falls back to its safe
(inscribed-pyramid) answer.

Everything is in the allocators' scaled units; ``x`` is the local contact forces ``[f_n, f_s1, f_s2]``
stacked over contacts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg.lapack as lapack
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]
_Factor = tuple[FloatArray, NDArray[np.int32]]  # LAPACK getrf output (LU, pivots)

INTERIOR, CONE, CONE_LOWER, CONE_UPPER, LOWER, UPPER, APEX = range(7)

_STAT_TOL = 1e-7  # Newton's stationarity tolerance, relative to 1 + |λ| (objective error ~ its square)
_WRENCH_TOL = 1e-8  # and its wrench tolerance (scaled)
_CHORD_START = 1e-4  # KKT error below which chord steps reuse the last factorisation
_LOCAL = 1e-3  # KKT error below which full Newton steps are taken without a line search
_CHORD_RATE = 0.05  # chord steps continue while each cuts the KKT error by this factor
_SIGN_TOL = 1e-9
_FEAS_TOL = 1e-10
_VANISHING = 1e-3  # relative load below which a stalled cone contact is unloaded
_MAX_LAYOUTS = 16


@dataclass(frozen=True)
class ActiveSet:
    """Per-contact flags of which constraints are active at the optimum."""

    cone: BoolArray  # (N,) shear on the cone boundary
    lower: BoolArray  # (N,) f_n at its lower bound (and loaded)
    upper: BoolArray  # (N,) f_n at its upper bound
    apex: BoolArray  # (N,) contact unloaded: x_i = 0
    states: IntArray | None = None  # the same as one state code per contact, when known


@dataclass(frozen=True)
class KKTPoint:
    x: FloatArray  # (3N,) optimum, scaled
    lam: FloatArray  # (6,) wrench multipliers
    active: ActiveSet
    iterations: int  # Newton iterations spent
    factor: object = None  # opaque: the last KKT factorisation, to warm-start the next call


def solve_kkt(
    M: FloatArray,
    w: FloatArray,
    p: FloatArray,
    mu: float,
    lo: FloatArray,
    hi: FloatArray,
    x0: FloatArray,
    active: ActiveSet,
    max_newton: int = 20,
    max_changes: int = 10,
    layouts: dict[bytes, _Layout] | None = None,
    lam0: FloatArray | None = None,
    factor0: object = None,
) -> KKTPoint | None:
    """Exact optimum near ``x0`` for the active set ``active`` (corrected as needed), or None.

    ``p`` (3N,) is the objective's diagonal, ``lo``/``hi`` (N,) the normal-force bounds (``hi`` may be
    inf), ``mu`` > 0 the cone slope. ``layouts`` is an optional cache of index maps owned by the caller
    (keyed by the contact states; the states rarely change from one tick to the next); ``lam0`` an
    optional guess of the wrench multipliers and ``factor0`` the ``factor`` of a previous
    :class:`KKTPoint` (both from the previous tick). Never raises for numerical trouble: that is a None.
    """
    if not np.all(np.isfinite(x0)):
        return None
    try:
        with np.errstate(all="ignore"):
            return _solve_kkt(M, w, p, mu, lo, hi, x0, active, max_newton, max_changes, layouts, lam0, factor0)
    except np.linalg.LinAlgError:
        return None


def _solve_kkt(
    M: FloatArray,
    w: FloatArray,
    p: FloatArray,
    mu: float,
    lo: FloatArray,
    hi: FloatArray,
    x0: FloatArray,
    active: ActiveSet,
    max_newton: int,
    max_changes: int,
    layouts: dict[bytes, _Layout] | None,
    lam0: FloatArray | None,
    factor0: object,
) -> KKTPoint | None:
    state = _states_from_active(active, lo)
    x = x0.astype(np.float64, copy=True)
    total = 0
    for _ in range(max_changes + 1):
        key = state.tobytes()
        layout = layouts.get(key) if layouts is not None else None
        if layout is None:
            layout = _Layout(state)
            if layouts is not None:
                if len(layouts) >= _MAX_LAYOUTS:
                    layouts.pop(next(iter(layouts)))
                layouts[key] = layout
        lu0 = None
        if isinstance(factor0, _WarmFactor) and factor0.key == key:
            lu0 = factor0.lu
        out = _newton(M, w, p, mu, lo, hi, x, layout, max_newton, lam0, lu0)
        lam0 = None  # only guesses for the first active set
        factor0 = None
        total += out.iterations
        if out.x is None:
            # Newton stalls on a cone contact whose load should vanish (θ loses its meaning there):
            # unload such contacts and try again; the dual-cone check reloads them if that was wrong.
            if out.last is None or not np.all(np.isfinite(out.last)):
                return None
            X = out.last.reshape(-1, 3)
            size = max(float(np.max(np.abs(X[:, 0]))), 1e-12)
            vanishing = (state == CONE) & (lo <= 0.0) & (X[:, 0] <= _VANISHING * size)
            if not np.any(vanishing):
                return None
            state[vanishing] = APEX
            x = out.last.copy()
            x.reshape(-1, 3)[vanishing] = 0.0
            continue
        x = out.x
        if _kkt_holds_fast(x, out.lam, p, M, mu, lo, hi, layout, out.stat, out.g):
            factor = _WarmFactor(key, out.lu) if out.lu is not None else None
            return KKTPoint(x, out.lam, layout.active, total, factor)
        try:
            changed = _correct_states(x, out.lam, p, M, mu, lo, hi, state, out.stat)
        except _Inconsistent:
            return None
        if not changed:
            return KKTPoint(x, out.lam, _active_from_states(state), total)
    return None


# --- private helpers -------------------------------------------------------------------------------


@dataclass(frozen=True)
class _WarmFactor:
    key: bytes  # contact states the factorisation belongs to
    lu: _Factor


class _Inconsistent(Exception):
    """A Newton point that is not stationary for the full problem (internal signal)."""


@dataclass(frozen=True)
class _NewtonOut:
    x: FloatArray | None  # None when Newton failed
    lam: FloatArray
    iterations: int
    last: FloatArray | None = None  # the last iterate when Newton failed
    stat: float = 0.0  # stationarity error reached (scaled)
    lu: _Factor | None = None  # the last factorised KKT matrix
    g: FloatArray | None = None  # p x − Mᵀλ at the returned point


def _states_from_active(active: ActiveSet, lo: FloatArray) -> IntArray:
    if active.states is not None:
        return active.states.copy()
    state = np.full(lo.shape[0], INTERIOR, dtype=np.int64)
    state[active.lower] = LOWER
    state[active.upper] = UPPER
    state[active.cone] = CONE
    state[active.cone & active.lower] = CONE_LOWER
    state[active.cone & active.upper] = CONE_UPPER
    state[active.apex & (lo <= 0.0)] = APEX
    return state


def _active_from_states(state: IntArray) -> ActiveSet:
    cone = (state == CONE) | (state == CONE_LOWER) | (state == CONE_UPPER)
    lower = (state == CONE_LOWER) | (state == LOWER)
    upper = (state == CONE_UPPER) | (state == UPPER)
    return ActiveSet(cone, lower, upper, state == APEX, state.copy())


class _Layout:
    """Index maps of the reduced unknowns for one assignment of contact states (cached by the caller).

    ``z = [z_free | f_n of CONE | θ of CONE, CONE_LOWER, CONE_UPPER]`` where ``z_free`` are the entries
    of x that are unknowns themselves (interior contacts, free shear at a bound).
    """

    def __init__(self, state: IntArray) -> None:
        n = state.shape[0]
        self.n = n
        i_int = np.flatnonzero(state == INTERIOR)
        i_cone = np.flatnonzero(state == CONE)
        i_cb = np.flatnonzero((state == CONE_LOWER) | (state == CONE_UPPER))
        i_b = np.flatnonzero((state == LOWER) | (state == UPPER))
        self.i_cone = i_cone
        self.i_cb = i_cb
        interior_x = (3 * i_int[:, None] + np.arange(3)).reshape(-1)
        bound_shear_x = (3 * i_b[:, None] + np.arange(1, 3)).reshape(-1)
        self.free_x = np.sort(np.concatenate([interior_x, bound_shear_x])).astype(np.int64)
        nf = self.free_x.size
        nc, ncb = i_cone.size, i_cb.size
        self.nf, self.nc, self.ncb = nf, nc, ncb
        self.nz = nf + nc + nc + ncb
        i_theta = np.concatenate([i_cone, i_cb])
        self.fn_x = 3 * i_cone
        self.s1_x = 3 * i_theta + 1
        self.s2_x = 3 * i_theta + 2
        self.bound_fn_x = 3 * np.concatenate([i_b, i_cb]).astype(np.int64)
        self.bound_contacts = np.concatenate([i_b, i_cb]).astype(np.int64)
        self.bound_upper = np.isin(state[self.bound_contacts], (UPPER, CONE_UPPER))
        self.cb_amp_contacts = i_cb
        self.cb_upper = state[i_cb] == CONE_UPPER
        nz = self.nz
        fn_cols = nf + np.arange(nc)
        th_cols = nf + nc + np.arange(nc + ncb)
        self.th_z = th_cols
        self.fn_z = fn_cols
        self.D = np.zeros((3 * n, nz))
        self.D[self.free_x, np.arange(nf)] = 1.0
        self.D[self.fn_x, fn_cols] = 1.0
        # Flat indices of the z-dependent entries of D, and of the curvature terms of H.
        self.d_fn_s1 = (self.s1_x[:nc] * nz + fn_cols).astype(np.int64)
        self.d_fn_s2 = (self.s2_x[:nc] * nz + fn_cols).astype(np.int64)
        self.d_th_s1 = (self.s1_x * nz + th_cols).astype(np.int64)
        self.d_th_s2 = (self.s2_x * nz + th_cols).astype(np.int64)
        self.h_fn_th = (fn_cols * nz + th_cols[:nc]).astype(np.int64)
        self.h_th_fn = (th_cols[:nc] * nz + fn_cols).astype(np.int64)
        self.h_th_th = (th_cols * nz + th_cols).astype(np.int64)
        self.h_diag = (np.arange(nz) * (nz + 1)).astype(np.int64)
        self.at_lower = (state == CONE_LOWER) | (state == LOWER)
        self.at_upper = (state == CONE_UPPER) | (state == UPPER)
        self.bounded = self.at_lower | self.at_upper
        self.cone_bound = (state == CONE_LOWER) | (state == CONE_UPPER)
        self.active = _active_from_states(state)
        self.any_bounded = bool(self.bounded.any())


def _newton(
    M: FloatArray,
    w: FloatArray,
    p: FloatArray,
    mu: float,
    lo: FloatArray,
    hi: FloatArray,
    x_seed: FloatArray,
    layout: _Layout,
    max_newton: int,
    lam0: FloatArray | None = None,
    lu0: _Factor | None = None,
) -> _NewtonOut:
    """Damped Newton in the reduced unknowns (a cone contact may pass through zero load; the state
    checks deal with it once Newton has converged).

    Near the solution, and from the start when ``lu0`` (a factorised KKT matrix of the same layout,
    e.g. the previous tick's) is given, chord steps reuse a factorisation for as long as they contract.
    """
    L = layout
    nf, nc, nz = L.nf, L.nc, L.nz
    D = L.D
    # Constant part of x (normal forces at bounds) and of the shear amplitudes (CONE_LOWER/UPPER).
    x_const = np.zeros(3 * L.n)
    x_const[L.bound_fn_x] = np.where(L.bound_upper, hi[L.bound_contacts], lo[L.bound_contacts])
    amp = np.empty(nc + L.ncb)
    amp[nc:] = mu * np.where(L.cb_upper, hi[L.cb_amp_contacts], lo[L.cb_amp_contacts])
    # Diagonal of Dᵀ diag(p) D that does not depend on z (free unknowns, f_n of cone contacts).
    h_fixed = np.concatenate((p[L.free_x], p[L.fn_x] + (mu * mu) * p[L.s1_x[:nc]]))
    p_theta = p[L.s1_x]

    z = np.empty(nz)
    z[:nf] = x_seed[L.free_x]
    z[nf : nf + nc] = x_seed[L.fn_x]
    z[nf + nc :] = np.arctan2(x_seed[L.s2_x], x_seed[L.s1_x])

    def forces(z: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        x = x_const.copy()
        x[L.free_x] = z[:nf]
        x[L.fn_x] = z[nf : nf + nc]
        amp[:nc] = mu * z[nf : nf + nc]
        theta = z[nf + nc :]
        c, s = np.cos(theta), np.sin(theta)
        x[L.s1_x] = amp * c
        x[L.s2_x] = amp * s
        return x, c, s

    def fill_jacobian(c: FloatArray, s: FloatArray) -> None:
        D.put(L.d_fn_s1, mu * c[:nc])
        D.put(L.d_fn_s2, mu * s[:nc])
        D.put(L.d_th_s1, -amp * s)
        D.put(L.d_th_s2, amp * c)

    x, c, s = forces(z)
    fill_jacobian(c, s)
    px = p * x
    if lam0 is not None:
        lam = lam0.copy()
    else:
        # First-order multipliers: least squares on the reduced stationarity (M D)ᵀ λ = Dᵀ p x.
        lam = _least_squares((M @ D).T, D.T @ px) if nz else np.zeros(6)
    err = M @ x - w
    K = np.zeros((nz + 6, nz + 6))
    K_flat = K.reshape(-1)
    k_diag = np.arange(nz) * (nz + 7)
    k_fn_th = L.h_fn_th + (L.h_fn_th // nz) * 6 if nz else L.h_fn_th
    k_th_fn = L.h_th_fn + (L.h_th_fn // nz) * 6 if nz else L.h_th_fn
    rhs = np.empty(nz + 6)
    penalty = 0.0
    stat_tol = _STAT_TOL * (1.0 + float(np.abs(lam).max()))
    lu = lu0
    warm_phase = lu0 is not None  # chord steps with the previous tick's factorisation, while they contract
    chord_ref = math.inf  # KKT error at the last chord step
    for it in range(1, max_newton + 1):
        g = px - M.T @ lam  # full-space gradient of the Lagrangian
        r = D.T @ g  # reduced stationarity residual
        stat = float(np.abs(r).max(initial=0.0))
        err_max = float(np.abs(err).max())
        if stat <= stat_tol and err_max <= _WRENCH_TOL:
            return _NewtonOut(x, lam, it - 1, stat=stat, lu=lu, g=g)
        kkt_error = max(stat, err_max)
        if lu is not None and kkt_error < _CHORD_RATE * chord_ref and (warm_phase or kkt_error <= _CHORD_START):
            # Reuse the factorisation (chord step, a fraction of a Newton step) while it contracts.
            chord_ref = kkt_error
            np.negative(r, out=rhs[:nz])
            np.negative(err, out=rhs[nz:])
            sol = lapack.dgetrs(lu[0], lu[1], rhs)[0]
            if np.isfinite(sol).all():
                z = z + sol[:nz]
                lam = lam + sol[nz:]
                x, c, s = forces(z)
                err = M @ x - w
                px = p * x
                fill_jacobian(c, s)
                continue
        warm_phase = False
        chord_ref = math.inf  # after this Newton step, chord steps may take over
        # KKT matrix [[H, -Jᵀ], [J, 0]]. H = Dᵀ diag(p) D (diagonal: the columns of D are orthogonal
        # per contact) plus the curvature Σ g_k ∇²x_k of the cone contacts' shear.
        K[:nz, :nz] = 0.0
        gs1 = g[L.s1_x]
        gs2 = g[L.s2_x]
        diag = np.concatenate((h_fixed, p_theta * amp * amp - amp * (gs1 * c + gs2 * s)))
        K_flat[k_diag] = diag
        if nc:
            cross = mu * (gs2[:nc] * c[:nc] - gs1[:nc] * s[:nc])
            K_flat[k_fn_th] = cross
            K_flat[k_th_fn] = cross
        J = M @ D
        K[:nz, nz:] = -J.T
        K[nz:, :nz] = J
        grad_f = r + J.T @ lam
        np.negative(grad_f, out=rhs[:nz])
        np.negative(err, out=rhs[nz:])
        local = kkt_error <= _LOCAL
        if not local:
            err_l1 = float(np.abs(err).sum())
            merit_f = 0.5 * float(px @ x)
        reg = 0.0
        accepted = False
        for _ in range(4):
            if reg:
                K_flat[k_diag] = diag + reg
            lu_factor, piv, info = lapack.dgetrf(K)
            if info == 0:
                lu = (lu_factor, piv)
                sol = lapack.dgetrs(lu_factor, piv, rhs)[0]
            else:
                lu = None
                sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
            if not np.isfinite(sol).all():
                return _NewtonOut(None, lam, it, x)
            dz = sol[:nz]
            lam_new = sol[nz:]
            alpha = 1.0
            if local:
                # Quadratic convergence region: the full step (the next residual is checked anyway).
                x_try, c_try, s_try = forces(z + dz)
                err_try = M @ x_try - w
                accepted = True
                break
            penalty = max(penalty, 2.0 * float(np.abs(lam_new).max()))
            merit = merit_f + penalty * err_l1
            slope = -float(rhs[:nz] @ dz) - penalty * err_l1
            # Backtracking on the l1 merit f + ρ‖Mx − w‖₁ (ρ above the multipliers).
            for _ in range(20):
                x_try, c_try, s_try = forces(z + alpha * dz)
                err_try = M @ x_try - w
                merit_try = 0.5 * float(p @ (x_try * x_try)) + penalty * float(np.abs(err_try).sum())
                if merit_try <= merit + 1e-4 * alpha * min(slope, 0.0) + 1e-14 * (1.0 + abs(merit)):
                    accepted = True
                    break
                alpha *= 0.5
            if accepted:
                break
            # No descent: regularise the Hessian (Levenberg-Marquardt) and try again.
            scale = 1.0 + float(np.abs(diag).max(initial=0.0))
            reg = scale * (1e-3 if not reg else 100.0 * reg / scale)
        if not accepted:
            return _NewtonOut(None, lam, it, x)
        z = z + alpha * dz
        x, c, s, err = x_try, c_try, s_try, err_try
        px = p * x
        lam = lam_new if alpha == 1.0 else alpha * lam_new + (1.0 - alpha) * lam
        fill_jacobian(c, s)
    return _NewtonOut(None, lam, max_newton, x)


def _correct_states(
    x: FloatArray,
    lam: FloatArray,
    p: FloatArray,
    M: FloatArray,
    mu: float,
    lo: FloatArray,
    hi: FloatArray,
    state: IntArray,
    stat: float,
) -> bool:
    """Check the KKT conditions of the full problem at a Newton point (stationarity error ``stat``);
    change offending states (and seed values in ``x``) in place. True if anything changed."""
    n = state.shape[0]
    X = x.reshape(n, 3)
    G = (p * x - M.T @ lam).reshape(n, 3)
    fn = X[:, 0]
    shear = np.hypot(X[:, 1], X[:, 2])
    tol = max(_SIGN_TOL * (1.0 + float(np.abs(lam).max())), 10.0 * stat)
    u = X[:, 1:3] / np.maximum(shear, 1e-300)[:, None]
    # Multipliers: G = ν (μ, −û) + κ_b e_n, with ν >= 0 and κ_b >= 0 at a lower bound, <= 0 at an upper.
    nu = -(G[:, 1] * u[:, 0] + G[:, 2] * u[:, 1])
    kappa_b = G[:, 0] - mu * nu

    on_cone = (state == CONE) | (state == CONE_LOWER) | (state == CONE_UPPER)
    # Stationarity in the full space (the reduced one says nothing about θ once f_n → 0): the shear
    # gradient of a cone contact must be along -û, and all of G must vanish for free contacts.
    perp = np.abs(G[:, 1] * u[:, 1] - G[:, 2] * u[:, 0])
    along_n = np.abs(G[:, 0] - mu * nu)
    stat_tol = max(1e-8 * (1.0 + float(np.abs(lam).max())), 100.0 * stat)
    bad_stat = on_cone & (perp > stat_tol)
    bad_stat |= (state == CONE) & (along_n > stat_tol)
    bad_stat |= ((state == LOWER) | (state == UPPER)) & (np.hypot(G[:, 1], G[:, 2]) > stat_tol)
    bad_stat |= (state == INTERIOR) & (np.max(np.abs(G), axis=1) > stat_tol)
    if np.any(bad_stat):
        # Only a cone contact that was driven to zero load can cause this: unload it.
        unloaded = bad_stat & on_cone & (fn <= 1e3 * _FEAS_TOL) & (lo <= 0.0)
        if not np.array_equal(unloaded, bad_stat):
            raise _Inconsistent
        state[unloaded] = APEX
        X[unloaded] = 0.0
        return True
    # Candidate state changes, each with a score (how badly its condition is violated). Only the worst
    # one is applied per round, as in a classical active-set method: changing many states at once on
    # the evidence of one Newton point makes the iteration wander.
    target = state.copy()
    score = np.zeros(n)

    def propose(mask: BoolArray, new_state: int | IntArray, violation: FloatArray) -> None:
        take = mask & (violation > score)
        target[take] = new_state if isinstance(new_state, int) else new_state[take]
        score[take] = violation[take]

    is_c = state == CONE
    is_cl = state == CONE_LOWER
    is_cu = state == CONE_UPPER
    is_l = state == LOWER
    is_u = state == UPPER
    is_i = state == INTERIOR
    below = lo - fn - _FEAS_TOL
    above = fn - hi - _FEAS_TOL
    outside = shear - mu * fn - _FEAS_TOL
    propose(is_c, np.where(lo <= 0.0, APEX, CONE_LOWER), below)  # pushed through the apex
    propose(is_c, CONE_UPPER, above)
    propose(is_c, INTERIOR, -nu - tol)  # multiplier signs
    propose(is_cl, LOWER, -nu - tol)
    propose(is_cu, UPPER, -nu - tol)
    propose(is_cl & (nu >= -tol), CONE, -kappa_b - tol)
    propose(is_cu & (nu >= -tol), CONE, kappa_b - tol)
    propose(is_l, INTERIOR, -G[:, 0] - tol)
    propose(is_u, INTERIOR, G[:, 0] - tol)
    propose(is_l, CONE_LOWER, outside)  # primal feasibility of what was left free
    propose(is_u, CONE_UPPER, outside)
    propose(is_i, CONE, outside)
    propose(is_i, LOWER, below)
    propose(is_i, UPPER, above)
    # Unloaded contacts: the gradient must lie in the dual cone {g_n >= μ ‖g_s‖}.
    propose(state == APEX, CONE, mu * np.hypot(G[:, 1], G[:, 2]) - G[:, 0] - tol)
    i = int(np.argmax(score))
    if score[i] <= 0.0:
        return False
    old, new_state = int(state[i]), int(target[i])
    if old == APEX:
        # Load it where the objective wants it: the cone projection of -g / p; interior if inside.
        seed = _project_cone((-G[i] / p[3 * i : 3 * i + 3])[None, :], mu)[0]
        X[i] = seed
        on_cone = np.hypot(seed[1], seed[2]) >= (1.0 - 1e-9) * mu * seed[0]
        new_state = CONE if on_cone else INTERIOR
    elif old == INTERIOR and new_state == CONE:
        projected = _project_cone(X[i : i + 1], mu)[0]
        X[i] = projected
        if projected[0] <= _FEAS_TOL:
            new_state = APEX if lo[i] <= 0.0 else CONE_LOWER
    if new_state == APEX:
        X[i] = 0.0
    elif new_state in (LOWER, CONE_LOWER):
        X[i, 0] = lo[i]
    elif new_state in (UPPER, CONE_UPPER):
        X[i, 0] = hi[i]
    state[i] = new_state
    return True


def _solve(K: FloatArray, rhs: FloatArray) -> FloatArray:
    """K⁻¹ rhs by LAPACK's dgesv (numpy's wrapper costs several times more on these small systems);
    least squares when K is singular."""
    _, _, sol, info = lapack.dgesv(K, rhs)
    if info != 0:
        sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
    return np.asarray(sol, dtype=np.float64)


def _least_squares(A: FloatArray, b: FloatArray) -> FloatArray:
    """Least-squares solution of the (tall or square) system A y = b by LAPACK's dgels; SVD-based
    numpy lstsq if A is rank deficient."""
    if A.shape[0] >= A.shape[1]:
        _, sol, info = lapack.dgels(A, b)
        y = np.asarray(sol[: A.shape[1]], dtype=np.float64)
        if info == 0 and np.isfinite(y).all():
            return y
    return np.asarray(np.linalg.lstsq(A, b, rcond=None)[0], dtype=np.float64)


def _kkt_holds_fast(
    x: FloatArray,
    lam: FloatArray,
    p: FloatArray,
    M: FloatArray,
    mu: float,
    lo: FloatArray,
    hi: FloatArray,
    layout: _Layout,
    stat: float,
    g: FloatArray | None = None,
) -> bool:
    """Test every KKT condition of the full problem at once (the common case, cheap).

    With κ the bound multiplier the contact's state implies, z = G − κ e_n must be a cone dual
    (z ∈ K*: z_n >= μ ‖z_s‖), complementary to x (x·z = 0), x primal feasible and κ of the right sign.
    ``stat`` is the stationarity error Newton reached, which widens the sign tolerances; ``g`` the
    Lagrangian gradient ``p x − Mᵀλ`` if already known.
    """
    n = layout.n
    G = (p * x - M.T @ lam).reshape(n, 3) if g is None else g.reshape(n, 3)
    X = x.reshape(n, 3)
    g0, g1, g2 = G[:, 0], G[:, 1], G[:, 2]
    x0, x1, x2 = X[:, 0], X[:, 1], X[:, 2]
    shear = np.sqrt(x1 * x1 + x2 * x2)
    tol = max(_SIGN_TOL * (1.0 + float(np.abs(lam).max())), 10.0 * stat)
    if layout.any_bounded:
        nu = -(g1 * x1 + g2 * x2) / np.maximum(shear, 1e-300)
        kappa = np.where(layout.bounded, np.where(layout.cone_bound, g0 - mu * nu, g0), 0.0)
        z_n = g0 - kappa
        signs = np.concatenate(
            (np.where(layout.at_lower, kappa + tol, 1.0), np.where(layout.at_upper, tol - kappa, 1.0))
        )
        if float(signs.min()) < 0.0:
            return False
    else:
        z_n = g0
    # x · z = 0 holds by construction at a reduced-stationary point (x on the cone where z may be
    # nonzero, z = 0 where x is inside), so it is not tested.
    margins = np.concatenate(
        (
            z_n - mu * np.sqrt(g1 * g1 + g2 * g2) + tol,  # z in the dual cone
            mu * x0 - shear + _FEAS_TOL,  # x in the cone
            x0 - lo + _FEAS_TOL,  # bounds
            hi - x0 + _FEAS_TOL,
        )
    )
    return bool(margins.min() >= 0.0)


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
