"""PX4 mock with a signing key: PX4's policy for unsigned and wrongly signed frames, replays, the read-only
GCS link, and SETUP_SIGNING as PX4 accepts it."""

from __future__ import annotations

from firmware_mocks.core.controller import ControllerParams
from firmware_mocks.px4 import Px4Mock, Px4MockConfig
from firmware_mocks.testing import MavPeer, Px4Bench, RigidBodyQuad
from qmhil.link.codec import MavCodec, SigningConfig
from qmhil.link.codec import mavlink as M
from qmhil.link.px4_modes import Px4MainMode

KEY = bytes(range(32))
NEW_KEY = bytes(range(100, 132))
FORCE = 21196.0


def _bench(key: bytes | None = KEY, peer_key: bytes | None = KEY, plant: bool = False,
           endpoint: str = "api") -> Px4Bench:
    body = RigidBodyQuad(mass_kg=2.0)
    cfg = Px4MockConfig(signing=SigningConfig(key) if key is not None else None, mass_kg=body.mass_kg,
                        controller=ControllerParams(geometry=body.geometry), endpoints=("api", "gcs"))
    peer = MavPeer(255, 190, signing=SigningConfig(peer_key) if peer_key is not None else None)
    return Px4Bench(Px4Mock(cfg), peer, body if plant else None, endpoint=endpoint)


def _fly(b: Px4Bench) -> None:
    """Signed setpoint stream, OFFBOARD and arming (all signed), then 2 s of hover."""
    hover = b.mock.params.get_float("MPC_THR_HOVER")
    b.every(0.02, lambda x: x.deliver(x.peer.attitude_target(thrust=min(1.0, hover * 1.05), now_ns=x.t_ns)))
    b.advance(1.2)
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                  Px4MainMode.OFFBOARD, now_ns=b.t_ns))
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, now_ns=b.t_ns))
    assert b.mock.armed
    b.advance(2.0)
    assert not b.mock.landed


def test_unsigned_disarm_in_flight_is_dropped_and_counted() -> None:
    """The issue's intruder: three unsigned COMMAND_LONG(ARM_DISARM, 0, 21196) in flight."""
    b = _bench(plant=True)
    _fly(b)
    acks = len(b.peer.acks())
    stranger = MavPeer(255, 190)
    for _ in range(3):
        b.deliver(stranger.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE))
    b.advance(0.5)
    assert b.mock.armed and not b.mock.landed
    assert b.mock.counters.unsigned_rejected == 3
    assert len(b.peer.acks()) == acks  # nothing answered
    assert any(e.kind == "signing" and "unsigned" in e.text for e in b.mock.drain_events())
    # the same command signed with the key is obeyed
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE, now_ns=b.t_ns))
    assert not b.mock.armed


def test_wrong_key_and_replay_are_dropped_and_counted() -> None:
    b = _bench()
    b.advance(1.0)
    wrong = MavPeer(255, 190, signing=SigningConfig(NEW_KEY))
    b.deliver(wrong.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_ns=b.t_ns))
    assert b.mock.counters.bad_signature == 1 and not b.peer.acks()
    frame = b.peer.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_ns=b.t_ns)
    b.deliver(frame)
    b.deliver(frame)  # replayed
    assert len(b.peer.acks()) == 1 and b.mock.counters.replayed == 1


def test_unsigned_heartbeat_accepted_and_telemetry_signed() -> None:
    b = _bench()
    stranger = MavPeer(255, 190)
    b.deliver(stranger.encode(stranger.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)))
    assert b.mock._gcs_heartbeat_ns is not None  # noqa: SLF001  allow-listed: PX4 takes it unsigned
    assert b.mock.counters.unsigned_rejected == 0
    b.advance(1.5)
    hbs = b.peer.of_type("HEARTBEAT")
    assert hbs and all(h.get_signed() for h in hbs)
    assert b.peer.codec.stats.signed_ok == len(b.peer.received)  # everything the mock sent verified


def test_gcs_link_read_only_unless_signed() -> None:
    """Unsigned on the GCS link: parameters and messages can be read; arming and mode changes need a signature."""
    b = _bench(peer_key=None, endpoint="gcs")
    b.advance(1.0)
    gcs = b.peer
    b.deliver(gcs.encode(gcs.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1)))
    b.deliver(gcs.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert len(gcs.of_type("PARAM_VALUE")) == 1 and len(gcs.of_type("AUTOPILOT_VERSION")) == 1
    before = b.mock.params.get_float("COM_OF_LOSS_T")
    b.deliver(gcs.encode(gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 9.0, M.MAV_PARAM_TYPE_REAL32)))
    b.deliver(gcs.command_long(1, 1, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Px4MainMode.POSCTL))
    b.deliver(gcs.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    assert b.mock.params.get_float("COM_OF_LOSS_T") == before
    assert b.mock.counters.unsigned_rejected == 3
    assert [a.command for a in gcs.acks()] == [M.MAV_CMD_REQUEST_MESSAGE]
    # the API link stays strict: the same unsigned read is refused there
    api = MavPeer(255, 191)
    b.mock.receive(api.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION), b.t_ns, "api")
    assert b.mock.counters.unsigned_rejected == 4
    # a signed GCS may write
    signed = MavPeer(255, 190, signing=SigningConfig(KEY))
    b.deliver(signed.encode(signed.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 9.0, M.MAV_PARAM_TYPE_REAL32),
                            b.t_ns))
    assert b.mock.params.get_float("COM_OF_LOSS_T") == 9.0


def _setup_signing(peer: MavPeer, key: bytes, initial: int = 1, target: tuple[int, int] = (1, 1),
                   now_ns: int = 0) -> bytes:
    return peer.encode(peer.mav.setup_signing_encode(target[0], target[1], list(key), initial), now_ns)


def test_setup_signing_provisions_a_mock_without_a_key() -> None:
    b = _bench(key=None, peer_key=None)
    plain = b.peer
    b.deliver(_setup_signing(plain, KEY, initial=123))
    assert b.mock.signing_active and b.mock.counters.setup_signing_accepted == 1
    b.deliver(plain.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert b.mock.counters.unsigned_rejected == 1  # from now on, unsigned commands are dropped
    signed = MavPeer(255, 190, signing=SigningConfig(KEY))
    b.peer = signed
    b.deliver(signed.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert len(signed.acks()) == 1


def test_setup_signing_with_a_key_must_be_signed_with_it() -> None:
    b = _bench()
    stranger = MavPeer(255, 190)
    b.deliver(_setup_signing(stranger, NEW_KEY))  # unsigned: dropped by the codec
    b.deliver(_setup_signing(MavPeer(255, 190, signing=SigningConfig(NEW_KEY)), NEW_KEY))  # signed with a wrong key
    assert b.mock.counters.setup_signing_accepted == 0
    assert b.mock.counters.unsigned_rejected == 1 and b.mock.counters.bad_signature == 1
    b.deliver(_setup_signing(b.peer, NEW_KEY, initial=5))  # signed with the current key: rotated
    assert b.mock.counters.setup_signing_accepted == 1
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert b.mock.counters.bad_signature == 2  # the old key no longer works
    rotated = MavPeer(255, 190, signing=SigningConfig(NEW_KEY, timestamp_offset_10us=10**6))  # the stream goes on
    b.peer = rotated
    b.deliver(rotated.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert len(rotated.acks()) == 1
    # a signed blank key disables signing
    b.deliver(_setup_signing(rotated, bytes(32), initial=0))
    assert not b.mock.signing_active
    b.peer = plain = MavPeer(255, 190)
    b.deliver(plain.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert len(plain.acks()) == 1 and not plain.acks()[0].get_signed()


def test_setup_signing_refused_while_armed_and_for_another_target() -> None:
    b = _bench(plant=True)
    _fly(b)
    b.deliver(_setup_signing(b.peer, NEW_KEY, now_ns=b.t_ns))
    assert b.mock.counters.setup_signing_rejected == 1 and b.mock.signing_active
    b.deliver(b.peer.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                  now_ns=b.t_ns))
    assert b.peer.acks(M.MAV_CMD_REQUEST_MESSAGE)  # the key did not change
    b2 = _bench()
    b2.deliver(_setup_signing(b2.peer, NEW_KEY, target=(7, 1)))
    b2.deliver(_setup_signing(b2.peer, NEW_KEY, target=(1, 42)))
    assert b2.mock.counters.setup_signing_accepted == 0 and b2.mock.counters.setup_signing_rejected == 0


def test_links_sign_with_their_own_link_id_and_share_the_replay_table() -> None:
    b = _bench()
    b.advance(1.2)
    gcs = [d for e, d in b.other if e == "gcs"]
    assert gcs and all(d[2] & 1 and d[-13] == 1 for d in gcs)  # the GCS link signs as link 1
    assert b.peer.received and all(m.get_signed() and m._link_id == 0 for m in b.peer.received)  # noqa: SLF001
    frame = b.peer.command_long(1, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_ns=b.t_ns)
    b.mock.receive(frame, b.t_ns, "api")
    b.mock.receive(frame, b.t_ns, "gcs")  # the same signed frame on the other link: a replay
    assert b.mock.counters.replayed == 1
    assert MavCodec(1, 1).decode_datagram(gcs[0])  # a well-formed frame for a receiver without the key
