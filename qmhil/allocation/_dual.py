"""Fast path of the allocator: Newton's method on the dual of the friction-cone problem.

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

Everything is vectorised over the contacts; the arrays of one team size are preallocated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg.lapack as lapack
from numpy.typing import NDArray

from qmhil.allocation._exact import APEX, CONE, CONE_LOWER, CONE_UPPER, INTERIOR, LOWER, UPPER, ActiveSet

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = ["DualOut", "DualSolver", "WRENCH_TOL"]

WRENCH_TOL = 1e-9
"""Scaled wrench error (∞-norm) at which Newton stops; inside the allocators' 1e-8 repair threshold."""
_GAP_TOL = 1e-10  # accepted duality gap, relative to 1 + objective
_ARMIJO = 1e-4
_MAX_BACKTRACK = 12


@dataclass(frozen=True)
class DualOut:
    """A converged point of :meth:`DualSolver.solve`, scaled units."""

    x: FloatArray  # (3N,) local forces, exactly inside the cones and bounds
    lam: FloatArray  # (6,) wrench multipliers
    iterations: int  # Newton steps taken
    inside: BoolArray  # (N,) shear strictly inside the cone (else on it)
    at_lower: BoolArray  # (N,) f_n at its lower bound
    at_upper: BoolArray  # (N,) f_n at its upper bound (and not at the lower one)

    def active_set(self, lo: FloatArray) -> ActiveSet:
        """The active set in the polish's terms (for a fallback next tick)."""
        state = np.where(self.inside, INTERIOR, CONE)
        state = np.where(self.inside & self.at_lower, LOWER, state)
        state = np.where(self.inside & self.at_upper, UPPER, state)
        state = np.where(~self.inside & self.at_lower, CONE_LOWER, state)
        state = np.where(~self.inside & self.at_upper, CONE_UPPER, state)
        state = np.where(self.at_lower & (lo <= 0.0), APEX, state).astype(np.int64)
        cone = (state == CONE) | (state == CONE_LOWER) | (state == CONE_UPPER)
        lower = (state == CONE_LOWER) | (state == LOWER)
        upper = (state == CONE_UPPER) | (state == UPPER)
        return ActiveSet(cone, lower, upper, state == APEX, state)


class DualSolver:
    """Workspace for one team size N: objective weights ``a_n``/``a_s`` (scaled), cone slope ``mu``.

    Internally the forces are whitened, ``y = P^½ x``: the objective becomes ``½‖y‖²``, the wrench map
    ``A = M P^-½``, the cone slope ``μ' = μ √(a_s / a_n)`` and the bounds ``√a_n lo, √a_n hi``, so each
    contact's step is a Euclidean projection onto a truncated cone.
    """

    def __init__(self, n_contacts: int, a_n: float, a_s: float, mu: float) -> None:
        n = int(n_contacts)
        self._n = n
        self._sqrt_an = math.sqrt(a_n)
        self._col = np.concatenate((np.full(n, 1.0 / math.sqrt(a_n)), np.full(2 * n, 1.0 / math.sqrt(a_s))))
        self._perm = np.concatenate((np.arange(0, 3 * n, 3), np.arange(1, 3 * n, 3), np.arange(2, 3 * n, 3)))
        self._mu = mu * math.sqrt(a_s / a_n)  # μ' of the whitened cone
        self._inv_d = 1.0 / (1.0 + self._mu * self._mu)
        self._Q = np.empty((6, 3 * n))  # Hessian factor columns, see _hessian
        self._c = np.empty(3 * n)  # their weights

    def solve(
        self,
        M: FloatArray,
        w: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        lam0: FloatArray | None,
        max_iter: int,
    ) -> DualOut | None:
        """Newton from ``lam0`` (None: the multipliers of the unconstrained minimum-norm solution).

        ``M`` (6, 3N) and ``w`` (6,) scaled, ``lo``/``hi`` (N,) normal-force bounds (``hi`` may be inf).
        Returns None when Newton does not converge in ``max_iter`` steps (e.g. the wrench is infeasible,
        so the dual is unbounded) or meets numerical trouble.
        """
        with np.errstate(all="ignore"):
            return self._solve(M, w, lo, hi, lam0, max_iter)

    # --- internals ---------------------------------------------------------------------------------

    def _solve(
        self,
        M: FloatArray,
        w: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        lam0: FloatArray | None,
        max_iter: int,
    ) -> DualOut | None:
        # Whitened map, columns by component: g = Aᵀλ is [g_n (N) | g_s1 (N) | g_s2 (N)].
        A = M.take(self._perm, axis=1)
        A *= self._col
        AT = A.T
        lo_w = lo * self._sqrt_an
        hi_w = hi * self._sqrt_an if bool(np.isfinite(hi).any()) else None
        if lam0 is None:
            found = _solve6(A @ AT, w)  # the unconstrained minimum-norm solution's multipliers
            if found is None:
                return None
            lam = found[0]
        else:
            lam = lam0
        ev = self._evaluate(A, AT, lam, lo_w, hi_w)
        r = w - ev[_AY]
        r_max = float(np.abs(r).max())
        for it in range(max_iter + 1):
            if not math.isfinite(r_max):
                return None
            if r_max <= WRENCH_TOL:
                return self._accept(ev, lam, r, lo_w, hi_w, it)
            if it == max_iter:
                return None
            found = _solve6(self._hessian(ev, A), r)
            if found is None:
                return None
            step = found[0]
            lam_try = lam + step
            ev_try = self._evaluate(A, AT, lam_try, lo_w, hi_w)
            r_try = w - ev_try[_AY]
            r_max_try = float(np.abs(r_try).max())
            if not r_max_try <= 0.5 * r_max:
                # Not contracting: backtrack on the dual objective (Armijo; ψ is concave), with a
                # round-off allowance so that a step that no longer changes ψ measurably is taken.
                slope = float(r @ step)
                if not slope > 0.0:
                    return None
                psi = float(lam @ w) - _phi(ev)
                slack = 1e-14 * (1.0 + abs(psi))
                t = 1.0
                for _ in range(_MAX_BACKTRACK):
                    if float(lam_try @ w) - _phi(ev_try) >= psi + _ARMIJO * t * slope - slack:
                        break
                    t *= 0.5
                    lam_try = lam + t * step
                    ev_try = self._evaluate(A, AT, lam_try, lo_w, hi_w)
                else:
                    return None
                r_try = w - ev_try[_AY]
                r_max_try = float(np.abs(r_try).max())
            lam, ev, r, r_max = lam_try, ev_try, r_try, r_max_try
        return None  # pragma: no cover - the loop returns

    def _evaluate(
        self, A: FloatArray, AT: FloatArray, lam: FloatArray, lo: FloatArray, hi: FloatArray | None
    ) -> tuple[Any, ...]:
        """y(λ) per contact in closed form and A y(λ), as the tuple indexed by ``_YN`` … ``_AY``.

        Projection of g onto ``{‖y_s‖ ≤ μ' y_n, lo ≤ y_n ≤ hi}``: if the shear fits the cone at the
        clipped normal force, only the normal force is clipped; otherwise the point goes onto the cone
        line, ``y_n = (g_n + μ'‖g_s‖)/(1 + μ'²)`` clipped to the bounds, and the shear is scaled down.
        """
        n = self._n
        mu = self._mu
        g = AT @ lam
        gn = g[:n]
        gs2 = g[n:].reshape(2, n)
        gs = np.hypot(gs2[0], gs2[1])
        yn_free = np.maximum(gn, lo)
        t = (gn + mu * gs) * self._inv_d
        tc = np.maximum(t, lo)
        if hi is not None:
            np.minimum(yn_free, hi, out=yn_free)
            np.minimum(tc, hi, out=tc)
        inside = gs <= mu * yn_free
        y = np.empty(3 * n)
        yn = np.where(inside, yn_free, tc)
        y[:n] = yn
        ratio = np.where(inside, 1.0, mu * tc / gs)  # on the cone gs > 0
        np.multiply(gs2, ratio, out=y[n:].reshape(2, n))
        Ay = A @ y
        return (yn, ratio, gs, inside, gn, yn_free, t, tc, gs2, Ay, y)

    def _hessian(self, ev: tuple[Any, ...], A: FloatArray) -> FloatArray:
        """``A J Aᵀ`` as ``(Q c) Qᵀ`` with three columns per contact.

        With û the shear direction and a_g = A_s û, a_⊥ = A_s û⊥ the contact's shear columns rotated to
        it: inside the cone ``J`` gives ``[y_n free] a_n a_nᵀ + a_g a_gᵀ + a_⊥ a_⊥ᵀ`` (any û will do);
        on it ``[y_n free]/(1 + μ'²) v vᵀ + (μ' y_n/‖g_s‖) a_⊥ a_⊥ᵀ`` with ``v = a_n + μ' a_g``.
        """
        n = self._n
        mu = self._mu
        inside = ev[_INSIDE]
        gs = ev[_GS]
        gs2 = ev[_GS2]
        inv_gs = 1.0 / gs
        u1 = np.where(inside, 1.0, gs2[0] * inv_gs)
        u2 = np.where(inside, 0.0, gs2[1] * inv_gs)
        An = A[:, :n]
        A1 = A[:, n : 2 * n]
        A2 = A[:, 2 * n :]
        Q = self._Q
        Qn = Q[:, :n]
        Qg = Q[:, n : 2 * n]
        Qp = Q[:, 2 * n :]
        np.multiply(A1, u1, out=Qg)
        Qg += A2 * u2
        np.multiply(A2, u1, out=Qp)
        Qp -= A1 * u2
        np.multiply(Qg, np.where(inside, 0.0, mu), out=Qn)
        Qn += An
        c = self._c
        c[:n] = np.where(inside, ev[_YN_FREE] == ev[_GN], (ev[_TC] == ev[_T]) * self._inv_d)
        c[n : 2 * n] = inside
        c[2 * n :] = np.where(inside, 1.0, mu * ev[_TC] * inv_gs)
        return (Q * c) @ Q.T

    def _accept(
        self,
        ev: tuple[Any, ...],
        lam: FloatArray,
        r: FloatArray,
        lo: FloatArray,
        hi: FloatArray | None,
        iterations: int,
    ) -> DualOut | None:
        n = self._n
        y = ev[_Y]
        yn = ev[_YN]
        objective = 0.5 * float(y @ y)
        gap = abs(float(lam @ r))
        # Feasible by construction; checked anyway (cheap) so that an accepted point is certified.
        shear = ev[_GS] * ev[_RATIO]
        margin = min(float((self._mu * yn - shear).min()), float((yn - lo).min()))
        if hi is not None:
            margin = min(margin, float((hi - yn).min()))
        if gap > _GAP_TOL * (1.0 + objective) or margin < -1e-12 * (1.0 + float(yn.max())):
            return None
        x = np.empty((n, 3))
        np.multiply(y.reshape(3, n).T, self._col.reshape(3, n).T, out=x)
        at_lower = yn <= lo
        return DualOut(
            x=x.reshape(-1),
            lam=lam,
            iterations=iterations,
            inside=ev[_INSIDE],
            at_lower=at_lower,
            at_upper=~at_lower & (yn >= hi) if hi is not None else np.zeros(n, dtype=bool),
        )


# Fields of the evaluation tuple of DualSolver._evaluate.
_YN, _RATIO, _GS, _INSIDE, _GN, _YN_FREE, _T, _TC, _GS2, _AY, _Y = range(11)


def _phi(ev: tuple[Any, ...]) -> float:
    """Σ_i (g_iᵀ y_i − ½‖y_i‖²) with y_s = ratio g_s: g_n y_n + ratio ‖g_s‖² − ½ (y_n² + ratio² ‖g_s‖²)."""
    yn, ratio, gs, gn = ev[_YN], ev[_RATIO], ev[_GS], ev[_GN]
    shear = ratio * gs
    return float(gn @ yn + gs @ shear - 0.5 * (yn @ yn + shear @ shear))


def _solve6(H: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """``H⁻¹ r`` and the Cholesky factor for the symmetric PSD 6×6 ``H``, with a tiny ridge when it is
    singular."""
    chol, sol, info = lapack.dposv(H, r)
    if info != 0:
        ridge = 1e-12 * (1.0 + float(np.abs(H).max()))
        chol, sol, info = lapack.dposv(H + ridge * np.eye(6), r)
        if info != 0:
            return None
    return np.asarray(sol, dtype=np.float64), chol
