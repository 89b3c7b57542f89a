"""MAVLink messages in a recording: one channel per vehicle, direction and message name, decoded fields, a JSON
Schema per message name (DESIGN §5, issue 4 item 1).

Topic ``vehicle/<i>/mavlink/<tx|rx>/<NAME>`` (SITL: under ``qmhil/<team>/``), seen from the agent's side of
its link to autopilot ``i``: ``tx`` what the agent sent, ``rx`` what it received. Schema name
``mavlink.<NAME>`` (e.g. ``mavlink.SET_ATTITUDE_TARGET``), built from pymavlink's ``common`` dialect
definition of the message. Payload::

    t_ns        publish time: in ``qmhil run`` scenario time (0 for the pre-roll's messages), in SITL the
                shared (simulator) clock
    t_link_ns   the link's own clock when the message was sent or received (ns since the link started)
    mav_seq, mav_sysid, mav_compid   the MAVLink header
    <fields>    every field of the message (extensions included) as it was on the wire: floats as float32
                values (NaN → null), char arrays as strings, arrays as lists

The values come from the frame's payload bytes (the same unpacking pymavlink's decoder does), so a sent
message is recorded as the receiver decodes it, not as the Python floats it was built from.

SITL: :class:`MavlinkBusTap` is an :class:`~qmhil.link.AgentLink` tap in the agent process. It keeps each
message's frame as it was on the wire and publishes the frames of one agent tick as one bus message,
:class:`MavlinkFrames` on ``vehicle/<i>/mavlink`` (one Zenoh message per tick instead of one per MAVLink
message: per-message bus costs were a fifth of a 6-vehicle team's CPU). The recorder decodes each frame with
:func:`frame_fields` onto the channel above, so the recording is the same as if every message had been
published on its own.
"""

from __future__ import annotations

import functools
import operator
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgspec
from pymavlink.dialects.v20 import common as _dialect

from qmhil.recording.jsonschema import INT, NUM, STR, obj
from qmhil.recording.writer import TopicSpec

__all__ = ["DIRECTIONS", "FRAMES_VERSION", "MavlinkBusTap", "MavlinkFrames", "decode_frames", "frame_fields",
           "mavlink_spec", "mavlink_topic", "parse_mavlink_topic", "zenoh_put"]

DIRECTIONS = {"tx": "agent → autopilot", "rx": "autopilot → agent"}
_HEADER = ("t_link_ns", "mav_seq", "mav_sysid", "mav_compid")
_FLOATS = frozenset({"float", "double"})


@dataclass(frozen=True)
class _Field:
    name: str
    start: int
    """Index of the field's first value in the class unpacker's flat tuple."""
    length: int
    """Values in the tuple (1 for a scalar or a char array)."""
    kind: str
    """``"str"`` (char array), ``"list"`` (numeric array) or ``"scalar"``."""


@dataclass(frozen=True)
class _Plan:
    """How a message's payload becomes its recorded fields (in the dialect's declaration order)."""

    name: str
    unpack_from: Callable[..., tuple[Any, ...]]
    """The payload's flat values (wire order) from a buffer at least as long as the full payload."""
    zeros: bytes
    """The full payload's length of zero bytes (restores MAVLink 2's truncated trailing zeros)."""
    fields: tuple[_Field, ...]
    names: tuple[str, ...]
    """Every field's name, declaration order."""
    firsts: Callable[[tuple[Any, ...]], tuple[Any, ...]]
    """Flat values → each field's first value, declaration order (a scalar's value)."""
    arrays: tuple[_Field, ...]
    """The fields that are not scalars, set after the first values."""


def mavlink_topic(vehicle: int, direction: str, name: str) -> str:
    """``vehicle/<i>/mavlink/<direction>/<NAME>`` (no leading ``/``, no team prefix)."""
    return f"vehicle/{int(vehicle)}/mavlink/{direction}/{name}"


def parse_mavlink_topic(topic: str) -> tuple[int, str, str] | None:
    """(vehicle, direction, message name) of a MAVLink topic (a team prefix ``qmhil/<team>/`` is allowed)."""
    parts = topic.strip("/").split("/")
    if len(parts) >= 2 and parts[0] == "qmhil":
        parts = parts[2:]
    if (len(parts) == 5 and parts[0] == "vehicle" and parts[1].isdigit() and parts[2] == "mavlink"
            and parts[3] in DIRECTIONS and _class_of(parts[4]) is not None):
        return int(parts[1]), parts[3], parts[4]
    return None


@functools.cache
def mavlink_spec(name: str) -> TopicSpec | None:
    """The channel spec of message ``name`` (``None`` if the dialect has no such message); the writer prepends
    ``t_ns``."""
    cls = _class_of(name)
    if cls is None:
        return None
    props: dict[str, dict[str, Any]] = {
        "t_ns": INT | {"description": "publish time, ns"},
        "t_link_ns": INT | {"description": "the link's clock when sent/received, ns"},
        "mav_seq": INT, "mav_sysid": INT, "mav_compid": INT,
    }  # fmt: skip
    units = getattr(cls, "fieldunits_by_name", {})
    enums = getattr(cls, "fieldenums_by_name", {})
    for f, ftype in zip(_plan(name).fields, cls.fieldtypes, strict=True):
        item = NUM if ftype in _FLOATS else INT
        desc = " ".join(x for x in (ftype, units.get(f.name, ""), enums.get(f.name, "")) if x)
        if f.kind == "str":
            s: dict[str, Any] = STR | {"description": desc}
        elif f.kind == "list":
            s = {"type": "array", "items": item, "minItems": f.length, "maxItems": f.length, "description": desc}
        else:
            s = item | {"description": desc}
        props[f.name] = s
    schema = obj(props, title=f"mavlink.{name}", desc=f"MAVLink {name} (id {cls.id}), decoded from the wire")
    return TopicSpec(f"mavlink.{name}", schema)


def frame_fields(frame: bytes | bytearray, t_link_ns: int) -> tuple[str, dict[str, Any]]:
    """(message name, recorded payload without ``t_ns``) of one MAVLink 1 or 2 frame as it was on the wire.

    The header gives seq, system and component; the payload is unpacked as pymavlink's decoder does (MAVLink 2's
    trailing zeros restored). No CRC check: the frames come from the link, which checked the received ones.
    ``ValueError`` for bytes that are not a whole frame of a message of the dialect."""
    n = len(frame)
    if n >= 12 and frame[0] == 0xFD:
        length, seq, sysid, compid, id_low, id_high = _V2_HEADER.unpack_from(frame)
        msgid = id_low | id_high << 16
        start = 10
    elif n >= 8 and frame[0] == 0xFE:
        length, seq, sysid, compid, msgid = frame[1], frame[2], frame[3], frame[4], frame[5]
        start = 6
    else:
        raise ValueError(f"not a MAVLink frame ({n} bytes, magic {frame[0] if n else None!r})")
    if start + length + 2 > n:
        raise ValueError(f"truncated MAVLink frame: {n} bytes, payload length {length}")
    try:
        plan = _PLANS[msgid]
    except KeyError:
        plan = _PLANS[msgid] = _plan_of_id(msgid)
    if plan is None:
        raise ValueError(f"MAVLink message id {msgid} is not in the dialect")
    values = plan.unpack_from(frame[start : start + length] + plan.zeros)  # zero-padded to the full size
    out: dict[str, Any] = {"t_link_ns": int(t_link_ns), "mav_seq": seq, "mav_sysid": sysid, "mav_compid": compid}
    # every key in order; the arrays' first values are replaced below
    out.update(zip(plan.names, plan.firsts(values), strict=True))
    for f in plan.arrays:
        if f.kind == "str":
            out[f.name] = values[f.start].split(b"\0", 1)[0].decode("utf-8", "replace")
        else:
            out[f.name] = list(values[f.start : f.start + f.length])
    return plan.name, out


FRAMES_VERSION = 1


class MavlinkFrames(msgspec.Struct, forbid_unknown_fields=True):
    """Bus message ``vehicle/<i>/mavlink``: the MAVLink frames of agent ``vehicle``'s link since its last one.

    JSON on the wire: ``frames`` is a list of ``[direction, t_link_ns, frame]`` with ``direction`` ``"tx"`` or
    ``"rx"``, ``t_link_ns`` the link's time when the frame was sent or received (the SITL agent's shared clock)
    and ``frame`` the frame's bytes, base64 (msgspec's JSON encoding of bytes)."""

    v: int
    t_ns: int
    seq: int
    vehicle: int
    frames: list[tuple[str, int, bytes]]


_FRAMES_ENCODER = msgspec.json.Encoder()
_FRAMES_DECODER = msgspec.json.Decoder(MavlinkFrames)


def decode_frames(data: bytes) -> MavlinkFrames:
    """A :class:`MavlinkFrames` from its bus bytes; ``ValueError`` naming what is wrong (not JSON, a missing or
    mistyped field, another version, an unknown direction)."""
    try:
        msg = _FRAMES_DECODER.decode(data)
    except msgspec.DecodeError as e:  # ValidationError included
        raise ValueError(f"not a MavlinkFrames message: {e}") from None
    if msg.v != FRAMES_VERSION:
        raise ValueError(f"MavlinkFrames version {msg.v}, expected {FRAMES_VERSION}")
    for d, _t, _f in msg.frames:
        if d not in DIRECTIONS:
            raise ValueError(f"MavlinkFrames: direction {d!r}, expected one of {', '.join(DIRECTIONS)}")
    return msg


class MavlinkBusTap:
    """``AgentLink`` tap that keeps each frame and publishes them in batches as :class:`MavlinkFrames`
    with ``put(key, json_bytes)`` on ``<prefix>/vehicle/<i>/mavlink``.

    The owner calls :meth:`flush` once per tick (and with ``older_than_s`` when idle, so a quiet link's frames
    still leave). ``put`` may be set later (once the bus is open); until then messages are counted in
    ``dropped``. More than ``max_pending`` frames waiting are flushed at once."""

    def __init__(self, put: Callable[[str, bytes], None] | None, prefix: str, vehicle: int, *,
                 max_pending: int = 64) -> None:
        self.put = put
        self.key = f"{prefix.rstrip('/')}/vehicle/{int(vehicle)}/mavlink"
        self._vehicle = int(vehicle)
        self._max_pending = max_pending
        self._pending: list[tuple[str, int, bytes]] = []
        self._oldest_mono = 0.0
        self.seq = 0
        self.sent = 0
        """Frames published."""
        self.batches = 0
        self.dropped = 0

    def __call__(self, direction: str, frame: bytes, now_ns: int) -> None:
        if self.put is None:
            self.dropped += 1
            return
        if not self._pending:
            self._oldest_mono = time.monotonic()
        self._pending.append((direction, int(now_ns), frame))
        if len(self._pending) >= self._max_pending:
            self.flush(int(now_ns))

    def flush(self, t_ns: int, older_than_s: float = 0.0) -> None:
        """Publish the waiting frames as one message stamped ``t_ns`` (if any wait, and, with ``older_than_s``,
        only once the oldest has waited that long, wall clock)."""
        put = self.put
        if not self._pending or put is None:
            return
        if older_than_s > 0 and time.monotonic() - self._oldest_mono < older_than_s:
            return
        frames, self._pending = self._pending, []
        put(self.key, _FRAMES_ENCODER.encode(MavlinkFrames(FRAMES_VERSION, int(t_ns), self.seq, self._vehicle, frames)))
        self.seq += 1
        self.batches += 1
        self.sent += len(frames)


def zenoh_put(session: Any) -> Callable[[str, bytes], None]:
    """``put(key, data)`` on a Zenoh session: DATA_LOW priority, dropped under congestion (never blocks).

    Each key gets a declared publisher on its first message (a ``session.put`` per message costs several
    times a declared publisher's put)."""
    import zenoh

    cc, prio = zenoh.CongestionControl.DROP, zenoh.Priority.DATA_LOW
    pubs: dict[str, Any] = {}

    def put(key: str, data: bytes) -> None:
        pub = pubs.get(key)
        if pub is None:
            pub = pubs[key] = session.declare_publisher(key, congestion_control=cc, priority=prio)
        pub.put(data)

    return put


# ---------------------------------------------------------------------------------------------- private
@functools.cache
def _class_of(name: str) -> Any:
    mid = getattr(_dialect, f"MAVLINK_MSG_ID_{name}", None)
    return _dialect.mavlink_map.get(mid) if isinstance(mid, int) else None


_V2_HEADER = struct.Struct("<xBxxBBBHB")
"""MAVLink 2 header: payload length, seq, sysid, compid, message id (low 16 bits, high 8 bits)."""
_PLANS: dict[int, _Plan | None] = {}
"""Message id → its plan (``None``: not in the dialect), filled as ids are seen."""


def _plan_of_id(msgid: int) -> _Plan | None:
    cls = _dialect.mavlink_map.get(msgid)
    return None if cls is None else _plan(cls.msgname)


@functools.cache
def _plan(name: str) -> _Plan:
    cls = _class_of(name)
    fields = []
    for i, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
        if name in _HEADER or name == "t_ns":
            raise ValueError(f"MAVLink {cls.msgname}.{name} collides with a recording header field")
        order = cls.orders[i]
        length = cls.lengths[order]
        start = sum(cls.lengths[:order])
        kind = "str" if ftype == "char" else ("list" if cls.array_lengths[order] else "scalar")
        fields.append(_Field(name, start, length, kind))
    starts = [f.start for f in fields]
    pick = operator.itemgetter(*starts)
    firsts = pick if len(starts) > 1 else (lambda values: (pick(values),))  # itemgetter of one index: no tuple
    return _Plan(cls.msgname, cls.unpacker.unpack_from, bytes(cls.unpacker.size), tuple(fields),
                 tuple(f.name for f in fields), firsts, tuple(f for f in fields if f.kind != "scalar"))
