"""Object reference trajectories: pure functions of time for the object behaviour layer (paper III-A).

Every generator is a small frozen dataclass whose ``__call__(t_s)`` returns an :class:`ObjectReference`
(desired position, velocity, acceleration, attitude and angular velocity of the object, world frame
NED). Before its start a trajectory holds its first pose and after its end its last, so it can be
sampled at any time.

* :func:`hold` — a constant pose.
* :func:`line` — p0 → p1 (and optionally q0 → q1) with a minimum-jerk (quintic) profile: rest to rest,
  zero acceleration at both ends.
* :func:`circle` — a circle in a coordinate plane; the angular rate ramps in smoothly (minimum-jerk
  profile of the rate) over ``ramp_s`` so velocity and acceleration start from zero. The paper's
  second error peak at 8 s came from starting a circle with a velocity/acceleration step; this avoids it.
* :func:`waypoints` — piecewise minimum-jerk through timed waypoints, rest at every waypoint, for
  transport (lift, carry, set down). Waypoints may carry an attitude (slerp on the same profile).

:func:`make_trajectory` builds one from a kind name and keyword parameters (for the scenario file).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qmhil.rotations import quat_conj, quat_mul, quat_to_rot

if TYPE_CHECKING:
    from qmhil.config import Scenario, TrajectoryConfig

__all__ = [
    "ObjectReference",
    "Trajectory",
    "Hold",
    "Line",
    "Circle",
    "Waypoints",
    "hold",
    "line",
    "circle",
    "waypoints",
    "build_trajectory",
    "make_trajectory",
    "max_reference_acceleration",
    "min_jerk",
]

Vec = NDArray[np.float64]

_PLANES = {
    "xy": (0, 1),
    "yx": (1, 0),
    "yz": (1, 2),
    "zy": (2, 1),
    "xz": (0, 2),
    "zx": (2, 0),
}


@dataclass(frozen=True, eq=False)
class ObjectReference:
    """Desired object motion at one instant, world frame (NED)."""

    p_W: Vec  # m, (3,): object centre
    v_W: Vec  # m/s, (3,)
    a_W: Vec  # m/s², (3,)
    q_W_O: Vec  # (4,) unit quaternion (w, x, y, z), object → world
    omega_W: Vec  # rad/s, (3,): angular velocity, world frame


class Trajectory(Protocol):
    """A reference generator: a pure function of time."""

    def __call__(self, t_s: float) -> ObjectReference: ...


def min_jerk(tau: float) -> tuple[float, float, float]:
    """Minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on τ ∈ [0, 1] (clamped) and its τ-derivatives."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
    ds = 30.0 * t2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


@dataclass(frozen=True, eq=False)
class Hold:
    """A constant pose."""

    p_W: Vec
    q_W_O: Vec

    def __call__(self, t_s: float) -> ObjectReference:
        return _ref(self.p_W, np.zeros(3), np.zeros(3), self.q_W_O, np.zeros(3))


@dataclass(frozen=True, eq=False)
class Line:
    """Minimum-jerk straight line p0 → p1 over [t0, t0 + duration], attitude q0 → q1 on the same profile."""

    p0_W: Vec
    p1_W: Vec
    t0_s: float
    duration_s: float
    q0_W_O: Vec
    q1_W_O: Vec

    def __call__(self, t_s: float) -> ObjectReference:
        s, ds, dds = min_jerk((t_s - self.t0_s) / self.duration_s)
        d = self.p1_W - self.p0_W
        T = self.duration_s
        q, omega_W = _slerp_profile(self.q0_W_O, self.q1_W_O, s, ds / T)
        return _ref(self.p0_W + s * d, (ds / T) * d, (dds / (T * T)) * d, q, omega_W)


@dataclass(frozen=True, eq=False)
class Circle:
    """Circle of ``radius_m`` about ``center_W`` in a coordinate plane, starting at center + r e1 at t0.

    The phase θ(t) has rate ω0 s(τ) during the ramp (s the minimum-jerk profile, τ = (t − t0)/ramp_s),
    then ω0 = 2π/period: θ = ω0 ramp_s (2.5τ⁴ − 3τ⁵ + τ⁶) in the ramp, ω0 (t − t0 − ramp_s/2) after.
    Direction e1 → e2 for plane "e1e2" (e.g. "xy": x towards y, clockwise seen from above in NED).
    """

    center_W: Vec
    radius_m: float
    period_s: float
    t0_s: float
    ramp_s: float
    plane: str
    q_W_O: Vec

    def phase(self, t_s: float) -> tuple[float, float, float]:
        """θ, θ̇, θ̈ at time t_s."""
        w0 = 2.0 * math.pi / self.period_s
        dt = t_s - self.t0_s
        if dt <= 0.0:
            return 0.0, 0.0, 0.0
        if dt >= self.ramp_s:
            return w0 * (dt - 0.5 * self.ramp_s), w0, 0.0
        tau = dt / self.ramp_s
        s, ds, _ = min_jerk(tau)
        theta = w0 * self.ramp_s * tau**4 * (2.5 - 3.0 * tau + tau * tau)
        return theta, w0 * s, w0 * ds / self.ramp_s

    def __call__(self, t_s: float) -> ObjectReference:
        theta, dtheta, ddtheta = self.phase(t_s)
        i, j = _PLANES[self.plane]
        e1 = np.zeros(3)
        e2 = np.zeros(3)
        e1[i] = 1.0
        e2[j] = 1.0
        c, s = math.cos(theta), math.sin(theta)
        radial = c * e1 + s * e2
        tangent = -s * e1 + c * e2
        r = self.radius_m
        p = self.center_W + r * radial
        v = r * dtheta * tangent
        a = r * ddtheta * tangent - r * dtheta * dtheta * radial
        return _ref(p, v, a, self.q_W_O, np.zeros(3))


@dataclass(frozen=True, eq=False)
class Waypoints:
    """Piecewise minimum-jerk through (t, p[, q]) waypoints, at rest at each of them."""

    t_s: Vec  # (n,) strictly increasing
    p_W: Vec  # (n, 3)
    q_W_O: Vec  # (n, 4)

    def __call__(self, t_s: float) -> ObjectReference:
        times = self.t_s
        if t_s <= times[0]:
            return _ref(self.p_W[0], np.zeros(3), np.zeros(3), self.q_W_O[0], np.zeros(3))
        if t_s >= times[-1]:
            return _ref(self.p_W[-1], np.zeros(3), np.zeros(3), self.q_W_O[-1], np.zeros(3))
        k = int(np.searchsorted(times, t_s, side="right")) - 1
        seg = Line(
            self.p_W[k], self.p_W[k + 1], float(times[k]), float(times[k + 1] - times[k]),
            self.q_W_O[k], self.q_W_O[k + 1],
        )  # fmt: skip
        return seg(t_s)


def hold(p0: ArrayLike, q0: ArrayLike | None = None) -> Hold:
    """Hold the pose (p0, q0); q0 defaults to the identity attitude."""
    return Hold(p_W=_vec3(p0, "p0"), q_W_O=_quat(q0))


def line(
    p0: ArrayLike,
    p1: ArrayLike,
    t0: float,
    duration: float,
    q0: ArrayLike | None = None,
    q1: ArrayLike | None = None,
) -> Line:
    """Minimum-jerk line from p0 at t0 to p1 at t0 + duration (s); attitude q0 → q1 (default: q0 held)."""
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f"duration must be > 0, got {duration}")
    qa = _quat(q0)
    qb = qa if q1 is None else _quat(q1)
    return Line(_vec3(p0, "p0"), _vec3(p1, "p1"), float(t0), float(duration), qa, qb)


def circle(
    center: ArrayLike,
    radius: float,
    period: float,
    t0: float = 0.0,
    plane: str = "xy",
    ramp_s: float = 2.0,
    q0: ArrayLike | None = None,
) -> Circle:
    """Circle (radius m, period s) about center in a coordinate plane, rate ramped in over ramp_s (s)."""
    if plane not in _PLANES:
        raise ValueError(f"plane must be one of {sorted(_PLANES)}, got {plane!r}")
    if not (radius > 0.0 and period > 0.0 and ramp_s >= 0.0):
        raise ValueError("need radius > 0, period > 0, ramp_s >= 0")
    c = _vec3(center, "center")
    return Circle(c, float(radius), float(period), float(t0), float(ramp_s), plane, _quat(q0))


def waypoints(points: Sequence[Sequence[Any]]) -> Waypoints:
    """Rest-to-rest minimum-jerk segments through [(t, p), ...] or [(t, p, q), ...] (q optional per point)."""
    if len(points) < 1:
        raise ValueError("need at least one waypoint")
    times = np.array([float(pt[0]) for pt in points])
    if np.any(np.diff(times) <= 0.0):
        raise ValueError("waypoint times must be strictly increasing")
    ps = np.stack([_vec3(pt[1], "p") for pt in points])
    qs = []
    q_prev = _quat(None)
    for pt in points:
        q = _quat(pt[2]) if len(pt) > 2 and pt[2] is not None else q_prev
        qs.append(q)
        q_prev = q
    return Waypoints(t_s=times, p_W=ps, q_W_O=np.stack(qs))


def make_trajectory(kind: str, **params: Any) -> Trajectory:
    """Factory for the scenario file: kind ∈ {"hold", "line", "circle", "waypoints"}."""
    factories: dict[str, Any] = {"hold": hold, "line": line, "circle": circle, "waypoints": waypoints}
    if kind not in factories:
        raise ValueError(f"unknown trajectory kind {kind!r}; expected one of {sorted(factories)}")
    traj: Trajectory = factories[kind](**params)
    return traj


# --------------------------------------------------------------------------------------------------
# private helpers


def _ref(p: Vec, v: Vec, a: Vec, q: Vec, omega: Vec) -> ObjectReference:
    return ObjectReference(
        p_W=np.array(p, dtype=float),
        v_W=np.array(v, dtype=float),
        a_W=np.array(a, dtype=float),
        q_W_O=np.array(q, dtype=float),
        omega_W=np.array(omega, dtype=float),
    )


def _vec3(x: ArrayLike, name: str) -> Vec:
    v = np.asarray(x, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite 3-vector, got {x!r}")
    return v


def _quat(q: ArrayLike | None) -> Vec:
    if q is None:
        return np.array([1.0, 0.0, 0.0, 0.0])
    v = np.asarray(q, dtype=float).reshape(-1)
    n = float(np.linalg.norm(v))
    if v.shape != (4,) or not (math.isfinite(n) and n > 0.0):
        raise ValueError(f"quaternion must be a non-zero finite 4-vector (w, x, y, z), got {q!r}")
    v = v / n
    return v if v[0] >= 0.0 else -v


def _slerp_profile(qa: Vec, qb: Vec, s: float, ds_dt: float) -> tuple[Vec, Vec]:
    """q = qa ⊗ Exp(s φ) with φ the rotation vector of qa⁻¹ qb (object frame); ω_W = ṡ R(qa) φ."""
    dq = quat_mul(quat_conj(qa), qb)
    if dq[0] < 0.0:
        dq = -dq  # the short way round
    sin_half = float(np.linalg.norm(dq[1:]))
    if sin_half < 1e-12:
        return qa.copy(), np.zeros(3)
    angle = 2.0 * math.atan2(sin_half, float(dq[0]))
    axis = dq[1:] / sin_half
    half = 0.5 * s * angle
    q = quat_mul(qa, np.concatenate(([math.cos(half)], math.sin(half) * axis)))
    omega_W = ds_dt * angle * (quat_to_rot(qa) @ axis)
    return q, omega_W


def build_trajectory(tc: TrajectoryConfig, p0: Vec) -> Trajectory:
    """The reference of a scenario's ``[behavior.trajectory]`` table, starting from the object's initial
    position ``p0``."""
    if tc.kind == "hold":
        return make_trajectory("hold", p0=p0 if tc.target_W_m is None else np.asarray(tc.target_W_m))
    if tc.kind == "line":
        target = p0 if tc.target_W_m is None else np.asarray(tc.target_W_m, dtype=float)
        return make_trajectory("line", p0=p0, p1=target, t0=tc.start_s, duration=tc.duration_s)
    if tc.kind == "circle":
        centre = p0 - np.array(_plane_axis(tc.plane)) * tc.radius_m
        return make_trajectory("circle", center=centre, radius=tc.radius_m, period=tc.period_s, t0=tc.start_s,
                               plane=tc.plane, ramp_s=tc.ramp_s)
    pts = [(0.0, p0)] + [(w[0], p0 + np.asarray(w[1:], dtype=float)) for w in tc.waypoints]
    return make_trajectory("waypoints", points=pts)


def max_reference_acceleration(sc: Scenario, dt_s: float | None = None) -> float:
    """The reference trajectory's largest acceleration (m/s²) over the scenario, sampled every ``dt_s``
    (default: the supervisor period) from 0 to ``duration_s``."""
    traj = build_trajectory(sc.behavior.trajectory, np.asarray(sc.object.initial_position_W_m, dtype=float))
    dt = 1.0 / sc.rates.supervisor_hz if dt_s is None else dt_s
    n = int(math.ceil(sc.duration_s / dt)) + 1
    a_max = 0.0
    for k in range(n):
        a = traj(k * dt).a_W
        a_max = max(a_max, float(math.sqrt(float(a[0]) ** 2 + float(a[1]) ** 2 + float(a[2]) ** 2)))
    return a_max


def _plane_axis(plane: str) -> tuple[float, float, float]:
    return {"xy": (1.0, 0.0, 0.0), "xz": (1.0, 0.0, 0.0), "yz": (0.0, 1.0, 0.0)}[plane]
