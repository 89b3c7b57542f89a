"""The compiled HIL encoder against the Python reference: the same bytes, the same sequence numbers, the same
exceptions (``hil_frames`` falls back to the reference wherever the kernel declines)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from qmhil.link.codec import MavCodec, SigningConfig
from qmhil.link.codec import mavlink as M
from qmhil.plant.physics import VehicleSensors
from qmhil.sitl import _hil_kernel as hk
from qmhil.sitl.hil import HOME, _compiled_pair, _python_frames, hil_frames

_JIT = os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")


def _sensors(p: object, v: object, q: object, w: object, a: object, t_ns: int = 0) -> VehicleSensors:
    z = np.zeros(2)
    return VehicleSensors(t_ns, q, w, a, p, v, z, z, np.zeros(3))  # type: ignore[arg-type]


def _random_sample(rng: np.random.Generator, k: int) -> tuple[VehicleSensors, int, tuple[float, float, float]]:
    """A sensor sample of mixed magnitudes: around the hover, beyond the int16 fields' range, exact halves
    and zeros (a truncated payload tail), at times up to days, at PX4's home or elsewhere."""
    def vec(n: int) -> np.ndarray:
        mag = 10.0 ** rng.uniform(-6.0, 3.5, n)
        x = rng.choice([-1.0, 1.0], n) * mag
        x[rng.random(n) < 0.15] = 0.0
        return x

    p, v, w, a = vec(3), vec(3), vec(3), vec(3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    kind = k % 8
    if kind == 1:  # exact halves after the scaling: vx·100 and xacc/g·1000 on a tie (half to even)
        for i in range(3):
            v[i] = (rng.integers(-40000, 40000) + 0.5) / 100.0
            a[i] = (rng.integers(-40000, 40000) + 0.5) / 1000.0 * 9.81
    elif kind == 2:  # far beyond ±32767 on the int16 fields: clipped
        v = rng.choice([-1.0, 1.0], 3) * rng.uniform(327.0, 1e6, 3)
        a = rng.choice([-1.0, 1.0], 3) * rng.uniform(321.0, 1e6, 3)
    elif kind == 3:  # a zero tail: zacc, then yacc, xacc, … truncated away
        a[:] = 0.0
        if rng.random() < 0.5:
            v[:] = 0.0
    elif kind == 4:  # ties on lat/lon/alt: positions on a 1e-7° (1 mm) half-grid, kept when exact
        lat0, lon0, alt0 = HOME
        p[2] = alt0 - (rng.integers(0, 2_000_000) + 0.5) / 1000.0
        p[0] = math.radians((rng.integers(473_970_000, 473_990_000) + 0.5) / 1e7 - lat0) * 6_378_137.0
    t_ns = int(rng.integers(0, 10**15)) if k % 3 else int(rng.integers(0, 4)) * 4_000_000
    if k % 11 == 0:
        home = (0.0, 0.0, 0.0)
        if k % 22 == 0:  # the whole HIL_STATE_QUATERNION payload zero: one byte kept
            p, v, w, a, q, t_ns = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(4), 0
    elif k % 5 == 0:
        home = (float(rng.uniform(-80, 80)), float(rng.uniform(-180, 180)), float(rng.uniform(-400, 5000)))
    else:
        home = HOME
    return _sensors(p, v, q, w, a, t_ns), t_ns, home


def _pair(sysid: int, compid: int, seq: int) -> tuple[MavCodec, MavCodec]:
    new, ref = MavCodec(sysid, compid), MavCodec(sysid, compid)
    new.mav.seq = ref.mav.seq = seq
    return new, ref


def test_compiled_frames_equal_the_python_reference_byte_for_byte() -> None:
    rng = np.random.default_rng(20240611)
    ids = [(1, 51), (2, 51), (3, 0), (255, 255), (17, 1)]
    ties = zero_payload = clipped = 0
    for k in range(2500):
        s, t_ns, home = _random_sample(rng, k)
        sysid, compid = ids[k % len(ids)]
        seq = (254, 255, 0, int(rng.integers(0, 256)))[k % 4]
        new, ref = _pair(sysid, compid, seq)
        if _JIT:  # the kernel itself takes every one of these samples (no fallback hides a difference)
            out = bytearray(hk.FRAMES_MAX)
            n = hk.hil_pair(s.p_WB, s.v_WB, s.q_WB, s.omega_B, s.accel_B, t_ns, *home, seq, sysid, compid, out)
            assert n > 0, k
        got, want = hil_frames(new, t_ns, s, home), _python_frames(ref, t_ns, s, home)
        assert got == want, (k, got.hex(), want.hex())
        assert new.mav.seq == ref.mav.seq == (seq + 2) % 256
        assert (got[4], got[got[1] + 12 + 4]) == (seq, (seq + 1) % 256)
        ties += any(abs(x * 100.0 - round(x * 100.0)) == 0.5 for x in s.v_WB)
        zero_payload += got[1] == 1
        clipped += any(abs(x * 100.0) > 32767.5 for x in s.v_WB)
    assert ties > 100 and zero_payload > 0 and clipped > 100  # the edge cases were exercised


def test_frames_decode_in_pymavlink_and_sequence_continues_over_the_wrap() -> None:
    s = _sensors(np.array([1.0, -2.0, -3.0]), np.array([0.1, 0.2, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]),
                 np.array([0.01, -0.02, 0.03]), np.array([0.0, 0.1, -9.81]))
    new, ref = _pair(1, 51, 250)
    rx = MavCodec(200, 1)
    seqs = []
    for k in range(5):
        data = hil_frames(new, k * 4_000_000, s)
        assert data == _python_frames(ref, k * 4_000_000, s, HOME)
        msgs = rx.decode_datagram(data)
        assert [m.get_msgId() for m in msgs] == [M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, M.MAVLINK_MSG_ID_HIL_SENSOR]
        assert all(m.time_usec == k * 4000 for m in msgs)
        seqs += [m.get_seq() for m in msgs]
    assert seqs == [(250 + i) % 256 for i in range(10)] and new.mav.seq == 4
    assert rx.stats.bad_total == 0


@pytest.mark.parametrize("field", ["p", "v", "q", "w", "a"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e300, 3.5e38])
def test_values_beyond_the_wire_behave_as_the_reference(field: str, bad: float) -> None:
    """NaN, ±inf, overflowing scalings and beyond-float32 values: same exception type, or same bytes."""
    vals = {"p": [1.0, 2.0, -3.0], "v": [0.1, 0.2, 0.3], "q": [1.0, 0.0, 0.0, 0.0], "w": [0.0, 0.1, 0.2],
            "a": [0.0, 0.0, -9.81]}
    vals[field][1] = bad
    s = _sensors(*(np.array(vals[f]) for f in "pvqwa"))
    new, ref = _pair(1, 51, 7)
    try:
        want: bytes | type[BaseException] = _python_frames(ref, 4_000_000, s, HOME)
    except Exception as e:  # noqa: BLE001 - the reference's exception type is the expectation
        want = type(e)
    if isinstance(want, bytes):
        assert hil_frames(new, 4_000_000, s) == want
    else:
        with pytest.raises(want):
            hil_frames(new, 4_000_000, s)
    assert new.mav.seq == ref.mav.seq


@pytest.mark.parametrize("p2", [-44330.0, -44331.0, -1e9, 1e9])
def test_altitudes_outside_the_barometric_formula_behave_as_the_reference(p2: float) -> None:
    s = _sensors(np.array([0.0, 0.0, p2]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    new, ref = _pair(1, 51, 0)
    try:
        want: bytes | type[BaseException] = _python_frames(ref, 0, s, HOME)
    except Exception as e:  # noqa: BLE001
        want = type(e)
    if isinstance(want, bytes):
        assert hil_frames(new, 0, s) == want
    else:
        with pytest.raises(want):
            hil_frames(new, 0, s)


def test_other_argument_types_and_signing_take_the_python_path() -> None:
    p, v, q, w, a = [0.5, -1.0, -2.0], [0.1, 0.0, -0.2], [0.9, 0.1, 0.3, 0.2], [0.0, 0.1, 0.0], [0.2, 0.0, -9.8]
    ro = np.array(p)
    ro.flags.writeable = False
    cases = [
        (_sensors(p, v, q, w, a), 4_000_000, HOME),  # lists
        (_sensors(np.array([1, 2, -3]), np.array(v), np.array(q), np.array(w), np.array(a)), 4_000_000, HOME),
        (_sensors(ro, np.array(v), np.array(q), np.array(w), np.array(a)), 4_000_000, HOME),
        (_sensors(np.arange(6.0)[::2], np.array(v), np.array(q), np.array(w), np.array(a)), 4_000_000, HOME),
        (_sensors(np.array(p), np.array(v), np.array(q), np.array(w), np.array(a)), 4_000_000, (47, 8, 488)),
        (_sensors(np.array(p), np.array(v), np.array(q), np.array(w), np.array(a)), 2**63 - 1, HOME),
    ]
    for s, t_ns, home in cases:
        new, ref = _pair(3, 51, 255)
        assert hil_frames(new, t_ns, s, home) == _python_frames(ref, t_ns, s, home)
        assert new.mav.seq == ref.mav.seq == 1
    s = cases[0][0]
    for t_ns in (-1, 2**64 * 1000):
        new, ref = _pair(3, 51, 0)
        with pytest.raises(Exception) as want:  # noqa: PT011 - whatever the reference raises
            _python_frames(ref, t_ns, s, HOME)
        with pytest.raises(want.type):
            hil_frames(new, t_ns, s)
    key = SigningConfig(bytes(range(32)))
    new, ref = MavCodec(1, 51, signing=key), MavCodec(1, 51, signing=key)
    assert hil_frames(new, 4_000_000, s) == _python_frames(ref, 4_000_000, s, HOME)
    assert new.mav.signing.timestamp == ref.mav.signing.timestamp


@pytest.mark.skipif(not _JIT, reason="NUMBA_DISABLE_JIT: the Python path only")
def test_the_kernel_is_in_use_and_compiles_nothing_else() -> None:
    pair = _compiled_pair()
    assert pair is not None
    hil_frames(MavCodec(1, 51), 0, _sensors([0.0] * 3, [0.0] * 3, [1.0, 0, 0, 0], [0.0] * 3, [0.0] * 3))
    assert len(pair.signatures) == 1  # type: ignore[attr-defined]
