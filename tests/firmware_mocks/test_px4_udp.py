"""The PX4 mock behind a real UDP socket on loopback, seen by pymavlink's mavutil (and MAVSDK)."""

from __future__ import annotations

import math
import os
import socket
import time

import pytest

from firmware_mocks.px4 import Px4Mock, Px4MockConfig
from firmware_mocks.px4_udp import Px4UdpRunner


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_mavutil_sees_heartbeats_and_reads_a_parameter() -> None:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil  # mutates module globals at import: keep it out of the core

    port = _free_udp_port()
    mock = Px4Mock(Px4MockConfig(sysid=1, params={"COM_OBL_RC_ACT": 5}))
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="common"
    )
    try:
        with Px4UdpRunner(mock, remote=("127.0.0.1", port)) as runner:
            hb = conn.wait_heartbeat(timeout=5)
            assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
            assert conn.target_system == 1
            deadline = time.monotonic() + 5.0
            value = None
            while value is None and time.monotonic() < deadline:
                conn.mav.param_request_read_send(1, 1, b"COM_OBL_RC_ACT", -1)
                msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
                if msg is not None and msg.param_id == "COM_OBL_RC_ACT":
                    value = msg
            assert value is not None
            assert value.param_type == mavutil.mavlink.MAV_PARAM_TYPE_INT32
            from qmhil.link.codec import decode_param_value

            assert decode_param_value(value.param_value, value.param_type) == 5
            att = conn.recv_match(type="ATTITUDE_QUATERNION", blocking=True, timeout=2)
            assert att is not None and att.q1 == pytest.approx(1.0)
            assert runner.call(lambda m: m.counters.commands) == 0
        assert runner.error is None and runner.datagrams_in >= 1
    finally:
        conn.close()


def test_mavsdk_connects_and_reads_attitude() -> None:
    mavsdk = pytest.importorskip("mavsdk")
    port = _free_udp_port()
    mock = Px4Mock(Px4MockConfig(sysid=1))
    with Px4UdpRunner(mock, remote=("127.0.0.1", port)) as runner:
        m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        try:
            m.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = m.first_autopilot(10.0)
            assert system is not None
            from mavsdk.plugins.telemetry import Telemetry

            telemetry = Telemetry(system)
            deadline = time.monotonic() + 5.0
            w = float("nan")
            while not math.isfinite(w) and time.monotonic() < deadline:
                w = float(telemetry.attitude_quaternion().w)  # NaN until the first message
                time.sleep(0.05)
            assert w == pytest.approx(1.0, abs=1e-6)
            assert runner.call(lambda mock: mock.counters.commands) >= 1  # MAVSDK asked for things

            # MAVSDK's Offboard plugin: start() right away is refused (no > 1 s pre-stream), later it works
            from mavsdk.plugins.action import Action
            from mavsdk.plugins.offboard import Attitude, Offboard

            offboard = Offboard(system)
            offboard.set_attitude(Attitude(roll_deg=0.0, pitch_deg=0.0, yaw_deg=0.0, thrust_value=0.1))
            with pytest.raises(Exception):  # noqa: B017 - MAVSDK raises its own OffboardError
                offboard.start()
            time.sleep(1.3)  # MAVSDK keeps streaming the setpoint at 20 Hz
            offboard.start()
            Action(system).arm()
            nav, armed = runner.call(lambda mock: (mock.nav_state.value, mock.armed))
            assert (nav, armed) == ("OFFBOARD", True)
        finally:
            del m
    assert runner.error is None
