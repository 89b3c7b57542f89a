"""Closed-loop runs that used to end in a numerical blow-up: they now fly (and crash) to the scenario's end, and
the summary's crashes and touchdowns come back from the recording."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from qmhil.cli import run_main
from qmhil.log.summary import recompute
from qmhil.plant import physics

TRANSPORT = Path(__file__).resolve().parents[2] / "configs" / "transport.toml"
EVENT_KEYS = ("crashes", "touchdowns", "inputs_saturated", "inputs_nonfinite")


def _run(out: Path, overrides: dict[str, object] | None = None) -> dict:
    assert run_main(str(TRANSPORT), str(out), overrides=overrides, quiet=True, force=True) == 0  # 1 would be "diverged"
    return json.loads((out / "summary.json").read_text())


def _assert_recording_reproduces(summary: dict, out: Path) -> None:
    again = recompute(out / "run.mcap")
    for key in ("duration_s", "slip_events", "contact_losses", *EVENT_KEYS):
        assert again[key] == summary[key], key


@pytest.mark.slow
def test_the_08_kg_carry_that_diverged_at_7_5_s_runs_to_its_end(tmp_path: Path) -> None:
    """``--set object.mass_kg=0.8 --set object.mu=0.6``: the grasps slip and are lost, the vehicles fall and
    flail; it used to diverge at 6.8-7.5 s (vehicles through the ground, then re-grasping the object metres
    deep). Now: 16 s, every fall a crash event with its impact speed, the recording reproducing them."""
    s = _run(tmp_path / "heavy", {"object.mass_kg": 0.8, "object.mu": 0.6})
    assert s["duration_s"] == 16.0
    assert s["contact_losses"] >= 3 and s["crashes"]
    for e in s["crashes"]:
        assert set(e) == {"vehicle", "t_s", "impact_speed_m_s"} and 0 <= e["vehicle"] < 3
        assert 1.0 < e["impact_speed_m_s"] < 30.0 and 0.0 < e["t_s"] <= 16.0
    assert all(e["impact_speed_m_s"] <= 1.0 for e in s["touchdowns"])
    _assert_recording_reproduces(s, tmp_path / "heavy")


@pytest.mark.slow
def test_a_vehicle_commanded_zero_thrust_mid_flight_crashes_and_the_run_goes_on(tmp_path: Path,
                                                                                 monkeypatch) -> None:
    """Vehicle 0's motors commanded to 0 from 5 s (the carry, 0.5 m up): it drops, hits the ground as a crash at
    about its free-fall speed from there, and the run (the others losing the object) reaches its end."""
    step = physics.Plant.step
    cut_ns = 5_000_000_000

    def zero_thrust(self, s, motor_cmd, joint_torque):
        if s.t_ns >= cut_ns:
            motor_cmd = np.array(motor_cmd, dtype=float)
            motor_cmd[0] = 0.0
        return step(self, s, motor_cmd, joint_torque)

    monkeypatch.setattr(physics.Plant, "step", zero_thrust)
    s = _run(tmp_path / "cut")
    assert s["duration_s"] == 16.0
    first = [e for e in s["crashes"] if e["vehicle"] == 0][0]
    assert 5.0 < first["t_s"] < 6.0
    assert 2.0 < first["impact_speed_m_s"] < 5.0  # the feet were ~0.6-0.8 m up: √(2 g h) ≈ 3.4-4 m/s
    _assert_recording_reproduces(s, tmp_path / "cut")
