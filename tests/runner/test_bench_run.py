"""``qmhil bench run``: the closed loop's real-time factor with and without the recording, and the whole call's."""

from __future__ import annotations

import pytest

from qmhil.bench.run import run

pytestmark = pytest.mark.slow


def test_bench_run_reports_the_loop_the_recorded_loop_and_the_whole_call() -> None:
    (row,) = run(sim_s=0.2, repeats=1, scenarios=("transport.toml",))
    assert row["scenario"] == "transport" and row["n"] == 3 and row["sim_s"] == 0.2
    for key in ("loop", "recorded", "whole"):
        assert 0.0 < row[f"{key}_worst"] <= row[f"{key}_median"]
    # the whole call also builds the team and runs the pre-roll (seconds of link time): slower than its loop
    assert row["whole_median"] < row["loop_median"]
