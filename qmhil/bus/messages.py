"""The bus schemas (DESIGN §4): one frozen ``msgspec.Struct`` per message, JSON on the wire.

Every message carries ``v`` (schema version, :data:`SCHEMA_VERSION`), ``t_ns`` (integer nanoseconds of
the producer's clock; in SITL the plant's simulated clock since the plant started, which every node
shares) and ``seq`` (per-publisher sequence number, from 0). Frames and units are in the field names
(NED world ``W``, body FRD ``B``, sensor ``S``; newtons, metres, radians).

:func:`encode` refuses a message that would not survive the trip (non-finite numbers — msgspec would
write them as ``null`` — or a non-unit quaternion); :func:`decode` parses with the exact type (wrong
types, wrong vector lengths, out-of-range numbers and unknown versions are rejected by msgspec) and
then runs the same :func:`validate`. A message that fails either never reaches a control law or an
actuator: the receiver counts it and drops it.

:func:`schema` gives the JSON Schema of a message type (recorded beside the data); :data:`MESSAGE_TYPES`
maps each key-expression kind (``"vehicle/setpoint"`` …) to its type.
"""

from __future__ import annotations

import math
import typing
from typing import TYPE_CHECKING, Any, Literal, TypeVar

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:  # the node layer pulls in the allocators; the router and recorder do not need it
    from qmhil.nodes.supervisor import VehicleCommand

__all__ = [
    "SCHEMA_VERSION",
    "MESSAGE_TYPES",
    "BusMessage",
    "LoopStats",
    "ObjectState",
    "ObjectReference",
    "VehicleSetpoint",
    "AgentStatus",
    "AgentTiming",
    "AutopilotParams",
    "FtSample",
    "ArmState",
    "ArmCommand",
    "AllocationReport",
    "PlantTruth",
    "GroundEvent",
    "MessageError",
    "encode",
    "decode",
    "validate",
    "schema",
    "to_builtins",
    "vec",
]

SCHEMA_VERSION = 1
"""Bumped on any incompatible change of any message; decoders reject other versions."""

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Phase = Literal["hold", "run"]
"""``hold``: the plant holds the team still while the autopilots are armed; ``run``: physics runs."""

_QUAT_TOL = 1e-3
M = TypeVar("M", bound="BusMessage")


class MessageError(ValueError):
    """A message that must not be used: bad JSON, wrong types, non-finite values, wrong version."""


class BusMessage(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Fields every bus message has."""

    v: int = SCHEMA_VERSION
    t_ns: int
    """Producer clock, ns (SITL: the plant's simulated clock)."""
    seq: int = 0
    """Per-publisher sequence number."""


class LoopStats(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A periodic loop's health, as measured by the process running it."""

    ticks: int = 0
    late: int = 0
    """Ticks run a full period (or more) after they were due: the loop fell behind."""
    rate_hz_wall: float = 0.0
    """Ticks per wall-clock second since the first tick."""
    rate_hz_sim: float = 0.0
    """Ticks per second of the shared (simulated) clock since the first tick."""
    compute_us_p50: float = 0.0
    compute_us_p99: float = 0.0


class ObjectState(BusMessage, frozen=True, kw_only=True):
    """``object/state``: the object's pose and twist (mocap; the plant in SITL). Supervisor input."""

    t_run_ns: int
    """Scenario time: 0 until the plant releases the team (``phase == "run"``), then counting."""
    phase: Phase
    p_W: Vec3
    v_W: Vec3
    q_W_O: Quat
    """Object → world, (w, x, y, z)."""
    omega_W: Vec3


class ObjectReference(BusMessage, frozen=True, kw_only=True):
    """``object/reference``: the supervisor's desired object motion at ``t_run_ns``."""

    t_run_ns: int
    p_W: Vec3
    v_W: Vec3
    a_W: Vec3
    q_W_O: Quat
    omega_W: Vec3


class VehicleSetpoint(BusMessage, frozen=True, kw_only=True):
    """``vehicle/<i>/setpoint``: supervisor → agent i, what :class:`VehicleCommand` carries.

    ``t_ns`` is the time of the object state it was computed from.
    """

    vehicle: int
    f_e_d_W: Vec3
    """Desired force of the object on the end-effector, N."""
    p_o_W: Vec3
    """Undeformed contact point on the object, m."""
    v_o_W: Vec3
    a_o_W: Vec3
    yaw_d_rad: float
    n_W: Vec3
    """Inward contact normal (unit)."""
    p_ref_W: Vec3
    """Contact point at the object's reference pose, m."""
    v_ref_W: Vec3
    mode: Literal["grasp", "free", "idle"] = "grasp"
    """``grasp``: force control at the contact; ``free``: off the object, the end-effector tracks ``p_ref_W``
    (backing off, landing); ``idle``: landed, motors idle (:mod:`qmhil.nodes.safety`)."""
    pub_wall_ns: int | None = None
    """Wall clock (``time.time_ns``, Unix epoch) when the supervisor published it: for measuring the
    supervisor → agent latency only (hosts need synchronised clocks), never for control."""

    @classmethod
    def from_command(cls, cmd: VehicleCommand, *, vehicle: int, t_ns: int, seq: int = 0,
                     pub_wall_ns: int | None = None) -> VehicleSetpoint:
        return cls(
            t_ns=t_ns, seq=seq, vehicle=vehicle, f_e_d_W=vec(cmd.f_e_d_W), p_o_W=vec(cmd.p_o_W),
            v_o_W=vec(cmd.v_o_W), a_o_W=vec(cmd.a_o_W), yaw_d_rad=float(cmd.yaw_d_rad), n_W=vec(cmd.n_W),
            p_ref_W=vec(cmd.p_ref_W), v_ref_W=vec(cmd.v_ref_W), mode=cmd.mode, pub_wall_ns=pub_wall_ns,  # type: ignore[arg-type]
        )  # fmt: skip

    def to_command(self) -> VehicleCommand:
        """The command the agent acts on, stamped with this message's ``t_ns`` and ``seq`` (its input gate checks
        both)."""
        from qmhil.nodes.supervisor import VehicleCommand

        a = _arr
        return VehicleCommand(a(self.f_e_d_W), a(self.p_o_W), a(self.v_o_W), a(self.a_o_W), float(self.yaw_d_rad),
                              a(self.n_W), a(self.p_ref_W), a(self.v_ref_W), self.t_ns, self.seq, self.mode)


class AgentTiming(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """An agent's timing since its previous status (wall clock, µs; every event, not a sample)."""

    setpoint_latency_us: tuple[float, ...] = ()
    """Each supervisor setpoint received: its ``pub_wall_ns`` → the agent's Zenoh callback."""
    telemetry_to_setpoint_us: tuple[float, ...] = ()
    """Each new ATTITUDE_QUATERNION datagram: its receipt → the first SET_ATTITUDE_TARGET sent after it."""
    compute_us: tuple[float, ...] = ()
    """Each control tick's compute time (inputs read → setpoint and arm command out)."""


class AgentStatus(BusMessage, frozen=True, kw_only=True):
    """``vehicle/<i>/status``: agent i → supervisor (and the recorder)."""

    vehicle: int
    control: Literal["wait", "active", "hold", "land"]
    """``wait``: no valid inputs yet; ``active``: control law running; ``hold``: an input is stale, the
    last safe output is held; ``land``: held too long, landing requested from the autopilot."""
    link_state: str
    """The MAVLink link's state machine (``offboard_active`` when flying)."""
    mode: str
    """The autopilot's mode as its HEARTBEAT reports it (e.g. ``OFFBOARD``)."""
    armed: bool
    offboard: bool
    link_healthy: bool
    f_hat_W: Vec3
    """Estimated force of the object on the end-effector, N."""
    f_lpf_W: Vec3
    """The paper's LPF baseline on the same measurements, N."""
    f_d_W: Vec3
    """The setpoint in use, N."""
    q_d_WB: Quat
    thrust_norm: float
    sigma: float
    omega_c: float
    joint_torque_Nm: tuple[float, ...]
    rejected_inputs: int = 0
    stale_inputs: int = 0
    setpoints_sent: int = 0
    setpoints_refused: int = 0
    bad_packets: int = 0
    timesync_rtt_ns: int | None = None
    loop: LoopStats = msgspec.field(default_factory=LoopStats)
    timing: AgentTiming = msgspec.field(default_factory=AgentTiming)


class AutopilotParams(BusMessage, frozen=True, kw_only=True):
    """``vehicle/<i>/params``: autopilot parameters agent i read back over the MAVLink parameter protocol."""

    vehicle: int
    params: dict[str, float]
    """Name → value (INT32 parameters as their integer value)."""
    missing: tuple[str, ...] = ()
    """Requested names the autopilot has not answered (yet)."""


class FtSample(BusMessage, frozen=True, kw_only=True):
    """``vehicle/<i>/ft``: the wrist F/T sensor: force of the object on the end-effector, sensor frame, N."""

    vehicle: int
    f_S: Vec3


class ArmState(BusMessage, frozen=True, kw_only=True):
    """``vehicle/<i>/arm/state``: the arm's joint encoders."""

    vehicle: int
    theta_rad: tuple[float, ...]
    theta_dot_rad_s: tuple[float, ...]


class ArmCommand(BusMessage, frozen=True, kw_only=True):
    """``vehicle/<i>/arm/command``: agent i → the arm's joint drives, N·m. ``t_ns``: the agent tick's time."""

    vehicle: int
    joint_torque_Nm: tuple[float, ...]


class SafetyEventMsg(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One fault the supervisor's grasp watch saw, or a change of the team's safety mode."""

    t_s: float
    kind: str
    vehicle: int = -1
    """The vehicle concerned, −1 for the team."""
    detail: str = ""


class AllocationReport(BusMessage, frozen=True, kw_only=True):
    """``supervisor/allocation``: one supervisor tick's force distribution and its health."""

    t_run_ns: int
    feasible: bool
    status: str
    residual: float
    solve_us: float
    wrench_W: tuple[float, float, float, float, float, float]
    """Desired object wrench [F; T], N and N·m."""
    m_hat_kg: float
    """The behaviour layer's object mass estimate."""
    forces_W: tuple[Vec3, ...]
    """Force on the object at each contact, N (the setpoints are their negatives)."""
    friction_margin_N: tuple[float, ...]
    agents_alive: tuple[int, ...]
    """Vehicle indices whose agent liveliness token is present."""
    loop: LoopStats = msgspec.field(default_factory=LoopStats)
    mode: str = "track"
    """The team's safety mode (:mod:`qmhil.nodes.safety`): track, hold, set_down, release, landed."""
    events: tuple[SafetyEventMsg, ...] = ()
    """The grasp watch's events since the previous report."""


class GroundEvent(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A vehicle's touchdown: when, and the normal speed of its first contact point."""

    vehicle: int
    t_s: float
    """Scenario time, s."""
    impact_speed_m_s: float


class PlantTruth(BusMessage, frozen=True, kw_only=True):
    """``plant/truth``: SITL ground truth for the recorder and the run summary (no node subscribes)."""

    t_run_ns: int
    phase: Phase
    object_p_W: Vec3
    object_v_W: Vec3
    object_q_W_O: Quat
    object_mass_kg: float
    contact_f_e_W: tuple[Vec3, ...]
    """Force of the object on each end-effector, N."""
    contact_engaged: tuple[bool, ...]
    contact_margin_N: tuple[float, ...]
    env_in_contact: bool
    slip_events: int
    contact_losses: int
    min_friction_margin_N: float | None
    """Smallest μ f_n − |f_t| over every engaged contact and every physics step since the release."""
    new_contacts_s: tuple[float, ...]
    """Scenario times of every new contact (grasp re-touch or environment), s."""
    realtime_factor: float
    loop: LoopStats = msgspec.field(default_factory=LoopStats)
    vehicle_q: tuple[tuple[float, ...], ...] = ()
    """Each vehicle's generalised coordinates (base position NED, ZYX angles yaw-pitch-roll, arm joints), for
    the recorder's Foxglove scene."""
    vehicle_on_ground: tuple[bool, ...] = ()
    """Each vehicle: some contact point of it touches the ground."""
    crashes: tuple[GroundEvent, ...] = ()
    """Every touchdown since the release faster than the vehicle's crash speed (the first 1000)."""
    touchdowns: tuple[GroundEvent, ...] = ()
    """Every gentle touchdown (landing) since the release (the first 1000)."""
    inputs_saturated: int = 0
    """Motor command / joint torque samples saturated at the plant's input since the release."""
    inputs_nonfinite: int = 0
    """Non-finite input samples (taken as 0) since the release."""



MESSAGE_TYPES: dict[str, type[BusMessage]] = {
    "object/state": ObjectState,
    "object/reference": ObjectReference,
    "vehicle/setpoint": VehicleSetpoint,
    "vehicle/status": AgentStatus,
    "vehicle/params": AutopilotParams,
    "vehicle/ft": FtSample,
    "vehicle/arm/state": ArmState,
    "vehicle/arm/command": ArmCommand,
    "supervisor/allocation": AllocationReport,
    "plant/truth": PlantTruth,
}
"""Key-expression kind (the key with the team prefix and the vehicle index removed) → message type."""

def _numpy_scalar(x: Any) -> Any:
    """msgspec's hook for what it cannot encode: a numpy scalar as its Python number (same JSON)."""
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"{type(x).__name__} is not a bus message value")


_ENCODER = msgspec.json.Encoder(enc_hook=_numpy_scalar)
_DECODERS: dict[type, msgspec.json.Decoder[Any]] = {}


def vec(x: ArrayLike) -> Any:
    """A numpy array (or sequence) as the tuple of floats a message field holds."""
    return tuple(np.asarray(x, dtype=float).reshape(-1).tolist())


def validate(msg: BusMessage, *, check_finite: bool = True) -> None:
    """Raise :class:`MessageError` unless every number is finite, ``v`` is current and quaternions are unit.

    (A vector whose components are finite but sum beyond 1.8e308 also counts as non-finite.)
    ``check_finite=False`` skips the finiteness scan, for messages that came out of the JSON decoder:
    JSON has no NaN or infinity and msgspec refuses numbers that overflow a float.
    """
    cls = type(msg)
    if msg.v != SCHEMA_VERSION:
        raise MessageError(f"{cls.__name__}: schema version {msg.v}, expected {SCHEMA_VERSION}")
    if msg.t_ns < 0 or msg.seq < 0:
        raise MessageError(f"{cls.__name__}: negative t_ns or seq")
    numeric, quats = _plan_of(cls)
    if check_finite:
        for name in numeric:
            if not _finite(getattr(msg, name)):
                raise MessageError(f"{cls.__name__}.{name}: non-finite value")
    for name in quats:
        q = getattr(msg, name)
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if not abs(n - 1.0) <= _QUAT_TOL:
            raise MessageError(f"{cls.__name__}.{name}: not a unit quaternion (norm {n:.6g})")


def encode(msg: BusMessage) -> bytes:
    """Validate and serialise to JSON (never puts a NaN on the wire). :class:`MessageError` for a message that
    cannot be written (a field holding something JSON has no form for), so a publisher refuses it and counts it."""
    validate(msg)
    try:
        return _ENCODER.encode(msg)
    except (TypeError, ValueError, OverflowError) as e:
        raise MessageError(f"{type(msg).__name__}: cannot be encoded: {e}") from None


def decode(data: bytes | bytearray | memoryview | str, cls: type[M]) -> M:
    """Parse and validate one message of type ``cls``; :class:`MessageError` on anything unusable."""
    dec = _DECODERS.get(cls)
    if dec is None:
        dec = _DECODERS[cls] = msgspec.json.Decoder(cls)
    try:
        msg = dec.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise MessageError(f"{cls.__name__}: {e}") from None
    validate(msg, check_finite=False)  # the decoder gave exact types (JSON has no NaN): header and quaternions
    return msg  # type: ignore[no-any-return]


def schema(cls: type[BusMessage]) -> dict[str, Any]:
    """JSON Schema (draft 2020-12, as msgspec writes it) of one message type: the message's object at
    the root (Foxglove wants ``"type": "object"`` there), nested structs under ``$defs``, title set."""
    raw: dict[str, Any] = msgspec.json.schema(cls)
    defs = dict(raw.get("$defs", {}))
    root = dict(defs.pop(cls.__name__, raw))
    root["title"] = f"qmhil.bus.{cls.__name__}"
    if defs:
        root["$defs"] = defs
    return root


def to_builtins(msg: BusMessage) -> dict[str, Any]:
    """The message as plain JSON-able data (for writers that re-serialise)."""
    out: dict[str, Any] = msgspec.to_builtins(msg)
    return out


def _finite(value: Any) -> bool:
    t = type(value)
    if t is float:
        return math.isfinite(value)
    if t is tuple or t is list:
        try:
            return math.isfinite(sum(value))  # NaN and ±inf propagate through a sum (fast path: flat numbers)
        except TypeError:  # nested tuples, strings, None
            return all(_finite(v) for v in value)
    if t is int or t is bool or t is str or value is None:
        return True
    if t is dict:
        return all(_finite(v) for v in value.values())
    if isinstance(value, msgspec.Struct):
        return all(_finite(getattr(value, f)) for f in value.__struct_fields__)
    return True


_PLANS: dict[type, tuple[tuple[str, ...], tuple[str, ...]]] = {}


def _plan_of(cls: type) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(fields that can hold a float, quaternion fields) of a message type, from its annotations (cached)."""
    plan = _PLANS.get(cls)
    if plan is None:
        fields = [f for f in msgspec.structs.fields(cls) if f.name not in ("v", "t_ns", "seq")]
        plan = _PLANS[cls] = (tuple(f.name for f in fields if _can_hold_float(f.type)),
                              tuple(f.name for f in fields if f.type == Quat))
    return plan


def _can_hold_float(tp: Any) -> bool:
    if tp is float:
        return True
    if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
        return True
    return any(_can_hold_float(a) for a in typing.get_args(tp) if a is not Ellipsis)


def _arr(x: tuple[float, ...]) -> NDArray[np.float64]:
    return np.array(x, dtype=float)
