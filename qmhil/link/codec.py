"""Sans-IO MAVLink 2 codec: one datagram in → decoded messages out, messages → bytes, with signing.

Wraps pymavlink's generated ``common`` dialect codec (never ``mavutil``). Incoming bytes are split
into frames by our own framer, one datagram at a time and with no state carried between datagrams,
so a truncated or corrupt frame can cost at most the datagram it arrived in (pymavlink's stream
parser, fed garbage, trusts a bogus length byte and swallows the frames that follow). Every frame
is then decoded by pymavlink (CRC with CRC_EXTRA, signature, payload); anything bad is counted in
:class:`CodecStats` by reason and dropped — decoding never raises.

Signing (MAVLink 2, :class:`SigningConfig`): outgoing frames are signed; incoming frames must carry a
valid signature with a fresh timestamp, except the message ids in ``allow_unsigned_msgids`` (PX4:
HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION). The signature is checked by us *before*
pymavlink sees the frame, so a forged frame cannot advance a stream's replay timestamp. The
signing timestamp (10 µs units since 2015-01-01) is derived from the injected clock:
``timestamp_offset_10us + now_ns // 10_000``.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "complete_frames_prefix",
    "CodecStats",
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

PX4_UNSIGNED_ALLOWLIST: frozenset[int] = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
        mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
        mavlink.MAVLINK_MSG_ID_COLLISION,
    }
)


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
    """Signed frames with a wrong signature or a replayed/old timestamp."""
    unsigned_rejected: int = 0
    """Unsigned frames dropped because signing is enforced."""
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
            + self.other_errors
        )


class _NullFile:
    def write(self, _data: bytes) -> None:  # pragma: no cover - pymavlink needs a file object
        pass


class MavCodec:
    """MAVLink 2 encoder/decoder for one local identity (sysid, compid) on one link."""

    def __init__(self, sysid: int, compid: int, *, signing: SigningConfig | None = None) -> None:
        if not 1 <= sysid <= 255 or not 0 <= compid <= 255:
            raise ValueError(f"invalid MAVLink identity {sysid}/{compid}")
        self.mav = mavlink.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.stats = CodecStats()
        self._signing = signing
        if signing is not None:
            self.mav.signing.secret_key = signing.secret_key
            self.mav.signing.link_id = signing.link_id
            self.mav.signing.sign_outgoing = signing.sign_outgoing
            allowed = signing.allow_unsigned_msgids
            self.mav.signing.allow_unsigned_callback = lambda _mav, msgid: msgid in allowed

    @property
    def sysid(self) -> int:
        return int(self.mav.srcSystem)

    @property
    def compid(self) -> int:
        return int(self.mav.srcComponent)

    @property
    def signing_enabled(self) -> bool:
        return self._signing is not None

    def encode(self, msg: mavlink.MAVLink_message, now_ns: int) -> bytes:
        """Serialise one message (signed if configured) and advance the sequence number."""
        if self._signing is not None and self._signing.sign_outgoing:
            ts = self._signing.timestamp_offset_10us + now_ns // 10_000
            self.mav.signing.timestamp = max(int(self.mav.signing.timestamp), ts)
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def decode_datagram(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """All valid messages in one datagram, in order. Never raises; bad frames are counted."""
        self.stats.datagrams += 1
        out: list[mavlink.MAVLink_message] = []
        view = memoryview(bytes(data))
        i, n = 0, len(view)
        while i < n:
            b = view[i]
            if b not in (_V1, _V2):
                j = i
                while j < n and view[j] not in (_V1, _V2):
                    j += 1
                self._bad("bad_prefix")
                i = j
                continue
            if b == _V2:
                if n - i < 3:
                    self._bad("truncated")
                    break
                length = 12 + view[i + 1] + (_SIG_LEN if view[i + 2] & _SIGNED else 0)
            else:
                if n - i < 2:
                    self._bad("truncated")
                    break
                length = 8 + view[i + 1]
            if n - i < length:
                self._bad("truncated")
                break
            frame = bytearray(view[i : i + length])
            i += length
            msg = self._decode_frame(frame)
            if msg is not None:
                out.append(msg)
        return out

    # ------------------------------------------------------------------ private
    def _decode_frame(self, frame: bytearray) -> mavlink.MAVLink_message | None:
        if frame[0] == _V2 and frame[2] & ~_SIGNED:
            self._bad("bad_incompat_flags")
            return None
        if self._signing is not None and frame[0] == _V2 and frame[2] & _SIGNED:
            digest = hashlib.sha256(self._signing.secret_key + bytes(frame[:-6])).digest()[:6]
            if digest != bytes(frame[-6:]):
                msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
                if msgid not in self._signing.allow_unsigned_msgids:
                    self._bad("bad_signature")
                    return None
        elif self._signing is not None:
            msgid = (frame[7] | (frame[8] << 8) | (frame[9] << 16)) if frame[0] == _V2 else frame[5]
            if msgid not in self._signing.allow_unsigned_msgids:
                self._bad("unsigned_rejected")
                return None
        try:
            msg = self.mav.decode(frame)
        except mavlink.MAVError as err:
            text = str(getattr(err, "message", err))
            if "CRC" in text:
                self._bad("bad_crc")
            elif "signature" in text:
                self._bad("bad_signature")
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
