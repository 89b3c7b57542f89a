"""PX4 mock: offboard entry gating, offboard-loss failsafes, setpoint validation, type_mask semantics."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_mocks.core import quat
from firmware_mocks.core.controller import ControllerParams
from firmware_mocks.px4 import NavState, Px4Mock, Px4MockConfig
from firmware_mocks.testing import MavPeer, Px4Bench, RigidBodyQuad
from qmhil.link.codec import mavlink as M
from qmhil.link.px4_modes import Px4AutoSubMode, Px4MainMode, custom_mode

OFFBOARD = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Px4MainMode.OFFBOARD, 0)


def _bench(plant: bool = False, **params: float) -> Px4Bench:
    body = RigidBodyQuad(mass_kg=2.0)
    cfg = Px4MockConfig(params=params, mass_kg=body.mass_kg, controller=ControllerParams(geometry=body.geometry))
    return Px4Bench(Px4Mock(cfg), MavPeer(255, 190), body if plant else None)


def _stream(bench: Px4Bench, hz: float = 50.0, q=(1.0, 0.0, 0.0, 0.0), thrust: float = 0.0, mask: int = 7) -> None:
    bench.every(1.0 / hz, lambda b: b.deliver(b.peer.attitude_target(q, thrust, mask, now_ns=b.t_ns)))


def _set_mode(bench: Px4Bench, main: int, sub: int = 0) -> int:
    n = len(bench.peer.acks(M.MAV_CMD_DO_SET_MODE))
    bench.deliver(bench.peer.command_long(1, 1, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub))
    acks = bench.peer.acks(M.MAV_CMD_DO_SET_MODE)
    assert len(acks) == n + 1
    return int(acks[-1].result)


def _arm(bench: Px4Bench, arm: bool = True, force: bool = False) -> int:
    n = len(bench.peer.acks(M.MAV_CMD_COMPONENT_ARM_DISARM))
    bench.deliver(bench.peer.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0,
                                          21196.0 if force else 0.0))  # fmt: skip
    acks = bench.peer.acks(M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert len(acks) == n + 1
    return int(acks[-1].result)


def _engage(bench: Px4Bench, thrust: float = 0.0, hz: float = 50.0) -> None:
    _stream(bench, hz=hz, thrust=thrust)
    bench.advance(1.2)
    assert _set_mode(bench, Px4MainMode.OFFBOARD) == M.MAV_RESULT_ACCEPTED
    assert _arm(bench) == M.MAV_RESULT_ACCEPTED


def test_no_offboard_without_prestream() -> None:
    b = _bench()
    b.advance(0.5)
    assert _set_mode(b, Px4MainMode.OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED
    _stream(b)
    b.advance(0.6)  # 0.6 s of setpoints: not enough
    assert _set_mode(b, Px4MainMode.OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert b.mock.nav_state == NavState.HOLD
    b.advance(0.5)  # now > 1 s
    assert _set_mode(b, Px4MainMode.OFFBOARD) == M.MAV_RESULT_ACCEPTED
    assert b.mock.nav_state == NavState.OFFBOARD
    b.advance(1.1)
    hb = b.peer.of_type("HEARTBEAT")[-1]
    assert hb.custom_mode == 6 << 16 == 393216
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_slow_stream_does_not_count_as_proof_of_life() -> None:
    b = _bench()
    _stream(b, hz=1.5)  # below 2 Hz: every gap restarts the stream
    b.advance(3.0)
    assert _set_mode(b, Px4MainMode.OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED
    b.clear_callbacks()
    _stream(b, hz=2.5)
    b.advance(2.0)
    assert _set_mode(b, Px4MainMode.OFFBOARD) == M.MAV_RESULT_ACCEPTED


def test_arming_needs_estimate_and_offboard_signal() -> None:
    b = _bench()
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))  # no tick yet: no estimate
    assert b.peer.acks()[-1].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    _engage(b)
    assert b.mock.armed
    b.advance(1.1)
    assert b.peer.of_type("HEARTBEAT")[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.parametrize(
    ("action", "nav", "armed_after"),
    [
        (5, NavState.HOLD, True),
        (4, NavState.LAND, True),
        (0, NavState.POSCTL, True),
        (6, NavState.TERMINATION, True),
        (7, NavState.HOLD, False),
    ],
)
def test_offboard_loss_failsafe_deadline(action: int, nav: NavState, armed_after: bool) -> None:
    b = _bench(COM_OBL_RC_ACT=action, COM_OF_LOSS_T=0.6)
    _engage(b)
    b.advance(0.5)
    b.clear_callbacks()  # the agent stops
    last_sp = max(e.t_ns for e in [b.mock._offboard_sp] if e is not None)  # noqa: SLF001
    tick_ns = int(1e9 / b.mock.config.control_rate_hz)
    b.advance(0.6 - 0.01)
    assert b.mock.nav_state == NavState.OFFBOARD  # not before COM_OF_LOSS_T
    b.advance(0.02)
    assert b.mock.nav_state == nav
    assert b.mock.armed is armed_after
    fs = [e for e in b.mock.drain_events() if e.kind == "failsafe"]
    assert len(fs) == 1
    assert 0.6e9 < fs[0].t_ns - last_sp <= 0.6e9 + tick_ns
    if nav == NavState.TERMINATION:
        assert all(u == 0.0 for u in b.mock.actuator_controls().motor_commands_u)
    # returning setpoints do not bring OFFBOARD back
    _stream(b)
    b.advance(2.0)
    assert b.mock.nav_state == nav


def test_land_failsafe_descends_level_and_disarms_on_ground() -> None:
    b = _bench(plant=True, COM_OBL_RC_ACT=4)
    hover = b.mock.params.get_float("MPC_THR_HOVER")
    _engage(b, thrust=hover * 1.06)
    b.advance(2.5)
    assert b.plant is not None and b.plant.p_W[2] < -1.0  # climbed
    b.clear_callbacks()
    b.advance(1.2)
    assert b.mock.nav_state == NavState.LAND
    vz = []
    for _ in range(20):
        b.advance(0.25)
        vz.append(float(b.plant.v_W[2]))
        tilt = np.degrees(np.arccos(np.clip(quat.to_rotation_matrix(b.plant.q_WB)[2, 2], -1, 1)))
        assert tilt < 5.0
    assert 0.4 < np.median(vz) < 1.0  # descending at about MPC_LAND_SPEED (0.7 m/s)
    b.advance(15.0)
    assert b.plant.p_W[2] == 0.0 and not b.mock.armed  # landed and auto-disarmed
    assert any(e.text == "auto-disarm after landing" for e in b.mock.events)


def test_hold_failsafe_keeps_altitude() -> None:
    b = _bench(plant=True, COM_OBL_RC_ACT=5)
    hover = b.mock.params.get_float("MPC_THR_HOVER")
    _engage(b, thrust=hover * 1.06)
    b.advance(2.0)
    b.clear_callbacks()
    b.advance(1.2)
    assert b.mock.nav_state == NavState.HOLD
    b.advance(6.0)
    z1 = float(b.plant.p_W[2])  # type: ignore[union-attr]
    b.advance(4.0)
    assert abs(float(b.plant.p_W[2]) - z1) < 0.15  # type: ignore[union-attr]
    assert abs(float(b.plant.v_W[2])) < 0.1  # type: ignore[union-attr]
    assert b.mock.armed


@pytest.mark.parametrize(
    ("q", "thrust", "rates", "mask", "reason"),
    [
        ((np.nan, 0, 0, 0), 0.5, (0, 0, 0), 7, "nonfinite_quaternion"),
        ((1, 0, np.inf, 0), 0.5, (0, 0, 0), 7, "nonfinite_quaternion"),
        ((0.9, 0, 0, 0), 0.5, (0, 0, 0), 7, "nonunit_quaternion"),
        ((0, 0, 0, 0), 0.5, (0, 0, 0), 7, "nonunit_quaternion"),
        ((1, 0, 0, 0), np.nan, (0, 0, 0), 7, "nonfinite_thrust"),
        ((1, 0, 0, 0), np.inf, (0, 0, 0), 7, "nonfinite_thrust"),
        ((1, 0, 0, 0), 0.5, (0, 0, np.nan), 3, "nonfinite_rate"),
        ((1, 0, 0, 0), 0.5, (np.inf, 0, 0), 128, "nonfinite_rate"),
    ],
)
def test_bad_setpoints_rejected_and_never_reach_the_core(q, thrust, rates, mask, reason) -> None:  # type: ignore[no-untyped-def]
    b = _bench()
    _engage(b, thrust=0.3)
    b.advance(0.2)
    good = b.mock._offboard_sp  # noqa: SLF001
    assert good is not None
    accepted = b.mock.counters.setpoints_accepted
    b.clear_callbacks()
    for _ in range(60):  # 1.2 s > COM_OF_LOSS_T
        b.deliver(b.peer.attitude_target(q, thrust, mask, rates, now_ns=b.t_ns))
        b.advance(0.02)
    assert b.mock.counters.rejections[reason] == 60
    assert b.mock.counters.setpoints_accepted == accepted
    assert b.mock._offboard_sp is good  # noqa: SLF001
    assert np.all(np.isfinite(b.mock.actuator_controls().motor_commands_u))
    # bad setpoints are not proof of life either
    assert b.mock.nav_state != NavState.OFFBOARD


def test_throttle_ignore_leaves_zero_thrust_as_px4() -> None:
    b = _bench()
    mask = 7 | M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    _stream(b, thrust=0.8, mask=mask)
    b.advance(1.2)
    assert _set_mode(b, Px4MainMode.OFFBOARD) == M.MAV_RESULT_ACCEPTED
    assert _arm(b) == M.MAV_RESULT_ACCEPTED
    b.advance(0.5)
    sp = b.mock._offboard_sp  # noqa: SLF001
    assert sp is not None and sp.thrust_norm == 0.0
    targets = b.peer.of_type("ATTITUDE_TARGET")
    assert targets and targets[-1].thrust == 0.0
    assert max(b.mock.actuator_controls().motor_commands_u) < 0.05


def test_rate_branch_and_ignored_masks() -> None:
    b = _bench()
    # bit 128 with roll/pitch rates ignored: no branch, not proof of life
    _stream(b, mask=128 | 1 | 2)
    b.advance(1.5)
    assert b.mock.counters.setpoints_accepted == 0
    assert b.mock.counters.setpoints_ignored > 0
    assert _set_mode(b, Px4MainMode.OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED
    b.clear_callbacks()
    # rate branch: attitude ignored, rates used (yaw rate ignored → 0)
    b.every(0.02, lambda bb: bb.deliver(bb.peer.attitude_target((0, 0, 0, 0), 0.4, 128 | 4, (0.3, -0.2, 9.0),
                                                                now_ns=bb.t_ns)))  # fmt: skip
    b.advance(1.2)
    sp = b.mock._offboard_sp  # noqa: SLF001
    assert sp is not None and sp.q_sp is None and sp.rate_sp_B is not None
    assert list(sp.rate_sp_B) == pytest.approx([0.3, -0.2, 0.0])
    assert _set_mode(b, Px4MainMode.OFFBOARD) == M.MAV_RESULT_ACCEPTED


def test_setpoint_targeting_and_own_id() -> None:
    b = _bench()
    b.deliver(b.peer.attitude_target(target=(2, 1)))  # another vehicle
    b.deliver(b.peer.attitude_target(target=(1, 5)))  # another component
    assert b.mock.counters.setpoints_ignored == 2
    b.deliver(b.peer.attitude_target(target=(0, 0)))  # broadcast is accepted
    b.deliver(b.peer.attitude_target(target=(1, 1)))
    assert b.mock.counters.setpoints_accepted == 2
    imposter = MavPeer(1, 1)  # the mock's own ids
    b.deliver(imposter.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    b.deliver(imposter.attitude_target())
    assert b.mock.counters.own_id_ignored == 2
    assert not imposter.received and not b.peer.acks()


def test_mode_commands_and_px4_quirks() -> None:
    b = _bench()
    b.advance(0.1)
    assert _set_mode(b, Px4MainMode.AUTO, Px4AutoSubMode.MISSION) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert _set_mode(b, Px4MainMode.STABILIZED) == M.MAV_RESULT_TEMPORARILY_REJECTED  # no RC
    # the packed custom_mode word in param2 matches no mode: ACCEPTED and nothing changes (as PX4)
    assert _set_mode(b, custom_mode(Px4MainMode.OFFBOARD)) == M.MAV_RESULT_ACCEPTED
    assert b.mock.nav_state == NavState.HOLD
    assert _set_mode(b, Px4MainMode.AUTO, Px4AutoSubMode.LAND) == M.MAV_RESULT_ACCEPTED
    assert b.mock.nav_state == NavState.LAND
    assert _set_mode(b, Px4MainMode.POSCTL) == M.MAV_RESULT_ACCEPTED
    assert _arm(b, arm=False) == M.MAV_RESULT_ACCEPTED  # already disarmed


def test_disarm_in_air_needs_force() -> None:
    b = _bench(plant=True)
    hover = b.mock.params.get_float("MPC_THR_HOVER")
    _engage(b, thrust=min(1.0, hover * 1.1))
    b.advance(2.0)
    assert not b.mock.landed
    assert _arm(b, arm=False) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert b.mock.armed
    assert _arm(b, arm=False, force=True) == M.MAV_RESULT_ACCEPTED
    assert not b.mock.armed


def test_auto_disarm_without_takeoff() -> None:
    b = _bench(COM_DISARM_PRFLT=3.0)
    _engage(b, thrust=0.0)
    b.advance(2.5)
    assert b.mock.armed
    b.advance(1.0)
    assert not b.mock.armed


def test_px4_code_gating_option_needs_only_a_fresh_setpoint() -> None:
    b = Px4Bench(Px4Mock(Px4MockConfig(offboard_min_stream_s=0.0)), MavPeer(255, 190))
    b.advance(0.1)
    assert _set_mode(b, Px4MainMode.OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED
    b.deliver(b.peer.attitude_target(now_ns=b.t_ns))
    assert _set_mode(b, Px4MainMode.OFFBOARD) == M.MAV_RESULT_ACCEPTED
