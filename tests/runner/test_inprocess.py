"""The in-process runner: deterministic for a seed, writes summary.json and a readable MCAP."""

import json
from pathlib import Path

from mcap.reader import make_reader

from qmhil.cli import run_main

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
