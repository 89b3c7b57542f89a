"""Whole scenarios in SITL (separate OS processes on loopback Zenoh, UDP and TCP) against the in-process run of
the same scenario and seed: tracking within 1.5x + 1 cm, no lost contact, every child exits 0. Slip events
are reported in both summaries, not asserted (they are not zero yet; see the issue note)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from sitl_helpers import ROOT, child_env, child_pids, kill_all, loopback_overrides, running

from qmhil.config import load_scenario
from qmhil.runner.inprocess import run_scenario

pytestmark = pytest.mark.slow


def _sitl(scenario: Path, out: Path) -> tuple[dict[str, Any], str]:
    argv = [sys.executable, "-m", "qmhil.cli", "sitl", str(scenario), "--out", str(out), "--quiet"]
    for s in loopback_overrides(len(load_scenario(scenario).vehicles)):
        argv += ["--set", s]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            env=child_env(), start_new_session=True)
    try:
        _, err = proc.communicate(timeout=1200)
        text = err.decode(errors="replace")
        assert proc.returncode == 0, text[-3000:]
        assert not [n for n, pid in child_pids(out).items() if running(pid)], "children left running"
        return json.loads((out / "summary.json").read_text()), text
    finally:
        kill_all(proc, out)


@pytest.mark.parametrize("name", ["transport", "paper_fig5"])
def test_scenario_in_sitl_matches_inprocess(name: str, tmp_path: Path) -> None:
    scenario = ROOT / "configs" / f"{name}.toml"
    sitl, _ = _sitl(scenario, tmp_path)
    ip = run_scenario(load_scenario(scenario)).summary
    for p in sitl["sitl"]["processes"].values():
        assert p["exit_code"] == 0, p
    assert sitl["duration_s"] == pytest.approx(ip["duration_s"], abs=0.02)
    assert sitl["contact_losses"] == 0
    assert sitl["object_pos_err_rms_m"] <= 1.5 * ip["object_pos_err_rms_m"] + 0.01, (sitl["object_pos_err_rms_m"],
                                                                                      ip["object_pos_err_rms_m"])
