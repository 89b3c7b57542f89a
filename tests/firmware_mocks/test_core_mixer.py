"""Mixer: FRD signs, thrust curve, collective thrust mapping and prioritised saturation."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_mocks.core.mixer import (
    Rotor,
    RotorGeometry,
    command_to_thrust,
    mix,
    quad_x,
    thrust_newtons_to_norm,
    thrust_norm_to_newtons,
    thrust_to_command,
)

GEOM = quad_x(arm_length_m=0.25, max_thrust_per_rotor_N=15.0, k_m=0.016, curve_frac=0.3)
HOVER_N = 30.0


def _wrench(thrusts: np.ndarray) -> np.ndarray:
    """Recompute [T; τ] from first principles: r × (0, 0, −F) plus the drag reaction."""
    total = np.zeros(4)
    for r, f in zip(GEOM.rotors, thrusts, strict=True):
        force_B = np.array([0.0, 0.0, -f])
        tau = np.cross([r.x_m, r.y_m, 0.0], force_B) + np.array([0.0, 0.0, r.spin_dir * r.k_m * f])
        total += np.concatenate([[f], tau])
    return total


def test_allocation_matrix_matches_cross_product() -> None:
    rng = np.random.default_rng(1)
    f = rng.uniform(0.0, 15.0, 4)
    np.testing.assert_allclose(GEOM.wrench(f), _wrench(f), atol=1e-12)


def test_quad_x_layout_is_px4_order() -> None:
    # 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
    signs = [(np.sign(r.x_m), np.sign(r.y_m), r.spin_dir) for r in GEOM.rotors]
    assert signs == [(1, 1, 1), (-1, -1, 1), (1, -1, -1), (-1, 1, -1)]


@pytest.mark.parametrize(
    ("torque", "raised"),
    [
        ((0.5, 0.0, 0.0), {1, 2}),  # +roll (right wing down): left rotors (y < 0) push harder
        ((0.0, 0.5, 0.0), {0, 2}),  # +pitch (nose up): front rotors push harder
        ((0.0, 0.0, 0.1), {0, 1}),  # +yaw (nose right): CCW rotors, whose reaction turns the body CW
    ],
)
def test_mixer_signs(torque: tuple[float, float, float], raised: set[int]) -> None:
    thrusts, u, saturated = mix(HOVER_N, torque, GEOM)
    assert not saturated
    up = {i for i in range(4) if thrusts[i] > HOVER_N / 4 + 1e-9}
    assert up == raised
    np.testing.assert_allclose(_wrench(thrusts), [HOVER_N, *torque], atol=1e-9)
    np.testing.assert_allclose(command_to_thrust(u, 15.0, 0.3), thrusts, atol=1e-9)


@pytest.mark.parametrize("a", [0.0, 0.3, 0.7, 1.0])
def test_thrust_command_round_trip(a: float) -> None:
    u = np.linspace(0.0, 1.0, 101)
    f = command_to_thrust(u, 15.0, a)
    assert np.all(np.diff(f) > 0.0)
    assert f[0] == 0.0 and f[-1] == pytest.approx(15.0)
    np.testing.assert_allclose(thrust_to_command(f, 15.0, a), u, atol=1e-9)
    assert thrust_to_command(-1.0, 15.0, a) == 0.0
    assert thrust_to_command(100.0, 15.0, a) == 1.0
    # quadratic curve: half command gives (a/4 + (1 − a)/2) of max thrust
    assert command_to_thrust(0.5, 15.0, a) == pytest.approx(15.0 * (a / 4 + (1 - a) / 2))


def test_collective_thrust_norm_round_trip() -> None:
    for t in np.linspace(0.0, 1.0, 21):
        newtons = thrust_norm_to_newtons(float(t), GEOM)
        assert newtons == pytest.approx(4 * command_to_thrust(float(t), 15.0, 0.3))
        assert thrust_newtons_to_norm(newtons, GEOM) == pytest.approx(t, abs=1e-9)
    assert thrust_norm_to_newtons(1.0, GEOM) == pytest.approx(60.0)
    # Mixed curves: the collective curve is the thrust-weighted mean.
    rotors = list(GEOM.rotors)
    rotors[0] = Rotor(rotors[0].x_m, rotors[0].y_m, 1, 15.0, 0.9, 0.016)
    mixed = RotorGeometry(tuple(rotors))
    for t in (0.1, 0.5, 0.9):
        assert thrust_newtons_to_norm(thrust_norm_to_newtons(t, mixed), mixed) == pytest.approx(t)


def test_saturation_keeps_roll_pitch_when_collective_high() -> None:
    torque = (0.8, -0.5, 0.2)
    thrusts, _, saturated = mix(59.0, torque, GEOM)
    assert saturated
    assert np.all(thrusts <= 15.0 + 1e-12) and np.all(thrusts >= 0.0)
    w = GEOM.wrench(thrusts)
    np.testing.assert_allclose(w[1:3], torque[:2], atol=1e-9)  # roll/pitch in full
    assert w[0] < 59.0  # collective gave way


def test_yaw_gives_way_before_collective() -> None:
    # Roll/pitch/collective fit exactly at hover; a large yaw request is trimmed, thrust kept.
    thrusts, _, saturated = mix(HOVER_N, (1.0, 0.0, 2.0), GEOM)
    w = GEOM.wrench(thrusts)
    assert saturated
    assert w[0] == pytest.approx(HOVER_N) and w[1] == pytest.approx(1.0)
    assert 0.0 < w[3] < 2.0


def test_infeasible_roll_pitch_scaled_with_direction_kept() -> None:
    torque = np.array([6.0, 4.0, 0.0])
    thrusts, _, saturated = mix(HOVER_N, torque, GEOM)
    w = GEOM.wrench(thrusts)
    assert saturated
    assert np.all(thrusts <= 15.0 + 1e-12) and np.all(thrusts >= -1e-12)
    ratio = w[1:3] / torque[:2]
    assert ratio[0] == pytest.approx(ratio[1]) and 0.0 < ratio[0] < 1.0
    # the spread is the whole actuator range: scaling was as little as possible
    assert np.max(thrusts) - np.min(thrusts) == pytest.approx(15.0)


def test_no_thrust_increase_keeps_zero_thrust_zero() -> None:
    thrusts, u, saturated = mix(0.0, (0.3, 0.2, 0.1), GEOM, allow_thrust_increase=False)
    assert saturated
    np.testing.assert_allclose(thrusts, 0.0, atol=1e-12)
    np.testing.assert_allclose(u, 0.0, atol=1e-12)
    # with the default (airmode-like) the collective is raised to realise the torque
    thrusts, _, _ = mix(0.0, (0.3, 0.0, 0.0), GEOM)
    assert GEOM.wrench(thrusts)[1] == pytest.approx(0.3)


def test_random_requests_stay_in_bounds_and_feasible_ones_are_exact() -> None:
    rng = np.random.default_rng(7)
    pinv = np.linalg.pinv(GEOM.allocation_matrix())
    for _ in range(500):
        t = rng.uniform(-10.0, 80.0)
        tau = rng.normal(0.0, [1.0, 1.0, 0.3])
        thrusts, u, saturated = mix(t, tau, GEOM)
        assert np.all(thrusts >= -1e-12) and np.all(thrusts <= 15.0 + 1e-12)
        assert np.all((u >= 0.0) & (u <= 1.0))
        exact = pinv @ np.concatenate([[t], tau])
        if np.all(exact >= 0.0) and np.all(exact <= 15.0):
            assert not saturated
            np.testing.assert_allclose(thrusts, exact, atol=1e-9)
        else:
            assert saturated


def test_non_finite_request_gives_zero_and_saturated() -> None:
    thrusts, u, saturated = mix(float("nan"), (0.0, 0.0, 0.0), GEOM)
    assert saturated and np.all(thrusts == 0.0) and np.all(u == 0.0)
    thrusts, _, saturated = mix(30.0, (np.inf, 0.0, 0.0), GEOM)
    assert saturated and np.all(thrusts == 0.0)


def test_geometry_validation() -> None:
    with pytest.raises(ValueError):
        Rotor(0.1, 0.1, 0, 10.0)
    with pytest.raises(ValueError):
        Rotor(0.1, 0.1, 1, -1.0)
    with pytest.raises(ValueError):
        Rotor(0.1, 0.1, 1, 10.0, thrust_curve_quadratic_frac=1.5)
    with pytest.raises(ValueError):  # all rotors spinning the same way: no yaw authority
        RotorGeometry(tuple(Rotor(r.x_m, r.y_m, 1, 15.0) for r in GEOM.rotors))
    with pytest.raises(ValueError):
        quad_x(arm_length_m=0.0)
