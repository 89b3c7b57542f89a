"""``qmhil sitl`` end to end: the transport team as ≥ 9 OS processes over loopback Zenoh, UDP and TCP.

Asserts process and protocol behaviour (everything started, messages flowed both ways on every wire,
every child stopped by pid, a readable recording, a summary with ``qmhil run``'s fields, failures
named), not control quality, which is still being tuned; the one tracking comparison with the
in-process run is skipped, with its reason, when the in-process run does not give a finite error.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sitl_helpers import (
    TRANSPORT,
    child_env,
    child_pids,
    kill_all,
    log_has,
    loopback_overrides,
    running,
    start_sitl,
    wait_for,
)

from qmhil.bus import messages as bm
from qmhil.config import load_scenario
from qmhil.recording import Recording
from qmhil.runner.inprocess import run_scenario
from qmhil.sitl.orchestrator import PACE_TOLERANCE, pace_verdict
from qmhil.sitl.px4_sitl import bench_trim, bench_trims
from qmhil.sitl.summary import SITL_KEYS, SUMMARY_KEYS, read_recording

pytestmark = pytest.mark.slow

DURATION_S = 2.0


@pytest.fixture(scope="module")
def sitl_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[int, str, Path]]:
    out = tmp_path_factory.mktemp("sitl_run")
    proc = start_sitl(out, DURATION_S, loopback_overrides())
    try:
        _, err = proc.communicate(timeout=600)
        yield proc.returncode, err.decode(errors="replace"), out
    finally:
        kill_all(proc, out)


@pytest.fixture(scope="module")
def inprocess_summary() -> dict[str, Any]:
    return run_scenario(load_scenario(TRANSPORT), duration_s=DURATION_S).summary


def test_team_runs_as_processes_and_stops_cleanly(sitl_run: tuple[int, str, Path]) -> None:
    rc, err, out = sitl_run
    assert rc == 0, err[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    s = summary["sitl"]
    assert s["ended"] == "completed"
    assert s["processes_started"] >= 9
    names = set(s["processes"])
    assert {"router", "recorder", "plant", "supervisor"} <= names
    assert {f"agent-{i}" for i in range(3)} | {f"px4-mock-{i}" for i in range(3)} <= names
    for name, p in s["processes"].items():
        assert p["exit_code"] == 0, (name, p)
        assert "SIGKILL" not in p["signals"], name
        assert p["stats"] is not None, f"{name} printed no stats line"
    pids = child_pids(out)
    assert len(pids) == s["processes_started"]
    assert not [n for n, pid in pids.items() if running(pid)], "children left running"
    # a run slower than its --speed says so in one line (still exit 0: it completed)
    assert ("not the requested" in err) == (not s["pace"]["kept"]), (s["pace"], err[-500:])


def test_summary_has_the_inprocess_fields(sitl_run: tuple[int, str, Path], inprocess_summary: dict[str, Any]) -> None:
    _, _, out = sitl_run
    summary = json.loads((out / "summary.json").read_text())
    assert set(inprocess_summary) <= set(summary) | {"scenario", "seed"}
    assert set(SUMMARY_KEYS) <= set(summary)
    assert summary["scenario"] == "transport" and summary["seed"] == 1
    assert summary["duration_s"] == pytest.approx(DURATION_S, abs=0.02)
    assert len(summary["force_err_rms_n"]) == 3
    loops = summary["sitl"]["loops"]
    for name in ("plant", "supervisor", "agent-0", "agent-1", "agent-2"):
        assert loops[name]["rate_hz_wall"] > 0 and 0.0 <= loops[name]["late_share"] <= 1.0
    for name in ("agent-0", "agent-1", "agent-2", "supervisor"):  # node lockstep: (almost) no tick skipped
        assert loops[name]["late_share"] < 0.05, (name, loops[name])
    lat = summary["sitl"]["latency_us"]
    for path in ("plant_autopilots_hil", "plant_agents_bus", "plant_supervisor_bus"):
        assert lat[path]["p50"] > 0 and lat[path]["p99"] >= lat[path]["p50"]
    pace = summary["sitl"]["pace"]  # whether the run kept its --speed, from the recording's real-time factor
    assert pace["requested_speed"] == summary["sitl"]["speed"]
    assert pace["achieved_speed"] == summary["realtime_factor"] > 0
    assert pace["kept"] == (summary["realtime_factor"] >= PACE_TOLERANCE * pace["requested_speed"])


def test_the_mocks_get_the_trim_computed_once(sitl_run: tuple[int, str, Path]) -> None:
    _, _, out = sitl_run
    table = json.loads((out / "processes.json").read_text())
    trims = bench_trims(load_scenario(TRANSPORT))
    for i in range(3):
        argv = table[f"px4-mock-{i}"]["argv"]
        (flag,) = [a for a in argv if a.startswith("--bench-trim=")]
        got = tuple(float(x) for x in flag.partition("=")[2].split(","))
        assert got == trims[i] == bench_trim(load_scenario(TRANSPORT), i)  # exact: repr round-trips a float
    assert len(set(trims)) == 3  # each vehicle its own (its arm's moment)


def test_the_pace_verdict_compares_the_real_time_factor_with_the_requested_speed() -> None:
    assert pace_verdict(1.0, 0.97) == {"requested_speed": 1.0, "achieved_speed": 0.97, "kept": True}
    assert not pace_verdict(1.0, 0.55)["kept"]
    assert pace_verdict(4.0, 3.9)["kept"] and not pace_verdict(4.0, 2.0)["kept"]
    assert not pace_verdict(1.0, None)["kept"]  # no real-time factor (an unreadable recording): not kept


def test_messages_flowed_on_every_wire(sitl_run: tuple[int, str, Path]) -> None:
    _, _, out = sitl_run
    s = json.loads((out / "summary.json").read_text())["sitl"]
    procs = s["processes"]
    for i in range(3):
        mock = procs[f"px4-mock-{i}"]["stats"]
        agent = procs[f"agent-{i}"]["stats"]
        assert mock["hil_steps"] > 0 and mock["udp_in"] > 0 and mock["udp_out"] > 0  # TCP lockstep, UDP both ways
        assert mock["setpoints_used"] > 0 and mock["nav_state"] == "OFFBOARD" and mock["armed"]
        assert mock["setpoints_rejected"] == 0
        assert agent["link_state"] == "offboard_active" and agent["setpoints_refused"] == 0
        assert agent["bad_packets"] == 0
    plant = procs["plant"]["stats"]
    assert plant["t_release_s"] is not None and min(plant["actuator_msgs"]) > 0
    assert plant["arm_command_rejected"] == [0, 0, 0]
    assert procs["recorder"]["stats"]["invalid"] == 0


def test_recording_is_readable_and_typed(sitl_run: tuple[int, str, Path]) -> None:
    _, _, out = sitl_run
    rec = read_recording(out / "run.mcap")
    team = "/qmhil/transport"
    expected = {f"{team}/object/state", f"{team}/object/reference", f"{team}/supervisor/allocation",
                f"{team}/plant/truth", f"{team}/_alive"}
    for i in range(3):
        expected |= {f"{team}/vehicle/{i}/{leaf}" for leaf in ("setpoint", "status", "ft", "arm/state", "arm/command")}
    assert expected <= rec.topics
    assert rec.truth and rec.reference and rec.allocation
    for i in range(3):
        statuses = [bm.decode(json.dumps(m), bm.AgentStatus) for m in rec.status[i]]
        assert any(st.control == "active" and st.offboard and st.armed for st in statuses)
    assert {m["phase"] for m in rec.truth} == {"hold", "run"}  # held still until armed, then released
    assert rec.closed_cleanly
    r = Recording(out / "run.mcap")
    for _ in r.messages():
        pass
    names = {ch.topic: r.scan.schemas[ch.schema_id].name for ch in r.scan.channels.values()}
    assert names[f"{team}/vehicle/0/status"] == "qmhil.bus.AgentStatus"
    assert names[f"{team}/vehicle/2/arm/command"] == "qmhil.bus.ArmCommand"
    assert json.loads(r.scan.metadata["qmhil.bus.schemas"]["vehicle/setpoint"])["title"] == "qmhil.bus.VehicleSetpoint"
    # Foxglove's 3D panel: frames of the object, each base and end-effector, and the team's scene
    assert names["/tf"] == "foxglove.FrameTransform" and names["/scene"] == "foxglove.SceneUpdate"
    frames, scene = set(), None
    for m in Recording(out / "run.mcap").messages(["/tf", "/scene"]):
        if m.topic == "/tf":
            frames.add(m.decoded()["child_frame_id"])
        else:
            scene = m.decoded()
    assert {"object"} | {f"qm{i}/{f}" for i in range(3) for f in ("base", "ee")} <= frames
    assert scene is not None and {e["id"] for e in scene["entities"]} >= {"object", "qm0", "qm1", "qm2"}
    assert all(len(e["cylinders"]) >= 6 for e in scene["entities"] if e["id"].startswith("qm"))  # rotors, links


def test_tracking_close_to_inprocess(sitl_run: tuple[int, str, Path], inprocess_summary: dict[str, Any]) -> None:
    _, _, out = sitl_run
    ip = inprocess_summary.get("object_pos_err_rms_m")
    if ip is None or not math.isfinite(ip):
        pytest.skip(f"in-process object_pos_err_rms_m is {ip!r} over {DURATION_S} s: nothing to compare with")
    sitl = json.loads((out / "summary.json").read_text())["object_pos_err_rms_m"]
    assert sitl is not None and sitl <= 1.5 * ip + 0.01, (sitl, ip)


def test_a_child_dying_early_fails_the_run_naming_it(tmp_path: Path) -> None:
    proc = start_sitl(tmp_path, 60.0, loopback_overrides())
    try:
        # killed once the team flies (the plant has released it), so that the supervisor is allocating and must
        # abort; killed earlier, the run may be torn down before the supervisor ever saw the plant's clock
        assert wait_for(lambda: log_has(tmp_path, "plant", "releasing the team") or proc.poll() is not None)
        os.kill(child_pids(tmp_path)["agent-1"], signal.SIGKILL)  # killed hard, as by the OOM killer
        _, err_b = proc.communicate(timeout=300)
        err = err_b.decode(errors="replace")
        assert proc.returncode == 1, err[-3000:]
        assert "agent-1" in err and "code -9" in err
        assert "last stderr lines of agent-1" in err
        # the two left cannot hold the sphere: the supervisor's controlled abort (DESIGN §6), not a hang
        assert "cannot hold the object without [1]" in (tmp_path / "logs" / "supervisor.err").read_text()
        summary = json.loads((tmp_path / "summary.json").read_text())
        assert summary["sitl"]["ended"] == "failed" and "agent-1" in summary["sitl"]["reason"]
        assert not [n for n, p in child_pids(tmp_path).items() if running(p)], "children left running"
    finally:
        kill_all(proc, tmp_path)


def test_ctrl_c_stops_every_child_and_keeps_a_readable_recording(tmp_path: Path) -> None:
    """As ``make sitl`` runs it (``--node-lag 1``), interrupted."""
    proc = start_sitl(tmp_path, 60.0, loopback_overrides(), "--node-lag", "1")
    try:
        assert wait_for(lambda: log_has(tmp_path, "plant", "releasing the team") or proc.poll() is not None)
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)  # what Ctrl-C delivers to the foreground process
        _, err_b = proc.communicate(timeout=300)
        assert proc.returncode == 130, err_b.decode(errors="replace")[-3000:]
        summary = json.loads((tmp_path / "summary.json").read_text())
        s = summary["sitl"]
        assert s["ended"] == "interrupted" and s["recording"]["readable"]
        assert all(p["exit_code"] == 0 for p in s["processes"].values()), s["processes"]
        assert s["node_lockstep"] and s["node_lag"] == 1
        sync = s["processes"]["plant"]["stats"]["node_lockstep"]  # one agent period (200 Hz), one supervisor's
        assert sync["lag_ns"] == {"agent": 5_000_000, "supervisor": 10_000_000} and sync["waits"] > 0
        assert not [n for n, p in child_pids(tmp_path).items() if running(p)], "children left running"
        rec = read_recording(tmp_path / "run.mcap")
        assert rec.messages > 0 and rec.truth
    finally:
        kill_all(proc, tmp_path)


def _close(a: Any, b: Any, path: str = "") -> None:
    """Equal keys and values, floats within 1e-6 relative."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (path, sorted(set(a) ^ set(b)))
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and not isinstance(b, bool):
        assert b == pytest.approx(a, rel=1e-6), path
    else:
        assert a == b, path


def test_log_summary_reproduces_the_sitl_summary(sitl_run: tuple[int, str, Path]) -> None:
    _, _, out = sitl_run
    summary = json.loads((out / "summary.json").read_text())
    summary.pop("sitl")
    proc = subprocess.run([sys.executable, "-m", "qmhil.cli", "log", "summary", str(out / "run.mcap"), "--json"],
                          capture_output=True, env=child_env(), check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-2000:]
    _close(summary, json.loads(proc.stdout))
    assert set(SITL_KEYS) <= set(summary)
    loops = summary["loops"]
    for name in ("plant", "supervisor", "agent-0", "agent-1", "agent-2"):
        assert loops[name]["ticks"] > 0 and loops[name]["rate_hz_wall"] > 0, name
    for i in range(3):  # node lockstep: the agents tick at their rate of the shared clock, none late
        assert loops[f"agent-{i}"]["rate_hz_sim"] == pytest.approx(200.0, rel=0.02)
        assert loops[f"agent-{i}"]["late_share"] < 0.05
    lat = summary["latency_us"]
    for path in ("supervisor_to_agent", "telemetry_to_setpoint", "agent_compute"):
        assert lat[path]["n"] > 100 and 0 < lat[path]["p50"] <= lat[path]["p99"], path
        assert all(v["n"] > 0 for v in lat[path]["per_vehicle"]), path
    modes = summary["mode_events"]
    assert {e["vehicle"] for e in modes if e["mode"] == "OFFBOARD" and e["control"] == "active"} == {0, 1, 2}
    assert summary["failsafe_events"] == []  # a nominal run


def test_recording_times_and_autopilot_readback(sitl_run: tuple[int, str, Path]) -> None:
    _, _, out = sitl_run
    sc = load_scenario(TRANSPORT)
    r = Recording(out / "run.mcap")
    n = 0
    for m in r.messages([f"/qmhil/transport/vehicle/{i}/status" for i in range(3)]):
        assert m.publish_time_ns == m.decoded()["t_ns"]  # publish time: the message's own stamp (plant clock)
        assert abs(m.log_time_ns - time.time_ns()) < 3600e9  # log time: the recorder's wall-clock receipt
        n += 1
    assert n > 0
    readback = r.metadata()["autopilot.readback"]
    for i in range(3):  # what each mock was configured with, read back over the MAVLink parameter protocol
        assert float(readback[f"{i}.COM_OF_LOSS_T"]) == pytest.approx(sc.autopilot.com_of_loss_t_s)
        assert int(float(readback[f"{i}.COM_OBL_RC_ACT"])) == sc.autopilot.com_obl_rc_act
        assert f"{i}.missing" not in readback
    params = [m.decoded() for m in r.messages(["/qmhil/transport/vehicle/0/params"])]
    assert params and params[-1]["params"]["COM_OF_LOSS_T"] == pytest.approx(sc.autopilot.com_of_loss_t_s)


def test_log_plot_draws_a_sitl_recording(sitl_run: tuple[int, str, Path], tmp_path: Path) -> None:
    _, _, out = sitl_run
    figs = tmp_path / "figures"
    proc = subprocess.run([sys.executable, "-m", "qmhil.cli", "log", "plot", str(out / "run.mcap"), "--out", str(figs)],
                          capture_output=True, env=child_env(), check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-2000:]
    names = ("object_position", "contact_forces", "friction_margins", "attitude_thrust", "loop_timing",
             "team_snapshots")  # fmt: skip
    listed = proc.stdout.decode().split()
    for name in names:
        p = figs / f"{name}.png"
        assert str(p) in listed, (name, listed)
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000, name
