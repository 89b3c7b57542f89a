"""The result of ``qmhil check``: one row per limit (worst vehicle first), the verdict, and its sentence."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

__all__ = ["KINDS", "CheckReport", "CheckRow", "VehicleValue"]

KINDS = ("geometry", "thrust", "tilt", "torque", "friction", "stability")
"""Binding categories in the order a refusal names them: the physics of placing and lifting first, the grasp's
friction next, the controller's stability bound last (a case refused by an earlier kind is infeasible
whatever the controller)."""


@dataclass(frozen=True)
class VehicleValue:
    """One vehicle's (or the team's) value of a limit: ``required ≤ available`` passes."""

    vehicle: str
    required: float
    available: float
    t_s: float | None = None  # time of the worst sample

    @property
    def margin(self) -> float:
        return self.available - self.required


@dataclass(frozen=True)
class CheckRow:
    """One limit. Every limit reads ``required ≤ available``; ``status`` "warn" is reported, never binding."""

    key: str  # stable identifier, e.g. "thrust", "stability"
    limit: str  # short label for the table, e.g. "thrust, 30 % reserve"
    kind: str  # one of KINDS: the category a refusal names
    unit: str
    values: tuple[VehicleValue, ...]  # per vehicle (or one for the team)
    note: str = ""  # how the numbers were obtained, or the worst sample's detail
    warn_only: bool = False  # an advisory limit (e.g. rotor clearance the plant does not model)

    @property
    def worst(self) -> VehicleValue:
        """The vehicle with the smallest margin relative to its available value."""
        return min(self.values, key=lambda v: v.margin / max(abs(v.available), 1e-12))

    @property
    def required(self) -> float:
        return self.worst.required

    @property
    def available(self) -> float:
        return self.worst.available

    @property
    def margin(self) -> float:
        return self.worst.margin

    @property
    def ok(self) -> bool:
        return all(math.isfinite(v.required) and v.required <= v.available for v in self.values)

    @property
    def status(self) -> str:
        if self.ok:
            return "ok"
        return "warn" if self.warn_only else "fail"

    def to_dict(self) -> dict[str, Any]:
        w = self.worst
        return {
            "key": self.key, "limit": self.limit, "kind": self.kind, "unit": self.unit, "status": self.status,
            "vehicle": w.vehicle, "required": _num(w.required), "available": _num(w.available),
            "margin": _num(w.margin), "t_s": w.t_s, "note": self.note,
            "per_vehicle": [{"vehicle": v.vehicle, "required": _num(v.required), "available": _num(v.available),
                             "margin": _num(v.margin), "t_s": v.t_s} for v in self.values],
        }  # fmt: skip


@dataclass(frozen=True)
class CheckReport:
    """``accepted``; else ``binding`` (one of KINDS) and ``sentence`` (one sentence: the limit and what lifts it)."""

    scenario: str
    accepted: bool
    binding: str  # "" when accepted
    sentence: str  # "" when accepted
    rows: tuple[CheckRow, ...]
    samples: int  # reference samples evaluated
    dt_s: float  # their spacing
    facts: dict[str, Any] = field(default_factory=dict)  # the numbers behind the sentence's suggestion

    @property
    def failed(self) -> tuple[CheckRow, ...]:
        return tuple(r for r in self.rows if r.status == "fail")

    @property
    def warnings(self) -> tuple[CheckRow, ...]:
        return tuple(r for r in self.rows if r.status == "warn")

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario, "accepted": self.accepted, "binding": self.binding,
            "sentence": self.sentence, "samples": self.samples, "dt_s": self.dt_s,
            "rows": [r.to_dict() for r in self.rows], "facts": {k: _plain(v) for k, v in self.facts.items()},
        }  # fmt: skip


def _num(x: float) -> float | None:
    """JSON has no inf/NaN: an unbounded or undefined value is null."""
    return float(x) if math.isfinite(x) else None


def _plain(x: Any) -> Any:
    if isinstance(x, float):
        return _num(x)
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    return x
