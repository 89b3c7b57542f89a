"""MAVLink channels of a recording: a schema per message name for the whole dialect, payloads decoded from the
wire bytes (a sent message is recorded as its receiver decodes it), the agent link's tap, the bus tap, and the
SITL recorder's handling of the agent's MAVLink keys."""

import json
import math
from typing import Any

import msgspec
import numpy as np
import pytest

from firmware_mocks.px4 import Px4Mock, Px4MockConfig, VehicleEstimate
from qmhil.link.agent_io import agent_link
from qmhil.link.codec import MavCodec
from qmhil.link.codec import mavlink as M
from qmhil.link.pipe import LoopbackLink
from qmhil.procs import recorder
from qmhil.recording import McapRecorder, Recording
from qmhil.recording.jsonschema import validate
from qmhil.recording.mavlink import (
    FRAMES_VERSION,
    MavlinkBusTap,
    MavlinkFrames,
    decode_frames,
    frame_fields,
    mavlink_spec,
    parse_mavlink_topic,
)
from qmhil.recording.topics import schema_for
from qmhil.recording.writer import encode


def mavlink_fields(msg: Any, t_link_ns: int) -> dict[str, Any]:
    """The recorded payload of a packed or decoded pymavlink message: its frame through frame_fields."""
    return frame_fields(bytes(msg.get_msgbuf()), t_link_ns)[1]


ALL_NAMES = sorted({cls.msgname for cls in M.mavlink_map.values()})


def test_every_message_of_the_dialect_has_a_schema():
    assert len(ALL_NAMES) > 200
    for name in ALL_NAMES:
        spec = mavlink_spec(name)
        assert spec is not None and spec.schema_name == f"mavlink.{name}"
        props = spec.schema["properties"]
        assert {"t_ns", "t_link_ns", "mav_seq", "mav_sysid", "mav_compid"} <= set(props)
        assert set(props) - {"t_ns", "t_link_ns", "mav_seq", "mav_sysid", "mav_compid"} == set(
            M.mavlink_map[getattr(M, f"MAVLINK_MSG_ID_{name}")].fieldnames)
    assert mavlink_spec("NOT_A_MESSAGE") is None


def test_topic_names_and_lookup():
    assert parse_mavlink_topic("vehicle/2/mavlink/tx/SET_ATTITUDE_TARGET") == (2, "tx", "SET_ATTITUDE_TARGET")
    assert parse_mavlink_topic("/qmhil/team/vehicle/0/mavlink/rx/HEARTBEAT") == (0, "rx", "HEARTBEAT")
    for bad in ("vehicle/x/mavlink/tx/HEARTBEAT", "vehicle/0/mavlink/up/HEARTBEAT", "vehicle/0/mavlink/tx/NOPE",
                "vehicle/0/status"):
        assert parse_mavlink_topic(bad) is None
    spec = schema_for("/vehicle/1/mavlink/rx/ATTITUDE_QUATERNION")
    assert spec is not None and spec.schema_name == "mavlink.ATTITUDE_QUATERNION" and spec.stamp
    assert spec.metadata == {"vehicle": "1", "direction": "autopilot → agent"}
    assert schema_for("vehicle/1/mavlink/rx/NOPE") is None


def _sent_and_received(msg_factory):
    tx, rx = MavCodec(1, 191), MavCodec(1, 1)
    msg = msg_factory(tx.mav)
    data = tx.encode(msg, 0)
    (got,) = rx.decode_datagram(data)
    return msg, got


@pytest.mark.parametrize("factory", [
    lambda mav: mav.set_attitude_target_encode(12, 1, 1, 7, [0.1, 0.2, 0.3, math.sqrt(1 - 0.14)], 0.0, 0.0, 0.3,
                                               0.123456789),
    lambda mav: mav.statustext_encode(4, b"Failsafe activated", 0, 0),
    lambda mav: mav.param_value_encode(b"COM_OF_LOSS_T", 1.0, 9, 30, 3),
    lambda mav: mav.hil_actuator_controls_encode(4000, [0.25] * 16, 129, 1),
    lambda mav: mav.altitude_encode(1, 2.0, 3.0, 4.0, 5.0, float("nan"), float("nan")),
    lambda mav: mav.command_long_encode(1, 1, 511, 0, 31, 10000.0, 0, 0, 0, 0, 0),
], ids=["set_attitude_target", "statustext", "param_value", "hil_actuator_controls", "altitude_nan",
        "command_long"])
def test_a_sent_message_is_recorded_as_its_receiver_decodes_it(factory):
    sent, received = _sent_and_received(factory)
    a, b = mavlink_fields(sent, 5), mavlink_fields(received, 5)
    assert json.loads(encode(a)) == json.loads(encode(b))  # NaN → null on both sides
    spec = mavlink_spec(sent.msgname)
    assert spec is not None
    assert validate(json.loads(encode({"t_ns": 0, **a})), spec.schema) == []
    assert a["mav_sysid"] == 1 and a["mav_compid"] == 191 and a["t_link_ns"] == 5
    for name in sent.fieldnames:  # the decoded fields, as pymavlink's decoder gives them
        v = getattr(received, name)
        if isinstance(v, bytes | str):
            v = v.decode() if isinstance(v, bytes) else v
            assert a[name] == v.rstrip("\x00")
        elif isinstance(v, float) and math.isnan(v):
            assert math.isnan(a[name])
        else:
            assert a[name] == v


def test_floats_are_the_wire_float32_values():
    sent, _ = _sent_and_received(lambda mav: mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.1))
    thrust = mavlink_fields(sent, 0)["thrust"]
    assert thrust != 0.1 and thrust == float(np.float32(0.1))


def test_the_link_tap_sees_both_directions():
    seen: list[tuple[str, str, int]] = []
    link = agent_link(1, tap=lambda d, frame, t: seen.append((d, frame_fields(frame, t)[0], t)))
    mock = Px4Mock(Px4MockConfig(sysid=2))
    pipe = LoopbackLink(link, mock)
    est = VehicleEstimate(0, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3))
    for k in range(1, 200):
        t = k * 4_000_000
        mock.tick(t, est)
        link.tick(t)
        pipe.pump(t)
    tx = {name for d, name, _ in seen if d == "tx"}
    rx = {name for d, name, _ in seen if d == "rx"}
    assert {"HEARTBEAT", "COMMAND_LONG"} <= tx and {"HEARTBEAT", "COMMAND_ACK", "ATTITUDE_QUATERNION"} <= rx
    n_tx = sum(1 for d, *_ in seen if d == "tx")
    assert n_tx == pipe.pipe.sent_ab  # one datagram per message the agent sent
    assert sum(1 for d, *_ in seen if d == "rx") == link.codec_stats.frames_ok


def test_bus_tap_batches_frames_as_sent():
    out: list[tuple[str, bytes]] = []
    tap = MavlinkBusTap(None, "qmhil/t", 0)
    sent, received = _sent_and_received(lambda mav: mav.heartbeat_encode(18, 8, 0, 0, 4, 3))
    tap("tx", bytes(sent.get_msgbuf()), 7)
    assert tap.dropped == 1 and not out  # no bus yet
    tap.put = lambda k, d: out.append((k, d))
    tap("tx", bytes(sent.get_msgbuf()), 9)
    tap("rx", bytes(received.get_msgbuf()), 11)
    tap.flush(12, older_than_s=60.0)
    assert not out  # not old enough
    tap.flush(12)
    tap.flush(13)  # nothing waiting: nothing sent
    assert [k for k, _ in out] == ["qmhil/t/vehicle/0/mavlink"]
    batch = decode_frames(out[0][1])
    assert (batch.v, batch.t_ns, batch.seq, batch.vehicle) == (FRAMES_VERSION, 12, 0, 0)
    assert [(d, t) for d, t, _ in batch.frames] == [("tx", 9), ("rx", 11)]
    assert batch.frames[0][2] == bytes(sent.get_msgbuf())  # the frame as on the wire
    name, fields = frame_fields(batch.frames[1][2], 11)
    assert name == "HEARTBEAT" and fields == mavlink_fields(received, 11) and fields["type"] == 18
    assert tap.sent == 2 and tap.batches == 1


def test_frame_fields_refuses_what_is_not_a_frame():
    sent, _ = _sent_and_received(lambda mav: mav.heartbeat_encode(18, 8, 0, 0, 4, 3))
    buf = bytes(sent.get_msgbuf())
    for bad, why in ((b"", "not a MAVLink frame"), (b"\x00" * 20, "not a MAVLink frame"),
                     (buf[:-3], "truncated"), (buf[:7] + b"\xff\xff\x7f" + buf[10:], "not in the dialect")):
        with pytest.raises(ValueError, match=why):
            frame_fields(bad, 0)
    for bad, why in ((b"[]", "not a MavlinkFrames"), (b'{"v": 2, "t_ns": 0, "seq": 0, "vehicle": 0, "frames": []}',
                                                      "version 2"),
                     (b'{"v": 1, "t_ns": 0, "seq": 0, "vehicle": 0, "frames": [["up", 0, ""]]}', "direction")):
        with pytest.raises(ValueError, match=why):
            decode_frames(bad)


def test_the_sitl_recorder_writes_mavlink_keys_with_their_schema(tmp_path):
    from qmhil.bus.keys import TeamKeys

    keys = TeamKeys("t")
    sent, _ = _sent_and_received(lambda mav: mav.set_attitude_target_encode(3, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5))
    frame = bytes(sent.get_msgbuf())
    batch = msgspec.json.encode(MavlinkFrames(FRAMES_VERSION, 50, 0, 0, [("tx", 42, frame), ("rx", 43, b"junk")]))
    path = tmp_path / "r.mcap"
    counts = {"messages": 0, "invalid": 0, "alive_events": 0}
    st = recorder._State()
    with McapRecorder(path) as rec:
        recorder._write("qmhil/t/vehicle/0/mavlink", batch, 1000, rec, keys, counts, st)
        recorder._write("qmhil/t/vehicle/1/mavlink", batch, 1001, rec, keys, counts, st)  # vehicle 0's batch
        recorder._write("qmhil/t/vehicle/0/mavlink", b"not json", 1002, rec, keys, counts, st)
        recorder._write("qmhil/t/vehicle/0/mavlink", b'{"t_ns": 1.5}', 1003, rec, keys, counts, st)
    assert counts["messages"] == 1 and counts["mavlink"] == 1 and counts["invalid"] == 4  # 3 batches + 1 frame
    msgs = list(Recording(path).messages())
    good = [m for m in msgs if "/mavlink/" in m.topic]
    assert len(good) == 1 and good[0].schema_name == "mavlink.SET_ATTITUDE_TARGET"
    assert good[0].topic == "/qmhil/t/vehicle/0/mavlink/tx/SET_ATTITUDE_TARGET"
    assert good[0].data == encode({"t_ns": 42, **mavlink_fields(sent, 42)})  # as one message on its own would be
    assert good[0].log_time_ns == 1000 and good[0].decoded()["t_ns"] == 42
    spec = mavlink_spec("SET_ATTITUDE_TARGET")
    assert spec is not None and validate(good[0].decoded(), spec.schema) == []
