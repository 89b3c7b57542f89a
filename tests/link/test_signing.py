"""MAVLink 2 signing in :class:`~qmhil.link.codec.MavCodec`: round trip, wrong key, replay, old timestamps,
the unsigned allow-lists, and that a forged or corrupt frame never touches the replay state."""

from __future__ import annotations

import random

import pytest

from qmhil.link.codec import (
    GCS_READONLY_COMMANDS,
    GCS_READONLY_MSGIDS,
    NEW_STREAM_WINDOW_10US,
    PX4_UNSIGNED_ALLOWLIST,
    MavCodec,
    SigningConfig,
    mavlink,
)

M = mavlink
KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
T0 = 1_000_000_000  # 1 s of the injected clock


def _pair(lean: bool = True, **kw: object) -> tuple[MavCodec, MavCodec]:
    tx = MavCodec(2, 191, signing=SigningConfig(KEY))
    rx = MavCodec(2, 1, signing=SigningConfig(KEY, **kw), lean=lean)  # type: ignore[arg-type]
    return tx, rx


def _cmd(codec: MavCodec, command: int, *params: float, now_ns: int = T0) -> bytes:
    p = (list(params) + [0.0] * 7)[:7]
    return codec.pack(M.MAVLINK_MSG_ID_COMMAND_LONG, now_ns, 2, 1, command, 0, *p)


def _heartbeat(codec: MavCodec, now_ns: int = T0) -> bytes:
    return codec.pack(M.MAVLINK_MSG_ID_HEARTBEAT, now_ns, M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)


@pytest.mark.parametrize("lean", [False, True])
def test_signed_round_trip(lean: bool) -> None:
    tx, rx = _pair(lean)
    frames = [_cmd(tx, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now_ns=T0 + k * 1_000_000) for k in range(5)]
    for f in frames:
        assert f[2] & 1 and len(f) > 13  # signed: incompat flag and the 13-byte trailer
        (msg,) = rx.decode_datagram(f, T0)
        assert msg.get_signed() and msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 1.0
    assert rx.stats.signed_ok == 5 and rx.stats.bad_total == 0
    assert rx.mav.signing.timestamp >= T0 // 10_000  # pulled up to the newest verified timestamp


def test_timestamps_increase_within_one_instant() -> None:
    tx, rx = _pair()
    frames = [_cmd(tx, M.MAV_CMD_REQUEST_MESSAGE, 148.0) for _ in range(10)]  # same now_ns: +1 per frame
    assert sum(len(rx.decode_datagram(f, T0)) for f in frames) == 10


def test_wrong_key_is_rejected_and_counted() -> None:
    _, rx = _pair()
    stranger = MavCodec(2, 191, signing=SigningConfig(OTHER))
    assert rx.decode_datagram(_cmd(stranger, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0), T0) == []
    assert rx.stats.bad_signature == 1 and rx.stats.frames_ok == 0 and not rx.streams


def test_tampered_payload_breaks_the_signature() -> None:
    tx, rx = _pair()
    f = bytearray(_cmd(tx, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    f[10] ^= 0x40  # param1 changed, CRC recomputed by the attacker
    body_end = len(f) - 13 - 2
    from fastcrc import crc16

    crc = crc16.mcrf4xx(bytes(f[1:body_end]) + bytes([M.mavlink_map[76].crc_extra]))
    f[body_end:body_end + 2] = crc.to_bytes(2, "little")
    assert rx.decode_datagram(bytes(f), T0) == [] and rx.stats.bad_signature == 1


@pytest.mark.parametrize("lean", [False, True])
def test_replay_and_reorder_are_rejected(lean: bool) -> None:
    tx, rx = _pair(lean)
    a, b, c = (_cmd(tx, M.MAV_CMD_REQUEST_MESSAGE, 148.0, now_ns=T0 + k * 10_000) for k in range(3))
    assert len(rx.decode_datagram(a, T0)) == 1
    assert len(rx.decode_datagram(c, T0)) == 1
    assert rx.decode_datagram(b, T0) == []  # older than the stream's last: a reordered frame
    assert rx.decode_datagram(c, T0) == []  # the same frame again: a replay
    assert rx.stats.replayed == 2 and rx.stats.signed_ok == 2


def test_new_stream_older_than_the_window_is_rejected() -> None:
    rx = MavCodec(2, 1, signing=SigningConfig(KEY, timestamp_offset_10us=10 * NEW_STREAM_WINDOW_10US))
    late = MavCodec(2, 191, signing=SigningConfig(KEY))  # its clock ~10 minutes behind the receiver's
    assert rx.decode_datagram(_cmd(late, M.MAV_CMD_REQUEST_MESSAGE, 148.0), T0) == []
    assert rx.stats.stale_timestamp == 1
    close = MavCodec(2, 192, signing=SigningConfig(KEY, timestamp_offset_10us=9 * NEW_STREAM_WINDOW_10US + 1))
    assert len(rx.decode_datagram(_cmd(close, M.MAV_CMD_REQUEST_MESSAGE, 148.0), T0)) == 1  # 59.99 s behind: ok


def test_streams_are_per_link_system_and_component() -> None:
    _, rx = _pair()
    for compid, link_id in ((191, 0), (191, 1), (190, 0)):
        tx = MavCodec(2, compid, signing=SigningConfig(KEY, link_id=link_id))
        assert len(rx.decode_datagram(_cmd(tx, M.MAV_CMD_REQUEST_MESSAGE, 148.0), T0)) == 1
    assert set(rx.streams) == {(0, 2, 191), (1, 2, 191), (0, 2, 190)}


def test_a_shared_stream_table_stops_a_replay_on_another_link() -> None:
    tx = MavCodec(2, 191, signing=SigningConfig(KEY))
    streams: dict[tuple[int, int, int], int] = {}
    api = MavCodec(2, 1, signing=SigningConfig(KEY), streams=streams)
    gcs = MavCodec(2, 1, signing=SigningConfig(KEY, link_id=1), streams=streams)
    f = _cmd(tx, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert len(api.decode_datagram(f, T0)) == 1
    assert gcs.decode_datagram(f, T0) == [] and gcs.stats.replayed == 1


def test_forged_and_corrupt_frames_leave_the_replay_window_alone() -> None:
    tx, rx = _pair()
    far = MavCodec(2, 191, signing=SigningConfig(OTHER, timestamp_offset_10us=10**12))
    rx.decode_datagram(_cmd(far, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0), T0)  # forged, far-future timestamp
    rx.decode_datagram(_heartbeat(far), T0)  # allow-listed with a bad signature: accepted as unsigned only
    good = bytearray(_cmd(tx, M.MAV_CMD_REQUEST_MESSAGE, 148.0))
    bad = bytearray(good)
    bad[-9] ^= 0xFF  # a genuine frame whose timestamp got corrupted (bad signature now)
    assert rx.decode_datagram(bytes(bad), T0) == []
    assert not rx.streams and rx.mav.signing.timestamp < 10**12
    assert len(rx.decode_datagram(bytes(good), T0)) == 1


def test_bad_crc_is_counted_as_such_not_as_a_signing_failure() -> None:
    tx, rx = _pair()
    f = bytearray(_cmd(tx, M.MAV_CMD_REQUEST_MESSAGE, 148.0))
    f[-14] ^= 0x01  # a CRC byte
    assert rx.decode_datagram(bytes(f), T0) == []
    assert rx.stats.bad_crc == 1 and rx.stats.bad_signature == 0


def test_unsigned_frames_only_for_the_allow_list() -> None:
    _, rx = _pair()
    plain = MavCodec(2, 191)
    assert rx.decode_datagram(_cmd(plain, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0), T0) == []
    assert rx.decode_datagram(plain.pack(M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, T0, 0, 2, 1, 7,
                                         [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.9), T0) == []
    (hb,) = rx.decode_datagram(_heartbeat(plain), T0)
    assert not hb.get_signed()
    assert rx.stats.unsigned_rejected == 2
    assert {M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_RADIO_STATUS} <= PX4_UNSIGNED_ALLOWLIST


def test_a_strict_link_takes_no_unsigned_frame_at_all() -> None:
    _, rx = _pair(allow_unsigned_msgids=frozenset())
    assert rx.decode_datagram(_heartbeat(MavCodec(2, 191)), T0) == [] and rx.stats.unsigned_rejected == 1


def test_mavlink1_frames_are_unsigned() -> None:
    from pymavlink.dialects.v10 import common as v10

    class _Null:
        def write(self, _b: bytes) -> None:
            pass

    mav1 = v10.MAVLink(_Null(), srcSystem=2, srcComponent=191)
    frame = bytes(mav1.command_long_encode(2, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mav1))
    assert frame[0] == 0xFE
    _, rx = _pair()
    assert rx.decode_datagram(frame, T0) == [] and rx.stats.unsigned_rejected == 1
    assert len(MavCodec(2, 1).decode_datagram(frame)) == 1  # the same frame without signing: decoded


def test_read_only_gcs_policy() -> None:
    """Unsigned on a read-only GCS link: requests yes; arming, disarming, modes, parameters no."""
    _, rx = _pair(allow_unsigned_msgids=GCS_READONLY_MSGIDS, allow_unsigned_commands=GCS_READONLY_COMMANDS)
    gcs = MavCodec(255, 190)
    ok = [_cmd(gcs, M.MAV_CMD_REQUEST_MESSAGE, 148.0), _cmd(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, 33.0, 1e5),
          gcs.pack(M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, T0, 2, 1), _heartbeat(gcs)]
    refused = [_cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), _cmd(gcs, M.MAV_CMD_DO_SET_MODE, 1.0, 6.0),
               _cmd(gcs, M.MAV_CMD_NAV_LAND), _cmd(gcs, M.MAV_CMD_DO_FLIGHTTERMINATION, 1.0),
               gcs.pack(M.MAVLINK_MSG_ID_PARAM_SET, T0, 2, 1, b"COM_OF_LOSS_T", 5.0, 9),
               gcs.pack(M.MAVLINK_MSG_ID_SET_MODE, T0, 2, 1, 6 << 16),
               gcs.pack(M.MAVLINK_MSG_ID_SETUP_SIGNING, T0, 2, 1, list(OTHER), 1)]
    assert all(len(rx.decode_datagram(f, T0)) == 1 for f in ok)
    assert all(rx.decode_datagram(f, T0) == [] for f in refused)
    assert rx.stats.unsigned_rejected == len(refused)
    signed_gcs = MavCodec(255, 190, signing=SigningConfig(KEY))
    assert len(rx.decode_datagram(_cmd(signed_gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), T0)) == 1


def test_garbage_never_raises_with_signing() -> None:
    tx, rx = _pair()
    rng = random.Random(3)
    frames = [_cmd(tx, M.MAV_CMD_REQUEST_MESSAGE, 148.0, now_ns=T0 + k) for k in range(50)]
    for f in frames:
        d = bytearray(f)
        for _ in range(rng.randint(1, 3)):
            d[rng.randrange(len(d))] = rng.getrandbits(8)
        rx.decode_datagram(bytes(d[: rng.randint(1, len(d))]), T0)
    assert rx.stats.bad_total > 0


def test_set_signing_turns_it_on_and_off() -> None:
    rx = MavCodec(2, 1, lean=True)
    plain = MavCodec(2, 191)
    assert len(rx.decode_datagram(_cmd(plain, 400, 1.0), T0)) == 1  # no key: everything is accepted
    rx.set_signing(SigningConfig(KEY), initial_timestamp_10us=12345)
    assert rx.mav.signing.timestamp == 12345
    assert rx.decode_datagram(_cmd(plain, 400, 1.0), T0) == []
    out = rx.pack(M.MAVLINK_MSG_ID_HEARTBEAT, T0, 2, 12, 0, 0, 4, 3)
    assert out[2] & 1
    rx.set_signing(None)
    assert not rx.pack(M.MAVLINK_MSG_ID_HEARTBEAT, T0, 2, 12, 0, 0, 4, 3)[2] & 1
    assert len(rx.decode_datagram(_cmd(plain, 400, 1.0), T0)) == 1
