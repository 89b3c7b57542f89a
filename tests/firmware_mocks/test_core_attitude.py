"""Attitude/rate cascade on a rigid body: convergence, tilt priority, anti-windup, rate response."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_mocks.core import quat
from firmware_mocks.core.attitude import (
    AttitudeParams,
    AttitudeState,
    attitude_rate_setpoint,
    attitude_step,
    rate_step,
)
from firmware_mocks.core.controller import ControllerParams, ControllerState, controller_step
from firmware_mocks.core.mixer import quad_x, thrust_newtons_to_norm

J = np.diag([0.03, 0.035, 0.05])
PARAMS = AttitudeParams(inertia_B=tuple(map(tuple, J)))  # type: ignore[arg-type]
DT_CTRL = 1.0 / 250.0
SUBSTEPS = 4  # plant at 1 kHz


def _angle_between(q1: np.ndarray, q2: np.ndarray) -> float:
    qe = quat.canonical(quat.multiply(quat.conjugate(q1), q2))
    return 2.0 * float(np.arctan2(np.linalg.norm(qe[1:]), qe[0]))


def _integrate(q: np.ndarray, omega: np.ndarray, torque: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Semi-implicit Euler of J ω̇ = τ − ω × Jω, q̇ = ½ q ⊗ (0, ω)."""
    omega = omega + dt * np.linalg.solve(J, torque - np.cross(omega, J @ omega))
    angle = float(np.linalg.norm(omega)) * dt
    dq = quat.from_axis_angle(omega, angle) if angle > 0 else np.array([1.0, 0, 0, 0])
    return quat.normalize(quat.multiply(q, dq)), omega


def test_rate_setpoint_is_classic_law_without_tilt_priority() -> None:
    p = AttitudeParams(yaw_weight=1.0, k_att=(4.0, 5.0, 3.0), max_rate_rad_s=(100.0, 100.0, 100.0))
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = quat.normalize(rng.normal(size=4))
        qd = quat.normalize(rng.normal(size=4))
        qe = quat.canonical(quat.multiply(quat.conjugate(q), qd))
        expected = 2.0 * np.array([4.0, 5.0, 3.0]) * qe[1:]
        np.testing.assert_allclose(attitude_rate_setpoint(q, qd, float("nan"), p), expected, atol=1e-9)


def test_small_errors_see_nominal_gains_whatever_the_yaw_weight() -> None:
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for w in (0.2, 0.5, 1.0):
        p = AttitudeParams(yaw_weight=w, k_att=(6.0, 6.0, 3.0))
        for axis, k in ((0, 6.0), (1, 6.0), (2, 3.0)):
            e = np.zeros(3)
            e[axis] = 1.0
            r = attitude_rate_setpoint(q, quat.from_axis_angle(e, 0.01), float("nan"), p)
            assert r[axis] == pytest.approx(k * 0.01, rel=1e-3)


def test_tilt_is_prioritised_over_yaw() -> None:
    """With a large yaw error the roll/pitch rates point along the direct tilt (thrust-axis) path."""
    q = quat.from_euler_zyx(np.radians(5.0), np.radians(-5.0), 0.3)
    qd = quat.from_euler_zyx(np.radians(40.0), 0.0, 0.3 + np.radians(120.0))
    r_now, r_des = quat.to_rotation_matrix(q), quat.to_rotation_matrix(qd)
    tilt_axis_B = r_now.T @ np.cross(r_now[:, 2], r_des[:, 2])
    big = (100.0, 100.0, 100.0)

    def misalignment(w: float) -> float:
        r = attitude_rate_setpoint(q, qd, float("nan"), AttitudeParams(yaw_weight=w, max_rate_rad_s=big))
        c = r[:2] @ tilt_axis_B[:2] / (np.linalg.norm(r[:2]) * np.linalg.norm(tilt_axis_B[:2]))
        return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))

    assert misalignment(0.2) < 15.0
    assert misalignment(1.0) > 30.0
    assert misalignment(0.2) < misalignment(0.5) < misalignment(1.0)


def test_yaw_rate_feed_forward_and_limits() -> None:
    q = quat.from_euler_zyx(0.0, 0.0, 1.0)
    r = attitude_rate_setpoint(q, q, 0.5, PARAMS)
    np.testing.assert_allclose(r, [0.0, 0.0, 0.5], atol=1e-12)
    r = attitude_rate_setpoint(q, q, 50.0, PARAMS)
    assert r[2] == pytest.approx(PARAMS.max_rate_rad_s[2])
    # rolled 90°: world-down yaw rate appears on body y (FRD: z_W = −y_B after +90° roll... sign check)
    q_roll = quat.from_euler_zyx(np.pi / 2, 0.0, 0.0)
    r = attitude_rate_setpoint(q_roll, q_roll, 0.5, PARAMS)
    down_in_body = quat.to_rotation_matrix(q_roll).T @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(r, 0.5 * down_in_body, atol=1e-12)


def test_invalid_quaternion_gives_zero_rate_setpoint() -> None:
    q = np.array([1.0, 0.0, 0.0, 0.0])
    assert np.all(attitude_rate_setpoint(q, [np.nan, 0, 0, 0], 0.0, PARAMS) == 0.0)
    assert np.all(attitude_rate_setpoint([0.0, 0, 0, 0], q, 0.0, PARAMS) == 0.0)


def test_attitude_loop_converges_from_tilt_and_yaw_error() -> None:
    q = quat.from_euler_zyx(np.radians(30.0), np.radians(-10.0), 0.0)
    omega = np.zeros(3)
    q_sp = quat.from_euler_zyx(0.0, 0.0, np.radians(60.0))
    state = AttitudeState()
    errors = []
    for _ in range(int(3.0 / DT_CTRL)):
        state, torque, _ = attitude_step(state, q, omega, q_sp, float("nan"), False, PARAMS, DT_CTRL)
        for _ in range(SUBSTEPS):
            q, omega = _integrate(q, omega, torque, DT_CTRL / SUBSTEPS)
        errors.append(_angle_between(q, q_sp))
    assert errors[-1] < np.radians(0.5)
    assert np.linalg.norm(omega) < 0.01
    # well damped: once within 5°, never back out past 8°
    first_in = next(i for i, e in enumerate(errors) if e < np.radians(5.0))
    assert max(errors[first_in:]) < np.radians(8.0)
    assert first_in * DT_CTRL < 1.5


def test_full_core_with_mixer_holds_attitude_and_rejects_disturbance() -> None:
    geom = quad_x(arm_length_m=0.25, max_thrust_per_rotor_N=15.0, curve_frac=0.3)
    params = ControllerParams(attitude=PARAMS, geometry=geom)
    state = ControllerState()
    q = quat.from_euler_zyx(np.radians(20.0), 0.0, 0.0)
    omega = np.zeros(3)
    q_sp = np.array([1.0, 0.0, 0.0, 0.0])
    thrust_norm = thrust_newtons_to_norm(28.0, geom)
    disturbance = np.array([0.15, -0.1, 0.02])  # N·m, e.g. an off-centre payload
    for _ in range(int(8.0 / DT_CTRL)):
        state, out = controller_step(state, q, omega, thrust_norm, params, DT_CTRL, q_sp=q_sp)
        torque = geom.wrench(out.rotor_thrusts_N)[1:] + disturbance
        for _ in range(SUBSTEPS):
            q, omega = _integrate(q, omega, torque, DT_CTRL / SUBSTEPS)
    assert _angle_between(q, q_sp) < np.radians(0.2)  # integrator removed the offset
    assert geom.wrench(out.rotor_thrusts_N)[0] == pytest.approx(28.0, rel=1e-6)
    np.testing.assert_allclose(PARAMS.inertia @ state.attitude.integrator, -disturbance, atol=3e-3)


def test_rate_step_response() -> None:
    omega = np.zeros(3)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    state = AttitudeState()
    sp = np.array([1.0, -0.5, 0.3])
    trace = []
    for _ in range(int(3.0 / DT_CTRL)):
        state, torque = rate_step(state, omega, sp, False, PARAMS, DT_CTRL)
        for _ in range(SUBSTEPS):
            q, omega = _integrate(q, omega, torque, DT_CTRL / SUBSTEPS)
        trace.append(omega.copy())
    trace_a = np.array(trace)
    np.testing.assert_allclose(trace_a[-1], sp, atol=0.01)  # integral action: no offset
    # roll: first-order-like, (1 + Kd)/Kp ≈ 52 ms time constant → ≥ 63 % after ~0.08 s
    assert trace_a[int(0.08 / DT_CTRL), 0] > 0.63
    assert np.max(trace_a[:, 0]) < 1.15  # little overshoot


def test_anti_windup_under_saturation() -> None:
    state = AttitudeState()
    omega = np.zeros(3)
    sp = np.array([2.0, -2.0, 1.0])
    # Saturated from the start: the integrator must not grow at all.
    for _ in range(500):
        state, _ = rate_step(state, omega, sp, True, PARAMS, DT_CTRL)
    np.testing.assert_allclose(state.integrator, 0.0)
    # Not saturated: grows, but stays within its clamp.
    for _ in range(5000):
        state, _ = rate_step(state, omega, sp, False, PARAMS, DT_CTRL)
    np.testing.assert_allclose(np.abs(state.integrator), PARAMS.rate_int_limit)
    # Saturated with the error reversed: unwinding is still allowed.
    before = state.integrator.copy()
    state, _ = rate_step(state, omega, -sp, True, PARAMS, DT_CTRL)
    assert np.all(np.abs(state.integrator) < np.abs(before))


def test_saturated_core_keeps_integrator_bounded() -> None:
    """Impossible demand through the full core: the mixer saturates and the integrator stays put."""
    geom = quad_x(max_thrust_per_rotor_N=15.0)
    params = ControllerParams(attitude=PARAMS, geometry=geom)
    state = ControllerState()
    q = np.array([1.0, 0.0, 0.0, 0.0])
    omega = np.zeros(3)
    # Vehicle is held (omega stays 0) while a huge yaw rate is demanded at full thrust.
    ints = []
    for _ in range(1000):
        state, out = controller_step(state, q, omega, 1.0, params, DT_CTRL, rate_sp_B=(0.0, 0.0, 3.0))
        ints.append(state.attitude.integrator[2])
    assert out.saturated
    assert max(ints) <= ints[0] + 1e-12  # froze after the first (unsaturated-flag) step


def test_rate_step_rejects_non_finite() -> None:
    state = AttitudeState()
    s2, tau = rate_step(state, [np.nan, 0, 0], [0, 0, 0], False, PARAMS, DT_CTRL)
    assert s2 is state and np.all(tau == 0.0)
    s2, tau = rate_step(state, [0, 0, 0], [np.inf, 0, 0], False, PARAMS, DT_CTRL)
    assert s2 is state and np.all(tau == 0.0)
    s2, tau = rate_step(state, [0, 0, 0], [0, 0, 0], False, PARAMS, 0.0)
    assert s2 is state and np.all(tau == 0.0)


def test_params_validation() -> None:
    with pytest.raises(ValueError):
        AttitudeParams(yaw_weight=0.0)
    with pytest.raises(ValueError):
        AttitudeParams(rate_p=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError):
        AttitudeParams(inertia_B=((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0)))
