"""Production allocator: OSQP on inscribed friction pyramids, made exact by a KKT polish.

Each friction cone ``‖f_s‖ ≤ μ_eff f_n`` is replaced by an inscribed k-facet pyramid: a regular polygon
with its vertices on the circle of radius ``μ_eff f_n`` in the tangent plane, so no QP solution can
slip. Each contact's pyramid is rotated so that a vertex lies on that contact's last shear direction.
A fixed inscribed pyramid still loses up to ``1 − cos(π/k)`` of the friction elsewhere (7.6 % for
k = 8): it over-squeezes and reports false infeasibility near the cone boundary. Refining the polygon
itself (denser facets round the shear) makes nearly parallel facets, on which OSQP's ADMM needs
thousands of iterations; so the QP is used for what it does well, finding the active constraints, and
the answer is then made exact:

0. *Fast path* (:mod:`qmhil.allocation._dual`): Newton's method on the 6-dimensional dual, started
   from the previous tick's wrench multipliers. Each contact's primal response is a closed-form
   projection onto its exact (truncated) cone, so every iterate is feasible; each Newton step is the KKT
   solve for the active set the multipliers imply. It is accepted only when the wrench is met and the
   duality gap certifies optimality; in the benchmark's slowly varying sequences it answers every tick
   (``last_path`` / ``path_counts`` tell). The whole tick (frames, scaling, Newton, certificate, result
   fields) is one numba-compiled function, loaded when the allocator is built. Otherwise the steps below
   run.
1. *Polish* (:mod:`qmhil.allocation._exact`): with that active set (contacts on their cone, normal
   forces at a bound, unloaded contacts), Newton's method on the KKT system with the cone built into
   the parametrisation gives the exact SOCP optimum; every KKT condition of the full problem is then
   checked, so an accepted point is the exact optimum and cannot slip.
2. *Warm start*: tick to tick the active set rarely changes, so the previous tick's forces, active set,
   multipliers and KKT factorisation go straight into the polish (chord steps); the QP is solved
   (warm-started, pyramids re-aligned with the last shear) only when the checks fail.
3. *SQP*: when the polish of a QP answer fails, OSQP solves SQP steps (the circumscribed pyramid,
   whose facet at the current shear is the cone's tangent plane, with the cone's curvature added to
   the objective) and each answer is polished again.
4. *Fallbacks*: if the inscribed QP is infeasible, the circumscribed pyramid (a relaxation) decides:
   infeasible there means infeasible; otherwise its answer seeds the polish. Without an exact answer,
   the inscribed QP on the best shear directions found is returned (feasible, status
   ``"approximate"``). When everything fails, a QP with the wrench equality softened gives the
   best-effort forces and the most sensitive constraint is named.

The OSQP problem is set up once per team size with a fixed sparsity pattern (the wrench rows are stored
dense, explicit zeros included); each QP solve only rewrites values, assembled by a few vectorised
assignments into preallocated arrays, and pushed with one ``update`` call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from qmhil.allocation._common import (
    FloatArray,
    Inputs,
    Params,
    Problem,
    check_inputs,
    check_params,
    diagnose,
    finalize,
    prepare_checked,
)
from qmhil.allocation._dual import ACCEPTED, NEEDS_FINALIZE, active_set, fast_solve, kernel_array, load_kernel
from qmhil.allocation._exact import ActiveSet, KKTPoint, solve_kkt
from qmhil.allocation.result import AllocationResult

__all__ = ["PyramidAllocator", "PyramidSettings"]

_TWO_PI = 2.0 * np.pi
# Scaled-unit tolerances of the exact repair step: constraints within _TIGHT_TOL of their limit are put
# on it; the result must then hold to _EXACT_TOL.
_TIGHT_TOL = 1e-5
_EXACT_TOL = 1e-11
# Relative tolerance of the active-set guess from a QP solution (see _PyramidQP.active_set).
_ACTIVE_TOL = 1e-4
# QP outcomes whose iterate is worth polishing (the polish checks optimality itself).
_SEED_STATUSES = ("optimal", "inaccurate", "max_iter")


@dataclass(frozen=True)
class PyramidSettings:
    """Tuning of :class:`PyramidAllocator` (defaults are what the tests and benchmark use)."""

    fast_path: bool = True
    """First try Newton on the dual from the previous tick's multipliers (:mod:`qmhil.allocation._dual`);
    its answer is exact and certified, and when it does not converge the full path below runs."""
    fast_max_iter: int = 6
    """Newton steps of the fast path when warm-started (the previous tick's multipliers)."""
    fast_cold_max_iter: int = 20
    """Newton steps of the fast path without a warm start (the first tick, one-shot solves)."""
    reuse_active_set: bool = True
    """Try the previous tick's active set in the exact polish before solving the QP."""
    max_refinements: int = 4
    """Inscribed-QP re-solves on the best shear directions found when polish and SQP fail (each keeps the
    last answer feasible, so the objective only improves)."""
    max_sqp: int = 4
    """SQP steps (one QP each) when the polish of a QP solution fails."""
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
    active: ActiveSet  # of the last exact solution
    lam: FloatArray  # (6,) its wrench multipliers (scaled)
    factor: object  # its KKT factorisation (opaque, see solve_kkt)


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
        self._p_n = float(self._p[0])  # the normal and shear weights of the scaled objective
        self._p_s = float(self._p[1])
        self._last_forces_W: FloatArray | None = None  # (N, 3) last answer, N
        self._warm: _Warm | None = None
        self._warm_dual: NDArray[np.bool_] | None = None  # the fast path's active flags if it gave the last answer
        self._lam_W: FloatArray | None = None  # last wrench multipliers, unscaled (see _lam_scaled)
        self._layouts: dict[bytes, Any] = {}  # index maps of the polish, by contact states
        self._no_limit = np.full(self._params.n_contacts, np.inf)  # fn_max for the fast path when None
        self._no_lam = np.zeros(6)
        if self._settings.fast_path:
            load_kernel()  # compiled code from the disk cache, so the first tick does not wait for it
        self._last_path = "none"
        self._path_counts = {"fast": 0, "full": 0}

    @property
    def n_contacts(self) -> int:
        return self._params.n_contacts

    @property
    def params(self) -> Params:
        return self._params

    @property
    def pyramid_facets(self) -> int:
        return self._k

    @property
    def last_path(self) -> str:
        """Which path answered the last :meth:`solve`: ``"fast"`` (dual Newton, see
        :mod:`qmhil.allocation._dual`), ``"full"`` (polish / OSQP / fallbacks) or ``"none"`` (the input
        was rejected before solving: invalid data, zero wrench, contradictory bounds)."""
        return self._last_path

    @property
    def path_counts(self) -> dict[str, int]:
        """How many solves each path answered since construction (``"fast"``, ``"full"``)."""
        return dict(self._path_counts)

    def reset(self) -> None:
        """Forget the warm start (forces, active set, multipliers, shear directions, OSQP's iterate)."""
        self._last_forces_W = None
        self._warm = None
        self._warm_dual = None
        self._lam_W = None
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
        inputs = check_inputs(params, wrench_W, contact_points_W, normals_W, com_W, fn_max)
        # 0. Fast path: Newton on the dual from the previous tick's multipliers (its active set).
        if self._settings.fast_path:
            fast = self._solve_dual(inputs)
            if fast is not None:
                self._last_path = "fast"
                self._path_counts["fast"] += 1
                return fast
        prob = prepare_checked(params, inputs)
        self._last_path = "none"
        if not prob.valid:
            return finalize(params, prob, None, "invalid_input", 0)
        if prob.fn_max is not None and np.any(prob.fn_max < params.fn_min):
            i = int(np.argmax(prob.fn_max < params.fn_min))
            return finalize(params, prob, None, "infeasible", 0, f"normal_force_max[{i}]")
        if not prob.wrench.any() and params.fn_min == 0.0:
            return finalize(params, prob, np.zeros(3 * params.n_contacts), "optimal", 0)
        iterations = 0
        self._last_path = "full"
        self._path_counts["full"] += 1
        last_local = self._last_local(prob)

        # 1. The previous tick's active set, straight into the exact polish.
        warm = self._warm_start_state(prob)
        if self._settings.reuse_active_set and warm is not None and last_local is not None:
            kkt = self._polish(prob, last_local, warm.active, warm.lam, warm.factor)
            if kkt is not None:
                return self._accept(prob, kkt, kkt.iterations)

        # 2. Inscribed pyramids with a vertex on the last shear; if infeasible, the circumscribed
        #    relaxation (facets tangent at the same directions) decides and seeds the polish.
        qp = self._hard
        qp.load(prob)
        if last_local is not None:
            qp.warm_start(last_local)
        phi = self._warm_angles(last_local, params.n_contacts)
        qp.set_curvature(None)
        qp.set_pyramids(phi, self._inner)
        x, y, status, iters = qp.solve()
        iterations += iters
        safe_x: FloatArray | None = None
        relaxation_infeasible = False
        if x is not None and status in ("optimal", "inaccurate"):
            safe_x = x  # inside the inscribed pyramids: cannot slip
        elif status != "max_iter":
            qp.set_pyramids(phi, self._outer)
            x, y, status, iters = qp.solve()
            iterations += iters
            relaxation_infeasible = status == "infeasible"

        # 3. Polish the QP's answer, directly or after SQP steps.
        if x is not None and y is not None and status in _SEED_STATUSES:
            kkt, iters, phi = self._polish_or_sqp(prob, x, y, phi)
            iterations += iters
            if kkt is not None:
                return self._accept(prob, kkt, iterations)
            # 4. No exact answer: inscribed pyramids on the best shear directions found, kept if better.
            for _ in range(self._settings.max_refinements):
                qp.set_pyramids(phi, self._inner)
                x, y, status, iters = qp.solve()
                iterations += iters
                if x is None or status not in ("optimal", "inaccurate"):
                    break
                previous = math.inf if safe_x is None else _objective(self._p, safe_x)
                current = _objective(self._p, x)
                if current < previous:
                    safe_x = x
                if previous - current <= 1e-4 * current:
                    break  # the re-aligned pyramids no longer help
                phi = _shear_angles(x, phi, prob.force_scale)
            if safe_x is not None:
                result = finalize(params, prob, safe_x, "approximate", iterations)
                self._remember(result.forces_W)
                return result

        # 5. Best effort with the wrench softened, and the constraint that blocks it.
        soft = self._soft
        soft.load(prob)
        soft.set_pyramids(phi, self._inner)
        x_soft, y_soft, status_soft, iters = soft.solve()
        iterations += iters
        hint = None
        if x_soft is not None and y_soft is not None and status_soft in ("optimal", "inaccurate"):
            if not relaxation_infeasible:
                # Near the feasibility boundary the best-effort point is the best seed for the polish.
                x_s = x_soft / prob.force_scale
                kkt = self._polish(prob, x_s, soft.active_set(x_s))
                if kkt is not None:
                    return self._accept(prob, kkt, iterations + kkt.iterations)
            hint = diagnose(prob, params, x_soft[0::3], *soft.duals(y_soft, self._inner.c))
        else:
            x_soft = None
        reported = "infeasible" if relaxation_infeasible or status in ("optimal", "inaccurate") else status
        result = finalize(params, prob, x_soft, reported, iterations, hint)
        self._remember(result.forces_W if x_soft is not None else None)
        return result

    # --- internals ---------------------------------------------------------------------------------

    def _solve_dual(self, inputs: Inputs) -> AllocationResult | None:
        """The fast path (:func:`qmhil.allocation._dual.fast_solve`); None when the full path must answer."""
        params = self._params
        settings = self._settings
        w, p, nrm, c, fmax = inputs
        lam = self._lam_W
        code, iterations, residual, objective, forces, f_n, f_s, margin, lam_out, flags, x_local = fast_solve(
            kernel_array(w),
            kernel_array(p),
            kernel_array(nrm),
            kernel_array(c),
            self._no_limit if fmax is None else kernel_array(fmax),
            self._no_lam if lam is None else lam,
            lam is not None,
            params.mu,
            params.mu_eff,
            params.alpha_n,
            params.alpha_s,
            self._p_n,
            self._p_s,
            params.fn_min,
            settings.fast_max_iter,
            settings.fast_cold_max_iter,
        )
        if code == ACCEPTED:
            result = AllocationResult(
                forces_W=forces,
                f_n=f_n,
                f_s=f_s,
                feasible=True,
                residual=residual,
                objective=objective,
                status="optimal",
                violated=None,
                friction_margin=margin,
                iterations=iterations,
            )
        elif code == NEEDS_FINALIZE:  # converged, but the unscaled wrench check wants the repair step
            result = finalize(params, prepare_checked(params, inputs), x_local, "optimal", iterations)
            if not result.feasible:
                return None
        else:
            return None
        self._last_forces_W = result.forces_W
        self._warm = None
        self._warm_dual = flags
        self._lam_W = lam_out
        return result

    def _warm_start_state(self, prob: Problem) -> _Warm | None:
        """The polish's warm start; built from the fast path's answer when that gave the last one."""
        if self._warm is None and self._warm_dual is not None and self._lam_W is not None:
            lam = self._lam_scaled(prob)
            assert lam is not None
            self._warm = _Warm(active_set(self._warm_dual, prob.lo_scaled), lam, None)
        self._warm_dual = None
        return self._warm

    def _remember_lam(self, prob: Problem, lam_s: FloatArray) -> None:
        """Keep wrench multipliers in units that do not depend on the tick's scaling.

        With forces scaled by F and torque rows by 1/L, ``P x = Mᵀ (S λ_s F)`` (S = diag(1, 1, 1, 1/L,
        1/L, 1/L)), so ``S λ_s F`` is what carries over between ticks."""
        lam = lam_s * prob.force_scale
        lam[3:6] *= 1.0 / prob.length_scale
        self._lam_W = lam

    def _lam_scaled(self, prob: Problem) -> FloatArray | None:
        if self._lam_W is None:
            return None
        lam = self._lam_W * (1.0 / prob.force_scale)
        lam[3:6] *= prob.length_scale
        return lam

    def _polish_or_sqp(
        self, prob: Problem, x: FloatArray, y: FloatArray, phi: FloatArray
    ) -> tuple[KKTPoint | None, int, FloatArray]:
        """Polish a QP solution; if that fails, SQP steps (OSQP with the cone linearised at the current
        shear and its curvature in the objective), polishing after each.

        Returns (exact point or None, iterations, the last shear angles)."""
        qp = self._hard
        x_s = x / prob.force_scale
        phi = _shear_angles(x_s, phi, 1.0)
        kkt = self._polish(prob, x_s, qp.active_set(x_s))
        if kkt is not None:
            return kkt, kkt.iterations, phi
        iterations = 0
        nu = qp.cone_multipliers(y)
        for _ in range(self._settings.max_sqp):
            X = x_s.reshape(-1, 3)
            shear = np.hypot(X[:, 1], X[:, 2])
            has_shear = shear > 1e-9
            phi = np.where(has_shear, np.arctan2(X[:, 2], X[:, 1]), phi)
            u1, u2 = np.cos(phi), np.sin(phi)
            weight = np.where(has_shear & (nu > 0.0), nu / np.maximum(shear, 1e-300), 0.0)
            curvature = weight[:, None] * np.stack([1.0 - u1 * u1, -u1 * u2, 1.0 - u2 * u2], axis=1)
            qp.set_curvature(curvature, x_s)
            qp.set_pyramids(phi, self._outer)
            x_new, y_new, status, iters = qp.solve()
            iterations += iters
            if x_new is None or y_new is None or status not in _SEED_STATUSES:
                break
            x_s = x_new / prob.force_scale
            nu = qp.cone_multipliers(y_new)
            kkt = self._polish(prob, x_s, qp.active_set(x_s))
            if kkt is not None:
                qp.set_curvature(None)
                return kkt, iterations + kkt.iterations, phi
        qp.set_curvature(None)
        return None, iterations, _shear_angles(x_s, phi, 1.0)

    def _polish(
        self,
        prob: Problem,
        x0_s: FloatArray,
        active: ActiveSet,
        lam0: FloatArray | None = None,
        factor0: object = None,
    ) -> KKTPoint | None:
        mu_eff = self._params.mu_eff
        if mu_eff <= 0.0:
            return None  # the pyramid is exact (f_s = 0); nothing to polish
        return solve_kkt(
            prob.M_scaled,
            prob.wrench_scaled,
            self._p,
            mu_eff,
            prob.lo_scaled,
            prob.hi_scaled,
            x0_s,
            active,
            lam0=lam0,
            factor0=factor0,
            layouts=self._layouts,
        )

    def _accept(self, prob: Problem, kkt: KKTPoint, iterations: int) -> AllocationResult:
        result = finalize(self._params, prob, kkt.x * prob.force_scale, "optimal", iterations)
        self._last_forces_W = result.forces_W
        self._warm = _Warm(kkt.active, kkt.lam, kkt.factor) if result.feasible else None
        self._warm_dual = None
        if result.feasible:
            self._remember_lam(prob, kkt.lam)
        else:
            self._lam_W = None
        return result

    def _last_local(self, prob: Problem) -> FloatArray | None:
        """The last answer's world forces in this tick's contact frames, scaled (None at first)."""
        if self._last_forces_W is None:
            return None
        local = np.matmul(self._last_forces_W[:, None, :], prob.frames)[:, 0, :]
        return local.reshape(-1) * (1.0 / prob.force_scale)

    @staticmethod
    def _warm_angles(last_local: FloatArray | None, n: int) -> FloatArray:
        """Shear directions of the last answer as angles in this tick's tangent bases (0 where none)."""
        if last_local is None:
            return np.zeros(n)
        X = last_local.reshape(n, 3)
        return _shear_angles(X, np.zeros(n), 1e-6 * max(float(np.abs(X).max()), 1e-300))

    def _remember(self, forces_W: FloatArray | None) -> None:
        """Keep an answer that is not an exact optimum for the pyramid orientation only."""
        self._warm = None
        self._warm_dual = None
        self._lam_W = None
        if forces_W is not None:
            self._last_forces_W = forces_W


class _PyramidQP:
    """One OSQP instance with the fixed sparsity of an N-contact, k-facet problem.

    Variables (scaled): per contact ``[f_n, f_s1, f_s2]`` then, for the soft variant, the six wrench
    errors ``e``. Rows: 6 wrench rows (``M_s x − e = w_s``), N normal-bound rows, k pyramid rows per
    contact (``cos(φ+m_j) f_s1 + sin(φ+m_j) f_s2 − μ_eff c_j f_n ≤ 0``). The objective is
    ``½ xᵀ (diag(p) + C) x + qᵀ x``, where the 2×2 shear blocks C and q carry the cone curvature in SQP
    steps and are zero otherwise. The setters only write values; :meth:`solve` pushes them to OSQP in
    one ``update`` call.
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

        # A, column-major value layout per contact: fn column [6 wrench, 1 bound, k pyramid],
        # fs1 column [6 wrench, k pyramid], fs2 column [6 wrench, k pyramid]; then e columns [1 each].
        per_contact = 19 + 3 * k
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
        A = sp.csc_matrix((self._Ax.copy(), np.asarray(indices), np.asarray(indptr)), shape=(self._m, nx + ne))

        # P, upper triangle, per contact: (fn, fn), (fs1, fs1), (fs1, fs2), (fs2, fs2); then e diagonal.
        weights = np.tile([params.alpha_n, params.alpha_s, params.alpha_s], n)
        self._p_diag = np.concatenate([2.0 * weights / np.max(weights), np.full(ne, settings.soft_wrench_weight)])
        p_indices: list[int] = []
        p_indptr = [0]
        for i in range(n):
            for rows in ([3 * i], [3 * i + 1], [3 * i + 1, 3 * i + 2]):
                p_indices.extend(rows)
                p_indptr.append(len(p_indices))
        for j in range(ne):
            p_indices.append(nx + j)
            p_indptr.append(len(p_indices))
        self._Px_base = np.empty(len(p_indices))
        base_blocks = self._Px_base[: 4 * n].reshape(n, 4)
        base_blocks[:, 0] = self._p_diag[0:nx:3]
        base_blocks[:, 1] = self._p_diag[1:nx:3]
        base_blocks[:, 2] = 0.0
        base_blocks[:, 3] = self._p_diag[2:nx:3]
        self._Px_base[4 * n :] = self._p_diag[nx:]
        self._Px = self._Px_base.copy()
        placeholder = self._Px_base.copy()
        placeholder[2 : 4 * n : 4] = 1e-3  # the off-diagonal entries must exist in the pattern
        P = sp.csc_matrix((placeholder, np.asarray(p_indices), np.asarray(p_indptr)), shape=(nx + ne, nx + ne))
        self._q = np.zeros(nx + ne)
        self._p_curved = False  # P, q currently hold SQP curvature
        self._p_dirty = True  # P, q differ from what OSQP holds
        self._c_now = np.ones(k)

        self._l = np.concatenate([np.zeros(6), np.zeros(n), np.full(k * n, -np.inf)])
        self._u = np.concatenate([np.zeros(6), np.full(n, np.inf), np.zeros(k * n)])
        self._solver = osqp.OSQP()
        self._solver.setup(
            P,
            self._q.copy(),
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
        """Guess the exact problem's active set from a pyramid solution (scaled).

        Tolerances are relative to the loads, since a QP stopped early (or a badly conditioned one with
        large internal forces) is only accurate relative to its own size.
        """
        X = x_s.reshape(self._n, 3)
        lo, hi = self.lo_s, self.hi_s
        fn = X[:, 0]
        size = max(float(np.max(np.abs(fn))), 1e-12)
        apex = (lo <= 0.0) & (fn <= _ACTIVE_TOL * size)
        z = self._facet_values(X)
        cone = ~apex & (np.max(z, axis=1) >= -_ACTIVE_TOL * self._params.mu_eff * np.abs(fn))
        band = _ACTIVE_TOL * np.maximum(np.abs(fn), 1e-12)
        lower = ~apex & (fn - lo <= band)
        upper = ~apex & ~lower & (hi - fn <= band)
        return ActiveSet(cone, lower, upper, apex)

    def cone_multipliers(self, y: FloatArray) -> FloatArray:
        """Per-contact estimate of the exact cone's multiplier from the facet duals (N,)."""
        facets = np.maximum(y[6 + self._n :].reshape(self._n, self._k), 0.0)
        return facets @ self._c_now

    def _facet_values(self, X: FloatArray) -> FloatArray:
        k = self._k
        blocks = self._Ax_blocks
        return (
            blocks[:, 7 : 7 + k] * X[:, 0:1]
            + blocks[:, 13 + k : 13 + 2 * k] * X[:, 1:2]
            + blocks[:, 19 + 2 * k : 19 + 3 * k] * X[:, 2:3]
        )

    def load(self, prob: Problem) -> None:
        """Write this tick's wrench map, wrench and normal bounds."""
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
        """Orient contact i's polygon at angle ``phi[i]`` in its tangent plane."""
        k = self._k
        blocks = self._Ax_blocks
        angles = phi[:, None] + template.m[None, :]
        blocks[:, 7 : 7 + k] = -self._params.mu_eff * template.c
        blocks[:, 13 + k : 13 + 2 * k] = np.cos(angles)
        blocks[:, 19 + 2 * k : 19 + 3 * k] = np.sin(angles)
        self._c_now = template.c

    def set_curvature(self, curvature: FloatArray | None, x_s: FloatArray | None = None) -> None:
        """SQP objective around ``x_s``: add ``curvature`` (N, 3) = per-contact shear block entries
        ``[c11, c12, c22]`` to P and ``q = −C x_s``; None restores the plain objective."""
        if curvature is None:
            if self._p_curved:
                self._Px[:] = self._Px_base
                self._q[:] = 0.0
                self._p_curved = False
                self._p_dirty = True
            return
        assert x_s is not None
        n = self._n
        blocks = self._Px[: 4 * n].reshape(n, 4)
        base = self._Px_base[: 4 * n].reshape(n, 4)
        blocks[:, 1] = base[:, 1] + curvature[:, 0]
        blocks[:, 2] = curvature[:, 1]
        blocks[:, 3] = base[:, 3] + curvature[:, 2]
        X = x_s.reshape(n, 3)
        q = self._q[: self._nx].reshape(n, 3)
        q[:, 0] = 0.0
        q[:, 1] = -(curvature[:, 0] * X[:, 1] + curvature[:, 1] * X[:, 2])
        q[:, 2] = -(curvature[:, 1] * X[:, 1] + curvature[:, 2] * X[:, 2])
        self._p_curved = True
        self._p_dirty = True

    def solve(self) -> tuple[FloatArray | None, FloatArray | None, str, int]:
        """Push the values to OSQP and solve; local forces in newtons, duals, status, iterations."""
        if self._p_dirty:
            self._solver.update(Px=self._Px, q=self._q, Ax=self._Ax, l=self._l, u=self._u)
            self._p_dirty = False
        else:
            self._solver.update(Ax=self._Ax, l=self._l, u=self._u)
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


def _objective(p: FloatArray, x: FloatArray) -> float:
    return 0.5 * float(np.sum(p * x * x))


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
