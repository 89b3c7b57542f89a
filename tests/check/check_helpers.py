"""Scenarios with a known answer for the check's tests: a ring of N contacts on a sphere, and the shipped configs."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from qmhil.check import CheckReport, CheckRow
from qmhil.config import Scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
SHIPPED = ("paper_fig4", "paper_fig5", "transport", "transport6")


def ring(n: int, elevation_deg: float, radius_m: float = 0.1) -> list[dict[str, Any]]:
    """N vehicles on a ring around the object's vertical axis, each contact ``elevation_deg`` below the
    equator (NED: +z down, so a positive elevation puts the contact under the centre and tilts its inward
    normal up by the same angle)."""
    e = math.radians(elevation_deg)
    out = []
    for i in range(n):
        phi = 2.0 * math.pi * i / n
        c = [radius_m * math.cos(e) * math.cos(phi), radius_m * math.cos(e) * math.sin(phi), radius_m * math.sin(e)]
        out.append({"name": f"qm{i}", "grasp_point_O_m": c, "grasp_normal_O": [-x / radius_m for x in c]})
    return out


def ring_scenario(n: int = 3, elevation_deg: float = 20.0, mu: float = 0.8, mass_kg: float = 0.4,
                  slip_margin: float = 0.3, fn_min_N: float = 0.0, duration_s: float = 1.0,
                  **sections: Any) -> Scenario:
    """A team of ``n`` holding a sphere (by default at rest: a hold reference) with the given grasp ring;
    ``sections`` update the scenario's tables (e.g. ``behavior={"trajectory": {...}}``)."""
    raw: dict[str, Any] = {
        "name": "ring",
        "duration_s": duration_s,
        "team": {"n_vehicles": n},
        "vehicle_defaults": {"standoff_m": 0.3, "base_above_grasp_m": 0.4, "rotors": {"max_thrust_per_rotor_N": 20.0}},
        "vehicles": ring(n, elevation_deg),
        "object": {"mass_kg": mass_kg, "mu": mu, "size_m": [0.1, 0.1, 0.1], "initial_position_W_m": [0, 0, -1.5]},
        "behavior": {"mode": "transport", "trajectory": {"kind": "hold"}},
        "allocation": {"slip_margin": slip_margin, "fn_min_N": fn_min_N},
    }
    for k, v in sections.items():
        raw[k] = {**raw.get(k, {}), **v}
    return scenario_from_dict(raw)


def row(report: CheckReport, key: str) -> CheckRow:
    (r,) = [r for r in report.rows if r.key == key]
    return r
