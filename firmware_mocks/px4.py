"""A PX4-personality mock autopilot, sans-IO.

The mock speaks PX4's MAVLink dialect on its GCS/API links and PX4 SITL's simulator protocol on its
plant link, and flies the vehicle with the pure core of :mod:`firmware_mocks.core`. It owns no
socket and no clock: the caller feeds datagrams and the time, and collects what it must send.

MAVLink links (``receive`` / ``outbox``), each with its own message intervals and codec:

* HEARTBEAT 1 Hz: MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base_mode with CUSTOM_MODE_ENABLED (and
  SAFETY_ARMED when armed), custom_mode in PX4's layout (OFFBOARD = 6 << 16).
* COMMAND_LONG / COMMAND_INT: ARM_DISARM (400), DO_SET_MODE (176), SET_MESSAGE_INTERVAL (511),
  GET_MESSAGE_INTERVAL (510), REQUEST_MESSAGE (512), REQUEST_AUTOPILOT_CAPABILITIES (520), NAV_LAND,
  NAV_RETURN_TO_LAUNCH, DO_FLIGHTTERMINATION; anything else is ACKed UNSUPPORTED. Results follow
  PX4's Commander: a refused mode change or arming is TEMPORARILY_REJECTED, a one-shot message that
  cannot be sent is DENIED, an unknown stream in SET_MESSAGE_INTERVAL is FAILED, a command for
  another system/component is ACKed FAILED (PX4 ≤ 1.14; newer PX4 ignores it — see
  ``Px4MockConfig.ack_target_mismatch``). Commands from the mock's own sysid/compid are ignored.
  Like PX4, DO_SET_MODE with an unknown main mode is ACCEPTED and does nothing (check HEARTBEAT).
* Parameter protocol for the mock's own parameters (:data:`PX4_MOCK_PARAMS`), byte-wise INT32 encoding,
  PX4's type check on PARAM_SET (a REAL32 write to an INT32 parameter is refused with a STATUSTEXT).
* Offboard: every accepted SET_ATTITUDE_TARGET is proof of life; OFFBOARD can be entered (and armed
  in) only after more than 1 s of setpoints with no gap above 0.5 s (≥ 2 Hz) — PX4's documented
  rule; its code is laxer (``Px4MockConfig.offboard_min_stream_s = 0``). In OFFBOARD, a gap
  longer than COM_OF_LOSS_T triggers the COM_OBL_RC_ACT action (0–2: position/altitude/stabilised
  fallback, flown as hold; 3 Return, flown as land-in-place; 4 Land; 5 Hold; 6 Terminate; 7 Disarm).
  The fallback becomes the new mode: returning setpoints do not bring OFFBOARD back.
* SET_ATTITUDE_TARGET with PX4's type_mask semantics: bit 128 clear → attitude branch (q, yaw-rate
  feed-forward unless bit 4); bit 128 set with roll and pitch rates used → rate branch; otherwise the
  message is ignored. Bit 64 (throttle ignore) leaves the thrust at 0, as PX4 does; bit 32
  (thrust_body) reads the thrust_body extension, which this pymavlink dialect does not carry, so the
  thrust is 0 too. Setpoints are accepted from target 0 or the mock's own ids. Unlike the PX4
  version we read, the mock rejects NaN/Inf and non-unit (|‖q‖ − 1| > 1e-3) quaternions, non-finite
  rates and thrust: they are counted and never reach the core.
* TIMESYNC requests (tc1 = 0) are answered with tc1 = the mock's time in ns.
* Telemetry at per-link intervals (defaults in :data:`DEFAULT_STREAM_HZ`; SET_MESSAGE_INTERVAL:
  −1 disables, 0 restores the default): ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
  HIGHRES_IMU, SYS_STATUS, ATTITUDE_TARGET, EXTENDED_SYS_STATE, ALTITUDE, HEARTBEAT.
* MAVLink 2 signing when ``Px4MockConfig.signing`` holds a key, as PX4 with a key on its SD card: every
  outgoing frame is signed; incoming frames must verify (signature, then a timestamp newer than the
  stream's last, a new stream at most a minute old) except PX4's unsigned allow-list (HEARTBEAT,
  RADIO_STATUS, ADSB_VEHICLE, COLLISION); everything else is dropped and counted
  (``MockCounters.unsigned_rejected``, ``bad_signature``, ``replayed``, ``stale_timestamp``; a ``signing``
  event at the first drop of each kind and at every power of two). The stream table is shared by all
  links (a frame cannot be replayed on another one). A link named in ``unsigned_readonly_endpoints`` (the
  GCS link by default) takes unsigned *read-only* traffic too — requests, parameter reads, message
  intervals — but arming, disarming, mode changes, parameter writes, setpoints and SETUP_SIGNING need a
  signature there as well (qmhil's policy: PX4 itself enforces signing on every link).
  SETUP_SIGNING as PX4 accepts it (docs ``mavlink/message_signing.md``): on any link, only if broadcast
  or addressed to the mock, never while armed; with no key yet, the first one (unsigned) provisions the
  key; with a key, it must be signed with it (the codec drops it otherwise) and it changes the key, or
  disables signing with an all-zero key and timestamp. The new key is the mock's in memory (PX4 writes
  it to its SD card; the caller owns persistence). No ACK (the message has none).

Plant link: either call :meth:`Px4Mock.tick` with a vehicle state (in-process runner) or feed the
simulator's bytes to :meth:`Px4Mock.receive_sim` (HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION; a TCP
byte stream). In lockstep every HIL_SENSOR advances the mock's clock to its ``time_usec``, runs it,
and queues exactly one HIL_ACTUATOR_CONTROLS (controls[0..3] = motor commands in 0..1, PX4 quad-X
order) on the ``"sim"`` endpoint. :meth:`actuator_controls` gives the same output as a value.

Time: ``now_ns`` is the mock's time since boot (the plant's clock in SITL). The control core runs at
``control_rate_hz`` (250 Hz) when armed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from firmware_mocks.core import _kernel as K
from firmware_mocks.core import quat
from firmware_mocks.core.attitude import AttitudeParams
from firmware_mocks.core.controller import ControllerParams
from firmware_mocks.core.hold import HoldParams, hold_setpoint
from firmware_mocks.core.mixer import Rotor, RotorGeometry, mix, thrust_newtons_to_norm
from firmware_mocks.px4_params import (
    INT32,
    REAL32,
    ParamSpec,
    ParamTable,
    decode_param_value,
    encode_param_value,
)
from qmhil._fastnew import fast_constructor
from qmhil.link.codec import (
    GCS_READONLY_COMMANDS,
    GCS_READONLY_MSGIDS,
    MavCodec,
    SigningConfig,
    Streams,
    complete_frames_prefix,
    mavlink,
)
from qmhil.link.px4_modes import Px4AutoSubMode, Px4MainMode, custom_mode

__all__ = [
    "DEFAULT_STREAM_HZ",
    "PX4_MOCK_PARAMS",
    "ActuatorControls",
    "MockCounters",
    "MockEvent",
    "NavState",
    "Px4Mock",
    "Px4MockConfig",
    "VehicleEstimate",
    "VehicleStateLike",
]

Vec = NDArray[np.float64]

_NS = 1_000_000_000
_G = 9.81
_ACCEL_MAX = 1e4
"""m/s²: a specific force beyond this (≈ 1000 g, far past any IMU's range) is not propagated by the position filter."""
_EARTH_R = 6_378_137.0
_SP_MAX_GAP_NS = 500_000_000  # ≥ 2 Hz proof of life
_FORCE_MAGIC = 21196
_ZEROS16 = (0.0,) * 16

M = mavlink


class NavState(Enum):
    """The mock's navigation state (PX4 nav_state subset)."""

    MANUAL = "MANUAL"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    STAB = "STABILIZED"
    ACRO = "ACRO"
    HOLD = "AUTO.LOITER"
    TAKEOFF = "AUTO.TAKEOFF"
    LAND = "AUTO.LAND"
    RTL = "AUTO.RTL"
    OFFBOARD = "OFFBOARD"
    TERMINATION = "TERMINATION"


_CUSTOM_MODE = {
    NavState.MANUAL: custom_mode(Px4MainMode.MANUAL),
    NavState.ALTCTL: custom_mode(Px4MainMode.ALTCTL),
    NavState.POSCTL: custom_mode(Px4MainMode.POSCTL),
    NavState.STAB: custom_mode(Px4MainMode.STABILIZED),
    NavState.ACRO: custom_mode(Px4MainMode.ACRO),
    NavState.HOLD: custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
    NavState.TAKEOFF: custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF),
    NavState.LAND: custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND),
    NavState.RTL: custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL),
    NavState.OFFBOARD: custom_mode(Px4MainMode.OFFBOARD),
    NavState.TERMINATION: custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
}


def _base_mode_flags(nav: NavState) -> int:
    """HEARTBEAT base_mode of ``nav`` while disarmed (armed adds MAV_MODE_FLAG_SAFETY_ARMED)."""
    flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if nav == NavState.MANUAL:
        flags |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif nav in (NavState.STAB, NavState.ALTCTL, NavState.ACRO):
        flags |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    elif nav == NavState.POSCTL:
        flags |= (
            M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            | M.MAV_MODE_FLAG_GUIDED_ENABLED
        )
    else:
        flags |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
    return flags


_BASE_MODE = {nav: _base_mode_flags(nav) for nav in NavState}
_LAND_LIKE = frozenset({NavState.LAND, NavState.RTL})
_MANUAL_ONLY = frozenset({NavState.MANUAL, NavState.STAB, NavState.ACRO})

DEFAULT_STREAM_HZ: Mapping[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
}
"""Default telemetry rates per message id (Hz) on every MAVLink link."""

_ONE_SHOT = frozenset(set(DEFAULT_STREAM_HZ) | {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, M.MAVLINK_MSG_ID_HOME_POSITION})

PX4_MOCK_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("MAV_SYS_ID", INT32, 1, "MAVLink system id (takes effect after reboot)"),
    ParamSpec("MAV_COMP_ID", INT32, 1, "MAVLink component id (takes effect after reboot)"),
    ParamSpec("MAV_FWDEXTSP", INT32, 1, "forward external setpoints"),
    ParamSpec("COM_OF_LOSS_T", REAL32, 1.0, "offboard loss timeout, s"),
    ParamSpec(
        "COM_OBL_RC_ACT", INT32, 0, "offboard loss action: 0 Pos 1 Alt 2 Stab 3 RTL 4 Land 5 Hold 6 Term 7 Disarm"
    ),
    ParamSpec("COM_DISARM_LAND", REAL32, 2.0, "auto-disarm after landing, s (≤ 0 off)"),
    ParamSpec("COM_DISARM_PRFLT", REAL32, 10.0, "auto-disarm if no takeoff after arming, s (≤ 0 off)"),
    ParamSpec("COM_RC_IN_MODE", INT32, 4, "4: no manual control"),
    ParamSpec("COM_DL_LOSS_T", REAL32, 10.0, "GCS link loss timeout, s"),
    ParamSpec("NAV_DLL_ACT", INT32, 0, "GCS link loss action: 0 off 1 Hold 2 RTL 3 Land 5 Term 6 Disarm"),
    ParamSpec("MPC_THR_HOVER", REAL32, 0.5, "hover collective thrust, normalised"),
    ParamSpec("MPC_LAND_SPEED", REAL32, 0.7, "landing descent speed, m/s"),
    ParamSpec("MC_AIRMODE", INT32, 0, "0: mixer never raises thrust; 1: it may, to keep roll/pitch"),
    ParamSpec("THR_MDL_FAC", REAL32, 0.0, "thrust curve quadratic fraction"),
    ParamSpec("MC_ROLL_P", REAL32, 6.5, "attitude P, 1/s"),
    ParamSpec("MC_PITCH_P", REAL32, 6.5, "attitude P, 1/s"),
    ParamSpec("MC_YAW_P", REAL32, 2.8, "attitude P, 1/s"),
    ParamSpec("MC_YAW_WEIGHT", REAL32, 0.4, "yaw weight of the tilt-prioritised law"),
    ParamSpec("MC_ROLLRATE_P", REAL32, 22.0, "rate P, inertia-normalised (1/s)"),
    ParamSpec("MC_ROLLRATE_I", REAL32, 15.0, "rate I, 1/s²"),
    ParamSpec("MC_ROLLRATE_D", REAL32, 0.15, "rate D, dimensionless"),
    ParamSpec("MC_PITCHRATE_P", REAL32, 22.0, "rate P, inertia-normalised (1/s)"),
    ParamSpec("MC_PITCHRATE_I", REAL32, 15.0, "rate I, 1/s²"),
    ParamSpec("MC_PITCHRATE_D", REAL32, 0.15, "rate D, dimensionless"),
    ParamSpec("MC_YAWRATE_P", REAL32, 12.0, "rate P, inertia-normalised (1/s)"),
    ParamSpec("MC_YAWRATE_I", REAL32, 5.0, "rate I, 1/s²"),
    ParamSpec("MC_YAWRATE_D", REAL32, 0.0, "rate D, dimensionless"),
    ParamSpec("MC_ROLLRATE_MAX", REAL32, 220.0, "deg/s"),
    ParamSpec("MC_PITCHRATE_MAX", REAL32, 220.0, "deg/s"),
    ParamSpec("MC_YAWRATE_MAX", REAL32, 200.0, "deg/s"),
)
"""The parameters the mock serves (defaults; some are overwritten from the config at start)."""


# ------------------------------------------------------------------------------------------ values
@dataclass(frozen=True)
class VehicleEstimate:
    """What the mock's (perfect) estimator knows. Same field names as the plant's sensor record."""

    t_ns: int
    q_WB: Vec
    """Attitude (w, x, y, z), body FRD → world NED."""
    omega_B: Vec
    """Body rates, rad/s."""
    p_WB: Vec
    """Position NED relative to home, m."""
    v_WB: Vec
    """Velocity NED, m/s."""
    accel_B: Vec = field(default_factory=lambda: np.array([0.0, 0.0, -_G]))
    """Specific force in body FRD, m/s² (at rest: (0, 0, −g))."""


class VehicleStateLike(Protocol):
    """Anything with the fields of :class:`VehicleEstimate` (e.g. the plant's ``VehicleSensors``)."""

    @property
    def t_ns(self) -> int: ...
    @property
    def q_WB(self) -> Any: ...
    @property
    def omega_B(self) -> Any: ...
    @property
    def p_WB(self) -> Any: ...
    @property
    def v_WB(self) -> Any: ...


@dataclass(frozen=True)
class ActuatorControls:
    """The mock's output to the plant (what HIL_ACTUATOR_CONTROLS carries)."""

    t_ns: int
    motor_commands_u: tuple[float, ...]
    """Per motor in [0, 1], PX4 order; zeros when disarmed or terminated."""
    armed: bool
    base_mode: int
    """MAV_MODE_FLAG bits (SAFETY_ARMED when armed)."""
    lockstep: bool = True

    def controls16(self) -> tuple[float, ...]:
        """HIL_ACTUATOR_CONTROLS' 16 controls: the motor commands, zero-padded or cut to 16."""
        u = self.motor_commands_u
        return u + _ZEROS16[len(u):] if len(u) < 16 else u[:16]


_new_estimate = fast_constructor(VehicleEstimate)
_new_actuators = fast_constructor(ActuatorControls)


@dataclass(frozen=True)
class MockEvent:
    """Something a recorder should keep: mode changes, arming, failsafes, rejections."""

    t_ns: int
    kind: str
    text: str


@dataclass
class MockCounters:
    setpoints_accepted: int = 0
    """SET_ATTITUDE_TARGET accepted as proof of life."""
    setpoints_used: int = 0
    """Accepted while in OFFBOARD (forwarded to the controller)."""
    setpoints_rejected: int = 0
    """Non-finite / non-unit: never forwarded."""
    setpoints_ignored: int = 0
    """Other targets, or a type_mask with no branch."""
    own_id_ignored: int = 0
    commands: int = 0
    commands_target_mismatch: int = 0
    failsafes: int = 0
    control_steps: int = 0
    control_overruns: int = 0
    sim_messages: int = 0
    sim_refused: int = 0
    """Simulator messages refused (a HIL_STATE_QUATERNION whose attitude is a zero quaternion): never estimated."""
    unsigned_rejected: int = 0
    """MAVLink frames dropped unsigned while signing is active (not allow-listed on their link)."""
    bad_signature: int = 0
    """Signed frames whose signature does not verify (wrong key, forged, altered)."""
    replayed: int = 0
    """Correctly signed frames not newer than their stream's last (replays, reordering)."""
    stale_timestamp: int = 0
    """Correctly signed frames opening a stream more than a minute behind the mock's timestamp."""
    setup_signing_accepted: int = 0
    setup_signing_rejected: int = 0
    """SETUP_SIGNING refused: armed, or a blank key while signing is off."""
    rejections: dict[str, int] = field(default_factory=dict)
    notes: dict[str, int] = field(default_factory=dict)
    """Accepted-but-noteworthy setpoints (e.g. thrust_body requested but not readable)."""

    def note(self, what: str) -> None:
        self.notes[what] = self.notes.get(what, 0) + 1

    def reject(self, reason: str) -> None:
        self.setpoints_rejected += 1
        self.rejections[reason] = self.rejections.get(reason, 0) + 1


@dataclass(frozen=True)
class Px4MockConfig:
    sysid: int = 1
    compid: int = 1
    controller: ControllerParams = field(default_factory=ControllerParams)
    control_rate_hz: float = 250.0
    mass_kg: float | None = None
    """If given, MPC_THR_HOVER defaults to the collective thrust that carries this weight."""
    params: Mapping[str, float | int] = field(default_factory=dict)
    """Overrides of parameter defaults (e.g. {"COM_OBL_RC_ACT": 5})."""
    signing: SigningConfig | None = None
    """The signing key, clock offset and allow-list of every link (None: no key, signing off until a
    SETUP_SIGNING provisions one). Each link signs with its own link id (its index in ``endpoints``)."""
    unsigned_readonly_endpoints: tuple[str, ...] = ("gcs",)
    """Links that also take unsigned read-only traffic (:data:`~qmhil.link.codec.GCS_READONLY_MSGIDS`,
    :data:`~qmhil.link.codec.GCS_READONLY_COMMANDS`); every other link has PX4's allow-list only."""
    endpoints: tuple[str, ...] = ("api",)
    """Names of the MAVLink links; each has its own message intervals. Unknown names are added on use."""
    sim_endpoint: str = "sim"
    ack_target_mismatch: bool = True
    offboard_min_stream_s: float = 1.0
    """Setpoint stream age needed to enter/arm in OFFBOARD (PX4 docs: "more than a second"). PX4's
    code (OffboardChecks) only asks for a setpoint within COM_OF_LOSS_T: 0 mimics that."""
    estimate_timeout_s: float = 0.5
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    flight_sw_version: int = 0x010F00FF
    """PX4 v1.15.0 release, encoded as PX4 does (major, minor, patch, type)."""
    uid: int = 0x514D_4849_4C00_0000
    hold: HoldParams = field(default_factory=HoldParams)
    nav_filter_tau_s: float = 0.1
    """Position/velocity estimator (PX4's EKF2 stand-in) on the simulator's HIL_STATE_QUATERNION: its
    position (1e-7 deg lat/lon ≈ 1.1 cm) and velocity (1 cm/s) are quantised, so the mock propagates its
    estimate with the specific force of HIL_SENSOR and the attitude, and pulls it toward the quantised
    fixes with this time constant (complementary filter). 0 = use the fixes as they are."""
    bench_rate_integrator: tuple[float, float, float] | None = None
    """Test bench only (PX4 has no such setting): the rate integrator (rad/s², body FRD) the flight core
    starts with at every arming, as if the vehicle had been flying trimmed. qmhil's runs (in process and
    SITL alike) start the team in a trimmed hover with its grasps preloaded; this is that hover's trim.
    None: arm with a zero integrator, as PX4 does."""


def _reset_core(mem: Vec, integrator: Any = None) -> None:
    """A fresh flight-core memory (in place), its rate integrator at ``integrator`` (rad/s², body FRD) if given."""
    mem[:] = 0.0
    if integrator is not None:
        mem[K.M_INT:K.M_INT + 3] = np.array(integrator, dtype=float).reshape(3)


# ------------------------------------------------------------------------------------------ setpoints
@dataclass(slots=True)
class _Setpoint:
    """An attitude or rate setpoint (never changed once made: not frozen only because a frozen dataclass
    costs a microsecond more to build, once per setpoint)."""

    t_ns: int
    type_mask: int
    thrust_norm: float
    q_sp: Vec | None = None
    rate_sp_B: Vec | None = None
    yaw_rate_ff: float = float("nan")


@dataclass
class _Link:
    codec: MavCodec
    intervals_us: dict[int, int]
    next_due_ns: dict[int, int]
    earliest_due_ns: int | None = None
    """The earliest of ``next_due_ns`` over the enabled streams after a pass; None: unknown (run a pass)."""


# ------------------------------------------------------------------------------------------ the mock
class Px4Mock:
    """PX4-like autopilot. Construct, then feed ``receive``/``receive_sim``/``tick``; drain ``outbox``."""

    def __init__(self, config: Px4MockConfig | None = None) -> None:
        self.config = config or Px4MockConfig()
        cfg = self.config
        trim = cfg.bench_rate_integrator
        if trim is not None and (len(trim) != 3 or not all(math.isfinite(x) for x in trim)):
            raise ValueError(f"bench_rate_integrator: three finite numbers expected, got {trim!r}")
        geom = cfg.controller.geometry
        defaults: dict[str, float | int] = {
            "MAV_SYS_ID": cfg.sysid,
            "MAV_COMP_ID": cfg.compid,
            "THR_MDL_FAC": geom.rotors[0].thrust_curve_quadratic_frac,
            "MC_AIRMODE": 1 if cfg.controller.allow_thrust_increase else 0,
            "MPC_THR_HOVER": cfg.hold.hover_thrust_norm,
        }
        att = cfg.controller.attitude
        for axis, pre in enumerate(("ROLL", "PITCH", "YAW")):
            defaults[f"MC_{pre}_P"] = att.k_att[axis]
            defaults[f"MC_{pre}RATE_P"] = att.rate_p[axis]
            defaults[f"MC_{pre}RATE_I"] = att.rate_i[axis]
            defaults[f"MC_{pre}RATE_D"] = att.rate_d[axis]
            defaults[f"MC_{pre}RATE_MAX"] = math.degrees(att.max_rate_rad_s[axis])
        defaults["MC_YAW_WEIGHT"] = att.yaw_weight
        if cfg.mass_kg is not None:
            defaults["MPC_THR_HOVER"] = thrust_newtons_to_norm(cfg.mass_kg * _G, geom)
        self.params = ParamTable(PX4_MOCK_PARAMS, {**defaults, **dict(cfg.params)})

        self.counters = MockCounters()
        self.events: list[MockEvent] = []
        self._out: list[tuple[str, bytes]] = []
        self._links: dict[str, _Link] = {}
        self._signing = cfg.signing
        """The active signing key and clock (None: off), as SETUP_SIGNING leaves it."""
        self._signing_streams: Streams = {}
        """The signing stream table shared by every link (PX4 shares it across its instances)."""
        self._signing_seen: dict[str, int] = {}
        for name in cfg.endpoints:
            self._link(name)
        self._sim_codec = MavCodec(cfg.sysid, cfg.compid, lean=True)
        self._sim_pending = b""
        self._home = (cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m, math.cos(math.radians(cfg.home_lat_deg)))
        """Home latitude (deg), longitude (deg), altitude (m) and the cosine of its latitude (the estimator's)."""

        self.nav_state = NavState.HOLD
        self.armed = False
        self.failsafe: str | None = None
        self._now_ns = 0
        self._estimate: VehicleEstimate | None = None
        self._nav: tuple[int, float, float, float, float, float, float] | None = None
        """(t_ns, p̂ north, east, down, v̂ north, east, down) of the position estimator."""
        self._ctrl_params = cfg.controller
        self._hold_params = cfg.hold
        K.load_kernels()
        self._mem = np.zeros(K.M_SIZE)
        """Flight-core memory (rate integrator, derivative filter, saturation flag; see firmware_mocks.core._kernel)."""
        self._apply_params()
        self._n_rotors = geom.n_rotors
        self._kout = np.zeros(K.out_size(geom.n_rotors))
        self._rate_sp: tuple[float, float, float] | None = None
        """Body-rate setpoint of the last control step (None: no control step since the core was reset)."""
        self._active_sp: _Setpoint | None = None
        self._next_control_ns: int | None = None
        self._period_ns = int(round(_NS / cfg.control_rate_hz))
        """Control period (ns) at ``control_rate_hz``."""
        self._actuators = ActuatorControls(0, (0.0,) * geom.n_rotors, False, self._base_mode())

        self._sp_last_ns: int | None = None
        self._sp_stream_start_ns: int | None = None
        self._offboard_sp: _Setpoint | None = None

        self._hold_z: float | None = 0.0
        self._hold_yaw = 0.0
        self._landed = True
        self._landed_since_ns: int | None = 0
        self._ground_contact_since_ns: int | None = None
        self._armed_at_ns = 0
        self._was_airborne = False
        self._gcs_heartbeat_ns: int | None = None

    # ------------------------------------------------------------------ public API
    @property
    def custom_mode(self) -> int:
        return _CUSTOM_MODE[self.nav_state]

    @property
    def landed(self) -> bool:
        return self._landed

    @property
    def estimate(self) -> VehicleEstimate | None:
        return self._estimate

    @property
    def codec_stats(self) -> dict[str, Any]:
        return {name: link.codec.stats for name, link in self._links.items()} | {"sim": self._sim_codec.stats}

    def message_interval_us(self, msgid: int, endpoint: str = "api") -> int:
        """Current interval of a stream on a link: µs, −1 disabled."""
        return self._link(endpoint).intervals_us.get(msgid, -1)

    def outbox(self) -> list[tuple[str, bytes]]:
        """Everything queued for sending since the last call, as (endpoint, datagram)."""
        out, self._out = self._out, []
        return out

    def drain_events(self) -> list[MockEvent]:
        ev, self.events = self.events, []
        return ev

    def actuator_controls(self) -> ActuatorControls:
        return self._actuators

    def preset_rate_integrator(self, integrator: Any) -> None:
        """Test-bench initial condition: restart the flight core with its rate integrator at ``integrator``
        (rad/s², body FRD), as if the vehicle had been flying trimmed; the rest of its memory is cleared.

        PX4 has no such command: the in-process runner uses it (while the plant is held still) so that a
        run can start from the trimmed hover of the scenario, like the grasp preload. Only while armed.
        """
        if not self.armed:
            raise RuntimeError("preset_rate_integrator: the mock is not armed")
        integ = np.asarray(integrator, dtype=float).reshape(3)
        if not np.all(np.isfinite(integ)):
            raise ValueError("preset_rate_integrator: non-finite integrator")
        _reset_core(self._mem, integ)

    def on_vehicle_state(self, state: VehicleStateLike) -> None:
        """Latest estimate from the plant (in-process path; HIL bytes go to ``receive_sim``)."""
        self._estimate = VehicleEstimate(
            t_ns=int(state.t_ns),
            q_WB=np.asarray(state.q_WB, dtype=float).copy(),
            omega_B=np.asarray(state.omega_B, dtype=float).copy(),
            p_WB=np.asarray(state.p_WB, dtype=float).copy(),
            v_WB=np.asarray(state.v_WB, dtype=float).copy(),
            accel_B=np.asarray(getattr(state, "accel_B", (0.0, 0.0, -_G)), dtype=float).copy(),
        )

    def receive(self, datagram: bytes, now_ns: int, endpoint: str = "api") -> None:
        """Handle one MAVLink datagram that arrived on ``endpoint`` at ``now_ns``."""
        self._now_ns = max(self._now_ns, int(now_ns))
        link = self._link(endpoint)
        codec = link.codec
        if codec.signing_enabled:
            st = codec.stats
            before = (st.unsigned_rejected, st.bad_signature, st.replayed, st.stale_timestamp)
            msgs = codec.decode_datagram(datagram, int(now_ns))
            after = (st.unsigned_rejected, st.bad_signature, st.replayed, st.stale_timestamp)
            if after != before:
                self._count_signing(endpoint, before, after, int(now_ns))
        else:
            msgs = codec.decode_datagram(datagram, int(now_ns))
        for msg in msgs:
            try:
                self._handle(msg, endpoint, int(now_ns))
            except (ValueError, TypeError, OverflowError, IndexError) as err:  # malformed field values
                self._event(now_ns, "error", f"{msg.get_type()}: {err}")

    @property
    def signing_active(self) -> bool:
        """A key is loaded: outgoing frames are signed, incoming ones must verify (the allow-lists aside)."""
        return self._signing is not None

    def tick(self, now_ns: int, vehicle_state: VehicleStateLike | None = None) -> None:
        """Advance the mock to ``now_ns``: failsafes, control steps at the control rate, telemetry."""
        now_ns = self._advance(int(now_ns), vehicle_state)
        self._emit_telemetry(now_ns)

    def _advance(self, now_ns: int, vehicle_state: VehicleStateLike | None = None) -> int:
        """:meth:`tick` without the telemetry: failsafes and the control steps due by ``now_ns``."""
        if vehicle_state is not None:
            self.on_vehicle_state(vehicle_state)
        self._now_ns = max(self._now_ns, now_ns)
        period = self._period_ns
        if self._next_control_ns is None:
            self._next_control_ns = now_ns
        if now_ns - self._next_control_ns > 50 * period:
            self.counters.control_overruns += 1
            self._next_control_ns = now_ns
        while self._next_control_ns <= now_ns:
            t = self._next_control_ns
            self._supervise(t)
            self._control_step(t, period / _NS)
            self._next_control_ns += period
        return now_ns

    def receive_sim(self, data: bytes, now_ns: int | None = None) -> None:
        """Bytes from the simulator (TCP stream). Lockstep: each HIL_SENSOR runs the mock once."""
        pending = self._sim_pending
        buf = pending + data if pending else (data if type(data) is bytes else bytes(data))
        cut = complete_frames_prefix(buf)
        self._sim_pending = buf[cut:]
        if len(self._sim_pending) > 4096:  # garbage that never completes
            self._sim_pending = b""
        for msg in self._sim_codec.decode_datagram(buf[:cut]) if cut else []:
            self.counters.sim_messages += 1
            self._handle_sim(msg, now_ns)

    # ------------------------------------------------------------------ links and sending
    def _link(self, name: str) -> _Link:
        link = self._links.get(name)
        if link is None:
            intervals = {mid: int(round(1e6 / hz)) for mid, hz in DEFAULT_STREAM_HZ.items()}
            codec = MavCodec(self.config.sysid, self.config.compid, signing=self._link_signing(name, len(self._links)),
                             lean=True, streams=self._signing_streams)
            link = _Link(codec, intervals, {})
            self._links[name] = link
        return link

    def _link_signing(self, name: str, link_id: int) -> SigningConfig | None:
        """The signing configuration of link ``name``: the active key, its own link id, its allow-list."""
        base = self._signing
        if base is None:
            return None
        if name in self.config.unsigned_readonly_endpoints:
            return replace(base, link_id=link_id & 0xFF, allow_unsigned_msgids=base.allow_unsigned_msgids
                           | GCS_READONLY_MSGIDS, allow_unsigned_commands=base.allow_unsigned_commands
                           | GCS_READONLY_COMMANDS)
        return replace(base, link_id=link_id & 0xFF)

    def _count_signing(self, endpoint: str, before: tuple[int, int, int, int], after: tuple[int, int, int, int],
                       now_ns: int) -> None:
        c = self.counters
        for name, b, a in zip(("unsigned_rejected", "bad_signature", "replayed", "stale_timestamp"), before, after,
                              strict=True):
            if a == b:
                continue
            total = getattr(c, name) + (a - b)
            setattr(c, name, total)
            key = f"{endpoint}:{name}"
            seen = self._signing_seen.get(key, 0)
            if total >= 2 * seen or seen == 0:  # the first one, then at every doubling: a flood stays quiet
                self._signing_seen[key] = max(total, 1)
                self._event(now_ns, "signing", f"{endpoint}: dropped {name.replace('_', ' ')} (total {total})")

    def _send(self, endpoint: str, msg: mavlink.MAVLink_message, now_ns: int) -> None:
        self._out.append((endpoint, self._link(endpoint).codec.encode(msg, now_ns)))

    def _broadcast(self, msg_factory: Any, now_ns: int) -> None:
        for name in self._links:
            self._send(name, msg_factory(self._links[name].codec.mav), now_ns)

    def _event(self, t_ns: int, kind: str, text: str) -> None:
        self.events.append(MockEvent(int(t_ns), kind, text))

    def _statustext(self, severity: int, text: str, now_ns: int) -> None:
        self._broadcast(lambda mav: mav.statustext_encode(severity, text.encode()[:50]), now_ns)

    # ------------------------------------------------------------------ MAVLink handling
    def _handle(self, msg: mavlink.MAVLink_message, endpoint: str, now_ns: int) -> None:
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src_sys == self.config.sysid and src_comp == self.config.compid:
            self.counters.own_id_ignored += 1
            return
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.type == M.MAV_TYPE_GCS:
                self._gcs_heartbeat_ns = now_ns
        elif mid in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            self._handle_command(msg, endpoint, now_ns)
        elif mid == M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            self._handle_attitude_target(msg, now_ns)
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._param_target_ok(msg):
                for pname in self.params:
                    self._send_param(endpoint, pname, now_ns)
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._param_target_ok(msg):
                name = _param_name(msg.param_id) if msg.param_index < 0 else self.params.name_at(msg.param_index)
                if name is not None and name in self.params:
                    self._send_param(endpoint, name, now_ns)
        elif mid == M.MAVLINK_MSG_ID_PARAM_SET:
            if self._param_target_ok(msg):
                self._handle_param_set(msg, now_ns)
        elif mid == M.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                self._send(endpoint, self._link(endpoint).codec.mav.timesync_encode(now_ns, msg.ts1), now_ns)
        elif mid == M.MAVLINK_MSG_ID_SETUP_SIGNING:
            self._handle_setup_signing(msg, endpoint, now_ns)

    def _handle_setup_signing(self, msg: Any, endpoint: str, now_ns: int) -> None:
        """SETUP_SIGNING as PX4 takes it (module docstring). The codec already dropped an unsigned one while a
        key is active: a message that gets here while signing is on was signed with the current key."""
        if msg.target_system not in (0, self.config.sysid) or msg.target_component not in (0, self.config.compid):
            return  # for someone else (PX4 never forwards SETUP_SIGNING)
        key = bytes(int(b) & 0xFF for b in msg.secret_key)
        initial = int(msg.initial_timestamp)
        blank = initial == 0 and not any(key)
        if self.armed:
            self.counters.setup_signing_rejected += 1
            self._event(now_ns, "signing", f"{endpoint}: SETUP_SIGNING rejected: armed")
            self._statustext(M.MAV_SEVERITY_WARNING, "SETUP_SIGNING rejected while armed", now_ns)
            return
        if blank:
            if self._signing is None:
                self.counters.setup_signing_rejected += 1  # PX4: blank key while off stays off
                self._event(now_ns, "signing", f"{endpoint}: SETUP_SIGNING with a blank key: signing stays off")
                return
            self._set_signing(None, None)
            self.counters.setup_signing_accepted += 1
            self._event(now_ns, "signing", f"{endpoint}: signing disabled by a signed SETUP_SIGNING")
            return
        template = self._signing if self._signing is not None else self.config.signing
        base = replace(template, secret_key=key) if template is not None else SigningConfig(key)
        self._set_signing(base, initial)
        self.counters.setup_signing_accepted += 1
        self._event(now_ns, "signing", f"{endpoint}: signing key set by SETUP_SIGNING (initial timestamp {initial})")

    def _set_signing(self, signing: SigningConfig | None, initial_timestamp_10us: int | None) -> None:
        self._signing = signing
        for i, (name, link) in enumerate(self._links.items()):
            link.codec.set_signing(self._link_signing(name, i), initial_timestamp_10us)

    def _param_target_ok(self, msg: Any) -> bool:
        return bool(
            msg.target_system == self.config.sysid and msg.target_component in (self.config.compid, M.MAV_COMP_ID_ALL)
        )

    def _send_param(self, endpoint: str | None, name: str, now_ns: int) -> None:
        spec = self.params.spec(name)
        value = encode_param_value(self.params.get(name), spec.param_type)
        count, index = len(self.params), self.params.index(name)

        def make(mav: Any) -> Any:
            return mav.param_value_encode(name.encode(), value, spec.param_type, count, index)

        if endpoint is None:
            self._broadcast(make, now_ns)
        else:
            self._send(endpoint, make(self._link(endpoint).codec.mav), now_ns)

    def _handle_param_set(self, msg: Any, now_ns: int) -> None:
        name = _param_name(msg.param_id)
        if name not in self.params:
            self._statustext(M.MAV_SEVERITY_ERROR, f"[pm] unknown param: {name}", now_ns)
            return
        spec = self.params.spec(name)
        if msg.param_type != spec.param_type:
            self._statustext(M.MAV_SEVERITY_ERROR, f"[pm] param types mismatch param: {name}", now_ns)
            return
        value = decode_param_value(msg.param_value, spec.param_type)
        if not math.isfinite(float(value)):
            self._statustext(M.MAV_SEVERITY_ERROR, f"[pm] invalid value for {name}", now_ns)
            return
        self.params.set(name, value)
        try:
            self._apply_params()
        except ValueError as err:
            self._statustext(M.MAV_SEVERITY_ERROR, f"[pm] {name}: {err}"[:50], now_ns)
        self._event(now_ns, "param", f"{name}={self.params.get(name)}")
        self._send_param(None, name, now_ns)

    def _apply_params(self) -> None:
        p = self.params
        att0 = self._ctrl_params.attitude
        axes = ("ROLL", "PITCH", "YAW")
        att = AttitudeParams(
            k_att=tuple(p.get_float(f"MC_{a}_P") for a in axes),  # type: ignore[arg-type]
            yaw_weight=float(np.clip(p.get_float("MC_YAW_WEIGHT"), 1e-3, 1.0)),
            max_rate_rad_s=tuple(math.radians(p.get_float(f"MC_{a}RATE_MAX")) for a in axes),  # type: ignore[arg-type]
            rate_p=tuple(p.get_float(f"MC_{a}RATE_P") for a in axes),  # type: ignore[arg-type]
            rate_i=tuple(p.get_float(f"MC_{a}RATE_I") for a in axes),  # type: ignore[arg-type]
            rate_d=tuple(p.get_float(f"MC_{a}RATE_D") for a in axes),  # type: ignore[arg-type]
            rate_int_limit=att0.rate_int_limit,
            d_lpf_hz=att0.d_lpf_hz,
            inertia_B=att0.inertia_B,
        )
        frac = float(np.clip(p.get_float("THR_MDL_FAC"), 0.0, 1.0))
        geom = self._ctrl_params.geometry
        if any(r.thrust_curve_quadratic_frac != frac for r in geom.rotors):
            geom = RotorGeometry(tuple(_with_curve(r, frac) for r in geom.rotors))
        self._ctrl_params = ControllerParams(
            attitude=att, geometry=geom, allow_thrust_increase=p.get_int("MC_AIRMODE") != 0
        )
        self._prm = att.kernel_params
        self._mix_rows, self._mix_fmax, self._mix_curve = geom.kernel_arrays
        self._hold_params = replace(
            self._hold_params, hover_thrust_norm=float(np.clip(p.get_float("MPC_THR_HOVER"), 0.05, 0.95))
        )

    # ------------------------------------------------------------------ commands
    def _handle_command(self, msg: Any, endpoint: str, now_ns: int) -> None:
        self.counters.commands += 1
        cmd = int(msg.command)
        if msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_INT:
            params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        else:
            params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if not self._command_target_ok(cmd, msg.target_system, msg.target_component):
            self.counters.commands_target_mismatch += 1
            if self.config.ack_target_mismatch:
                self._ack(endpoint, cmd, M.MAV_RESULT_FAILED, src, now_ns)
            return
        result = self._execute(cmd, params, endpoint, now_ns)
        if result is not None:
            self._ack(endpoint, cmd, result, src, now_ns)

    def _command_target_ok(self, cmd: int, tsys: int, tcomp: int) -> bool:
        if cmd in (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION):
            return tsys in (0, self.config.sysid)
        return tsys == self.config.sysid and tcomp in (self.config.compid, M.MAV_COMP_ID_ALL)

    def _ack(self, endpoint: str, cmd: int, result: int, src: tuple[int, int], now_ns: int) -> None:
        mav = self._link(endpoint).codec.mav
        self._send(endpoint, mav.command_ack_encode(cmd, result, 0, 0, src[0], src[1]), now_ns)

    def _execute(self, cmd: int, p: list[float], endpoint: str, now_ns: int) -> int | None:
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._cmd_arm(p, now_ns)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            return self._cmd_set_mode(p, now_ns)
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._cmd_set_interval(p, endpoint)
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0] + 0.5)
            mav = self._link(endpoint).codec.mav
            interval = self.message_interval_us(mid, endpoint) if mid in DEFAULT_STREAM_HZ else 0
            self._send(endpoint, mav.message_interval_encode(mid, interval), now_ns)
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            return self._cmd_request_message(int(round(p[0])), endpoint, now_ns)
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._cmd_request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, endpoint, now_ns)
        if cmd == M.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            return M.MAV_RESULT_DENIED  # PROTOCOL_VERSION is not in this dialect
        if cmd == M.MAV_CMD_NAV_LAND:
            return self._request_nav(NavState.LAND, now_ns)
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._request_nav(NavState.RTL, now_ns)
        if cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
            if p[0] <= 0.5 or not self.armed:
                return M.MAV_RESULT_DENIED
            self._set_nav(NavState.TERMINATION, now_ns, "flight termination command")
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def _cmd_arm(self, p: list[float], now_ns: int) -> int:
        if not math.isfinite(p[0]) or round(p[0]) not in (0, 1):
            return M.MAV_RESULT_UNSUPPORTED
        forced = math.isfinite(p[1]) and round(p[1]) == _FORCE_MAGIC
        if round(p[0]) == 1:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED
            reason = self._arming_denied_reason(now_ns)  # external arming always runs the checks (PX4)
            if reason is not None:
                self._statustext(M.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}", now_ns)
                self._event(now_ns, "arming_denied", reason)
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            self._arm(now_ns)
            return M.MAV_RESULT_ACCEPTED
        if not self.armed:
            return M.MAV_RESULT_ACCEPTED
        if not (self._landed or forced):
            self._statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed", now_ns)
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self._disarm(now_ns, "command" + (" (forced)" if forced else ""))
        return M.MAV_RESULT_ACCEPTED

    def _arming_denied_reason(self, now_ns: int) -> str | None:
        if not self._estimate_valid(now_ns):
            return "no attitude/position estimate"
        if self.nav_state == NavState.TERMINATION:
            return "flight terminated"
        if self.nav_state in _LAND_LIKE:
            return "mode not armable"
        if self.nav_state == NavState.OFFBOARD and not self._offboard_signal_ok(now_ns):
            return "no offboard signal"
        return None

    def _cmd_set_mode(self, p: list[float], now_ns: int) -> int:
        if not all(math.isfinite(x) for x in p[:3]):
            return M.MAV_RESULT_DENIED
        base = int(p[0]) & 0xFF
        main = int(p[1]) if 0 <= p[1] < 256 else -1  # PX4 casts to uint8; a packed custom_mode matches nothing
        sub = int(p[2]) if 0 <= p[2] < 256 else -1
        target: NavState | None = None
        if base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            simple = {
                Px4MainMode.MANUAL: NavState.MANUAL,
                Px4MainMode.ALTCTL: NavState.ALTCTL,
                Px4MainMode.POSCTL: NavState.POSCTL,
                Px4MainMode.ACRO: NavState.ACRO,
                Px4MainMode.STABILIZED: NavState.STAB,
                Px4MainMode.OFFBOARD: NavState.OFFBOARD,
            }
            if main == Px4MainMode.AUTO:
                autos = {
                    Px4AutoSubMode.LOITER: NavState.HOLD,
                    Px4AutoSubMode.LAND: NavState.LAND,
                    Px4AutoSubMode.RTL: NavState.RTL,
                    Px4AutoSubMode.TAKEOFF: NavState.TAKEOFF,
                }
                if sub not in autos:
                    self._statustext(M.MAV_SEVERITY_CRITICAL, "Unsupported auto mode", now_ns)
                    return M.MAV_RESULT_TEMPORARILY_REJECTED  # incl. MISSION: no mission on a mock
                target = autos[Px4AutoSubMode(sub)]
            elif main in simple:
                target = simple[Px4MainMode(main)]
        elif base & M.MAV_MODE_FLAG_AUTO_ENABLED:
            return M.MAV_RESULT_TEMPORARILY_REJECTED  # AUTO.MISSION
        elif base & M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
            target = NavState.POSCTL if base & M.MAV_MODE_FLAG_GUIDED_ENABLED else NavState.STAB
        if target is None:
            return M.MAV_RESULT_ACCEPTED  # PX4: nothing matched, nothing changed, still ACCEPTED
        return self._request_nav(target, now_ns)

    def _request_nav(self, target: NavState, now_ns: int) -> int:
        if target == self.nav_state:
            return M.MAV_RESULT_ACCEPTED
        reason: str | None = None
        if target == NavState.OFFBOARD:
            if not self._offboard_signal_ok(now_ns):
                reason = "no offboard signal"
            elif not self._estimate_valid(now_ns):
                reason = "no attitude estimate"
        elif target in _MANUAL_ONLY:
            reason = "no manual control input"
        elif self.nav_state == NavState.TERMINATION:
            reason = "flight terminated"
        if reason is not None:
            self._statustext(M.MAV_SEVERITY_CRITICAL, f"Switching to {target.value} is currently not possible", now_ns)
            self._event(now_ns, "mode_rejected", f"{target.value}: {reason}")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self._set_nav(target, now_ns, "command")
        return M.MAV_RESULT_ACCEPTED

    def _cmd_set_interval(self, p: list[float], endpoint: str) -> int:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return M.MAV_RESULT_DENIED
        mid = int(p[0] + 0.5)
        if mid not in DEFAULT_STREAM_HZ:
            return M.MAV_RESULT_FAILED
        link = self._link(endpoint)
        interval = int(p[1])
        if interval == 0:
            link.intervals_us[mid] = int(round(1e6 / DEFAULT_STREAM_HZ[mid]))
        elif interval < 0:
            link.intervals_us[mid] = -1
        else:
            link.intervals_us[mid] = interval
        link.next_due_ns.pop(mid, None)
        link.earliest_due_ns = None
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, mid: int, endpoint: str, now_ns: int) -> int:
        if mid not in _ONE_SHOT:
            return M.MAV_RESULT_DENIED
        fields = self._message_fields(mid, now_ns)
        if fields is None:
            return M.MAV_RESULT_DENIED
        self._out.append((endpoint, self._link(endpoint).codec.pack(mid, now_ns, *fields)))
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ setpoints
    def _handle_attitude_target(self, msg: Any, now_ns: int) -> None:
        if msg.target_system not in (0, self.config.sysid) or msg.target_component not in (0, self.config.compid):
            self.counters.setpoints_ignored += 1
            return
        if self.params.get_int("MAV_FWDEXTSP") == 0:
            self.counters.setpoints_ignored += 1
            return
        mask = int(msg.type_mask)
        thrust = 0.0
        if mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            pass  # PX4 leaves the thrust at zero
        elif mask & 32:
            self.counters.note("thrust_body_unavailable")
        else:
            thrust = float(msg.thrust)
            if not math.isfinite(thrust):
                self._reject("nonfinite_thrust", now_ns)
                return
        thrust = min(max(thrust, 0.0), 1.0)
        if not mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            q_l = [float(x) for x in msg.q]
            if not all(map(math.isfinite, q_l)):
                self._reject("nonfinite_quaternion", now_ns)
                return
            q = np.array(q_l)
            q_norm = quat.norm(q)
            if abs(q_norm - 1.0) > 1e-3:
                self._reject("nonunit_quaternion", now_ns)
                return
            yaw_ff = float("nan")
            if not mask & M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE:
                yaw_ff = float(msg.body_yaw_rate)
                if not math.isfinite(yaw_ff):
                    self._reject("nonfinite_rate", now_ns)
                    return
            sp = _Setpoint(now_ns, mask, thrust, q_sp=q / q_norm, yaw_rate_ff=yaw_ff)
        elif not mask & (
            M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        ):
            yaw = 0.0 if mask & M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else float(msg.body_yaw_rate)
            rates = np.array([float(msg.body_roll_rate), float(msg.body_pitch_rate), yaw])
            if not np.all(np.isfinite(rates)):
                self._reject("nonfinite_rate", now_ns)
                return
            sp = _Setpoint(now_ns, mask, thrust, rate_sp_B=rates)
        else:
            self.counters.setpoints_ignored += 1
            return
        self.counters.setpoints_accepted += 1
        if self._sp_last_ns is None or now_ns - self._sp_last_ns > _SP_MAX_GAP_NS:
            self._sp_stream_start_ns = now_ns
        self._sp_last_ns = now_ns
        self._offboard_sp = sp
        if self.nav_state == NavState.OFFBOARD:
            self.counters.setpoints_used += 1

    def _reject(self, reason: str, now_ns: int) -> None:
        self.counters.reject(reason)
        self._event(now_ns, "setpoint_rejected", reason)

    def _offboard_signal_ok(self, now_ns: int) -> bool:
        if self._sp_last_ns is None or self._sp_stream_start_ns is None:
            return False
        fresh = now_ns - self._sp_last_ns <= min(_SP_MAX_GAP_NS, self._loss_timeout_ns())
        min_stream_ns = int(self.config.offboard_min_stream_s * _NS)
        return fresh and (self._sp_last_ns - self._sp_stream_start_ns) >= min_stream_ns + (1 if min_stream_ns else 0)

    def _loss_timeout_ns(self) -> int:
        return int(max(self.params.get_float("COM_OF_LOSS_T"), 0.0) * _NS)

    def _estimate_valid(self, now_ns: int) -> bool:
        e = self._estimate
        return (
            e is not None
            and now_ns - e.t_ns <= self.config.estimate_timeout_s * _NS
            and bool(np.all(np.isfinite(e.q_WB)) and np.all(np.isfinite(e.omega_B)))
        )

    # ------------------------------------------------------------------ modes, arming, failsafes
    def _set_nav(self, nav: NavState, now_ns: int, why: str) -> None:
        if nav == self.nav_state:
            return
        old = self.nav_state
        self.nav_state = nav
        if self._estimate is not None:
            self._hold_z = float(self._estimate.p_WB[2])
            self._hold_yaw = quat.euler_zyx(self._estimate.q_WB)[2]
        if nav != NavState.TERMINATION and why == "command":
            self.failsafe = None
        self._event(now_ns, "mode", f"{old.value} -> {nav.value} ({why})")

    def _arm(self, now_ns: int) -> None:
        self.armed = True
        self._armed_at_ns = now_ns
        self._was_airborne = False
        trim = self.config.bench_rate_integrator
        _reset_core(self._mem, trim)
        self._landed = True
        self._landed_since_ns = now_ns
        if self._estimate is not None:
            self._hold_z = float(self._estimate.p_WB[2])
            self._hold_yaw = quat.euler_zyx(self._estimate.q_WB)[2]
        self._event(now_ns, "armed", "armed")

    def _disarm(self, now_ns: int, why: str) -> None:
        self.armed = False
        _reset_core(self._mem)
        self._landed = True
        self._event(now_ns, "disarmed", why)

    def _supervise(self, now_ns: int) -> None:
        """Failsafes and the land detector, evaluated at every control step."""
        if self.nav_state == NavState.OFFBOARD and (
            self._sp_last_ns is None or now_ns - self._sp_last_ns > self._loss_timeout_ns()
        ):
            self._offboard_lost(now_ns)
        if (
            self._gcs_heartbeat_ns is not None
            and (dll_act := self.params.get_int("NAV_DLL_ACT"))
            and self.armed
            and now_ns - self._gcs_heartbeat_ns > self.params.get_float("COM_DL_LOSS_T") * _NS
            and self.failsafe is None
        ):
            actions = {1: NavState.HOLD, 2: NavState.RTL, 3: NavState.LAND, 5: NavState.TERMINATION}
            self._failsafe(now_ns, "GCS link lost", actions.get(dll_act), disarm=dll_act == 6)
        if self.armed:
            self._land_detector(now_ns)

    def _offboard_lost(self, now_ns: int) -> None:
        if not self.armed:
            self._set_nav(NavState.HOLD, now_ns, "offboard signal lost (disarmed)")
            return
        act = self.params.get_int("COM_OBL_RC_ACT")
        table = {
            0: NavState.POSCTL,
            1: NavState.ALTCTL,
            2: NavState.STAB,
            3: NavState.RTL,
            4: NavState.LAND,
            5: NavState.HOLD,
            6: NavState.TERMINATION,
        }
        self._failsafe(now_ns, "no offboard", table.get(act, NavState.POSCTL if act != 7 else None), disarm=act == 7)

    def _failsafe(self, now_ns: int, cause: str, nav: NavState | None, *, disarm: bool) -> None:
        self.counters.failsafes += 1
        self.failsafe = cause
        action = "disarm" if disarm else (nav.value if nav else "none")
        self._event(now_ns, "failsafe", f"{cause}: {action}")
        self._statustext(M.MAV_SEVERITY_CRITICAL, f"Failsafe activated: {cause}, {action}", now_ns)
        if disarm:
            self._disarm(now_ns, f"failsafe: {cause}")
            self._set_nav(NavState.HOLD, now_ns, f"failsafe: {cause}")
        elif nav is not None:
            self._set_nav(nav, now_ns, f"failsafe: {cause}")

    def _land_detector(self, now_ns: int) -> None:
        e = self._estimate
        thrust = self._active_sp.thrust_norm if self._active_sp is not None else 0.0
        hover = self._hold_params.hover_thrust_norm
        if e is None:
            return
        vx, vy, vz = e.v_WB.tolist()
        vz = abs(vz)
        wx, wy, wz = e.omega_B.tolist()
        still = vz < 0.25 and math.sqrt(vx * vx + vy * vy) < 0.5 and math.sqrt(wx * wx + wy * wy + wz * wz) < 0.5
        # Ground contact: low thrust without falling, or (Land) commanding a descent that does not happen.
        descent_blocked = self.nav_state in _LAND_LIKE and vz < 0.1
        contact = still and (thrust < 0.6 * hover or descent_blocked)
        if not contact:
            self._ground_contact_since_ns = None
            if self._landed:
                self._landed = False
                self._was_airborne = True
                self._landed_since_ns = None
        else:
            if self._ground_contact_since_ns is None:
                self._ground_contact_since_ns = now_ns
            if not self._landed and now_ns - self._ground_contact_since_ns >= 300_000_000:
                self._landed = True
                self._landed_since_ns = now_ns
                self._event(now_ns, "landed", "landed")
        if self._landed and self._landed_since_ns is not None:
            disarm_land = self.params.get_float("COM_DISARM_LAND")
            disarm_prflt = self.params.get_float("COM_DISARM_PRFLT")
            if self._was_airborne and disarm_land > 0 and now_ns - self._landed_since_ns >= disarm_land * _NS:
                self._disarm(now_ns, "auto-disarm after landing")
            elif not self._was_airborne and disarm_prflt > 0 and now_ns - self._armed_at_ns >= disarm_prflt * _NS:
                self._disarm(now_ns, "auto-disarm: no takeoff")

    # ------------------------------------------------------------------ control
    def _control_step(self, t_ns: int, dt_s: float) -> None:
        e = self._estimate
        n = self._n_rotors
        if not self.armed or self.nav_state == NavState.TERMINATION or e is None:
            _reset_core(self._mem)
            self._rate_sp = None
            self._active_sp = None
            self._actuators = ActuatorControls(t_ns, (0.0,) * n, self.armed, self._base_mode())
            return
        sp = self._current_setpoint(t_ns, e)
        self._active_sp = sp
        # controller_step (attitude or rate loop, mixer) in one compiled call (firmware_mocks.core._kernel)
        use_rate = sp.q_sp is None
        target = sp.rate_sp_B if use_rate else sp.q_sp
        assert target is not None
        out = self._kout
        status = K.control_step(e.q_WB, e.omega_B, target, use_rate, sp.yaw_rate_ff, sp.thrust_norm, dt_s,
                                self._mem, self._prm, self._mix_rows, self._mix_fmax, self._mix_curve, out)
        if status == K.MIX_IN_PYTHON:  # the mixer's prioritised (saturated) path
            p = self._ctrl_params
            _, commands, saturated = mix(float(out[K.O_THRUST_N]), out[K.O_TORQUE:K.O_TORQUE + 3].copy(),
                                         p.geometry, allow_thrust_increase=p.allow_thrust_increase)
            self._mem[K.M_SAT] = 1.0 if saturated else 0.0
            out[K.O_ROTORS + n:K.O_ROTORS + 2 * n] = commands
            K.clip_commands(out, n)
        o = out.tolist()
        self._rate_sp = tuple(o[K.O_RATE_SP:K.O_RATE_SP + 3])  # type: ignore[assignment]
        self.counters.control_steps += 1
        # NaN → 0; ±inf clip to 1 / 0 (as nan_to_num did); np.clip's comparisons, so −0.0 stays −0.0
        self._actuators = _new_actuators(t_ns, tuple(o[K.O_ROTORS + 2 * n:]), True, self._base_mode(), True)

    def _current_setpoint(self, t_ns: int, e: VehicleEstimate) -> _Setpoint:
        if self.nav_state == NavState.OFFBOARD and self._offboard_sp is not None:
            return self._offboard_sp
        land = self.nav_state in _LAND_LIKE
        q_sp, thrust = hold_setpoint(
            e.q_WB,
            e.p_WB,
            e.v_WB,
            self._hold_yaw,
            None if land else self._hold_z,
            self.params.get_float("MPC_LAND_SPEED"),
            self._ctrl_params.geometry,
            self._hold_params,
        )
        if self._landed:
            thrust = 0.0  # on the ground in Hold/Land: stay there (the mock has no takeoff logic)
        mask = M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        return _Setpoint(t_ns, mask | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE, thrust, q_sp=q_sp)

    def _base_mode(self) -> int:
        return _BASE_MODE[self.nav_state] | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)

    # ------------------------------------------------------------------ telemetry
    def _emit_telemetry(self, now_ns: int) -> None:
        for name, link in self._links.items():
            if link.earliest_due_ns is not None and now_ns < link.earliest_due_ns:
                continue  # nothing due on this link (the pass below would skip every stream)
            earliest: int | None = None
            next_due = link.next_due_ns
            for mid, interval in link.intervals_us.items():
                if interval <= 0:
                    continue
                due = next_due.get(mid, now_ns)
                if now_ns >= due:
                    fields = self._message_fields(mid, now_ns)
                    step = interval * 1000
                    due = due + step if due + step > now_ns else now_ns + step
                    next_due[mid] = due
                    if fields is not None:
                        self._out.append((name, link.codec.pack(mid, now_ns, *fields)))
                if earliest is None or due < earliest:
                    earliest = due
            link.earliest_due_ns = earliest

    def _message_fields(self, mid: int, now_ns: int) -> tuple[Any, ...] | None:
        """The ``<name>_encode`` arguments of message ``mid`` now, or None if it cannot be sent."""
        ms = (now_ns // 1_000_000) & 0xFFFFFFFF
        us = now_ns // 1000
        e = self._estimate
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            if self.nav_state == NavState.TERMINATION:
                status = M.MAV_STATE_FLIGHT_TERMINATION
            elif self.failsafe is not None and self.armed:
                status = M.MAV_STATE_CRITICAL
            else:
                status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
            return (
                M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, self._base_mode(), self.custom_mode, status, 3
            )
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
            )
            uid = (self.config.uid + self.config.sysid) & 0xFFFFFFFFFFFFFFFF
            return (
                caps, self.config.flight_sw_version, 0, 0, 0, bytes(8), bytes(8), bytes(8), 0, 0, uid
            )
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            c = self.config
            return (
                int(round(c.home_lat_deg * 1e7)),
                int(round(c.home_lon_deg * 1e7)),
                int(round(c.home_alt_m * 1000)),
                0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, us,
            )  # fmt: skip
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = (
                M.MAV_SYS_STATUS_SENSOR_3D_GYRO
                | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | M.MAV_SYS_STATUS_SENSOR_3D_MAG
                | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | M.MAV_SYS_STATUS_SENSOR_GPS
                | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                | M.MAV_SYS_STATUS_SENSOR_BATTERY
            )
            healthy = (
                sensors
                if self._estimate_valid(now_ns)
                else sensors & ~(M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL)
            )
            errors = sum(link.codec.stats.bad_total for link in self._links.values())
            return (
                sensors, sensors, healthy, 200, 16_000, -1, 100, 0, min(errors, 0xFFFF), 0, 0, 0, 0
            )
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if not self.armed or self._landed:
                landed = M.MAV_LANDED_STATE_ON_GROUND
            elif self.nav_state in _LAND_LIKE:
                landed = M.MAV_LANDED_STATE_LANDING
            else:
                landed = M.MAV_LANDED_STATE_IN_AIR
            return (M.MAV_VTOL_STATE_UNDEFINED, landed)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            sp, rate = self._active_sp, self._rate_sp
            if sp is None or rate is None:
                return None
            q = sp.q_sp if sp.q_sp is not None else (e.q_WB if e is not None else np.array([1.0, 0, 0, 0]))
            return (ms, sp.type_mask, [float(x) for x in q], rate[0], rate[1], rate[2], sp.thrust_norm)
        if e is None:
            return None  # no estimate yet: no state telemetry (PX4 does not publish invalid estimates)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q, w = e.q_WB, e.omega_B
            return (ms, *np.asarray(q, dtype=float).tolist(), *np.asarray(w, dtype=float).tolist())
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = quat.euler_zyx(e.q_WB)
            w = e.omega_B
            return (ms, roll, pitch, yaw, float(w[0]), float(w[1]), float(w[2]))
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v = e.p_WB, e.v_WB
            return (ms, *np.asarray(p, dtype=float).tolist(), *np.asarray(v, dtype=float).tolist())
        if mid == M.MAVLINK_MSG_ID_HIGHRES_IMU:
            r = quat.to_rotation_matrix(e.q_WB)
            mag_B = r.T @ np.array([0.21, 0.01, 0.43])
            alt = self.config.home_alt_m - float(e.p_WB[2])
            pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
            a, w = e.accel_B, e.omega_B
            return (
                us, float(a[0]), float(a[1]), float(a[2]), float(w[0]), float(w[1]), float(w[2]),
                float(mag_B[0]), float(mag_B[1]), float(mag_B[2]), pressure_hpa, 0.0, alt, 25.0, 0x1FFF, 0,
            )  # fmt: skip
        if mid == M.MAVLINK_MSG_ID_ALTITUDE:
            z = float(e.p_WB[2])
            amsl = self.config.home_alt_m - z
            return (us, amsl, amsl, -z, -z, float("nan"), float("nan"))
        return None

    # ------------------------------------------------------------------ simulator side
    def _handle_sim(self, msg: Any, now_ns: int | None) -> None:
        """One decoded simulator message (its fields as the wire's struct decode gives them: float32 fields
        are Python floats, integer fields ints)."""
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            self._sim_state(msg)
        elif mid == M.MAVLINK_MSG_ID_HIL_SENSOR:
            self._sim_sensor(msg, now_ns)
        # HIL_GPS: the mock's estimator is HIL_STATE_QUATERNION (ground truth); GPS is accepted and unused

    def _sim_state(self, msg: Any) -> None:
        """HIL_STATE_QUATERNION: the attitude and rates as they are, position and velocity through the filter."""
        t_ns = msg.time_usec * 1000
        q_l = list(msg.attitude_quaternion)
        w, x, y, z = q_l
        # no attitude at all (NaN compares false: handled below); the plain sum of squares is within a few ulps
        # of the exact one (fsum), so only a sum near the threshold needs the exact one
        if w * w + x * x + y * y + z * z < 2e-24 and math.fsum(c * c for c in q_l) < 1e-24:
            self.counters.sim_refused += 1
            return
        p_l = self._ned_from_geodetic(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        v_l = [msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01]
        prev = self._estimate
        accel = (prev.accel_B if prev is not None else
                 np.array([float(msg.xacc), float(msg.yacc), float(msg.zacc)]) * (_G / 1000.0))
        q = np.array(q_l)
        if all(map(math.isfinite, q_l + p_l + v_l)):
            p, v = self._fuse_position(t_ns, q_l, p_l, v_l, accel.tolist())
        else:
            p, v = np.array(p_l), np.array(v_l)
        omega = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed])
        self._estimate = _new_estimate(t_ns, q, omega, p, v, accel)

    def _sim_sensor(self, msg: Any, now_ns: int | None) -> None:
        """HIL_SENSOR: the IMU into the estimate, then the lockstep step and its HIL_ACTUATOR_CONTROLS."""
        time_usec = msg.time_usec
        t_ns = time_usec * 1000
        e = self._estimate
        if e is not None:
            updated = msg.fields_updated
            gyro = (msg.xgyro, msg.ygyro, msg.zgyro)
            acc = (msg.xacc, msg.yacc, msg.zacc)
            if ((not updated & 0x38 or all(map(math.isfinite, gyro)))
                    and (not updated & 0x07 or all(map(math.isfinite, acc)))
                    and (updated & 0x38 or np.isfinite(e.omega_B).all())
                    and (updated & 0x07 or np.isfinite(e.accel_B).all())):
                omega = np.array(gyro) if updated & 0x38 else e.omega_B
                accel_B = np.array(acc) if updated & 0x07 else e.accel_B
                self._estimate = _new_estimate(max(e.t_ns, t_ns), e.q_WB, omega, e.p_WB, e.v_WB, accel_B)
        now = self._advance(t_ns if now_ns is None else int(now_ns))
        self._send_actuators(time_usec)  # the lockstep answer first: the simulator waits for it, not for telemetry
        self._emit_telemetry(now)

    def _fuse_position(self, t_ns: int, q: list[float], p_fix: list[float], v_fix: list[float],
                       accel_B: list[float]) -> tuple[Vec, Vec]:
        """Complementary filter: propagate (p̂, v̂) with R(q)·f_B + g, pull toward the quantised fixes
        (Python floats in; the estimate's arrays out)."""
        tau = self.config.nav_filter_tau_s
        nav = self._nav
        dt = (t_ns - nav[0]) * 1e-9 if nav is not None else -1.0
        if tau <= 0.0 or nav is None or not 0.0 < dt <= 0.1:  # first fix, a gap or time going back: reset
            (f0, f1, f2), (g0, g1, g2) = p_fix, v_fix
            self._nav = (t_ns, f0, f1, f2, g0, g1, g2)
            return np.array(p_fix), np.array(v_fix)
        _, p0, p1, p2, v0, v1, v2 = nav
        w, x, y, z = q
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if not math.isfinite(n) or n < 1e-12:
            raise ValueError(f"cannot normalise quaternion {np.array(q)!r}")
        w, x, y, z = w / n, x / n, y / n, z / n
        a0, a1, a2 = accel_B
        # a_W = R(q) f_B + g, R written out row by row (quat.to_rotation_matrix)
        aw0 = (1 - 2 * (y * y + z * z)) * a0 + 2 * (x * y - w * z) * a1 + 2 * (x * z + w * y) * a2
        aw1 = 2 * (x * y + w * z) * a0 + (1 - 2 * (x * x + z * z)) * a1 + 2 * (y * z - w * x) * a2
        aw2 = 2 * (x * z - w * y) * a0 + 2 * (y * z + w * x) * a1 + (1 - 2 * (x * x + y * y)) * a2 + _G
        if not (abs(aw0) < _ACCEL_MAX and abs(aw1) < _ACCEL_MAX and abs(aw2) < _ACCEL_MAX):  # NaN too
            aw0 = aw1 = aw2 = 0.0  # no specific force worth propagating: hold the velocity
        p0 = p0 + v0 * dt + 0.5 * aw0 * dt * dt
        p1 = p1 + v1 * dt + 0.5 * aw1 * dt * dt
        p2 = p2 + v2 * dt + 0.5 * aw2 * dt * dt
        v0 = v0 + aw0 * dt
        v1 = v1 + aw1 * dt
        v2 = v2 + aw2 * dt
        k = min(1.0, dt / tau)
        f0, f1, f2 = p_fix
        e0, e1, e2 = f0 - p0, f1 - p1, f2 - p2
        p0, p1, p2 = p0 + k * e0, p1 + k * e1, p2 + k * e2
        gain = (k * k / dt) * 0.25
        g0, g1, g2 = v_fix
        v0 = v0 + k * (g0 - v0) + gain * e0
        v1 = v1 + k * (g1 - v1) + gain * e1
        v2 = v2 + k * (g2 - v2) + gain * e2
        self._nav = (t_ns, p0, p1, p2, v0, v1, v2)
        return np.array((p0, p1, p2)), np.array((v0, v1, v2))

    def _ned_from_geodetic(self, lat_deg: float, lon_deg: float, alt_m: float) -> list[float]:
        lat0, lon0, alt0, cos_lat0 = self._home
        return [math.radians(lat_deg - lat0) * _EARTH_R, math.radians(lon_deg - lon0) * _EARTH_R * cos_lat0,
                -(alt_m - alt0)]

    def _send_actuators(self, time_usec: int) -> None:
        a = self._actuators
        flags = M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if a.lockstep else 0
        frame = self._sim_codec.pack(M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, time_usec * 1000, time_usec,
                                     a.controls16(), a.base_mode, flags)
        self._out.append((self.config.sim_endpoint, frame))


# ------------------------------------------------------------------------------------------ helpers
def _param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


def _with_curve(r: Rotor, frac: float) -> Rotor:
    return replace(r, thrust_curve_quadratic_frac=frac)
