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
