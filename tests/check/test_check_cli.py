"""``qmhil check``: the table, one sentence and exit 3 when refused, JSON, exit 2 on a bad config."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from check_helpers import CONFIGS, ROOT

from qmhil.cli import main

TRANSPORT = str(CONFIGS / "transport.toml")
FIG4 = str(CONFIGS / "paper_fig4.toml")


def _refusal(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 3
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith("refused:")]
    assert len(lines) == 1, out
    sentence = lines[0]
    assert sentence.count("; ") <= 1 and not sentence.rstrip(".").count(". ")  # one sentence
    return sentence


@pytest.mark.parametrize("base", [FIG4, TRANSPORT])
def test_a_12_kg_object_is_refused_for_thrust(capsys: pytest.CaptureFixture[str], base: str) -> None:
    s = _refusal(capsys, ["check", base, "--set", "object.mass_kg=12"])
    assert "N of thrust" in s and "12 kg object" in s and "lighten the payload" in s


@pytest.mark.parametrize("base", [FIG4, TRANSPORT])
def test_mu_0_05_is_refused_for_the_squeeze_friction_needs(capsys: pytest.CaptureFixture[str], base: str) -> None:
    # these grasps sit 20° under the equator: their normals alone can lift the sphere, so μ = 0.05 is not
    # infeasible; what it asks is a squeeze (≈ W / (3 (sin 20° + 0.035 cos 20°)) = 3.5 N) beyond the stable one
    s = _refusal(capsys, ["check", base, "--set", "object.mu=0.05"])
    assert "for friction" in s and "stable up to" in s
    need = float(s.split("needs f_n ≥ ")[1].split(" N")[0])
    assert need > 3.4


def test_an_accepted_scenario_prints_the_table_and_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", FIG4]) == 0
    out = capsys.readouterr().out
    assert "accepted" in out and "refused" not in out
    for label in ("thrust", "rotor at trim", "tilt", "joint torque", "f_n for friction", "f_n ≤ stable"):
        assert label in out


def test_json_report(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", TRANSPORT, "--set", "object.mass_kg=12", "--json"]) == 3
    d = json.loads(capsys.readouterr().out)
    assert d["accepted"] is False and d["binding"] == "thrust" and d["sentence"].startswith("refused: ")
    rows = {r["key"]: r for r in d["rows"]}
    assert rows["thrust"]["status"] == "fail" and len(rows["thrust"]["per_vehicle"]) == 3
    assert {"required", "available", "margin", "t_s", "vehicle"} <= set(rows["thrust"]["per_vehicle"][0])
    assert d["facts"]["mass_max_kg"] > 0.4


def test_a_bad_config_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", TRANSPORT, "--set", "object.mass_kg=-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "transport.toml" in err[0] and "object.mass_kg" in err[0]
    assert main(["check", "nowhere.toml"]) == 2
    assert "nowhere.toml" in capsys.readouterr().err


def test_the_installed_entry_point_refuses_with_exit_3() -> None:
    exe = Path(sys.executable).with_name("qmhil")
    argv = [str(exe)] if exe.exists() else [sys.executable, "-m", "qmhil.cli"]
    p = subprocess.run([*argv, "check", TRANSPORT, "--set", "object.mass_kg=12"], capture_output=True, text=True,
                       timeout=120, cwd=ROOT, check=False)
    assert p.returncode == 3, p.stderr
    assert "Traceback" not in p.stderr and "refused: " in p.stdout and "N of thrust" in p.stdout
