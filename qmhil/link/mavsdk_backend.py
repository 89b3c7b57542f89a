"""The agent's autopilot link through MAVSDK 4.x (``qmhil agent --autopilot-backend mavsdk``).

:class:`MavsdkLink` offers the surface of :class:`~qmhil.link.mavlink_link.AgentLink`
(:class:`~qmhil.link.backend.AutopilotLink`) on top of the ``mavsdk`` package — the native 4.x binding
(``libcmavsdk.so`` in the wheel, loaded into this process: MAVSDK 4 has no ``mavsdk_server`` and no
gRPC, so there is no child process to look after; its threads end in :meth:`MavsdkLink.close`).

Transport: MAVSDK gets a *raw* connection (``raw://``). The agent keeps its UDP socket and its loop:
:meth:`receive` hands each datagram to MAVSDK, :meth:`outbox` returns what MAVSDK wants sent. So the
agent's MAVLink leaves only when the agent's loop runs — MAVSDK's heartbeats stop with the loop (the
heartbeat protocol's rule), and MAVSDK's own 20 Hz re-sends of the last setpoint are dropped by default
(``forward_auto_resends``), so a stalled control law starves the autopilot's offboard-loss timer
exactly as with the pymavlink backend instead of being masked (reference P14).

Threads: MAVSDK calls that wait for an answer (discovery, SET_MESSAGE_INTERVAL via ``set_rate_*``,
``Offboard.start``, ``Action.arm/land/hold``) run one at a time on a worker thread, parameter reads
(:meth:`request_param`, MAVSDK's Param plugin) on a second one so they never delay the offboard entry;
the agent's thread only queues them and reads their results, so the control loop never waits on an ACK.
Telemetry callbacks (MAVSDK's callback thread) write into a lock-protected snapshot.

Setpoints: ``Offboard.set_attitude`` takes ZYX Euler angles in degrees (float32) and thrust 0..1, the
only attitude form of MAVSDK's offboard plugin (``AttitudeRate`` is body rates; no quaternion or
yaw-rate feed-forward). The desired body→NED quaternion is converted with
``rot_to_rpy(quat_to_rot(q))`` (R = Rz(yaw) Ry(pitch) Rx(roll), the convention MAVSDK converts back
with), so the SET_ATTITUDE_TARGET MAVSDK sends carries the same rotation up to float32 rounding of
degrees (≈ 1e-6 deg; the singularity at ±90° pitch is far outside any tilt the agent commands), with
type_mask 7 (body rates ignored, thrust used) as the pymavlink backend sends without a yaw rate. The
same checks as :meth:`AgentLink.send_attitude_target` apply (finite, near-unit q, finite thrust
clamped to [0, 1]). ``set_attitude`` returns before MAVSDK's sender thread has produced the bytes;
:meth:`outbox` waits for them (at most ``handover_timeout_s`` of wall time, counted when exceeded) so
the setpoint leaves before the agent's arm command — the order the SITL plant's lockstep expects.

Telemetry, in the pymavlink backend's frames (:class:`~qmhil.link.mavlink_link.Telemetry`): attitude
quaternion (w, x, y, z; body FRD → NED) and body rates (FRD, rad/s), both from ATTITUDE_QUATERNION;
local position and velocity NED from LOCAL_POSITION_NED; armed, flight mode, landed state. Samples are
stamped with the agent's clock when they arrive, like AgentLink does; MAVSDK dispatches them on its own
thread, so :meth:`telemetry` first waits (bounded, counted) until the callbacks of every attitude and
position frame already handed to MAVSDK have run. Link health is the age, on the
agent's clock, of the autopilot's last HEARTBEAT (read from the frame headers as they pass), not
MAVSDK's wall-clock connection timeout, which a slower-than-real-time SITL would trip.

State machine (:class:`~qmhil.link.mavlink_link.LinkState`): ``WAIT_HEARTBEAT`` (MAVSDK discovers the
autopilot) → ``CONFIGURE`` (telemetry rates, subscriptions) → ``PRESTREAM`` (the caller's setpoints for
``prestream_s`` with no gap above 0.5 s) → ``SET_MODE`` (``Offboard.start()``, confirmed by the flight
mode) → ``ARM`` (``Action.arm()``, confirmed by telemetry) → ``OFFBOARD_ACTIVE``; leaving OFFBOARD,
disarming or a silent autopilot → ``LOST`` (never re-entered on its own); retries exhausted → ``FAILED``.
"""

from __future__ import annotations

import math
import queue
import struct
import sys
import threading
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qmhil.link.codec import mavlink
from qmhil.link.mavlink_link import AgentLinkConfig, LinkState, ParamValue, Telemetry
from qmhil.link.px4_modes import describe_custom_mode
from qmhil.rotations import quat_to_rot, rot_to_rpy

__all__ = ["MavsdkLink", "MavsdkLinkConfig", "attitude_from_quaternion"]

Vec = NDArray[np.float64]
M = mavlink
_NS = 1_000_000_000
_SP_MAX_GAP_NS = 500_000_000
_MSG_HEARTBEAT = 0
_MSG_SET_ATTITUDE_TARGET = M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_TEL_SLOTS = {
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (0, 2),  # MAVSDK: a quaternion and a body-rate callback
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (1,),
    M.MAVLINK_MSG_ID_ATTITUDE: (2,),  # MAVSDK: a body-rate callback (the Euler one is not subscribed)
}

# MAVSDK's FlightMode names → the PX4 mode names AgentLink reports (px4_modes.describe_custom_mode)
_MODE_NAMES = {
    "READY": "AUTO.READY", "TAKEOFF": "AUTO.TAKEOFF", "HOLD": "AUTO.LOITER", "MISSION": "AUTO.MISSION",
    "RETURN_TO_LAUNCH": "AUTO.RTL", "LAND": "AUTO.LAND", "FOLLOW_ME": "AUTO.FOLLOW_TARGET", "OFFBOARD": "OFFBOARD",
    "MANUAL": "MANUAL", "ALTCTL": "ALTCTL", "POSCTL": "POSCTL", "ACRO": "ACRO", "STABILIZED": "STABILIZED",
    "RATTITUDE": "RATTITUDE",
}  # fmt: skip


@dataclass(frozen=True)
class MavsdkLinkConfig:
    sysid: int
    """The agent's system id: its vehicle's (MAVSDK is configured as a companion computer of that system)."""
    target_sysid: int
    compid: int = M.MAV_COMP_ID_ONBOARD_COMPUTER
    target_compid: int = M.MAV_COMP_ID_AUTOPILOT1
    heartbeat_timeout_s: float = 3.5
    """Autopilot counted lost after this long (agent clock) without a heartbeat."""
    prestream_s: float = 1.2
    """Setpoint stream age (agent clock) before ``Offboard.start()`` (PX4 needs > 1 s)."""
    attitude_hz: float = 100.0
    position_hz: float = 50.0
    landed_state_hz: float = 2.0
    retries: int = 5
    """Attempts at ``Offboard.start()`` / ``Action.arm()`` before FAILED."""
    mode_confirm_timeout_s: float = 2.5
    """After a successful start/arm, how long (agent clock) to wait for telemetry to show it."""
    quat_reject_tol: float = 0.05
    auto_engage: bool = True
    forward_auto_resends: bool = False
    """Let MAVSDK's own 20 Hz re-sends of the last setpoint through (they mask a stalled control law)."""
    handover_timeout_s: float = 0.025
    """Wall time :meth:`MavsdkLink.outbox` waits for MAVSDK to hand over a setpoint's bytes, and
    :meth:`MavsdkLink.telemetry` for MAVSDK's callbacks of the telemetry already received."""
    discovery_poll_s: float = 0.5

    def __post_init__(self) -> None:
        if (self.sysid, self.compid) == (self.target_sysid, self.target_compid):
            raise ValueError("the agent must not reuse the autopilot's sysid/compid (PX4 ignores such commands)")
        if not (1 <= self.sysid <= 255 and 1 <= self.target_sysid <= 255):
            raise ValueError("MAVLink system ids are 1..255")

    @classmethod
    def from_agent_config(cls, c: AgentLinkConfig) -> MavsdkLinkConfig:
        """The same vehicle, timing and telemetry rates as a pymavlink :class:`AgentLinkConfig`."""
        if c.signing is not None:
            raise ValueError("MAVLink signing is not supported by the mavsdk backend")
        hz = dict(c.telemetry_hz)
        return cls(
            sysid=c.sysid, target_sysid=c.target_sysid, compid=c.compid, target_compid=c.target_compid,
            heartbeat_timeout_s=c.heartbeat_timeout_s, prestream_s=c.prestream_s,
            attitude_hz=hz.get(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 100.0),
            position_hz=hz.get(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0),
            landed_state_hz=hz.get(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
            retries=c.command_retries, mode_confirm_timeout_s=c.mode_confirm_timeout_s,
            quat_reject_tol=c.quat_reject_tol, auto_engage=c.auto_engage,
        )  # fmt: skip


def attitude_from_quaternion(q_W_B: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in degrees, ZYX, of a unit body→NED quaternion (w, x, y, z): MAVSDK's Attitude."""
    rpy = rot_to_rpy(quat_to_rot(np.asarray(q_W_B, dtype=float)))
    return float(np.degrees(rpy[0])), float(np.degrees(rpy[1])), float(np.degrees(rpy[2]))


class MavsdkLink:
    """MAVSDK-backed autopilot link (see module docstring). Use as a context manager."""

    def __init__(self, config: MavsdkLinkConfig) -> None:
        self.config = config
        self.engaged = config.auto_engage
        self._lock = threading.Condition()
        self._state = LinkState.WAIT_HEARTBEAT
        self._last_error: str | None = None
        self._mavsdk: Any = None
        self._system: Any = None
        self._offboard: Any = None
        self._action: Any = None
        self._telemetry_plugin: Any = None
        self._jobs: queue.Queue[tuple[str, Callable[[], None]] | None] = queue.Queue()
        self._worker: threading.Thread | None = None
        self._param_jobs: queue.Queue[str | None] = queue.Queue()
        self._param_worker: threading.Thread | None = None
        self._param_plugin: Any = None
        self._params: dict[str, ParamValue] = {}
        self._params_pending: set[str] = set()
        self.param_errors: dict[str, str] = {}
        self._closing = threading.Event()
        self._job_busy = False
        self._jobs_done: list[tuple[str, bool, str | None]] = []
        self._configured = False
        self._state_deadline_ns: int | None = None
        self._state_attempts = 0
        self._now_ns = 0
        # outgoing bytes (MAVSDK's sender thread → the agent's loop)
        self._out: list[bytes] = []
        self._sp_pending = False
        self.handover_timeouts = 0
        self.resends_dropped = 0
        self.frames_out = 0
        self.frames_in = 0
        self.telemetry_handover_timeouts = 0
        self._tel_in = [0, 0, 0]  # ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ATTITUDE (+QUATERNION) frames passed in
        self._tel_cb = [0, 0, 0]  # quaternion, position/velocity, body-rate callbacks seen
        # telemetry (MAVSDK's callback thread and receive())
        self._hb_ns: int | None = None
        self._autopilot: int | None = None
        self._base_mode = 0
        self._custom_mode = 0
        self._system_status = 0
        self._armed = False
        self._flight_mode = "UNKNOWN"
        self._landed_state = 0
        self._q = np.array([1.0, 0.0, 0.0, 0.0])
        self._omega = np.zeros(3)
        self._att_ns: int | None = None
        self._p = np.zeros(3)
        self._v = np.zeros(3)
        self._pos_ns: int | None = None
        # setpoint stream
        self._sp_last_ns: int | None = None
        self._sp_start_ns: int | None = None
        self._setpoints_sent = 0
        self._setpoints_refused = 0
        self.setpoints_not_connected = 0
        self.refusals: dict[str, int] = {}
        self.command_log: list[tuple[int, str, bool, str | None]] = []
        self._safety_tries: dict[str, int] = {}

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> MavsdkLink:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def open(self) -> None:
        """Create the MAVSDK instance on a raw connection and start the worker (discovery first)."""
        import mavsdk
        from mavsdk import logging as mavsdk_logging

        mavsdk_logging.log_subscribe(_forward_mavsdk_log)
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.COMPANION_COMPUTER)
        cfg.system_id = self.config.sysid
        cfg.component_id = self.config.compid
        m = mavsdk.Mavsdk(cfg)
        result = m.add_any_connection("raw://")
        if int(result) != 0:
            m.destroy()
            raise RuntimeError(f"MAVSDK raw connection refused: {result}")
        m.subscribe_raw_bytes_to_be_sent(self._on_bytes_to_send)
        self._mavsdk = m
        self._worker = threading.Thread(target=self._work, name="mavsdk-link", daemon=True)
        self._worker.start()
        self._jobs.put(("discover", self._discover))
        self._param_worker = threading.Thread(target=self._work_params, name="mavsdk-params", daemon=True)
        self._param_worker.start()

    def close(self) -> None:
        """Stop the worker (its running call ends by MAVSDK's own timeout) and destroy MAVSDK and its threads."""
        self._closing.set()
        self._jobs.put(None)
        self._param_jobs.put(None)
        worker_done = True
        for w in (self._worker, self._param_worker):
            if w is not None:
                w.join(timeout=10.0)
                worker_done = worker_done and not w.is_alive()
        if self._mavsdk is not None and worker_done:
            self._mavsdk.destroy()
        self._mavsdk = self._system = self._offboard = self._action = self._param_plugin = None

    def stats(self) -> dict[str, Any]:
        """Counters for the agent's stats line."""
        return {
            "backend": "mavsdk", "frames_in": self.frames_in, "frames_out": self.frames_out,
            "resends_dropped": self.resends_dropped, "handover_timeouts": self.handover_timeouts,
            "telemetry_handover_timeouts": self.telemetry_handover_timeouts,
            "setpoints_not_connected": self.setpoints_not_connected, "refusals": dict(self.refusals),
            "commands": [{"t_s": t * 1e-9, "what": tag, "ok": ok, "error": e} for t, tag, ok, e in self.command_log],
            "param_errors": dict(self.param_errors),
        }  # fmt: skip

    # ------------------------------------------------------------------ AutopilotLink
    @property
    def state(self) -> LinkState:
        return self._state

    @property
    def last_error(self) -> str | None:
        return self._last_error

    @property
    def setpoints_sent(self) -> int:
        return self._setpoints_sent

    @property
    def setpoints_refused(self) -> int:
        return self._setpoints_refused

    @property
    def params(self) -> Mapping[str, ParamValue]:
        with self._lock:
            return dict(self._params)

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def offboard(self) -> bool:
        return self._hb_ns is not None and self._flight_mode == "OFFBOARD"

    def link_healthy(self, now_ns: int) -> bool:
        hb = self._hb_ns
        return hb is not None and now_ns - hb <= self.config.heartbeat_timeout_s * _NS

    def receive(self, datagram: bytes, now_ns: int) -> None:
        """Hand one received datagram to MAVSDK (and note the autopilot's heartbeats on the agent's clock)."""
        self._now_ns = int(now_ns)
        for msgid, sysid, compid, payload in _frames(datagram):
            self.frames_in += 1
            if sysid != self.config.target_sysid or compid != self.config.target_compid:
                continue
            if msgid == _MSG_HEARTBEAT:
                self._note_heartbeat(payload, int(now_ns))
            elif msgid in _TEL_SLOTS:
                with self._lock:
                    for slot in _TEL_SLOTS[msgid]:
                        self._tel_in[slot] += 1
        m = self._mavsdk
        if m is not None:
            m.pass_received_raw_bytes(bytes(datagram))

    def tick(self, now_ns: int) -> None:
        """Advance the state machine from the control loop (never blocks: MAVSDK calls run on the worker)."""
        now_ns = int(now_ns)
        self._now_ns = now_ns
        with self._lock:
            finished, self._jobs_done = self._jobs_done, []
            busy = self._job_busy or not self._jobs.empty()
        done = finished[-1] if finished else None
        for tag, ok, err in finished:
            self.command_log.append((now_ns, tag, ok, err))
            if not ok:
                self._last_error = f"{tag}: {err}"
                tries = self._safety_tries.get(tag, 0)
                if tag in ("land", "hold") and tries < self.config.retries:  # a safety request is not dropped
                    self._safety_tries[tag] = tries + 1
                    self._submit(tag, self._action_call(tag))
                    busy = True
            elif tag in ("land", "hold"):
                self._safety_tries.pop(tag, None)
        self._step_state(now_ns, done, busy)

    def outbox(self) -> list[bytes]:
        """What MAVSDK asked to send since the last call; waits (bounded) for a just-set setpoint's bytes."""
        with self._lock:
            if self._sp_pending:
                if not self._lock.wait_for(lambda: not self._sp_pending, timeout=self.config.handover_timeout_s):
                    self.handover_timeouts += 1
            out, self._out = self._out, []
        return out

    def engage(self, now_ns: int) -> None:
        """(Re)start the offboard sequence from PRESTREAM (e.g. after LOST, or with auto_engage off)."""
        self.engaged = True
        if self._state in (LinkState.IDLE, LinkState.LOST, LinkState.FAILED) and self._configured:
            self._goto(LinkState.PRESTREAM if self.link_healthy(now_ns) else LinkState.WAIT_HEARTBEAT)

    def telemetry(self, now_ns: int) -> Telemetry:
        """The snapshot, once MAVSDK has dispatched the telemetry received so far (bounded wait), so the
        control law sees the same newest sample the pymavlink backend would."""
        with self._lock:
            caught_up = self._lock.wait_for(self._telemetry_dispatched, timeout=self.config.handover_timeout_s)
            if not caught_up:
                self.telemetry_handover_timeouts += 1
                self._tel_cb = list(self._tel_in)  # resynchronise: a callback MAVSDK dropped is not waited for again
            return Telemetry(
                t_ns=now_ns, state=self._state, link_healthy=self.link_healthy(now_ns), heartbeat_ns=self._hb_ns,
                autopilot=self._autopilot, base_mode=self._base_mode, custom_mode=self._custom_mode,
                system_status=self._system_status, armed=self._armed, offboard=self.offboard,
                mode=self._mode_name(), landed_state=self._landed_state, q_WB=self._q.copy(),
                omega_B=self._omega.copy(), attitude_ns=self._att_ns, p_WB=self._p.copy(), v_WB=self._v.copy(),
                position_ns=self._pos_ns, thrust_target_norm=None, timesync_offset_ns=None, timesync_rtt_ns=None,
                bad_packets=0, packets_ok=self.frames_in, setpoints_sent=self._setpoints_sent,
                setpoints_refused=self._setpoints_refused, last_error=self._last_error,
            )  # fmt: skip

    def send_attitude_target(self, now_ns: int, q_W_B_desired: ArrayLike, thrust_norm: float,
                             yaw_rate: float | None = None) -> bool:
        """``Offboard.set_attitude`` (ZYX degrees + thrust 0..1) for the body→NED quaternion ``q_W_B_desired``.

        Returns False, sending nothing, for a non-finite or clearly non-unit quaternion, a non-finite
        thrust, a yaw rate (MAVSDK's attitude setpoint has none), or before MAVSDK found the autopilot.
        """
        try:
            q = np.asarray(q_W_B_desired, dtype=float).reshape(4)
        except (ValueError, TypeError):
            return self._refuse("bad_shape")
        if not np.all(np.isfinite(q)):
            return self._refuse("nonfinite_quaternion")
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > self.config.quat_reject_tol:
            return self._refuse("nonunit_quaternion")
        if not math.isfinite(thrust_norm):
            return self._refuse("nonfinite_thrust")
        if yaw_rate is not None:
            return self._refuse("yaw_rate_unsupported")
        offboard = self._offboard
        if offboard is None:
            self.setpoints_not_connected += 1
            return False
        from mavsdk.plugins.offboard import Attitude

        roll, pitch, yaw = attitude_from_quaternion(q / n)
        thrust = min(max(float(thrust_norm), 0.0), 1.0)
        with self._lock:
            self._sp_pending = True
        try:
            offboard.set_attitude(Attitude(roll_deg=roll, pitch_deg=pitch, yaw_deg=yaw, thrust_value=thrust))
        except Exception as err:  # noqa: BLE001 - MAVSDK raises OffboardError (or RuntimeError once destroyed)
            with self._lock:
                self._sp_pending = False
            return self._refuse(f"mavsdk: {err}")
        self._setpoints_sent += 1
        if self._sp_last_ns is None or now_ns - self._sp_last_ns > _SP_MAX_GAP_NS:
            self._sp_start_ns = now_ns
        self._sp_last_ns = now_ns
        return True

    def request_land(self, now_ns: int) -> None:
        """``Action.land()`` on the worker (retried up to ``retries`` times if MAVSDK reports a failure)."""
        self._submit("land", self._action_call("land"))

    def request_hold(self, now_ns: int) -> None:
        """``Action.hold()`` on the worker (retried like :meth:`request_land`)."""
        self._submit("hold", self._action_call("hold"))

    def request_param(self, now_ns: int, name: str) -> None:
        """Read parameter ``name`` (MAVSDK's Param plugin, on its own worker); the value lands in ``params``."""
        with self._lock:
            if name in self._params_pending or self._closing.is_set():
                return
            self._params_pending.add(name)
        self._param_jobs.put(name)

    # ------------------------------------------------------------------ state machine (agent thread)
    def _goto(self, state: LinkState, error: str | None = None) -> None:
        with self._lock:
            self._state = state
        self._state_deadline_ns = None
        self._state_attempts = 0
        if error is not None:
            self._last_error = error

    def _step_state(self, now_ns: int, done: tuple[str, bool, str | None] | None, busy: bool) -> None:
        s = self._state
        healthy = self.link_healthy(now_ns)
        if s == LinkState.WAIT_HEARTBEAT:
            if healthy and self._system is not None:
                self._goto(LinkState.CONFIGURE)
                self._submit("configure", self._configure)
            elif healthy and self._configured:  # heartbeats back after a loss before engaging
                self._goto(LinkState.PRESTREAM if self.engaged else LinkState.IDLE)
            return
        if not healthy and s not in (LinkState.LOST, LinkState.FAILED):
            lost = LinkState.LOST if s == LinkState.OFFBOARD_ACTIVE else LinkState.WAIT_HEARTBEAT
            self._goto(lost, "autopilot heartbeat lost")
            return
        if s == LinkState.CONFIGURE:
            if self._configured:
                self._goto(LinkState.PRESTREAM if self.engaged else LinkState.IDLE)
        elif s == LinkState.PRESTREAM:
            if self._stream_age_ns(now_ns) >= self.config.prestream_s * _NS:
                self._goto(LinkState.ARM if self.offboard else LinkState.SET_MODE)
        elif s == LinkState.SET_MODE:
            if self.offboard:
                self._goto(LinkState.ARM)
            elif self._stream_age_ns(now_ns) < self.config.prestream_s * _NS:
                self._goto(LinkState.PRESTREAM, "setpoint stream interrupted before OFFBOARD")
            else:
                self._drive(now_ns, "offboard_start", lambda: self._offboard.start(), done, busy)
        elif s == LinkState.ARM:
            if not self.offboard:
                self._goto(LinkState.LOST, f"autopilot left OFFBOARD before arming ({self._mode_name()})")
            elif self._armed:
                self._goto(LinkState.OFFBOARD_ACTIVE)
            else:
                self._drive(now_ns, "arm", lambda: self._action.arm(), done, busy)
        elif s == LinkState.OFFBOARD_ACTIVE:
            if not self.offboard:
                self._goto(LinkState.LOST, f"autopilot left OFFBOARD ({self._mode_name()})")
            elif not self._armed:
                self._goto(LinkState.LOST, "autopilot disarmed")

    def _drive(self, now_ns: int, tag: str, call: Callable[[], None], done: tuple[str, bool, str | None] | None,
               busy: bool) -> None:
        """Run ``call`` on the worker until telemetry confirms its effect; give up after the retries."""
        if done is not None and done[0] == tag:
            wait = self.config.mode_confirm_timeout_s if done[1] else 0.5
            self._state_deadline_ns = now_ns + int(wait * _NS)
            return
        if busy or (self._state_deadline_ns is not None and now_ns < self._state_deadline_ns):
            return
        if self._state_attempts >= self.config.retries:
            self._goto(LinkState.FAILED, f"{tag}: not confirmed after {self._state_attempts} attempts")
            return
        self._state_attempts += 1
        self._state_deadline_ns = None
        self._submit(tag, call)

    def _stream_age_ns(self, now_ns: int) -> int:
        if self._sp_last_ns is None or self._sp_start_ns is None or now_ns - self._sp_last_ns > _SP_MAX_GAP_NS:
            return 0
        return self._sp_last_ns - self._sp_start_ns

    def _refuse(self, reason: str) -> bool:
        self._setpoints_refused += 1
        self.refusals[reason] = self.refusals.get(reason, 0) + 1
        self._last_error = f"setpoint refused: {reason}"
        return False

    def _mode_name(self) -> str:
        if self._hb_ns is None:
            return "UNKNOWN"
        return _MODE_NAMES.get(self._flight_mode, describe_custom_mode(self._custom_mode))

    # ------------------------------------------------------------------ worker thread
    def _submit(self, tag: str, call: Callable[[], None]) -> None:
        if not self._closing.is_set():
            self._jobs.put((tag, call))

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None or self._closing.is_set():
                return
            tag, call = job
            with self._lock:
                self._job_busy = True
            ok, err = True, None
            try:
                call()
            except Exception as e:  # noqa: BLE001 - MAVSDK's errors (ActionError, OffboardError, ...) are reported
                ok, err = False, str(e) or type(e).__name__
            with self._lock:
                self._job_busy = False
                if tag != "discover":
                    self._jobs_done.append((tag, ok, err))

    def _action_call(self, tag: str) -> Callable[[], None]:
        def call() -> None:
            if self._action is None:
                raise RuntimeError("no autopilot discovered yet")
            getattr(self._action, tag)()

        return call

    def _work_params(self) -> None:
        while True:
            name = self._param_jobs.get()
            if name is None or self._closing.is_set():
                return
            value, ptype, err = self._read_param(name)
            with self._lock:
                self._params_pending.discard(name)
                if value is not None:
                    self._params[name] = ParamValue(name, value, ptype, -1, -1, self._now_ns)
                    self.param_errors.pop(name, None)
                elif err is not None:
                    self.param_errors[name] = err

    def _read_param(self, name: str) -> tuple[float | int | None, int, str | None]:
        """(value, MAV_PARAM_TYPE, error): REAL32 first, INT32 if MAVSDK says the type is wrong."""
        plugin = self._param_plugin
        if plugin is None:
            return None, 0, None  # no autopilot yet: the caller asks again
        from mavsdk.plugins.param import ParamError, ParamResult

        try:
            return float(plugin.get_param_float(name)), M.MAV_PARAM_TYPE_REAL32, None
        except ParamError as e:
            if e.result != ParamResult.WRONG_TYPE:
                return None, 0, str(e)
        try:
            return int(plugin.get_param_int(name)), M.MAV_PARAM_TYPE_INT32, None
        except ParamError as e:
            return None, 0, str(e)

    def _discover(self) -> None:
        while not self._closing.is_set():
            system = self._mavsdk.first_autopilot(self.config.discovery_poll_s)
            if system is not None and system.get_system_id() == self.config.target_sysid:
                break
        else:
            return
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry as MavsdkTelemetry

        tel = MavsdkTelemetry(system)
        tel.subscribe_attitude_quaternion(self._on_quaternion)
        tel.subscribe_attitude_angular_velocity_body(self._on_rates)
        tel.subscribe_position_velocity_ned(self._on_position_velocity)
        tel.subscribe_armed(self._on_armed)
        tel.subscribe_flight_mode(self._on_flight_mode)
        tel.subscribe_landed_state(self._on_landed_state)
        self._telemetry_plugin = tel
        self._action = Action(system)
        self._offboard = Offboard(system)
        self._param_plugin = Param(system)
        self._system = system

    def _configure(self) -> None:
        tel = self._telemetry_plugin
        errors = []
        for name, hz in (("attitude_quaternion", self.config.attitude_hz),
                         ("position_velocity_ned", self.config.position_hz),
                         ("landed_state", self.config.landed_state_hz)):  # fmt: skip
            if hz <= 0:
                continue
            try:
                getattr(tel, f"set_rate_{name}")(float(hz))
            except Exception as e:  # noqa: BLE001 - a refused rate is recorded, not fatal (as in AgentLink)
                errors.append(f"set_rate_{name}: {e}")
        self._configured = True
        if errors:
            raise RuntimeError("; ".join(errors))

    # ------------------------------------------------------------------ MAVSDK callbacks (its threads)
    def _on_bytes_to_send(self, data: bytes) -> None:
        keep: list[bytes] = []
        with self._lock:
            for frame, msgid in _split(bytes(data)):
                if msgid == _MSG_SET_ATTITUDE_TARGET:
                    if self._sp_pending:
                        self._sp_pending = False
                        self._lock.notify_all()
                    elif not self.config.forward_auto_resends:
                        self.resends_dropped += 1
                        continue
                keep.append(frame)
            self.frames_out += len(keep)
            if keep:
                self._out.append(b"".join(keep))

    def _on_quaternion(self, q: Any, _ud: Any = None) -> None:
        v = np.array([q.w, q.x, q.y, q.z], dtype=float)
        if np.all(np.isfinite(v)) and abs(np.linalg.norm(v) - 1.0) < 0.01:
            with self._lock:
                self._q, self._att_ns = v / np.linalg.norm(v), self._now_ns
        self._count_callback(0)

    def _on_rates(self, w: Any, _ud: Any = None) -> None:
        v = np.array([w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s], dtype=float)
        if np.all(np.isfinite(v)):
            with self._lock:
                self._omega = v
        self._count_callback(2)

    def _on_position_velocity(self, pv: Any, _ud: Any = None) -> None:
        p = np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m], dtype=float)
        v = np.array([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s], dtype=float)
        if np.all(np.isfinite(p)) and np.all(np.isfinite(v)):
            with self._lock:
                self._p, self._v, self._pos_ns = p, v, self._now_ns
        self._count_callback(1)

    def _telemetry_dispatched(self) -> bool:
        return all(c >= n for c, n in zip(self._tel_cb, self._tel_in, strict=True))

    def _count_callback(self, slot: int) -> None:
        with self._lock:
            self._tel_cb[slot] += 1
            self._lock.notify_all()

    def _on_armed(self, armed: Any, _ud: Any = None) -> None:
        with self._lock:
            self._armed = bool(armed)

    def _on_flight_mode(self, mode: Any, _ud: Any = None) -> None:
        with self._lock:
            self._flight_mode = str(getattr(mode, "name", mode))

    def _on_landed_state(self, state: Any, _ud: Any = None) -> None:
        with self._lock:
            self._landed_state = int(state)

    def _note_heartbeat(self, payload: bytes, now_ns: int) -> None:
        p = payload.ljust(9, b"\x00")
        custom_mode, mav_type, autopilot, base_mode, system_status = struct.unpack_from("<IBBBB", p)
        if mav_type == M.MAV_TYPE_GCS or autopilot == M.MAV_AUTOPILOT_INVALID:
            return
        with self._lock:
            self._hb_ns = now_ns
            self._autopilot, self._base_mode, self._custom_mode = autopilot, base_mode, custom_mode
            self._system_status = system_status


def _frames(buf: bytes) -> Iterator[tuple[int, int, int, bytes]]:
    """(msgid, sysid, compid, payload) of each MAVLink 1/2 frame in ``buf`` (headers only; no CRC check)."""
    i, n = 0, len(buf)
    while i < n:
        b = buf[i]
        if b == 0xFD and n - i >= 10:
            length = buf[i + 1]
            end = i + 12 + length + (13 if buf[i + 2] & 1 else 0)
            if end > n:
                return
            yield int.from_bytes(buf[i + 7:i + 10], "little"), buf[i + 5], buf[i + 6], buf[i + 10:i + 10 + length]
            i = end
        elif b == 0xFE and n - i >= 6:
            length = buf[i + 1]
            end = i + 8 + length
            if end > n:
                return
            yield buf[i + 5], buf[i + 3], buf[i + 4], buf[i + 6:i + 6 + length]
            i = end
        else:
            i += 1


def _split(buf: bytes) -> Iterator[tuple[bytes, int | None]]:
    """``buf`` as (frame bytes, msgid) pieces; bytes that are no complete frame come through with msgid None."""
    i, n = 0, len(buf)
    while i < n:
        b = buf[i]
        end, msgid = n, None
        if b == 0xFD and n - i >= 10:
            e = i + 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)
            if e <= n:
                end, msgid = e, int.from_bytes(buf[i + 7:i + 10], "little")
        elif b == 0xFE and n - i >= 6:
            e = i + 8 + buf[i + 1]
            if e <= n:
                end, msgid = e, buf[i + 5]
        yield buf[i:end], msgid
        i = end


def _forward_mavsdk_log(level: Any, message: str, _file: str | None, _line: int) -> bool:
    """MAVSDK's log lines go to stderr (stdout carries the process's stats line); debug lines are dropped."""
    if int(level) >= 1:
        print(f"[mavsdk {getattr(level, 'name', level)}] {message}", file=sys.stderr, flush=True)
    return True

