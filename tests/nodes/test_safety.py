"""The grasp watch (qmhil/nodes/safety.py): faults from what agents measure, the mode sequence, the set-down
profile and the commands a lost vehicle gets."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from qmhil.config import load_scenario
from qmhil.nodes.safety import GraspReading, SafetyParams, SafetyState, descent_profile, safety_params, watch
from qmhil.nodes.supervisor import ObjectEstimate, SupervisorLogic

TRANSPORT = Path(__file__).resolve().parents[2] / "configs" / "transport.toml"
N3 = np.array([[-1.0, 0, 0], [0.5, -0.866, 0], [0.5, 0.866, 0]])
P3 = -0.1 * N3


def _reading(i: int, fn_meas: float, fn_des: float = 2.0) -> GraspReading:
    return GraspReading(f_hat_W=-fn_meas * N3[i], f_d_W=-fn_des * N3[i])


PRM = SafetyParams(mu=0.8, rest_z_W_m=-0.1, ground_z_W_m=0.0)


def _tick(st: SafetyState, t: float, readings, p_obj=(0.0, 0.0, -0.6), p_ref=(0.0, 0.0, -0.6), turn=0.0):
    return watch(st, PRM, t, readings, N3, P3 + np.array(p_obj), np.array(p_obj), np.array(p_ref), turn)


def test_sound_grasps_stay_in_track():
    st = SafetyState.initial(3)
    for k in range(200):
        st = _tick(st, k * 0.01, [_reading(i, 2.0 + 0.1 * math.sin(k + i)) for i in range(3)])
    assert st.mode == "track" and not any(st.lost) and st.events == ()


def test_a_grasp_lost_for_100_ms_stops_the_task_and_sets_down():
    st = SafetyState.initial(3)
    t = 0.0
    for _ in range(5):  # 50 ms low: not yet
        st = _tick(st, t, [_reading(0, 0.2), _reading(1, 2.0), _reading(2, 2.0)])
        t += 0.01
    assert st.mode == "track" and not st.lost[0]
    while not st.lost[0]:
        st = _tick(st, t, [_reading(0, 0.2), _reading(1, 2.0), _reading(2, 2.0)])
        t += 0.01
    assert 0.095 <= st.t_lost_s[0] <= 0.115
    assert st.mode == "hold" and st.hold_p_W == (0.0, 0.0, -0.6)
    kinds = [e.kind for e in st.events]
    assert kinds == ["grasp_lost", "mode"]
    seen = [st.mode]
    for _ in range(2000):
        st = _tick(st, t, [_reading(0, 0.0), _reading(1, 2.0), _reading(2, 2.0)])
        t += 0.01
        if st.mode != seen[-1]:
            seen.append(st.mode)
    assert seen == ["hold", "set_down", "release", "landed"]
    assert all(st.lost)  # at the end every vehicle backs off and lands


def test_an_agent_gone_and_an_object_off_its_reference_are_faults():
    st = _tick(SafetyState.initial(3), 0.0, [_reading(0, 2.0), GraspReading(None, None, alive=False),
                                              _reading(2, 2.0)])
    assert st.lost == (False, True, False) and st.mode == "hold"
    assert st.events[0].kind == "agent_lost" and st.events[0].vehicle == 1
    st = _tick(SafetyState.initial(3), 0.0, [_reading(i, 2.0) for i in range(3)], p_ref=(0.0, 0.0, -0.8))
    assert st.mode == "hold" and st.events[0].kind == "tracking"
    st = _tick(SafetyState.initial(3), 0.0, [_reading(i, 2.0) for i in range(3)], turn=math.radians(50))
    assert st.mode == "hold" and st.events[0].kind == "turned"


def test_a_force_at_the_cone_edge_is_recorded_but_is_no_fault():
    st = SafetyState.initial(3)
    t1 = np.array([0.0, 1.0, 0.0])  # vehicle 0's tangent; the object receives −f_hat
    for k in range(30):
        r0 = GraspReading(f_hat_W=-(2.0 * N3[0] + 1.7 * t1), f_d_W=-2.0 * N3[0])  # |f_t| 1.7 ≥ 0.8 × 2
        st = _tick(st, k * 0.01, [r0, _reading(1, 2.0), _reading(2, 2.0)])
    assert st.mode == "track"
    assert [e.kind for e in st.events] and {e.kind for e in st.events} == {"slip_suspect"}


@pytest.mark.parametrize("dz", [0.5, -0.5, 0.02])
def test_descent_profile_peaks_at_the_speed_bound_and_ends_at_rest(dz):
    z0, v_max = -0.6, 0.25
    ts = np.linspace(0.0, 1.875 * abs(dz) / v_max + 1.0, 4001)
    prof = np.array([descent_profile(z0, z0 + dz, float(t), v_max) for t in ts])
    assert np.max(np.abs(prof[:, 1])) == pytest.approx(v_max, rel=1e-3)
    assert prof[-1, 0] == pytest.approx(z0 + dz) and prof[-1, 1] == 0.0
    assert np.allclose(np.gradient(prof[:, 0], ts), prof[:, 1], atol=2e-3)


def test_the_supervisor_lands_a_vehicle_that_lost_its_grasp():
    sc = load_scenario(TRANSPORT)
    sup = SupervisorLogic(sc)
    assert safety_params(sc).rest_z_W_m == pytest.approx(-0.1)
    st = sup.init_state()
    obj = ObjectEstimate(0, np.array([0.0, 0.0, -0.6]), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    t = 5.0
    readings = [GraspReading(None, None) for _ in range(3)]
    st, cmds, *_ = sup.step(st, t, obj, readings=readings)
    n0 = cmds[0].n_W.copy()
    lost = [GraspReading(-0.1 * (-cmds[0].f_e_d_W), cmds[0].f_e_d_W), GraspReading(None, None),
            GraspReading(None, None)]
    for _ in range(20):
        t += 0.01
        st, cmds, *_ = sup.step(st, t, obj, readings=lost)
    assert st.safety.lost[0] and cmds[0].mode == "free"
    assert np.allclose(cmds[0].f_e_d_W, 0.0) and np.allclose(cmds[0].n_W, 0.0)
    assert cmds[1].mode == "grasp" and np.linalg.norm(cmds[1].f_e_d_W) > 1.0
    p_lost = np.array(st.safety.p_lost_W[0])
    modes, zs = [], []
    for _ in range(1500):
        t += 0.01
        st, cmds, *_ = sup.step(st, t, obj, readings=[GraspReading(None, None)] * 3)
        modes.append(cmds[0].mode)
        zs.append(cmds[0].p_ref_W[2])
    # backed off along the outward normal, then down to 2 cm over the ground, then idle
    assert modes[-1] == "idle" and "free" in modes
    back = p_lost - 0.1 * n0
    assert np.allclose(cmds[0].p_ref_W[:2], back[:2], atol=1e-9)
    assert zs[-1] == pytest.approx(-0.02)
    assert max(np.diff(zs)) / 0.01 <= 0.3 + 1e-6  # descends at ≤ 0.3 m/s (NED: z grows downward)
