"""Supervisor logic, DESIGN §6: when agents are lost, the wrench is redistributed over the vehicles left."""

from pathlib import Path

import numpy as np
import pytest

from qmhil.config import load_scenario
from qmhil.nodes.supervisor import ObjectEstimate, SupervisorLogic

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _hold(sc) -> ObjectEstimate:
    return ObjectEstimate(0, np.asarray(sc.object.initial_position_W_m, float) + np.array([0.0, 0.0, -0.3]),
                          np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))


def _net(res, pts, com):
    f = res.forces_W
    return np.concatenate([f.sum(axis=0), np.cross(pts - com, f).sum(axis=0)])


def test_one_of_six_lost_the_rest_carry_the_same_wrench():
    sc = load_scenario(CONFIGS / "transport6.toml")
    sup = SupervisorLogic(sc)
    obj = _hold(sc)
    _, _, full, _, wrench = sup.step(sup.init_state(), 0.0, obj)
    active = [True] * 6
    active[2] = False
    _, cmds, res, _, wrench2 = sup.step(sup.init_state(), 0.0, obj, active=active)
    assert full.feasible and res.feasible
    np.testing.assert_allclose(wrench2, wrench)
    assert np.all(res.forces_W[2] == 0.0) and np.all(cmds[2].f_e_d_W == 0.0)
    pts = obj.p_W + sup.grasp_O  # identity attitude
    np.testing.assert_allclose(_net(res, pts, obj.p_W), wrench, atol=1e-4 * np.linalg.norm(wrench) + 1e-6)
    # the five left each carry more than their share of the six
    others = [i for i in range(6) if i != 2]
    assert np.linalg.norm(res.forces_W[others], axis=1).sum() > np.linalg.norm(full.forces_W[others], axis=1).sum()
    assert np.all(res.friction_margin[others] > 0.0)


def test_a_single_vehicle_left_cannot_hold_the_object():
    sc = load_scenario(CONFIGS / "transport.toml")
    sup = SupervisorLogic(sc)
    st = sup.init_state()
    st, _, ok, _, _ = sup.step(st, 0.0, _hold(sc))
    assert ok.feasible
    _, cmds, res, _, _ = sup.step(st, 0.01, _hold(sc), active=[True, False, False])
    assert not res.feasible and res.status == "infeasible"
    assert np.all(np.isfinite(res.forces_W))
    assert all(np.all(cmds[i].f_e_d_W == 0.0) for i in (1, 2))  # lost vehicles are asked for nothing


def test_grasp_geometry_takes_the_reference_yaw_and_the_measured_tilt():
    from qmhil.nodes.supervisor import _with_yaw_of
    from qmhil.rotations import rot_to_rpy, rpy_to_rot

    R = rpy_to_rot(0.1, -0.2, 0.7)
    R_ref = rpy_to_rot(0.0, 0.0, -0.3)
    G = _with_yaw_of(R, R_ref)
    np.testing.assert_allclose(G @ G.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(G[2], R[2], atol=1e-12)  # the tilt (the body z-axis's world direction) is kept
    assert rot_to_rpy(G)[2] == pytest.approx(-0.3, abs=1e-12)
