"""Paper Fig. 4 reproduction (closed loop, in process): the pushed object meets the block and the team keeps
its contact forces without a slip; the Kalman force estimate beats the paper's LPF by 2x; and without the
yaw-realised tangential compliance (``agent.yaw_tangent_gain``) the pushed sphere's yaw mode in the grasp
grows until grasps slip, which is why the scenario has it."""

from pathlib import Path

from qmhil.config import load_scenario
from qmhil.runner.inprocess import run_scenario

FIG4 = Path(__file__).resolve().parents[2] / "configs" / "paper_fig4.toml"


def test_contact_happens_and_force_error_stays_bounded():
    s = run_scenario(load_scenario(FIG4)).summary
    assert s["new_contacts_s"] and 2.0 <= s["new_contacts_s"][0] <= 3.0  # the block, around 2.5 s
    assert s["contact_losses"] == 0
    assert s["slip_events"] == 0
    assert max(s["force_err_rms_settled_n"]) <= 0.3
    for kf, lpf in zip(s["estimator_err_rms_n"], s["lpf_baseline_err_rms_n"], strict=True):
        assert kf <= 0.5 * lpf


def test_without_the_yaw_compliance_the_pushed_sphere_slips():
    s = run_scenario(load_scenario(FIG4, {"agent.yaw_tangent_gain": 0.0})).summary
    assert s["slip_events"] > 0
