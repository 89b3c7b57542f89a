"""PX4 mock on the wire: heartbeat, command ACKs, parameters, message intervals, TIMESYNC, bad bytes, signing."""

from __future__ import annotations

import random

import pytest

from firmware_mocks.px4 import DEFAULT_STREAM_HZ, Px4Mock, Px4MockConfig
from firmware_mocks.testing import MavPeer, Px4Bench
from qmhil.link.codec import MavCodec, SigningConfig, decode_param_value, encode_param_value
from qmhil.link.codec import mavlink as M

INT32, REAL32 = M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32


def _bench(**kw: object) -> Px4Bench:
    return Px4Bench(Px4Mock(Px4MockConfig(**kw)), MavPeer(255, 190))  # type: ignore[arg-type]


def test_heartbeat_identity_and_rate() -> None:
    b = _bench(sysid=3)
    b.advance(10.0)
    hbs = b.peer.of_type("HEARTBEAT")
    assert len(hbs) in (10, 11)
    hb = hbs[-1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (3, 1)
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == (4 << 16) | (3 << 24)  # AUTO.LOITER
    assert hb.system_status == M.MAV_STATE_STANDBY and hb.mavlink_version == 3


def test_default_and_requested_message_intervals() -> None:
    b = _bench()
    b.advance(2.0)
    b.peer.received.clear()
    b.advance(10.0)
    for mid, hz in DEFAULT_STREAM_HZ.items():
        name = M.mavlink_map[mid].msgname
        if name == "ATTITUDE_TARGET":
            continue  # only while armed
        n = len(b.peer.of_type(name))
        assert abs(n - hz * 10) <= 1, (name, n)
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 5000))
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU, -1))
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ALTITUDE, 250_000))
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000))  # no such stream
    assert [a.result for a in b.peer.acks(M.MAV_CMD_SET_MESSAGE_INTERVAL)] == [0, 0, 0, M.MAV_RESULT_FAILED]
    b.peer.received.clear()
    b.advance(10.0, dt_s=0.002)
    assert abs(len(b.peer.of_type("ATTITUDE_QUATERNION")) - 2000) <= 2
    assert len(b.peer.of_type("HIGHRES_IMU")) == 0
    assert abs(len(b.peer.of_type("ALTITUDE")) - 40) <= 1
    # 0 restores the default
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU, 0))
    assert b.mock.message_interval_us(M.MAVLINK_MSG_ID_HIGHRES_IMU) == 20_000
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ALTITUDE))
    mi = b.peer.of_type("MESSAGE_INTERVAL")[-1]
    assert (mi.message_id, mi.interval_us) == (M.MAVLINK_MSG_ID_ALTITUDE, 250_000)


def test_intervals_are_per_link() -> None:
    b = _bench(endpoints=("api", "gcs"))
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1))
    b.advance(2.0)
    assert not b.peer.of_type("ATTITUDE")
    gcs = MavPeer()
    gcs.feed(d for ep, d in b.other if ep == "gcs")
    assert len(gcs.of_type("ATTITUDE")) >= 39


def test_command_acks() -> None:
    b = _bench()
    b.advance(0.1)
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_NAV_TAKEOFF))
    b.deliver(b.peer.command_long(2, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))  # other system
    b.deliver(b.peer.command_long(1, 7, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))  # other component
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 3.0))  # bad param
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_DO_FLIGHTTERMINATION, 1.0))  # not armed
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 12345))
    results = [(a.command, a.result) for a in b.peer.acks()]
    assert results == [
        (M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_UNSUPPORTED),
        (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_FAILED),
        (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_FAILED),
        (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_UNSUPPORTED),
        (M.MAV_CMD_DO_FLIGHTTERMINATION, M.MAV_RESULT_DENIED),
        (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_DENIED),
    ]
    ack = b.peer.acks()[0]
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert not b.mock.armed


def test_target_mismatch_can_be_ignored_like_newer_px4() -> None:
    b = _bench(ack_target_mismatch=False)
    b.deliver(b.peer.command_long(2, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    assert not b.peer.acks() and b.mock.counters.commands_target_mismatch == 1


def test_autopilot_version_by_request_message_and_capabilities() -> None:
    b = _bench()
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    b.deliver(b.peer.command_long(0, 0, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1))  # broadcast is fine here
    versions = b.peer.of_type("AUTOPILOT_VERSION")
    assert len(versions) == 2
    caps = versions[0].capabilities
    assert caps & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and caps & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert caps & M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert [a.result for a in b.peer.acks()] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]


def test_param_list_read_set_round_trip() -> None:
    b = _bench(params={"COM_OBL_RC_ACT": 4})
    mav = b.peer.mav
    b.deliver(b.peer.encode(mav.param_request_list_encode(1, 1)))
    values = b.peer.of_type("PARAM_VALUE")
    count = values[0].param_count
    assert len(values) == count and sorted(v.param_index for v in values) == list(range(count))
    by_name = {v.param_id: v for v in values}
    assert decode_param_value(by_name["COM_OBL_RC_ACT"].param_value, INT32) == 4
    assert by_name["COM_OBL_RC_ACT"].param_type == INT32
    assert by_name["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    assert by_name["MAV_SYS_ID"].param_value != 1.0  # byte-wise, not a float cast
    # read by name and by index
    b.peer.received.clear()
    b.deliver(b.peer.encode(mav.param_request_read_encode(1, 1, b"MPC_THR_HOVER", -1)))
    b.deliver(b.peer.encode(mav.param_request_read_encode(1, 1, b"", by_name["COM_OF_LOSS_T"].param_index)))
    b.deliver(b.peer.encode(mav.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1)))
    assert [v.param_id for v in b.peer.of_type("PARAM_VALUE")] == ["MPC_THR_HOVER", "COM_OF_LOSS_T"]
    # set: INT32 byte-wise and REAL32; the echo carries the new value; the behaviour changes
    b.peer.received.clear()
    b.deliver(b.peer.encode(mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", encode_param_value(5, INT32), INT32)))
    b.deliver(b.peer.encode(mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.5, REAL32)))
    echoes = b.peer.of_type("PARAM_VALUE")
    assert [(e.param_id, decode_param_value(e.param_value, e.param_type)) for e in echoes] == [
        ("COM_OBL_RC_ACT", 5),
        ("COM_OF_LOSS_T", 0.5),
    ]
    assert b.mock.params.get("COM_OBL_RC_ACT") == 5 and b.mock.params.get("COM_OF_LOSS_T") == 0.5
    # type mismatch (a float written to an INT32) and unknown names are refused with a STATUSTEXT
    b.peer.received.clear()
    b.deliver(b.peer.encode(mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", 4.0, REAL32)))
    b.deliver(b.peer.encode(mav.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, REAL32)))
    b.deliver(b.peer.encode(mav.param_set_encode(2, 1, b"COM_OF_LOSS_T", 9.0, REAL32)))  # other system
    assert not b.peer.of_type("PARAM_VALUE")
    assert len(b.peer.of_type("STATUSTEXT")) == 2
    assert b.mock.params.get("COM_OBL_RC_ACT") == 5 and b.mock.params.get("COM_OF_LOSS_T") == 0.5


def test_param_gains_reach_the_controller() -> None:
    b = _bench()
    mav = b.peer.mav
    b.deliver(b.peer.encode(mav.param_set_encode(1, 1, b"MC_ROLL_P", 3.0, REAL32)))
    b.deliver(b.peer.encode(mav.param_set_encode(1, 1, b"MC_AIRMODE", encode_param_value(1, INT32), INT32)))
    assert b.mock._ctrl_params.attitude.k_att[0] == pytest.approx(3.0)  # noqa: SLF001
    assert b.mock._ctrl_params.allow_thrust_increase  # noqa: SLF001


def test_timesync_answer() -> None:
    b = _bench()
    b.advance(1.0)
    b.deliver(b.peer.encode(b.peer.mav.timesync_encode(0, 123456789)))
    b.deliver(b.peer.encode(b.peer.mav.timesync_encode(5, 42)))  # a reply, not a request: ignored
    ts = b.peer.of_type("TIMESYNC")
    assert len(ts) == 1 and ts[0].ts1 == 123456789 and ts[0].tc1 == b.t_ns


def test_bad_bytes_never_break_parsing() -> None:
    b = _bench()
    rng = random.Random(4)
    good = b.peer.encode(b.peer.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
    corrupted = bytearray(good)
    corrupted[12] ^= 0xFF  # payload byte: CRC fails
    cases = [
        bytes(rng.getrandbits(8) for _ in range(300)),
        b"\xfd\xff" + bytes(20),  # truncated frame claiming 255 bytes
        bytes(corrupted),
        good[:-3],
        b"\xfd\x09\x04" + good[3:],  # unknown incompat flag
        b"",
    ]
    for junk in cases:
        before = len(b.peer.of_type("PARAM_VALUE"))
        b.deliver(junk)
        b.deliver(good)  # the next datagram is always decoded: parsing is per datagram
        assert len(b.peer.of_type("PARAM_VALUE")) == before + 1, junk[:8]
        b.deliver(junk + good)  # junk ahead of a frame in one datagram: at most that datagram is lost
    stats = b.mock.codec_stats["api"]
    assert stats.bad_prefix >= 1 and stats.truncated >= 1 and stats.bad_crc >= 1 and stats.bad_incompat_flags >= 1
    # a good frame behind a frame with a valid length but a bad CRC is still decoded
    before = len(b.peer.of_type("PARAM_VALUE"))
    b.deliver(bytes(corrupted) + good)
    assert len(b.peer.of_type("PARAM_VALUE")) == before + 1


def test_fuzzed_datagrams_never_raise() -> None:
    b = _bench()
    rng = random.Random(11)
    frames = [
        b.peer.attitude_target(thrust=0.5),
        b.peer.command_long(1, 1, M.MAV_CMD_DO_SET_MODE, 1, 6),
        b.peer.encode(b.peer.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 1.0, REAL32)),
    ]
    for _ in range(2000):
        d = bytearray(rng.choice(frames))
        for _ in range(rng.randint(1, 4)):
            d[rng.randrange(len(d))] = rng.getrandbits(8)
        b.mock.receive(bytes(d), b.t_ns)
    b.advance(0.1)
    assert b.mock.codec_stats["api"].bad_total > 1000


def test_signing_enforced_when_configured() -> None:
    key = bytes(range(32))
    b = Px4Bench(Px4Mock(Px4MockConfig(signing=SigningConfig(key))), MavPeer(255, 190, signing=SigningConfig(key)))
    b.advance(1.5)
    hb = b.peer.of_type("HEARTBEAT")[-1]
    assert hb._signed  # noqa: SLF001  outgoing telemetry is signed
    b.deliver(b.peer.encode(b.peer.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1), b.t_ns))
    assert len(b.peer.of_type("PARAM_VALUE")) == 1
    # unsigned and wrongly keyed commands are dropped; unsigned HEARTBEAT is allowed (PX4 allow-list)
    stranger = MavPeer(255, 190)
    wrong = MavPeer(255, 190, signing=SigningConfig(bytes(32)))
    b.deliver(stranger.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    b.deliver(wrong.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now_ns=b.t_ns))
    b.deliver(stranger.encode(stranger.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)))
    stats = b.mock.codec_stats["api"]
    assert stats.unsigned_rejected == 1 and stats.bad_signature == 1
    assert b.mock._gcs_heartbeat_ns is not None  # noqa: SLF001  the unsigned HEARTBEAT got through
    assert not b.peer.acks()
    # a replayed signed frame is rejected too
    frame = b.peer.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_ns=b.t_ns)
    b.deliver(frame)
    b.deliver(frame)
    assert len(b.peer.acks()) == 1 and stats.bad_signature == 1 and stats.replayed == 1


def test_forged_frame_does_not_poison_the_replay_window() -> None:
    """A forged frame with a far-future timestamp must not make later genuine frames look replayed."""
    key = bytes(range(32))
    b = Px4Bench(Px4Mock(Px4MockConfig(signing=SigningConfig(key))), MavPeer(255, 190, signing=SigningConfig(key)))
    forger = MavCodec(255, 190, signing=SigningConfig(bytes(32), timestamp_offset_10us=10**12))
    forged = forger.encode(
        forger.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), 0
    )
    b.deliver(forged)
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_ns=b.t_ns))
    assert [a.command for a in b.peer.acks()] == [M.MAV_CMD_REQUEST_MESSAGE]
