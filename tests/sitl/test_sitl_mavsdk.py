"""``qmhil sitl --autopilot-backend mavsdk``: the agents fly the transport scenario through MAVSDK 4.x.

Two SITL runs of the same scenario and seed, one per backend, each a few simulated seconds into the
lift. The MAVSDK run must take off the ground with the object held by every vehicle, lose no contact,
track the object about as well as the pymavlink run, and stop every child cleanly (exit 0, no SIGKILL,
nothing left running).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sitl_helpers import child_pids, kill_all, loopback_overrides, running, start_sitl

from qmhil.sitl.summary import read_recording

pytestmark = pytest.mark.slow
pytest.importorskip("mavsdk")

DURATION_S = 3.0
"""Scenario seconds after the release: the reference lifts the object from 1 s (0.5 m over 3 s)."""


def _run(out: Path, backend: str) -> tuple[int, str, dict[str, Any]]:
    # MAVSDK's link cannot sign here: both runs unsigned, so that they compare like with like
    sets = [*loopback_overrides(), "security.signing=false"]
    proc = start_sitl(out, DURATION_S, sets, "--autopilot-backend", backend)
    try:
        _, err = proc.communicate(timeout=900)
    finally:
        kill_all(proc, out)
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    return proc.returncode, err.decode(errors="replace"), summary


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[int, str, dict[str, Any], Path]]]:
    out: dict[str, tuple[int, str, dict[str, Any], Path]] = {}
    for backend in ("mavsdk", "pymavlink"):
        d = tmp_path_factory.mktemp(f"sitl_{backend}")
        rc, err, summary = _run(d, backend)
        out[backend] = (rc, err, summary, d)
    yield out


def test_mavsdk_run_completes_and_every_child_exits_cleanly(runs: dict[str, Any]) -> None:
    rc, err, summary, out = runs["mavsdk"]
    assert rc == 0, err[-3000:]
    s = summary["sitl"]
    assert s["ended"] == "completed" and s["autopilot_backend"] == "mavsdk"
    for name, p in s["processes"].items():
        assert p["exit_code"] == 0, (name, p)
        assert "SIGKILL" not in p["signals"], name
    assert not [n for n, pid in child_pids(out).items() if running(pid)], "children left running"
    for i in range(3):
        st = s["processes"][f"agent-{i}"]["stats"]
        assert st["backend"] == "mavsdk" and st["link_state"] == "offboard_active", st
        done = [c["what"] for c in st["commands"] if c["ok"]]
        firsts = [w for k, w in enumerate(done) if w not in done[:k]]  # a job may be repeated under load
        assert firsts[:3] == ["configure", "offboard_start", "arm"], st
        assert st["setpoints_sent"] > 100 * DURATION_S  # the control law's stream went through MAVSDK
        assert "handover_timeouts" in st and "telemetry_handover_timeouts" in st  # reported (wall-clock, not asserted)


def test_mavsdk_run_lifts_the_object_held_by_every_vehicle(runs: dict[str, Any]) -> None:
    rc, _err, summary, out = runs["mavsdk"]
    assert rc == 0
    assert summary["contact_losses"] == 0
    truth = [m for m in read_recording(out / "run.mcap").truth if m["phase"] == "run"]
    first, last = truth[0], truth[-1]
    assert last["t_run_ns"] >= (DURATION_S - 0.1) * 1e9
    lift_m = first["object_p_W"][2] - last["object_p_W"][2]  # NED: up is −z
    assert lift_m > 0.1, lift_m  # the reference has risen ≈ 0.33 m by 3 s
    assert not last["env_in_contact"]  # off the ground
    assert all(last["contact_engaged"])


def test_mavsdk_tracks_the_object_like_the_pymavlink_backend(runs: dict[str, Any]) -> None:
    (rc_m, _e, mav, _o), (rc_p, err_p, pym, _o2) = runs["mavsdk"], runs["pymavlink"]
    assert rc_m == 0 and rc_p == 0, err_p[-2000:]
    assert mav["seed"] == pym["seed"]
    e_m, e_p = mav["object_pos_err_rms_m"], pym["object_pos_err_rms_m"]
    assert e_m <= 1.5 * e_p + 0.01, (e_m, e_p)
    assert mav["object_pos_err_max_m"] <= 1.5 * pym["object_pos_err_max_m"] + 0.02
    assert pym["contact_losses"] == 0
