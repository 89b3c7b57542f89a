"""Force estimators: analytic oracles (DARE gain, LPF step response) and the contact-profile benchmark."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import scipy.linalg

from qmhil.estimation import (
    ForceEstimator,
    KalmanForceEstimator,
    KalmanForceParams,
    KalmanForceState,
    LowPassForceEstimator,
    LowPassForceState,
    constant_rate_model,
)

DT_S = 0.005  # 200 Hz, the F/T rate of the paper's simulation
SIGMA_N = 0.2  # the paper's N(0, 0.04)
H = np.array([[1.0, 0.0]])
Q_LOW_NOISE = 1e-5  # the Kalman tuning that matches the LPF's noise (module docstring)


def _run(
    est: ForceEstimator[Any], z: np.ndarray, dt_s: float = DT_S, residual: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, Any]:
    state = est.init_state()
    f = np.empty_like(z)
    fdot = np.empty_like(z)
    for k in range(z.shape[0]):
        r = None if residual is None else residual[k]
        state, out = est.step(state, z[k], dt_s, r)
        f[k], fdot[k] = out.f_W, out.fdot_W
    return f, fdot, state


def _contact_profile(t: np.ndarray) -> np.ndarray:
    """Ramp of the push force, then a contact at t = 2.5 s (the paper's Fig. 4 scenario, synthetic)."""
    f = np.zeros((t.size, 3))
    f[:, 1] = 2.0 * np.clip((t - 0.5) / 1.5, 0.0, 1.0) + np.where(t >= 2.5, 3.0, 0.0)
    f[:, 2] = np.where(t >= 2.5, -1.5, 0.0)
    return f


def _dare_gain(q: float, r: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    F, Q = constant_rate_model(dt_s, q)
    P_prior = scipy.linalg.solve_discrete_are(F.T, H.T, Q, np.array([[r]]))
    K = P_prior @ H.T / (P_prior[0, 0] + r)
    P_post = (np.eye(2) - K @ H) @ P_prior
    return K.ravel(), P_post


def _steady_noise_var(q: float, r: float, dt_s: float) -> float:
    """Variance of the KF's f output for white measurement noise in steady state (Lyapunov)."""
    F, _ = constant_rate_model(dt_s, q)
    K, _ = _dare_gain(q, r, dt_s)
    K = K.reshape(2, 1)
    A = (np.eye(2) - K @ H) @ F
    X = scipy.linalg.solve_discrete_lyapunov(A, r * (K @ K.T))
    return float(X[0, 0])


def _lpf_noise_var(T_s: float, r: float, dt_s: float) -> float:
    a = -np.expm1(-dt_s / T_s)
    return r * a / (2.0 - a)


ESTIMATORS: list[Callable[[], ForceEstimator[Any]]] = [KalmanForceEstimator, LowPassForceEstimator]


# --- analytic oracles ----------------------------------------------------------------------------


@pytest.mark.parametrize(("q", "dt_s"), [(1e-3, DT_S), (1.0, DT_S), (10.0, DT_S), (1.0, 0.01)])
def test_kalman_steady_state_gain_equals_dare(q: float, dt_s: float) -> None:
    est = KalmanForceEstimator(KalmanForceParams(q_N2_s3=q))
    state = est.init_state()
    for _ in range(3000):
        state, _ = est.step(state, np.zeros(3), dt_s)
    K_dare, P_post_dare = _dare_gain(q, 0.04, dt_s)
    for axis in range(3):
        np.testing.assert_allclose(state.P[axis], P_post_dare, rtol=1e-9, atol=1e-12)
    # The gain itself, read off the filter's response to a small innovation from x = 0.
    delta = 1e-3 * np.array([1.0, -2.0, 3.0])
    _, out = est.step(state, delta, dt_s)
    np.testing.assert_allclose(out.f_W / delta, K_dare[0], atol=1e-6)
    np.testing.assert_allclose(out.fdot_W / delta, K_dare[1], atol=1e-6)


def test_fused_residual_equals_one_measurement_with_combined_variance() -> None:
    # Two scalar measurements of f fused in sequence = one with R_eff = (1/R1 + 1/R2)^-1.
    params = KalmanForceParams(q_N2_s3=1.0, r_ft_N2=0.04, r_residual_N2=0.25)
    est = KalmanForceEstimator(params)
    state = est.init_state()
    for _ in range(3000):
        state, _ = est.step(state, np.zeros(3), DT_S, np.zeros(3))
    r_eff = 1.0 / (1.0 / 0.04 + 1.0 / 0.25)
    _, P_post = _dare_gain(1.0, r_eff, DT_S)
    np.testing.assert_allclose(state.P[0], P_post, rtol=1e-9, atol=1e-12)
    _, P_ft_only = _dare_gain(1.0, 0.04, DT_S)
    assert state.P[0][0, 0] < P_ft_only[0, 0]


def test_lowpass_step_response_is_one_minus_exp() -> None:
    T = 0.5
    est = LowPassForceEstimator(T_s=T)
    rng = np.random.default_rng(4)
    dts = rng.uniform(0.001, 0.02, size=300)  # exact discretisation: any step sequence lands on the curve
    state = est.init_state()
    t = 0.0
    for dt in dts:
        state, out = est.step(state, np.ones(3), float(dt))
        t += float(dt)
        np.testing.assert_allclose(out.f_W, 1.0 - np.exp(-t / T), rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(out.fdot_W, np.exp(-t / T) / T, rtol=0.0, atol=1e-11)


def test_kalman_low_noise_tuning_is_quieter_than_lpf_analytically() -> None:
    var_lpf = _lpf_noise_var(0.5, 0.04, DT_S)
    assert _steady_noise_var(Q_LOW_NOISE, 0.04, DT_S) <= 0.6 * var_lpf  # (0.0100 / 0.0141)² = 0.50
    # The default tuning trades noise for bandwidth (module docstring): documented, not hidden.
    assert _steady_noise_var(KalmanForceParams().q_N2_s3, 0.04, DT_S) > var_lpf


# --- the contact profile ---------------------------------------------------------------------------


def _contact_case(seed: int, t_end_s: float = 12.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = DT_S * np.arange(1, int(round(t_end_s / DT_S)) + 1)
    truth = _contact_profile(t)
    z = truth + np.random.default_rng(seed).normal(0.0, SIGMA_N, truth.shape)
    return t, truth, z


def test_kalman_beats_lpf_on_contact_profile_at_no_more_noise() -> None:
    rms_ratio = []
    var_kf, var_lp = [], []
    for seed in (1, 2, 3):
        t, truth, z = _contact_case(seed)
        f_kf, _, _ = _run(KalmanForceEstimator(KalmanForceParams(q_N2_s3=Q_LOW_NOISE)), z)
        f_lp, _, _ = _run(LowPassForceEstimator(0.5), z)
        rms_kf = np.sqrt(np.mean((f_kf - truth) ** 2))
        rms_lp = np.sqrt(np.mean((f_lp - truth) ** 2))
        rms_ratio.append(rms_kf / rms_lp)
        flat = t > 6.0  # 3.5 s after the contact: both filters in steady state
        var_kf.append(np.var(f_kf[flat] - truth[flat], axis=0))
        var_lp.append(np.var(f_lp[flat] - truth[flat], axis=0))
    # Measured: RMS ratio 0.21-0.27, noise-variance ratio ~0.4 (pooled over 3 seeds x 3 axes).
    assert max(rms_ratio) <= 0.4
    assert np.mean(var_kf) <= 0.75 * np.mean(var_lp)


def test_default_kalman_beats_lpf_rms_on_contact_profile() -> None:
    t, truth, z = _contact_case(1)
    f_kf, _, _ = _run(KalmanForceEstimator(), z)
    f_lp, _, _ = _run(LowPassForceEstimator(0.5), z)
    ratio = np.sqrt(np.mean((f_kf - truth) ** 2)) / np.sqrt(np.mean((f_lp - truth) ** 2))
    assert ratio <= 0.5  # measured ~0.27


def test_default_kalman_tracks_curved_profile_and_its_rate() -> None:
    t = DT_S * np.arange(1, 2001)
    truth = np.stack([np.sin(2 * np.pi * 0.2 * t), np.cos(2 * np.pi * 0.2 * t), 0.5 * np.ones_like(t)], 1)
    truth_rate = np.gradient(truth, DT_S, axis=0)
    z = truth + np.random.default_rng(5).normal(0.0, SIGMA_N, truth.shape)
    f_kf, fd_kf, _ = _run(KalmanForceEstimator(), z)
    f_lp, fd_lp, _ = _run(LowPassForceEstimator(0.5), z)
    late = t > 1.0
    rms = lambda e: float(np.sqrt(np.mean(e[late] ** 2)))  # noqa: E731
    assert rms(f_kf - truth) <= 0.25 * rms(f_lp - truth)
    assert rms(fd_kf - truth_rate) <= 0.8 * rms(fd_lp - truth_rate)


def test_contact_step_is_reacquired_quickly() -> None:
    t = DT_S * np.arange(1, 801)
    truth = np.where(t[:, None] >= 2.0, np.array([3.0, -4.0, 0.0]), 0.0)
    z = truth + np.random.default_rng(6).normal(0.0, SIGMA_N, truth.shape)
    f, _, state = _run(KalmanForceEstimator(), z)
    k_step = int(np.argmax(t >= 2.0))
    n = KalmanForceParams().reacquire_after_n
    assert np.all(np.abs(f[k_step + n + 5] - truth[-1]) < 0.5)
    assert np.all(np.abs(f[k_step + 60 :] - truth[k_step + 60 :]) < 0.25)
    assert state.n_gated <= 2 * (n - 1) + 5  # the stepped axes' gated samples, and little else


# --- robustness --------------------------------------------------------------------------------


def test_single_spike_is_gated_and_changes_nothing() -> None:
    t = DT_S * np.arange(1, 601)
    truth = np.tile([1.0, -0.5, 2.0], (t.size, 1))
    z = truth + np.random.default_rng(8).normal(0.0, SIGMA_N, truth.shape)
    k_spike = 400
    z_spike = z.copy()
    z_spike[k_spike, 0] += 50.0
    est = KalmanForceEstimator()
    f_spike, _, s_spike = _run(est, z_spike)
    # Reference: the same run with the spiking axis' sample absent (predict only on x, updates on y, z).
    state = est.init_state()
    f_ref = np.empty_like(z)
    for k in range(z.shape[0]):
        if k == k_spike:
            f_ref[k] = f_spike[k]
            state, _ = est.step(state, z_spike[k], DT_S)
            continue
        state, out = est.step(state, z[k], DT_S)
        f_ref[k] = out.f_W
    np.testing.assert_array_equal(f_spike, f_ref)
    assert s_spike.n_gated == 1
    assert abs(f_spike[k_spike, 0] - f_spike[k_spike - 1, 0]) < 0.05
    # The LPF, for contrast, is yanked by 50 N x (1 - e^(-dt/T)) ~ 0.5 N.
    f_lp, _, _ = _run(LowPassForceEstimator(0.5), z_spike)
    assert f_lp[k_spike, 0] - f_lp[k_spike - 1, 0] > 0.4


@pytest.mark.parametrize("make", ESTIMATORS)
def test_nonfinite_and_missing_measurements_never_give_nan(make: Callable[[], ForceEstimator[Any]]) -> None:
    est = make()
    state = est.init_state()
    rng = np.random.default_rng(9)
    bad_inputs: list[Any] = [
        np.array([np.nan, 0.0, 0.0]),
        np.array([np.inf, -np.inf, 1.0]),
        [np.nan] * 3,
    ]
    n_bad = 0
    for k in range(400):
        if k % 7 == 3:
            meas: Any = bad_inputs[k % 3]
            n_bad += 1
        elif k % 11 == 5:
            meas = None
        else:
            meas = np.array([1.0, 2.0, 3.0]) + rng.normal(0.0, SIGMA_N, 3)
        state, out = est.step(state, meas, DT_S, np.array([np.nan, 0.0, 0.0]) if k % 13 == 0 else None)
        assert np.all(np.isfinite(out.f_W)) and np.all(np.isfinite(out.fdot_W))
    n_bad_residual = 31 if isinstance(state, KalmanForceState) else 0  # the LPF ignores the residual
    assert state.n_nonfinite == n_bad + n_bad_residual
    assert state.rejected >= state.n_nonfinite
    np.testing.assert_allclose(out.f_W, [1.0, 2.0, 3.0], atol=0.3)


@pytest.mark.parametrize("make", ESTIMATORS)
def test_step_is_pure_and_states_are_read_only(make: Callable[[], ForceEstimator[Any]]) -> None:
    est = make()
    s0 = est.init_state()
    s1, _ = est.step(s0, np.array([0.3, -0.2, 1.0]), DT_S)
    s2a, out_a = est.step(s1, np.array([0.5, 0.1, 0.9]), DT_S)
    s2b, out_b = est.step(s1, np.array([0.5, 0.1, 0.9]), DT_S)
    np.testing.assert_array_equal(out_a.f_W, out_b.f_W)
    np.testing.assert_array_equal(out_a.fdot_W, out_b.fdot_W)
    arrays = [v for v in vars(s2a).values() if isinstance(v, np.ndarray)]
    assert arrays and all(not a.flags.writeable for a in arrays)
    with pytest.raises(ValueError):
        arrays[0][...] = 0.0


@pytest.mark.parametrize("make", ESTIMATORS)
def test_missing_measurement_predicts_only(make: Callable[[], ForceEstimator[Any]]) -> None:
    est = make()
    state = est.init_state()
    for _ in range(2000):
        state, out = est.step(state, np.array([1.0, 2.0, -1.0]), DT_S)
    np.testing.assert_allclose(out.f_W, [1.0, 2.0, -1.0], atol=1e-6)
    state, out = est.step(state, None, DT_S)
    np.testing.assert_allclose(out.f_W, [1.0, 2.0, -1.0], atol=1e-6)


def test_deterministic_given_seed() -> None:
    _, _, z1 = _contact_case(11, t_end_s=3.0)
    _, _, z2 = _contact_case(11, t_end_s=3.0)
    a = _run(KalmanForceEstimator(), z1)
    b = _run(KalmanForceEstimator(), z2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2].n_gated == b[2].n_gated


def test_residual_only_converges() -> None:
    t = DT_S * np.arange(1, 1201)
    truth = np.tile([0.5, -1.0, 2.0], (t.size, 1))
    rng = np.random.default_rng(12)
    residual = truth + rng.normal(0.0, 1.0, truth.shape)
    est = KalmanForceEstimator(KalmanForceParams(r_residual_N2=1.0))
    state = est.init_state()
    for k in range(t.size):
        state, out = est.step(state, None, DT_S, residual[k])
    np.testing.assert_allclose(out.f_W, truth[-1], atol=0.3)


def test_bad_parameters_and_dt_are_refused() -> None:
    with pytest.raises(ValueError):
        KalmanForceParams(q_N2_s3=-1.0)
    with pytest.raises(ValueError):
        KalmanForceParams(reacquire_after_n=0)
    with pytest.raises(ValueError):
        LowPassForceEstimator(T_s=0.0)
    est = KalmanForceEstimator()
    with pytest.raises(ValueError):
        est.step(est.init_state(), np.zeros(3), float("nan"))
    lp = LowPassForceEstimator()
    state: LowPassForceState = lp.init_state()
    with pytest.raises(ValueError):
        lp.step(state, np.zeros(3), -1.0)


def test_kalman_is_filterpys_filter_per_axis_through_gating_resets_and_memoised_steps():
    # Reference: one plain filterpy KalmanFilter per axis, driven the textbook way (predict, gate on the
    # innovation, reset P after reacquire_after_n gated samples in a row, update). The estimator shares
    # one covariance step between the axes and memoises filterpy's covariance results; neither may change
    # a number beyond rounding and the sharing rule (the axes share again once their covariances agree to
    # 1e-9, relative). Spikes make the axes' covariances differ and re-converge.
    from filterpy.kalman import KalmanFilter

    params = KalmanForceParams(q_N2_s3=50.0)
    est = KalmanForceEstimator(params)
    F, Q = constant_rate_model(DT_S, params.q_N2_s3)
    P0 = np.diag([params.p0_f_N2, params.p0_fdot_N2_s2])
    refs = []
    for _ in range(3):
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.x, kf.P, kf.F, kf.Q, kf.H, kf.R = np.zeros((2, 1)), P0.copy(), F, Q, H, np.array([[params.r_ft_N2]])
        refs.append(kf)
    in_row = [0, 0, 0]
    rng = np.random.default_rng(3)
    state = est.init_state()
    for k in range(1500):
        z = rng.normal(0.0, SIGMA_N, 3) + np.array([1.0, -2.0, 0.5])
        if rng.random() < 0.03:
            z[rng.integers(3)] += rng.choice([-1.0, 1.0]) * 5.0  # a spike some axis gates
        if 700 <= k < 710:
            z[1] += 4.0  # a step: gated, then re-acquired with a reset
        state, out = est.step(state, z, DT_S)
        for axis, kf in enumerate(refs):
            kf.predict()
            innovation = z[axis] - kf.x[0, 0]
            if innovation**2 / (kf.P[0, 0] + params.r_ft_N2) > params.gate_nis:
                in_row[axis] += 1
                if in_row[axis] < params.reacquire_after_n:
                    continue
                kf.P = P0.copy()
            in_row[axis] = 0
            kf.update(np.array([[z[axis]]]))
        expected = np.array([kf.x[0, 0] for kf in refs])
        np.testing.assert_allclose(out.f_W, expected, rtol=0.0, atol=1e-7)
        np.testing.assert_allclose(out.fdot_W, [kf.x[1, 0] for kf in refs], rtol=0.0, atol=1e-5)
        for axis, kf in enumerate(refs):
            np.testing.assert_allclose(state.P[axis], kf.P, rtol=1e-8, atol=1e-8)
    assert state.n_gated > 0
