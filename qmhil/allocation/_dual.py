"""Fast path of the allocator: Newton's method on the dual of the friction-cone problem, compiled.

In the allocators' scaled units the problem is

    min ½ Σ_i (a_n f_n,i² + a_s ‖f_s,i‖²)   s.t.   M x = w,   x_i ∈ K_i = {‖f_s‖ ≤ μ f_n, lo_i ≤ f_n ≤ hi_i}

with ``x`` the local forces ``[f_n, f_s1, f_s2]`` stacked over contacts. For wrench multipliers λ (6,)
the Lagrangian separates per contact: ``x_i(λ) = argmin_{x ∈ K_i} ½ xᵀ P_i x − g_iᵀ x`` with
``g = Mᵀλ``. That is a weighted projection onto a truncated cone, which has a closed form (the shear
is along ``g_s``; in the plane (f_n, ‖f_s‖) either only the normal bounds clip, or the point lands on the
cone line, clipped to the bounds), so ``x(λ)`` is exactly inside every cone and bound by construction.
The dual ``ψ(λ) = λᵀw − Σ_i (g_iᵀ x_i − ½ x_iᵀ P_i x_i)`` is concave and continuously differentiable,
``∇ψ = w − M x(λ)``, and its generalised Hessian is ``−M J Mᵀ`` with ``J = ∂x/∂g`` block-diagonal. The
Newton step ``(M J Mᵀ) Δλ = w − M x(λ)`` is exactly the KKT solve of the equality-constrained problem
for the active set that ``λ`` implies (which contacts are on their cone, which normal forces at a
bound); started from the previous tick's multipliers, i.e. the previous tick's active set, it usually
converges in one or two steps. A point is accepted only when the wrench is met to ``WRENCH_TOL`` (scaled)
and the duality gap ``|λᵀ(M x − w)|`` bounds the objective's distance from the optimum: x is feasible
by construction and optimal up to that gap. Otherwise the caller falls back to its full path.

Internally the forces are whitened, ``y = P^½ x``: the objective becomes ``½‖y‖²``, the wrench map
``A = M P^-½``, the cone slope ``μ' = μ √(a_s / a_n)`` and the bounds ``√a_n lo, √a_n hi``, so each
contact's step is a Euclidean projection onto a truncated cone.

One tick is a few hundred floating-point operations on 6 × 3N data, so calling numpy for each small
step would cost far more than the arithmetic. :func:`fast_solve` therefore does the whole tick in one
numba-compiled function on plain float64 arrays: the input check, the contact frames and the scaled
wrench map (the same as :func:`qmhil.allocation._common.prepare`), the Newton iteration and its
certificate, and the fields of the :class:`~qmhil.allocation.result.AllocationResult` (those that
:func:`qmhil.allocation._common.finalize` gives for forces needing no projection or repair). The
compiled code is cached on disk (``cache=True``), so a process pays for the compilation once per machine
(a few seconds) and only loads it afterwards. ``NUMBA_DISABLE_JIT=1`` runs the same code as plain Python
(slowly), e.g. to debug it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numpy.typing import NDArray

from qmhil.allocation._common import WRENCH_TOL_SCALED
from qmhil.allocation._exact import APEX, CONE, CONE_LOWER, CONE_UPPER, INTERIOR, LOWER, UPPER, ActiveSet

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = [
    "ACCEPTED",
    "NEEDS_FINALIZE",
    "NOT_APPLICABLE",
    "NOT_CONVERGED",
    "WRENCH_TOL",
    "active_set",
    "fast_solve",
    "kernel_array",
    "load_kernel",
]

WRENCH_TOL = 1e-9
"""Scaled wrench error (∞-norm) at which Newton stops; inside the allocators' 1e-8 repair threshold."""

# Outcomes of fast_solve.
ACCEPTED = 0
"""Converged and certified; the outputs are the result."""
NOT_CONVERGED = 1
"""Newton did not converge or the certificate failed (e.g. an infeasible wrench): use the full path."""
NEEDS_FINALIZE = 2
"""Converged, but the unscaled wrench check failed: the local forces need ``finalize``'s repair."""
NOT_APPLICABLE = 3
"""Invalid or special input (non-finite data, zero normal, ``fn_max < fn_min``, zero load): the full path
decides."""

_GAP_TOL = 1e-10  # accepted duality gap, relative to 1 + objective
_ARMIJO = 1e-4
_MAX_BACKTRACK = 12

_F1 = types.float64[::1]
_F2 = types.float64[:, ::1]
_FLOAT = types.float64
# The one signature fast_solve is called with (kernel_array makes the arrays fit it).
_SIGNATURE = (_F1, _F2, _F2, _F1, _F1, _F1, types.boolean, *([_FLOAT] * 7), types.int64, types.int64)

# Rows of the per-contact evaluation array (see _evaluate).
_GN, _G1, _G2, _GS, _YN_FREE, _T, _TC, _YN, _RATIO, _INSIDE = range(10)
_N_ROWS = 10


def active_set(flags: BoolArray, lo: FloatArray) -> ActiveSet:
    """The active set of a fast-path answer in the polish's terms (for a fallback next tick).

    ``flags`` (3, N) from :func:`fast_solve`: shear strictly inside the cone, f_n at its lower bound, f_n
    at its upper bound (and not at the lower one); ``lo`` (N,) the scaled lower bounds."""
    inside, at_lower, at_upper = flags[0], flags[1], flags[2]
    state = np.where(inside, INTERIOR, CONE)
    state = np.where(inside & at_lower, LOWER, state)
    state = np.where(inside & at_upper, UPPER, state)
    state = np.where(~inside & at_lower, CONE_LOWER, state)
    state = np.where(~inside & at_upper, CONE_UPPER, state)
    state = np.where(at_lower & (lo <= 0.0), APEX, state).astype(np.int64)
    cone = (state == CONE) | (state == CONE_LOWER) | (state == CONE_UPPER)
    lower = (state == CONE_LOWER) | (state == LOWER)
    upper = (state == CONE_UPPER) | (state == UPPER)
    return ActiveSet(cone, lower, upper, state == APEX, state)


def load_kernel() -> None:
    """Load :func:`fast_solve`'s machine code from the on-disk cache, compiling it if the cache has none
    (seconds, once per machine); later calls return at once. The allocator calls this when it is built,
    so that the first tick of a control loop does not pay for it."""
    compile_signature = getattr(fast_solve, "compile", None)  # absent with NUMBA_DISABLE_JIT=1
    if compile_signature is not None and not fast_solve.signatures:
        compile_signature(_SIGNATURE)


def kernel_array(a: FloatArray) -> FloatArray:
    """``a`` (float64) as the kernel takes it: C-contiguous and writable (a copy only when it is not), so
    that a strided view or a read-only buffer does not make numba compile another specialisation."""
    if a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=np.float64, order="C")


@njit(cache=True, error_model="numpy")
def fast_solve(
    wrench: FloatArray,
    points: FloatArray,
    normals: FloatArray,
    com: FloatArray,
    fn_max: FloatArray,
    lam_in: FloatArray,
    has_lam: bool,
    mu: float,
    mu_eff: float,
    alpha_n: float,
    alpha_s: float,
    p_n: float,
    p_s: float,
    fn_min: float,
    max_iter_warm: int,
    max_iter_cold: int,
):
    """One allocator tick by dual Newton; returns ``(code, iterations, residual, objective, forces_W,
    f_n, f_s, friction_margin, lam_out, flags, x_local)``.

    Inputs as the allocator's ``solve`` takes them (world frame, N and N·m, already shape-checked):
    ``wrench`` (6,), ``points`` and ``normals`` (N, 3), ``com`` (3,), ``fn_max`` (N,) (inf: no limit);
    ``lam_in`` (6,) the last tick's wrench multipliers in scale-free units (used if ``has_lam``);
    ``mu`` the true friction coefficient (for the margin), ``mu_eff`` the one of the constraint,
    ``alpha_n``/``alpha_s`` the objective weights, ``p_n``/``p_s`` the solver's normalised weights, and
    the Newton step limits with and without a warm start.

    ``code`` is one of ``ACCEPTED`` … ``NOT_APPLICABLE``. With ``ACCEPTED`` the rest are the result's
    fields (forces N, objective N²), ``lam_out`` (6,) the multipliers to pass next tick and ``flags``
    (3, N) the active constraints (see :func:`active_set`). With ``NEEDS_FINALIZE``, ``x_local`` (3N,)
    holds the local forces in newtons. Otherwise the outputs are meaningless.
    """
    n = points.shape[0]
    nx = 3 * n
    forces = np.zeros((n, 3))
    f_n = np.zeros(n)
    f_s = np.zeros((n, 2))
    margin = np.zeros(n)
    lam_out = np.zeros(6)
    flags = np.zeros((3, n), dtype=np.bool_)
    x_local = np.zeros(nx)

    # --- input check, frames and scaling (as _common.prepare) ---------------------------------------
    r_vec = np.empty((n, 3))
    checksum = 0.0
    for k in range(6):
        checksum += wrench[k]
    min_norm_sq = math.inf
    for i in range(n):
        s = 0.0
        for j in range(3):
            r_vec[i, j] = points[i, j] - com[j]
            checksum += r_vec[i, j]
            s += normals[i, j] * normals[i, j]
        checksum += s
        if s < min_norm_sq:
            min_norm_sq = s
    if not (math.isfinite(checksum) and min_norm_sq > 1e-24):
        return NOT_APPLICABLE, 0, 0.0, 0.0, forces, f_n, f_s, margin, lam_out, flags, x_local
    has_hi = False
    for i in range(n):
        if math.isnan(fn_max[i]) or fn_max[i] < fn_min:
            return NOT_APPLICABLE, 0, 0.0, 0.0, forces, f_n, f_s, margin, lam_out, flags, x_local
        if math.isfinite(fn_max[i]):
            has_hi = True
    loaded = fn_min != 0.0
    for k in range(6):
        if wrench[k] != 0.0:
            loaded = True
    if not loaded:
        return NOT_APPLICABLE, 0, 0.0, 0.0, forces, f_n, f_s, margin, lam_out, flags, x_local

    # frames[i, :, 0] = n, [:, 1] = t1, [:, 2] = t2 (columns, as grasp._frames)
    frames = np.empty((n, 3, 3))
    length_sq = 0.0
    for i in range(n):
        inv = 1.0 / math.sqrt(normals[i, 0] ** 2 + normals[i, 1] ** 2 + normals[i, 2] ** 2)
        n0 = normals[i, 0] * inv
        n1 = normals[i, 1] * inv
        n2 = normals[i, 2] * inv
        axis = 0
        if abs(n1) < abs(n0):
            axis = 1
        if abs(n2) < abs(n0 if axis == 0 else n1):
            axis = 2
        n_a = n0 if axis == 0 else (n1 if axis == 1 else n2)
        a0 = (1.0 if axis == 0 else 0.0) - n_a * n0
        a1 = (1.0 if axis == 1 else 0.0) - n_a * n1
        a2 = (1.0 if axis == 2 else 0.0) - n_a * n2
        inv_t = 1.0 / math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        a0 *= inv_t
        a1 *= inv_t
        a2 *= inv_t
        frames[i, 0, 0] = n0
        frames[i, 1, 0] = n1
        frames[i, 2, 0] = n2
        frames[i, 0, 1] = a0
        frames[i, 1, 1] = a1
        frames[i, 2, 1] = a2
        frames[i, 0, 2] = n1 * a2 - n2 * a1
        frames[i, 1, 2] = n2 * a0 - n0 * a2
        frames[i, 2, 2] = n0 * a1 - n1 * a0
        rr = r_vec[i, 0] ** 2 + r_vec[i, 1] ** 2 + r_vec[i, 2] ** 2
        if rr > length_sq:
            length_sq = rr
    # M (6, 3N): the local force k of contact i -> [v; r × v] with v the frame's column k.
    M = np.empty((6, nx))
    for i in range(n):
        r0, r1, r2 = r_vec[i, 0], r_vec[i, 1], r_vec[i, 2]
        for k in range(3):
            v0, v1, v2 = frames[i, 0, k], frames[i, 1, k], frames[i, 2, k]
            col = 3 * i + k
            M[0, col] = v0
            M[1, col] = v1
            M[2, col] = v2
            M[3, col] = r1 * v2 - r2 * v1
            M[4, col] = r2 * v0 - r0 * v2
            M[5, col] = r0 * v1 - r1 * v0
    length_scale = math.sqrt(length_sq)
    if not length_scale > 1e-9:
        length_scale = 1.0
    force_norm = math.sqrt(wrench[0] ** 2 + wrench[1] ** 2 + wrench[2] ** 2)
    torque_norm = math.sqrt(wrench[3] ** 2 + wrench[4] ** 2 + wrench[5] ** 2)
    force_scale = max(force_norm, torque_norm / length_scale, fn_min)
    if force_scale <= 0.0 and has_hi:
        largest = 0.0
        for i in range(n):
            if math.isfinite(fn_max[i]) and abs(fn_max[i]) > largest:
                largest = abs(fn_max[i])
        force_scale = largest
    if not force_scale > 1e-12:
        force_scale = 1.0
    inv_fs = 1.0 / force_scale
    inv_ls = 1.0 / length_scale

    # --- whitened, scaled data: A[:, i] normal, A[:, n + i] and A[:, 2n + i] shear columns ----------
    col_n = 1.0 / math.sqrt(p_n)
    col_s = 1.0 / math.sqrt(p_s)
    sqrt_an = math.sqrt(p_n)
    mu_w = mu_eff * math.sqrt(p_s / p_n)
    inv_d = 1.0 / (1.0 + mu_w * mu_w)
    A = np.empty((6, nx))
    for k in range(6):
        row = inv_ls if k >= 3 else 1.0
        for i in range(n):
            A[k, i] = M[k, 3 * i] * row * col_n
            A[k, n + i] = M[k, 3 * i + 1] * row * col_s
            A[k, 2 * n + i] = M[k, 3 * i + 2] * row * col_s
    w = np.empty(6)
    for k in range(6):
        w[k] = wrench[k] * inv_fs * (inv_ls if k >= 3 else 1.0)
    lo = np.empty(n)
    hi = np.empty(n)
    for i in range(n):
        lo[i] = fn_min * inv_fs * sqrt_an
        hi[i] = fn_max[i] * inv_fs * sqrt_an

    # --- Newton on the dual (see the module docstring) ---------------------------------------------
    lam = np.empty(6)
    if has_lam:
        max_iter = max_iter_warm
        for k in range(6):
            lam[k] = lam_in[k] * inv_fs * (length_scale if k >= 3 else 1.0)
    else:
        max_iter = max_iter_cold
        # the multipliers of the unconstrained minimum-norm solution: (A Aᵀ) λ = w
        H = np.zeros((6, 6))
        for a in range(6):
            for b in range(a + 1):
                s = 0.0
                for j in range(nx):
                    s += A[a, j] * A[b, j]
                H[a, b] = s
                H[b, a] = s
        if not _solve6(H, w, lam):
            return NOT_CONVERGED, 0, 0.0, 0.0, forces, f_n, f_s, margin, lam_out, flags, x_local
    ev = np.empty((_N_ROWS, n))
    ev_try = np.empty((_N_ROWS, n))
    ay = np.empty(6)
    ay_try = np.empty(6)
    r = np.empty(6)
    r_try = np.empty(6)
    step = np.empty(6)
    lam_try = np.empty(6)
    H = np.empty((6, 6))
    _evaluate(A, lam, lo, hi, has_hi, mu_w, inv_d, ev, ay)
    r_max = _residual(w, ay, r)
    iterations = -1
    for it in range(max_iter + 1):
        if not math.isfinite(r_max):
            break
        if r_max <= WRENCH_TOL:
            iterations = it
            break
        if it == max_iter:
            break
        _hessian(A, ev, mu_w, inv_d, H)
        if not _solve6(H, r, step):
            break
        for k in range(6):
            lam_try[k] = lam[k] + step[k]
        _evaluate(A, lam_try, lo, hi, has_hi, mu_w, inv_d, ev_try, ay_try)
        r_max_try = _residual(w, ay_try, r_try)
        if not r_max_try <= 0.5 * r_max:
            # Not contracting: backtrack on the dual objective (Armijo; ψ is concave), with a round-off
            # allowance so that a step that no longer changes ψ measurably is taken.
            slope = _dot6(r, step)
            if not slope > 0.0:
                break
            psi = _dot6(lam, w) - _phi(ev)
            slack = 1e-14 * (1.0 + abs(psi))
            t = 1.0
            found = False
            for _ in range(_MAX_BACKTRACK):
                if _dot6(lam_try, w) - _phi(ev_try) >= psi + _ARMIJO * t * slope - slack:
                    found = True
                    break
                t *= 0.5
                for k in range(6):
                    lam_try[k] = lam[k] + t * step[k]
                _evaluate(A, lam_try, lo, hi, has_hi, mu_w, inv_d, ev_try, ay_try)
            if not found:
                break
            r_max_try = _residual(w, ay_try, r_try)
        lam, lam_try = lam_try, lam
        ev, ev_try = ev_try, ev
        ay, ay_try = ay_try, ay
        r, r_try = r_try, r
        r_max = r_max_try
    if iterations < 0:
        return NOT_CONVERGED, 0, 0.0, 0.0, forces, f_n, f_s, margin, lam_out, flags, x_local

    # --- certificate: duality gap and (by construction) feasibility --------------------------------
    objective_w = 0.0
    yn_max = -math.inf
    worst = math.inf
    for i in range(n):
        yn = ev[_YN, i]
        shear = ev[_GS, i] * ev[_RATIO, i]
        objective_w += 0.5 * (yn * yn + shear * shear)
        yn_max = max(yn_max, yn)
        worst = min(worst, mu_w * yn - shear, yn - lo[i])
        if has_hi:
            worst = min(worst, hi[i] - yn)
    gap = abs(_dot6(lam, r))
    if gap > _GAP_TOL * (1.0 + objective_w) or worst < -1e-12 * (1.0 + yn_max):
        return NOT_CONVERGED, 0, 0.0, 0.0, forces, f_n, f_s, margin, lam_out, flags, x_local

    # --- the result, local forces in newtons; the wrench is checked unscaled as in _common.finalize ---
    # multipliers in scale-free units: with forces scaled by F and torque rows by 1/L, S λ_s F carries
    # over between ticks (S = diag(1, 1, 1, 1/L, 1/L, 1/L))
    for k in range(6):
        lam_out[k] = lam[k] * force_scale * (inv_ls if k >= 3 else 1.0)
    for i in range(n):
        yn = ev[_YN, i]
        at_lower = yn <= lo[i]
        flags[0, i] = ev[_INSIDE, i] != 0.0
        flags[1, i] = at_lower
        flags[2, i] = has_hi and not at_lower and yn >= hi[i]
        ratio = ev[_RATIO, i]
        x_local[3 * i] = ev[_YN, i] * col_n * force_scale
        x_local[3 * i + 1] = ev[_G1, i] * ratio * col_s * force_scale
        x_local[3 * i + 2] = ev[_G2, i] * ratio * col_s * force_scale
    residual_sq = 0.0
    err_max = 0.0
    for k in range(6):
        s = -wrench[k]
        for j in range(nx):
            s += M[k, j] * x_local[j]
        residual_sq += s * s
        err = abs(s) * inv_fs * (inv_ls if k >= 3 else 1.0)
        if err != err:
            err_max = math.inf
        elif err > err_max:
            err_max = err
    if not err_max <= WRENCH_TOL_SCALED:
        return NEEDS_FINALIZE, iterations, 0.0, 0.0, forces, f_n, f_s, margin, lam_out, flags, x_local
    objective = 0.0
    for i in range(n):
        fn_i = x_local[3 * i]
        s1 = x_local[3 * i + 1]
        s2 = x_local[3 * i + 2]
        for j in range(3):
            forces[i, j] = frames[i, j, 0] * fn_i + frames[i, j, 1] * s1 + frames[i, j, 2] * s2
        f_n[i] = fn_i
        f_s[i, 0] = s1
        f_s[i, 1] = s2
        shear = math.sqrt(s1 * s1 + s2 * s2)
        objective += alpha_n * fn_i * fn_i + alpha_s * shear * shear
        margin[i] = mu * fn_i - shear
    residual = math.sqrt(residual_sq)
    return ACCEPTED, iterations, residual, objective, forces, f_n, f_s, margin, lam_out, flags, x_local


# --- private helpers -------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _evaluate(A, lam, lo, hi, has_hi, mu, inv_d, ev, ay):
    """y(λ) per contact in closed form into ``ev`` (rows ``_GN`` … ``_INSIDE``) and A y(λ) into ``ay``.

    Projection of g = Aᵀλ onto ``{‖y_s‖ ≤ μ' y_n, lo ≤ y_n ≤ hi}``: if the shear fits the cone at the
    clipped normal force, only the normal force is clipped; otherwise the point goes onto the cone
    line, ``y_n = (g_n + μ'‖g_s‖)/(1 + μ'²)`` clipped to the bounds, and the shear is scaled down.
    """
    n = lo.shape[0]
    for k in range(6):
        ay[k] = 0.0
    for i in range(n):
        gn = 0.0
        g1 = 0.0
        g2 = 0.0
        for k in range(6):
            gn += A[k, i] * lam[k]
            g1 += A[k, n + i] * lam[k]
            g2 += A[k, 2 * n + i] * lam[k]
        gs = math.hypot(g1, g2)
        yn_free = _clip(gn, lo[i], hi[i], has_hi)
        t = (gn + mu * gs) * inv_d
        tc = _clip(t, lo[i], hi[i], has_hi)
        inside = gs <= mu * yn_free
        if inside:
            yn = yn_free
            ratio = 1.0
        else:
            yn = tc
            ratio = mu * tc / gs  # on the cone gs > 0
        ev[_GN, i] = gn
        ev[_G1, i] = g1
        ev[_G2, i] = g2
        ev[_GS, i] = gs
        ev[_YN_FREE, i] = yn_free
        ev[_T, i] = t
        ev[_TC, i] = tc
        ev[_YN, i] = yn
        ev[_RATIO, i] = ratio
        ev[_INSIDE, i] = 1.0 if inside else 0.0
        y1 = g1 * ratio
        y2 = g2 * ratio
        for k in range(6):
            ay[k] += A[k, i] * yn + A[k, n + i] * y1 + A[k, 2 * n + i] * y2


@njit(cache=True, error_model="numpy")
def _clip(value, lo, hi, has_hi):
    """``min(max(value, lo), hi)`` that keeps a NaN (like numpy's maximum / minimum)."""
    if value < lo:
        value = lo
    if has_hi and value > hi:
        value = hi
    return value


@njit(cache=True, error_model="numpy")
def _residual(w, ay, r):
    """``r = w − A y`` and its ∞-norm (NaN if any entry is NaN)."""
    r_max = 0.0
    for k in range(6):
        r[k] = w[k] - ay[k]
        a = abs(r[k])
        if a != a:
            return math.nan
        if a > r_max:
            r_max = a
    return r_max


@njit(cache=True, error_model="numpy")
def _hessian(A, ev, mu, inv_d, H):
    """``A J Aᵀ`` into ``H`` (6, 6), three rank-one terms per contact.

    With û the shear direction and a_g = A_s û, a_⊥ = A_s û⊥ the contact's shear columns rotated to
    it: inside the cone ``J`` gives ``[y_n free] a_n a_nᵀ + a_g a_gᵀ + a_⊥ a_⊥ᵀ`` (any û will do);
    on it ``[y_n free]/(1 + μ'²) v vᵀ + (μ' y_n/‖g_s‖) a_⊥ a_⊥ᵀ`` with ``v = a_n + μ' a_g``.
    """
    n = ev.shape[1]
    qn = np.empty(6)
    qg = np.empty(6)
    qp = np.empty(6)
    for a in range(6):
        for b in range(6):
            H[a, b] = 0.0
    for i in range(n):
        inside = ev[_INSIDE, i] != 0.0
        if inside:
            u1 = 1.0
            u2 = 0.0
            slope = 0.0
            c_n = 1.0 if ev[_YN_FREE, i] == ev[_GN, i] else 0.0
            c_g = 1.0
            c_p = 1.0
        else:
            inv_gs = 1.0 / ev[_GS, i]
            u1 = ev[_G1, i] * inv_gs
            u2 = ev[_G2, i] * inv_gs
            slope = mu
            c_n = inv_d if ev[_TC, i] == ev[_T, i] else 0.0
            c_g = 0.0
            c_p = mu * ev[_TC, i] * inv_gs
        for k in range(6):
            a1 = A[k, n + i]
            a2 = A[k, 2 * n + i]
            qg[k] = a1 * u1 + a2 * u2
            qp[k] = a2 * u1 - a1 * u2
            qn[k] = A[k, i] + slope * qg[k]
        for a in range(6):
            for b in range(a + 1):
                H[a, b] += c_n * qn[a] * qn[b] + c_g * qg[a] * qg[b] + c_p * qp[a] * qp[b]
    for a in range(6):
        for b in range(a):
            H[b, a] = H[a, b]


@njit(cache=True, error_model="numpy")
def _phi(ev):
    """Σ_i (g_iᵀ y_i − ½‖y_i‖²) with y_s = ratio g_s: g_n y_n + ratio ‖g_s‖² − ½ (y_n² + ratio² ‖g_s‖²)."""
    total = 0.0
    for i in range(ev.shape[1]):
        yn = ev[_YN, i]
        gs = ev[_GS, i]
        shear = ev[_RATIO, i] * gs
        total += ev[_GN, i] * yn + gs * shear - 0.5 * (yn * yn + shear * shear)
    return total


@njit(cache=True, error_model="numpy")
def _dot6(a, b):
    s = 0.0
    for k in range(6):
        s += a[k] * b[k]
    return s


@njit(cache=True, error_model="numpy")
def _solve6(H, rhs, out):
    """``out = H⁻¹ rhs`` for the symmetric PSD 6×6 ``H`` by Cholesky, with a tiny ridge when ``H`` is
    singular; False when even that fails or the answer is not finite."""
    if _cholesky_solve(H, 0.0, rhs, out):
        return True
    largest = 0.0
    for a in range(6):
        for b in range(6):
            largest = max(largest, abs(H[a, b]))
    return _cholesky_solve(H, 1e-12 * (1.0 + largest), rhs, out)


@njit(cache=True, error_model="numpy")
def _cholesky_solve(H, ridge, rhs, out):
    L = np.empty((6, 6))
    for j in range(6):
        d = H[j, j] + ridge
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:  # also catches NaN
            return False
        d = math.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, 6):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    for i in range(6):  # forward: L z = rhs
        s = rhs[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(5, -1, -1):  # backward: Lᵀ out = z
        s = out[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]
        if not math.isfinite(out[i]):
            return False
    return True
