"""Reference trajectories: continuity (numeric derivatives), endpoints, circle geometry, factory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qmhil.behavior import (
    ObjectReference,
    Trajectory,
    circle,
    hold,
    line,
    make_trajectory,
    min_jerk,
    waypoints,
)
from qmhil.rotations import quat_to_rot, vee

H_S = 1e-5  # central-difference step


def _q_axis_angle(axis: list[float], angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    return np.concatenate(([math.cos(angle / 2)], math.sin(angle / 2) * a))


def _check_derivatives(traj: Trajectory, times: np.ndarray, scale: float) -> None:
    for t in times:
        r = traj(float(t))
        rp, rm = traj(float(t) + H_S), traj(float(t) - H_S)
        np.testing.assert_allclose(
            (rp.p_W - rm.p_W) / (2 * H_S), r.v_W, atol=1e-6 * scale, err_msg=f"v at {t}"
        )
        np.testing.assert_allclose(
            (rp.v_W - rm.v_W) / (2 * H_S), r.a_W, atol=1e-5 * scale, err_msg=f"a at {t}"
        )
        # ω_W from the attitude: Ṙ Rᵀ = [ω_W]×
        R_dot = (quat_to_rot(rp.q_W_O) - quat_to_rot(rm.q_W_O)) / (2 * H_S)
        omega_num = vee(R_dot @ quat_to_rot(r.q_W_O).T)
        np.testing.assert_allclose(omega_num, r.omega_W, atol=1e-6, err_msg=f"omega at {t}")
        assert abs(np.linalg.norm(r.q_W_O) - 1.0) < 1e-12


def _check_c2_at(traj: Trajectory, t: float) -> None:
    """Velocity and acceleration are continuous across t (left and right limits agree)."""
    eps = 1e-9
    left, right = traj(t - eps), traj(t + eps)
    np.testing.assert_allclose(left.p_W, right.p_W, atol=1e-8)
    np.testing.assert_allclose(left.v_W, right.v_W, atol=1e-6)
    np.testing.assert_allclose(left.a_W, right.a_W, atol=1e-5)


def test_min_jerk_profile() -> None:
    assert min_jerk(0.0) == (0.0, 0.0, 0.0)
    assert min_jerk(1.0) == (1.0, 0.0, 0.0)
    s, ds, dds = min_jerk(0.5)
    assert s == pytest.approx(0.5) and ds == pytest.approx(1.875) and dds == pytest.approx(0.0)


def test_hold_is_constant() -> None:
    q0 = _q_axis_angle([0, 0, 1], 0.3)
    traj = hold([1.0, 2.0, -3.0], q0)
    for t in (-1.0, 0.0, 5.0):
        r = traj(t)
        np.testing.assert_array_equal(r.p_W, [1.0, 2.0, -3.0])
        np.testing.assert_array_equal(r.v_W, 0.0)
        np.testing.assert_array_equal(r.a_W, 0.0)
        np.testing.assert_allclose(r.q_W_O, q0)
        np.testing.assert_array_equal(r.omega_W, 0.0)


def test_line_endpoints_and_continuity() -> None:
    p0, p1 = np.array([0.0, 0.0, -1.0]), np.array([2.0, -1.0, -2.5])
    q0, q1 = _q_axis_angle([0, 0, 1], 0.0), _q_axis_angle([1, 1, 0], 1.0)
    traj = line(p0, p1, t0=1.0, duration=4.0, q0=q0, q1=q1)
    for t, p in ((1.0, p0), (5.0, p1), (0.0, p0), (9.0, p1)):
        r = traj(t)
        np.testing.assert_allclose(r.p_W, p, atol=1e-12)
        np.testing.assert_allclose(r.v_W, 0.0, atol=1e-12)
        np.testing.assert_allclose(r.a_W, 0.0, atol=1e-12)
    np.testing.assert_allclose(traj(5.0).q_W_O, q1, atol=1e-12)
    np.testing.assert_allclose(traj(3.0).p_W, 0.5 * (p0 + p1), atol=1e-12)  # symmetric profile
    _check_derivatives(traj, np.linspace(0.5, 5.5, 41), scale=1.0)
    _check_c2_at(traj, 1.0)
    _check_c2_at(traj, 5.0)
    # Peak speed of a minimum-jerk profile: 1.875 |Δp| / T.
    assert np.linalg.norm(traj(3.0).v_W) == pytest.approx(1.875 * np.linalg.norm(p1 - p0) / 4.0)


@pytest.mark.parametrize("plane", ["xy", "yz", "xz"])
def test_circle_geometry_ramp_and_continuity(plane: str) -> None:
    center = np.array([1.0, -0.5, -2.0])
    r_m, period, t0, ramp = 0.5, 8.0, 1.0, 2.0
    traj = circle(center, r_m, period, t0=t0, plane=plane, ramp_s=ramp)
    # At rest at the start point before and at t0.
    start = traj(t0)
    i, j = {"xy": (0, 1), "yz": (1, 2), "xz": (0, 2)}[plane]
    e1 = np.zeros(3)
    e1[i] = 1.0
    np.testing.assert_allclose(start.p_W, center + r_m * e1, atol=1e-12)
    np.testing.assert_allclose(traj(0.0).p_W, start.p_W, atol=1e-12)
    assert np.all(start.v_W == 0.0) and np.all(start.a_W == 0.0)
    normal_axis = 3 - i - j
    for t in np.linspace(0.0, 20.0, 81):
        r = traj(float(t))
        assert np.linalg.norm(r.p_W - center) == pytest.approx(r_m, abs=1e-12)
        assert r.p_W[normal_axis] == pytest.approx(center[normal_axis])
    # After the ramp: constant speed r ω0 and period `period`.
    w0 = 2 * math.pi / period
    for t in (t0 + ramp, 5.0, 13.7):
        r = traj(t)
        assert np.linalg.norm(r.v_W) == pytest.approx(r_m * w0, rel=1e-12)
        assert np.linalg.norm(r.a_W) == pytest.approx(r_m * w0**2, rel=1e-12)
        np.testing.assert_allclose(traj(t + period).p_W, r.p_W, atol=1e-12)
    _check_derivatives(traj, np.linspace(0.5, 12.0, 47), scale=1.0)
    _check_c2_at(traj, t0)
    _check_c2_at(traj, t0 + ramp)


def test_waypoints_transport_rests_at_each_point() -> None:
    q_turn = _q_axis_angle([0, 0, 1], math.pi / 2)
    pts: list[tuple[float, list[float]] | tuple[float, list[float], np.ndarray]] = [
        (0.0, [0.0, 0.0, 0.0]),
        (2.0, [0.0, 0.0, -0.5]),  # lift (up is −z)
        (6.0, [2.0, 1.0, -0.5], q_turn),  # carry, turning 90° in yaw
        (8.0, [2.0, 1.0, 0.0]),  # set down
    ]
    traj = waypoints(pts)
    for pt in pts:
        r = traj(pt[0])
        np.testing.assert_allclose(r.p_W, pt[1], atol=1e-12)
        np.testing.assert_allclose(r.v_W, 0.0, atol=1e-12)
        np.testing.assert_allclose(r.a_W, 0.0, atol=1e-12)
    np.testing.assert_allclose(traj(8.0).q_W_O, q_turn, atol=1e-12)  # q carried on after it is given
    np.testing.assert_allclose(traj(20.0).p_W, pts[-1][1])
    _check_derivatives(traj, np.linspace(-0.5, 8.5, 73), scale=1.0)
    for t in (2.0, 6.0):
        _check_c2_at(traj, t)


def test_factory_and_validation() -> None:
    a = make_trajectory("circle", center=[0, 0, -1], radius=0.3, period=5.0, ramp_s=1.0)
    b = circle([0, 0, -1], 0.3, 5.0, ramp_s=1.0)
    for t in (0.0, 0.7, 3.0):
        np.testing.assert_array_equal(a(t).p_W, b(t).p_W)
    assert isinstance(make_trajectory("hold", p0=[0, 0, 0])(1.0), ObjectReference)
    assert isinstance(
        make_trajectory("line", p0=[0, 0, 0], p1=[1, 0, 0], t0=0.0, duration=1.0)(0.5), ObjectReference
    )
    assert isinstance(
        make_trajectory("waypoints", points=[(0.0, [0, 0, 0]), (1.0, [1, 0, 0])])(0.5), ObjectReference
    )
    with pytest.raises(ValueError):
        make_trajectory("spiral")
    with pytest.raises(ValueError):
        circle([0, 0, 0], 1.0, 1.0, plane="ab")
    with pytest.raises(ValueError):
        line([0, 0, 0], [1, 0, 0], 0.0, 0.0)
    with pytest.raises(ValueError):
        waypoints([(1.0, [0, 0, 0]), (1.0, [1, 0, 0])])
    with pytest.raises(ValueError):
        hold([0.0, 0.0])
