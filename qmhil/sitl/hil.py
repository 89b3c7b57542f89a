"""PX4's simulator protocol (MAVLink over TCP 4560+i), sans-IO: what the plant sends, what it gets back.

The simulator sends HIL_STATE_QUATERNION (attitude, rates, position as lat/lon/alt, velocity, acceleration)
and then HIL_SENSOR (IMU, mag, baro) for one instant; in lockstep the autopilot answers every HIL_SENSOR
with exactly one HIL_ACTUATOR_CONTROLS stamped with the same ``time_usec``. :class:`StreamFramer` cuts a
TCP byte stream into complete MAVLink frames and decodes them (a partial frame waits for more bytes).

Wire precision, as PX4 defines it: position 1e-7° (≈ 1.1 cm north, less east), altitude 1 mm,
velocity 1 cm/s, acceleration 1 mG in HIL_STATE_QUATERNION.
"""

from __future__ import annotations

import functools
import math
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from qmhil.link.codec import MavCodec, complete_frames_prefix, mavlink
from qmhil.plant.physics import VehicleSensors
from qmhil.sitl import _hil_kernel as _hk

__all__ = ["HOME", "StreamFramer", "armed", "hil_frames", "hil_messages", "load_kernel", "motor_commands"]

HOME = (47.397742, 8.545594, 488.0)
"""Home latitude, longitude (deg) and altitude AMSL (m): PX4 SITL's (and the mock's) default."""

_EARTH_R = 6_378_137.0
_G = 9.81
_FIELDS_ALL = 0x1FFF


def hil_messages(mav: Any, t_ns: int, s: VehicleSensors, home: tuple[float, float, float] = HOME) -> list[Any]:
    """HIL_STATE_QUATERNION then HIL_SENSOR for vehicle sensors ``s`` at ``t_ns`` (simulator clock)."""
    state, sensor = _hil_fields(t_ns, s, home)
    return [mav.hil_state_quaternion_encode(*state), mav.hil_sensor_encode(*sensor)]


def hil_frames(codec: MavCodec, t_ns: int, s: VehicleSensors, home: tuple[float, float, float] = HOME) -> bytes:
    """The bytes of :func:`hil_messages` encoded by ``codec`` (same frames, no pymavlink objects).

    An unsigned codec's pair comes from the compiled encoder (:mod:`qmhil.sitl._hil_kernel`: byte for byte
    the frames of the Python path, 3.0 instead of 8.3 µs a pair measured). A signing codec, arguments of
    other types (lists, int or read-only arrays, a non-float home, a non-int or out-of-range ``t_ns``) and
    values the Python path rejects or packs as non-finite floats take the Python path, the reference."""
    mav = codec.mav
    if not mav.signing.sign_outgoing and type(t_ns) is int and 0 <= t_ns <= _INT64_MAX:
        pair = _compiled_pair()
        if pair is not None:
            lat0, lon0, alt0 = home
            if home is HOME or (type(lat0) is float and type(lon0) is float and type(alt0) is float):
                out = bytearray(_hk.FRAMES_MAX)
                try:
                    n = pair(s.p_WB, s.v_WB, s.q_WB, s.omega_B, s.accel_B, t_ns, lat0, lon0, alt0, mav.seq,
                             mav.srcSystem, mav.srcComponent, out)
                except TypeError:  # not the compiled signature (only that one exists: nothing is compiled)
                    n = -1
                if n > 0:
                    mav.seq = (mav.seq + 2) % 256  # two frames, as two ``pack`` calls
                    return bytes(out[:n])
    return _python_frames(codec, t_ns, s, home)


def load_kernel() -> None:
    """Load the compiled encoder from numba's disk cache (compiling it once per machine, seconds), so that
    the first :func:`hil_frames` of a timed loop does not pay for it; otherwise it loads on first use."""
    _compiled_pair()


def _python_frames(codec: MavCodec, t_ns: int, s: VehicleSensors, home: tuple[float, float, float]) -> bytes:
    """The reference encoder: :func:`_hil_fields` and two :meth:`MavCodec.pack` calls."""
    state, sensor = _hil_fields(t_ns, s, home)
    return (codec.pack(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, t_ns, *state)
            + codec.pack(mavlink.MAVLINK_MSG_ID_HIL_SENSOR, t_ns, *sensor))


def _hil_fields(t_ns: int, s: VehicleSensors, home: tuple[float, float, float]
                ) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """The ``*_encode`` arguments of HIL_STATE_QUATERNION and HIL_SENSOR (Python scalars)."""
    lat0, lon0, alt0 = home
    p0, p1, p2 = np.asarray(s.p_WB, float).tolist()
    v0, v1, v2 = np.asarray(s.v_WB, float).tolist()
    lat = lat0 + math.degrees(p0 / _EARTH_R)
    lon = lon0 + math.degrees(p1 / (_EARTH_R * math.cos(math.radians(lat0))))
    alt = alt0 - p2
    us = int(t_ns // 1000)
    a0, a1, a2 = np.asarray(s.accel_B, float).tolist()
    g0, g1, g2 = np.asarray(s.omega_B, float).tolist()
    state = (
        us, np.asarray(s.q_WB, float).tolist(), g0, g1, g2,
        int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        _i16(v0 * 100.0), _i16(v1 * 100.0), _i16(v2 * 100.0), 0, 0,
        _i16(a0 / _G * 1000.0), _i16(a1 / _G * 1000.0), _i16(a2 / _G * 1000.0),
    )  # fmt: skip
    pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
    sensor = (
        us, a0, a1, a2, g0, g1, g2,
        0.21, 0.01, 0.43, pressure_hpa, 0.0, alt, 20.0, _FIELDS_ALL, 0,
    )  # fmt: skip
    return state, sensor


def _i16(x: float) -> int:
    """Round half to even, clipped to ±32767 (numpy's round/clip on one float; int16 wire fields)."""
    r = round(x)
    return -32767 if r < -32767 else (32767 if r > 32767 else r)


_INT64_MAX = 2**63 - 1
_KERNEL_LAYOUT = {
    _hk.MSGID_HIL_STATE_QUATERNION: ("<Q4ffffiiihhhHHhhh", 4),
    _hk.MSGID_HIL_SENSOR: ("<QfffffffffffffIB", 108),
}
"""The payload formats and CRC_EXTRA the kernel writes; pymavlink's dialect must say the same."""


@functools.cache
def _compiled_pair() -> Callable[..., int] | None:
    """:func:`qmhil.sitl._hil_kernel.hil_pair` compiled for its one signature with further compilation off
    (other argument types raise TypeError instead of compiling a variant), or None where the kernel is not
    used: ``NUMBA_DISABLE_JIT=1`` (the Python path is then the faster one), a big-endian host, or a pymavlink
    whose message layout is not the kernel's."""
    pair = _hk.hil_pair
    compile_signature = getattr(pair, "compile", None)  # absent with NUMBA_DISABLE_JIT=1
    layout = {mid: (mavlink.mavlink_map[mid].unpacker.format, mavlink.mavlink_map[mid].crc_extra)
              for mid in _KERNEL_LAYOUT}
    if compile_signature is None or sys.byteorder != "little" or layout != _KERNEL_LAYOUT:
        return None
    compile_signature(_hk.SIGNATURE)
    pair.disable_compile()
    return pair  # type: ignore[no-any-return]


def motor_commands(msg: Any, n_rotors: int = 4) -> np.ndarray:
    """The first ``n_rotors`` controls of HIL_ACTUATOR_CONTROLS as the autopilot sent them (nominally [0, 1]):
    the plant saturates what lies outside, non-finite ones to 0, at its input and counts them
    (:attr:`qmhil.plant.PlantState.inputs_saturated`, ``inputs_nonfinite``)."""
    return np.array(msg.controls[:n_rotors], dtype=float)


def armed(msg: Any) -> bool:
    return bool(int(msg.mode) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


class StreamFramer:
    """Complete MAVLink frames out of a TCP byte stream, decoded by ``codec`` (bad frames are counted)."""

    def __init__(self, codec: MavCodec, max_pending: int = 65536) -> None:
        self.codec = codec
        self._buf = b""
        self._max = max_pending

    def feed(self, data: bytes) -> list[Any]:
        buf = self._buf + bytes(data)
        cut = complete_frames_prefix(buf)
        self._buf = buf[cut:]
        if len(self._buf) > self._max:
            self._buf = b""  # junk that never completes a frame
        return self.codec.decode_datagram(buf[:cut]) if cut else []
