"""Whole scenarios in SITL (separate OS processes on loopback Zenoh, UDP and TCP) against the in-process run of
the same scenario and seed: every child exits 0, no grasp slips or opens, tracking within 1.5x + 1 cm and each
vehicle's settled force error within 1.5x + 0.1 N (fig5 and transport); and the team's children stopping on
their own when the orchestrator is killed."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import pytest
from sitl_helpers import (
    ROOT,
    child_pids,
    kill_all,
    log_has,
    loopback_overrides,
    running,
    start_sitl,
    wait_for,
)

from qmhil.config import load_scenario
from qmhil.runner.inprocess import run_scenario

pytestmark = pytest.mark.slow


def _sitl(scenario: Path, out: Path) -> dict[str, Any]:
    proc = start_sitl(out, None, loopback_overrides(len(load_scenario(scenario).vehicles)), scenario=scenario)
    try:
        _, err = proc.communicate(timeout=1200)
        assert proc.returncode == 0, err.decode(errors="replace")[-3000:]
        assert not [n for n, pid in child_pids(out).items() if running(pid)], "children left running"
        return json.loads((out / "summary.json").read_text())
    finally:
        kill_all(proc, out)


# The friction margins the SITL runs kept: fig5 (2 N grip before its mass step) 0.28-0.30 N in three runs (in
# process 0.26-0.33 N; with a 1 N grip SITL runs slipped once just after the step); transport (the paper's arm,
# 2.2 N grip) 0.87 N in three runs, one of them through the MAVSDK backend (in process 0.85-0.89 N; with the
# light arm its yaw mode was barely stable, 0.06-0.12 N, and SITL runs slipped 0-31 times).
@pytest.mark.parametrize("name", ["paper_fig5", "transport"])
def test_scenario_in_sitl_matches_inprocess(name: str, tmp_path: Path) -> None:
    scenario = ROOT / "configs" / f"{name}.toml"
    sc = load_scenario(scenario)
    sitl = _sitl(scenario, tmp_path)
    for p in sitl["sitl"]["processes"].values():
        assert p["exit_code"] == 0, p
    assert sitl["duration_s"] == pytest.approx(sc.duration_s, abs=0.02)
    assert sitl["contact_losses"] == 0
    assert sitl["slip_events"] == 0, sitl["min_friction_margin"]
    ip = run_scenario(sc).summary
    assert sitl["object_pos_err_rms_m"] <= 1.5 * ip["object_pos_err_rms_m"] + 0.01, (sitl["object_pos_err_rms_m"],
                                                                                      ip["object_pos_err_rms_m"])
    # the same force control on the same wires: the settled contact-force error as in process (it was ~2x
    # while the SITL mocks armed untrimmed and the agents sometimes ran on the previous instant's setpoint)
    for f_sitl, f_ip in zip(sitl["force_err_rms_settled_n"], ip["force_err_rms_settled_n"], strict=True):
        assert f_sitl <= 1.5 * f_ip + 0.1, (sitl["force_err_rms_settled_n"], ip["force_err_rms_settled_n"])


def test_children_stop_when_the_orchestrator_is_killed(tmp_path: Path) -> None:
    # SIGKILL leaves `qmhil sitl` no chance to clean up: its children must notice on their own (the kernel's
    # parent-death signal) and stop cleanly, the recorder closing its file.
    from qmhil.log.info import info

    proc = start_sitl(tmp_path, 60.0, loopback_overrides())
    try:
        assert wait_for(lambda: log_has(tmp_path, "plant", "releasing the team") or proc.poll() is not None)
        pids = child_pids(tmp_path)
        assert len(pids) >= 9 and proc.poll() is None
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        assert wait_for(lambda: not [n for n, p in pids.items() if running(p)], timeout_s=120.0), \
            [n for n, p in pids.items() if running(p)]
        assert info(tmp_path / "run.mcap")["messages"] > 0  # readable (closed cleanly unless its close stalled)
    finally:
        kill_all(proc, tmp_path)
