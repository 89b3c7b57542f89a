"""Input checking, scaling and the exact post-check shared by the allocators.

Internally every allocator works in scaled units: forces divided by ``force_scale`` (≈ the wrench size)
and torque rows divided by ``length_scale`` (≈ the grasp radius), so solver tolerances mean the same
thing for a 1 N and a 1 kN load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg.lapack as lapack
from numpy.typing import ArrayLike, NDArray

from qmhil.allocation.grasp import _frames, _local_wrench_from_frames
from qmhil.allocation.result import AllocationResult

FloatArray = NDArray[np.float64]

# Scaled wrench error accepted as "met" (relative to the force scale; far inside the 1e-4 contract).
WRENCH_TOL_SCALED = 1e-7
# Below this scaled wrench error no least-squares correction is attempted.
_FIX_TOL_SCALED = 1e-8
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
    frames: FloatArray  # (N, 3, 3) columns n, t1, t2
    M: FloatArray  # (6, 3N) local contact forces -> wrench, unscaled
    fn_max: FloatArray | None  # (N,) upper bounds, N (inf allowed), or None
    force_scale: float  # N
    length_scale: float  # m
    valid: bool  # False when an input is non-finite or a normal is zero
    M_scaled: FloatArray  # (6, 3N) M with the torque rows divided by length_scale (acts on scaled forces)
    wrench_scaled: FloatArray  # (6,) wrench / force_scale, torque also / length_scale
    lo_scaled: FloatArray  # (N,) fn_min / force_scale
    hi_scaled: FloatArray  # (N,) fn_max / force_scale (inf without a limit)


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


Inputs = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray | None]
"""Shape-checked float64 inputs of one tick: wrench (6,), points (N, 3), normals (N, 3), CoM (3,), fn_max
(N,) or None."""


def check_inputs(
    params: Params,
    wrench_W: ArrayLike,
    contact_points_W: ArrayLike,
    normals_W: ArrayLike,
    com_W: ArrayLike,
    fn_max: ArrayLike | None,
) -> Inputs:
    """Convert to float64 arrays and check shapes (``ValueError``); a scalar ``fn_max`` applies to all."""
    n = params.n_contacts
    w = np.asarray(wrench_W, dtype=np.float64)
    p = np.asarray(contact_points_W, dtype=np.float64)
    nrm = np.asarray(normals_W, dtype=np.float64)
    c = np.asarray(com_W, dtype=np.float64)
    if w.shape != (6,):
        if w.size != 6:
            raise ValueError(f"wrench_W must have 6 entries [F; T], got shape {w.shape}")
        w = w.reshape(6)
    if p.shape != (n, 3):
        raise ValueError(f"contact_points_W must have shape ({n}, 3), got {p.shape}")
    if nrm.shape != (n, 3):
        raise ValueError(f"normals_W must have shape ({n}, 3), got {nrm.shape}")
    if c.shape != (3,):
        if c.size != 3:
            raise ValueError(f"com_W must have shape (3,), got {c.shape}")
        c = c.reshape(3)
    fmax: FloatArray | None = None
    if fn_max is not None:
        fmax = np.asarray(fn_max, dtype=np.float64)
        if fmax.ndim == 0:
            fmax = np.full(n, float(fmax))
        if fmax.shape != (n,):
            raise ValueError(f"fn_max must be None, a scalar or shape ({n},), got {fmax.shape}")
    return w, p, nrm, c, fmax


def prepare(
    params: Params,
    wrench_W: ArrayLike,
    contact_points_W: ArrayLike,
    normals_W: ArrayLike,
    com_W: ArrayLike,
    fn_max: ArrayLike | None,
) -> Problem:
    """Check shapes (``ValueError``), flag non-finite data (``valid=False``), build the wrench map."""
    return prepare_checked(params, check_inputs(params, wrench_W, contact_points_W, normals_W, com_W, fn_max))


def prepare_checked(params: Params, inputs: Inputs) -> Problem:
    """:func:`prepare` for inputs that :func:`check_inputs` has already converted."""
    n = params.n_contacts
    w, p, nrm, c, fmax = inputs
    r = p - c
    norm_sq = (nrm * nrm).sum(axis=1)
    checksum = float(w.sum() + r.sum() + norm_sq.sum())
    valid = math.isfinite(checksum) and float(norm_sq.min()) > 1e-24
    if valid and fmax is not None and np.isnan(fmax).any():
        valid = False
    if not valid:
        frames = np.tile(np.eye(3), (n, 1, 1))
        zero_r = np.zeros((n, 3))
        M = _local_wrench_from_frames(zero_r, frames)
        return Problem(w, frames, M, fmax, 1.0, 1.0, False, M, np.zeros(6), np.zeros(n), np.full(n, np.inf))

    frames = _frames(nrm / np.sqrt(norm_sq)[:, None])
    M = _local_wrench_from_frames(r, frames)
    length_scale = math.sqrt(float((r * r).sum(axis=1).max()))
    if not length_scale > 1e-9:
        length_scale = 1.0
    force = w[0:3]
    torque = w[3:6]
    force_scale = max(math.sqrt(float(force @ force)), math.sqrt(float(torque @ torque)) / length_scale, params.fn_min)
    if force_scale <= 0.0 and fmax is not None:
        finite = fmax[np.isfinite(fmax)]
        if finite.size:
            force_scale = float(np.abs(finite).max())
    if not force_scale > 1e-12:
        force_scale = 1.0
    M_s = M.copy()
    M_s[3:6] *= 1.0 / length_scale
    w_s = w * (1.0 / force_scale)
    w_s[3:6] *= 1.0 / length_scale
    lo_s = np.full(n, params.fn_min / force_scale)
    hi_s = np.full(n, np.inf) if fmax is None else fmax * (1.0 / force_scale)
    return Problem(w, frames, M, fmax, force_scale, length_scale, True, M_s, w_s, lo_s, hi_s)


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
    if x_local is None or x_local.shape != (3 * n,) or not math.isfinite(float(x_local.sum())):
        x_local = np.zeros(3 * n)
        if solver_ok:
            status, solver_ok = "numerical_error", False
    X = _project(params, prob, x_local.reshape(n, 3).copy())
    if prob.valid:
        err = _scaled_error(prob, X)
        err_norm = math.sqrt(float(err @ err))
        if solver_ok and err_norm > _FIX_TOL_SCALED:
            for _ in range(_MAX_FIX_ROUNDS):
                dx = _min_norm_step(prob.M_scaled, -err)
                X = _project(params, prob, X + prob.force_scale * dx.reshape(n, 3))
                err = _scaled_error(prob, X)
                err_norm = math.sqrt(float(err @ err))
                if err_norm <= _FIX_TOL_SCALED:
                    break
    else:
        err_norm = math.inf

    x = X.reshape(-1)
    forces = np.matmul(prob.frames, X[:, :, None])[:, :, 0]
    if prob.valid:
        raw = prob.M @ x - prob.wrench
        residual = math.sqrt(float(raw @ raw))
    else:
        residual = math.inf
    f_n = X[:, 0].copy()
    f_s = X[:, 1:3].copy()
    shear = np.sqrt((f_s * f_s).sum(axis=1))
    objective = float(params.alpha_n * (f_n @ f_n) + params.alpha_s * (shear @ shear))
    margin = params.mu * f_n - shear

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
    fn = X[:, 0]
    if float(fn.min()) < params.fn_min:
        np.maximum(fn, params.fn_min, out=fn)
    if prob.fn_max is not None:
        np.minimum(fn, np.maximum(prob.fn_max, params.fn_min), out=fn)
    shear = np.sqrt(X[:, 1] * X[:, 1] + X[:, 2] * X[:, 2])
    limit = params.mu_eff * fn
    over = shear > limit
    if over.any():
        X[over, 1:3] *= (limit[over] / shear[over])[:, None]
    return X


def _min_norm_step(A: FloatArray, b: FloatArray) -> FloatArray:
    """Minimum-norm solution of the wide system A x = b (LAPACK dgels; SVD if A is rank deficient)."""
    m, n = A.shape
    padded = np.zeros(max(m, n))
    padded[:m] = b
    _, sol, info = lapack.dgels(A, padded)
    x = np.asarray(sol[:n], dtype=np.float64)
    if info != 0 or not np.isfinite(x).all():
        x = np.asarray(np.linalg.lstsq(A, b, rcond=None)[0], dtype=np.float64)
    return x


def _scaled_error(prob: Problem, X: FloatArray) -> FloatArray:
    return prob.M_scaled @ (X.reshape(-1) * (1.0 / prob.force_scale)) - prob.wrench_scaled
