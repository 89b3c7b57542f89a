"""Motor mixer: rotor geometry, thrust curve and prioritised control allocation.

Body frame FRD (x forward, y right, z down). Every rotor pushes along −z_B with thrust F_i ≥ 0 at
position (x_i, y_i, 0), so its force (0, 0, −F_i) gives the torque r × f = (−y_i F_i, x_i F_i, 0):
a rotor on the left (y < 0) rolls the vehicle right-wing-down (+roll), a rotor in front pitches the
nose up (+pitch). The rotor's drag reaction adds a yaw torque ``spin_dir * k_m * F_i`` with
``spin_dir = +1`` for a rotor turning counter-clockwise seen from above (PX4's sign of CA_ROTORx_KM):
its reaction turns the nose right (+yaw, clockwise seen from above).

The wrench ``w = [T; τx; τy; τz]`` (N, N·m) from rotor thrusts ``F`` (N) is ``w = A @ F``, with the
allocation (effectiveness) matrix ``A`` of :meth:`RotorGeometry.allocation_matrix`.

Thrust curve per rotor, command u ∈ [0, 1]: ``F = max_thrust_N * (a u² + (1 − a) u)`` with
``a = thrust_curve_quadratic_frac`` (PX4's THR_MDL_FAC). The vehicle's collective normalised thrust
(SET_ATTITUDE_TARGET ``thrust`` in 0..1) is the command that, applied to every rotor, produces that
total thrust: ``T(t) = Σ_i F_i(u = t)``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from firmware_mocks.core import _kernel as K

__all__ = [
    "Rotor",
    "RotorGeometry",
    "command_to_thrust",
    "mix",
    "quad_x",
    "thrust_newtons_to_norm",
    "thrust_norm_to_newtons",
    "thrust_to_command",
]

Vec = NDArray[np.float64]

_EPS = 1e-9


@dataclass(frozen=True)
class Rotor:
    """One rotor of a multirotor."""

    x_m: float
    """Position along body x (forward), m."""
    y_m: float
    """Position along body y (right), m."""
    spin_dir: int
    """+1: counter-clockwise seen from above (yaw torque +k_m·F); −1: clockwise."""
    max_thrust_N: float
    """Thrust at command u = 1, N."""
    thrust_curve_quadratic_frac: float = 0.0
    """a in F = F_max (a u² + (1 − a) u), in [0, 1]."""
    k_m: float = 0.016
    """Yaw (drag) torque per newton of thrust, N·m/N."""

    def __post_init__(self) -> None:
        if self.spin_dir not in (-1, 1):
            raise ValueError(f"spin_dir must be +1 or -1, got {self.spin_dir}")
        if not (self.max_thrust_N > 0.0 and np.isfinite(self.max_thrust_N)):
            raise ValueError(f"max_thrust_N must be positive and finite, got {self.max_thrust_N}")
        if not 0.0 <= self.thrust_curve_quadratic_frac <= 1.0:
            raise ValueError(f"thrust_curve_quadratic_frac must be in [0, 1], got {self.thrust_curve_quadratic_frac}")
        if not (self.k_m >= 0.0 and np.isfinite(self.k_m)):
            raise ValueError(f"k_m must be non-negative and finite, got {self.k_m}")
        if not (np.isfinite(self.x_m) and np.isfinite(self.y_m)):
            raise ValueError("rotor position must be finite")


@dataclass(frozen=True)
class RotorGeometry:
    """The rotor layout of a vehicle. Rotor order is the motor (actuator output) order."""

    rotors: tuple[Rotor, ...]

    def __post_init__(self) -> None:
        if len(self.rotors) < 4:
            raise ValueError("need at least 4 rotors for full attitude control")
        a = self.allocation_matrix()
        if np.linalg.matrix_rank(a) < 4:
            raise ValueError("rotor geometry cannot produce an arbitrary [thrust; torque] wrench")
        if np.any(np.linalg.pinv(a)[:, 0] <= 0.0):
            raise ValueError("rotor geometry: pure collective thrust needs a negative rotor thrust")

    @property
    def n_rotors(self) -> int:
        return len(self.rotors)

    @functools.cached_property
    def _mix_arrays(self) -> tuple[Vec, Vec, Vec]:
        """(pseudo-inverse of the allocation matrix, per-rotor max thrust N, per-rotor curve fraction),
        read-only, built once per geometry (mix runs at the control rate)."""
        return _pinv(self), *_rotor_arrays(self)

    @functools.cached_property
    def kernel_arrays(self) -> tuple[Vec, Vec, Vec]:
        """:attr:`_mix_arrays` as the compiled mixer takes them (C-contiguous float64). Treat them as immutable;
        they are writable only because numba compiles read-only arrays as a type of their own."""
        b, f_max, curve = self._mix_arrays
        return np.array(b, dtype=np.float64, order="C"), np.array(f_max, dtype=np.float64), np.array(curve)

    @property
    def max_thrusts_N(self) -> Vec:
        """Per-rotor maximum thrust, N."""
        return np.array([r.max_thrust_N for r in self.rotors])

    @property
    def max_total_thrust_N(self) -> float:
        """Total thrust with every rotor at full command, N."""
        return float(np.sum(self.max_thrusts_N))

    def allocation_matrix(self) -> Vec:
        """A (4 × n) with [T; τx; τy; τz] = A @ F; rows: total thrust N, roll, pitch, yaw torque N·m."""
        return np.array(
            [
                [1.0 for _ in self.rotors],
                [-r.y_m for r in self.rotors],
                [r.x_m for r in self.rotors],
                [r.spin_dir * r.k_m for r in self.rotors],
            ]
        )

    def wrench(self, rotor_thrusts_N: ArrayLike) -> Vec:
        """[T; τx; τy; τz] produced by the given rotor thrusts (T is the magnitude along −z_B)."""
        return self.allocation_matrix() @ np.asarray(rotor_thrusts_N, dtype=float)


def quad_x(
    arm_length_m: float = 0.25,
    max_thrust_per_rotor_N: float = 15.0,
    k_m: float = 0.016,
    curve_frac: float = 0.0,
) -> RotorGeometry:
    """Quadrotor in X configuration, PX4 motor order and spin directions.

    Motor 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW; each at
    ``arm_length_m`` from the centre on the ±45° diagonals.
    """
    if not arm_length_m > 0.0:
        raise ValueError(f"arm_length_m must be positive, got {arm_length_m}")
    d = arm_length_m / np.sqrt(2.0)
    layout = ((d, d, 1), (-d, -d, 1), (d, -d, -1), (-d, d, -1))
    return RotorGeometry(
        tuple(
            Rotor(
                x_m=float(x),
                y_m=float(y),
                spin_dir=s,
                max_thrust_N=max_thrust_per_rotor_N,
                thrust_curve_quadratic_frac=curve_frac,
                k_m=k_m,
            )
            for x, y, s in layout
        )
    )


@overload
def command_to_thrust(u: float, max_thrust_N: float, curve_frac: float) -> float: ...
@overload
def command_to_thrust(u: NDArray[np.float64], max_thrust_N: ArrayLike, curve_frac: ArrayLike) -> Vec: ...
def command_to_thrust(u, max_thrust_N, curve_frac):  # type: ignore[no-untyped-def]
    """Thrust (N) of a rotor at command u ∈ [0, 1] (clipped): F_max (a u² + (1 − a) u)."""
    if type(u) is float and type(max_thrust_N) is float and type(curve_frac) is float:
        # scalar fast path: the same operations on Python floats, clipped as np.clip clips (NaN kept)
        uf = 0.0 if u < 0.0 else u
        uf = 1.0 if uf > 1.0 else uf
        return max_thrust_N * (curve_frac * uf * uf + (1.0 - curve_frac) * uf)
    uc = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    a = np.asarray(curve_frac, dtype=float)
    out = np.asarray(max_thrust_N, dtype=float) * (a * uc * uc + (1.0 - a) * uc)
    return float(out) if np.ndim(out) == 0 else out


@overload
def thrust_to_command(thrust_N: float, max_thrust_N: float, curve_frac: float) -> float: ...
@overload
def thrust_to_command(thrust_N: NDArray[np.float64], max_thrust_N: ArrayLike, curve_frac: ArrayLike) -> Vec: ...
def thrust_to_command(thrust_N, max_thrust_N, curve_frac):  # type: ignore[no-untyped-def]
    """Inverse thrust curve: command u ∈ [0, 1] giving ``thrust_N`` (clipped to [0, F_max])."""
    if (type(thrust_N) is np.ndarray and type(max_thrust_N) is np.ndarray and type(curve_frac) is np.ndarray
            and thrust_N.ndim == 1 and thrust_N.shape == max_thrust_N.shape == curve_frac.shape
            and thrust_N.dtype == max_thrust_N.dtype == curve_frac.dtype == np.float64):
        return _thrust_to_command_rotors(thrust_N, max_thrust_N, curve_frac)
    f = np.clip(np.asarray(thrust_N, dtype=float) / np.asarray(max_thrust_N, dtype=float), 0.0, 1.0)
    a = np.asarray(curve_frac, dtype=float)
    b = 1.0 - a
    # Root of a u² + b u − f = 0 written as 2f / (b + sqrt(b² + 4af)): stable for a → 0.
    den = b + np.sqrt(b * b + 4.0 * a * f)
    out = np.where(den > 0.0, 2.0 * f / np.where(den > 0.0, den, 1.0), 0.0)
    out = np.clip(out, 0.0, 1.0)
    return float(out) if np.ndim(out) == 0 else out


def _thrust_to_command_rotors(thrust_N: Vec, max_thrust_N: Vec, curve_frac: Vec) -> Vec:
    """:func:`thrust_to_command` for per-rotor float arrays (the mixer's call at the control rate): the same
    operations on Python floats, each clip and ``np.where`` written out as numpy's array loops do them
    (NaN passes, ``-0.0`` stays ``-0.0`` against a bound of 0)."""
    return _thrust_to_command_floats(thrust_N.tolist(), max_thrust_N.tolist(), curve_frac.tolist())


def _thrust_to_command_floats(thrust_N: Sequence[float], max_thrust_N: Sequence[float], curve_frac: Sequence[float]
                              ) -> Vec:
    out = []
    for t, f_max, a in zip(thrust_N, max_thrust_N, curve_frac, strict=True):
        f = t / f_max
        f = 0.0 if f < 0.0 else f
        f = 1.0 if f > 1.0 else f
        b = 1.0 - a
        den = b + math.sqrt(b * b + 4.0 * a * f)
        u = 2.0 * f / den if den > 0.0 else 0.0
        u = 0.0 if u < 0.0 else u
        out.append(1.0 if u > 1.0 else u)
    return np.array(out)


def thrust_norm_to_newtons(thrust_norm: float, geometry: RotorGeometry) -> float:
    """Total thrust (N) for the collective normalised thrust ``thrust_norm`` ∈ [0, 1] (clipped)."""
    rotors = geometry.rotors
    return float(sum(command_to_thrust(thrust_norm, r.max_thrust_N, r.thrust_curve_quadratic_frac) for r in rotors))


def thrust_newtons_to_norm(thrust_N: float, geometry: RotorGeometry) -> float:
    """Collective normalised thrust ∈ [0, 1] producing a total of ``thrust_N`` (clipped)."""
    # Σ F_i (a_i t² + (1 − a_i) t) is again F_sum (A t² + (1 − A) t) with A the thrust-weighted mean of a_i.
    f_max = geometry.max_thrusts_N
    a_eff = float(np.sum(f_max * [r.thrust_curve_quadratic_frac for r in geometry.rotors]) / np.sum(f_max))
    return thrust_to_command(float(thrust_N), float(np.sum(f_max)), a_eff)


def mix(
    thrust_total_N: float,
    torque_B: ArrayLike,
    geometry: RotorGeometry,
    *,
    allow_thrust_increase: bool = True,
) -> tuple[Vec, Vec, bool]:
    """Allocate a collective thrust (N, along −z_B) and body torque (N·m) to the rotors.

    Returns ``(rotor_thrusts_N, motor_commands_u, saturated)``. Every rotor thrust is within
    [0, max_thrust_N]. When the request is not feasible the priorities are, in order:

    1. roll/pitch torque: kept in full if any collective thrust fits it, else scaled down
       (direction preserved) to the largest feasible fraction;
    2. collective thrust: the closest value that keeps (1) feasible;
    3. yaw torque: scaled down to what fits on top of (1) and (2); (2) and (3) are chosen jointly
       (yaw may use the room the collective choice leaves), so a feasible request is exact.

    With ``allow_thrust_increase=False`` (PX4 with airmode off) the collective may only be lowered
    to make room, never raised; roll/pitch are scaled down instead, so zero thrust stays zero.

    ``saturated`` is True when any of these reductions was needed; the rate controller uses it to
    freeze its integrator. Non-finite inputs give zero thrust and ``saturated=True``.
    """
    t0, t1, t2 = np.asarray(torque_B, dtype=float).reshape(3).tolist()
    b, f_max, curve = geometry._mix_arrays  # b: n × 4, columns: unit thrust, roll, pitch, yaw
    n = geometry.n_rotors
    if not (math.isfinite(thrust_total_N) and math.isfinite(t0) and math.isfinite(t1) and math.isfinite(t2)):
        zeros = np.zeros(n)
        return zeros, zeros.copy(), True

    rows, f_max_k, curve_k = geometry.kernel_arrays
    thrusts, commands = np.empty(n), np.empty(n)
    if K.mix_feasible(float(thrust_total_N), t0, t1, t2, rows, f_max_k, curve_k, thrusts, commands):
        return thrusts, commands, False  # feasible: exact, no priorities needed (the compiled allocation)

    tau = np.array([t0, t1, t2])  # the priorities on numpy, as they always were
    b_t = b[:, 0]
    f_rp = b[:, 1:3] @ tau[:2]
    f_yaw = b[:, 3] * tau[2]

    # 1. roll/pitch: largest s ∈ [0, 1] for which some collective c keeps s·f_rp + c·b_t in the box.
    s = _max_rp_scale(f_rp, b_t, f_max)
    if not allow_thrust_increase:
        # The collective floor for s·f_rp is s·max(−f_rp/b_t): keep it at or below the request.
        floor_rate = float(np.max(-f_rp / b_t))
        t_req = max(0.0, float(thrust_total_N))
        if floor_rate > _EPS:
            s = min(s, t_req / floor_rate)
    base = s * f_rp
    # 2./3. collective closest to the request, then as much yaw as fits, over the (c, k) polygon.
    c_cap = max(0.0, float(thrust_total_N)) if not allow_thrust_increase else None
    c, k = _collective_then_yaw(base, b_t, f_yaw, f_max, float(thrust_total_N), c_cap)
    base = base + c * b_t

    thrusts = np.clip(base + k * f_yaw, 0.0, f_max)
    saturated = bool(s < 1.0 - 1e-9 or abs(c - thrust_total_N) > 1e-9 * max(1.0, abs(thrust_total_N)) or k < 1.0 - 1e-9)
    commands = thrust_to_command(thrusts, f_max, curve)
    return thrusts, commands, saturated


@functools.lru_cache(maxsize=64)
def _rotor_arrays(geometry: RotorGeometry) -> tuple[Vec, Vec]:
    """(per-rotor maximum thrust N, per-rotor thrust-curve fraction), read-only, once per geometry."""
    f_max = geometry.max_thrusts_N
    curve = np.array([r.thrust_curve_quadratic_frac for r in geometry.rotors])
    f_max.flags.writeable = False
    curve.flags.writeable = False
    return f_max, curve


@functools.lru_cache(maxsize=64)
def _pinv(geometry: RotorGeometry) -> Vec:
    b: Vec = np.asarray(np.linalg.pinv(geometry.allocation_matrix()), dtype=np.float64)
    b.flags.writeable = False
    return b


def _collective_interval(base: Vec, b_t: Vec, f_max: Vec) -> tuple[float, float]:
    """[c_lo, c_hi] such that 0 ≤ base + c·b_t ≤ f_max for all rotors (b_t > 0)."""
    lo = float(np.max(-base / b_t))
    hi = float(np.min((f_max - base) / b_t))
    return lo, hi


def _max_rp_scale(f_rp: Vec, b_t: Vec, f_max: Vec) -> float:
    """Largest s ∈ [0, 1] with a non-empty collective interval for s·f_rp.

    The interval is non-empty iff for all rotor pairs (i, j): −s r_i ≤ (F_j − s f_j)/b_j with
    r = f_rp / b_t, i.e. s (r_j − r_i) ≤ F_j / b_j whenever r_j > r_i.
    """
    r = f_rp / b_t
    diff = r[:, None] - r[None, :]  # diff[j, i] = r_j − r_i
    cap = (f_max / b_t)[:, None] * np.ones_like(diff)
    mask = diff > _EPS
    if not np.any(mask):
        return 1.0
    return float(min(1.0, np.min(cap[mask] / diff[mask])))


def _collective_then_yaw(
    base: Vec, b_t: Vec, f_yaw: Vec, f_max: Vec, thrust_req: float, c_cap: float | None
) -> tuple[float, float]:
    """Lexicographic choice over 0 ≤ base + c·b_t + k·f_yaw ≤ f_max, 0 ≤ k ≤ 1 (and c ≤ c_cap).

    First the collective c closest to ``thrust_req`` among all feasible (c, k), then the largest
    yaw fraction k at that c. The feasible set is a convex polygon; its c-extent comes from its
    vertices (pairwise intersections of the constraint lines), which is cheap for a few rotors.
    """
    # G @ [c, k] <= h
    g_rows = [
        np.stack([-b_t, -f_yaw], axis=1),
        np.stack([b_t, f_yaw], axis=1),
        np.array([[0.0, -1.0]]),
        np.array([[0.0, 1.0]]),
    ]
    h_rows = [base, f_max - base, np.array([0.0]), np.array([1.0])]
    if c_cap is not None:
        g_rows.append(np.array([[1.0, 0.0]]))
        h_rows.append(np.array([c_cap]))
    g = np.concatenate(g_rows)
    h = np.concatenate(h_rows)
    i, j = np.triu_indices(len(h), k=1)
    det = g[i, 0] * g[j, 1] - g[i, 1] * g[j, 0]
    ok = np.abs(det) > 1e-12
    i, j, det = i[ok], j[ok], det[ok]
    vc = (h[i] * g[j, 1] - g[i, 1] * h[j]) / det
    vk = (g[i, 0] * h[j] - h[i] * g[j, 0]) / det
    tol = 1e-9 * (1.0 + np.max(np.abs(h)))
    feasible = np.all(g @ np.stack([vc, vk]) <= h[:, None] + tol, axis=0)
    if not np.any(feasible):  # numerically empty: fall back to the k = 0 segment
        lo, hi = _collective_interval(base, b_t, f_max)
        return max(0.0, 0.5 * (lo + hi) if lo > hi else float(np.clip(thrust_req, lo, hi))), 0.0
    c = float(np.clip(thrust_req, np.min(vc[feasible]), np.max(vc[feasible])))
    # Largest k with G[:, 1] k <= h − G[:, 0] c.
    rhs = h - g[:, 0] * c
    pos = g[:, 1] > 1e-12
    neg = g[:, 1] < -1e-12
    k_hi = float(np.min(rhs[pos] / g[pos, 1])) if np.any(pos) else 1.0
    k_lo = float(np.max(rhs[neg] / g[neg, 1])) if np.any(neg) else 0.0
    k = float(np.clip(k_hi, max(0.0, k_lo), 1.0)) if k_hi >= k_lo else float(np.clip(k_lo, 0.0, 1.0))
    return max(0.0, c), k
