"""The agent's MAVLink link to its autopilot (PX4 offboard), sans-IO.

:class:`AgentLink` is the companion computer's side: it owns no socket and no clock. The caller
feeds every received datagram to :meth:`AgentLink.receive`, calls :meth:`AgentLink.tick` from the
control loop (so heartbeats stop when the loop stops, as the heartbeat protocol asks), and sends
what :meth:`AgentLink.outbox` returns.

State machine (:class:`LinkState`), driven by ``tick``:

``WAIT_HEARTBEAT`` → ``CONFIGURE`` (SET_MESSAGE_INTERVAL for each telemetry stream, one command at
a time, ACK-checked with retries; a refusal is recorded, not fatal) → ``PRESTREAM`` (waits until
the caller's SET_ATTITUDE_TARGET stream has run for ``prestream_s`` with no gap above 0.5 s) →
``SET_MODE`` (DO_SET_MODE OFFBOARD, retried until ACCEPTED *and* a heartbeat shows OFFBOARD) →
``ARM`` (ARM_DISARM, same) → ``OFFBOARD_ACTIVE``. If the autopilot later leaves OFFBOARD, disarms
or falls silent, the link goes to ``LOST`` and stays there until :meth:`AgentLink.engage` is called
again (it never re-enters OFFBOARD on its own). Retries exhausted → ``FAILED``.

Setpoints (:meth:`AgentLink.send_attitude_target`): the quaternion must be finite; a norm within
``quat_reject_tol`` of 1 is normalised, a worse one is refused; thrust must be finite and is
clamped to [0, 1]; type_mask ignores roll/pitch rates (and yaw rate unless one is given) and never
sets THROTTLE_IGNORE (64), which would leave PX4's thrust at zero. Refused setpoints are counted
and nothing is sent.

Telemetry lands in a :class:`Telemetry` snapshot (:meth:`AgentLink.telemetry`): attitude, rates,
local position/velocity, armed, custom mode / offboard flag, heartbeat age, link health, TIMESYNC
offset and round trip, codec error counts.

Tap: an optional ``tap(direction, frame, now_ns)`` (:data:`Tap`) sees every frame the link puts on the
wire (``"tx"``) and every frame it decoded from a received datagram (``"rx"``, before handling), as the
frame's bytes — for a recorder, which decodes them when it writes them
(:func:`qmhil.recording.mavlink.frame_fields`). A tap that raises is the caller's bug and propagates.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qmhil._fastnew import fast_constructor
from qmhil.link.codec import (
    CodecStats,
    MavCodec,
    SigningConfig,
    decode_param_value,
    encode_param_value,
    mavlink,
)
from qmhil.link.px4_modes import Px4AutoSubMode, Px4MainMode, describe_custom_mode, main_mode_of
from qmhil.rotations import vec_norm

__all__ = [
    "DEFAULT_TELEMETRY_HZ",
    "AgentLink",
    "AgentLinkConfig",
    "CommandResult",
    "LinkState",
    "ParamValue",
    "Tap",
    "Telemetry",
]

Vec = NDArray[np.float64]
M = mavlink
_NS = 1_000_000_000
_SP_MAX_GAP_NS = 500_000_000
_OFFBOARD = int(Px4MainMode.OFFBOARD)
_ID_ATTITUDE_QUATERNION = M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
_ID_LOCAL_POSITION_NED = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_MASK_ATTITUDE_YAW_RATE_THRUST = (
    M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
)
"""SET_ATTITUDE_TARGET type_mask with a yaw rate: roll/pitch rates ignored, never THROTTLE_IGNORE."""
_MASK_ATTITUDE_THRUST = _MASK_ATTITUDE_YAW_RATE_THRUST | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE

Tap = Callable[[str, bytes, int], None]
"""``tap(direction, frame, now_ns)``: direction ``"tx"`` or ``"rx"``, the frame's bytes, the link's time."""

DEFAULT_TELEMETRY_HZ: Mapping[int, float] = {
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 100.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
}


class LinkState(Enum):
    WAIT_HEARTBEAT = "wait_heartbeat"
    CONFIGURE = "configure"
    IDLE = "idle"
    """Configured, not engaged: telemetry only."""
    PRESTREAM = "prestream"
    SET_MODE = "set_mode"
    ARM = "arm"
    OFFBOARD_ACTIVE = "offboard_active"
    LOST = "lost"
    FAILED = "failed"


@dataclass(frozen=True)
class AgentLinkConfig:
    sysid: int
    """The agent's system id: the vehicle's (same system as its autopilot)."""
    target_sysid: int
    compid: int = M.MAV_COMP_ID_ONBOARD_COMPUTER
    target_compid: int = M.MAV_COMP_ID_AUTOPILOT1
    heartbeat_period_s: float = 1.0
    heartbeat_timeout_s: float = 3.5
    """Autopilot counted lost after this long without a heartbeat (≈ 3–4 missed at 1 Hz)."""
    timesync_period_s: float = 1.0
    """0 disables TIMESYNC requests (requests from the autopilot are always answered)."""
    telemetry_hz: Mapping[int, float] = field(default_factory=lambda: dict(DEFAULT_TELEMETRY_HZ))
    prestream_s: float = 1.2
    """Setpoint stream age before DO_SET_MODE (PX4 needs > 1 s)."""
    command_timeout_s: float = 0.5
    command_retries: int = 5
    mode_confirm_timeout_s: float = 2.5
    """After an ACCEPTED mode/arm ACK, how long to wait for a heartbeat showing it."""
    quat_reject_tol: float = 0.05
    """|‖q‖ − 1| above this refuses the setpoint; below it q is normalised."""
    auto_engage: bool = True
    """Run PRESTREAM → OFFBOARD → ARM on its own once configured; otherwise wait for engage()."""
    signing: SigningConfig | None = None

    def __post_init__(self) -> None:
        if (self.sysid, self.compid) == (self.target_sysid, self.target_compid):
            raise ValueError("the agent must not reuse the autopilot's sysid/compid (PX4 ignores such commands)")
        if not (1 <= self.sysid <= 255 and 1 <= self.target_sysid <= 255):
            raise ValueError("MAVLink system ids are 1..255")


@dataclass(frozen=True)
class CommandResult:
    t_ns: int
    command: int
    result: int | None
    """MAV_RESULT, or None if the command timed out after all retries."""
    attempts: int
    tag: str


@dataclass(frozen=True)
class ParamValue:
    name: str
    value: float | int
    param_type: int
    index: int
    count: int
    t_ns: int


@dataclass(frozen=True)
class Telemetry:
    """Snapshot of what the agent knows about its autopilot. Times are the agent's clock, ns."""

    t_ns: int
    state: LinkState
    link_healthy: bool
    heartbeat_ns: int | None
    autopilot: int | None
    base_mode: int
    custom_mode: int
    system_status: int
    armed: bool
    offboard: bool
    mode: str
    landed_state: int
    q_WB: Vec
    omega_B: Vec
    attitude_ns: int | None
    p_WB: Vec
    v_WB: Vec
    position_ns: int | None
    thrust_target_norm: float | None
    timesync_offset_ns: int | None
    """Autopilot clock minus agent clock, from TIMESYNC."""
    timesync_rtt_ns: int | None
    bad_packets: int
    packets_ok: int
    setpoints_sent: int
    setpoints_refused: int
    last_error: str | None


_new_telemetry = fast_constructor(Telemetry)
"""Telemetry's constructor (keywords or positions), built per snapshot at the agent rate."""


@dataclass
class _Command:
    tag: str
    command: int
    params: tuple[float, float, float, float, float, float, float]
    attempts: int = 0
    deadline_ns: int = 0
    in_flight: bool = False


class AgentLink:
    """Companion-computer MAVLink endpoint for one autopilot (see module docstring)."""

    def __init__(self, config: AgentLinkConfig, *, tap: Tap | None = None) -> None:
        self.config = config
        self.tap = tap
        self.codec = MavCodec(config.sysid, config.compid, signing=config.signing, lean=True)
        self.state = LinkState.WAIT_HEARTBEAT
        self.engaged = config.auto_engage
        self.last_error: str | None = None
        self.command_results: list[CommandResult] = []
        self.interval_results: dict[int, int | None] = {}
        self.params: dict[str, ParamValue] = {}
        self.statustexts: deque[tuple[int, int, str]] = deque(maxlen=50)
        self._out: list[bytes] = []
        self._t0_ns: int | None = None
        self._next_heartbeat_ns = 0
        self._next_timesync_ns = 0
        self._pending_timesync: dict[int, int] = {}
        self._cmds: deque[_Command] = deque()
        self._state_deadline_ns: int | None = None
        self._state_attempts = 0
        # telemetry
        self._hb_ns: int | None = None
        self._autopilot: int | None = None
        self._base_mode = 0
        self._custom_mode = 0
        self._system_status = 0
        self._landed_state = 0
        self._q = np.array([1.0, 0.0, 0.0, 0.0])
        self._omega = np.zeros(3)
        self._att_ns: int | None = None
        self._p = np.zeros(3)
        self._v = np.zeros(3)
        self._pos_ns: int | None = None
        self._thrust_target: float | None = None
        self._ts_offset: int | None = None
        self._ts_rtt: int | None = None
        self._mode_cache: tuple[int, str] | None = None
        # setpoint stream
        self._sp_last_ns: int | None = None
        self._sp_start_ns: int | None = None
        self.setpoints_sent = 0
        self.setpoints_refused = 0
        self.refusals: dict[str, int] = {}

    # ------------------------------------------------------------------ public API
    @property
    def codec_stats(self) -> CodecStats:
        return self.codec.stats

    @property
    def armed(self) -> bool:
        return bool(self._base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def offboard(self) -> bool:
        return self._hb_ns is not None and main_mode_of(self._custom_mode) == _OFFBOARD

    def link_healthy(self, now_ns: int) -> bool:
        return self._hb_ns is not None and now_ns - self._hb_ns <= self.config.heartbeat_timeout_s * _NS

    def outbox(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    def engage(self, now_ns: int) -> None:
        """(Re)start the offboard sequence from PRESTREAM (e.g. after LOST, or with auto_engage off)."""
        self.engaged = True
        if self.state in (LinkState.IDLE, LinkState.LOST, LinkState.FAILED):
            self._goto(LinkState.PRESTREAM if self.link_healthy(now_ns) else LinkState.WAIT_HEARTBEAT, now_ns)

    def disengage(self, now_ns: int) -> None:
        """Stop driving the state machine (setpoints the caller still sends are still sent)."""
        self.engaged = False
        if self.state not in (LinkState.WAIT_HEARTBEAT, LinkState.CONFIGURE):
            self._goto(LinkState.IDLE, now_ns)

    def telemetry(self, now_ns: int) -> Telemetry:
        stats = self.codec.stats
        hb_ns = self._hb_ns
        return _new_telemetry(
            t_ns=now_ns,
            state=self.state,
            link_healthy=self.link_healthy(now_ns),
            heartbeat_ns=hb_ns,
            autopilot=self._autopilot,
            base_mode=self._base_mode,
            custom_mode=self._custom_mode,
            system_status=self._system_status,
            armed=self.armed,
            offboard=self.offboard,
            mode=self._mode_text() if hb_ns is not None else "UNKNOWN",
            landed_state=self._landed_state,
            q_WB=self._q.copy(),
            omega_B=self._omega.copy(),
            attitude_ns=self._att_ns,
            p_WB=self._p.copy(),
            v_WB=self._v.copy(),
            position_ns=self._pos_ns,
            thrust_target_norm=self._thrust_target,
            timesync_offset_ns=self._ts_offset,
            timesync_rtt_ns=self._ts_rtt,
            bad_packets=stats.bad_total,
            packets_ok=stats.frames_ok,
            setpoints_sent=self.setpoints_sent,
            setpoints_refused=self.setpoints_refused,
            last_error=self.last_error,
        )

    def send_attitude_target(
        self,
        now_ns: int,
        q_W_B_desired: ArrayLike,
        thrust_norm: float,
        yaw_rate: float | None = None,
    ) -> bool:
        """Queue SET_ATTITUDE_TARGET (attitude q body→NED, collective thrust 0..1, optional yaw rate rad/s).

        Returns False, sending nothing, for a non-finite or clearly non-unit quaternion, a
        non-finite thrust or a non-finite yaw rate.
        """
        try:
            q = np.asarray(q_W_B_desired, dtype=float).reshape(4)
        except (ValueError, TypeError):
            return self._refuse("bad_shape")
        q_l = q.tolist()
        if not all(map(math.isfinite, q_l)):
            return self._refuse("nonfinite_quaternion")
        n = vec_norm(q)
        if abs(n - 1.0) > self.config.quat_reject_tol:
            return self._refuse("nonunit_quaternion")
        if not math.isfinite(thrust_norm):
            return self._refuse("nonfinite_thrust")
        if yaw_rate is None:
            mask, yaw = _MASK_ATTITUDE_THRUST, 0.0
        elif math.isfinite(yaw_rate):
            mask, yaw = _MASK_ATTITUDE_YAW_RATE_THRUST, float(yaw_rate)
        else:
            return self._refuse("nonfinite_yaw_rate")
        thrust = float(thrust_norm)
        thrust = 0.0 if thrust < 0.0 else 1.0 if thrust > 1.0 else thrust
        config = self.config
        self._emit_fields(
            M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
            now_ns,
            self._boot_ms(now_ns),
            config.target_sysid,
            config.target_compid,
            mask,
            [x / n for x in q_l],
            0.0,
            0.0,
            yaw,
            thrust,
        )
        self._note_setpoint(now_ns)
        return True

    def send_rate_target(self, now_ns: int, rates_B: ArrayLike, thrust_norm: float) -> bool:
        """Queue a body-rate SET_ATTITUDE_TARGET (rad/s, FRD; attitude ignored)."""
        r = np.asarray(rates_B, dtype=float).reshape(3)
        if not np.all(np.isfinite(r)):
            return self._refuse("nonfinite_rate")
        if not math.isfinite(thrust_norm):
            return self._refuse("nonfinite_thrust")
        thrust = min(max(float(thrust_norm), 0.0), 1.0)
        self._emit_fields(
            M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
            now_ns,
            self._boot_ms(now_ns),
            self.config.target_sysid,
            self.config.target_compid,
            M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
            [1.0, 0.0, 0.0, 0.0],
            float(r[0]),
            float(r[1]),
            float(r[2]),
            thrust,
        )
        self._note_setpoint(now_ns)
        return True

    def command(self, now_ns: int, command: int, *params: float, tag: str = "user") -> None:
        """Queue a COMMAND_LONG for the autopilot (ACK-checked, retried); see ``command_results``."""
        p = (list(params) + [0.0] * 7)[:7]
        self._cmds.append(_Command(tag, int(command), tuple(float(x) for x in p)))  # type: ignore[arg-type]
        self._pump_commands(now_ns)

    def request_hold(self, now_ns: int) -> None:
        self.command(
            now_ns, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Px4MainMode.AUTO,
            Px4AutoSubMode.LOITER, tag="hold",
        )  # fmt: skip

    def request_land(self, now_ns: int) -> None:
        self.command(
            now_ns, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Px4MainMode.AUTO,
            Px4AutoSubMode.LAND, tag="land",
        )  # fmt: skip

    def disarm(self, now_ns: int, force: bool = False) -> None:
        self.command(now_ns, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0 if force else 0.0, tag="disarm")

    def request_param(self, now_ns: int, name: str) -> None:
        self._emit_fields(
            M.MAVLINK_MSG_ID_PARAM_REQUEST_READ, now_ns, self.config.target_sysid, self.config.target_compid,
            name.encode(), -1,
        )  # fmt: skip

    def request_all_params(self, now_ns: int) -> None:
        self._emit_fields(
            M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, now_ns, self.config.target_sysid, self.config.target_compid
        )

    def set_param(self, now_ns: int, name: str, value: float | int, param_type: int) -> None:
        """PARAM_SET (INT32 values byte-wise encoded, as PX4 expects); the echo lands in ``params``."""
        wire = encode_param_value(value, param_type)
        self._emit_fields(
            M.MAVLINK_MSG_ID_PARAM_SET, now_ns, self.config.target_sysid, self.config.target_compid, name.encode(),
            wire, param_type,
        )  # fmt: skip

    def receive(self, datagram: bytes, now_ns: int) -> None:
        """Handle one received datagram (never raises on bad bytes)."""
        tap, now = self.tap, int(now_ns)
        for msg in self.codec.decode_datagram(datagram):
            if tap is not None:
                tap("rx", bytes(msg.get_msgbuf()), now)
            try:
                self._handle(msg, now)
            except (ValueError, TypeError, OverflowError, IndexError) as err:
                self.last_error = f"{msg.get_type()}: {err}"

    def tick(self, now_ns: int) -> None:
        """Heartbeat, TIMESYNC, command retries and the state machine. Call from the control loop."""
        now_ns = int(now_ns)
        if self._t0_ns is None:
            self._t0_ns = now_ns
        if now_ns >= self._next_heartbeat_ns:
            self._emit_fields(
                M.MAVLINK_MSG_ID_HEARTBEAT, now_ns, M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                M.MAV_STATE_ACTIVE, 3,
            )  # fmt: skip
            self._next_heartbeat_ns = now_ns + int(self.config.heartbeat_period_s * _NS)
        if self.config.timesync_period_s > 0 and now_ns >= self._next_timesync_ns and self._hb_ns is not None:
            self._emit_fields(M.MAVLINK_MSG_ID_TIMESYNC, now_ns, 0, now_ns)
            self._pending_timesync[now_ns] = now_ns
            while len(self._pending_timesync) > 8:
                self._pending_timesync.pop(next(iter(self._pending_timesync)))
            self._next_timesync_ns = now_ns + int(self.config.timesync_period_s * _NS)
        self._pump_commands(now_ns)
        self._step_state(now_ns)

    # ------------------------------------------------------------------ state machine
    def _goto(self, state: LinkState, now_ns: int, error: str | None = None) -> None:
        self.state = state
        self._state_deadline_ns = None
        self._state_attempts = 0
        if error is not None:
            self.last_error = error
        if state == LinkState.CONFIGURE:
            self._cmds = deque(c for c in self._cmds if not c.tag.startswith("interval:"))
            for mid, hz in self.config.telemetry_hz.items():
                interval = -1.0 if hz <= 0 else 1e6 / hz
                self._cmds.append(
                    _Command(f"interval:{mid}", M.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), interval, 0, 0, 0, 0, 0))
                )

    def _step_state(self, now_ns: int) -> None:
        s = self.state
        healthy = self.link_healthy(now_ns)
        if s == LinkState.OFFBOARD_ACTIVE and healthy:  # the steady state first
            if not self.offboard:
                self._goto(LinkState.LOST, now_ns, f"autopilot left OFFBOARD ({self._mode()})")
            elif not self.armed:
                self._goto(LinkState.LOST, now_ns, "autopilot disarmed")
            return
        if s == LinkState.WAIT_HEARTBEAT:
            if healthy:
                self._goto(LinkState.CONFIGURE, now_ns)
            return
        if not healthy and s not in (LinkState.LOST, LinkState.FAILED):
            if s == LinkState.OFFBOARD_ACTIVE:
                self._goto(LinkState.LOST, now_ns, "autopilot heartbeat lost")
            else:
                self._goto(LinkState.WAIT_HEARTBEAT, now_ns, "autopilot heartbeat lost")
            return
        if s == LinkState.CONFIGURE:
            if not any(c.tag.startswith("interval:") for c in self._cmds):
                self._goto(LinkState.PRESTREAM if self.engaged else LinkState.IDLE, now_ns)
        elif s == LinkState.PRESTREAM:
            if self._stream_age_ns(now_ns) >= self.config.prestream_s * _NS:
                if self.offboard:
                    self._goto(LinkState.ARM, now_ns)
                else:
                    self._goto(LinkState.SET_MODE, now_ns)
        elif s == LinkState.SET_MODE:
            if self.offboard:
                self._goto(LinkState.ARM, now_ns)
            elif self._stream_age_ns(now_ns) < self.config.prestream_s * _NS:
                self._goto(LinkState.PRESTREAM, now_ns, "setpoint stream interrupted before OFFBOARD")
            else:
                params = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Px4MainMode.OFFBOARD, 0, 0, 0, 0, 0)
                self._drive_command(now_ns, "set_mode", M.MAV_CMD_DO_SET_MODE, params)
        elif s == LinkState.ARM:
            if not self.offboard:
                self._goto(LinkState.LOST, now_ns, f"autopilot left OFFBOARD before arming ({self._mode()})")
            elif self.armed:
                self._goto(LinkState.OFFBOARD_ACTIVE, now_ns)
            else:
                self._drive_command(now_ns, "arm", M.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0))

    def _drive_command(self, now_ns: int, tag: str, command: int, params: tuple[float, ...]) -> None:
        """Send ``command`` until a heartbeat confirms its effect; give up after the retries."""
        if any(c.tag == tag for c in self._cmds):
            return  # in flight
        if self._state_deadline_ns is not None and now_ns < self._state_deadline_ns:
            return  # accepted or refused recently: wait for confirmation / backoff
        if self._state_attempts > self.config.command_retries:
            self._goto(LinkState.FAILED, now_ns, f"{tag}: not confirmed after {self._state_attempts} attempts")
            return
        self._state_attempts += 1
        self._cmds.append(_Command(tag, command, tuple(float(x) for x in params)))  # type: ignore[arg-type]
        self._pump_commands(now_ns)

    def _on_command_done(self, cmd: _Command, result: int | None, now_ns: int) -> None:
        self.command_results.append(CommandResult(now_ns, cmd.command, result, cmd.attempts, cmd.tag))
        if cmd.tag.startswith("interval:"):
            self.interval_results[int(cmd.tag.split(":")[1])] = result
            if result != M.MAV_RESULT_ACCEPTED:
                self.last_error = f"SET_MESSAGE_INTERVAL {cmd.tag.split(':')[1]}: result {result}"
            return
        if cmd.tag in ("set_mode", "arm"):
            if result == M.MAV_RESULT_ACCEPTED:
                self._state_deadline_ns = now_ns + int(self.config.mode_confirm_timeout_s * _NS)
            else:
                self.last_error = f"{cmd.tag}: result {result}"
                self._state_deadline_ns = now_ns + int(self.config.command_timeout_s * _NS)

    # ------------------------------------------------------------------ commands
    def _pump_commands(self, now_ns: int) -> None:
        if not self._cmds:
            return
        head = self._cmds[0]
        if head.in_flight and now_ns < head.deadline_ns:
            return
        if head.in_flight and head.attempts > self.config.command_retries:
            self._cmds.popleft()
            self._on_command_done(head, None, now_ns)
            self._pump_commands(now_ns)
            return
        fields = (self.config.target_sysid, self.config.target_compid, head.command, min(head.attempts, 255),
                  *head.params)
        head.attempts += 1
        head.in_flight = True
        head.deadline_ns = now_ns + int(self.config.command_timeout_s * _NS)
        self._emit_fields(M.MAVLINK_MSG_ID_COMMAND_LONG, now_ns, *fields)

    def _on_ack(self, msg: Any, now_ns: int) -> None:
        if not self._cmds:
            return
        head = self._cmds[0]
        if not head.in_flight or int(msg.command) != head.command:
            return
        if msg.target_system not in (0, self.config.sysid) or msg.target_component not in (0, self.config.compid):
            return
        result = int(msg.result)
        if result == M.MAV_RESULT_IN_PROGRESS:
            head.deadline_ns = now_ns + int(self.config.command_timeout_s * _NS)
            return
        self._cmds.popleft()
        self._on_command_done(head, result, now_ns)
        self._pump_commands(now_ns)

    # ------------------------------------------------------------------ receiving
    def _handle(self, msg: Any, now_ns: int) -> None:
        """Only the autopilot's own messages count (target system *and* component); the streams first."""
        if msg.get_srcSystem() != self.config.target_sysid or msg.get_srcComponent() != self.config.target_compid:
            return
        mid = msg.get_msgId()
        if mid == _ID_ATTITUDE_QUATERNION:
            q_l = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
            w_l = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
            if all(map(math.isfinite, q_l)) and all(map(math.isfinite, w_l)):
                q = np.array(q_l)
                n = vec_norm(q)
                if abs(n - 1.0) < 0.01:
                    q /= n
                    self._q, self._omega, self._att_ns = q, np.array(w_l), now_ns
        elif mid == _ID_LOCAL_POSITION_NED:
            p = (float(msg.x), float(msg.y), float(msg.z))
            v = (float(msg.vx), float(msg.vy), float(msg.vz))
            if all(map(math.isfinite, p)) and all(map(math.isfinite, v)):
                self._p, self._v, self._pos_ns = np.array(p), np.array(v), now_ns
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            self._thrust_target = float(msg.thrust) if math.isfinite(msg.thrust) else None
        elif mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.type != M.MAV_TYPE_GCS and msg.autopilot != M.MAV_AUTOPILOT_INVALID:
                self._hb_ns = now_ns
                self._autopilot = int(msg.autopilot)
                self._base_mode = int(msg.base_mode)
                self._custom_mode = int(msg.custom_mode)
                self._system_status = int(msg.system_status)
        elif mid == M.MAVLINK_MSG_ID_COMMAND_ACK:
            self._on_ack(msg, now_ns)
        elif mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self._landed_state = int(msg.landed_state)
        elif mid == M.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                self._emit_fields(M.MAVLINK_MSG_ID_TIMESYNC, now_ns, now_ns, msg.ts1)
            elif msg.ts1 in self._pending_timesync:
                sent = self._pending_timesync.pop(msg.ts1)
                self._ts_rtt = now_ns - sent
                self._ts_offset = int(msg.tc1) - (sent + now_ns) // 2
        elif mid == M.MAVLINK_MSG_ID_PARAM_VALUE:
            name = msg.param_id.split("\x00", 1)[0] if isinstance(msg.param_id, str) else msg.param_id.decode()
            value = decode_param_value(msg.param_value, int(msg.param_type))
            self.params[name] = ParamValue(
                name, value, int(msg.param_type), int(msg.param_index), int(msg.param_count), now_ns
            )
        elif mid == M.MAVLINK_MSG_ID_STATUSTEXT:
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.statustexts.append((now_ns, int(msg.severity), text.rstrip("\x00")))

    # ------------------------------------------------------------------ helpers
    def _emit_fields(self, msgid: int, now_ns: int, *fields: Any) -> None:
        """Queue the frame of ``mav.<name>_encode(*fields)`` (:meth:`MavCodec.pack`) and show it to the tap."""
        frame = self.codec.pack(msgid, now_ns, *fields)
        self._out.append(frame)
        if self.tap is not None:
            self.tap("tx", frame, now_ns)

    def _boot_ms(self, now_ns: int) -> int:
        t0 = self._t0_ns if self._t0_ns is not None else now_ns
        return max(0, (now_ns - t0) // 1_000_000) & 0xFFFFFFFF

    def _refuse(self, reason: str) -> bool:
        self.setpoints_refused += 1
        self.refusals[reason] = self.refusals.get(reason, 0) + 1
        self.last_error = f"setpoint refused: {reason}"
        return False

    def _note_setpoint(self, now_ns: int) -> None:
        self.setpoints_sent += 1
        if self._sp_last_ns is None or now_ns - self._sp_last_ns > _SP_MAX_GAP_NS:
            self._sp_start_ns = now_ns
        self._sp_last_ns = now_ns

    def _stream_age_ns(self, now_ns: int) -> int:
        if self._sp_last_ns is None or self._sp_start_ns is None or now_ns - self._sp_last_ns > _SP_MAX_GAP_NS:
            return 0
        return self._sp_last_ns - self._sp_start_ns

    def _mode(self) -> str:
        return describe_custom_mode(self._custom_mode)

    def _mode_text(self) -> str:
        """:meth:`_mode`, remembered for the last custom_mode (telemetry asks at every agent tick)."""
        cached = self._mode_cache
        if cached is None or cached[0] != self._custom_mode:
            cached = self._mode_cache = (self._custom_mode, describe_custom_mode(self._custom_mode))
        return cached[1]
