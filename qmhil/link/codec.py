"""Sans-IO MAVLink 2 codec: one datagram in → decoded messages out, messages → bytes, with signing.

Wraps pymavlink's generated ``common`` dialect codec (never ``mavutil``). Incoming bytes are split
into frames by our own framer, one datagram at a time and with no state carried between datagrams,
so a truncated or corrupt frame can cost at most the datagram it arrived in (pymavlink's stream
parser, fed garbage, trusts a bogus length byte and swallows the frames that follow). Every frame
is then decoded by pymavlink (CRC with CRC_EXTRA, signature, payload); anything bad is counted in
:class:`CodecStats` by reason and dropped — decoding never raises.

Lean path: :meth:`MavCodec.pack` serialises a message from its fields (the arguments of pymavlink's
``<name>_encode``, same order and defaults) with one precompiled ``struct.Struct`` per message and
``fastcrc``'s MCRF4XX (= pymavlink's x25crc), without building a pymavlink object; the frame is the
one pymavlink would produce, byte for byte (MAVLink 2 trailing-zero truncation, sequence number,
signing). A codec built with ``lean=True`` decodes the frames of messages without ``char`` fields
(unsigned codecs only) into :class:`LeanMessage` objects: the same attribute names and the accessors
the consumers call (``get_msgId``, ``get_type``, ``get_srcSystem``, ``get_srcComponent``, ``get_seq``,
``get_msgbuf``, ``to_dict``); everything else goes through pymavlink. Messages with ``char`` fields (params,
STATUSTEXT) always take pymavlink's path.

Signing (MAVLink 2, :class:`SigningConfig`): outgoing frames are signed; an incoming frame is checked
by us, in the order of the MAVLink C library PX4 uses: CRC, then signature (SHA-256 of key + frame up
to the timestamp, first 48 bits), then the timestamp of its stream (link id, system, component): it
must be newer than the stream's last one (a replay or a reordered frame is dropped), and a stream seen
for the first time must be at most :data:`NEW_STREAM_WINDOW_10US` (one minute, the MAVLink rule) behind
the receiver's own timestamp. Only a frame that passes all three updates the stream's timestamp, so a
forged frame cannot poison the replay window. Unsigned frames, and frames whose signature does not
verify, are accepted only for the message ids in ``allow_unsigned_msgids`` (PX4's allow-list, see
:data:`PX4_UNSIGNED_ALLOWLIST`) and for COMMAND_LONG / COMMAND_INT carrying a command in
``allow_unsigned_commands`` (empty on an API link; the read-only commands on a GCS link, see
:data:`GCS_READONLY_COMMANDS`); everything else is dropped and counted (``unsigned_rejected``,
``bad_signature``, ``replayed``, ``stale_timestamp``). The stream table can be shared by the codecs of
one autopilot's links (``streams``), as PX4 shares it, so a frame cannot be replayed on another link.
The signing timestamp (10 µs units since 2015-01-01) is derived from the injected clock:
``timestamp_offset_10us + now_ns // 10_000``, never going backwards, and pulled up to the newest
verified timestamp received (as pymavlink does). Decoding never raises; signed frames decode on the
lean path too (the replay state is ours, not pymavlink's).
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

from fastcrc import crc16
from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "GCS_READONLY_COMMANDS",
    "GCS_READONLY_MSGIDS",
    "NEW_STREAM_WINDOW_10US",
    "PX4_UNSIGNED_ALLOWLIST",
    "complete_frames_prefix",
    "CodecStats",
    "LeanMessage",
    "MavCodec",
    "SigningConfig",
    "decode_param_value",
    "encode_param_value",
    "mavlink",
    "signing_offset_for_wall_clock",
]

_EPOCH_2015_UNIX_NS = 1_420_070_400 * 1_000_000_000
_V1 = 0xFE
_V2 = 0xFD
_SIGNED = 0x01
_SIG_LEN = 13
_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIGN_TS = struct.Struct("<BQ")
_mcrf4xx = crc16.mcrf4xx

PX4_UNSIGNED_ALLOWLIST: frozenset[int] = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
        mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
        mavlink.MAVLINK_MSG_ID_COLLISION,
    }
)
"""Messages PX4 accepts unsigned while signing is active (PX4 docs ``mavlink/message_signing.md``,
"Unsigned Message Allowlist", and ``mavlink_sign_control.cpp``). The list changed over PX4's history: the
first ``MavlinkSignControl`` had RADIO_STATUS, ADSB_VEHICLE and COLLISION (plus the ``MAV_SIGN_CFG`` modes);
HEARTBEAT was added for link discovery; the newest source keeps HEARTBEAT and RADIO_STATUS on every link
and ADSB_VEHICLE / COLLISION only on a link configured for a traffic receiver. This is the documented list."""

GCS_READONLY_MSGIDS: frozenset[int] = PX4_UNSIGNED_ALLOWLIST | frozenset(
    {
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
        mavlink.MAVLINK_MSG_ID_TIMESYNC,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
        mavlink.MAVLINK_MSG_ID_PING,
        mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
        mavlink.MAVLINK_MSG_ID_MISSION_ACK,
    }
)
"""What an unsigned ground station may send on a GCS link under the read-only policy (qmhil's, not PX4's:
PX4 enforces signing on every link): requests that read, never a message that changes the vehicle (no
PARAM_SET, SET_MODE, SET_ATTITUDE_TARGET, SETUP_SIGNING, mission upload). Commands: see
:data:`GCS_READONLY_COMMANDS`."""

GCS_READONLY_COMMANDS: frozenset[int] = frozenset(
    {
        mavlink.MAV_CMD_REQUEST_MESSAGE,
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
        mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION,
    }
)
"""COMMAND_LONG / COMMAND_INT commands accepted unsigned on a read-only GCS link: requests for messages and
telemetry rates of that link (the mock keeps intervals per link). Arming, disarming, mode changes, landing,
termination and every other command need a valid signature."""

NEW_STREAM_WINDOW_10US = 6_000_000
"""A signed stream seen for the first time is accepted only if its timestamp is at most this far (one minute,
in 10 µs units) behind the receiver's own signing timestamp (MAVLink signing guide; pymavlink and the C
library PX4 uses)."""

_COMMAND_MSGIDS = frozenset({mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT})
_COMMAND_OFFSET = 28
"""Byte offset of the uint16 ``command`` in the COMMAND_LONG and COMMAND_INT payloads (wire order)."""

Streams = dict[tuple[int, int, int], int]
"""Signing stream (link id, system id, component id) → last accepted timestamp (10 µs units)."""


def encode_param_value(value: float | int, param_type: int) -> float:
    """PARAM_VALUE/PARAM_SET float for ``value`` of ``param_type``: byte-wise for INT32 (PX4 encoding)."""
    if param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_param_value(wire_value: float, param_type: int) -> float | int:
    """Inverse of :func:`encode_param_value`."""
    if param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return int(struct.unpack("<i", struct.pack("<f", wire_value))[0])
    return float(struct.unpack("<f", struct.pack("<f", wire_value))[0])


def signing_offset_for_wall_clock(now_ns: int, unix_time_ns: int) -> int:
    """``timestamp_offset_10us`` that makes signing timestamps track the wall clock.

    ``now_ns`` is the injected clock and ``unix_time_ns`` the wall clock at the same instant
    (e.g. ``time.time_ns()`` in a socket runner). Pure: the caller reads the clocks.
    """
    return (unix_time_ns - _EPOCH_2015_UNIX_NS) // 10_000 - now_ns // 10_000


@dataclass(frozen=True)
class SigningConfig:
    secret_key: bytes
    """32-byte shared secret."""
    link_id: int = 0
    timestamp_offset_10us: int = 0
    """Added to ``now_ns // 10_000`` to form the signing timestamp (see signing_offset_for_wall_clock)."""
    allow_unsigned_msgids: frozenset[int] = PX4_UNSIGNED_ALLOWLIST
    """Message ids accepted without a valid signature (PX4's allow-list by default; empty: none)."""
    allow_unsigned_commands: frozenset[int] = frozenset()
    """COMMAND_LONG / COMMAND_INT commands accepted without a valid signature (a read-only GCS link's)."""
    sign_outgoing: bool = True

    def __post_init__(self) -> None:
        if len(self.secret_key) != 32:
            raise ValueError("MAVLink signing key must be 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError("link_id must be 0..255")


@dataclass
class CodecStats:
    """Counters of what the codec saw (mutable, owned by one codec)."""

    datagrams: int = 0
    frames_ok: int = 0
    bad_prefix: int = 0
    """Bytes that were not the start of a frame (counted per run of junk)."""
    truncated: int = 0
    bad_crc: int = 0
    bad_incompat_flags: int = 0
    bad_signature: int = 0
    """Signed frames whose signature does not verify (wrong key, forged, altered)."""
    unsigned_rejected: int = 0
    """Unsigned frames dropped because signing is enforced (not allow-listed)."""
    replayed: int = 0
    """Correctly signed frames whose timestamp is not newer than their stream's last one (replay, reorder)."""
    stale_timestamp: int = 0
    """Correctly signed frames opening a stream more than a minute behind the receiver's timestamp."""
    signed_ok: int = 0
    """Frames whose signature and timestamp verified (counted in ``frames_ok`` too)."""
    unknown_msgid: int = 0
    """Well-formed frames of messages outside the dialect (not counted in bad_total)."""
    other_errors: int = 0
    by_reason: dict[str, int] = field(default_factory=dict)

    @property
    def bad_total(self) -> int:
        return (
            self.bad_prefix
            + self.truncated
            + self.bad_crc
            + self.bad_incompat_flags
            + self.bad_signature
            + self.unsigned_rejected
            + self.replayed
            + self.stale_timestamp
            + self.other_errors
        )


class _NullFile:
    def write(self, _data: bytes) -> None:  # pragma: no cover - pymavlink needs a file object
        pass


class MavCodec:
    """MAVLink 2 encoder/decoder for one local identity (sysid, compid) on one link.

    ``streams``: the signing stream table to use (share one between the codecs of an autopilot's links);
    a fresh one by default."""

    def __init__(self, sysid: int, compid: int, *, signing: SigningConfig | None = None, lean: bool = False,
                 streams: Streams | None = None) -> None:
        if not 1 <= sysid <= 255 or not 0 <= compid <= 255:
            raise ValueError(f"invalid MAVLink identity {sysid}/{compid}")
        self.mav = mavlink.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self._dec = mavlink.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        """Decoder without a key: the signature and the replay state are checked here, before it."""
        self._dec.robust_parsing = True
        self.stats = CodecStats()
        self.streams: Streams = streams if streams is not None else {}
        self.lean = lean
        """Decode the messages of the lean table into :class:`LeanMessage`."""
        self._signing: SigningConfig | None = None
        self.set_signing(signing)

    @property
    def sysid(self) -> int:
        return int(self.mav.srcSystem)

    @property
    def compid(self) -> int:
        return int(self.mav.srcComponent)

    @property
    def signing_enabled(self) -> bool:
        return self._signing is not None

    @property
    def signing(self) -> SigningConfig | None:
        return self._signing

    def set_signing(self, signing: SigningConfig | None, initial_timestamp_10us: int | None = None) -> None:
        """Turn signing on with ``signing`` (a new key, allow-lists, link id) or off (None); the outgoing
        timestamp is raised to ``initial_timestamp_10us`` if given (SETUP_SIGNING's). Stream timestamps are
        kept (PX4 keeps them across a key change)."""
        self._signing = signing
        s = self.mav.signing
        if signing is None:
            s.secret_key = None
            s.sign_outgoing = False
        else:
            s.secret_key = signing.secret_key
            s.link_id = signing.link_id
            s.sign_outgoing = signing.sign_outgoing
        if initial_timestamp_10us is not None:
            s.timestamp = max(int(s.timestamp), int(initial_timestamp_10us))

    def encode(self, msg: mavlink.MAVLink_message, now_ns: int) -> bytes:
        """Serialise one message (signed if configured) and advance the sequence number."""
        self._advance_signing_clock(now_ns)
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def _advance_signing_clock(self, now_ns: int) -> None:
        """The outgoing signing timestamp: the injected clock's, never going backwards (if signing)."""
        cfg = self._signing
        if cfg is not None and cfg.sign_outgoing:
            signing = self.mav.signing
            signing.timestamp = max(int(signing.timestamp), cfg.timestamp_offset_10us + now_ns // 10_000)

    def pack(self, msgid: int, now_ns: int, *fields: Any) -> bytes:
        """``encode(mav.<name>_encode(*fields), now_ns)`` without the pymavlink object (same bytes)."""
        spec = _lean_spec(msgid)
        if spec is None:
            return self.encode(getattr(self.mav, spec_encoder_name(msgid))(*fields), now_ns)
        payload = spec.pack(*fields)
        payload = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2: trailing zeros dropped, ≥ 1 byte kept
        mav = self.mav
        signing = mav.signing
        sign = signing.sign_outgoing
        if sign:
            self._advance_signing_clock(now_ns)
        body = _HEADER_V2.pack(_V2, len(payload), _SIGNED if sign else 0, 0, mav.seq, mav.srcSystem,
                               mav.srcComponent, msgid & 0xFFFF, msgid >> 16) + payload
        buf = body + _CRC.pack(_mcrf4xx(body[1:] + spec.crc_extra))
        if sign:
            buf += _SIGN_TS.pack(signing.link_id, signing.timestamp)[:7]
            buf += hashlib.sha256(signing.secret_key + buf).digest()[:6]
            signing.timestamp += 1
        mav.seq = (mav.seq + 1) % 256
        return buf

    def decode_datagram(self, data: bytes, now_ns: int | None = None) -> list[Any]:
        """All valid messages in one datagram, in order. Never raises; bad frames are counted.

        pymavlink message objects, or :class:`LeanMessage` for the lean table if the codec is ``lean``.
        ``now_ns`` (the injected clock) dates the receiver's signing timestamp for the new-stream window;
        without it the last outgoing timestamp is used."""
        self.stats.datagrams += 1
        out: list[Any] = []
        view = data if type(data) is bytes else bytes(data)
        lean = self.lean
        signing = self._signing
        i, n = 0, len(view)
        while i < n:
            b = view[i]
            if b == _V2:
                if n - i < 3:
                    self._bad("truncated")
                    break
                flags = view[i + 2]
                length = 12 + view[i + 1] + (_SIG_LEN if flags & _SIGNED else 0)
            elif b == _V1:
                if n - i < 2:
                    self._bad("truncated")
                    break
                flags = 0
                length = 8 + view[i + 1]
            else:
                j = i + 1
                while j < n and view[j] not in (_V1, _V2):
                    j += 1
                self._bad("bad_prefix")
                i = j
                continue
            if n - i < length:
                self._bad("truncated")
                break
            frame = view[i : i + length]
            i += length
            verified = False
            if signing is not None:
                verdict = self._verify(signing, frame, now_ns)
                if verdict is None:
                    continue  # counted
                verified = verdict
                if not verified and flags & _SIGNED:
                    msg = self._decode_frame(bytearray(frame))  # allow-listed with a bad signature: unsigned
                    if msg is not None:
                        out.append(msg)
                    continue
            if lean and b == _V2 and not flags & ~_SIGNED:
                spec = _lean_spec(frame[7] | (frame[8] << 8) | (frame[9] << 16))
                if spec is not None:
                    msg = self._decode_lean(spec, frame, crc_checked=signing is not None)
                    if msg is not None:
                        if verified:
                            msg._signed = True
                        out.append(msg)
                    continue
            msg = self._decode_frame(bytearray(frame))
            if msg is not None:
                if verified:
                    msg._signed = True
                    msg._link_id = frame[-13]
                out.append(msg)
        return out

    # ------------------------------------------------------------------ private
    def _verify(self, cfg: SigningConfig, frame: bytes, now_ns: int | None) -> bool | None:
        """The signing verdict on one whole frame: True (signature and timestamp verified), False (not
        verified but allow-listed: use it as unsigned) or None (dropped and counted). A frame with a bad CRC
        (or of an unknown message, or with unknown incompatibility flags) is counted as such, never as a
        signing failure."""
        if frame[0] == _V2:
            flags = frame[2]
            if flags & ~_SIGNED:
                self._bad("bad_incompat_flags")
                return None
            msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
            header, trailer = 10, 2 + (_SIG_LEN if flags & _SIGNED else 0)
        else:
            flags, msgid, header, trailer = 0, frame[5], 6, 2
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None:
            self._bad("unknown_msgid")
            return None
        end = len(frame) - trailer
        if frame[end] | (frame[end + 1] << 8) != _mcrf4xx(frame[1:end] + bytes((cls.crc_extra,))):
            self._bad("bad_crc")
            return None
        if flags & _SIGNED:
            if hashlib.sha256(cfg.secret_key + frame[:-6]).digest()[:6] == frame[-6:]:
                ts = int.from_bytes(frame[-12:-6], "little")
                stream = (frame[-13], frame[5], frame[6])
                last = self.streams.get(stream)
                own = self.mav.signing
                if last is not None:
                    if ts <= last:
                        self._bad("replayed")
                        return None
                else:
                    local = int(own.timestamp)
                    if now_ns is not None:
                        local = max(local, cfg.timestamp_offset_10us + now_ns // 10_000)
                    if ts + NEW_STREAM_WINDOW_10US < local:
                        self._bad("stale_timestamp")
                        return None
                self.streams[stream] = ts
                if ts > own.timestamp:
                    own.timestamp = ts
                self.stats.signed_ok += 1
                return True
            if self._unsigned_ok(cfg, msgid, frame, header, end):
                self.stats.by_reason["bad_signature_allowlisted"] = (
                    self.stats.by_reason.get("bad_signature_allowlisted", 0) + 1)
                return False
            self._bad("bad_signature")
            return None
        if self._unsigned_ok(cfg, msgid, frame, header, end):
            return False
        self._bad("unsigned_rejected")
        return None

    @staticmethod
    def _unsigned_ok(cfg: SigningConfig, msgid: int, frame: bytes, header: int, end: int) -> bool:
        if msgid in cfg.allow_unsigned_msgids:
            return True
        if msgid in _COMMAND_MSGIDS and cfg.allow_unsigned_commands:
            cmd = (frame[header:end] + bytes(_COMMAND_OFFSET + 2))[_COMMAND_OFFSET:_COMMAND_OFFSET + 2]
            return int.from_bytes(cmd, "little") in cfg.allow_unsigned_commands
        return False

    def _decode_lean(self, spec: _LeanSpec, frame: bytes, crc_checked: bool = False) -> LeanMessage | None:
        """pymavlink's decode (CRC with CRC_EXTRA unless ``crc_checked``, zero-padded payload), lean."""
        end = len(frame) - (2 + (_SIG_LEN if frame[2] & _SIGNED else 0))
        if not crc_checked and frame[end] | (frame[end + 1] << 8) != _mcrf4xx(frame[1:end] + spec.crc_extra):
            self._bad("bad_crc")
            return None
        self.stats.frames_ok += 1
        if end - 10 >= len(spec.zeros):  # a full payload: unpacked in place
            return spec.build(frame, spec.unpack_from(frame, 10))
        return spec.build(frame, spec.unpack_from(frame[10:end] + spec.zeros))  # zero-padded to the full size

    def _decode_frame(self, frame: bytearray) -> mavlink.MAVLink_message | None:
        if frame[0] == _V2 and frame[2] & ~_SIGNED:
            self._bad("bad_incompat_flags")
            return None
        try:
            msg = self._dec.decode(frame)
        except mavlink.MAVError as err:
            text = str(getattr(err, "message", err))
            if "CRC" in text:
                self._bad("bad_crc")
            else:
                self._bad("other_errors", text)
            return None
        except (struct.error, ValueError, IndexError, TypeError) as err:
            self._bad("other_errors", type(err).__name__)
            return None
        if isinstance(msg, mavlink.MAVLink_unknown):
            self._bad("unknown_msgid")
            return None
        self.stats.frames_ok += 1
        return msg

    def _bad(self, counter: str, reason: str | None = None) -> None:
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        key = reason if reason is not None else counter
        self.stats.by_reason[key] = self.stats.by_reason.get(key, 0) + 1


class LeanMessage:
    """A decoded message of the lean table: its fields as attributes (pymavlink's names, arrays as lists)."""

    __slots__ = ("_frame", "_signed")
    msg_id: ClassVar[int] = -1
    msgname: ClassVar[str] = ""
    fieldnames: ClassVar[list[str]] = []
    _frame: bytes
    _signed: bool

    def get_msgId(self) -> int:
        return self.msg_id

    def get_type(self) -> str:
        return self.msgname

    def get_srcSystem(self) -> int:
        return self._frame[5]

    def get_srcComponent(self) -> int:
        return self._frame[6]

    def get_seq(self) -> int:
        return self._frame[4]

    def get_signed(self) -> bool:
        """True if the frame was signed and its signature and timestamp verified (a codec with a key)."""
        try:
            return self._signed
        except AttributeError:
            return False

    def get_msgbuf(self) -> bytearray:
        return bytearray(self._frame)

    def to_dict(self) -> dict[str, Any]:
        return {"mavpackettype": self.msgname, **{f: getattr(self, f) for f in self.fieldnames}}

    def __repr__(self) -> str:
        return f"{self.msgname} {self.to_dict()}"


@dataclass(frozen=True)
class _LeanSpec:
    crc_extra: bytes
    unpack_from: Callable[..., tuple[Any, ...]]
    """The payload's values from the start of a buffer at least as long as the full payload."""
    zeros: bytes
    """The full payload's length of zero bytes (pads a truncated payload)."""
    pack: Callable[..., bytes]
    """Fields in ``<name>_encode`` order (with its defaults) → the full payload, pymavlink's wire order."""
    build: Callable[[bytes, tuple[Any, ...]], LeanMessage]
    """(frame, unpacked payload) → LeanMessage."""


def spec_encoder_name(msgid: int) -> str:
    """Name of the pymavlink ``MAVLink`` method that builds message ``msgid``."""
    return f"{mavlink.mavlink_map[msgid].msgname.lower()}_encode"


@functools.cache
def _lean_spec(msgid: int) -> _LeanSpec | None:
    """The lean codec of message ``msgid``, generated from pymavlink's class metadata; ``None`` for unknown
    ids and messages with ``char`` fields (strings are left to pymavlink)."""
    cls = mavlink.mavlink_map.get(msgid)
    if cls is None or "s" in cls.unpacker.format:
        return None
    sig = inspect.signature(getattr(mavlink.MAVLink, spec_encoder_name(msgid)))
    args = [p for p in sig.parameters.values() if p.name != "self"]
    if [p.name for p in args] != list(cls.fieldnames):
        return None
    ns: dict[str, Any] = {"_S": cls.unpacker, "_cls": None, "_new": object.__new__}
    params = []
    for k, p in enumerate(args):
        if p.default is inspect.Parameter.empty:
            params.append(f"f{k}")
        else:
            ns[f"d{k}"] = p.default
            params.append(f"f{k}=d{k}")
    wire: list[str] = []
    sets: list[str] = []
    pos = 0
    for j, name in enumerate(cls.ordered_fieldnames):
        k = cls.fieldnames.index(name)
        n_arr = cls.array_lengths[j]
        if n_arr:
            wire += [f"f{k}[{e}]" for e in range(n_arr)]
            sets.append(f"    m.{name} = [{', '.join(f't[{pos + e}]' for e in range(n_arr))}]")
            pos += n_arr
        else:
            wire.append(f"f{k}")
            sets.append(f"    m.{name} = t[{pos}]")
            pos += 1
    src = (f"def pack({', '.join(params)}):\n    return _S.pack({', '.join(wire)})\n"
           "def build(frame, t):\n    m = _new(_cls)\n    m._frame = frame\n" + "\n".join(sets) + "\n    return m\n")
    lean_cls = type(f"Lean{cls.__name__[len('MAVLink_'):]}", (LeanMessage,),
                    {"__slots__": tuple(cls.fieldnames), "msg_id": msgid, "msgname": cls.msgname,
                     "fieldnames": list(cls.fieldnames)})
    ns["_cls"] = lean_cls
    exec(compile(src, f"<lean codec {cls.msgname}>", "exec"), ns)  # noqa: S102 - generated from the dialect
    return _LeanSpec(bytes([cls.crc_extra]), cls.unpacker.unpack_from, bytes(cls.unpacker.size), ns["pack"],
                     ns["build"])


def complete_frames_prefix(buf: bytes) -> int:
    """Length of the prefix of a MAVLink byte stream (TCP) that holds only complete frames and junk between
    them; the rest is an incomplete frame to keep for the next read."""
    i, n, end = 0, len(buf), 0
    while i < n:
        b = buf[i]
        if b == 0xFD:
            if n - i < 3:
                break
            length = 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)
        elif b == 0xFE:
            if n - i < 2:
                break
            length = 8 + buf[i + 1]
        else:
            i += 1
            end = i
            continue
        if n - i < length:
            break
        i += length
        end = i
    return end
