"""Running sweeps: resumable case records, the CSV, heat maps and report, errors recorded, the check's verdict,
and the same sweep on a Dask LocalCluster. Cases fly 0.3 s of simulated time (a duration cap) to stay cheap."""

import csv
import dataclasses
import json
import sys
import types
from pathlib import Path

import pytest

from qmhil.sweep.execute import CaseTask, derive_outcome, run_case
from qmhil.sweep.grid import fingerprint, grid_cases, load_grid
from qmhil.sweep.main import run_sweep, sweep_main
from qmhil.sweep.results import METRIC_COLUMNS, case_row, category, heatmap_cells

ROOT = Path(__file__).resolve().parents[2]
CAP_S = 0.3


@pytest.fixture
def tiny():
    return dataclasses.replace(load_grid(ROOT / "configs/envelope_tiny.toml"), duration_cap_s=CAP_S)


def _records(out):
    return {p.stem: json.loads(p.read_text()) for p in sorted((out / "cases").glob("*.json"))}


def test_tiny_sweep_writes_records_table_heatmap_and_report_and_resumes(tiny, tmp_path):
    out = tmp_path / "sw"
    first = run_sweep(tiny, out, workers=2, progress=False)
    assert (first.n_cases, first.n_run, first.n_skipped) == (4, 4, 0)
    recs = _records(out)
    assert set(recs) == {c.case_id for c in grid_cases(tiny)}
    for cid, rec in recs.items():
        assert rec["case_id"] == cid and rec["fingerprint"] == fingerprint(tiny)
        assert rec["outcome"] in {"completed", "set_down", "dropped", "crashed", "refused"}, rec.get("error")
        assert rec["flown_s"] == CAP_S and rec["summary"]["duration_s"] == pytest.approx(CAP_S)
        assert rec["wall_s"] > 0 and rec["check"] in {"n/a", "accepted"}
    assert not list((out / "cases").glob(".*tmp*"))  # atomic writes leave no temporary files

    # the table: one row per case, every axis and metric column
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    assert list(rows[0]) == ["case_id", "n_vehicles", "mass_kg", *METRIC_COLUMNS]
    for row in rows:
        s = recs[row["case_id"]]["summary"]
        assert int(row["slip_events"]) == s["slip_events"] and int(row["contact_losses"]) == s["contact_losses"]
        want = max(e / lo for e, lo in zip(s["estimator_err_rms_n"], s["lpf_baseline_err_rms_n"], strict=True))
        assert float(row["kf_lpf_ratio_max"]) == pytest.approx(want)
        assert float(row["object_pos_err_rms_m"]) == pytest.approx(s["object_pos_err_rms_m"])
        assert row["held"] == str(row["outcome"] == "completed" and s["slip_events"] == 0
                                  and s["contact_losses"] == 0)
    assert {(r["n_vehicles"], r["mass_kg"]) for r in rows} == {("3", "0.3"), ("3", "0.4"), ("4", "0.3"),
                                                               ("4", "0.4")}
    png = out / "heatmap_n_vehicles__mass_kg.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 2000
    report = (out / "report.md").read_text()
    assert "| 4 |" in report and "2 worker(s)" in report and "heatmap_n_vehicles__mass_kg.png" in report

    # rerun: nothing left to fly, records untouched
    before = {p.name: p.read_bytes() for p in (out / "cases").glob("*.json")}
    again = run_sweep(tiny, out, workers=2, progress=False)
    assert (again.n_run, again.n_skipped) == (0, 4)
    assert {p.name: p.read_bytes() for p in (out / "cases").glob("*.json")} == before

    # a lost record is flown again, alone
    victim = sorted(before)[0]
    (out / "cases" / victim).unlink()
    third = run_sweep(tiny, out, workers=1, progress=False)
    assert (third.n_run, third.n_skipped) == (1, 3)
    assert (out / "cases" / victim).exists()


def test_changed_grid_fingerprint_flies_again(tiny, tmp_path):
    small = dataclasses.replace(tiny, axes=(("n_vehicles", (3,)), ("mass_kg", (0.4,))), heatmaps=())
    out = tmp_path / "sw"
    assert run_sweep(small, out, workers=1, progress=False).n_run == 1
    shorter = dataclasses.replace(small, duration_cap_s=0.2)
    assert run_sweep(shorter, out, workers=1, progress=False).n_run == 1
    (rec,) = _records(out).values()
    assert rec["flown_s"] == 0.2


def test_error_cases_are_recorded_and_the_sweep_goes_on(tmp_path):
    grid = tmp_path / "errors.toml"
    grid.write_text(f"""
[sweep]
base = "{ROOT / 'configs/transport.toml'}"
duration_cap_s = {CAP_S}
heatmaps = [["n_vehicles", "object.contact_stiffness_N_per_m"]]
[sweep.placement]
min_base_spacing_m = 0.6
[sweep.axes]
n_vehicles = [3, 5]
shape = ["box"]
"object.contact_stiffness_N_per_m" = [-1.0, 400.0]
""")
    g = load_grid(grid)
    res = run_sweep(g, tmp_path / "out", workers=2, progress=False)
    assert res.n_cases == 4 and res.categories.get("error") == 3
    by_axes = {(r["axes"]["n_vehicles"], r["axes"]["object.contact_stiffness_N_per_m"]): r
               for r in _records(tmp_path / "out").values()}
    bad_k = by_axes[(3, -1.0)]
    assert bad_k["outcome"] == "error" and bad_k["error"]["stage"] == "config"
    assert "object.contact_stiffness_N_per_m: expected a positive number" in bad_k["error"]["message"]
    for k in (-1.0, 400.0):  # five vehicles on a box: two share a face, no standoff separates them
        r = by_axes[(5, k)]
        assert r["outcome"] == "error" and r["error"]["stage"] == "variant"
        assert "min_base_spacing_m" in r["error"]["message"]
    assert by_axes[(3, 400.0)]["outcome"] != "error"
    report = (tmp_path / "out" / "report.md").read_text()
    assert "## Errors" in report and "| config |" in report
    with (tmp_path / "out" / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sum(r["outcome"] == "error" for r in rows) == 3
    # errors are finished cases: a rerun skips them unless asked to fly them again
    assert run_sweep(g, tmp_path / "out", workers=1, progress=False).n_run == 0
    assert run_sweep(g, tmp_path / "out", workers=2, progress=False, rerun_errors=True).n_run == 3


def _task(tiny, axes=None):
    cid = grid_cases(tiny)[0]
    return CaseTask(cid.case_id, axes or cid.axes, tiny.base_raw, str(tiny.base_path), tiny.fixed, tiny.placement,
                    CAP_S, fingerprint(tiny))


def test_runtime_error_is_the_cases_outcome(tiny, monkeypatch):
    import qmhil.runner.inprocess as inprocess

    def boom(*a, **k):
        raise RuntimeError("autopilots not in OFFBOARD after 10 s of pre-roll")

    monkeypatch.setattr(inprocess, "run_scenario", boom)
    rec = run_case(_task(tiny))
    assert rec["outcome"] == "error" and rec["error"]["stage"] == "run"
    assert rec["error"]["message"] == "RuntimeError: autopilots not in OFFBOARD after 10 s of pre-roll"


def _fake_check(monkeypatch, fn):
    mod = types.ModuleType("qmhil.check")
    mod.check_scenario = fn
    monkeypatch.setitem(sys.modules, "qmhil.check", mod)


def test_refused_case_is_not_flown(tiny, monkeypatch):
    import qmhil.runner.inprocess as inprocess

    flown = []
    monkeypatch.setattr(inprocess, "run_scenario", lambda *a, **k: flown.append(1))
    seen = []

    def check(sc):
        seen.append(sc.team.n_vehicles)
        return types.SimpleNamespace(accepted=False, binding="friction",
                                     sentence="needs f_n ≥ 3.1 N for friction: add a vehicle")

    _fake_check(monkeypatch, check)
    rec = run_case(_task(tiny))
    assert rec["outcome"] == "refused" and rec["check"] == "refused: friction" and rec["binding"] == "friction"
    assert rec["check_sentence"].startswith("needs f_n") and rec["summary"] is None and not flown
    assert seen == [3]
    row = case_row(rec, tiny.axis_names)
    assert category(row) == "refused" and row["binding"] == "friction"


def test_accepted_case_flies_and_a_raising_check_is_reported(tiny, monkeypatch):
    _fake_check(monkeypatch, lambda sc: types.SimpleNamespace(accepted=True, binding="thrust", sentence="ok"))
    rec = run_case(_task(tiny))
    assert rec["check"] == "accepted" and rec["summary"]["duration_s"] == pytest.approx(CAP_S)

    def broken(sc):
        raise ValueError("no trajectory samples")

    _fake_check(monkeypatch, broken)
    rec = run_case(_task(tiny))
    assert rec["check"] == "error" and "no trajectory samples" in rec["check_sentence"]
    assert rec["summary"] is not None  # flown anyway: a broken check does not lose the case


def test_outcome_from_the_summary_or_derived():
    assert derive_outcome({"outcome": "set_down"}, None) == "set_down"
    assert derive_outcome({}, 11.2) == "crashed"
    assert derive_outcome({}, None) == "completed"


def test_heatmap_cells_count_categories():
    rows = [
        {"a": 1, "b": "x", "outcome": "completed", "slip_events": 0, "contact_losses": 0},
        {"a": 1, "b": "x", "outcome": "completed", "slip_events": 2, "contact_losses": 0},
        {"a": 1, "b": "x", "outcome": "refused"},
        {"a": 2, "b": "x", "outcome": "set_down", "slip_events": 1, "contact_losses": 1},
        {"a": 2, "b": "y", "outcome": "error"},
    ]
    cells = heatmap_cells(rows, "a", "b", [1, 2], ["x", "y"])
    assert cells.counts[0, 0].tolist() == [1, 1, 1, 0]  # held, refused, lost, error
    assert cells.counts[1, 0].tolist() == [0, 0, 1, 0]
    assert cells.counts[1, 1].tolist() == [0, 0, 0, 1]
    frac = cells.held_fraction()
    assert frac[0, 0] == pytest.approx(1 / 3) and frac[1, 0] == 0.0
    assert frac[0, 1] != frac[0, 1] and frac[1, 1] != frac[1, 1]  # NaN: no flown or refused case


def test_scheduler_without_dask_is_one_line_exit_2(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import fails as if not installed
    rc = sweep_main(str(ROOT / "configs/envelope_tiny.toml"), scheduler="tcp://127.0.0.1:8786",
                    out=str(tmp_path / "o"), quiet=True)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "dask" in err[0] and "pip install" in err[0]


def test_sweep_on_a_dask_local_cluster(tiny, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        res = run_sweep(tiny, tmp_path / "dask", scheduler=cl.scheduler_address, progress=False)
    assert (res.n_cases, res.n_run, res.workers) == (4, 4, 2)
    recs = _records(tmp_path / "dask")
    assert len(recs) == 4
    assert {r["outcome"] for r in recs.values()} <= {"completed", "set_down", "dropped", "crashed", "refused"}
    assert len({r["pid"] for r in recs.values()}) == 2  # both workers flew cases
    assert "Dask distributed at" in (tmp_path / "dask" / "report.md").read_text()


def test_parquet_beside_the_csv_when_pyarrow_imports(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    from qmhil.sweep.results import columns, write_table

    rows = [{"case_id": "c1", "mu": 0.5, "outcome": "completed", "slip_events": 0},
            {"case_id": "c2", "mu": 0.8, "outcome": "refused", "slip_events": None}]
    paths = write_table(rows, columns(["mu"]), tmp_path)
    assert [p.name for p in paths] == ["results.csv", "results.parquet"]
    table = pq.read_table(tmp_path / "results.parquet")
    assert table.column_names == columns(["mu"]) and table.num_rows == 2
    assert table.column("mu").to_pylist() == [0.5, 0.8]
