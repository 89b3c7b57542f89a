"""The pre-flight of ``qmhil run`` and ``qmhil sitl``: refused → exit 3 before anything flies, summary.json with
outcome "refused" and the report; ``--force`` flies with the sentence as a warning."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from check_helpers import CONFIGS

from qmhil.cli import main

TRANSPORT = str(CONFIGS / "transport.toml")
FIG4 = str(CONFIGS / "paper_fig4.toml")
# paper_fig4 (accepted as shipped) with a reference that ends 0.6 m under the ground: refused for geometry
# whatever the control design, and harmless to fly for 0.2 s (the line starts at 0.5 s)
INTO_GROUND = ["--set", "behavior.trajectory.target_W_m=[0.0, 0.12, 0.5]"]


def test_run_refuses_a_12_kg_object_before_flight(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["run", TRANSPORT, "--set", "object.mass_kg=12", "--out", str(out), "--duration", "0.2"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "refused: " in err[0] and "N of thrust" in err[0] and "--force" in err[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "refused" and s["scenario"] == "transport"
    assert s["check"]["accepted"] is False and s["check"]["binding"] == "thrust"
    assert s["reason"] == s["check"]["sentence"]
    assert not (out / "run.mcap").exists()  # nothing flew


@pytest.mark.slow
def test_run_force_flies_a_refused_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "forced"
    argv = ["run", FIG4, *INTO_GROUND, "--out", str(out), "--duration", "0.2", "--quiet"]
    assert main(["check", FIG4, *INTO_GROUND]) == 3  # refused as it stands
    capsys.readouterr()
    assert main([*argv, "--force"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "into the ground" in err and "flying anyway" in err
    s = json.loads((out / "summary.json").read_text())
    assert s.get("outcome") != "refused" and "check" not in s
    assert s["duration_s"] == pytest.approx(0.2) and (out / "run.mcap").stat().st_size > 0


def test_sitl_refuses_before_starting_any_process(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sitl"
    assert main(["sitl", TRANSPORT, "--set", "object.mass_kg=12", "--out", str(out), "--quiet"]) == 3
    assert "refused: " in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "refused" and s["check"]["binding"] == "thrust"
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]  # no processes.json, no logs, no recording
