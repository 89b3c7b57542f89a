"""Scenario variants: the grasp ring on spheres and boxes, placement, the carry plan, every case a Scenario."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from qmhil.config import scenario_from_dict
from qmhil.sweep.grid import grid_cases, load_grid
from qmhil.sweep.variants import (
    Placement,
    VariantError,
    base_positions_W,
    box_contact,
    canonical_axes,
    carry_plan,
    grasp_ring,
    half_extents,
    make_variant,
    min_spacing_m,
    ring_direction_O,
)

ROOT = Path(__file__).resolve().parents[2]
BASE = tomllib.loads((ROOT / "configs/transport.toml").read_text())


def _azimuth(p):
    return math.degrees(math.atan2(p[1], p[0])) % 360.0


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
@pytest.mark.parametrize("elev", [-30.0, -20.0, 0.0, 10.0])
def test_sphere_ring_on_surface_inward_unit_equally_spaced(n, elev):
    r = 0.13
    ring = grasp_ring("sphere", (r, r, r), n, elev, azimuth0_deg=0.0)
    assert len(ring) == n
    for i, g in enumerate(ring):
        p, nrm = np.array(g.point_O_m), np.array(g.normal_O)
        assert np.linalg.norm(p) == pytest.approx(r, abs=1e-12)  # on the surface
        assert np.linalg.norm(nrm) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(nrm, -p / r, atol=1e-12)  # toward the centre
        # elevation: negative below the equator, NED z down → z_O = −r sin(elev)
        assert math.degrees(math.asin(-p[2] / r)) == pytest.approx(elev, abs=1e-9)
        assert _azimuth(p) == pytest.approx(360.0 * i / n, abs=1e-9)


def test_sphere_ring_reproduces_the_shipped_transport_grasps():
    ring = grasp_ring("sphere", (0.1, 0.1, 0.1), 3, -20.0)
    for g, v in zip(ring, BASE["vehicles"], strict=True):
        np.testing.assert_allclose(g.point_O_m, v["grasp_point_O_m"], atol=1e-4)
        np.testing.assert_allclose(g.normal_O, v["grasp_normal_O"], atol=1e-4)


@pytest.mark.parametrize("half", [(0.1, 0.1, 0.1), (0.2, 0.05, 0.08), (0.04, 0.04, 0.04)])
@pytest.mark.parametrize("az", [0.0, 30.0, 72.0, 120.0, 200.0, 300.0])
@pytest.mark.parametrize("elev", [-30.0, 0.0, 10.0, -70.0])
def test_box_contact_is_where_the_ray_leaves_the_box_with_the_face_normal(half, az, elev):
    h = np.array(half)
    d = ring_direction_O(az, elev)
    g = box_contact(half, d)
    p, nrm = np.array(g.point_O_m), np.array(g.normal_O)
    assert np.max(np.abs(p) / h) == pytest.approx(1.0, abs=1e-12)  # on the surface
    np.testing.assert_allclose(np.cross(p, d), 0.0, atol=1e-12)  # along the ray
    assert p @ d > 0
    assert np.linalg.norm(nrm) == 1.0 and np.count_nonzero(nrm) == 1  # a face's normal, unit
    k = int(np.flatnonzero(nrm)[0])
    assert abs(p[k]) == pytest.approx(h[k], abs=1e-12)  # the face the point is on
    assert nrm[k] == -math.copysign(1.0, p[k])  # inward


def test_box_side_faces_at_the_envelope_elevations_and_bottom_face_when_steep():
    half = (0.05, 0.05, 0.05)
    for elev in (-30.0, 10.0):  # a cube's corner direction is at ±35.3°: the ring stays on the side faces
        for g in grasp_ring("box", half, 4, elev):
            assert g.normal_O[2] == 0.0
    g = box_contact(half, ring_direction_O(0.0, -60.0))  # below: the bottom face (z down), normal up (−z)
    assert g.normal_O == (0.0, 0.0, -1.0)


def test_box_edge_tie_goes_to_the_x_face():
    g = box_contact((0.1, 0.1, 0.1), ring_direction_O(45.0, 0.0))
    assert g.normal_O == (-1.0, 0.0, 0.0)


def test_box_ring_with_four_vehicles_grasps_the_four_side_faces():
    ring = grasp_ring("box", (0.1, 0.1, 0.1), 4, -20.0)
    normals = sorted(g.normal_O for g in ring)
    assert normals == sorted([(-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)])


def test_half_extents_conventions():
    assert half_extents("sphere", 0.08) == (0.08, 0.08, 0.08)
    assert half_extents("box", 0.2) == (0.1, 0.1, 0.1)  # a number: the cube's edge
    assert half_extents("box", [0.1, 0.2, 0.05]) == (0.1, 0.2, 0.05)  # a list: half extents
    with pytest.raises(VariantError, match="radius"):
        half_extents("sphere", [0.1, 0.1, 0.1])
    with pytest.raises(VariantError, match="shape"):
        half_extents("cylinder", 0.1)


def test_base_positions_follow_the_plant_rule():
    from qmhil.plant import Plant

    raw, info = make_variant(BASE, {"n_vehicles": 4, "shape": "box", "size_m": 0.16})
    sc = scenario_from_dict(raw)
    ps = Plant(sc).initial_state(np.zeros((4, 3)))
    ring = grasp_ring("box", sc.object.size_m, 4, -20.0)
    want = base_positions_W(ring, sc.vehicles[0].standoff_m, sc.vehicles[0].base_above_grasp_m,
                            sc.object.initial_position_W_m)
    got = np.array([v.q[:3] for v in ps.vehicles])
    np.testing.assert_allclose(got, want, atol=1e-4)  # the plant then corrects the tip by forward kinematics
    assert info.base_spacing_m == pytest.approx(min_spacing_m(want), abs=1e-6)


def test_placement_widens_the_standoff_to_the_spacing():
    raw, info = make_variant(BASE, {"n_vehicles": 6, "size_m": 0.08, "shape": "sphere"},
                             placement=Placement(min_base_spacing_m=0.6))
    assert info.base_spacing_m >= 0.6
    assert info.standoff_m > 0.3  # the base's 0.3 m would leave 0.37 m
    assert all(v["standoff_m"] == info.standoff_m for v in raw["vehicles"])
    narrow, _ = make_variant(BASE, {"n_vehicles": 3}, placement=Placement(min_base_spacing_m=0.6))
    assert all("standoff_m" not in v for v in narrow["vehicles"])  # 0.68 m already: unchanged


def test_five_vehicles_on_a_box_share_a_face_and_cannot_be_spaced():
    with pytest.raises(VariantError, match="min_base_spacing_m"):
        make_variant(BASE, {"n_vehicles": 5, "shape": "box", "size_m": 0.2}, placement=Placement(0.6))


def test_variant_object_rests_on_the_ground_and_names_are_unique():
    raw, _ = make_variant(BASE, {"n_vehicles": 6, "shape": "sphere", "size_m": 0.17, "mass_kg": 1.5, "mu": 0.4})
    sc = scenario_from_dict(raw)
    assert sc.object.initial_position_W_m == (0.0, 0.0, -0.17)
    assert sc.object.mass_kg == 1.5 and sc.object.mu == 0.4
    assert sc.team.n_vehicles == 6 == len({v.name for v in sc.vehicles})
    raw, _ = make_variant(BASE, {"shape": "box", "size_m": [0.1, 0.1, 0.06]})
    sc = scenario_from_dict(raw)
    assert sc.object.shape == "box" and sc.object.initial_position_W_m[2] == -0.06
    assert sc.object.size_m == (0.1, 0.1, 0.06)


def test_shape_alone_keeps_the_base_scale():
    raw, _ = make_variant(BASE, {"shape": "box"})
    assert raw["object"]["size_m"] == [0.1, 0.1, 0.1]  # the sphere's radius as the cube's half edge


def test_extra_vehicles_copy_the_last_base_table():
    base = {**BASE, "vehicles": [dict(v) for v in BASE["vehicles"]]}
    base["vehicles"][2]["controller_inertia_scale"] = 1.1
    raw, _ = make_variant(base, {"n_vehicles": 5})
    assert [v["name"] for v in raw["vehicles"]] == ["qm0", "qm1", "qm2", "qm3", "qm4"]
    assert [v.get("controller_inertia_scale") for v in raw["vehicles"]] == [None, None, 1.1, 1.1, 1.1]


def test_carry_speed_sets_the_carry_legs_duration():
    wps = BASE["behavior"]["trajectory"]["waypoints"]
    out, dur = carry_plan(wps, 16.0, speed_m_s=0.5)
    # carry leg 1 m from t = 5 s: 1 m / 0.5 m/s = 2 s; later waypoints 2 s earlier; same settle (3 s)
    assert out == [[1.0, 0.0, 0.0, 0.0], [4.0, 0.0, 0.0, -0.5], [5.0, 0.0, 0.0, -0.5], [7.0, 1.0, 0.0, -0.5],
                   [8.0, 1.0, 0.0, -0.5], [11.0, 1.0, 0.0, 0.0]]
    assert dur == 14.0
    out, dur = carry_plan(wps, 16.0, speed_m_s=0.1, distance_m=1.5)
    assert out[3] == [20.0, 1.5, 0.0, -0.5]  # 1.5 m / 0.1 m/s = 15 s
    assert out[-1] == [24.0, 1.5, 0.0, 0.0] and dur == 27.0
    same, dur = carry_plan(wps, 16.0, speed_m_s=0.25)  # the base's own mean speed
    assert same == [list(map(float, w)) for w in wps] and dur == 16.0


def test_carry_keeps_the_legs_direction():
    out, _ = carry_plan([[2.0, 0.3, 0.4, 0.0], [3.0, 0.3, 0.4, 0.2]], 5.0, distance_m=1.0, speed_m_s=0.5)
    assert out == [[2.0, 0.6, 0.8, 0.0], [3.0, 0.6, 0.8, 0.2]]


def test_carry_needs_one_horizontal_leg():
    with pytest.raises(VariantError, match="exactly one"):
        carry_plan([[1.0, 1.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]], 3.0, speed_m_s=0.2)
    base = {**BASE, "behavior": {**BASE["behavior"], "trajectory": {"kind": "hold"}}}
    with pytest.raises(VariantError, match="waypoints"):
        make_variant(base, {"carry_speed_m_s": 0.2})


def test_variant_carry_rewrites_the_scenario():
    raw, _ = make_variant(BASE, {"carry_speed_m_s": 0.4})
    sc = scenario_from_dict(raw)
    wps = sc.behavior.trajectory.waypoints
    assert wps[3][0] - wps[2][0] == pytest.approx(2.5)  # the "1 m carry in 2.5 s"
    assert sc.duration_s == pytest.approx(16.0 - 1.5)


def test_dotted_overrides_and_fixed_values_apply():
    raw, _ = make_variant(BASE, {"allocation.fn_min_N": 1.0, "seed": 7},
                          fixed={"allocation.slip_margin": 0.2, "vehicle_defaults.standoff_m": 0.35})
    sc = scenario_from_dict(raw)
    assert sc.allocation.fn_min_N == 1.0 and sc.allocation.slip_margin == 0.2 and sc.random_seed == 7
    assert sc.vehicles[0].standoff_m == 0.35


def test_bad_values_are_the_configs_errors():
    from qmhil.config import ConfigError

    raw, _ = make_variant(BASE, {"object.contact_stiffness_N_per_m": -1.0})
    with pytest.raises(ConfigError, match="object.contact_stiffness_N_per_m"):
        scenario_from_dict(raw)


def test_unknown_axis_and_small_team():
    with pytest.raises(VariantError, match="unknown axis"):
        make_variant(BASE, {"payload": 1.0})
    with pytest.raises(VariantError, match="n_vehicles"):
        make_variant(BASE, {"n_vehicles": 1})


def test_canonical_axes_coerce_numbers():
    assert canonical_axes({"mass_kg": 1, "n_vehicles": 3.0, "seed": 2}) == {"mass_kg": 1.0, "n_vehicles": 3,
                                                                           "seed": 2}


@pytest.mark.parametrize("grid", ["configs/envelope.toml", "configs/envelope_tiny.toml"])
def test_every_generated_case_loads_as_a_scenario(grid):
    g = load_grid(ROOT / grid)
    cases = grid_cases(g)
    for c in cases:
        raw, info = make_variant(g.base_raw, c.axes, placement=g.placement, fixed=g.fixed)
        sc = scenario_from_dict(raw, source=c.case_id)
        assert sc.team.n_vehicles == len(sc.vehicles) >= 2
        r_or_h = sc.object.size_m[0] if sc.object.shape == "sphere" else sc.object.size_m[2]
        assert sc.object.initial_position_W_m[2] == pytest.approx(-r_or_h)
        if g.placement.min_base_spacing_m:
            assert info.base_spacing_m >= g.placement.min_base_spacing_m - 1e-9
        assert info.reach_frac <= g.placement.max_reach_frac
