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
mutable): its x and P are overwritten from the state before every use and read back afterwards, so
calls with the same arguments give the same result. One estimator instance is not thread-safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from numpy.typing import ArrayLike, NDArray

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


class KalmanForceEstimator:
    """Kalman force estimator; holds only its parameters (and a filterpy scratch filter)."""

    def __init__(self, params: KalmanForceParams | None = None) -> None:
        self.params = params if params is not None else KalmanForceParams()
        self._F_nominal, self._Q_nominal = constant_rate_model(self.params.dt_nominal_s, self.params.q_N2_s3)
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.H = np.array([[1.0, 0.0]])
        kf.F = self._F_nominal.copy()
        kf.Q = self._Q_nominal.copy()
        kf.R = np.array([[self.params.r_ft_N2]])
        # the measurement is scalar per axis: S is 1 × 1 and its inverse the reciprocal (np.linalg.inv
        # of a 1 × 1 gives the same number, through LAPACK); filterpy lets the inverse be replaced
        kf.inv = _inv_1x1
        self._kf = kf
        # constant matrices, built once instead of at every step (R as filterpy would build it from a scalar)
        p = self.params
        self._P0 = np.diag([p.p0_f_N2, p.p0_fdot_N2_s2])
        self._R = {p.r_ft_N2: np.eye(1) * p.r_ft_N2, p.r_residual_N2: np.eye(1) * p.r_residual_N2}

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
        p = self.params
        if math.isclose(dt_s, p.dt_nominal_s, rel_tol=1e-9, abs_tol=0.0):
            F, Q = self._F_nominal, self._Q_nominal
        else:
            F, Q = constant_rate_model(dt_s, p.q_N2_s3)

        n_nonfinite = state.n_nonfinite
        z_ft, bad = _finite_or_none(ft_meas_W)
        n_nonfinite += bad
        z_res, bad = _finite_or_none(residual_meas_W)
        n_nonfinite += bad

        P0 = self._P0
        R_of = self._R
        kf = self._kf
        fast = self._shared_covariance_step(state, F, Q, z_ft, z_res, n_nonfinite)
        if fast is not None:
            return fast
        f_new = np.empty(3)
        fdot_new = np.empty(3)
        P_new = np.empty((3, 2, 2))
        gated_in_row = np.array(state.gated_in_row, dtype=np.int64)
        n_gated = state.n_gated
        for axis in range(3):
            kf.x = np.array([[state.f_W[axis]], [state.fdot_W[axis]]])
            kf.P = np.array(state.P[axis], dtype=float)
            kf.predict(F=F, Q=Q)
            for channel, (z, r) in enumerate(((z_ft, p.r_ft_N2), (z_res, p.r_residual_N2))):
                if z is None:
                    continue
                innovation = float(z[axis] - kf.x[0, 0])
                s = float(kf.P[0, 0]) + r
                if p.gate_nis is not None and innovation * innovation / s > p.gate_nis:
                    gated_in_row[channel, axis] += 1
                    if gated_in_row[channel, axis] < p.reacquire_after_n:
                        n_gated += 1
                        continue
                    # The gate has fired too often in a row: the force has changed, not spiked.
                    kf.P = P0.copy()
                gated_in_row[channel, axis] = 0
                # R and H passed: filterpy then takes z as the (1, 1) column it is (no reshape, no eye(1) * r)
                kf.update(np.array([[z[axis]]]), R=R_of[r], H=kf.H)
            x = np.asarray(kf.x, dtype=float).reshape(2)
            P_axis = np.asarray(kf.P, dtype=float)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P_axis))):  # pragma: no cover - defensive
                x = np.array([state.f_W[axis], state.fdot_W[axis]])
                P_axis = P0.copy()
            f_new[axis], fdot_new[axis] = x
            P_new[axis] = 0.5 * (P_axis + P_axis.T)

        new_state = KalmanForceState(
            f_W=_frozen(f_new),
            fdot_W=_frozen(fdot_new),
            P=_frozen(P_new),
            gated_in_row=_frozen(gated_in_row),
            n_nonfinite=n_nonfinite,
            n_gated=n_gated,
        )
        return new_state, ForceEstimate(f_W=_frozen(f_new.copy()), fdot_W=_frozen(fdot_new.copy()))


    def _shared_covariance_step(
        self,
        state: KalmanForceState,
        F: Vec,
        Q: Vec,
        z_ft: Vec | None,
        z_res: Vec | None,
        n_nonfinite: int,
    ) -> tuple[KalmanForceState, ForceEstimate] | None:
        """The common case in one filterpy predict/update: the three axes share one model, one R and
        (while no axis has been gated) one covariance, so one gain serves all three. Returns None when
        an axis needs the per-axis path (gating, a reset, or diverged covariances)."""
        p = self.params
        P_all = state.P
        # after a gated sample the axes' covariances differ, then re-converge along the same Riccati
        # recursion: share again once they agree to 1e-9 (relative)
        tol = 1e-12 + 1e-9 * float(np.abs(P_all[0]).max())
        shared = float(np.abs(P_all[1:] - P_all[0]).max()) <= tol
        if np.any(state.gated_in_row) or not shared:
            return None
        kf = self._kf
        kf.x = np.array([[state.f_W[0]], [state.fdot_W[0]]])
        kf.P = np.array(P_all[0], dtype=float)
        kf.predict(F=F, Q=Q)
        X = F @ np.vstack([state.f_W, state.fdot_W])  # 2 × 3, the predicted state of every axis
        for z, r in ((z_ft, p.r_ft_N2), (z_res, p.r_residual_N2)):
            if z is None:
                continue
            innov = z - X[0]
            s_cov = float(kf.P[0, 0]) + r
            if p.gate_nis is not None and float(np.max(innov * innov)) / s_cov > p.gate_nis:
                return None
            kf.x = np.array([[X[0, 0]], [X[1, 0]]])
            kf.update(np.array([[z[0]]]), R=self._R[r], H=kf.H)
            K = np.asarray(kf.K, dtype=float).reshape(2, 1)
            X = X + K @ innov.reshape(1, 3)
        P_axis = np.asarray(kf.P, dtype=float)
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(P_axis))):  # pragma: no cover - defensive
            return None
        P_axis = 0.5 * (P_axis + P_axis.T)
        f_new, fdot_new = X[0].copy(), X[1].copy()
        new_state = KalmanForceState(
            f_W=_frozen(f_new),
            fdot_W=_frozen(fdot_new),
            P=_frozen(np.stack([P_axis, P_axis, P_axis])),
            gated_in_row=state.gated_in_row,
            n_nonfinite=n_nonfinite,
            n_gated=state.n_gated,
        )
        return new_state, ForceEstimate(f_W=_frozen(f_new.copy()), fdot_W=_frozen(fdot_new.copy()))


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
        T = self.params.T_s
        z, bad = _finite_or_none(ft_meas_W)
        u = state.u_W if z is None else z
        y = state.y_W + (-math.expm1(-dt_s / T)) * (u - state.y_W)
        new_state = LowPassForceState(
            y_W=_frozen(y), u_W=_frozen(u.copy()), n_nonfinite=state.n_nonfinite + bad
        )
        return new_state, ForceEstimate(f_W=_frozen(y.copy()), fdot_W=_frozen((u - y) / T))


# --------------------------------------------------------------------------------------------------
# private helpers


def _inv_1x1(S: Vec) -> Vec:
    """Inverse of the 1 × 1 innovation covariance (the Kalman filter's ``inv``)."""
    return 1.0 / S


def _frozen(a: NDArray[Any]) -> NDArray[Any]:
    a = np.array(a)  # own copy
    a.flags.writeable = False
    return a


def _finite_or_none(meas: ArrayLike | None) -> tuple[Vec | None, int]:
    """The measurement as a (3,) float array, or None if absent; the int is 1 if it was non-finite."""
    if meas is None:
        return None, 0
    z = np.asarray(meas, dtype=float).reshape(3)
    if not np.all(np.isfinite(z)):
        return None, 1
    return z, 0
