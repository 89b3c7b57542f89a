"""Object behaviour laws: signs, Lyapunov behaviour of the mass adaptation, rotation, compliance."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from qmhil.behavior import (
    G_W_MPS2,
    AdaptiveParams,
    AdaptiveState,
    BehaviorParams,
    ImpedanceParams,
    ObjectBehavior,
    ObjectReference,
    ObjectState,
    adaptive_step,
    circle,
    hold,
    impedance_force,
    impedance_wrench,
    rotational_torque,
)
from qmhil.rotations import quat_mul, quat_to_rot

DT_S = 1e-3  # 1 kHz test integrator
M_TRUE_KG = 0.6
M_HAT0_KG = 0.4
I3 = np.eye(3)


def _imp(
    mass: float = M_TRUE_KG, K: float | np.ndarray = 40.0, D: float = 10.0, alpha: float = 0.0
) -> ImpedanceParams:
    K_mat = K * I3 if isinstance(K, float) else np.asarray(K, dtype=float)
    return ImpedanceParams(
        mass_kg=mass, inertia=np.diag([0.02, 0.03, 0.04]), K=K_mat, D=D * I3,
        alpha=alpha, gamma_rot=0.2, sigma_rot=0.5,
    )  # fmt: skip


def _adaptive(gamma: float) -> AdaptiveParams:
    return AdaptiveParams(
        m_hat0=M_HAT0_KG, m_min=0.1, m_max=2.0, Lambda=4.0 * I3, K_s=4.0 * I3, Gamma=gamma,
    )  # fmt: skip


def _exp_quat(rotvec: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-15:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate(([math.cos(angle / 2)], math.sin(angle / 2) * rotvec / angle))


def _simulate_point_mass(
    law: Callable[[ObjectReference, np.ndarray, np.ndarray], np.ndarray],
    traj: Callable[[float], ObjectReference],
    t_end_s: float,
    f_ext: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """m p̈ = m g_W + f_o + f_ext, semi-implicit Euler. Returns times and position errors p^d − p."""
    n = int(round(t_end_s / DT_S))
    p = traj(0.0).p_W.copy()
    v = traj(0.0).v_W.copy()
    times = DT_S * np.arange(n)
    errors = np.empty((n, 3))
    for k in range(n):
        ref = traj(times[k])
        errors[k] = ref.p_W - p
        fe = np.zeros(3) if f_ext is None else f_ext(p)
        f_o = law(ref, p, v)
        v = v + DT_S * (G_W_MPS2 + (f_o + fe) / M_TRUE_KG)
        p = p + DT_S * v
    return times, errors


# --- signs -----------------------------------------------------------------------------------------


def test_perfect_tracking_force_is_m_a_minus_m_g() -> None:
    params = _imp()
    traj = circle([0, 0, -1], 0.5, 8.0, ramp_s=2.0)
    for t in (0.0, 1.0, 5.0):
        ref = traj(t)
        f_o, tau_o = impedance_wrench(ref, ref.p_W, ref.v_W, ref.q_W_O, ref.omega_W, None, params)
        np.testing.assert_allclose(f_o, M_TRUE_KG * ref.a_W - M_TRUE_KG * G_W_MPS2, atol=1e-12)
        np.testing.assert_allclose(tau_o, 0.0, atol=1e-12)
    # Hover: the support force points up, i.e. along −z in NED.
    f_hover, _ = impedance_wrench(
        hold([0, 0, -1])(0.0), [0, 0, -1], np.zeros(3), [1, 0, 0, 0], np.zeros(3), None, params
    )
    np.testing.assert_allclose(f_hover, [0.0, 0.0, -M_TRUE_KG * 9.81])
    # The object dynamics then balance: m p̈ = m g + f_o = m a_d.
    ref = traj(5.0)
    np.testing.assert_allclose(
        M_TRUE_KG * G_W_MPS2 + impedance_force(ref, ref.p_W, ref.v_W, None, params),
        M_TRUE_KG * ref.a_W,
        atol=1e-12,
    )


# --- mass adaptation -------------------------------------------------------------------------------


def _run_adaptive(dt_s: float, t_end_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point mass under the adaptive law on the circle; returns errors, V and m̂ per step."""
    params = _adaptive(gamma=0.05)
    traj = circle([0.0, 0.0, -1.0], 0.5, 8.0, t0=0.0, plane="xy", ramp_s=2.0)
    n = int(round(t_end_s / dt_s))
    p, v = traj(0.0).p_W.copy(), np.zeros(3)
    state = AdaptiveState(m_hat=params.m_hat0)
    errors = np.empty((n, 3))
    V = np.empty(n)
    m_hat = np.empty(n)
    for k in range(n):
        ref = traj(k * dt_s)
        e, e_dot = ref.p_W - p, ref.v_W - v
        s = e_dot + params.Lambda @ e
        V[k] = 0.5 * M_TRUE_KG * s @ s + 0.5 / params.Gamma * (M_TRUE_KG - state.m_hat) ** 2
        errors[k], m_hat[k] = e, state.m_hat
        state, f_o = adaptive_step(state, ref, p, v, None, params, dt_s)
        v = v + dt_s * (G_W_MPS2 + f_o / M_TRUE_KG)
        p = p + dt_s * v
    return errors, V, m_hat


def test_adaptive_law_converges_and_lyapunov_decreases() -> None:
    errors, V, m_hat = _run_adaptive(DT_S, 20.0)
    rms_last_mm = 1e3 * np.sqrt(np.mean(np.sum(errors[-5000:] ** 2, axis=1)))
    assert rms_last_mm < 1.0  # measured 0.06 mm
    assert m_hat[-1] == pytest.approx(M_TRUE_KG, abs=1e-3)
    assert V[-1] < 1e-4 * V[0]
    # V̇ = −sᵀK_s s ≤ 0 in continuous time. The explicit update of m̂ lets V rise by O(dt²) per step
    # (measured 8e-6 V0 at 1 kHz, at the very first step where s = 0 but m̃ ≠ 0) ...
    dV = np.diff(V)
    assert dV.max() <= 2e-5 * V[0]
    rise = np.max(V - np.minimum.accumulate(V))  # largest climb above an earlier value
    assert rise <= 1e-4 * V[0]  # measured 5e-5 V0
    # ... and that is integration error: halving dt quarters the largest per-step rise.
    _, V_fine, _ = _run_adaptive(DT_S / 2, 0.5)
    assert np.diff(V_fine).max() <= dV[: int(0.5 / DT_S)].max() / 3.5


@pytest.mark.parametrize("law_kind", ["frozen_adaptive", "impedance"])
def test_without_adaptation_the_mass_error_costs_3x(law_kind: str) -> None:
    traj = circle([0.0, 0.0, -1.0], 0.5, 8.0, t0=0.0, plane="xy", ramp_s=2.0)

    def adaptive_law(gamma: float) -> Callable[[ObjectReference, np.ndarray, np.ndarray], np.ndarray]:
        params = _adaptive(gamma)
        box = [AdaptiveState(m_hat=params.m_hat0)]

        def law(ref: ObjectReference, p: np.ndarray, v: np.ndarray) -> np.ndarray:
            box[0], f_o = adaptive_step(box[0], ref, p, v, None, params, DT_S)
            return f_o

        return law

    imp_wrong = _imp(mass=M_HAT0_KG)

    def impedance_law(ref: ObjectReference, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        return impedance_force(ref, p, v, None, imp_wrong)

    e_adapt, _, _ = _run_adaptive(DT_S, 20.0)
    baseline = adaptive_law(0.0) if law_kind == "frozen_adaptive" else impedance_law
    _, e_base = _simulate_point_mass(baseline, traj, 20.0)
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e[-5000:] ** 2, axis=1))))  # noqa: E731
    assert rms(e_base) >= 3.0 * rms(e_adapt)  # measured: 0.06 mm vs 49 mm (PD) and 123 mm (frozen)
    # The frozen law sags by m̃ g / (K_s Λ) in steady state (0.2·9.81/16 ≈ 0.12 m; PD: m̃ g / K ≈ 0.05 m).
    assert rms(e_base) > 0.02


def test_projection_keeps_estimate_in_bounds() -> None:
    params = AdaptiveParams(m_hat0=0.5, m_min=0.45, m_max=0.55, Lambda=I3, K_s=I3, Gamma=100.0)
    ref = hold([0, 0, 0])(0.0)
    state = AdaptiveState(m_hat=0.5)
    for p_z in (1.0, -1.0):  # large errors both ways
        s = state
        for _ in range(100):
            s, _ = adaptive_step(s, ref, [0, 0, p_z], np.zeros(3), None, params, 0.01)
            assert params.m_min <= s.m_hat <= params.m_max
    with pytest.raises(ValueError):
        AdaptiveParams(m_hat0=3.0, m_min=0.1, m_max=2.0, Lambda=I3, K_s=I3, Gamma=1.0)


# --- rotation --------------------------------------------------------------------------------------


def test_rotational_law_returns_rigid_body_to_desired_attitude() -> None:
    inertia_O = np.diag([0.02, 0.03, 0.04])
    gamma, sigma = 0.2, 0.5
    q_d = _exp_quat(np.array([0.0, 0.0, math.radians(30.0)]))
    ref = hold([0, 0, 0], q_d)(0.0)
    axis = np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)
    q = quat_mul(q_d, _exp_quat(math.radians(120.0) * axis))
    omega_O = np.array([0.5, -0.3, 0.2])
    R_d = quat_to_rot(q_d)

    def energy(q: np.ndarray, omega_O: np.ndarray) -> float:
        R = quat_to_rot(q)
        return 0.5 * omega_O @ inertia_O @ omega_O + sigma * float(np.trace(I3 - R_d.T @ R))

    E = [energy(q, omega_O)]
    for _ in range(int(10.0 / DT_S)):
        R = quat_to_rot(q)
        tau_W = rotational_torque(ref, q, R @ omega_O, gamma, sigma)
        tau_O = R.T @ tau_W
        omega_O = omega_O + DT_S * np.linalg.solve(inertia_O, tau_O - np.cross(omega_O, inertia_O @ omega_O))
        q = quat_mul(q, _exp_quat(DT_S * omega_O))
        q = q / np.linalg.norm(q)
        E.append(energy(q, omega_O))
    R_err = R_d.T @ quat_to_rot(q)
    angle_err = math.acos(np.clip((np.trace(R_err) - 1.0) / 2.0, -1.0, 1.0))
    assert angle_err < 1e-4
    assert np.linalg.norm(omega_O) < 1e-4
    # E = ½ωᵀIω + σ tr(I − R_dᵀR) has Ė = −γ|ω|² for this law.
    assert np.diff(E).max() <= 1e-6 * E[0]


def test_rotational_torque_sign_small_angle() -> None:
    # Rotated +θ about body x from R_d: restoring torque −2σ sinθ about x (world = body here), no damping.
    theta = 0.1
    ref = hold([0, 0, 0])(0.0)
    tau = rotational_torque(ref, _exp_quat(np.array([theta, 0, 0])), np.zeros(3), 0.0, 0.5)
    np.testing.assert_allclose(tau, [-2 * 0.5 * math.sin(theta), 0, 0], atol=1e-12)
    tau_d = rotational_torque(ref, [1, 0, 0, 0], np.array([0.0, 0.0, 2.0]), 0.3, 0.5)
    np.testing.assert_allclose(tau_d, [0, 0, -0.6], atol=1e-12)


# --- compliance ------------------------------------------------------------------------------------


@pytest.mark.parametrize("alpha", [0.0, 0.5, -0.5])
def test_static_deflection_is_one_plus_alpha_K_inv_f_ext(alpha: float) -> None:
    K = np.array([[50.0, 10.0, 0.0], [10.0, 80.0, 5.0], [0.0, 5.0, 60.0]])
    params = _imp(mass=M_TRUE_KG, K=K, D=10.0, alpha=alpha)
    f_ext = np.array([3.0, -2.0, 1.0])
    p_d = np.array([0.0, 0.0, -1.0])
    traj = hold(p_d)
    expected = (1.0 + alpha) * np.linalg.solve(K, f_ext)  # p − p^d
    # Analytic: at p = p^d + (1 + α) K⁻¹ f_ext at rest the net force vanishes.
    f_o = impedance_force(traj(0.0), p_d + expected, np.zeros(3), f_ext, params)
    np.testing.assert_allclose(M_TRUE_KG * G_W_MPS2 + f_o + f_ext, 0.0, atol=1e-12)
    # Simulated: the object settles there.
    _, err = _simulate_point_mass(
        lambda ref, p, v: impedance_force(ref, p, v, f_ext, params), traj, 6.0, f_ext=lambda p: f_ext
    )
    np.testing.assert_allclose(-err[-1], expected, atol=1e-6)


@pytest.mark.parametrize("alpha", [0.0, 1.0])
def test_pushing_a_wall_settles_where_the_springs_balance(alpha: float) -> None:
    # The paper's Fig. 4: the object pushes along +y into a stiff wall; f_ext is measured exactly.
    k_wall, y_wall = 2000.0, 0.1
    K_y = 40.0
    params = _imp(mass=M_TRUE_KG, K=K_y, D=10.0, alpha=alpha)
    traj = hold([0.0, 0.15, -1.0])  # 5 cm "inside" the wall

    def wall(p: np.ndarray) -> np.ndarray:
        return np.array([0.0, -k_wall * max(p[1] - y_wall, 0.0), 0.0])

    _, err = _simulate_point_mass(
        lambda ref, p, v: impedance_force(ref, p, v, wall(p), params), traj, 3.0, wall
    )
    y = 0.15 - err[-1, 1]
    y_expected = (K_y * 0.15 + (1 + alpha) * k_wall * y_wall) / (K_y + (1 + alpha) * k_wall)
    assert y == pytest.approx(y_expected, abs=1e-7)
    # Contact force on the wall = K (p^d − p) / (1 + α): α > 0 makes the object softer.
    assert -wall(np.array([0.0, y, 0.0]))[1] == pytest.approx(K_y * (0.15 - y) / (1 + alpha), rel=1e-5)


# --- the supervisor entry point --------------------------------------------------------------------


def _obj(p: list[float], q: np.ndarray | None = None) -> ObjectState:
    return ObjectState(
        p_W=np.array(p, dtype=float), v_W=np.zeros(3),
        q_W_O=np.array([1.0, 0, 0, 0]) if q is None else q, omega_W=np.zeros(3),
    )  # fmt: skip


def test_object_behavior_modes() -> None:
    imp = _imp(alpha=0.5)
    ref = hold([0, 0, -1])(0.0)
    obj = _obj([0.01, 0.0, -0.98], _exp_quat(np.array([0.0, 0.1, 0.0])))
    f_ext = np.array([1.0, 2.0, 3.0])

    impedance = ObjectBehavior(BehaviorParams("impedance", imp))
    s, w = impedance.step(impedance.init_state(), ref, obj, f_ext, DT_S)
    assert w.shape == (6,) and s.m_hat == imp.mass_kg
    f_ref, tau_ref = impedance_wrench(ref, obj.p_W, obj.v_W, obj.q_W_O, obj.omega_W, f_ext, imp)
    np.testing.assert_allclose(w, np.concatenate((f_ref, tau_ref)))

    transport = ObjectBehavior(BehaviorParams("transport", imp))
    _, w_t = transport.step(transport.init_state(), ref, obj, f_ext, DT_S)
    _, w_t0 = transport.step(transport.init_state(), ref, obj, None, DT_S)
    np.testing.assert_array_equal(w_t, w_t0)  # f_ext ignored
    np.testing.assert_allclose(w[:3] - w_t[:3], 0.5 * f_ext)  # only the α f_ext term differs
    np.testing.assert_allclose(w[3:], w_t[3:])

    adaptive = ObjectBehavior(BehaviorParams("adaptive", imp, _adaptive(gamma=0.05)))
    s0 = adaptive.init_state()
    assert s0.m_hat == M_HAT0_KG
    s1, w_a = adaptive.step(s0, ref, obj, None, DT_S)
    s_ref, f_a = adaptive_step(s0, ref, obj.p_W, obj.v_W, None, _adaptive(gamma=0.05), DT_S)
    assert s1.m_hat == s_ref.m_hat != s0.m_hat
    np.testing.assert_allclose(w_a, np.concatenate((f_a, tau_ref)))

    with pytest.raises(ValueError):
        BehaviorParams("dance", imp)
    with pytest.raises(ValueError):
        BehaviorParams("adaptive", imp)
    with pytest.raises(ValueError):
        _imp(alpha=-1.0)
