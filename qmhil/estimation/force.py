"""Contact-force estimators for the agent: a Kalman filter and the paper's low-pass baseline.

Both estimate the force the object applies to the end-effector, f_e, in the world frame (NED) from the
F/T reading already rotated to the world frame, and output its rate ḟ_e for the admittance law (12).

* :class:`KalmanForceEstimator` (ours, CONTROL.md "Agent: force estimate"): per axis a 2-state filter
  x = [f; ḟ] with a constant-rate model and continuous white noise on f̈ (spectral density ``q``,
  N²/s³), measurement = F/T reading (variance ``r_ft_N2``, the paper's N(0, 0.04)), optionally fused
  with a second, noisier measurement from the model residual (centroid dynamics (3)). Each scalar
  measurement passes a normalised-innovation-squared gate (1 dof); a gated sample is counted and
  skipped, so one spike cannot yank the estimate. If the gate rejects ``reacquire_after_n`` samples
  in a row on an axis, the force has really changed (a contact): that axis' covariance is reset to
  the initial one and the sample is accepted, so the filter re-locks within a few samples.
  Tuning (200 Hz, noise N(0, 0.04), see tests/estimation/test_force.py): the default q = 1 N²/s³
  follows curved force profiles (a 0.2 Hz sine: ~7x lower RMS error than the LPF) at a steady-state
  noise std of 0.042 N (LPF: 0.014 N) and a rate noise std of 0.2 N/s (the LPF's (u − y)/T: 0.4 N/s).
  q = 1e-5 is quieter than the LPF (0.010 N) and still beats it on the paper's ramp-then-contact
  profile, but then follows curved profiles mostly through the gate's re-acquisition.
* :class:`LowPassForceEstimator`: the paper's first-order low-pass filter (time constant 0.5 s) with
  exact discretisation, y ← y + (1 − e^(−dt/T))(u − y), rate (u − y)/T.

A ``None`` measurement means "predict only". A measurement with a non-finite component is ignored
(predict only) and counted in the state; neither estimator ever returns NaN.

The math is pure: ``step(state, ...) -> (state, estimate)``; states are frozen dataclasses whose arrays
are read-only. The Kalman estimator holds a filterpy ``KalmanFilter`` as a scratch object (it is
mutable): its x and P are overwritten before every use and read back afterwards, so calls with the same
arguments give the same result. filterpy computes the covariances and gains; as these depend only on
the prior covariance (not on the measurements or the state), the estimator memoises them by the prior's
exact bits: filterpy runs while the Riccati recursion moves and not once it sits at its (bit-exact)
fixed point. The state vector's few operations (x ← F x, x ← x + K y) are done on floats, filterpy's
arithmetic. ``step_floats`` is ``step`` for a caller that has the measurement as floats (the agent).
One estimator instance is not thread-safe.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, TypeVar

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from numpy.typing import ArrayLike, NDArray

from qmhil._fastnew import fast_constructor

__all__ = [
    "ForceEstimate",
    "ForceEstimator",
    "KalmanForceParams",
    "KalmanForceState",
    "KalmanForceEstimator",
    "LowPassForceParams",
    "LowPassForceState",
    "LowPassForceEstimator",
    "constant_rate_model",
]

Vec = NDArray[np.float64]
S = TypeVar("S")

# 99.9 % quantile of χ² with one degree of freedom.
CHI2_1DOF_999 = 10.828


@dataclass(frozen=True, eq=False)
class ForceEstimate:
    """Estimated contact force on the end-effector and its rate, world frame."""

    f_W: Vec  # N, (3,)
    fdot_W: Vec  # N/s, (3,)


class ForceEstimator(Protocol[S]):
    """Interface every force estimator implements (state in, state and estimate out)."""

    def init_state(self) -> S: ...

    def step(
        self,
        state: S,
        ft_meas_W: ArrayLike | None,
        dt_s: float,
        residual_meas_W: ArrayLike | None = None,
    ) -> tuple[S, ForceEstimate]: ...


# --------------------------------------------------------------------------------------------------
# Kalman filter


@dataclass(frozen=True)
class KalmanForceParams:
    """Tuning of :class:`KalmanForceEstimator`; the same on all three axes."""

    q_N2_s3: float = 1.0  # spectral density of the white noise on f̈ (N²/s³); see the module docstring
    r_ft_N2: float = 0.04  # F/T measurement noise variance (N²), the paper's N(0, 0.04)
    r_residual_N2: float = 1.0  # model-residual measurement noise variance (N²)
    p0_f_N2: float = 100.0  # initial variance of f (N²)
    p0_fdot_N2_s2: float = 100.0  # initial variance of ḟ ((N/s)²)
    dt_nominal_s: float = 0.005  # step the F and Q matrices are precomputed for (s); others recomputed
    gate_nis: float | None = CHI2_1DOF_999  # per-axis NIS gate (1 dof); None disables gating
    reacquire_after_n: int = 5  # consecutive gated samples on an axis that mean "the force changed"

    def __post_init__(self) -> None:
        for name in ("q_N2_s3", "r_ft_N2", "r_residual_N2", "p0_f_N2", "p0_fdot_N2_s2", "dt_nominal_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if self.gate_nis is not None and not self.gate_nis > 0.0:
            raise ValueError(f"gate_nis must be > 0 or None, got {self.gate_nis}")
        if self.reacquire_after_n < 1:
            raise ValueError(f"reacquire_after_n must be >= 1, got {self.reacquire_after_n}")


@dataclass(frozen=True, eq=False)
class KalmanForceState:
    """Posterior of the per-axis filters plus bookkeeping. Arrays are read-only."""

    f_W: Vec  # N, (3,)
    fdot_W: Vec  # N/s, (3,)
    P: Vec  # (3, 2, 2): per axis the covariance of [f; ḟ]
    gated_in_row: Vec  # (2, 3) int: consecutive gated samples per channel (F/T, residual) and axis
    n_nonfinite: int = 0  # measurement vectors ignored because a component was NaN/inf
    n_gated: int = 0  # scalar (axis) measurements rejected by the innovation gate

    @property
    def rejected(self) -> int:
        """All rejections: non-finite vectors plus gated axis samples."""
        return self.n_nonfinite + self.n_gated


def constant_rate_model(dt_s: float, q_N2_s3: float) -> tuple[Vec, Vec]:
    """Transition F and process noise Q of the per-axis constant-rate model x = [f; ḟ]."""
    F = np.array([[1.0, dt_s], [0.0, 1.0]])
    Q = np.asarray(Q_continuous_white_noise(dim=2, dt=dt_s, spectral_density=q_N2_s3), dtype=float)
    return F, Q


class _AxisCov(NamedTuple):
    """One axis' covariance step from one prior covariance, through filterpy, for a tick on which no
    measurement is gated: per channel (F/T, residual) the innovation variance S (the gate's denominator;
    NaN if the channel is absent) and the gain K, the symmetrised posterior, and filterpy's predicted
    covariance (the start of the per-axis path when a measurement is gated)."""

    s_ft: float
    k0_ft: float
    k1_ft: float
    s_res: float
    k0_res: float
    k1_res: float
    P_post: bytes  # ½ (P + Pᵀ) of the posterior, C order
    finite: bool  # whether the posterior is finite
    P_stack: Vec  # P_post for the three axes, (3, 2, 2), read-only
    P_pred: bytes  # filterpy's predicted covariance F P Fᵀ + Q
    p00_pred: float  # its [0, 0] element


class _StepModel(NamedTuple):
    """What one step's covariance arithmetic depends on besides the prior: the transition F (and its
    floats) and process noise Q for the step's dt, which channels (F/T, residual) are present, and the memo
    of covariance steps by prior bits (``None`` off the nominal dt)."""

    F: Vec
    Q: Vec
    F_floats: list[list[float]]
    has_ft: bool
    has_res: bool
    memo: dict[bytes, _AxisCov] | None


# a step's result: the new state, its per-axis covariance bytes, gate counters, and f, ḟ as floats
_StepOut = tuple[KalmanForceState, tuple[bytes, bytes, bytes], tuple[tuple[int, ...], ...], list[float], list[float]]


class KalmanForceEstimator:
    """Kalman force estimator; holds only its parameters (and a filterpy scratch filter)."""

    def __init__(self, params: KalmanForceParams | None = None) -> None:
        self.params = params if params is not None else KalmanForceParams()
        p = self.params
        self._F_nominal, self._Q_nominal = constant_rate_model(p.dt_nominal_s, p.q_N2_s3)
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.H = np.array([[1.0, 0.0]])
        kf.F = self._F_nominal.copy()
        kf.Q = self._Q_nominal.copy()
        kf.R = np.array([[p.r_ft_N2]])
        # the measurement is scalar per axis: S is 1 × 1 and its inverse the reciprocal (np.linalg.inv
        # of a 1 × 1 gives the same number, through LAPACK); filterpy lets the inverse be replaced
        kf.inv = _inv_1x1
        self._kf = kf
        # constant matrices, built once instead of at every step (R as filterpy would build it from a scalar)
        self._P0 = np.diag([p.p0_f_N2, p.p0_fdot_N2_s2])
        self._R = {p.r_ft_N2: np.eye(1) * p.r_ft_N2, p.r_residual_N2: np.eye(1) * p.r_residual_N2}
        self._P0_bytes, self._P0_00 = self._P0.tobytes(), float(self._P0[0, 0])
        self._P0_sym = _symmetrised(self._P0_bytes)[0]
        self._x0 = np.zeros((2, 1))
        self._x0.flags.writeable = False
        # the nominal step per combination of channels present (F/T, residual), each with its memo of filterpy's
        # covariance steps by the prior's exact bits, shared by the estimators of the same model
        key = (p.dt_nominal_s, p.q_N2_s3, p.r_ft_N2, p.r_residual_N2)
        F_floats = self._F_nominal.tolist()
        self._nominal = {(ft, res): _StepModel(self._F_nominal, self._Q_nominal, F_floats, ft, res,
                                               _AXIS_MEMOS.setdefault((*key, ft, res), {}))
                         for ft in (False, True) for res in (False, True)}
        self._gated_arrays: dict[tuple[tuple[int, ...], ...], Vec] = {}
        # the state this estimator returned last, with its per-axis covariance bytes, gate counters and floats
        self._last: tuple[KalmanForceState, tuple[bytes, bytes, bytes], tuple[tuple[int, ...], ...],
                          tuple[float, ...], tuple[float, ...]] | None = None

    def init_state(self) -> KalmanForceState:
        p = self.params
        P0 = np.diag([p.p0_f_N2, p.p0_fdot_N2_s2])
        return KalmanForceState(
            f_W=_frozen(np.zeros(3)),
            fdot_W=_frozen(np.zeros(3)),
            P=_frozen(np.stack([P0, P0, P0])),
            gated_in_row=_frozen(np.zeros((2, 3), dtype=np.int64)),
        )

    def step(
        self,
        state: KalmanForceState,
        ft_meas_W: ArrayLike | None,
        dt_s: float,
        residual_meas_W: ArrayLike | None = None,
    ) -> tuple[KalmanForceState, ForceEstimate]:
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
        z_ft, bad_ft = _finite_or_none(ft_meas_W)
        z_res, bad_res = _finite_or_none(residual_meas_W)
        new_state, f, fdot = self.step_floats(state, z_ft, z_res, bad_ft + bad_res, dt_s)
        return new_state, ForceEstimate(f_W=_frozen_floats(f), fdot_W=_frozen_floats(fdot))

    def step_floats(
        self,
        state: KalmanForceState,
        z_ft: list[float] | None,
        z_res: list[float] | None,
        n_bad: int,
        dt_s: float,
    ) -> tuple[KalmanForceState, list[float], list[float]]:
        """:meth:`step` on measurements already checked (3 finite floats, or None; ``n_bad`` of them were
        non-finite): the new state and the estimate as floats (the state's own arrays hold the same numbers)."""
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
        p = self.params
        if math.isclose(dt_s, p.dt_nominal_s, rel_tol=1e-9, abs_tol=0.0):
            model = self._nominal[z_ft is not None, z_res is not None]
        else:
            F, Q = constant_rate_model(dt_s, p.q_N2_s3)
            model = _StepModel(F, Q, F.tolist(), z_ft is not None, z_res is not None, None)
        (f00, f01), (f10, f11) = model.F_floats
        last = self._last
        if last is not None and last[0] is state:  # the state this estimator returned last: its floats and bytes
            _, P_axes, gated, f_old, fdot_old = last
        else:
            P_bytes = np.ascontiguousarray(state.P, dtype=np.float64).tobytes()
            P_axes = (P_bytes[0:32], P_bytes[32:64], P_bytes[64:96])
            gated = tuple(tuple(row) for row in state.gated_in_row.tolist())
            f_old, fdot_old = tuple(state.f_W.tolist()), tuple(state.fdot_W.tolist())
        # the predicted state of every axis, x = F x (filterpy's arithmetic, on floats)
        a0, a1, a2 = f_old
        b0, b1, b2 = fdot_old
        x0 = [f00 * a0 + f01 * b0, f00 * a1 + f01 * b1, f00 * a2 + f01 * b2]
        x1 = [f10 * a0 + f11 * b0, f10 * a1 + f11 * b1, f10 * a2 + f11 * b2]
        n_nonfinite = state.n_nonfinite + n_bad
        out = None
        if gated == _NOT_GATED:
            out = self._shared_step(state, P_axes, x0, x1, model, z_ft, z_res, n_nonfinite)
        if out is None:
            out = self._per_axis_step(state, P_axes, gated, f_old, fdot_old, x0, x1, model, z_ft, z_res, n_nonfinite)
        new_state, P_axes_new, gated_new, f_new, fdot_new = out
        self._last = (new_state, P_axes_new, gated_new, tuple(f_new), tuple(fdot_new))
        return new_state, f_new, fdot_new

    def _shared_step(
        self,
        state: KalmanForceState,
        P_axes: tuple[bytes, bytes, bytes],
        x0: list[float],
        x1: list[float],
        model: _StepModel,
        z_ft: list[float] | None,
        z_res: list[float] | None,
        n_nonfinite: int,
    ) -> _StepOut | None:
        """The common case: the three axes share one model, one R and (while no axis has been gated) one
        covariance, so one gain serves all three; ``x0``, ``x1`` is the predicted state. Returns None when
        an axis needs the per-axis path (gating, a reset, or diverged covariances).

        After a gated sample the axes' covariances differ, then re-converge along the same Riccati
        recursion: they share again (axis 0's covariance) once they agree to 1e-9 (relative)."""
        P_a, P_b, P_c = P_axes
        if not (P_a == P_b == P_c or _agree(P_a, P_b, P_c)):
            return None
        cov = self._axis_cov(P_a, model)
        gate = self.params.gate_nis
        for z, s_cov, k0, k1 in ((z_ft, cov.s_ft, cov.k0_ft, cov.k1_ft), (z_res, cov.s_res, cov.k0_res, cov.k1_res)):
            if z is None:
                continue
            e0, e1, e2 = z[0] - x0[0], z[1] - x0[1], z[2] - x0[2]
            if gate is not None and max(e0 * e0, e1 * e1, e2 * e2) / s_cov > gate:
                return None
            x0 = [x0[0] + k0 * e0, x0[1] + k0 * e1, x0[2] + k0 * e2]
            x1 = [x1[0] + k1 * e0, x1[1] + k1 * e1, x1[2] + k1 * e2]
        isfinite = math.isfinite
        if not (cov.finite and isfinite(x0[0]) and isfinite(x0[1]) and isfinite(x0[2])
                and isfinite(x1[0]) and isfinite(x1[1]) and isfinite(x1[2])):  # pragma: no cover
            return None
        new_state = _new_kalman_state(
            _frozen_floats(x0), _frozen_floats(x1), cov.P_stack, state.gated_in_row, n_nonfinite, state.n_gated
        )
        P_post = cov.P_post
        return new_state, (P_post, P_post, P_post), _NOT_GATED, x0, x1

    def _per_axis_step(
        self,
        state: KalmanForceState,
        P_axes: tuple[bytes, bytes, bytes],
        gated: tuple[tuple[int, ...], ...],
        f_old: tuple[float, ...],
        fdot_old: tuple[float, ...],
        x0_pred: list[float],
        x1_pred: list[float],
        model: _StepModel,
        z_ft: list[float] | None,
        z_res: list[float] | None,
        n_nonfinite: int,
    ) -> _StepOut:
        """Each axis on its own, from its predicted state ``x0_pred``, ``x1_pred``: an axis none of whose
        measurements is gated takes its (memoised) covariance step as in the shared path; the others go
        through :meth:`_gated_axis`."""
        gate = self.params.gate_nis
        has_ft, has_res = model.has_ft, model.has_res
        isfinite = math.isfinite
        f_new = [0.0, 0.0, 0.0]
        fdot_new = [0.0, 0.0, 0.0]
        parts = [b"", b"", b""]
        gated_in_row = [list(gated[0]), list(gated[1])]
        n_gated = state.n_gated
        for axis in range(3):
            x0, x1 = x0_pred[axis], x1_pred[axis]
            cov = self._axis_cov(P_axes[axis], model)
            accepted = True
            if z_ft is not None:
                y = z_ft[axis] - x0
                if gate is not None and y * y / cov.s_ft > gate:
                    accepted = False
                else:
                    x0, x1 = x0 + cov.k0_ft * y, x1 + cov.k1_ft * y  # x = x + K y
            if accepted and z_res is not None:
                y = z_res[axis] - x0
                if gate is not None and y * y / cov.s_res > gate:
                    accepted = False
                else:
                    x0, x1 = x0 + cov.k0_res * y, x1 + cov.k1_res * y
            if accepted and cov.finite and isfinite(x0) and isfinite(x1):
                if has_ft:
                    gated_in_row[0][axis] = 0
                if has_res:
                    gated_in_row[1][axis] = 0
                parts[axis] = cov.P_post
            else:
                x0, x1, parts[axis], n_gated = self._gated_axis(
                    axis, cov, x0_pred[axis], x1_pred[axis], f_old, fdot_old, z_ft, z_res, gated_in_row, n_gated
                )
            f_new[axis], fdot_new[axis] = x0, x1

        gated_new = (tuple(gated_in_row[0]), tuple(gated_in_row[1]))
        gated_arr = self._gated_arrays.get(gated_new)
        if gated_arr is None:
            gated_arr = _frozen(np.array(gated_new, dtype=np.int64))
            _memo_put(self._gated_arrays, gated_new, gated_arr)
        P_a, P_b, P_c = parts
        new_state = _new_kalman_state(
            _frozen_floats(f_new),
            _frozen_floats(fdot_new),
            np.frombuffer(P_a + P_b + P_c, dtype=np.float64).reshape(3, 2, 2),  # read-only (bytes)
            gated_arr,
            n_nonfinite,
            n_gated,
        )
        return new_state, (P_a, P_b, P_c), gated_new, f_new, fdot_new

    def _gated_axis(
        self,
        axis: int,
        cov: _AxisCov,
        x0: float,
        x1: float,
        f_old: tuple[float, ...],
        fdot_old: tuple[float, ...],
        z_ft: list[float] | None,
        z_res: list[float] | None,
        gated_in_row: list[list[int]],
        n_gated: int,
    ) -> tuple[float, float, bytes, int]:
        """One axis from its predicted state and covariance, per measurement: the gate, a reset after too
        many gated samples in a row, and filterpy's update. Updates ``gated_in_row``; returns the posterior
        state, covariance (symmetrised) and the count of gated samples."""
        p = self.params
        gate = p.gate_nis
        P, p00 = cov.P_pred, cov.p00_pred
        for channel, z, r in ((0, z_ft, p.r_ft_N2), (1, z_res, p.r_residual_N2)):
            if z is None:
                continue
            innovation = z[axis] - x0
            s = p00 + r
            if gate is not None and innovation * innovation / s > gate:
                row = gated_in_row[channel]
                row[axis] += 1
                if row[axis] < p.reacquire_after_n:
                    n_gated += 1
                    continue
                # The gate has fired too often in a row: the force has changed, not spiked.
                P, p00 = self._P0_bytes, self._P0_00
            gated_in_row[channel][axis] = 0
            k0, k1, P, p00 = self._filterpy_update(P, r)
            y = z[axis] - x0
            x0, x1 = x0 + k0 * y, x1 + k1 * y  # x = x + K y
        P_sym, finite = _symmetrised(P)
        if not (math.isfinite(x0) and math.isfinite(x1) and finite):  # pragma: no cover - defensive
            x0, x1, P_sym = f_old[axis], fdot_old[axis], self._P0_sym
        return x0, x1, P_sym, n_gated

    def _axis_cov(self, P: bytes, model: _StepModel) -> _AxisCov:
        """filterpy's covariance step of one axis from the prior covariance with bytes ``P``: predict, then
        update with each channel of ``model`` present (see :class:`_AxisCov`).

        The gains and covariances do not depend on the measurements or the state, only on the prior
        covariance: for the nominal step they are memoised by the prior's exact bits (``model.memo``), so
        filterpy runs while the Riccati recursion moves (after start-up, a gated sample or a reset) and
        not once it has reached its fixed point, where every tick would recompute the same numbers."""
        memo = model.memo
        if memo is not None and (hit := memo.get(P)) is not None:
            return hit
        kf = self._kf
        kf.x = self._x0  # filterpy rebinds x and P, never writes into them
        kf.P = np.frombuffer(P, dtype=np.float64).reshape(2, 2)
        kf.predict(F=model.F, Q=model.Q)
        P_pred, p00_pred = kf.P.tobytes(), float(kf.P[0, 0])
        p = self.params
        P_post, p00 = P_pred, p00_pred
        s_ft = s_res = math.nan
        k0_ft = k1_ft = k0_res = k1_res = 0.0
        if model.has_ft:
            s_ft = p00 + p.r_ft_N2
            k0_ft, k1_ft, P_post, p00 = self._filterpy_update(P_post, p.r_ft_N2)
        if model.has_res:
            s_res = p00 + p.r_residual_N2
            k0_res, k1_res, P_post, p00 = self._filterpy_update(P_post, p.r_residual_N2)
        P_sym, finite = _symmetrised(P_post)
        P_stack = np.frombuffer(P_sym * 3, dtype=np.float64).reshape(3, 2, 2)  # read-only (bytes)
        result = _AxisCov(s_ft, k0_ft, k1_ft, s_res, k0_res, k1_res, P_sym, finite, P_stack, P_pred, p00_pred)
        if memo is not None:
            _memo_put(memo, P, result)
        return result

    def _filterpy_update(self, P: bytes, r: float) -> tuple[float, float, bytes, float]:
        """filterpy's gain (2 floats) and posterior covariance (bytes and [0, 0] element) of a scalar
        measurement of variance ``r`` on the covariance with bytes ``P``."""
        kf = self._kf
        kf.x = self._x0
        kf.P = np.frombuffer(P, dtype=np.float64).reshape(2, 2)
        kf.R = self._R[r]
        # z = 0 (a float: filterpy deep-copies z); the gain and covariance do not depend on it
        kf.update(0.0, H=kf.H)
        (k0,), (k1,) = kf.K.tolist()
        return k0, k1, kf.P.tobytes(), float(kf.P[0, 0])


# --------------------------------------------------------------------------------------------------
# Low-pass baseline


@dataclass(frozen=True)
class LowPassForceParams:
    """The paper's baseline: first-order low-pass filter on the F/T reading."""

    T_s: float = 0.5  # time constant (s)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.T_s) and self.T_s > 0.0):
            raise ValueError(f"T_s must be finite and > 0, got {self.T_s}")


@dataclass(frozen=True, eq=False)
class LowPassForceState:
    """Filter output and the last accepted input (held while measurements are missing)."""

    y_W: Vec  # N, (3,): filter output
    u_W: Vec  # N, (3,): last accepted input
    n_nonfinite: int = 0  # measurement vectors ignored because a component was NaN/inf

    @property
    def rejected(self) -> int:
        return self.n_nonfinite


class LowPassForceEstimator:
    """First-order LPF ẏ = (u − y)/T, exactly discretised; the residual measurement is ignored.

    Without a new measurement the filter keeps converging to the last accepted input (zero-order hold).
    """

    def __init__(self, T_s: float = 0.5) -> None:
        self.params = LowPassForceParams(T_s=T_s)
        self._c_dt, self._c = math.nan, math.nan  # the gain 1 − e^(−dt/T) of the last dt

    def init_state(self) -> LowPassForceState:
        return LowPassForceState(y_W=_frozen(np.zeros(3)), u_W=_frozen(np.zeros(3)))

    def step(
        self,
        state: LowPassForceState,
        ft_meas_W: ArrayLike | None,
        dt_s: float,
        residual_meas_W: ArrayLike | None = None,
    ) -> tuple[LowPassForceState, ForceEstimate]:
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
        z, bad = _finite_or_none(ft_meas_W)
        new_state, y, ydot = self.step_floats(state, z, bad, dt_s)
        return new_state, ForceEstimate(f_W=new_state.y_W, fdot_W=_frozen_floats(ydot))

    def step_floats(
        self, state: LowPassForceState, z: list[float] | None, n_bad: int, dt_s: float
    ) -> tuple[LowPassForceState, list[float], list[float]]:
        """:meth:`step` on a measurement already checked (3 finite floats or None): the new state, the
        output and its rate as floats (the state's ``y_W`` holds the same numbers, read-only)."""
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
        T = self.params.T_s
        if dt_s != self._c_dt:
            self._c_dt, self._c = dt_s, -math.expm1(-dt_s / T)
        c = self._c
        y0 = state.y_W.tolist()
        u = state.u_W.tolist() if z is None else z
        y = [y0[a] + c * (u[a] - y0[a]) for a in range(3)]
        new_state = _new_lowpass_state(
            _frozen_floats(y), state.u_W if z is None else _frozen_floats(u), state.n_nonfinite + n_bad
        )
        return new_state, y, [(u[a] - y[a]) / T for a in range(3)]


# --------------------------------------------------------------------------------------------------
# private helpers


def _inv_1x1(S: Vec) -> Vec:
    """Inverse of the 1 × 1 innovation covariance (the Kalman filter's ``inv``)."""
    return 1.0 / S


def _frozen(a: NDArray[Any]) -> NDArray[Any]:
    a = np.array(a)  # own copy
    a.flags.writeable = False
    return a


def _frozen_floats(values: list[float]) -> Vec:
    """A read-only float64 array of ``values`` (3 of them: over their bytes, the cheapest way numpy has)."""
    if len(values) == 3:
        return np.frombuffer(_V3.pack(*values))  # type: ignore[no-any-return]
    a = np.array(values, dtype=float)
    a.flags.writeable = False
    return a


_new_kalman_state = fast_constructor(KalmanForceState)
_new_lowpass_state = fast_constructor(LowPassForceState)
_V3 = struct.Struct("=3d")
_COV = struct.Struct("=4d")  # one axis' 2 × 2 covariance, C order
_NOT_GATED = ((0, 0, 0), (0, 0, 0))
_MEMO_MAX = 50_000  # entries per memo; a transient of the Riccati recursion takes a few hundred
# the Kalman estimators' covariance-step memos by model (nominal dt, q, R of F/T and residual) and channels
# present: the steps are pure functions of these and the prior covariance, so estimators share them
_AXIS_MEMOS: dict[tuple[float, float, float, float, bool, bool], dict[bytes, Any]] = {}


def _memo_put(memo: dict[Any, Any], key: Any, value: Any) -> None:
    if len(memo) >= _MEMO_MAX:
        memo.clear()
    memo[key] = value


def _symmetrised(P: bytes) -> tuple[bytes, bool]:
    """½ (P + Pᵀ) of the 2 × 2 covariance with bytes ``P``, as bytes, and whether P is finite. On floats:
    numpy's elementwise arithmetic, the same IEEE operations."""
    a00, a01, a10, a11 = _COV.unpack(P)
    s01 = 0.5 * (a01 + a10)
    return (_COV.pack(0.5 * (a00 + a00), s01, 0.5 * (a10 + a01), 0.5 * (a11 + a11)),
            math.isfinite(a00) and math.isfinite(a01) and math.isfinite(a10) and math.isfinite(a11))


def _agree(P_a: bytes, P_b: bytes, P_c: bytes) -> bool:
    """Whether the 2 × 2 covariances with bytes ``P_b`` and ``P_c`` agree with ``P_a`` elementwise to
    1e-9 relative to ``P_a``'s largest element (+ 1e-12 absolute); NaN never agrees."""
    a00, a01, a10, a11 = _COV.unpack(P_a)
    tol = 1e-12 + 1e-9 * max(abs(a00), abs(a01), abs(a10), abs(a11))
    for P in (P_b, P_c):
        b00, b01, b10, b11 = _COV.unpack(P)
        if not (abs(b00 - a00) <= tol and abs(b01 - a01) <= tol and abs(b10 - a10) <= tol
                and abs(b11 - a11) <= tol):
            return False
    return True


def _finite_or_none(meas: ArrayLike | None) -> tuple[list[float] | None, int]:
    """The measurement as 3 floats, or None if absent; the int is 1 if it was non-finite (then None)."""
    if meas is None:
        return None, 0
    z = np.asarray(meas, dtype=float).reshape(3).tolist()
    if not (math.isfinite(z[0]) and math.isfinite(z[1]) and math.isfinite(z[2])):
        return None, 1
    return z, 0
