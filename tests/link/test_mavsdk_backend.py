"""Both autopilot backends (pymavlink AgentLink, MAVSDK) against the PX4 mock on loopback UDP.

The same driver loop as the agent process: datagrams into ``receive``, ``tick``, setpoints, ``outbox``
onto the socket. The mock runs on its own wall clock (``Px4UdpRunner``); every wait is bounded by a
count of loop iterations, and what is asserted is the mock's state, not how long it took.
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
from collections.abc import Callable

import numpy as np
import pytest

from firmware_mocks.px4 import Px4Mock, Px4MockConfig, VehicleEstimate
from firmware_mocks.px4_udp import Px4UdpRunner
from qmhil.link.backend import BACKENDS, AutopilotLink, open_autopilot_link
from qmhil.link.mavlink_link import AgentLink, AgentLinkConfig, LinkState
from qmhil.rotations import quat_to_rot, rot_to_quat, rpy_to_rot

pytest.importorskip("mavsdk")
from qmhil.link.mavsdk_backend import MavsdkLink, MavsdkLinkConfig, attitude_from_quaternion  # noqa: E402

Q_TILT = rot_to_quat(rpy_to_rot(math.radians(4.0), math.radians(-3.0), math.radians(30.0)))
"""The vehicle's attitude in the mock (body → NED), and the setpoint the tests send."""


def _tilted_state(t_ns: int) -> VehicleEstimate:
    return VehicleEstimate(t_ns, Q_TILT.copy(), np.array([0.1, -0.2, 0.3]), np.array([1.0, 2.0, -3.0]),
                           np.array([0.5, -0.25, 0.125]))


def _pump(link: AutopilotLink, sock: socket.socket, remote: tuple[str, int], t0: int,
          until: Callable[[], bool], *, setpoint: bool = True, max_iter: int = 3000) -> bool:
    """The agent loop at ~200 Hz of wall time until ``until()`` (False after ``max_iter`` iterations)."""
    for _ in range(max_iter):
        now = time.monotonic_ns() - t0
        readable, _, _ = select.select([sock], [], [], 0.005)
        if readable:
            for _ in range(256):
                try:
                    d, _a = sock.recvfrom(65535)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                link.receive(d, now)
        link.tick(now)
        if setpoint:
            link.send_attitude_target(now, Q_TILT, 0.55)
        for d in link.outbox():
            try:
                sock.sendto(d, remote)
            except (BlockingIOError, ConnectionRefusedError):
                pass
        if until():
            return True
    return False


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _task_count() -> int:
    return len(os.listdir("/proc/self/task"))


def test_attitude_from_quaternion_is_zyx_degrees() -> None:
    assert attitude_from_quaternion([1.0, 0.0, 0.0, 0.0]) == pytest.approx((0.0, 0.0, 0.0))
    half = math.radians(30.0) / 2  # 30 deg about NED down (+z): yaw 30
    assert attitude_from_quaternion([math.cos(half), 0.0, 0.0, math.sin(half)]) == pytest.approx((0.0, 0.0, 30.0))
    r, p, y = attitude_from_quaternion(Q_TILT)
    assert (r, p, y) == pytest.approx((4.0, -3.0, 30.0), abs=1e-9)
    back = rot_to_quat(rpy_to_rot(math.radians(r), math.radians(p), math.radians(y)))
    assert np.allclose(quat_to_rot(back), quat_to_rot(Q_TILT), atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_engages_offboard_and_reports_telemetry_in_the_same_frames(backend: str) -> None:
    mock = Px4Mock(Px4MockConfig(sysid=1, params={"COM_OBL_RC_ACT": 4, "COM_OF_LOSS_T": 0.7}))
    sock = _udp()
    port = sock.getsockname()[1]
    tasks_before = _task_count()
    try:
        with Px4UdpRunner(mock, remote=("127.0.0.1", port), state_fn=_tilted_state) as runner:
            remote = runner.address
            t0 = time.monotonic_ns()
            with open_autopilot_link(backend, AgentLink(AgentLinkConfig(sysid=1, target_sysid=1))) as link:
                assert _pump(link, sock, remote, t0, lambda: link.state == LinkState.OFFBOARD_ACTIVE), link.last_error
                nav, armed, sp = runner.call(lambda m: (m.nav_state.value, m.armed, m._offboard_sp))
                assert (nav, armed) == ("OFFBOARD", True)
                # the rotation that reached the autopilot is the one commanded (MAVSDK: via ZYX degrees, float32)
                assert sp is not None and sp.q_sp is not None
                assert sp.thrust_norm == pytest.approx(0.55, abs=1e-6)
                assert abs(float(np.dot(sp.q_sp, Q_TILT))) == pytest.approx(1.0, abs=1e-9)
                assert np.allclose(quat_to_rot(sp.q_sp), quat_to_rot(Q_TILT), atol=2e-6)
                assert sp.type_mask & 0b111 == 0b111  # body rates ignored, thrust used (bit 64 clear)
                assert not sp.type_mask & 64
                now = time.monotonic_ns() - t0
                tel = link.telemetry(now)
                assert tel.armed and tel.offboard and tel.mode == "OFFBOARD" and tel.link_healthy
                assert tel.attitude_ns is not None and tel.position_ns is not None
                assert np.allclose(tel.q_WB * np.sign(tel.q_WB[0]), Q_TILT, atol=1e-6)
                assert np.allclose(tel.omega_B, [0.1, -0.2, 0.3], atol=1e-6)
                assert np.allclose(tel.p_WB, [1.0, 2.0, -3.0], atol=1e-5)
                assert np.allclose(tel.v_WB, [0.5, -0.25, 0.125], atol=1e-5)
                assert link.setpoints_refused == 0
                # parameters read back (PX4's byte-wise INT32 encoding; MAVSDK checks the type)
                for name in ("COM_OBL_RC_ACT", "COM_OF_LOSS_T"):
                    link.request_param(now, name)
                assert _pump(link, sock, remote, t0, lambda: {"COM_OBL_RC_ACT", "COM_OF_LOSS_T"} <= set(link.params))
                assert link.params["COM_OBL_RC_ACT"].value == 4 and isinstance(link.params["COM_OBL_RC_ACT"].value, int)
                assert link.params["COM_OF_LOSS_T"].value == pytest.approx(0.7, abs=1e-6)
                # a landing request reaches the autopilot
                link.request_land(now)
                assert _pump(link, sock, remote, t0, lambda: runner.call(lambda m: m.nav_state.value) != "OFFBOARD")
                assert runner.call(lambda m: m.nav_state.value) == "AUTO.LAND"
                assert _pump(link, sock, remote, t0, lambda: link.state == LinkState.LOST, max_iter=600)
        assert runner.error is None
    finally:
        sock.close()
    if backend == "mavsdk":  # MAVSDK's threads are gone with the link (no server process in 4.x)
        for _ in range(200):  # a thread that was told to stop may take a moment to be reaped
            if _task_count() <= tasks_before:
                break
            time.sleep(0.01)
        assert _task_count() <= tasks_before


def test_bad_setpoints_are_refused_before_mavsdk() -> None:
    link = MavsdkLink(MavsdkLinkConfig(sysid=1, target_sysid=1))  # not opened: nothing may reach MAVSDK
    assert not link.send_attitude_target(0, [float("nan"), 0.0, 0.0, 0.0], 0.5)
    assert not link.send_attitude_target(0, [2.0, 0.0, 0.0, 0.0], 0.5)
    assert not link.send_attitude_target(0, [1.0, 0.0, 0.0, 0.0], float("inf"))
    assert not link.send_attitude_target(0, [1.0, 0.0, 0.0, 0.0], 0.5, yaw_rate=0.1)
    assert link.refusals == {"nonfinite_quaternion": 1, "nonunit_quaternion": 1, "nonfinite_thrust": 1,
                             "yaw_rate_unsupported": 1}
    assert not link.send_attitude_target(0, [1.0, 0.0, 0.0, 0.0], 0.5)  # valid, but no autopilot yet
    assert link.setpoints_not_connected == 1 and link.setpoints_sent == 0


@pytest.mark.parametrize("forward", [False, True])
def test_mavsdk_resends_do_not_mask_a_stalled_control_law_unless_forwarded(forward: bool) -> None:
    """MAVSDK re-sends the last setpoint at 20 Hz on its own. By default the link drops those, so when the
    control law stops sending, the mock's COM_OF_LOSS_T failsafe fires (as with the pymavlink backend)."""
    mock = Px4Mock(Px4MockConfig(sysid=1, params={"COM_OF_LOSS_T": 0.3, "COM_OBL_RC_ACT": 5}))
    sock = _udp()
    try:
        with Px4UdpRunner(mock, remote=("127.0.0.1", sock.getsockname()[1])) as runner:
            remote = runner.address
            t0 = time.monotonic_ns()
            with MavsdkLink(MavsdkLinkConfig(sysid=1, target_sysid=1, forward_auto_resends=forward)) as link:
                assert _pump(link, sock, remote, t0, lambda: link.state == LinkState.OFFBOARD_ACTIVE), link.last_error
                sent_before = runner.call(lambda m: m.counters.setpoints_accepted)
                # the loop keeps running (heartbeats, telemetry) but the control law sends nothing for ~1.5 s
                _pump(link, sock, remote, t0, lambda: False, setpoint=False, max_iter=300)
                nav, accepted = runner.call(lambda m: (m.nav_state.value, m.counters.setpoints_accepted))
                if forward:
                    assert nav == "OFFBOARD" and accepted > sent_before + 10  # masked: MAVSDK kept it alive
                else:
                    assert nav == "AUTO.LOITER" and accepted <= sent_before + 1  # at most the one in flight
                    assert link.resends_dropped > 0
                    assert link.state == LinkState.LOST
    finally:
        sock.close()
