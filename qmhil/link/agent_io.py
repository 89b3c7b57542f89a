"""What an agent asks of its autopilot link and how it turns the link's telemetry into control inputs.

Shared by the SITL agent process (:mod:`qmhil.procs.agent`, a UDP socket) and the in-process runner
(:mod:`qmhil.runner.inprocess`, an in-memory pipe), so both build the same :class:`~qmhil.link.AgentLink`
and feed the control law the same decoded MAVLink telemetry:

* :data:`AGENT_TELEMETRY_HZ`: the SET_MESSAGE_INTERVAL requests — what the control law uses
  (ATTITUDE_QUATERNION for attitude and body rates, LOCAL_POSITION_NED for position and velocity),
  the state it watches (EXTENDED_SYS_STATE, ATTITUDE_TARGET) and nothing else;
* :func:`agent_link`: the link of vehicle ``i`` (system id ``i + 1``, the autopilot's; component 191),
  signed with the vehicle's key when signing is on (both runners);
* :func:`telemetry_fresh` and :func:`control_telemetry`: the freshness rule (attitude *and* position no
  older than a TTL on the shared clock) and the control law's :class:`~qmhil.control.qm_force.Telemetry`
  from the link's snapshot plus the arm's encoders (a companion-computer device, not MAVLink).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from qmhil._fastnew import fast_constructor
from qmhil.control.qm_force import Telemetry
from qmhil.link.codec import SigningConfig, mavlink
from qmhil.link.mavlink_link import AgentLink, AgentLinkConfig
from qmhil.link.mavlink_link import Telemetry as LinkTelemetry

__all__ = ["AGENT_TELEMETRY_HZ", "agent_link", "control_telemetry", "telemetry_fresh"]

M = mavlink
_new_telemetry = fast_constructor(Telemetry)

AGENT_TELEMETRY_HZ: tuple[tuple[int, float], ...] = (
    (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 100.0),
    (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0),
    (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
    (M.MAVLINK_MSG_ID_ATTITUDE_TARGET, 10.0),
    (M.MAVLINK_MSG_ID_ATTITUDE, 0.0),
    (M.MAVLINK_MSG_ID_HIGHRES_IMU, 0.0),
    (M.MAVLINK_MSG_ID_ALTITUDE, 0.0),
)
"""SET_MESSAGE_INTERVAL requests (message id, Hz; 0 = off)."""


def agent_link(vehicle: int, telemetry_hz: tuple[tuple[int, float], ...] = AGENT_TELEMETRY_HZ,
               tap: Callable[..., None] | None = None, signing: SigningConfig | None = None) -> AgentLink:
    """The companion computer's link to autopilot ``vehicle`` (0-based); ``tap`` as :class:`AgentLink`'s;
    ``signing``: the vehicle's (:func:`qmhil.security.setup.agent_signing`), None for an unsigned link."""
    return AgentLink(AgentLinkConfig(sysid=vehicle + 1, target_sysid=vehicle + 1, telemetry_hz=dict(telemetry_hz),
                                     signing=signing), tap=tap)


def telemetry_fresh(tel: LinkTelemetry, now_ns: int, ttl_s: float) -> bool:
    """Attitude and position telemetry both received within ``ttl_s`` of ``now_ns`` (the shared clock)."""
    return _fresh(tel.attitude_ns, now_ns, ttl_s) and _fresh(tel.position_ns, now_ns, ttl_s)


def control_telemetry(tel: LinkTelemetry, now_ns: int, theta_rad: ArrayLike, theta_dot_rad_s: ArrayLike) -> Telemetry:
    """The control law's inputs: base attitude, rates, position and velocity from MAVLink, joints from the arm."""
    return _new_telemetry(now_ns, tel.q_WB, tel.omega_B, tel.p_WB, tel.v_WB, np.asarray(theta_rad, dtype=float),
                          np.asarray(theta_dot_rad_s, dtype=float))


def _fresh(t_ns: int | None, now: int, ttl_s: float) -> bool:
    return t_ns is not None and abs(now - t_ns) <= ttl_s * 1e9
