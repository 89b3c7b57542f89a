"""Plant physics: energy conservation, contact model, sensors."""

import dataclasses

import numpy as np
import pytest

from qmhil.config import EnvironmentConfig, LinkConfig, ObjectConfig, Scenario, TeamConfig, VehicleConfig
from qmhil.plant import ContactState, Plant, VehicleState

LINKS = (LinkConfig(mass_kg=0.5, length_m=0.4, lower_rad=-100, upper_rad=100),
         LinkConfig(mass_kg=0.4, length_m=0.3, lower_rad=-100, upper_rad=100))


def _scenario(**kw):
    vehicles = (VehicleConfig(name="a", links=LINKS, base_inertia_kgm2=(1.24, 1.24, 1.24)),
                VehicleConfig(name="b", links=LINKS, base_inertia_kgm2=(0.05, 0.05, 0.08),
                              grasp_point_O_m=(-0.1, 0, 0), grasp_normal_O=(1, 0, 0)))
    return Scenario(team=TeamConfig(n_vehicles=2), vehicles=vehicles, **kw)


def test_energy_conserved_without_damping_or_gravity():
    sc = _scenario(environment=EnvironmentConfig(ground=False), object=ObjectConfig(contact_damping_Ns_per_m=0.0))
    pl = Plant(sc)
    pl._gravity[:] = 0.0
    for veh in pl.vehicles:
        veh.qm.model.gravity.linear = np.zeros(3)
    pl._team.model.gravity.linear = np.zeros(3)  # the team model the dynamics run on
    s = pl.initial_state()
    rng = np.random.default_rng(0)
    vs = []
    for i, v in enumerate(s.vehicles):
        away = np.array([-0.2, 0.0, -0.1]) if i == 0 else np.array([0.2, 0.0, -0.1])  # leave the object
        vel = np.concatenate([away, rng.normal(size=3) * 0.05, rng.normal(size=2) * 0.3])
        vs.append(VehicleState(v.q, vel, np.zeros(4), v.a))
    # contacts released, their anchors moved far beyond each end-effector so the arms swing freely
    free = tuple(ContactState(100.0 * veh.normal_O, False, False, np.zeros(3), 0.0, 0.0, 0.0)
                 for veh in pl.vehicles)
    s = dataclasses.replace(s, vehicles=tuple(vs), contacts=free)
    e0 = pl.energy(s)
    zeros_u, zeros_tau = np.zeros((2, 4)), np.zeros((2, 2))
    for _ in range(10_000):  # 10 s at 1 kHz
        s = pl.step(s, zeros_u, zeros_tau)
    assert not any(c.engaged for c in s.contacts)
    assert abs(pl.energy(s) - e0) / e0 < 1e-3


def test_contact_is_unilateral_and_slips_past_the_cone():
    sc = _scenario(environment=EnvironmentConfig(ground=False))
    pl = Plant(sc)
    veh = pl.vehicles[0]
    c = ContactState(veh.grasp_O.copy(), True, False, np.zeros(3), 0.0, 0.0, 0.0)
    R = np.eye(3)
    p_o = np.zeros(3)
    n_W = veh.normal_O
    anchor = p_o + veh.grasp_O
    z = np.zeros(3)
    # pulled away: no force, contact lost
    out = pl._grasp_contact(c, veh.normal_O, anchor - 0.01 * n_W, z, p_o, z, R, z)
    assert not out.engaged and np.all(out.f_e_W == 0)
    # pressed 1 cm: f = K δ along the normal, on the object
    out = pl._grasp_contact(c, veh.normal_O, anchor + 0.01 * n_W, z, p_o, z, R, z)
    assert out.f_n_N == pytest.approx(sc.object.contact_stiffness_N_per_m * 0.01)
    assert not out.slipping
    # pressed 1 cm and sheared 5 cm: beyond μ f_n → slip, force on the cone boundary
    t = np.array([0.0, 0.0, 1.0])
    out = pl._grasp_contact(c, veh.normal_O, anchor + 0.01 * n_W + 0.05 * t, z, p_o, z, R, z)
    assert out.slipping
    assert out.f_t_N == pytest.approx(sc.object.mu * out.f_n_N)
    assert out.margin_N == pytest.approx(0.0, abs=1e-12)


def test_sensor_noise_is_seeded():
    pl = Plant(_scenario())
    s = pl.initial_state()
    a, _ = pl.sense(s, np.random.default_rng(7))
    b, _ = pl.sense(s, np.random.default_rng(7))
    np.testing.assert_array_equal(a[0].ft_S, b[0].ft_S)


def test_the_grasp_contact_is_bounded_to_a_patch_around_the_grasp_point():
    """The tangent plane is a contact only within the object's radius of the grasp point and that deep: an
    end-effector far behind the plane (the vehicle fell past the object) or touching it far from the grasp is no
    contact, and an anchor sliding off the patch releases."""
    sc = _scenario(environment=EnvironmentConfig(ground=False))
    pl = Plant(sc)
    veh = pl.vehicles[0]
    patch = pl.grasp_patch_m
    assert patch == sc.object.size_m[0]
    n_W, t = veh.normal_O, np.array([0.0, 0.0, 1.0])
    R, p_o, z = np.eye(3), np.zeros(3), np.zeros(3)
    g = p_o + veh.grasp_O
    free = ContactState(veh.grasp_O.copy(), False, False, np.zeros(3), 0.0, 0.0, 0.0)

    def touch(c, p_e):
        return pl._grasp_contact(c, veh.normal_O, p_e, z, p_o, z, R, z, veh.grasp_O)

    assert touch(free, g + 0.01 * n_W + 0.05 * t).engaged  # within the patch: a (re)touch
    for p_e in (g + 2.0 * n_W, g + 1.5 * patch * n_W, g + 0.01 * n_W + 1.5 * patch * t):
        out = touch(free, p_e)
        assert not out.engaged and not out.f_e_W.any()
    engaged = ContactState(veh.grasp_O + 0.09 * t, True, False, np.zeros(3), 0.0, 0.0, 0.0)
    assert not touch(engaged, g + 2.0 * n_W).engaged  # pushed through the object: released
    out = touch(engaged, g + 0.01 * n_W + 0.15 * t)  # sheared beyond the cone: slides, off the patch
    assert not out.engaged and not out.f_e_W.any()
    out = touch(engaged, g + 0.01 * n_W + 0.09 * t)  # the same contact held in place: pressed, in the patch
    assert out.engaged and out.f_n_N == pytest.approx(sc.object.contact_stiffness_N_per_m * 0.01)
