"""Layer 3 (control/qm_force.py): what the end-effector feedback sees in the directions the arm cannot move."""

import numpy as np
import pytest

from qmhil.config import AgentGains, LinkConfig, VehicleConfig
from qmhil.control.qm_force import ForceSetpoint, QMForceController, Telemetry
from qmhil.model.qm import decompose
from qmhil.rotations import rot_to_quat, rpy_to_rot

VEHICLE = VehicleConfig(
    base_mass_kg=2.0,
    base_inertia_kgm2=(0.05, 0.05, 0.08),
    arm_mount_B_m=(0.0, 0.0, 0.08),
    links=(LinkConfig(mass_kg=0.5, length_m=0.4), LinkConfig(mass_kg=0.4, length_m=0.3)),
)
THETA = np.array([0.9, -1.2])


def _telemetry(roll: float = 0.0, roll_rate: float = 0.0, dp=(0.0, 0.0, 0.0)) -> Telemetry:
    return Telemetry(0, rot_to_quat(rpy_to_rot(roll, 0.0, 0.0)), np.array([roll_rate, 0.0, 0.0]),
                     np.array([0.0, 0.0, -1.5]) + np.asarray(dp), np.zeros(3), THETA.copy(), np.zeros(2))


def _setpoint() -> ForceSetpoint:
    z = np.zeros(3)
    return ForceSetpoint(z, z, z, z, 0.0, np.array([1.0, 0.0, 0.0]), z, z)


def _feedback(flag: bool, tm: Telemetry) -> np.ndarray:
    ctl = QMForceController(VEHICLE, AgentGains(centroid_feedback_unactuated=flag, tangent_hold_per_s=0.0), 0.005)
    st = ctl.init_state(_telemetry())
    _, out = ctl.step(st, tm, _setpoint(), np.zeros(3), np.zeros(3))
    return out.feedback_W


@pytest.mark.parametrize("n_arm", [0, 1, 2, 3])
def test_unactuated_projector_is_the_complement_of_the_arm_columns(n_arm):
    rng = np.random.default_rng(n_arm)
    B_th = rng.normal(size=(3, n_arm))
    P = QMForceController._unactuated_projector(B_th)
    assert np.allclose(P, P.T) and np.allclose(P @ P, P, atol=1e-12)
    assert np.allclose(P @ B_th, 0.0, atol=1e-12)
    assert round(float(np.trace(P))) == 3 - min(n_arm, 3)


def test_base_roll_swing_is_not_fed_back_sideways():
    # Roll the base about the centroid with the arm joints fixed (what an attitude change does to a free
    # vehicle): the end-effector, 0.4 m below, swings sideways — the direction a planar arm cannot move.
    # With the flag that swing is not position error.
    ctl = QMForceController(VEHICLE, AgentGains(), 0.005)
    shift = ctl.decompose(_telemetry()).p_L_W - ctl.decompose(_telemetry(roll=0.1)).p_L_W
    tm = _telemetry(roll=0.1, dp=shift)
    assert np.allclose(ctl.decompose(tm).p_L_W, ctl.decompose(_telemetry()).p_L_W)
    fb_paper = _feedback(False, tm)
    fb_ours = _feedback(True, tm)
    assert abs(fb_paper[1]) > 0.05  # the paper's e_p sees the swing: a lateral command
    assert abs(fb_ours[1]) < 0.05 * abs(fb_paper[1])
    # in the arm's plane nothing changes
    assert fb_ours[0] == pytest.approx(fb_paper[0], rel=1e-9, abs=1e-9)


def test_sideways_centroid_error_is_still_corrected():
    # a real lateral offset of the whole vehicle is position error in both variants, same magnitude
    tm = _telemetry(dp=(0.0, 0.05, 0.0))
    fb_paper = _feedback(False, tm)
    fb_ours = _feedback(True, tm)
    assert fb_ours[1] < -0.3
    assert fb_ours[1] == pytest.approx(fb_paper[1], rel=1e-6)


def test_yaw_correction_moves_the_end_effector_by_k_times_its_error_along_the_unactuated_direction():
    k = 0.5
    ctl = QMForceController(VEHICLE, AgentGains(yaw_tangent_gain=k), 0.005)
    tm = _telemetry()
    d = ctl.decompose(tm)
    B_th = d.B[:, 3:]
    u = np.cross(B_th[:, 0], B_th[:, 1])
    u /= np.linalg.norm(u)
    r_BE = d.p_e_W - tm.p_WB
    e = 0.01
    dpsi = ctl._yaw_correction(B_th, e * u, r_BE)
    # turn the base by dpsi (yaw of the ZYX coordinates) and measure where the end-effector went
    q, v = ctl.generalized_state(tm)
    q[3] += dpsi
    moved = decompose(ctl.qm, q, v).p_e_W - d.p_e_W
    assert float(u @ moved) == pytest.approx(k * e, rel=0.02)
    # an error in the arm's plane is the arm's to correct: no yaw
    in_plane = B_th[:, 0] / np.linalg.norm(B_th[:, 0])
    assert ctl._yaw_correction(B_th, 0.01 * in_plane, r_BE) == pytest.approx(0.0, abs=1e-9)
    # clipped
    assert abs(ctl._yaw_correction(B_th, 10.0 * u, r_BE)) == pytest.approx(ctl.gains.yaw_tangent_max_rad)


def test_tick_outputs_agree_with_the_model_the_rotor_curve_and_the_attitude_construction():
    # Independent references for the compiled tick: Pinocchio's decomposition (model/qm.py), the rotor
    # curve (command_to_thrust), the rotation helpers; and the tick's own (q, v) against the Python ZYX
    # kinematics.
    from qmhil.control.qm_force import zyx_rates_from_body_rates
    from qmhil.model.rotors import command_to_thrust
    from qmhil.rotations import quat_to_rot, rot_to_rpy

    rng = np.random.default_rng(7)
    ctl = QMForceController(VEHICLE, AgentGains(yaw_tangent_gain=0.5), 0.005)
    st = ctl.init_state(_telemetry())
    for _ in range(50):
        q_WB = rng.normal(size=4)
        q_WB[0] = abs(q_WB[0]) + 2.0  # moderate tilts
        q_WB /= np.linalg.norm(q_WB)
        tm = Telemetry(0, q_WB, rng.normal(0, 0.5, 3), rng.normal(0, 0.2, 3) + [0, 0, -1.5], rng.normal(0, 0.3, 3),
                       THETA + rng.normal(0, 0.3, 2), rng.normal(0, 0.5, 2))
        n = rng.normal(size=3)
        sp = ForceSetpoint(rng.normal(0, 2, 3), rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3),
                           float(rng.uniform(-3, 3)), n / np.linalg.norm(n), rng.normal(0, 0.1, 3),
                           rng.normal(0, 0.1, 3))
        f_hat = rng.normal(0, 2, 3)
        st, out = ctl.step(st, tm, sp, f_hat, rng.normal(0, 1, 3))
        d = decompose(ctl.qm, *ctl.generalized_state(tm))
        assert out.sigma == pytest.approx(min(d.sigma, ctl.sigma_max), rel=1e-12)
        np.testing.assert_allclose(out.p_e_W, d.p_e_W, rtol=0, atol=1e-14)
        # thrust: the projection of −τ_L^d on the body's thrust axis, clipped, through the rotor curve
        thrust = min(max(float(-out.tau_L_d_W @ d.R_WB[:, 2]), 0.0), ctl.thrust_max_N)
        assert out.thrust_N == pytest.approx(thrust, rel=1e-12, abs=1e-12)
        assert 4.0 * float(command_to_thrust(np.array([out.thrust_norm]), ctl.rotors)[0]) == pytest.approx(thrust,
                                                                                                         rel=1e-9)
        # attitude: thrust axis along −τ_L^d (or tilted to the limit), b2 ⟂ the commanded heading
        R_d = quat_to_rot(out.q_d_WB)
        assert out.q_d_WB[0] >= 0.0 and np.linalg.norm(out.q_d_WB) == pytest.approx(1.0, abs=1e-12)
        b3 = -out.tau_L_d_W / np.linalg.norm(out.tau_L_d_W)
        if b3[2] > 1e-3 and np.arccos(b3[2]) <= ctl.gains.max_tilt_rad:
            np.testing.assert_allclose(R_d[:, 2], b3, atol=1e-12)
        # generalized state vs the Python ZYX kinematics
        q, v = ctl.generalized_state(tm)
        rpy = rot_to_rpy(quat_to_rot(tm.q_WB))
        np.testing.assert_allclose(q[3:6], rpy[::-1], atol=1e-14)
        np.testing.assert_allclose(v[3:6], zyx_rates_from_body_rates(rpy, tm.omega_B)[::-1], atol=1e-13)
        assert np.isfinite(out.joint_torque_Nm).all()
        assert np.all(np.abs(out.joint_torque_Nm) <= ctl._torque_limits)
