"""Input checking, scaling and the exact post-check shared by the allocators.

Internally every allocator works in scaled units: forces divided by ``force_scale`` (≈ the wrench size)
and torque rows divided by ``length_scale`` (≈ the grasp radius), so solver tolerances mean the same
thing for a 1 N and a 1 kN load.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qmhil.allocation.grasp import _local_wrench_from_frames, contact_frames
from qmhil.allocation.result import AllocationResult

FloatArray = NDArray[np.float64]

# Scaled wrench error accepted as "met" (relative to the force scale; far inside the 1e-4 contract).
WRENCH_TOL_SCALED = 1e-7
# Below this scaled wrench error no least-squares correction is attempted.
_FIX_TOL_SCALED = 1e-11
_MAX_FIX_ROUNDS = 3


@dataclass(frozen=True)
class Params:
    """Allocator parameters (checked by :func:`check_params`)."""

    n_contacts: int
    mu: float
    alpha_s: float
    alpha_n: float
    slip_margin: float
    fn_min: float

    @property
    def mu_eff(self) -> float:
        return (1.0 - self.slip_margin) * self.mu


@dataclass(frozen=True)
class Problem:
    """One tick's data, checked and scaled."""

    wrench: FloatArray  # (6,) [F; T], N and N·m
    r: FloatArray  # (N, 3) contact points relative to the CoM, m
    frames: FloatArray  # (N, 3, 3) columns n, t1, t2
    M: FloatArray  # (6, 3N) local contact forces -> wrench, unscaled
    fn_max: FloatArray | None  # (N,) upper bounds, N (inf allowed), or None
    force_scale: float  # N
    length_scale: float  # m
    valid: bool  # False when an input is non-finite or a normal is zero

    @property
    def M_scaled(self) -> FloatArray:
        """Wrench map with torque rows divided by ``length_scale`` (acts on scaled forces)."""
        out = self.M.copy()
        out[3:6] /= self.length_scale
        return out

    @property
    def wrench_scaled(self) -> FloatArray:
        out = self.wrench / self.force_scale
        out[3:6] /= self.length_scale
        return out


def check_params(
    n_contacts: int, mu: float, alpha_s: float, alpha_n: float, slip_margin: float, fn_min: float
) -> Params:
    """Validate allocator parameters; ``ValueError`` on nonsense."""
    if int(n_contacts) != n_contacts or n_contacts < 1:
        raise ValueError(f"n_contacts must be a positive integer, got {n_contacts}")
    values = {"mu": mu, "alpha_s": alpha_s, "alpha_n": alpha_n, "slip_margin": slip_margin, "fn_min": fn_min}
    for name, value in values.items():
        if not np.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
    if mu < 0.0:
        raise ValueError(f"mu must be >= 0, got {mu}")
    if alpha_s <= 0.0 or alpha_n <= 0.0:
        raise ValueError(f"alpha_s and alpha_n must be > 0, got {alpha_s}, {alpha_n}")
    if not 0.0 <= slip_margin < 1.0:
        raise ValueError(f"slip_margin must be in [0, 1), got {slip_margin}")
    if fn_min < 0.0:
        raise ValueError(f"fn_min must be >= 0, got {fn_min}")
    return Params(int(n_contacts), float(mu), float(alpha_s), float(alpha_n), float(slip_margin), float(fn_min))


def prepare(
    params: Params,
    wrench_W: ArrayLike,
    contact_points_W: ArrayLike,
    normals_W: ArrayLike,
    com_W: ArrayLike,
    fn_max: ArrayLike | None,
) -> Problem:
    """Check shapes (``ValueError``), flag non-finite data (``valid=False``), build the wrench map."""
    n = params.n_contacts
    w = np.asarray(wrench_W, dtype=np.float64).reshape(-1)
    p = np.asarray(contact_points_W, dtype=np.float64)
    nrm = np.asarray(normals_W, dtype=np.float64)
    c = np.asarray(com_W, dtype=np.float64).reshape(-1)
    if w.shape != (6,):
        raise ValueError(f"wrench_W must have 6 entries [F; T], got shape {np.shape(wrench_W)}")
    if p.shape != (n, 3):
        raise ValueError(f"contact_points_W must have shape ({n}, 3), got {p.shape}")
    if nrm.shape != (n, 3):
        raise ValueError(f"normals_W must have shape ({n}, 3), got {nrm.shape}")
    if c.shape != (3,):
        raise ValueError(f"com_W must have shape (3,), got {np.shape(com_W)}")
    fmax: FloatArray | None = None
    if fn_max is not None:
        fmax = np.asarray(fn_max, dtype=np.float64)
        if fmax.ndim == 0:
            fmax = np.full(n, float(fmax))
        if fmax.shape != (n,):
            raise ValueError(f"fn_max must be None, a scalar or shape ({n},), got {fmax.shape}")

    r = p - c
    norms = np.linalg.norm(nrm, axis=1)
    valid = bool(
        np.all(np.isfinite(w))
        and np.all(np.isfinite(r))
        and np.all(np.isfinite(norms))
        and np.all(norms > 1e-12)
        and (fmax is None or not np.any(np.isnan(fmax)))
    )
    if not valid:
        frames = np.tile(np.eye(3), (n, 1, 1))
        zero_r = np.zeros((n, 3))
        return Problem(w, zero_r, frames, _local_wrench_from_frames(zero_r, frames), fmax, 1.0, 1.0, False)

    frames = contact_frames(nrm)
    M = _local_wrench_from_frames(r, frames)
    length_scale = float(np.max(np.linalg.norm(r, axis=1)))
    if not length_scale > 1e-9:
        length_scale = 1.0
    force_scale = max(float(np.linalg.norm(w[0:3])), float(np.linalg.norm(w[3:6])) / length_scale, params.fn_min)
    if fmax is not None:
        finite = fmax[np.isfinite(fmax)]
        if finite.size and force_scale <= 0.0:
            force_scale = float(np.max(np.abs(finite)))
    if not force_scale > 1e-12:
        force_scale = 1.0
    return Problem(w, r, frames, M, fmax, force_scale, length_scale, True)


def finalize(
    params: Params,
    prob: Problem,
    x_local: FloatArray | None,
    status: str,
    iterations: int,
    violated_hint: str | None = None,
) -> AllocationResult:
    """Turn a solver's local forces (3N,) in newtons into a checked :class:`AllocationResult`.

    The forces are projected onto the exact per-contact sets (cone with ``μ_eff``, normal bounds); if the
    solver claimed success, a small least-squares step repairs the wrench and the projection is
    repeated. The result is feasible only if the solver succeeded and the wrench error is within
    tolerance after that.
    """
    n = params.n_contacts
    solver_ok = status in ("optimal", "inaccurate", "approximate")
    if x_local is None or x_local.shape != (3 * n,) or not np.all(np.isfinite(x_local)):
        x_local = np.zeros(3 * n)
        if solver_ok:
            status, solver_ok = "numerical_error", False
    X = _project(params, prob, x_local.reshape(n, 3).copy())
    if prob.valid:
        err = _scaled_error(prob, X)
        if solver_ok:
            M_s = prob.M_scaled
            for _ in range(_MAX_FIX_ROUNDS):
                if float(np.linalg.norm(err)) <= _FIX_TOL_SCALED:
                    break
                dx, *_ = np.linalg.lstsq(M_s, -err, rcond=None)
                X = _project(params, prob, X + prob.force_scale * dx.reshape(n, 3))
                err = _scaled_error(prob, X)
        err_norm = float(np.linalg.norm(err))
    else:
        err_norm = np.inf

    x = X.reshape(-1)
    forces = np.einsum("nij,nj->ni", prob.frames, X)
    residual = float(np.linalg.norm(prob.M @ x - prob.wrench)) if prob.valid else float("inf")
    if not np.isfinite(residual):
        residual = float("inf")
    f_n = X[:, 0].copy()
    f_s = X[:, 1:3].copy()
    objective = float(params.alpha_n * f_n @ f_n + params.alpha_s * np.sum(f_s * f_s))
    margin = params.mu * f_n - np.linalg.norm(f_s, axis=1)

    feasible = solver_ok and err_norm <= WRENCH_TOL_SCALED
    violated: str | None = None
    if not prob.valid:
        status, violated = "invalid_input", "wrench"
    elif not feasible:
        if solver_ok:
            status = "inaccurate"
        violated = violated_hint or "wrench"
    return AllocationResult(
        forces_W=forces,
        f_n=f_n,
        f_s=f_s,
        feasible=bool(feasible),
        residual=residual,
        objective=objective,
        status=status,
        violated=violated,
        friction_margin=margin,
        iterations=int(iterations),
    )


def diagnose(
    prob: Problem,
    params: Params,
    f_n: FloatArray,
    dual_cone: FloatArray,
    dual_upper: FloatArray,
    dual_lower: FloatArray,
) -> str:
    """Name the constraint whose relaxation would help the wrench most.

    The duals (N,) are sensitivities of the best-effort (wrench-penalised) problem to the cone's shear
    limit, the normal upper bound and the normal lower bound, in objective units per scaled newton; each
    is weighted by the size of its limit so the three kinds compare as relative relaxations.
    """
    scores: list[tuple[float, str]] = []
    fs = prob.force_scale
    for i in range(params.n_contacts):
        scores.append((abs(dual_cone[i]) * max(params.mu_eff * f_n[i] / fs, 1e-12), f"friction_cone[{i}]"))
        if prob.fn_max is not None and np.isfinite(prob.fn_max[i]):
            scores.append((abs(dual_upper[i]) * max(abs(prob.fn_max[i]) / fs, 1e-12), f"normal_force_max[{i}]"))
        if params.fn_min > 0.0:
            scores.append((abs(dual_lower[i]) * params.fn_min / fs, f"normal_force_min[{i}]"))
    best_score, best_name = max(scores, key=lambda item: item[0])
    return best_name if best_score > 1e-9 else "wrench"


# --- private helpers -------------------------------------------------------------------------------


def _project(params: Params, prob: Problem, X: FloatArray) -> FloatArray:
    """Project local forces (N, 3) onto ``fn_min ≤ f_n ≤ fn_max`` and ``‖f_s‖ ≤ μ_eff f_n`` (in place)."""
    fn = np.maximum(X[:, 0], params.fn_min)
    if prob.fn_max is not None:
        fn = np.minimum(fn, np.maximum(prob.fn_max, params.fn_min))
    X[:, 0] = fn
    shear = np.linalg.norm(X[:, 1:3], axis=1)
    limit = params.mu_eff * fn
    over = shear > limit
    if np.any(over):
        X[over, 1:3] *= (limit[over] / shear[over])[:, None]
    return X


def _scaled_error(prob: Problem, X: FloatArray) -> FloatArray:
    err = (prob.M @ X.reshape(-1) - prob.wrench) / prob.force_scale
    err[3:6] /= prob.length_scale
    return err
