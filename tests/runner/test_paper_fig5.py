"""Paper Fig. 5 reproduction (closed loop, in process): mass adaptation drives the position error to zero
while the grasps neither slip nor open."""

from pathlib import Path

import pytest

from qmhil.config import load_scenario
from qmhil.runner.inprocess import run_scenario

FIG5 = Path(__file__).resolve().parents[2] / "configs" / "paper_fig5.toml"


@pytest.fixture(scope="module")
def runs():
    with_adapt = run_scenario(load_scenario(FIG5)).summary
    without = run_scenario(load_scenario(FIG5, {"behavior.adapt": False})).summary
    return with_adapt, without


@pytest.mark.slow
def test_adaptation_converges_and_grasp_holds(runs):
    s, _ = runs
    assert s["object_pos_err_rms_last5s_m"] <= 0.01
    assert s["contact_losses"] == 0
    assert s["slip_events"] == 0
    assert max(s["force_err_rms_settled_n"]) < 0.5


@pytest.mark.slow
def test_without_adaptation_error_is_3x_larger(runs):
    s, no = runs
    assert no["object_pos_err_rms_last5s_m"] >= 3.0 * s["object_pos_err_rms_last5s_m"]


@pytest.mark.slow
def test_kalman_estimate_beats_the_paper_lpf(runs):
    # on fig5 the contact forces change slowly (the 2x margin is asserted on fig4, where they step at the
    # block): the LPF's lag costs little here (measured KF/LPF 0.83-0.94 per vehicle over seeds 1/3/5),
    # yet the KF stays ahead of it on every vehicle
    s, _ = runs
    for kf, lpf in zip(s["estimator_err_rms_n"], s["lpf_baseline_err_rms_n"], strict=True):
        assert kf < lpf
