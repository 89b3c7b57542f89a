"""Benchmark of the contact-force distribution (paper III-B).

Per team size N, the same slowly varying sequence of grasp problems (a ring of vehicles round the
object, the grasp rotating and the wrench random-walking tick to tick, as in a control loop) goes to

- ours: one persistent :class:`~qmhil.allocation.PyramidAllocator`, set up once, warm-started; the share
  of ticks its fast path (dual Newton from the last tick's multipliers) answered is counted;
- ours without the fast path (``PyramidSettings(fast_path=False)``: exact polish from the last active set,
  then OSQP), to show what the fast path buys;
- the exact SOCP, a :class:`~qmhil.allocation.SocpAllocator` (Clarabel) set up every tick;
- cvxpy with its default solver, the problem compiled once with parameters (optional ``bench`` extra).

Each solve call is timed with ``time.perf_counter_ns``; objectives are compared with Clarabel's.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from qmhil.allocation import PyramidAllocator, PyramidSettings, SocpAllocator, local_wrench_matrix
from qmhil.allocation.scenarios import GraspProblem, grasp_sequence

__all__ = ["main", "run"]

ALPHA_S = 1.0
ALPHA_N = 1.0


def run(sizes: Sequence[int] = (3, 6, 12, 24, 48), n_problems: int = 200, seed: int = 0) -> list[dict[str, Any]]:
    """Time the three solvers on ``n_problems`` consecutive problems for each N in ``sizes``.

    Returns one dict per N: ``n_contacts``; ``<method>_median_us``, ``<method>_p99_us`` and
    ``<method>_infeasible`` for method in ``pyramid``, ``clarabel``, ``cvxpy`` (cvxpy entries None when
    cvxpy is missing) and ``full`` (ours without the fast path); ``fast_share`` (ticks answered by the
    fast path); ``gap_max``, ``gap_median`` (relative objective gap of ours vs Clarabel over the problems
    both solved) and the same ``cvxpy_gap_*``; ``cvxpy_solver``.
    """
    rng = np.random.default_rng(seed)
    cvxpy = _import_cvxpy()
    rows = []
    for n in sizes:
        problems = grasp_sequence(rng, int(n), int(n_problems))
        mu = problems[0].mu
        ours = PyramidAllocator(int(n), mu, ALPHA_S, ALPHA_N)
        full = PyramidAllocator(int(n), mu, ALPHA_S, ALPHA_N, settings=PyramidSettings(fast_path=False))
        exact = SocpAllocator(int(n), mu, ALPHA_S, ALPHA_N)
        cvx = _CvxpyDistribution(cvxpy, int(n), mu) if cvxpy is not None else None
        if cvx is not None:
            cvx.solve(problems[0])  # compile (the equivalent of our set-up), untimed
        times: dict[str, list[int]] = {"pyramid": [], "full": [], "clarabel": [], "cvxpy": []}
        objectives: dict[str, list[float | None]] = {"pyramid": [], "full": [], "clarabel": [], "cvxpy": []}
        for problem in problems:
            args = (problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W)
            start = time.perf_counter_ns()
            result = ours.solve(*args)
            times["pyramid"].append(time.perf_counter_ns() - start)
            objectives["pyramid"].append(result.objective if result.feasible else None)
            start = time.perf_counter_ns()
            slow = full.solve(*args)
            times["full"].append(time.perf_counter_ns() - start)
            objectives["full"].append(slow.objective if slow.feasible else None)
            start = time.perf_counter_ns()
            reference = exact.solve(*args)
            times["clarabel"].append(time.perf_counter_ns() - start)
            objectives["clarabel"].append(reference.objective if reference.feasible else None)
            if cvx is not None:
                start = time.perf_counter_ns()
                value = cvx.solve(problem)
                times["cvxpy"].append(time.perf_counter_ns() - start)
                objectives["cvxpy"].append(value)
        row: dict[str, Any] = {"n_contacts": int(n), "cvxpy_solver": cvx.solver_name if cvx is not None else None}
        counts = ours.path_counts
        row["fast_share"] = counts["fast"] / max(counts["fast"] + counts["full"], 1)
        for method in ("pyramid", "full", "clarabel", "cvxpy"):
            samples = np.asarray(times[method], dtype=np.float64) / 1e3
            row[f"{method}_median_us"] = float(np.median(samples)) if samples.size else None
            row[f"{method}_p99_us"] = float(np.quantile(samples, 0.99)) if samples.size else None
            row[f"{method}_infeasible"] = sum(v is None for v in objectives[method]) if samples.size else None
        for prefix, method in (("gap", "pyramid"), ("cvxpy_gap", "cvxpy")):
            gaps = _relative_gaps(objectives[method], objectives["clarabel"])
            row[f"{prefix}_max"] = float(np.max(gaps)) if gaps.size else None
            row[f"{prefix}_median"] = float(np.median(gaps)) if gaps.size else None
        rows.append(row)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """``qmhil bench allocation``: run the benchmark and print a table."""
    parser = argparse.ArgumentParser(prog="qmhil bench allocation", description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[3, 6, 12, 24, 48], help="team sizes N")
    parser.add_argument("--problems", type=int, default=200, help="consecutive problems per N")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    args = parser.parse_args(argv)

    from rich.console import Console
    from rich.table import Table

    console = Console()
    has_cvxpy = _import_cvxpy() is not None
    if not has_cvxpy:
        console.print("cvxpy is not installed: its column is skipped (install the optional `bench` extra).")
    rows = run(sizes=args.sizes, n_problems=args.problems, seed=args.seed)
    solver = next((r["cvxpy_solver"] for r in rows if r["cvxpy_solver"]), "default")

    timing = Table(title=f"Solve time per call, µs: median and p99 over {args.problems} consecutive problems")
    for header in ("N", "ours", "ours p99", "fast %", "no fast", "no f. p99", "Clarabel", "Clar. p99"):
        timing.add_column(header, justify="right")
    if has_cvxpy:
        timing.add_column("cvxpy", justify="right")
        timing.add_column("cvxpy p99", justify="right")
    timing.add_column("×", justify="right")
    quality = Table(title="Objective vs the exact SOCP (Clarabel), and infeasible counts")
    for header in ("N", "gap max", "gap med", "infeas.", "Clar. infeas."):
        quality.add_column(header, justify="right")
    if has_cvxpy:
        for header in ("cvxpy gap max", "cvxpy gap med", "cvxpy infeas."):
            quality.add_column(header, justify="right")
    for row in rows:
        cells = [str(row["n_contacts"]), _us(row["pyramid_median_us"]), _us(row["pyramid_p99_us"])]
        cells.append(f"{100.0 * row['fast_share']:.1f}")
        cells += [_us(row[key]) for key in ("full_median_us", "full_p99_us", "clarabel_median_us", "clarabel_p99_us")]
        if has_cvxpy:
            cells += [_us(row["cvxpy_median_us"]), _us(row["cvxpy_p99_us"])]
        cells.append(f"{row['clarabel_median_us'] / row['pyramid_median_us']:.1f}x")
        timing.add_row(*cells)
        cells = [
            str(row["n_contacts"]),
            _gap(row["gap_max"]),
            _gap(row["gap_median"]),
            str(row["pyramid_infeasible"]),
            str(row["clarabel_infeasible"]),
        ]
        if has_cvxpy:
            cells += [_gap(row["cvxpy_gap_max"]), _gap(row["cvxpy_gap_median"]), str(row["cvxpy_infeasible"])]
        quality.add_row(*cells)
    console.print(timing)
    console.print(quality)
    console.print(
        "ours: PyramidAllocator, set up once and warm-started; fast %: ticks its fast path (dual Newton from "
        "the last multipliers, certified) answered; no fast: the same allocator with the fast path off; "
        "Clarabel: the exact SOCP set up every tick; "
        f"cvxpy: compiled once, solver {solver}; ×: Clarabel median / ours median; gap: (objective - "
        "Clarabel's) / Clarabel's over the problems both solved."
    )
    return 0


# --- private helpers -------------------------------------------------------------------------------


def _import_cvxpy() -> Any:
    try:
        import cvxpy
    except ImportError:
        return None
    return cvxpy


class _CvxpyDistribution:
    """The same SOCP in cvxpy, compiled once (DPP parameters for the wrench map and the wrench)."""

    def __init__(self, cp: Any, n: int, mu: float) -> None:
        self._n = n
        self._x = cp.Variable(3 * n)
        self._M = cp.Parameter((6, 3 * n))
        self._w = cp.Parameter(6)
        weights = np.sqrt(np.tile([ALPHA_N, ALPHA_S, ALPHA_S], n))
        constraints = [self._M @ self._x == self._w]
        for i in range(n):
            constraints.append(cp.SOC(mu * self._x[3 * i], self._x[3 * i + 1 : 3 * i + 3]))
        self._problem = cp.Problem(cp.Minimize(cp.sum_squares(cp.multiply(weights, self._x))), constraints)
        self.solver_name = "default"

    def solve(self, problem: GraspProblem) -> float | None:
        self._M.value = local_wrench_matrix(problem.contact_points_W, problem.normals_W, problem.com_W)
        self._w.value = problem.wrench_W
        try:
            value = self._problem.solve()
        except Exception:  # a solver failure counts as "no answer", like an infeasible problem
            return None
        stats = self._problem.solver_stats
        if stats is not None and stats.solver_name:
            self.solver_name = str(stats.solver_name)
        if self._problem.status not in ("optimal", "optimal_inaccurate") or value is None:
            return None
        return float(value)


def _relative_gaps(values: list[float | None], reference: list[float | None]) -> np.ndarray:
    gaps = [
        (v - r) / max(abs(r), 1e-12) for v, r in zip(values, reference, strict=True) if v is not None and r is not None
    ]
    return np.asarray(gaps, dtype=np.float64)


def _us(value: float | None) -> str:
    return "-" if value is None else f"{value:,.0f}"


def _gap(value: float | None) -> str:
    return "-" if value is None else f"{value:.1e}"
