"""Sweep grid files: which cases an envelope sweep flies, read from TOML and validated with one-line errors.

A grid file has one top-level table ``[sweep]`` (nothing else; that is how a grid is told from a scenario)::

    [sweep]
    name = "envelope"               # default: the file's stem; the default output is runs/sweep/<name>
    base = "transport.toml"         # the base scenario, relative to this file
    duration_cap_s = 3.0            # optional: no case flies longer than this (simulated s)
    heatmaps = [["mass_kg", "mu"]]  # pairs of axes drawn as held / refused / lost maps

    [sweep.axes]                    # each axis a list of levels (named axes: qmhil.sweep.variants)
    n_vehicles = [3, 4]
    mu = [0.6, 0.8]
    "allocation.fn_min_N" = [1.0, 2.0]   # a dotted key is a scenario override axis (like --set)

    [sweep.design]                  # optional; default a full factorial
    kind = "lhs"                    # "factorial" | "random" | "lhs" | "slices"
    points = 70                     # random / lhs: points drawn from the product of the non-crossed axes
    seed = 15                       # the design's own random seed (not the scenarios')
    cross = ["seed"]                # axes crossed in full with every point (3 seeds → 3 cases per point)
    exclude = [{ shape = "box", n_vehicles = [5, 6] }]  # points matching every key (a list: any of) dropped
    base_point = { mu = 0.8 }       # slices: the point the slices go through (default: each axis' first level)

    [sweep.placement]               # optional (qmhil.sweep.variants.Placement)
    min_base_spacing_m = 0.6

    [sweep.set]                     # optional: overrides applied to every case (dotted keys or nested tables)
    "allocation.slip_margin" = 0.3

Designs (:func:`design_points`), all deterministic for a given file:

* ``factorial``: the full product of the axes, in file order;
* ``random``: ``points`` distinct points drawn uniformly without replacement from the product of the
  non-crossed axes (excluded points skipped), then crossed;
* ``lhs``: a Latin hypercube on the levels: each non-crossed axis' levels appear equally often (±1) over the
  ``points``, paired at random. A point an ``exclude`` rule drops gets the rule's *first* axis re-drawn among
  the levels that make it valid (``{ shape = "box", n_vehicles = [5, 6] }``: such a box becomes a sphere,
  the team sizes keep their balance); a duplicate is replaced by a random distinct point; then crossed;
* ``slices``: the base point, every one-axis slice through it, and the full 2-D grid of every heat-map pair
  (other axes at the base point); then crossed.

A case's id (:func:`case_id`) is a hash of its canonical axis values, so it survives reordering the file and
adding levels; the grid's :func:`fingerprint` (base file, fixed overrides, placement, duration cap) is
stored with every result so that a changed grid re-flies its cases instead of reusing stale ones.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qmhil.config import ConfigError, read_toml, scenario_from_dict
from qmhil.sweep.variants import NAMED_AXES, Placement, canonical_axes

__all__ = [
    "DESIGN_KINDS",
    "Case",
    "Design",
    "Grid",
    "GridError",
    "case_id",
    "design_points",
    "fingerprint",
    "grid_cases",
    "is_grid_file",
    "load_grid",
]

DESIGN_KINDS = ("factorial", "random", "lhs", "slices")


class GridError(ConfigError):
    """A grid file that cannot be used; one line: ``file: field: problem`` (the CLI prints it, exit 2)."""


@dataclass(frozen=True)
class Design:
    kind: str = "factorial"
    points: int | None = None  # random / lhs
    seed: int = 0
    cross: tuple[str, ...] = ()
    exclude: tuple[tuple[tuple[str, tuple[Any, ...]], ...], ...] = ()  # rules: ((axis, allowed values), ...)
    base_point: tuple[tuple[str, Any], ...] = ()  # slices


@dataclass(frozen=True)
class Grid:
    """A loaded grid file."""

    name: str
    path: Path
    base_path: Path
    base_raw: dict[str, Any] = field(compare=False, repr=False)  # the base scenario's TOML as read
    axes: tuple[tuple[str, tuple[Any, ...]], ...] = ()  # (name, levels) in file order
    design: Design = field(default_factory=Design)
    duration_cap_s: float | None = None
    heatmaps: tuple[tuple[str, str], ...] = ()
    placement: Placement = field(default_factory=Placement)
    fixed: dict[str, Any] = field(default_factory=dict, compare=False)  # dotted overrides for every case

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(a for a, _ in self.axes)

    def levels(self, axis: str) -> tuple[Any, ...]:
        return dict(self.axes)[axis]


@dataclass(frozen=True)
class Case:
    """One case of a sweep: its id and axis values (canonical)."""

    case_id: str
    axes: dict[str, Any] = field(compare=False)


# ---------------------------------------------------------------------------------------------- loading
def is_grid_file(path: str | Path) -> bool:
    """True if ``path`` is a TOML file with a top-level ``[sweep]`` table (a grid, not a scenario)."""
    try:
        return "sweep" in tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


def load_grid(path: str | Path) -> Grid:
    """Read and validate a grid file (and its base scenario)."""
    p = Path(path)
    raw = _read_toml(p, p)
    extra = sorted(set(raw) - {"sweep"})
    if "sweep" not in raw or not isinstance(raw["sweep"], dict):
        raise GridError(f"{p}: sweep: expected a [sweep] table (a grid file; scenario files go to qmhil run)")
    if extra:
        raise GridError(f"{p}: {extra[0]}: unknown key (a grid file has only the [sweep] table)")
    s: dict[str, Any] = raw["sweep"]
    _known(p, "sweep", s, {"name", "base", "duration_cap_s", "heatmaps", "axes", "design", "placement", "set"})
    name = s.get("name", p.stem)
    if not isinstance(name, str) or not name or "/" in name:
        raise GridError(f"{p}: sweep.name: expected a non-empty string without '/', got {name!r}")
    base = s.get("base")
    if not isinstance(base, str):
        raise GridError(f"{p}: sweep.base: expected the base scenario's path (a string, relative to the grid)")
    base_path = (p.parent / base).resolve() if not Path(base).is_absolute() else Path(base)
    if not base_path.is_file():
        raise GridError(f"{p}: sweep.base: {base_path}: file not found")
    base_raw = _read_toml(p, base_path, field_name="sweep.base")
    try:
        scenario_from_dict(base_raw, source=str(base_path))
    except ConfigError as e:
        raise GridError(f"{p}: sweep.base: {e}") from None
    cap = s.get("duration_cap_s")
    if cap is not None and not _is_pos(cap):
        raise GridError(f"{p}: sweep.duration_cap_s: expected a positive number, got {cap!r}")
    axes = _axes(p, s.get("axes"))
    names = [a for a, _ in axes]
    design = _design(p, s.get("design", {}), dict(axes))
    heat = s.get("heatmaps", [])
    if not isinstance(heat, list) or not all(isinstance(h, list) and len(h) == 2 for h in heat):
        raise GridError(f"{p}: sweep.heatmaps: expected a list of [axis, axis] pairs, got {heat!r}")
    for i, (a, b) in enumerate(heat):
        for ax in (a, b):
            if ax not in names:
                raise GridError(f"{p}: sweep.heatmaps[{i}]: {ax!r} is not an axis of sweep.axes")
        if a == b:
            raise GridError(f"{p}: sweep.heatmaps[{i}]: expected two different axes, got {a!r} twice")
    placement = _placement(p, s.get("placement", {}))
    fixed_raw = s.get("set", {})
    if not isinstance(fixed_raw, dict):
        raise GridError(f"{p}: sweep.set: expected a table of scenario overrides")
    return Grid(name=name, path=p, base_path=base_path, base_raw=base_raw, axes=tuple(axes), design=design,
                duration_cap_s=None if cap is None else float(cap), heatmaps=tuple((a, b) for a, b in heat),
                placement=placement, fixed=dict(_flatten(fixed_raw)))


# ---------------------------------------------------------------------------------------------- cases
def case_id(axes: Mapping[str, Any]) -> str:
    """Stable id of a case: ``c`` + 12 hex digits of the SHA-256 of its canonical axes (sorted JSON)."""
    text = json.dumps(canonical_axes(axes), sort_keys=True, separators=(",", ":"))
    return "c" + hashlib.sha256(text.encode()).hexdigest()[:12]


def fingerprint(grid: Grid) -> str:
    """Hash of what, besides its axes, decides a case's result: base file, overrides, placement, cap."""
    doc = {"base": grid.base_raw, "set": grid.fixed, "cap": grid.duration_cap_s,
           "placement": [grid.placement.min_base_spacing_m, grid.placement.max_reach_frac]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def grid_cases(grid: Grid) -> list[Case]:
    """The grid's cases, in design order, duplicates removed."""
    seen: set[str] = set()
    out = []
    for pt in design_points(grid):
        cid = case_id(pt)
        if cid not in seen:
            seen.add(cid)
            out.append(Case(cid, canonical_axes(pt)))
    return out


def design_points(grid: Grid) -> list[dict[str, Any]]:
    """Every case's axis values under the grid's design (see the module docstring)."""
    d = grid.design
    crossed = [(a, lv) for a, lv in grid.axes if a in d.cross]
    free = [(a, lv) for a, lv in grid.axes if a not in d.cross]
    rng = np.random.default_rng(d.seed)
    if d.kind == "factorial":
        base_pts = [dict(zip([a for a, _ in free], combo, strict=True))
                    for combo in itertools.product(*[lv for _, lv in free])]
    elif d.kind == "random":
        base_pts = _random_points(free, d, rng, int(d.points or 0), [])
    elif d.kind == "lhs":
        base_pts = _lhs_points(free, d, rng, int(d.points or 0))
    elif d.kind == "slices":
        base_pts = _slice_points(free, grid)
    else:  # validated at load
        raise AssertionError(d.kind)
    out = []
    for pt in base_pts:
        for combo in itertools.product(*[lv for _, lv in crossed]):
            full = {**pt, **dict(zip([a for a, _ in crossed], combo, strict=True))}
            if not _excluded(full, d.exclude):
                out.append({a: full[a] for a in grid.axis_names})
    return out


# ---------------------------------------------------------------------------------------------- designs
def _random_points(free: Sequence[tuple[str, tuple[Any, ...]]], d: Design, rng: np.random.Generator, n: int,
                   have: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Add distinct, non-excluded points drawn uniformly from the product to ``have`` until it has ``n``."""
    names = [a for a, _ in free]
    sizes = [len(lv) for _, lv in free]
    total = math.prod(sizes)
    keys = {_key(p) for p in have}
    out = list(have)

    def point(index: int) -> dict[str, Any]:
        pt = {}
        for a, (_, lv), size in zip(names, free, sizes, strict=True):
            index, r = divmod(index, size)
            pt[a] = lv[r]
        return pt

    order: Iterable[int] = rng.permutation(total) if total <= 2_000_000 else (
        int(rng.integers(total)) for _ in range(50 * n + 1000))
    for idx in order:
        if len(out) >= n:
            break
        pt = point(int(idx))
        k = _key(pt)
        if k in keys or _excluded_partial(pt, d.exclude):
            continue
        keys.add(k)
        out.append(pt)
    return out


def _lhs_points(free: Sequence[tuple[str, tuple[Any, ...]]], d: Design, rng: np.random.Generator,
                n: int) -> list[dict[str, Any]]:
    cols = []
    for _, lv in free:
        order = rng.permutation(len(lv))
        col = np.tile(order, -(-n // len(lv)))[:n]
        cols.append(rng.permutation(col))
    levels = dict(free)
    pts: list[dict[str, Any]] = []
    keys: set[str] = set()
    for j in range(n):
        pt = _repair({a: lv[int(cols[k][j])] for k, (a, lv) in enumerate(free)}, levels, d, rng)
        if pt is None:
            continue
        key = _key(pt)
        if key not in keys:
            keys.add(key)
            pts.append(pt)
    return _random_points(free, d, rng, n, pts)


def _repair(pt: dict[str, Any], levels: Mapping[str, tuple[Any, ...]], d: Design,
            rng: np.random.Generator) -> dict[str, Any] | None:
    """An excluded point with the first axis of the rule it breaks re-drawn among the levels that make it
    valid (the other axes keep their Latin-hypercube levels); None if no level does."""
    for _ in range(len(d.exclude) + 1):
        broken = [r for r in d.exclude if all(k in pt for k, _ in r) and _excluded(pt, [r])]
        if not broken:
            return pt
        axis = broken[0][0][0]
        ok = [v for v in levels[axis] if not _excluded_partial({**pt, axis: v}, d.exclude)]
        if not ok:
            return None
        pt = {**pt, axis: ok[int(rng.integers(len(ok)))]}
    return None


def _slice_points(free: Sequence[tuple[str, tuple[Any, ...]]], grid: Grid) -> list[dict[str, Any]]:
    base = {a: lv[0] for a, lv in free}
    base.update({a: v for a, v in grid.design.base_point if a in base})
    pts = [dict(base)]
    for a, lv in free:
        pts += [{**base, a: v} for v in lv]
    free_names = {a for a, _ in free}
    for a, b in grid.heatmaps:
        if a in free_names and b in free_names:
            pts += [{**base, a: va, b: vb} for va in grid.levels(a) for vb in grid.levels(b)]
    return pts


def _excluded(pt: Mapping[str, Any], rules: Sequence[tuple[tuple[str, tuple[Any, ...]], ...]]) -> bool:
    return any(all(k in pt and _key(pt[k]) in {_key(v) for v in allowed} for k, allowed in rule) for rule in rules)


def _excluded_partial(pt: Mapping[str, Any], rules: Sequence[tuple[tuple[str, tuple[Any, ...]], ...]]) -> bool:
    """Excluded whatever the crossed axes: every rule key present in ``pt`` matches and none is missing."""
    return _excluded(pt, [r for r in rules if all(k in pt for k, _ in r)])


def _key(x: Any) -> str:
    return json.dumps(x, sort_keys=True)


# ---------------------------------------------------------------------------------------------- validation
def _read_toml(grid: Path, p: Path, field_name: str = "") -> dict[str, Any]:
    return read_toml(p, f"{grid}: {field_name}: {p}" if field_name else f"{p}", GridError)


def _known(p: Path, where: str, table: Mapping[str, Any], keys: set[str]) -> None:
    for k in table:
        if k not in keys:
            raise GridError(f"{p}: {where}.{k}: unknown key (known keys here: {', '.join(sorted(keys))})")


def _flatten(t: Mapping[str, Any], prefix: str = "") -> Iterable[tuple[str, Any]]:
    for k, v in t.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from _flatten(v, key)
        else:
            yield key, v


def _axes(p: Path, raw: Any) -> list[tuple[str, tuple[Any, ...]]]:
    if not isinstance(raw, dict) or not raw:
        raise GridError(f"{p}: sweep.axes: expected a table of axes, each a list of levels")
    out = []
    for name, levels in _flatten(raw):
        where = f"sweep.axes.{name}"
        if "." not in name and name not in NAMED_AXES:
            raise GridError(f"{p}: {where}: unknown axis (named axes: {', '.join(NAMED_AXES)}; or a dotted "
                            "scenario field such as allocation.fn_min_N)")
        if not isinstance(levels, list) or not levels:
            raise GridError(f"{p}: {where}: expected a non-empty list of levels, got {levels!r}")
        for i, v in enumerate(levels):
            problem = _level_problem(name, v)
            if problem:
                raise GridError(f"{p}: {where}[{i}]: expected {problem}, got {v!r}")
        canon = [canonical_axes({name: v})[name] for v in levels] if "." not in name else list(levels)
        if len({_key(v) for v in canon}) != len(canon):
            raise GridError(f"{p}: {where}: levels must be distinct, got {levels!r}")
        out.append((name, tuple(canon)))
    return out


def _level_problem(name: str, v: Any) -> str:
    tp = NAMED_AXES.get(name)
    if tp is None:
        return ""
    if name == "shape":
        return "" if v in ("sphere", "box") else "'sphere' or 'box'"
    if name == "size_m":
        if isinstance(v, list):
            return "" if len(v) == 3 and all(_is_pos(x) for x in v) else "a positive number or three half extents"
        return "" if _is_pos(v) else "a positive number (sphere: radius; box: cube edge) or three half extents"
    if tp is int:
        ok = isinstance(v, int) and not isinstance(v, bool)
        if name == "n_vehicles":
            return "" if ok and v >= 2 else "an integer ≥ 2"
        return "" if ok else "an integer"
    if name in ("elevation_deg", "azimuth0_deg"):
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        if name == "elevation_deg" and ok and not -90.0 < v < 90.0:
            return "an angle in (−90°, 90°)"
        return "" if ok else "a number (degrees)"
    return "" if _is_pos(v) else "a positive number"


def _design(p: Path, raw: Any, axes: Mapping[str, tuple[Any, ...]]) -> Design:
    if not isinstance(raw, dict):
        raise GridError(f"{p}: sweep.design: expected a table")
    _known(p, "sweep.design", raw, {"kind", "points", "seed", "cross", "exclude", "base_point"})
    kind = raw.get("kind", "factorial")
    if kind not in DESIGN_KINDS:
        raise GridError(f"{p}: sweep.design.kind: expected one of {', '.join(DESIGN_KINDS)}, got {kind!r}")
    points = raw.get("points")
    if kind in ("random", "lhs"):
        if not isinstance(points, int) or isinstance(points, bool) or points < 1:
            raise GridError(f"{p}: sweep.design.points: expected a positive integer for a {kind} design, "
                            f"got {points!r}")
    elif points is not None:
        raise GridError(f"{p}: sweep.design.points: only for a random or lhs design (this one is {kind})")
    seed = raw.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise GridError(f"{p}: sweep.design.seed: expected a non-negative integer, got {seed!r}")
    cross = raw.get("cross", [])
    if not isinstance(cross, list) or any(c not in axes for c in cross):
        raise GridError(f"{p}: sweep.design.cross: expected a list of axes of sweep.axes, got {cross!r}")
    rules = []
    excl = raw.get("exclude", [])
    if not isinstance(excl, list):
        raise GridError(f"{p}: sweep.design.exclude: expected a list of tables")
    for i, rule in enumerate(excl):
        if not isinstance(rule, dict) or not rule:
            raise GridError(f"{p}: sweep.design.exclude[{i}]: expected a table {{axis = value or [values]}}")
        items = []
        for k, v in rule.items():
            if k not in axes:
                raise GridError(f"{p}: sweep.design.exclude[{i}].{k}: not an axis of sweep.axes")
            vals = v if isinstance(v, list) else [v]  # size_m half extents: a list of lists
            items.append((k, tuple(canonical_axes({k: x})[k] if "." not in k else x for x in vals)))
        rules.append(tuple(items))
    bp = raw.get("base_point", {})
    if not isinstance(bp, dict):
        raise GridError(f"{p}: sweep.design.base_point: expected a table {{axis = level}}")
    base_point = []
    for k, v in bp.items():
        if k not in axes:
            raise GridError(f"{p}: sweep.design.base_point.{k}: not an axis of sweep.axes")
        cv = canonical_axes({k: v})[k] if "." not in k else v
        if _key(cv) not in {_key(x) for x in axes[k]}:
            raise GridError(f"{p}: sweep.design.base_point.{k}: {v!r} is not one of the axis' levels")
        base_point.append((k, cv))
    return Design(kind=kind, points=points, seed=seed, cross=tuple(cross), exclude=tuple(rules),
                  base_point=tuple(base_point))


def _placement(p: Path, raw: Any) -> Placement:
    if not isinstance(raw, dict):
        raise GridError(f"{p}: sweep.placement: expected a table")
    _known(p, "sweep.placement", raw, {"min_base_spacing_m", "max_reach_frac"})
    sp = raw.get("min_base_spacing_m")
    if sp is not None and not _is_pos(sp):
        raise GridError(f"{p}: sweep.placement.min_base_spacing_m: expected a positive number, got {sp!r}")
    reach = raw.get("max_reach_frac", Placement.max_reach_frac)
    if not _is_pos(reach) or reach > 1.0:
        raise GridError(f"{p}: sweep.placement.max_reach_frac: expected a number in (0, 1], got {reach!r}")
    return Placement(None if sp is None else float(sp), float(reach))


def _is_pos(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) and x > 0
