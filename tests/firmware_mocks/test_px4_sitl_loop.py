"""The SITL mock process's socket loop (qmhil.sitl.px4_sitl): TCP lockstep with the simulator, UDP MAVLink."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from firmware_mocks.core.controller import ControllerParams
from firmware_mocks.px4 import Px4Mock, Px4MockConfig
from firmware_mocks.testing import RigidBodyQuad
from qmhil.link.codec import MavCodec
from qmhil.link.codec import mavlink as M
from qmhil.sitl import px4_sitl
from qmhil.sitl.hil import StreamFramer

DT_NS = 4_000_000


@dataclass
class Rig:
    plant: socket.socket
    """The simulator's end of the TCP link."""
    agent: socket.socket
    """The agent's UDP socket (the mock's api_remote)."""
    api_addr: tuple[str, int]
    stats: dict[str, Any]
    done: dict[str, int]
    thread: threading.Thread
    stop: threading.Event


@pytest.fixture
def rig() -> Iterator[Rig]:
    body = RigidBodyQuad()
    mock = Px4Mock(Px4MockConfig(controller=ControllerParams(geometry=body.geometry)))
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    sim = socket.create_connection(server.getsockname())
    plant, _ = server.accept()
    server.close()
    plant.settimeout(5.0)
    api = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    api.bind(("127.0.0.1", 0))
    api.setblocking(False)
    agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    agent.bind(("127.0.0.1", 0))
    agent.settimeout(5.0)
    stats: dict[str, Any] = {"hil_steps": 0, "udp_in": 0, "udp_out": 0}
    stop = threading.Event()
    done: dict[str, int] = {}

    def run() -> None:
        done["rc"] = px4_sitl._loop(mock, sim, api, agent.getsockname(), None, ("127.0.0.1", 9), stop, stats, "test")

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    yield Rig(plant, agent, api.getsockname(), stats, done, thread, stop)
    stop.set()
    thread.join(5.0)
    for s in (plant, sim, api, agent):
        s.close()


def _hil_pair(codec: MavCodec, body: RigidBodyQuad, t_ns: int) -> bytes:
    return b"".join(codec.encode(m, t_ns) for m in body.hil_messages(codec.mav, t_ns))


def _actuator_replies(rig: Rig, framer: StreamFramer, n: int) -> list[Any]:
    out: list[Any] = []
    while len(out) < n:
        data = rig.plant.recv(65536)
        assert data, "the mock closed the simulator link"
        out += [m for m in framer.feed(data) if m.get_msgId() == M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS]
    return out


def test_lockstep_one_reply_per_hil_sensor_and_udp_both_ways(rig: Rig) -> None:
    sim, body, framer = MavCodec(1, 51), RigidBodyQuad(), StreamFramer(MavCodec(1, 51))
    gcs = MavCodec(255, 190)
    for k in range(1, 41):
        t = k * DT_NS
        rig.plant.sendall(_hil_pair(sim, body, t))
        (reply,) = _actuator_replies(rig, framer, 1)  # lockstep: the answer to this step, before the next one
        assert reply.time_usec == t // 1000 and reply.flags & M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
        if k % 10 == 0:  # a burst of requests with no simulator bytes behind it: every one is answered
            for j in range(5):
                rig.agent.sendto(gcs.encode(gcs.mav.timesync_encode(0, 1000 * k + j), t), rig.api_addr)
    answered: set[int] = set()
    codec = MavCodec(255, 190)
    deadline = time.monotonic() + 5.0
    while len(answered) < 20 and time.monotonic() < deadline:
        d, _ = rig.agent.recvfrom(65535)
        answered |= {m.ts1 for m in codec.decode_datagram(d) if m.get_msgId() == M.MAVLINK_MSG_ID_TIMESYNC}
    assert answered == {1000 * k + j for k in (10, 20, 30, 40) for j in range(5)}
    assert rig.stats["hil_steps"] == 40 and rig.stats["udp_in"] == 20 and rig.stats["udp_out"] > 20


def test_simulator_closing_the_link_stops_the_loop(rig: Rig) -> None:
    sim, body, framer = MavCodec(1, 51), RigidBodyQuad(), StreamFramer(MavCodec(1, 51))
    rig.plant.sendall(_hil_pair(sim, body, DT_NS))
    _actuator_replies(rig, framer, 1)
    rig.plant.shutdown(socket.SHUT_RDWR)
    rig.thread.join(5.0)
    assert not rig.thread.is_alive() and rig.done["rc"] == 0
