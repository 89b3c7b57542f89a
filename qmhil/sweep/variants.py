"""Scenario variants for the envelope sweep: one raw scenario dict per case, from a base file and named axes.

Pure functions, no I/O. :func:`make_variant` takes the base scenario as the raw TOML dict and a case's axis
values and returns a raw dict for :func:`qmhil.config.scenario_from_dict` (so a bad value is reported by the
config's own validation, naming the field). Named axes (:data:`NAMED_AXES`):

* ``seed`` → ``random_seed``;
* ``mass_kg``, ``mu`` → ``object.mass_kg``, ``object.mu``;
* ``shape`` (``"sphere"`` | ``"box"``) and ``size_m``: a sphere's radius; for a box, a number is the **edge of
  a cube** (half extents edge/2) and a list of three numbers the box's **half extents** (``object.size_m``'s
  convention). The object stays resting on the ground: ``initial_position_W_m`` z = −radius, or −half height
  (NED), x and y kept from the base. A changed shape, size or mass drops the base's ``object.inertia_kgm2``
  (the plant then derives it from shape and mass);
* the grasp ring — ``n_vehicles``, ``elevation_deg``, ``azimuth0_deg`` (and the object's shape and size): N
  contacts equally spaced in azimuth, vehicle i at azimuth ``azimuth0_deg + 360° i / N``, all at one
  elevation (negative = below the object's equator; NED, so a contact below the equator has z_O > 0). On a
  sphere the contact is the surface point in that direction and its normal points to the centre (−20° on a
  0.1 m sphere: [0.094, 0, 0.0342], [−0.94, 0, −0.34], the shipped configs'). On a box the contact is where
  the ray from the centre in that direction leaves the box and the normal is that face's inward normal; on
  an edge or corner (a tie) the face of the lowest axis (x, then y, then z) is taken. Missing ring axes
  default to the base: N = ``team.n_vehicles``, elevation and azimuth of the base's first grasp;
* ``carry_speed_m_s`` and ``carry_distance_m`` rewrite the base's waypoint plan (``behavior.trajectory.kind =
  "waypoints"``; see :func:`carry_plan`): the one leg that moves horizontally (the carry) gets the new length
  along its old direction and the duration distance / speed — the speed is the **mean** speed of the leg
  (the waypoints' minimum-jerk profile peaks at 1.875 × the mean); the legs after it are shifted in time and
  position, and ``duration_s`` keeps the base's settle time after the last waypoint. A missing one of the
  two keeps the base's value (its leg length or its mean speed);
* any dotted key (``allocation.fn_min_N``) is an override like ``qmhil run --set``.

Dotted overrides are applied first, then the named axes (so an override of ``vehicle_defaults.standoff_m`` is
what the ring placement sees). Vehicle tables: vehicle i copies the base's table i (the last one for extra
vehicles), with the ring's grasp point and normal; names are the base's, ``qm<i>`` for extra vehicles.

Placement (:class:`Placement`): the plant places each vehicle's base ``standoff_m`` horizontally out from its
grasp point along the grasp normal and ``base_above_grasp_m`` above it (:func:`base_positions_W`, the rule of
:func:`qmhil.plant.physics.initial_configuration`). With ``min_base_spacing_m`` set, the standoff of every
vehicle is widened to one common value (in steps of 5 mm, never narrowed) until no two bases are closer than
that. A case whose arm cannot reach its grasp (shoulder-to-grasp distance beyond ``max_reach_frac`` of the
first two links' length) is a :class:`VariantError`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "NAMED_AXES",
    "RING_AXES",
    "Grasp",
    "Placement",
    "VariantError",
    "VariantInfo",
    "base_positions_W",
    "box_contact",
    "canonical_axes",
    "carry_plan",
    "grasp_ring",
    "half_extents",
    "make_variant",
    "ring_direction_O",
    "sphere_contact",
]

Arr = NDArray[np.float64]

NAMED_AXES: dict[str, type] = {
    "seed": int,
    "n_vehicles": int,
    "mass_kg": float,
    "mu": float,
    "shape": str,
    "size_m": float,  # or a list of three half extents (box)
    "elevation_deg": float,
    "azimuth0_deg": float,
    "carry_speed_m_s": float,
    "carry_distance_m": float,
}
"""Axis name → value type (``size_m`` may also be a list of three numbers)."""

RING_AXES = frozenset({"n_vehicles", "elevation_deg", "azimuth0_deg", "shape", "size_m"})
"""Axes whose change regenerates the grasp ring."""

_SPACING_STEP_M = 0.005
_MAX_SPACING_STEPS = 400


class VariantError(ValueError):
    """A case that cannot be turned into a scenario (an unknown axis, a plan without a carry leg, ...)."""


@dataclass(frozen=True)
class Grasp:
    """One contact of the ring, object frame: point (m) and unit inward normal."""

    point_O_m: tuple[float, float, float]
    normal_O: tuple[float, float, float]


@dataclass(frozen=True)
class Placement:
    """How the bases are kept apart (the grid's ``[placement]`` table)."""

    min_base_spacing_m: float | None = None  # None: the base's standoff, whatever the spacing
    max_reach_frac: float = 0.95  # of l1 + l2: a grasp further than this from the arm's shoulder is an error


@dataclass(frozen=True)
class VariantInfo:
    """What the variant derived beside the scenario (for the results table)."""

    standoff_m: float
    base_spacing_m: float  # smallest horizontal distance between two bases at the start
    reach_frac: float  # shoulder-to-grasp distance over l1 + l2 (largest over vehicles)


# ---------------------------------------------------------------------------------------------- geometry
def ring_direction_O(azimuth_deg: float, elevation_deg: float) -> Arr:
    """Unit direction from the object's centre at an azimuth (from +x toward +y) and elevation (+ = up, NED)."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), -math.sin(e)])


def sphere_contact(radius_m: float, d_O: Arr) -> Grasp:
    """Contact on a sphere in direction ``d_O``: the surface point and the normal toward the centre."""
    d = np.asarray(d_O, dtype=float) / float(np.linalg.norm(d_O))
    return Grasp(_t3(radius_m * d), _t3(-d))


def box_contact(half_extents_m: Sequence[float], d_O: Arr) -> Grasp:
    """Where the ray from the centre along ``d_O`` leaves the box, and that face's inward normal.

    Ties (an edge or a corner, within 1e-9 relative) go to the face of the lowest axis (x, y, z).
    """
    h = np.asarray(half_extents_m, dtype=float)
    d = np.asarray(d_O, dtype=float) / float(np.linalg.norm(d_O))
    with np.errstate(divide="ignore"):
        t = np.where(np.abs(d) > 1e-12, h / np.abs(d), np.inf)
    t_min = float(t.min())
    k = int(np.flatnonzero(t <= t_min * (1.0 + 1e-9))[0])
    p = t_min * d
    p[k] = math.copysign(h[k], d[k])  # exactly on the face
    n = np.zeros(3)
    n[k] = -math.copysign(1.0, d[k])
    return Grasp(_t3(p), _t3(n))


def half_extents(shape: str, size: Any) -> tuple[float, float, float]:
    """``object.size_m`` from the ``size_m`` axis: sphere (r, r, r); box: cube edge a → a/2 each, or 3 half extents."""
    if shape == "sphere":
        if isinstance(size, list | tuple):
            raise VariantError(f"size_m: a sphere's size is its radius (a number), got {size!r}")
        r = _positive(size, "size_m")
        return (r, r, r)
    if shape == "box":
        if isinstance(size, list | tuple):
            if len(size) != 3:
                raise VariantError(f"size_m: a box's half extents are three numbers, got {size!r}")
            hx, hy, hz = (_positive(s, "size_m") for s in size)
            return (hx, hy, hz)
        a = _positive(size, "size_m") / 2.0
        return (a, a, a)
    raise VariantError(f"shape: expected 'sphere' or 'box', got {shape!r}")


def grasp_ring(shape: str, size_O_m: Sequence[float], n: int, elevation_deg: float,
               azimuth0_deg: float = 0.0) -> tuple[Grasp, ...]:
    """N contacts equally spaced in azimuth at one elevation on the object (``size_O_m`` = ``object.size_m``)."""
    if n < 2:
        raise VariantError(f"n_vehicles: expected an integer ≥ 2, got {n}")
    out = []
    for i in range(n):
        d = ring_direction_O(azimuth0_deg + 360.0 * i / n, elevation_deg)
        out.append(sphere_contact(size_O_m[0], d) if shape == "sphere" else box_contact(size_O_m, d))
    return tuple(out)


def base_positions_W(grasps: Sequence[Grasp], standoff_m: float, base_above_grasp_m: float,
                     object_W_m: Sequence[float] = (0.0, 0.0, 0.0)) -> Arr:
    """The plant's nominal base positions (N, 3), object at ``object_W_m`` with identity attitude: each base
    ``standoff_m`` out from its grasp point against the horizontal part of the inward normal (+x if vertical)
    and ``base_above_grasp_m`` above it (:func:`qmhil.plant.physics.initial_configuration`)."""
    c = np.asarray(object_W_m, dtype=float)
    out = []
    for g in grasps:
        n_h = np.array([g.normal_O[0], g.normal_O[1], 0.0])
        if np.linalg.norm(n_h) < 1e-9:
            n_h = np.array([1.0, 0.0, 0.0])
        inward = n_h / np.linalg.norm(n_h)
        out.append(c + np.asarray(g.point_O_m) - standoff_m * inward + np.array([0.0, 0.0, -base_above_grasp_m]))
    return np.array(out)


def min_spacing_m(p_W: Arr) -> float:
    """Smallest horizontal distance between two of the points (rows of ``p_W``)."""
    best = math.inf
    for i in range(len(p_W)):
        for j in range(i + 1, len(p_W)):
            best = min(best, float(np.hypot(*(p_W[i, :2] - p_W[j, :2]))))
    return best


# ---------------------------------------------------------------------------------------------- trajectory
def carry_plan(waypoints: Sequence[Sequence[float]], duration_s: float, *, distance_m: float | None = None,
               speed_m_s: float | None = None) -> tuple[list[list[float]], float]:
    """Rewrite the one horizontal leg of a waypoint plan (``[t_s, dx, dy, dz]``, from an implicit [0, 0, 0, 0]).

    The carry leg gets length ``distance_m`` along its old direction and duration distance / ``speed_m_s``
    (mean speed); later waypoints move by the change of the leg's displacement and duration. Returns the new
    waypoints and the new scenario duration (the old settle time after the last waypoint kept).
    """
    pts = [[0.0, 0.0, 0.0, 0.0]] + [[float(x) for x in w] for w in waypoints]
    if any(len(w) != 4 for w in pts):
        raise VariantError("behavior.trajectory.waypoints: expected [t_s, dx, dy, dz] rows")
    legs = [k for k in range(1, len(pts)) if math.hypot(pts[k][1] - pts[k - 1][1], pts[k][2] - pts[k - 1][2]) > 1e-9]
    if len(legs) != 1:
        raise VariantError(f"carry_speed_m_s/carry_distance_m: the base plan needs exactly one horizontal (carry) "
                           f"leg, it has {len(legs)}")
    k = legs[0]
    a, b = pts[k - 1], pts[k]
    h_old = np.array([b[1] - a[1], b[2] - a[2]])
    d_old = float(np.linalg.norm(h_old))
    T_old = b[0] - a[0]
    if T_old <= 0:
        raise VariantError("behavior.trajectory.waypoints: the carry leg's times do not increase")
    dist = d_old if distance_m is None else _positive(distance_m, "carry_distance_m")
    speed = d_old / T_old if speed_m_s is None else _positive(speed_m_s, "carry_speed_m_s")
    T_new = dist / speed
    dh = (dist / d_old - 1.0) * h_old
    dt = T_new - T_old
    settle = max(float(duration_s) - pts[-1][0], 0.0)
    out = []
    for j, w in enumerate(pts[1:], start=1):
        if j >= k:
            w = [w[0] + dt, w[1] + float(dh[0]), w[2] + float(dh[1]), w[3]]
        out.append([round(x, 9) for x in w])
    return out, round(out[-1][0] + settle, 9)


# ---------------------------------------------------------------------------------------------- variants
def canonical_axes(axes: Mapping[str, Any]) -> dict[str, Any]:
    """Axis values with named axes coerced to their type (so 1 and 1.0 give the same case id)."""
    out: dict[str, Any] = {}
    for key in sorted(axes):
        v = axes[key]
        tp = NAMED_AXES.get(key)
        if "." not in key and tp is None:
            raise VariantError(f"{key}: unknown axis (named axes: {', '.join(NAMED_AXES)}; or a dotted "
                               "scenario field such as allocation.fn_min_N)")
        if tp is float and isinstance(v, list | tuple) and key == "size_m":
            v = [float(x) for x in v]
        elif tp is float and isinstance(v, int | float) and not isinstance(v, bool):
            v = float(v)
        elif tp is int and isinstance(v, float) and v.is_integer():
            v = int(v)
        out[key] = v
    return out


def make_variant(base: Mapping[str, Any], axes: Mapping[str, Any], *, placement: Placement = Placement(),
                 fixed: Mapping[str, Any] | None = None) -> tuple[dict[str, Any], VariantInfo]:
    """The raw scenario dict of one case, and what was derived for it. ``fixed``: dotted overrides for all."""
    raw: dict[str, Any] = copy.deepcopy(dict(base))
    axes = canonical_axes(axes)
    for key, value in {**(fixed or {}), **{k: v for k, v in axes.items() if "." in k}}.items():
        _set_dotted(raw, key, copy.deepcopy(value))
    obj = _table(raw, "object")
    if "seed" in axes:
        raw["random_seed"] = axes["seed"]
    if "mass_kg" in axes:
        obj["mass_kg"] = axes["mass_kg"]
    if "mu" in axes:
        obj["mu"] = axes["mu"]
    if {"mass_kg", "shape", "size_m"} & axes.keys():
        obj.pop("inertia_kgm2", None)
    shape = str(axes.get("shape", obj.get("shape", "sphere")))
    if {"shape", "size_m"} & axes.keys():
        size_axis = axes.get("size_m")
        if size_axis is None:  # shape changed alone: keep the base's scale
            base_size = obj.get("size_m", [0.1, 0.1, 0.1])
            size_axis = base_size[0] if shape == "sphere" else 2.0 * float(base_size[0])
        size = half_extents(shape, size_axis)
        obj["shape"] = shape
        obj["size_m"] = list(size)
        p0 = list(obj.get("initial_position_W_m", [0.0, 0.0, -1.0]))
        obj["initial_position_W_m"] = [p0[0], p0[1], -size[2]]
    size_O = tuple(float(s) for s in obj.get("size_m", [0.1, 0.1, 0.1]))
    vehicles = raw.get("vehicles", [])
    if not isinstance(vehicles, list) or not vehicles or not all(isinstance(v, dict) for v in vehicles):
        raise VariantError("vehicles: the base needs at least one [[vehicles]] table")
    defaults = raw.get("vehicle_defaults", {})
    if RING_AXES & axes.keys():
        n = int(axes.get("n_vehicles", _table(raw, "team").get("n_vehicles", len(vehicles))))
        elev0, az0 = _base_ring_angles(vehicles[0], defaults)
        grasps = grasp_ring(shape, size_O, n, float(axes.get("elevation_deg", elev0)),
                            float(axes.get("azimuth0_deg", az0)))
        names: list[str] = []
        new_vehicles = []
        for i, g in enumerate(grasps):
            v = copy.deepcopy(vehicles[min(i, len(vehicles) - 1)])
            name = str(v.get("name", f"qm{i}")) if i < len(vehicles) else f"qm{i}"
            while name in names:
                name += "_"
            names.append(name)
            v["name"] = name
            v["grasp_point_O_m"] = [round(x, 12) for x in g.point_O_m]
            v["grasp_normal_O"] = [round(x, 12) for x in g.normal_O]
            new_vehicles.append(v)
        raw["vehicles"] = new_vehicles
        _table(raw, "team")["n_vehicles"] = n
    info = _place(raw, placement)
    if {"carry_speed_m_s", "carry_distance_m"} & axes.keys():
        traj = _table(_table(raw, "behavior"), "trajectory")
        if traj.get("kind") != "waypoints":
            raise VariantError("carry_speed_m_s/carry_distance_m: the base's behavior.trajectory.kind must be "
                               f"'waypoints', got {traj.get('kind')!r}")
        wps, dur = carry_plan(traj.get("waypoints", []), float(raw.get("duration_s", 10.0)),
                              distance_m=axes.get("carry_distance_m"), speed_m_s=axes.get("carry_speed_m_s"))
        traj["waypoints"] = wps
        raw["duration_s"] = dur
    return raw, info


# ---------------------------------------------------------------------------------------------- helpers
def _place(raw: dict[str, Any], placement: Placement) -> VariantInfo:
    """Widen the standoff (all vehicles alike) to the placement's spacing; the result's geometry."""
    defaults = raw.get("vehicle_defaults", {})
    vehicles = raw["vehicles"]

    def eff(v: Mapping[str, Any], key: str, dflt: Any) -> Any:
        return v.get(key, defaults.get(key, dflt))

    grasps = [Grasp(_t3(np.asarray(eff(v, "grasp_point_O_m", (0.1, 0.0, 0.0)), dtype=float)),
                    _t3(np.asarray(eff(v, "grasp_normal_O", (-1.0, 0.0, 0.0)), dtype=float))) for v in vehicles]
    standoffs = [float(eff(v, "standoff_m", 0.5)) for v in vehicles]
    above = [float(eff(v, "base_above_grasp_m", 0.25)) for v in vehicles]

    def spacing(so: Sequence[float]) -> float:
        return min_spacing_m(np.vstack([base_positions_W([g], s_m, a)
                                        for g, s_m, a in zip(grasps, so, above, strict=True)]))

    if placement.min_base_spacing_m is not None:
        s = max(standoffs)
        for _ in range(_MAX_SPACING_STEPS):
            if spacing([max(s, so) for so in standoffs]) >= placement.min_base_spacing_m - 1e-9:
                break
            s = round(s + _SPACING_STEP_M, 6)
        else:
            got = spacing([max(s, so) for so in standoffs])
            raise VariantError(f"placement.min_base_spacing_m: no standoff up to {s:.2f} m keeps the bases "
                               f"{placement.min_base_spacing_m} m apart (closest pair {got:.3f} m: grasps on one "
                               "face of a box move apart only along the face)")
        for i, v in enumerate(vehicles):
            if s > standoffs[i] + 1e-12:
                v["standoff_m"] = s
                standoffs[i] = s
    reach = []
    for v, so, a in zip(vehicles, standoffs, above, strict=True):
        links = eff(v, "links", None)
        mount = eff(v, "arm_mount_B_m", (0.0, 0.0, 0.08))
        lengths = [float(lk.get("length_m", 0.4)) for lk in links] if links else [0.4, 0.3]
        reach.append(math.hypot(so - float(mount[0]), a - float(mount[2])) / sum(lengths[:2]))
    worst = max(reach)
    if worst > placement.max_reach_frac:
        raise VariantError(f"placement: the grasp is {worst:.0%} of the arm's reach away from its shoulder at "
                           f"standoff {max(standoffs):.3f} m (limit {placement.max_reach_frac:.0%})")
    return VariantInfo(round(max(standoffs), 6), round(spacing(standoffs), 6), round(worst, 6))


def _base_ring_angles(v0: Mapping[str, Any], defaults: Mapping[str, Any]) -> tuple[float, float]:
    p = v0.get("grasp_point_O_m", defaults.get("grasp_point_O_m", (0.1, 0.0, 0.0)))
    x, y, z = (float(c) for c in p)
    return math.degrees(math.atan2(-z, math.hypot(x, y))), math.degrees(math.atan2(y, x))


def _table(raw: dict[str, Any], key: str) -> dict[str, Any]:
    t = raw.setdefault(key, {})
    if not isinstance(t, dict):
        raise VariantError(f"{key}: expected a table")
    return t


def _set_dotted(raw: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    d = raw
    for p in parts[:-1]:
        nxt = d.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise VariantError(f"{key}: {p} is not a table")
        d = nxt
    d[parts[-1]] = value


def _positive(x: Any, name: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) or x <= 0:
        raise VariantError(f"{name}: expected a positive number, got {x!r}")
    return float(x)


def _t3(a: Arr) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))
