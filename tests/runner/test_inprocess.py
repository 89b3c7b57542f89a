"""The in-process runner: deterministic for a seed, writes summary.json and a readable MCAP."""

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from qmhil.cli import run_main
from qmhil.config import load_scenario
from qmhil.runner import inprocess
from qmhil.runner.inprocess import run_scenario

FIG5 = Path(__file__).resolve().parents[2] / "configs" / "paper_fig5.toml"
TIMING = {"realtime_factor", "allocation_solve_us_p50", "allocation_solve_us_p99"}


def _run(tmp_path, name):
    out = tmp_path / name
    assert run_main(str(FIG5), str(out), duration_s=0.3, quiet=True) == 0
    return json.loads((out / "summary.json").read_text()), out


def test_same_seed_same_summary(tmp_path):
    a, out = _run(tmp_path, "a")
    b, _ = _run(tmp_path, "b")
    for k in TIMING:
        a.pop(k), b.pop(k)
    assert a == b
    for key in ("duration_s", "object_pos_err_rms_m", "object_pos_err_rms_last5s_m", "object_pos_err_max_m",
                "force_err_rms_n", "force_err_rms_settled_n", "slip_events", "contact_losses",
                "min_friction_margin", "allocation_infeasible_ticks"):
        assert key in a
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert {"/plant/truth", "/supervisor/allocation", "/vehicle/0/status"} <= topics
        assert all(c.schema_id != 0 for c in summary.channels.values())
        n = sum(1 for _ in reader.iter_messages())
        assert n > 0


def test_agents_engage_their_autopilots_over_mavlink():
    """Each agent's link runs the whole sequence against its mock (pre-stream, OFFBOARD, arming, ACK-checked)
    during the pre-roll, then flies on it: nothing refused, rejected or stale, no failsafe."""
    r = run_scenario(load_scenario(FIG5), duration_s=0.2)
    assert len(r.links) == 3
    for s in r.links:
        assert s["link_state"] == "offboard_active" and s["link_error"] is None
        assert s["mock_nav_state"] == "OFFBOARD" and s["mock_armed"] and s["mock_failsafes"] == 0
        assert s["setpoints_refused"] == 0 and s["mock_setpoints_rejected"] == 0 and s["link_bad_packets"] == 0
        assert s["stale_telemetry_ticks"] == 0
        assert s["mock_setpoints_used"] >= 40  # every agent tick of the run (0.2 s at 200 Hz) and the pre-roll's


def test_a_team_that_cannot_engage_fails_with_the_link_states(monkeypatch):
    monkeypatch.setattr(inprocess, "MAX_PREROLL_S", 0.5)  # shorter than PX4's > 1 s setpoint pre-stream
    with pytest.raises(RuntimeError, match=r"not in OFFBOARD after 0.5 s of pre-roll: vehicle 0: link prestream"):
        run_scenario(load_scenario(FIG5), duration_s=0.1)


def test_an_absurd_contact_ends_in_an_outcome_not_a_blow_up(tmp_path):
    # a contact 10^4x too stiff for the 1 kHz integrator ejects the sphere within milliseconds; the plant stays
    # finite (bounded grasp patch, capped dampers, vehicles on the ground), the grasp watch sees the object leave
    # and the run goes to its end, recording how it ended
    import json
    import subprocess
    import sys

    from qmhil.log.info import info

    out = tmp_path / "div"
    argv = [sys.executable, "-m", "qmhil.cli", "run", str(FIG5.parent / "transport.toml"), "--duration", "2",
            "--out", str(out), "--quiet", "--force", "--set", "object.contact_stiffness_N_per_m=1e7"]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["duration_s"] == 2.0
    assert s["outcome"] in ("dropped", "crashed", "set_down")
    assert any(e["kind"] in ("tracking", "turned", "grasp_lost") for e in s["events"])
    assert info(out / "run.mcap")["closed_cleanly"]


def test_recording_carries_the_parameters_read_back_from_each_autopilot(tmp_path):
    _, out = _run(tmp_path, "readback")
    sc = load_scenario(FIG5)
    with open(out / "run.mcap", "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    rb = meta["autopilot.readback"]
    assert rb["vehicles"] == "0,1,2" and "PARAM_REQUEST_READ" in rb["source"]
    for i in range(3):  # read over MAVLink from the mock, equal to what the scenario configured
        assert float(rb[f"{i}.COM_OF_LOSS_T"]) == sc.autopilot.com_of_loss_t_s
        assert float(rb[f"{i}.COM_OBL_RC_ACT"]) == sc.autopilot.com_obl_rc_act
        assert f"{i}.missing" not in rb
