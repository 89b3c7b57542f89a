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
:class:`MavlinkBusTap` is an :class:`~qmhil.link.AgentLink` tap that publishes each message on the bus
(the SITL agent process), where the recorder stores it unchanged on its channel.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as _dialect

from qmhil.recording.jsonschema import INT, NUM, STR, obj
from qmhil.recording.writer import TopicSpec, encode

__all__ = ["DIRECTIONS", "MavlinkBusTap", "mavlink_fields", "mavlink_spec", "mavlink_topic", "parse_mavlink_topic",
           "zenoh_put"]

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
    unpacker: struct.Struct
    fields: tuple[_Field, ...]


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
def mavlink_spec(name: str, *, stamp: bool = True) -> TopicSpec | None:
    """The channel spec of message ``name`` (``None`` if the dialect has no such message).

    ``stamp``: the writer prepends ``t_ns`` (``qmhil run``); the SITL recorder stores the bus payload, which
    carries it already.
    """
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
    return TopicSpec(f"mavlink.{name}", schema, stamp=stamp)


def mavlink_fields(msg: Any, t_link_ns: int) -> dict[str, Any]:
    """The recorded payload (without ``t_ns``) of a packed or decoded pymavlink message."""
    plan = _plan(msg.msgname)
    buf = msg.get_msgbuf()
    if buf[0] == 0xFD:
        payload = bytes(buf[10 : 10 + buf[1]])
    else:
        payload = bytes(buf[6 : 6 + buf[1]])
    size = plan.unpacker.size
    values = plan.unpacker.unpack(payload.ljust(size, b"\0")[:size])
    out: dict[str, Any] = {"t_link_ns": int(t_link_ns), "mav_seq": msg.get_seq(), "mav_sysid": msg.get_srcSystem(),
                           "mav_compid": msg.get_srcComponent()}
    for f in plan.fields:
        if f.kind == "scalar":
            out[f.name] = values[f.start]
        elif f.kind == "str":
            out[f.name] = values[f.start].split(b"\0", 1)[0].decode("utf-8", "replace")
        else:
            out[f.name] = list(values[f.start : f.start + f.length])
    return out


class MavlinkBusTap:
    """``AgentLink`` tap publishing each message as ``put(key, json_bytes)`` on ``<prefix>/vehicle/<i>/mavlink/…``,
    stamped ``t_ns`` = the link's time (the SITL agent's shared clock).

    ``put`` may be set later (once the bus is open); until then messages are counted in ``dropped``.
    """

    def __init__(self, put: Callable[[str, bytes], None] | None, prefix: str, vehicle: int) -> None:
        self.put = put
        self._prefix = prefix.rstrip("/")
        self._vehicle = vehicle
        self._keys: dict[tuple[str, int], str] = {}
        self.sent = 0
        self.dropped = 0

    def __call__(self, direction: str, msg: Any, now_ns: int) -> None:
        put = self.put
        if put is None:
            self.dropped += 1
            return
        mid = msg.get_msgId()
        key = self._keys.get((direction, mid))
        if key is None:
            key = f"{self._prefix}/{mavlink_topic(self._vehicle, direction, msg.get_type())}"
            self._keys[(direction, mid)] = key
        put(key, encode({"t_ns": int(now_ns), **mavlink_fields(msg, now_ns)}))
        self.sent += 1


def zenoh_put(session: Any) -> Callable[[str, bytes], None]:
    """``put(key, data)`` on a Zenoh session: DATA_LOW priority, dropped under congestion (never blocks).

    Each key gets a declared publisher on its first message (a ``session.put`` per message costs several
    times a declared publisher's put); the keys are one per message type and direction, a few dozen."""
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
    return _Plan(cls.unpacker, tuple(fields))
