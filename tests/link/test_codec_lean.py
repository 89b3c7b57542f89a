"""The lean MAVLink path against pymavlink (the reference codec): the same bytes out, the same fields in."""

from __future__ import annotations

import math
import random
from typing import Any

import pytest

from qmhil.link.codec import LeanMessage, MavCodec, SigningConfig, mavlink

HOT = [
    "HIL_STATE_QUATERNION", "HIL_SENSOR", "HIL_ACTUATOR_CONTROLS", "SET_ATTITUDE_TARGET", "ATTITUDE_QUATERNION",
    "LOCAL_POSITION_NED", "ATTITUDE", "HIGHRES_IMU", "ATTITUDE_TARGET", "ALTITUDE", "HEARTBEAT", "TIMESYNC",
    "SYS_STATUS", "EXTENDED_SYS_STATE", "COMMAND_LONG", "COMMAND_ACK", "HOME_POSITION", "AUTOPILOT_VERSION",
]  # fmt: skip
_INT_RANGE = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767), "I": (0, 2**32 - 1),
              "i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1), "q": (-(2**63), 2**63 - 1)}  # fmt: skip


def _wire_types(fmt: str) -> list[str]:
    out: list[str] = []
    count = ""
    for c in fmt[1:]:
        if c.isdigit():
            count += c
        else:
            out += [c] * int(count or 1)
            count = ""
    return out


def _value(rng: random.Random, ch: str) -> Any:
    r = rng.random()
    if ch in "fd":
        if r < 0.15:
            return 0.0
        if r < 0.2:
            return rng.choice([math.nan, math.inf, -math.inf, -0.0])
        return rng.uniform(-1e3, 1e3) * 10 ** rng.randint(-6, 3)
    lo, hi = _INT_RANGE[ch]
    return 0 if r < 0.3 else hi if r < 0.4 else rng.randint(lo, hi)


def _random_fields(rng: random.Random, cls: Any) -> list[Any]:
    types = _wire_types(cls.unpacker.format)
    values: dict[str, Any] = {}
    pos = 0
    for j, name in enumerate(cls.ordered_fieldnames):
        n = cls.array_lengths[j]
        if n:
            values[name] = [_value(rng, types[pos + e]) for e in range(n)]
            pos += n
        else:
            values[name] = _value(rng, types[pos])
            pos += 1
    if rng.random() < 0.3:  # trailing zeros: MAVLink 2 truncates them
        for name in cls.fieldnames[-3:]:
            values[name] = [0] * len(values[name]) if isinstance(values[name], list) else 0
    return [values[n] for n in cls.fieldnames]


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return bool(a == b) and type(a) is type(b)


def _damage(rng: random.Random, frame: bytes) -> bytes:
    r = rng.random()
    if r < 0.1:
        return frame[: rng.randint(0, len(frame) - 1)]  # truncated
    if r < 0.2:
        b = bytearray(frame)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)  # one bit flipped
        return bytes(b)
    if r < 0.25:
        return b"\x01\x02" + frame + frame  # junk, then two frames
    return frame


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("name", HOT)
def test_lean_frames_match_pymavlink(name: str, signed: bool) -> None:
    rng = random.Random(f"{name}-{signed}")
    signing = SigningConfig(bytes(range(32)), link_id=7, timestamp_offset_10us=123_456) if signed else None
    ref_enc, lean_enc = MavCodec(3, 1, signing=signing), MavCodec(3, 1, signing=signing)
    ref_dec, lean_dec = MavCodec(9, 9), MavCodec(9, 9, lean=True)
    msgid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    cls = mavlink.mavlink_map[msgid]
    for _ in range(300):
        fields = _random_fields(rng, cls)
        now = rng.randint(0, 10**13)
        ref = ref_enc.encode(getattr(ref_enc.mav, f"{name.lower()}_encode")(*fields), now)
        assert lean_enc.pack(msgid, now, *fields) == ref
        assert (lean_enc.mav.seq, lean_enc.mav.signing.timestamp) == (ref_enc.mav.seq, ref_enc.mav.signing.timestamp)
        data = _damage(rng, ref)
        got_ref, got_lean = ref_dec.decode_datagram(data), lean_dec.decode_datagram(data)
        assert len(got_ref) == len(got_lean)
        for a, b in zip(got_ref, got_lean, strict=True):
            assert isinstance(b, LeanMessage)
            assert (a.get_msgId(), a.get_type(), a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (
                b.get_msgId(), b.get_type(), b.get_srcSystem(), b.get_srcComponent(), b.get_seq())
            assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
            for f in cls.fieldnames:
                assert _same(getattr(a, f), getattr(b, f)), f
        assert ref_dec.stats == lean_dec.stats  # bad frames counted alike (truncated, bad CRC, junk)


def test_string_messages_stay_on_pymavlink() -> None:
    enc = MavCodec(1, 1)
    frame = enc.pack(mavlink.MAVLINK_MSG_ID_STATUSTEXT, 0, 4, b"hello")
    (msg,) = MavCodec(2, 2, lean=True).decode_datagram(frame)
    assert not isinstance(msg, LeanMessage) and msg.text == "hello"


def test_signed_frames_decode_lean_with_their_verdict() -> None:
    """A signing codec decodes on the lean path too (the replay state is the codec's): same fields as
    pymavlink's, and ``get_signed`` says the signature verified."""
    key = SigningConfig(bytes(range(32)), timestamp_offset_10us=5_000)
    enc = MavCodec(3, 1, signing=key)
    frame = enc.pack(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 10_000, 7, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3)
    lean, ref = MavCodec(9, 9, signing=key, lean=True), MavCodec(9, 9, signing=key)
    (a,), (b,) = ref.decode_datagram(frame, 10_000), lean.decode_datagram(frame, 10_000)
    assert isinstance(b, LeanMessage) and not isinstance(a, LeanMessage)
    assert a.get_signed() and b.get_signed()
    assert (a.time_boot_ms, a.rollspeed, a.yawspeed) == (b.time_boot_ms, b.rollspeed, b.yawspeed)
    (u,) = MavCodec(9, 9, lean=True).decode_datagram(frame)  # no key: decoded, not verified
    assert not u.get_signed()
