"""The link's tap sees exactly the bytes on the wire: every sent frame, in order, each one whole message to
pymavlink (the reference codec), and every received frame."""

from __future__ import annotations

from typing import Any

import numpy as np

from firmware_mocks.px4 import Px4Mock, Px4MockConfig, VehicleEstimate
from qmhil.link.codec import MavCodec
from qmhil.link.mavlink_link import AgentLink, AgentLinkConfig, LinkState
from qmhil.link.pipe import DatagramPipe, LoopbackLink

STEP_NS = 4_000_000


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


def test_tap_frames_are_the_wire_bytes() -> None:
    seen: list[tuple[str, bytes]] = []
    agent, sent, received = _drive(lambda d, frame, t: seen.append((d, frame)))
    assert agent.state == LinkState.OFFBOARD_ACTIVE
    tx = [f for d, f in seen if d == "tx"]
    assert tx == sent  # one datagram per message, in order
    ref = MavCodec(200, 1)
    names = set()
    for frame in tx:
        (r,) = ref.decode_datagram(frame)  # pymavlink, the reference codec, reads each as one whole message
        names.add(r.get_type())
    assert {"HEARTBEAT", "COMMAND_LONG", "SET_ATTITUDE_TARGET", "TIMESYNC", "PARAM_REQUEST_READ"} <= names
    rx = [f for d, f in seen if d == "rx"]
    assert b"".join(rx) == b"".join(received)  # every received frame, in order
