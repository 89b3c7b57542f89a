"""Production allocator: OSQP on inscribed friction pyramids, made exact by a KKT polish.

Each friction cone ``‖f_s‖ ≤ μ_eff f_n`` is replaced by an inscribed k-facet pyramid: a regular polygon
with its vertices on the circle of radius ``μ_eff f_n`` in the tangent plane, so no solution of the QP
can slip. The pyramid of each contact is rotated so that a vertex lies on that contact's last shear
direction, where the approximation is exact. A fixed inscribed pyramid still loses up to
``1 − cos(π/k)`` of the friction elsewhere (7.6 % for k = 8): it over-squeezes and reports false
infeasibility near the cone boundary. Refining the polygon itself (more facets near the shear) gives
nearly parallel facets, on which OSQP's ADMM needs thousands of iterations. So the QP is used for what
it is good at, finding which constraints are active, and the answer is then made exact:

1. *Polish.* With that active set (contacts whose shear is on the cone, normal forces at a bound,
   unloaded contacts), Newton's method on the KKT system with the exact cone curvature gives the
   exact SOCP optimum in a few dense 3N+6+… solves. Every KKT condition of the full problem is then
   checked (multiplier signs, cones and bounds of the other contacts, dual-cone condition at unloaded
   contacts); the problem is convex, so a point that passes is the exact optimum and cannot slip. A
   failed check corrects the active set and Newton resumes, a few times at most.
2. *Warm start.* Tick to tick the active set rarely changes: the previous tick's forces and active set
   go straight into the polish, and only when its checks fail is the QP solved (warm-started, with the
   pyramids re-aligned to the previous shear).
3. *Fallbacks.* If the polish fails after the inscribed QP, the pyramids are re-aligned with the QP's
   shear and it is tried again; failing that, the inscribed QP's solution is returned as it is
   (feasible, status ``"approximate"``). If the inscribed QP is infeasible, the circumscribed pyramid
   (a relaxation, facets tangent at the same directions) is solved: if it is infeasible too, so is the
   exact problem; otherwise its solution seeds the polish. When everything fails, a QP with the wrench
   equality softened gives the best-effort forces and the most sensitive constraint is named.

The OSQP problem is set up once per team size with a fixed sparsity pattern (the wrench rows are stored
dense, explicit zeros included); each QP solve only rewrites values, assembled by a few vectorised
assignments into a preallocated array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import ArrayLike

from qmhil.allocation._common import FloatArray, Params, Problem, check_params, diagnose, finalize, prepare
from qmhil.allocation._exact import ActiveSet, KKTPoint, solve_kkt
from qmhil.allocation.result import AllocationResult

__all__ = ["PyramidAllocator", "PyramidSettings"]

_TWO_PI = 2.0 * np.pi
# Scaled-unit tolerances of the exact repair step: constraints within _TIGHT_TOL of their limit are put
# on it; the result must then hold to _EXACT_TOL.
_TIGHT_TOL = 1e-5
_EXACT_TOL = 1e-11
# A contact is on its pyramid's boundary when a facet is within this (scaled) of tight.
_ACTIVE_TOL = 1e-6


@dataclass(frozen=True)
class PyramidSettings:
    """Tuning of :class:`PyramidAllocator` (defaults are what the tests and benchmark use)."""

    reuse_active_set: bool = True
    """Try the previous tick's active set in the exact polish before solving the QP."""
    max_refinements: int = 2
    """QP re-solves with re-aligned pyramids when the polish fails."""
    eps_abs: float = 1e-6
    eps_rel: float = 1e-6
    max_iter: int = 4000
    rho: float = 1.0
    """OSQP's initial ADMM step size (adaptive afterwards); suits the scaled problem."""
    check_termination: int = 5
    soft_wrench_weight: float = 1e4
    """Weight of the scaled wrench error in the best-effort QP used when the exact one is infeasible."""


@dataclass(frozen=True)
class _Template:
    """Facets of a polygon relative to a reference direction in the tangent plane."""

    m: FloatArray  # (k,) facet normal angles, rad
    c: FloatArray  # (k,) facet distances from the origin for a unit circle


@dataclass(frozen=True)
class _Warm:
    forces_W: FloatArray  # (N, 3) last exact solution, N
    active: ActiveSet


class PyramidAllocator:
    """Stateful OSQP allocator for a fixed number of contacts (see module docstring).

    Holds parameters and the warm start (last forces, active set, shear directions, OSQP's iterate);
    problem data arrive with every :meth:`solve`.
    """

    def __init__(
        self,
        n_contacts: int,
        mu: float,
        alpha_s: float,
        alpha_n: float,
        slip_margin: float = 0.0,
        fn_min: float = 0.0,
        pyramid_facets: int = 8,
        settings: PyramidSettings | None = None,
    ) -> None:
        self._params = check_params(n_contacts, mu, alpha_s, alpha_n, slip_margin, fn_min)
        if int(pyramid_facets) != pyramid_facets or pyramid_facets < 3:
            raise ValueError(f"pyramid_facets must be an integer >= 3, got {pyramid_facets}")
        self._k = int(pyramid_facets)
        self._settings = settings or PyramidSettings()
        vertices = _TWO_PI * np.arange(self._k) / self._k
        # Inscribed: vertices on the circle at phi + 2πj/k. Circumscribed: tangent at the same angles.
        self._inner = _Template(m=vertices + np.pi / self._k, c=np.full(self._k, np.cos(np.pi / self._k)))
        self._outer = _Template(m=vertices, c=np.ones(self._k))
        self._hard = _PyramidQP(self._params, self._k, self._settings, soft=False)
        self._soft = _PyramidQP(self._params, self._k, self._settings, soft=True)
        weights = np.tile([self._params.alpha_n, self._params.alpha_s, self._params.alpha_s], n_contacts)
        self._p = 2.0 * weights / np.max(weights)
        self._shear_dir_W: FloatArray | None = None  # (N, 3) unit vectors, NaN rows where unknown
        self._warm: _Warm | None = None

    @property
    def n_contacts(self) -> int:
        return self._params.n_contacts

    @property
    def params(self) -> Params:
        return self._params

    @property
    def pyramid_facets(self) -> int:
        return self._k

    def reset(self) -> None:
        """Forget the warm start (forces, active set, shear directions and OSQP's iterate)."""
        self._shear_dir_W = None
        self._warm = None
        self._hard.reset()
        self._soft.reset()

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
        qp = self._hard
        qp.load(prob)
        iterations = 0

        # 1. The previous tick's active set, straight into the exact polish.
        if self._settings.reuse_active_set and self._warm is not None:
            x0 = np.einsum("nji,nj->ni", prob.frames, self._warm.forces_W).reshape(-1) / prob.force_scale
            kkt = self._polish(x0, self._warm.active)
            if kkt is not None:
                return self._accept(prob, kkt, kkt.iterations)

        # 2. Inscribed pyramids aligned with the last shear, then the polish.
        phi = self._warm_angles(prob)
        safe_x: FloatArray | None = None
        for _ in range(self._settings.max_refinements + 1):
            qp.set_pyramids(phi, self._inner)
            x, _y, status, iters = qp.solve()
            iterations += iters
            if x is None or status not in ("optimal", "inaccurate"):
                break
            safe_x = x
            x_s = x / prob.force_scale
            kkt = self._polish(x_s, qp.active_set(x_s))
            if kkt is not None:
                return self._accept(prob, kkt, iterations + kkt.iterations)
            phi = _shear_angles(x, phi, prob.force_scale)
        if safe_x is not None:
            self._warm = None
            self._remember_directions(prob, safe_x)
            return finalize(params, prob, safe_x, "approximate", iterations)

        # 3. Inscribed QP infeasible: the circumscribed relaxation decides and seeds the polish.
        qp.set_pyramids(phi, self._outer)
        x, _y, status, iters = qp.solve()
        iterations += iters
        if x is not None and status in ("optimal", "inaccurate"):
            x_s = x / prob.force_scale
            kkt = self._polish(x_s, qp.active_set(x_s))
            if kkt is not None:
                return self._accept(prob, kkt, iterations + kkt.iterations)
            phi = _shear_angles(x, phi, prob.force_scale)
        relaxation_infeasible = status == "infeasible"

        # 4. Best effort with the wrench softened, and the constraint that blocks it.
        self._warm = None
        soft = self._soft
        soft.load(prob)
        soft.set_pyramids(phi, self._inner)
        x_soft, y_soft, status_soft, iters = soft.solve()
        iterations += iters
        hint = None
        if x_soft is not None and y_soft is not None and status_soft in ("optimal", "inaccurate"):
            hint = diagnose(prob, params, x_soft[0::3], *soft.duals(y_soft, self._inner.c))
            self._remember_directions(prob, x_soft)
        else:
            x_soft = None
        reported = "infeasible" if relaxation_infeasible or status in ("optimal", "inaccurate") else status
        return finalize(params, prob, x_soft, reported, iterations, hint)

    # --- internals ---------------------------------------------------------------------------------

    def _polish(self, x0_s: FloatArray, active: ActiveSet) -> KKTPoint | None:
        mu_eff = self._params.mu_eff
        if mu_eff <= 0.0:
            return None  # the pyramid is exact (f_s = 0); nothing to polish
        qp = self._hard
        return solve_kkt(qp.M_s, qp.w_s, self._p, mu_eff, qp.lo_s, qp.hi_s, x0_s, active)

    def _accept(self, prob: Problem, kkt: KKTPoint, iterations: int) -> AllocationResult:
        x = kkt.x * prob.force_scale
        result = finalize(self._params, prob, x, "optimal", iterations)
        if result.feasible:
            self._warm = _Warm(result.forces_W.copy(), kkt.active)
            self._hard.warm_start(kkt.x)
        else:
            self._warm = None
        self._remember_directions(prob, x)
        return result

    def _warm_angles(self, prob: Problem) -> FloatArray:
        """Previous shear directions as angles in the current tangent bases (0 where unknown)."""
        phi = np.zeros(prob.frames.shape[0])
        if self._shear_dir_W is None:
            return phi
        d = self._shear_dir_W
        c1 = np.einsum("ni,ni->n", d, prob.frames[:, :, 1])
        c2 = np.einsum("ni,ni->n", d, prob.frames[:, :, 2])
        known = np.isfinite(c1) & (np.hypot(c1, c2) > 1e-3)
        phi[known] = np.arctan2(c2[known], c1[known])
        return phi

    def _remember_directions(self, prob: Problem, x: FloatArray) -> None:
        X = x.reshape(-1, 3)
        shear = np.hypot(X[:, 1], X[:, 2])
        has_shear = shear > 1e-9 * prob.force_scale
        d_W = X[:, 1:2] * prob.frames[:, :, 1] + X[:, 2:3] * prob.frames[:, :, 2]
        d_W = d_W / np.maximum(shear, 1e-300)[:, None]
        if self._shear_dir_W is None:
            self._shear_dir_W = np.full_like(d_W, np.nan)
        self._shear_dir_W[has_shear] = d_W[has_shear]


class _PyramidQP:
    """One OSQP instance with the fixed sparsity of an N-contact, k-facet problem.

    Variables (scaled): per contact ``[f_n, f_s1, f_s2]`` then, for the soft variant, the six wrench
    errors ``e``. Rows: 6 wrench rows (``M_s x − e = w_s``), N normal-bound rows, k pyramid rows per
    contact (``cos(φ+m_j) f_s1 + sin(φ+m_j) f_s2 − μ_eff c_j f_n ≤ 0``).
    """

    def __init__(self, params: Params, k: int, settings: PyramidSettings, soft: bool) -> None:
        n = params.n_contacts
        self._params = params
        self._n = n
        self._k = k
        self._soft = soft
        nx = 3 * n
        ne = 6 if soft else 0
        self._nx = nx
        self._m = 6 + n + k * n

        # Column-major value layout per contact: fn column [6 wrench, 1 bound, k pyramid],
        # fs1 column [6 wrench, k pyramid], fs2 column [6 wrench, k pyramid]; then e columns [1 each].
        per_contact = 19 + 3 * k
        self._per_contact = per_contact
        indptr = [0]
        indices: list[int] = []
        for i in range(n):
            pyr_rows = list(range(6 + n + k * i, 6 + n + k * (i + 1)))
            for col in range(3):
                rows = list(range(6)) + ([6 + i] if col == 0 else []) + pyr_rows
                indices.extend(rows)
                indptr.append(len(indices))
        for j in range(ne):
            indices.append(j)
            indptr.append(len(indices))
        self._Ax = np.ones(len(indices))
        self._Ax_blocks = self._Ax[: n * per_contact].reshape(n, per_contact)
        if soft:
            self._Ax[n * per_contact :] = -1.0
        self._Ax_blocks[:, 6] = 1.0
        A = sp.csc_matrix(
            (self._Ax.copy(), np.asarray(indices), np.asarray(indptr)), shape=(self._m, nx + ne)
        )

        weights = np.tile([params.alpha_n, params.alpha_s, params.alpha_s], n)
        self._p_diag = np.concatenate([2.0 * weights / np.max(weights), np.full(ne, settings.soft_wrench_weight)])
        P = sp.diags(self._p_diag, format="csc")
        self._l = np.concatenate([np.zeros(6), np.zeros(n), np.full(k * n, -np.inf)])
        self._u = np.concatenate([np.zeros(6), np.full(n, np.inf), np.zeros(k * n)])
        self._solver = osqp.OSQP()
        self._solver.setup(
            P,
            np.zeros(nx + ne),
            A,
            self._l.copy(),
            np.minimum(self._u, 1e30),
            verbose=False,
            polishing=True,
            warm_starting=True,
            eps_abs=settings.eps_abs,
            eps_rel=settings.eps_rel,
            max_iter=settings.max_iter,
            rho=settings.rho,
            check_termination=settings.check_termination,
        )
        self._force_scale = 1.0
        self._c_fn = np.ones(k)
        self._M_s = np.zeros((6, nx))
        self._w_s = np.zeros(6)

    @property
    def M_s(self) -> FloatArray:
        return self._M_s

    @property
    def w_s(self) -> FloatArray:
        return self._w_s

    @property
    def lo_s(self) -> FloatArray:
        return self._l[6 : 6 + self._n]

    @property
    def hi_s(self) -> FloatArray:
        return self._u[6 : 6 + self._n]

    def reset(self) -> None:
        self._solver.warm_start(x=np.zeros(self._p_diag.size), y=np.zeros(self._m))

    def warm_start(self, x_s: FloatArray) -> None:
        """Seed OSQP's primal iterate (scaled forces), e.g. with an exact solution it did not compute."""
        self._solver.warm_start(x=x_s)

    def active_set(self, x_s: FloatArray) -> ActiveSet:
        """Guess the exact problem's active set from a pyramid solution (scaled)."""
        n = self._n
        X = x_s.reshape(n, 3)
        lo, hi = self.lo_s, self.hi_s
        fn = X[:, 0]
        apex = (lo <= 0.0) & (fn <= _ACTIVE_TOL)
        z = self._facet_values(X)
        cone = ~apex & (np.max(z, axis=1) >= -_ACTIVE_TOL)
        lower = ~apex & (fn - lo <= _ACTIVE_TOL)
        upper = ~apex & ~lower & (hi - fn <= _ACTIVE_TOL)
        return ActiveSet(cone, lower, upper, apex)

    def _facet_values(self, X: FloatArray) -> FloatArray:
        k = self._k
        blocks = self._Ax_blocks
        return (
            blocks[:, 7 : 7 + k] * X[:, 0:1]
            + blocks[:, 13 + k : 13 + 2 * k] * X[:, 1:2]
            + blocks[:, 19 + 2 * k : 19 + 3 * k] * X[:, 2:3]
        )

    def load(self, prob: Problem) -> None:
        """Write this tick's wrench map, wrench and normal bounds (pyramids follow in set_pyramids)."""
        n = self._n
        k = self._k
        M_s = prob.M_scaled
        blocks = self._Ax_blocks
        blocks[:, 0:6] = M_s[:, 0::3].T
        blocks[:, 7 + k : 13 + k] = M_s[:, 1::3].T
        blocks[:, 13 + 2 * k : 19 + 2 * k] = M_s[:, 2::3].T
        w_s = prob.wrench_scaled
        fs = prob.force_scale
        self._M_s = M_s
        self._w_s = w_s
        self._force_scale = fs
        self._l[0:6] = w_s
        self._u[0:6] = w_s
        self._l[6 : 6 + n] = self._params.fn_min / fs
        self._u[6 : 6 + n] = np.inf if prob.fn_max is None else prob.fn_max / fs

    def set_pyramids(self, phi: FloatArray, template: _Template) -> None:
        """Orient contact i's polygon at angle ``phi[i]`` in its tangent plane and push to OSQP."""
        k = self._k
        blocks = self._Ax_blocks
        angles = phi[:, None] + template.m[None, :]
        blocks[:, 7 : 7 + k] = -self._params.mu_eff * template.c
        blocks[:, 13 + k : 13 + 2 * k] = np.cos(angles)
        blocks[:, 19 + 2 * k : 19 + 3 * k] = np.sin(angles)
        self._c_fn = template.c
        self._solver.update(Ax=self._Ax, l=self._l, u=self._u)

    def solve(self) -> tuple[FloatArray | None, FloatArray | None, str, int]:
        result = self._solver.solve(raise_error=False)
        info = result.info
        status = _status(int(info.status_val))
        x = result.x
        if x is None or not np.all(np.isfinite(x[: self._nx])):
            return None, None, "numerical_error" if status == "optimal" else status, int(info.iter)
        x_s = np.array(x[: self._nx])
        if not self._soft and status in ("optimal", "inaccurate"):
            x_s = self._repair(x_s)
        return x_s * self._force_scale, np.array(result.y), status, int(info.iter)

    def _repair(self, x_s: FloatArray) -> FloatArray:
        """Make a near-solution exact: a minimum-norm step that meets the wrench and puts every nearly
        tight facet and bound exactly on its limit (OSQP's own polish fails on degenerate vertices)."""
        n, k = self._n, self._k
        blocks = self._Ax_blocks
        X = x_s.reshape(n, 3)
        fn_coef = blocks[:, 7 : 7 + k]
        cos_ = blocks[:, 13 + k : 13 + 2 * k]
        sin_ = blocks[:, 19 + 2 * k : 19 + 3 * k]
        z = fn_coef * X[:, 0:1] + cos_ * X[:, 1:2] + sin_ * X[:, 2:3]
        eq_err = self._M_s @ x_s - self._w_s
        lo = self._l[6 : 6 + n]
        hi = self._u[6 : 6 + n]
        fn = X[:, 0]
        if (
            float(np.max(z)) <= _EXACT_TOL
            and float(np.max(np.abs(eq_err))) <= _EXACT_TOL
            and np.all(fn >= lo - _EXACT_TOL)
            and np.all(fn <= hi + _EXACT_TOL)
        ):
            return x_s
        tight_i, tight_j = np.nonzero(z > -_TIGHT_TOL)
        at_lo = np.flatnonzero(fn - lo < _TIGHT_TOL)
        at_hi = np.flatnonzero((hi - fn < _TIGHT_TOL) & np.isfinite(hi))
        n_rows = 6 + tight_i.size + at_lo.size + at_hi.size
        C = np.zeros((n_rows, 3 * n))
        d = np.empty(n_rows)
        C[0:6] = self._M_s
        d[0:6] = -eq_err
        rows = 6 + np.arange(tight_i.size)
        C[rows, 3 * tight_i] = fn_coef[tight_i, tight_j]
        C[rows, 3 * tight_i + 1] = cos_[tight_i, tight_j]
        C[rows, 3 * tight_i + 2] = sin_[tight_i, tight_j]
        d[rows] = -z[tight_i, tight_j]
        r0 = 6 + tight_i.size
        C[r0 + np.arange(at_lo.size), 3 * at_lo] = 1.0
        d[r0 : r0 + at_lo.size] = lo[at_lo] - fn[at_lo]
        r1 = r0 + at_lo.size
        C[r1 + np.arange(at_hi.size), 3 * at_hi] = 1.0
        d[r1:] = hi[at_hi] - fn[at_hi]
        step, *_ = np.linalg.lstsq(C, d, rcond=None)
        candidate = x_s + step
        Xc = candidate.reshape(n, 3)
        zc = fn_coef * Xc[:, 0:1] + cos_ * Xc[:, 1:2] + sin_ * Xc[:, 2:3]
        ok = (
            float(np.max(zc)) <= _EXACT_TOL
            and float(np.max(np.abs(self._M_s @ candidate - self._w_s))) <= _EXACT_TOL
            and np.all(Xc[:, 0] >= lo - _EXACT_TOL)
            and np.all(Xc[:, 0] <= hi + _EXACT_TOL)
        )
        return candidate if ok else x_s

    def duals(self, y: FloatArray, c_fn: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(cone, upper, lower) sensitivities for :func:`diagnose`."""
        n = self._n
        bound = y[6 : 6 + n]
        pyr = np.maximum(y[6 + n :].reshape(n, self._k), 0.0)
        return pyr @ c_fn, np.maximum(bound, 0.0), np.maximum(-bound, 0.0)


# --- private helpers -------------------------------------------------------------------------------


def _shear_angles(x: FloatArray, fallback: FloatArray, force_scale: float) -> FloatArray:
    """Shear direction of each contact in its tangent basis; ``fallback`` where there is no shear."""
    X = x.reshape(-1, 3)
    shear = np.hypot(X[:, 1], X[:, 2])
    return np.where(shear > 1e-9 * force_scale, np.arctan2(X[:, 2], X[:, 1]), fallback)


def _status(status_val: int) -> str:
    """OSQP status value (``osqp_status_type``) to our short status."""
    if status_val == 1:
        return "optimal"
    if status_val == 2:
        return "inaccurate"
    if status_val in (3, 4):
        return "infeasible"  # primal infeasible (inaccurate or not)
    if status_val in (7, 8):
        return "max_iter"  # iteration or time limit
    return "numerical_error"
