"""The link's tap describes exactly the bytes on the wire: every sent message, in order, decoded by pymavlink
(the reference codec) has the tap message's header and its field values (floats rounded to float32)."""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest

from firmware_mocks.px4 import Px4Mock, Px4MockConfig, VehicleEstimate
from qmhil.link.codec import MavCodec
from qmhil.link.codec import mavlink as M
from qmhil.link.mavlink_link import AgentLink, AgentLinkConfig, LinkState
from qmhil.link.pipe import DatagramPipe, LoopbackLink

STEP_NS = 4_000_000


def _as_wire(value: Any, ftype: str) -> Any:
    if ftype == "float":
        return struct.unpack("<f", struct.pack("<f", value))[0]
    return value


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return bool(a == b)


def _drive(tap: Any) -> tuple[AgentLink, list[bytes], list[bytes]]:
    """An agent engaging a mock autopilot (plus parameter traffic); the datagrams each side sent."""
    mock = Px4Mock(Px4MockConfig(sysid=2))
    agent = AgentLink(AgentLinkConfig(sysid=2, target_sysid=2), tap=tap)
    sent: list[bytes] = []
    received: list[bytes] = []
    pipe = DatagramPipe(fault_ab=lambda d: (sent.append(d), [d])[1], fault_ba=lambda d: (received.append(d), [d])[1])
    link = LoopbackLink(agent, mock, pipe=pipe)
    q = np.array([0.9, 0.1, -0.2, 0.3])
    q /= np.linalg.norm(q)
    t = 0
    for k in range(1500):
        t += STEP_NS
        mock.tick(t, VehicleEstimate(t, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3)))
        if k % 5 == 0:
            agent.send_attitude_target(t, q, 0.37, yaw_rate=0.1 if k % 10 == 0 else None)
        if k == 1000:
            agent.request_param(t, "MC_ROLL_P")
            agent.send_rate_target(t, [0.1, -0.2, 0.3], 0.4)
        agent.tick(t)
        link.pump(t)
    return agent, sent, received


def test_tap_messages_are_the_wire_bytes() -> None:
    seen: list[tuple[str, Any]] = []
    agent, sent, received = _drive(lambda d, msg, t: seen.append((d, msg)))
    assert agent.state == LinkState.OFFBOARD_ACTIVE
    tx = [m for d, m in seen if d == "tx"]
    assert [bytes(m.get_msgbuf()) for m in tx] == sent  # one datagram per message, in order
    ref = MavCodec(200, 1)
    names = set()
    for m, datagram in zip(tx, sent, strict=True):
        (r,) = ref.decode_datagram(datagram)
        head = (m.get_msgId(), m.get_type(), m.msgname, m.get_seq(), m.get_srcSystem(), m.get_srcComponent())
        assert head == (r.get_msgId(), r.get_type(), r.msgname, r.get_seq(), r.get_srcSystem(), r.get_srcComponent())
        cls = M.mavlink_map[m.get_msgId()]
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
            if ftype == "char":
                continue
            mine = getattr(m, name)
            mine = [_as_wire(x, ftype) for x in mine] if isinstance(mine, list) else _as_wire(mine, ftype)
            assert _same(mine, getattr(r, name)), (m.get_type(), name)
        names.add(m.get_type())
    assert {"HEARTBEAT", "COMMAND_LONG", "SET_ATTITUDE_TARGET", "TIMESYNC", "PARAM_REQUEST_READ"} <= names
    rx = [m for d, m in seen if d == "rx"]
    assert b"".join(bytes(m.get_msgbuf()) for m in rx) == b"".join(received)  # every received frame, in order


def test_no_tap_builds_no_message(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_a: Any, **_k: Any) -> Any:
        raise AssertionError("a message object was built without a tap")

    monkeypatch.setattr(MavCodec, "pack_message", refuse)
    agent, sent, _ = _drive(None)
    assert agent.state == LinkState.OFFBOARD_ACTIVE and sent
