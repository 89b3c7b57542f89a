"""AgentLink ↔ Px4Mock over the in-memory pipe: offboard sequence, retries, failsafe, validation, telemetry."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_mocks.px4 import NavState, Px4Mock, Px4MockConfig, VehicleEstimate
from qmhil.link.codec import MavCodec, decode_param_value, encode_param_value
from qmhil.link.codec import mavlink as M
from qmhil.link.mavlink_link import AgentLink, AgentLinkConfig, LinkState
from qmhil.link.pipe import DatagramPipe, LoopbackLink

STEP_NS = 4_000_000


class Loop:
    """Mock at 250 Hz, agent at 50 Hz setpoints, both ticking, pipe pumped every step."""

    def __init__(self, agent_cfg: AgentLinkConfig | None = None, **params: float) -> None:
        self.mock = Px4Mock(Px4MockConfig(sysid=2, params=params))
        self.agent = AgentLink(agent_cfg or AgentLinkConfig(sysid=2, target_sysid=2))
        self.sent: list[tuple[int, object]] = []  # everything the agent put on the wire, decoded
        spy = MavCodec(200, 1)

        def record(d: bytes) -> list[bytes]:
            self.sent.extend((self.t, m) for m in spy.decode_datagram(d))
            return [d]

        self.link = LoopbackLink(self.agent, self.mock, pipe=DatagramPipe(fault_ab=record))
        self.t = 0
        self.setpoints = True
        self.q_sp = np.array([1.0, 0.0, 0.0, 0.0])
        self.thrust = 0.0

    def run(self, seconds: float) -> None:
        end = self.t + int(seconds * 1e9)
        while self.t < end:
            self.t += STEP_NS
            est = VehicleEstimate(self.t, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3))
            self.mock.tick(self.t, est)
            if self.setpoints and (self.t // STEP_NS) % 5 == 0:
                self.agent.send_attitude_target(self.t, self.q_sp, self.thrust)
            self.agent.tick(self.t)
            self.link.pump(self.t)

    def run_until(self, state: LinkState, timeout_s: float = 10.0) -> None:
        end = self.t + int(timeout_s * 1e9)
        while self.agent.state != state and self.t < end:
            self.run(0.02)
        assert self.agent.state == state, (self.agent.state, self.agent.last_error)

    def sent_of(self, name: str) -> list[tuple[int, object]]:
        return [(t, m) for t, m in self.sent if m.get_type() == name]  # type: ignore[attr-defined]


def test_full_sequence_to_offboard_active() -> None:
    lp = Loop()
    lp.run_until(LinkState.OFFBOARD_ACTIVE)
    assert lp.mock.nav_state == NavState.OFFBOARD and lp.mock.armed
    tel = lp.agent.telemetry(lp.t)
    assert tel.armed and tel.offboard and tel.mode == "OFFBOARD" and tel.link_healthy
    assert all(r == M.MAV_RESULT_ACCEPTED for r in lp.agent.interval_results.values())
    assert lp.mock.message_interval_us(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION) == 10_000
    # the agent never asked for OFFBOARD before its own ≥ 1 s pre-stream
    first_sp = lp.sent_of("SET_ATTITUDE_TARGET")[0][0]
    modes = [t for t, m in lp.sent_of("COMMAND_LONG") if m.command == M.MAV_CMD_DO_SET_MODE]  # type: ignore[attr-defined]
    assert modes and modes[0] - first_sp >= 1.0e9
    # every setpoint it sent used the attitude branch with thrust, never THROTTLE_IGNORE
    masks = {m.type_mask for _, m in lp.sent_of("SET_ATTITUDE_TARGET")}  # type: ignore[attr-defined]
    assert masks == {7}
    # heartbeats: onboard controller, 1 Hz
    hbs = lp.sent_of("HEARTBEAT")
    assert all(m.type == M.MAV_TYPE_ONBOARD_CONTROLLER for _, m in hbs)  # type: ignore[attr-defined]
    assert abs(len(hbs) - lp.t / 1e9) <= 1.5
    assert (hbs[0][1].get_srcSystem(), hbs[0][1].get_srcComponent()) == (2, 191)  # type: ignore[attr-defined]


def test_attitude_telemetry_reaches_the_agent() -> None:
    lp = Loop()
    lp.run_until(LinkState.OFFBOARD_ACTIVE)
    n0 = lp.agent.codec.stats.frames_ok
    lp.run(1.0)
    tel = lp.agent.telemetry(lp.t)
    assert tel.attitude_ns is not None and lp.t - tel.attitude_ns <= 12_000_000
    np.testing.assert_allclose(tel.q_WB, [1, 0, 0, 0])
    assert tel.position_ns is not None
    assert lp.agent.codec.stats.frames_ok - n0 >= 150  # ≈ 100 Hz attitude + 50 Hz position + the rest
    assert tel.timesync_offset_ns is not None and abs(tel.timesync_offset_ns) <= 2 * STEP_NS
    assert tel.bad_packets == 0


def test_too_short_prestream_is_nacked_then_retried() -> None:
    lp = Loop(AgentLinkConfig(sysid=2, target_sysid=2, prestream_s=0.3, command_retries=10))
    lp.run_until(LinkState.OFFBOARD_ACTIVE)
    modes = [r.result for r in lp.agent.command_results if r.tag == "set_mode"]
    assert modes[0] == M.MAV_RESULT_TEMPORARILY_REJECTED and modes[-1] == M.MAV_RESULT_ACCEPTED


def test_failsafe_on_setpoint_stop_and_no_automatic_return() -> None:
    lp = Loop(COM_OBL_RC_ACT=5, COM_OF_LOSS_T=0.5)
    lp.run_until(LinkState.OFFBOARD_ACTIVE)
    lp.run(0.5)
    lp.setpoints = False  # control loop hung, link alive
    t_stop = lp.t
    lp.run(0.6)
    assert lp.mock.nav_state == NavState.HOLD
    fs = [e for e in lp.mock.events if e.kind == "failsafe"]
    last_sp = lp.sent_of("SET_ATTITUDE_TARGET")[-1][0]
    assert last_sp <= t_stop and 0.5e9 < fs[0].t_ns - last_sp <= 0.5e9 + STEP_NS
    lp.run(1.5)  # the next heartbeat shows it
    assert lp.agent.state == LinkState.LOST and "left OFFBOARD" in (lp.agent.last_error or "")
    lp.setpoints = True
    lp.run(3.0)
    assert lp.agent.state == LinkState.LOST and lp.mock.nav_state == NavState.HOLD  # no silent re-entry
    lp.agent.engage(lp.t)
    lp.run_until(LinkState.OFFBOARD_ACTIVE)
    assert lp.mock.nav_state == NavState.OFFBOARD


def test_link_cut_marks_unhealthy_and_lost() -> None:
    lp = Loop(COM_OBL_RC_ACT=4)
    lp.run_until(LinkState.OFFBOARD_ACTIVE)
    lp.link.enabled = False
    lp.run(5.0)
    tel = lp.agent.telemetry(lp.t)
    assert not tel.link_healthy and lp.agent.state == LinkState.LOST
    assert lp.mock.nav_state == NavState.LAND  # the autopilot saw the setpoints stop
    lp.link.enabled = True
    lp.run(2.0)
    assert lp.agent.telemetry(lp.t).link_healthy and lp.agent.state == LinkState.LOST


@pytest.mark.parametrize(
    ("q", "thrust", "yaw_rate", "reason"),
    [
        ((np.nan, 0, 0, 0), 0.5, None, "nonfinite_quaternion"),
        ((1, 0, 0, np.inf), 0.5, None, "nonfinite_quaternion"),
        ((0.5, 0, 0, 0), 0.5, None, "nonunit_quaternion"),
        ((0, 0, 0, 0), 0.5, None, "nonunit_quaternion"),
        ((1, 0, 0, 0), np.nan, None, "nonfinite_thrust"),
        ((1, 0, 0, 0), -np.inf, None, "nonfinite_thrust"),
        ((1, 0, 0, 0), 0.5, np.nan, "nonfinite_yaw_rate"),
        ((1, 0, 0), 0.5, None, "bad_shape"),
    ],
)
def test_agent_refuses_bad_setpoints(q, thrust, yaw_rate, reason) -> None:  # type: ignore[no-untyped-def]
    agent = AgentLink(AgentLinkConfig(sysid=2, target_sysid=2))
    assert agent.send_attitude_target(0, q, thrust, yaw_rate) is False
    assert agent.outbox() == [] and agent.refusals == {reason: 1}


def test_agent_normalises_small_errors_clamps_thrust_and_sets_mask() -> None:
    agent = AgentLink(AgentLinkConfig(sysid=2, target_sysid=2))
    peer = MavCodec(2, 1)
    assert agent.send_attitude_target(0, (1.01, 0, 0, 0), 1.7)
    assert agent.send_attitude_target(0, (1, 0, 0, 0), -0.2, yaw_rate=0.3)
    msgs = [m for d in agent.outbox() for m in peer.decode_datagram(d)]
    assert msgs[0].q == pytest.approx([1, 0, 0, 0]) and msgs[0].thrust == 1.0 and msgs[0].type_mask == 7
    assert msgs[1].thrust == 0.0 and msgs[1].type_mask == 3 and msgs[1].body_yaw_rate == pytest.approx(0.3)
    assert (msgs[0].target_system, msgs[0].target_component) == (2, 1)


def test_rate_target_and_its_validation() -> None:
    agent = AgentLink(AgentLinkConfig(sysid=2, target_sysid=2))
    assert not agent.send_rate_target(0, (np.nan, 0, 0), 0.5)
    assert agent.send_rate_target(0, (0.1, 0.2, 0.3), 0.5)
    (msg,) = [m for d in agent.outbox() for m in MavCodec(2, 1).decode_datagram(d)]
    assert msg.type_mask == M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    assert (msg.body_roll_rate, msg.body_pitch_rate) == pytest.approx((0.1, 0.2))


def test_params_through_the_agent() -> None:
    lp = Loop(COM_OBL_RC_ACT=4)
    lp.run(0.5)
    lp.agent.request_param(lp.t, "COM_OBL_RC_ACT")
    lp.agent.request_param(lp.t, "COM_OF_LOSS_T")
    lp.run(0.05)
    assert lp.agent.params["COM_OBL_RC_ACT"].value == 4
    assert lp.agent.params["COM_OF_LOSS_T"].value == pytest.approx(1.0)
    lp.agent.set_param(lp.t, "COM_OBL_RC_ACT", 5, M.MAV_PARAM_TYPE_INT32)
    lp.run(0.05)
    assert lp.agent.params["COM_OBL_RC_ACT"].value == 5 and lp.mock.params.get("COM_OBL_RC_ACT") == 5
    lp.agent.request_all_params(lp.t)
    lp.run(0.05)
    assert len(lp.agent.params) == len(lp.mock.params)


def test_agent_survives_garbage() -> None:
    lp = Loop()
    lp.run(0.5)
    rng = np.random.default_rng(5)
    for _ in range(200):
        lp.agent.receive(rng.integers(0, 256, rng.integers(1, 300)).astype(np.uint8).tobytes(), lp.t)
    lp.agent.receive(b"\xfd\xfe" + bytes(10), lp.t)
    assert lp.agent.codec.stats.bad_total >= 200
    lp.run_until(LinkState.OFFBOARD_ACTIVE)


def test_hold_and_land_requests() -> None:
    lp = Loop()
    lp.run_until(LinkState.OFFBOARD_ACTIVE)
    lp.agent.request_land(lp.t)
    lp.run(0.1)
    assert lp.mock.nav_state == NavState.LAND
    assert lp.agent.command_results[-1].tag == "land" and lp.agent.command_results[-1].result == 0
    lp.run(1.5)
    assert lp.agent.state == LinkState.LOST  # it left OFFBOARD, on our request


def test_config_refuses_autopilot_ids() -> None:
    with pytest.raises(ValueError):
        AgentLinkConfig(sysid=1, target_sysid=1, compid=1, target_compid=1)


def test_command_timeout_is_reported() -> None:
    agent = AgentLink(AgentLinkConfig(sysid=2, target_sysid=2, command_retries=2))
    agent.command(0, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    for k in range(1, 40):
        agent.tick(k * 100_000_000)
    res = agent.command_results[-1]
    assert res.result is None and res.attempts == 3
    sent = [m for d in agent.outbox() for m in MavCodec(2, 1).decode_datagram(d) if m.get_type() == "COMMAND_LONG"]
    assert [m.confirmation for m in sent] == [0, 1, 2]


@pytest.mark.parametrize("value", [0, 1, 5, -7, 2**31 - 1])
def test_int_param_encoding_is_bytewise_and_round_trips(value: int) -> None:
    wire = encode_param_value(value, M.MAV_PARAM_TYPE_INT32)
    assert decode_param_value(wire, M.MAV_PARAM_TYPE_INT32) == value
    if value:
        assert wire != float(value)
