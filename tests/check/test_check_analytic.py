"""``check_scenario`` against closed forms: friction's least normal force, the μ a grasp needs, the carry speed
and payload that pass, and one config's thrust budget by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from check_helpers import CONFIGS, ring_scenario, row

from qmhil.allocation.socp import SocpAllocator
from qmhil.check import THRUST_RESERVE, check_scenario
from qmhil.check.core import evaluate
from qmhil.config import load_scenario
from qmhil.control.derived import grasp_limits

G = 9.81


def _fn_min(mass_kg: float, n: int, elevation_deg: float, mu_eff: float) -> float:
    """N contacts at elevation ε below the equator hold W: per contact the normal force lifts f_n sin ε, the
    friction at most μ_eff f_n cos ε (the horizontal parts cancel by symmetry), so W/N = f_n (sin ε + μ_eff cos ε)
    at the least f_n."""
    e = math.radians(elevation_deg)
    return mass_kg * G / (n * (math.sin(e) + mu_eff * math.cos(e)))


@pytest.mark.parametrize(("n", "elevation_deg"), [(3, 20.0), (3, 0.0), (3, -10.0), (4, 20.0), (6, 5.0)])
def test_least_normal_force_friction_needs_matches_the_closed_form(n: int, elevation_deg: float) -> None:
    sc = ring_scenario(n=n, elevation_deg=elevation_deg, mu=0.8, mass_kg=0.5, slip_margin=0.3)
    want = _fn_min(0.5, n, elevation_deg, 0.7 * 0.8)
    fric = row(check_scenario(sc), "friction_fn")
    assert len(fric.values) == n
    for v in fric.values:
        assert v.required == pytest.approx(want, rel=0.01), v


def test_the_mu_a_grasp_above_the_equator_needs_is_tan_of_its_elevation() -> None:
    # above the equator the normals push down: at rest friction must carry tan|ε| of each normal force
    for elevation_deg in (-10.0, -25.0):
        sc = ring_scenario(elevation_deg=elevation_deg, mu=0.9, slip_margin=0.3)
        mu = row(check_scenario(sc), "friction_mu")
        assert mu.required == pytest.approx(math.tan(math.radians(-elevation_deg)) / 0.7, rel=0.01)
    # below it the normals alone hold the weight
    assert row(check_scenario(ring_scenario(elevation_deg=15.0)), "friction_mu").required == 0.0


def test_a_grasp_that_friction_cannot_hold_is_refused_with_the_mu_and_slip_margin_that_would() -> None:
    sc = ring_scenario(elevation_deg=-10.0, mu=0.2, slip_margin=0.3)  # needs μ_eff ≥ tan 10° = 0.176 > 0.14
    r = check_scenario(sc)
    assert not r.accepted and r.binding == "friction"
    mu_needed = math.tan(math.radians(10.0)) / 0.7
    assert r.facts["mu_needed"] == pytest.approx(mu_needed, rel=0.01)
    assert f"μ ≥ {mu_needed:.2f}" in r.sentence and r.sentence.count(". ") == 0
    slip = r.facts["slip_margin_max"]
    assert slip == pytest.approx(1.0 - math.tan(math.radians(10.0)) / 0.2, rel=0.02)
    # the suggestion works, and only just
    assert row(check_scenario(ring_scenario(elevation_deg=-10.0, mu=0.2, slip_margin=0.97 * slip)),
               "friction_mu").ok
    assert not row(check_scenario(ring_scenario(elevation_deg=-10.0, mu=0.2, slip_margin=1.05 * slip)),
                   "friction_mu").ok


def test_a_squeeze_above_the_stability_bound_is_refused_with_the_payload_and_vehicles_that_would_pass() -> None:
    sc0 = ring_scenario()
    bound = float(np.min(grasp_limits(sc0).fn_max_stable_N))
    den = 3 * (math.sin(math.radians(20.0)) + 0.56 * math.cos(math.radians(20.0)))
    mass = 1.5 * bound * den / G  # friction alone needs 1.5 × the bound
    r = check_scenario(ring_scenario(mass_kg=mass))
    assert not r.accepted and r.binding == "stability"
    assert "for friction" in r.sentence and f"{bound:.2f} N" in r.sentence
    assert r.facts["fn_needed_N"] == pytest.approx(1.5 * bound, rel=0.01)
    assert r.facts["mass_max_kg"] == pytest.approx(mass / 1.5, rel=0.01)
    assert r.facts["vehicles_needed"] == 5  # ⌈3 × 1.5⌉
    assert check_scenario(ring_scenario(mass_kg=0.98 * r.facts["mass_max_kg"])).accepted


def test_a_floor_above_the_stability_bound_is_named_as_the_cause() -> None:
    bound = float(np.min(grasp_limits(ring_scenario()).fn_max_stable_N))
    r = check_scenario(ring_scenario(fn_min_N=1.5 * bound))
    assert r.binding == "stability" and "fn_min_N" in r.sentence
    assert r.facts["fn_min_max_N"] == pytest.approx(bound)
    assert check_scenario(ring_scenario(fn_min_N=0.99 * bound)).accepted


def test_the_carry_speed_it_suggests_is_the_one_the_dynamic_load_allows() -> None:
    # a 0.5 m lift in 1 s: min-jerk, peak upward acceleration 10/√3 · d/T², top speed 15/8 · d/T; at rest the
    # squeeze is 85 % of the bound, and friction's need grows with g + a, so slowing by σ passes for
    # 0.85 (1 + σ² a/g) ≤ 1
    bound = float(np.min(grasp_limits(ring_scenario()).fn_max_stable_N))
    den = 3 * (math.sin(math.radians(20.0)) + 0.56 * math.cos(math.radians(20.0)))
    mass, d = 0.85 * bound * den / G, 0.5

    def lift(T: float):  # noqa: ANN202
        traj = {"kind": "line", "start_s": 0.2, "duration_s": T, "target_W_m": [0.0, 0.0, -1.5 - d]}
        return check_scenario(ring_scenario(mass_kg=mass, duration_s=T + 0.5, behavior={"trajectory": traj}))

    r = lift(1.0)
    assert r.binding == "stability"
    a_peak = 10.0 / math.sqrt(3.0) * d
    want = math.sqrt((1.0 / 0.85 - 1.0) * G / a_peak) * 15.0 / 8.0 * d
    v = r.facts["speed_max_m_s"]
    assert v == pytest.approx(want, rel=0.01)
    assert f"lower the carry speed to ≤ {v:.2f} m/s" in r.sentence
    assert lift(15.0 / 8.0 * d / (0.98 * v)).accepted
    assert not lift(15.0 / 8.0 * d / (1.03 * v)).accepted


def test_the_transport_thrust_budget_matches_a_hand_computation() -> None:
    sc = load_scenario(CONFIGS / "transport.toml")
    # by hand: qm0's QM weighs 2 + 0.5 + 0.4 kg; the worst instant is the lift's peak acceleration, a 0.5 m
    # min-jerk rise over 3 s: 10/√3 · 0.5/9 m/s² upward
    m_L = 2.0 + 0.5 + 0.4
    a = 10.0 / math.sqrt(3.0) * 0.5 / 9.0
    w = 0.4 * (G + a) / 3.0  # each contact lifts a third of the object's weight and inertia
    n = np.asarray(sc.vehicles[0].grasp_normal_O)
    s_e, c_e = -n[2] / np.linalg.norm(n), math.hypot(n[0], n[1]) / np.linalg.norm(n)  # 20° up
    # the allocation by symmetry: min α_n f_n² + α_s f_t² s.t. f_n sin ε + f_t cos ε = w, f_n ≥ fn_min
    al = sc.allocation
    f_n = w * s_e / al.alpha_n / (s_e**2 / al.alpha_n + c_e**2 / al.alpha_s)
    f_n = max(f_n, al.fn_min_N)  # the floor (2.2 N) binds: 1.85 N unfloored
    f_t = (w - f_n * s_e) / c_e
    assert f_t <= 0.56 * f_n  # inside the cone
    squeeze = f_n * c_e - f_t * s_e  # horizontal, toward the object
    thrust = math.hypot(m_L * (G + a) + w, squeeze)
    r = check_scenario(sc)
    t = row(r, "thrust")
    v0 = t.values[0]
    assert v0.vehicle == "qm0" and v0.required == pytest.approx(thrust, rel=2e-3)
    assert v0.t_s == pytest.approx(1.0 + 3.0 * (3.0 - math.sqrt(3.0)) / 6.0, abs=0.03)
    assert v0.available == pytest.approx((1.0 - THRUST_RESERVE) * 4 * 14.0)
    assert THRUST_RESERVE == 0.30


def test_the_allocation_it_loads_the_vehicles_with_is_the_exact_allocators() -> None:
    sc = load_scenario(CONFIGS / "transport.toml")
    ctx, _ = evaluate(sc)
    al, o = sc.allocation, sc.object
    alloc = SocpAllocator(3, o.mu, al.alpha_s, al.alpha_n, slip_margin=al.slip_margin, fn_min=al.fn_min_N)
    grasp = np.array([v.grasp_point_O_m for v in sc.vehicles])
    nrm = np.array([v.grasp_normal_O for v in sc.vehicles])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    for k in (0, 65, 240, 330):  # rest, lift, carry start, carry
        p = ctx.samples.p_W[k]
        res = alloc.solve(ctx.samples.wrench_W[k], p + grasp, nrm, p, np.full(3, al.fn_max_N))
        assert res.feasible
        np.testing.assert_allclose(ctx.forces_W[k], res.forces_W, atol=1e-4)


def test_bounds_that_exclude_every_distribution_are_a_friction_refusal() -> None:
    # 60° under the equator a 3 N floor lifts 3 × 2.6 N against the 0.4 kg's 3.9 N: friction would have to
    # pull 2.6 N down per contact, more than its 0.56 × 3 N; with a floor of 0 the cones hold easily
    r = check_scenario(ring_scenario(elevation_deg=60.0, fn_min_N=3.0))
    assert r.binding == "friction" and "[fn_min_N, fn_max_N] = [3, " in r.sentence
    assert row(check_scenario(ring_scenario(elevation_deg=60.0)), "friction_fn").ok
