"""The 3-vehicle transport team on the derived defaults, one step outside the shipped scenario (issue: a grasp
that holds across the payload envelope): heavier spheres at μ 0.6 and the 1 m carry in 2.5 s, in process."""

from __future__ import annotations

from pathlib import Path

import pytest

from qmhil.check import check_scenario
from qmhil.config import load_scenario
from qmhil.runner.inprocess import run_scenario

TRANSPORT = Path(__file__).resolve().parents[2] / "configs" / "transport.toml"
FAST_CARRY = [[1.0, 0, 0, 0], [4.0, 0, 0, -0.5], [5.0, 0, 0, -0.5], [7.5, 1.0, 0, -0.5], [8.5, 1.0, 0, -0.5],
              [11.5, 1.0, 0, 0]]


def _held(s: dict) -> None:
    assert s["outcome"] == "completed", s["events"]
    assert s["slip_events"] == 0 and s["contact_losses"] == 0
    assert s["min_friction_margin"] > 0.1
    assert s["object_pos_err_rms_last5s_m"] < 0.01


@pytest.mark.slow
def test_a_0_6_kg_sphere_at_mu_0_6_is_accepted_and_carried():
    sc = load_scenario(TRANSPORT, {"object.mass_kg": 0.6, "object.mu": 0.6})
    assert check_scenario(sc).accepted
    _held(run_scenario(sc).summary)


@pytest.mark.slow
def test_the_1_m_carry_in_2_5_s_is_carried():
    sc = load_scenario(TRANSPORT, {"object.mu": 0.7, "behavior.trajectory.waypoints": FAST_CARRY})
    assert check_scenario(sc).accepted
    _held(run_scenario(sc).summary)


def test_a_0_8_kg_sphere_at_mu_0_6_is_refused_by_the_stability_bound():
    """Friction needs f_n ≥ 3.6 N; the grasp is stable to 2.99 N (docs/control.md). Flown anyway, its yaw runs
    away at the carry's end: the bound is the limit this design has, not a formality."""
    r = check_scenario(load_scenario(TRANSPORT, {"object.mass_kg": 0.8, "object.mu": 0.6}))
    assert not r.accepted and r.binding == "stability"
