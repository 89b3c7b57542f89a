"""The exact friction-cone programs of ``qmhil check`` (Clarabel), built once per grasp geometry.

Unknowns are the local contact forces x = [f_n, f_s1, f_s2] per contact (the allocators' convention,
:func:`qmhil.allocation.grasp.local_wrench_matrix`), in units of ``force_scale``; the wrench equality M x = w,
the second-order cones ‖f_s,i‖ ≤ μ f_n,i exactly, and lo ≤ f_n,i (≤ hi). Three programs:

* :meth:`ConePrograms.squeeze` — the least squeeze: min s subject to the above and f_n,i ≤ s c_i. With c_i the
  vehicles' stability bounds, s ≤ 1 is exactly "a distribution exists inside every interval
  [lo, c_i]", and s·c_i is the lower end of each interval that friction (and the floor lo) leave open. For
  equal c_i, s·c is the least possible largest normal force.
* :meth:`ConePrograms.allocate` — the allocation's own optimum, min α_s‖f_s‖² + α_n‖f_n‖² (the production
  allocator's problem with exact cones; what each vehicle is asked to carry).
* :meth:`ConePrograms.feasible` — is there any distribution at all (for a given μ).

The problem data other than the wrench and the bounds stay fixed, so each program is one Clarabel solver
whose right-hand side is updated per sample (``DefaultSolver.update(b=...)``): about 50 µs a solve.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = ["ConePrograms", "ConeSolution"]

Arr = NDArray[np.float64]

_FEASIBLE = ("Solved", "AlmostSolved")
_Data = tuple[sp.csc_matrix, NDArray[np.float64], sp.csc_matrix, list[Any]]  # P, q, A, cones


@dataclass(frozen=True)
class ConeSolution:
    """One solve. ``x`` (N, 3) local forces [f_n, f_s1, f_s2] in newtons, None when not ``ok``."""

    ok: bool
    status: str
    x: Arr | None
    s: float = float("nan")  # the squeeze level (squeeze program only)


class ConePrograms:
    """The three programs over one grasp: ``M`` (6, 3N) local forces → wrench about the object centre."""

    def __init__(self, M: Arr, mu_eff: float, c: Arr, alpha_s: float, alpha_n: float, force_scale: float) -> None:
        self.M = np.asarray(M, dtype=float)
        self.n = self.M.shape[1] // 3
        self.mu_eff = float(mu_eff)
        self.c = np.asarray(c, dtype=float)
        self.alpha = (float(alpha_s), float(alpha_n))
        self.fs = float(force_scale)
        self._solvers: dict[tuple[object, ...], clarabel.DefaultSolver] = {}
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        self._settings.presolve_enable = False  # keeps the data updatable
        self._settings.max_threads = 1

    # ------------------------------------------------------------------------------------------ programs
    def squeeze(self, w: Arr, lo: float, hi: float | None) -> ConeSolution:
        """min s: M x = w, cones at μ_eff, lo ≤ f_n,i (≤ hi), f_n,i ≤ s c_i."""
        key = ("squeeze", hi is not None)
        n = self.n
        b = self._rhs(w, lo, hi, extra=np.zeros(n))
        sol = self._solve(key, b, lambda: self._build(self.mu_eff, hi is not None, "squeeze"))
        if str(sol.status) not in _FEASIBLE:
            return ConeSolution(False, str(sol.status), None)
        z = np.asarray(sol.x, dtype=np.float64)
        return ConeSolution(True, str(sol.status), z[: 3 * n].reshape(n, 3) * self.fs, float(z[-1]))

    def allocate(self, w: Arr, lo: float, hi: float | None) -> ConeSolution:
        """min α_s‖f_s‖² + α_n‖f_n‖²: M x = w, cones at μ_eff, lo ≤ f_n,i (≤ hi)."""
        key = ("allocate", hi is not None)
        b = self._rhs(w, lo, hi)
        sol = self._solve(key, b, lambda: self._build(self.mu_eff, hi is not None, "allocate"))
        if str(sol.status) not in _FEASIBLE:
            return ConeSolution(False, str(sol.status), None)
        x = np.asarray(sol.x, dtype=np.float64).reshape(self.n, 3) * self.fs
        return ConeSolution(True, str(sol.status), x)

    def feasible(self, w: Arr, lo: float, hi: float | None, mu: float | None = None) -> bool:
        """Whether any distribution meets ``w`` with friction coefficient ``mu`` (default μ_eff)."""
        m = self.mu_eff if mu is None else float(mu)
        key = ("feasible", hi is not None, m)
        b = self._rhs(w, lo, hi)
        sol = self._solve(key, b, lambda: self._build(m, hi is not None, "feasible"))
        return str(sol.status) in _FEASIBLE

    # ------------------------------------------------------------------------------------------ private
    def _rhs(self, w: Arr, lo: float, hi: float | None, extra: Arr | None = None) -> Arr:
        n = self.n
        parts = [np.asarray(w, dtype=float) / self.fs, np.full(n, -lo / self.fs)]
        if hi is not None:
            parts.append(np.full(n, hi / self.fs))
        if extra is not None:
            parts.append(extra)
        parts.append(np.zeros(3 * n))
        return np.concatenate(parts)

    def _solve(self, key: tuple[object, ...], b: Arr, build: Callable[[], _Data]) -> Any:
        """Clarabel's solution (``.status``, ``.x``) of the program ``key`` with right-hand side ``b``."""
        solver = self._solvers.get(key)
        if solver is None:
            P, q, A, cones = build()
            solver = clarabel.DefaultSolver(P, q, A, b, cones, self._settings)
            if len(self._solvers) > 64:  # one per μ tried in a bisection: keep it bounded
                self._solvers.pop(next(k for k in self._solvers if k[0] == "feasible"), None)
            self._solvers[key] = solver
        else:
            solver.update(b=b)
        return solver.solve()

    def _build(self, mu: float, upper: bool, kind: str) -> _Data:
        n = self.n
        nx = 3 * n
        nv = nx + (1 if kind == "squeeze" else 0)
        fn_cols = 3 * np.arange(n)
        rows = np.arange(n)
        blocks = [sp.hstack([sp.csc_matrix(self.M), sp.csc_matrix((6, nv - nx))], format="csc")]
        blocks.append(sp.csc_matrix((-np.ones(n), (rows, fn_cols)), shape=(n, nv)))  # lo ≤ f_n
        n_nonneg = n
        if upper:
            blocks.append(sp.csc_matrix((np.ones(n), (rows, fn_cols)), shape=(n, nv)))  # f_n ≤ hi
            n_nonneg += n
        if kind == "squeeze":  # f_n,i − s c_i ≤ 0 (c in newtons, x scaled)
            data = np.concatenate([np.ones(n), -self.c / self.fs])
            r = np.concatenate([rows, rows])
            cols = np.concatenate([fn_cols, np.full(n, nx)])
            blocks.append(sp.csc_matrix((data, (r, cols)), shape=(n, nv)))
            n_nonneg += n
        cone_scale = np.tile([mu, 1.0, 1.0], n)
        blocks.append(sp.csc_matrix((-cone_scale, (np.arange(nx), np.arange(nx))), shape=(nx, nv)))
        A = sp.vstack(blocks, format="csc")
        q = np.zeros(nv)
        if kind == "allocate":
            a_s, a_n = self.alpha
            wts = np.tile([a_n, a_s, a_s], n)
            P = sp.diags(2.0 * wts / wts.max(), format="csc")
        else:
            P = sp.csc_matrix((nv, nv))
            if kind == "squeeze":
                q[-1] = 1.0
        cones: list[object] = [clarabel.ZeroConeT(6), clarabel.NonnegativeConeT(n_nonneg)]
        cones.extend(clarabel.SecondOrderConeT(3) for _ in range(n))
        return P, q, A, cones
