"""Compiled HIL encoder: the plant's HIL_STATE_QUATERNION + HIL_SENSOR pair as MAVLink 2 bytes, in numba.

Every lockstep tick the plant encodes two frames per vehicle. In Python that is ~30 scalar conversions,
two ``struct`` packs, two CRCs and the header bookkeeping (≈ 8 µs a pair); here it is one compiled call.
:func:`hil_pair` does what :func:`qmhil.sitl.hil._hil_fields` followed by two unsigned
:meth:`qmhil.link.codec.MavCodec.pack` calls do, with the same arithmetic in the same order, so the
bytes are the same:

* ``round`` is half-to-even and so is ``np.rint``; float fields are float64 → float32 round-to-nearest
  (what ``struct``'s ``'f'`` does); the degree/radian factors are CPython's ``math.degrees`` ones;
* payloads in pymavlink's wire order (:mod:`qmhil.sitl.hil` checks its ``unpacker.format`` and CRC_EXTRA
  before it uses the kernel),
  trailing zeros dropped with at least one byte kept, the X.25 (MCRF4XX) CRC over the frame after its
  magic byte followed by the message's CRC_EXTRA.

Where the Python path would raise (a non-finite value, an integer field out of range, an altitude whose
pressure formula goes complex, a float beyond float32) or pack a non-finite float, the kernel writes nothing
and returns −1: the caller then runs the Python path, so the behaviour there, exception type included,
stays the reference's. Both plants stop on a non-finite state before they encode it (the in-process runner's
``state_is_sane``, the SITL plant's ``_state_finite``), so this is the exceptional path, not a hot one.
The constants (earth radius, g, the barometric formula) are the reference's; the byte-identity test guards
them.

Little-endian hosts only (the payload is built through typed views); the caller checks.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numpy.typing import NDArray

__all__ = ["FRAMES_MAX", "MSGID_HIL_SENSOR", "MSGID_HIL_STATE_QUATERNION", "SIGNATURE", "hil_pair"]

MSGID_HIL_STATE_QUATERNION = 115
MSGID_HIL_SENSOR = 107
_CRC_EXTRA_STATE = 4
_CRC_EXTRA_SENSOR = 108
_LEN_STATE = 64
"""HIL_STATE_QUATERNION payload: time_usec Q, attitude_quaternion 4f, rates 3f, lat lon alt 3i, velocity 3h,
ind/true airspeed 2H, acceleration 3h."""
_LEN_SENSOR = 65
"""HIL_SENSOR payload: time_usec Q, 13 f (acc, gyro, mag, abs/diff pressure, pressure_alt, temperature),
fields_updated I, id B (extension)."""
FRAMES_MAX = 2 * 12 + _LEN_STATE + _LEN_SENSOR
"""Bytes of the pair with nothing truncated (header 10 + CRC 2 per frame)."""

_EARTH_R = 6_378_137.0
_G = 9.81
_FIELDS_ALL = 0x1FFF
_RAD_TO_DEG = 180.0 / math.pi  # CPython's math.degrees factor (180.0 / Py_MATH_PI), and radians' below
_DEG_TO_RAD = math.pi / 180.0
_I16_MAX = 32767.0
_I32_MIN = -2147483648.0
_I32_MAX = 2147483647.0

Arr = NDArray[np.float64]


@njit(cache=True, error_model="numpy")
def hil_pair(p_WB: Arr, v_WB: Arr, q_WB: Arr, omega_B: Arr, accel_B: Arr, t_ns: int, lat0: float, lon0: float,
             alt0: float, seq: int, sysid: int, compid: int, out: bytearray) -> int:
    """Both frames into ``out`` (≥ :data:`FRAMES_MAX` bytes); their total length, or −1 (nothing usable
    written) where the Python path must decide. The first frame carries ``seq``, the second ``seq + 1``."""
    if (p_WB.size != 3 or v_WB.size != 3 or q_WB.size != 4 or omega_B.size != 3 or accel_B.size != 3
            or t_ns < 0 or not (0 <= seq <= 255 and 0 <= sysid <= 255 and 0 <= compid <= 255)):
        return -1
    p0, p1, p2 = p_WB[0], p_WB[1], p_WB[2]
    g0, g1, g2 = omega_B[0], omega_B[1], omega_B[2]
    a0, a1, a2 = accel_B[0], accel_B[1], accel_B[2]
    lat = lat0 + (p0 / _EARTH_R) * _RAD_TO_DEG
    lon = lon0 + (p1 / (_EARTH_R * math.cos(lat0 * _DEG_TO_RAD))) * _RAD_TO_DEG
    alt = alt0 - p2
    base = 1.0 - 2.25577e-5 * alt
    if not base > 0.0:  # ≤ 0 (or NaN): Python's ** gives 0.0, a complex number or NaN; its path decides
        return -1
    pressure_hpa = 1013.25 * base**5.25588

    q0, q1, q2, q3 = q_WB[0], q_WB[1], q_WB[2], q_WB[3]
    if not (_f32_ok(q0) and _f32_ok(q1) and _f32_ok(q2) and _f32_ok(q3) and _f32_ok(g0) and _f32_ok(g1)
            and _f32_ok(g2) and _f32_ok(a0) and _f32_ok(a1) and _f32_ok(a2) and _f32_ok(pressure_hpa)
            and _f32_ok(alt)):
        return -1
    ilat, ilon, ialt = np.rint(lat * 1e7), np.rint(lon * 1e7), np.rint(alt * 1000.0)
    if not (_I32_MIN <= ilat <= _I32_MAX and _I32_MIN <= ilon <= _I32_MAX and _I32_MIN <= ialt <= _I32_MAX):
        return -1  # NaN fails this too
    vx, vy, vz = v_WB[0] * 100.0, v_WB[1] * 100.0, v_WB[2] * 100.0
    ax, ay, az = a0 / _G * 1000.0, a1 / _G * 1000.0, a2 / _G * 1000.0
    if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz) and math.isfinite(ax)
            and math.isfinite(ay) and math.isfinite(az)):
        return -1
    us = t_ns // 1000

    # HIL_STATE_QUATERNION, built in an aligned scratch payload and viewed per field type
    w = np.zeros(9, np.uint64)  # 72 bytes ≥ either payload
    b = w.view(np.uint8)
    u32 = w.view(np.uint32)
    f32 = w.view(np.float32)
    i32 = w.view(np.int32)
    i16 = w.view(np.int16)
    w[0] = us
    f32[2], f32[3], f32[4], f32[5] = q0, q1, q2, q3
    f32[6], f32[7], f32[8] = g0, g1, g2  # rollspeed, pitchspeed, yawspeed
    i32[9], i32[10], i32[11] = ilat, ilon, ialt
    i16[24], i16[25], i16[26] = _i16(vx), _i16(vy), _i16(vz)  # 27, 28: ind/true airspeed = 0
    i16[29], i16[30], i16[31] = _i16(ax), _i16(ay), _i16(az)
    n = _frame(b, _LEN_STATE, MSGID_HIL_STATE_QUATERNION, _CRC_EXTRA_STATE, seq, sysid, compid, out, 0)

    # HIL_SENSOR
    w[:] = 0
    w[0] = us
    f32[2], f32[3], f32[4] = a0, a1, a2
    f32[5], f32[6], f32[7] = g0, g1, g2
    f32[8], f32[9], f32[10] = 0.21, 0.01, 0.43  # mag, gauss
    f32[11], f32[12], f32[13], f32[14] = pressure_hpa, 0.0, alt, 20.0
    u32[15] = _FIELDS_ALL  # byte 64 (id) stays 0
    return _frame(b, _LEN_SENSOR, MSGID_HIL_SENSOR, _CRC_EXTRA_SENSOR, (seq + 1) % 256, sysid, compid, out, n)


@njit(cache=True, error_model="numpy")
def _frame(payload: NDArray[np.uint8], size: int, msgid: int, crc_extra: int, seq: int, sysid: int, compid: int,
           out: bytearray, at: int) -> int:
    """One unsigned MAVLink 2 frame of ``payload[:size]`` written at ``out[at:]``; the offset after it."""
    n = size
    while n > 1 and payload[n - 1] == 0:  # trailing zeros dropped, ≥ 1 byte kept
        n -= 1
    out[at] = 0xFD
    out[at + 1] = n
    out[at + 2] = 0  # incompat flags: unsigned
    out[at + 3] = 0
    out[at + 4] = seq
    out[at + 5] = sysid
    out[at + 6] = compid
    out[at + 7] = msgid & 0xFF
    out[at + 8] = (msgid >> 8) & 0xFF
    out[at + 9] = msgid >> 16
    for k in range(n):
        out[at + 10 + k] = payload[k]
    crc = 0xFFFF
    for k in range(at + 1, at + 10 + n):
        crc = _crc_step(crc, out[k])
    crc = _crc_step(crc, crc_extra)
    out[at + 10 + n] = crc & 0xFF
    out[at + 11 + n] = crc >> 8
    return at + 12 + n


@njit(cache=True, error_model="numpy")
def _f32_ok(x: float) -> bool:
    """``x`` finite and finite as float32 (``struct``'s ``'f'`` raises OverflowError when only the latter
    fails; a non-finite value is left to the Python path)."""
    return math.isfinite(x) and not math.isinf(np.float32(x))


@njit(cache=True, error_model="numpy")
def _i16(x: float) -> float:
    """Round half to even, clipped to ±32767 (:func:`qmhil.sitl.hil._i16` of a finite float)."""
    return min(max(np.rint(x), -_I16_MAX), _I16_MAX)


@njit(cache=True, error_model="numpy")
def _crc_step(crc: int, byte: int) -> int:
    """One byte into MAVLink's X.25 checksum (CRC-16/MCRF4XX, reflected polynomial 0x8408)."""
    t = (byte ^ crc) & 0xFF
    t = (t ^ (t << 4)) & 0xFF
    return ((crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF


_F1 = types.float64[::1]
SIGNATURE = (_F1, _F1, _F1, _F1, _F1, types.int64, types.float64, types.float64, types.float64, types.int64,
             types.int64, types.int64, types.ByteArray(types.uint8, 1, "C"))
"""The one signature :func:`hil_pair` is compiled for (C-contiguous float64 sensor arrays, a bytearray out)."""
