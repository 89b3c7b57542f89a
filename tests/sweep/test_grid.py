"""Grid files: the shipped envelope's coverage, the designs, stable case ids, one-line errors."""

import dataclasses
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from qmhil.sweep.grid import GridError, case_id, design_points, grid_cases, is_grid_file, load_grid

ROOT = Path(__file__).resolve().parents[2]
TRANSPORT = ROOT / "configs/transport.toml"


def _grid(tmp_path, body, name="g.toml"):
    p = tmp_path / name
    p.write_text(f'[sweep]\nbase = "{TRANSPORT}"\n' + body)
    return p


def test_envelope_grid_covers_the_issue_envelope():
    g = load_grid(ROOT / "configs/envelope.toml")
    cases = grid_cases(g)
    assert len(cases) >= 200
    vals = {a: {repr(c.axes[a]) for c in cases} for a in g.axis_names}
    assert {c.axes["n_vehicles"] for c in cases} == {3, 4, 5, 6}
    assert min(c.axes["mass_kg"] for c in cases) == 0.2
    assert {c.axes["mu"] for c in cases} >= {0.4, 1.0}
    for shape in ("sphere", "box"):
        sizes = {c.axes["size_m"] for c in cases if c.axes["shape"] == shape}
        assert min(sizes) == 0.08 and max(sizes) == 0.2
    assert min(c.axes["elevation_deg"] for c in cases) == -30.0
    assert max(c.axes["elevation_deg"] for c in cases) == 10.0
    assert {c.axes["carry_speed_m_s"] for c in cases} >= {0.1, 0.5}
    # 3 seeds of every point
    points = Counter(tuple(sorted((k, repr(v)) for k, v in c.axes.items() if k != "seed")) for c in cases)
    assert set(points.values()) == {3}
    assert vals["seed"] == {"1", "2", "3"}
    # boxes only with up to four vehicles (the exclusion rule)
    assert all(c.axes["n_vehicles"] <= 4 for c in cases if c.axes["shape"] == "box")
    assert g.heatmaps and all(a in g.axis_names and b in g.axis_names for a, b in g.heatmaps)
    assert g.duration_cap_s is None  # the envelope flies full durations


def test_lhs_balances_the_levels_of_every_axis():
    g = load_grid(ROOT / "configs/envelope.toml")
    cases = grid_cases(g)
    n_points = len(cases) // 3
    for axis in ("n_vehicles", "mass_kg", "mu", "size_m", "elevation_deg", "carry_speed_m_s"):
        counts = Counter(repr(c.axes[axis]) for c in cases if c.axes["seed"] == 1)
        levels = len(g.levels(axis))
        assert len(counts) == levels
        assert max(counts.values()) - min(counts.values()) <= 1, (axis, counts)
        assert sum(counts.values()) == n_points


def test_designs_are_deterministic_and_tiny_grid_has_four_cases():
    g = load_grid(ROOT / "configs/envelope.toml")
    again = load_grid(ROOT / "configs/envelope.toml")
    assert [c.case_id for c in grid_cases(g)] == [c.case_id for c in grid_cases(again)]
    other = dataclasses.replace(g, design=dataclasses.replace(g.design, seed=g.design.seed + 1))
    assert [c.case_id for c in grid_cases(other)] != [c.case_id for c in grid_cases(g)]
    tiny = load_grid(ROOT / "configs/envelope_tiny.toml")
    assert len(grid_cases(tiny)) == 4 and tiny.duration_cap_s is not None and tiny.duration_cap_s <= 5.0


def test_case_ids_are_stable_hashes_of_the_axes():
    a = case_id({"mass_kg": 1, "n_vehicles": 3, "shape": "box"})
    assert a == case_id({"shape": "box", "n_vehicles": 3.0, "mass_kg": 1.0})  # order and int/float
    assert a != case_id({"mass_kg": 1.1, "n_vehicles": 3, "shape": "box"})
    # c + 12 hex digits of SHA-256 over the sorted canonical JSON: pinned, so a rerun finds its cases
    assert a == "c49a985e1b223"


def test_factorial_random_and_slices(tmp_path):
    axes = '[sweep.axes]\nmu = [0.6, 0.8]\nmass_kg = [0.3, 0.4, 0.5]\nseed = [1, 2]\n'
    g = load_grid(_grid(tmp_path, axes))
    assert len(grid_cases(g)) == 12
    g = load_grid(_grid(tmp_path, '[sweep.design]\nkind = "random"\npoints = 4\nseed = 3\ncross = ["seed"]\n' + axes))
    cases = grid_cases(g)
    assert len(cases) == 8 and len({c.case_id for c in cases}) == 8
    g = load_grid(_grid(tmp_path, 'heatmaps = [["mu", "mass_kg"]]\n[sweep.design]\nkind = "slices"\n'
                                  'base_point = { mass_kg = 0.4 }\n[sweep.axes]\nmu = [0.6, 0.8]\n'
                                  'mass_kg = [0.3, 0.4, 0.5]\n"allocation.fn_min_N" = [1.0, 2.0]\n'))
    pts = design_points(g)
    assert {"mu": 0.6, "mass_kg": 0.4, "allocation.fn_min_N": 1.0} in pts  # the base point
    assert {"mu": 0.8, "mass_kg": 0.5, "allocation.fn_min_N": 1.0} in pts  # from the heat-map pair's grid
    assert {"mu": 0.6, "mass_kg": 0.4, "allocation.fn_min_N": 2.0} in pts  # a one-axis slice
    assert len(grid_cases(g)) == 7  # 6 (2-D grid) + 1 (fn_min_N slice), duplicates removed


def test_exclude_rules_drop_points(tmp_path):
    g = load_grid(_grid(tmp_path, '[sweep.design]\nexclude = [{ shape = "box", n_vehicles = [5] }]\n'
                                  '[sweep.axes]\nshape = ["sphere", "box"]\nn_vehicles = [3, 5]\n'))
    got = {(c.axes["shape"], c.axes["n_vehicles"]) for c in grid_cases(g)}
    assert got == {("sphere", 3), ("sphere", 5), ("box", 3)}


def test_grid_files_are_told_from_scenarios():
    assert is_grid_file(ROOT / "configs/envelope.toml")
    assert not is_grid_file(TRANSPORT)


BAD = {
    "no sweep table": ("", "sweep: expected a [sweep] table", False),
    "unknown key": ('[sweep.axes]\nmu = [0.5]\n[sweep.design]\nkindd = "lhs"\n', "sweep.design.kindd: unknown key",
                    True),
    "unknown axis": ("[sweep.axes]\npayload = [1.0]\n", "sweep.axes.payload: unknown axis", True),
    "empty levels": ("[sweep.axes]\nmu = []\n", "sweep.axes.mu: expected a non-empty list", True),
    "bad level": ("[sweep.axes]\nmu = [0.5, -1.0]\n", "sweep.axes.mu[1]: expected a positive number", True),
    "bad shape": ('[sweep.axes]\nshape = ["cone"]\n', "sweep.axes.shape[0]: expected 'sphere' or 'box'", True),
    "small team": ("[sweep.axes]\nn_vehicles = [1, 3]\n", "sweep.axes.n_vehicles[0]: expected an integer ≥ 2",
                   True),
    "lhs without points": ('[sweep.design]\nkind = "lhs"\n[sweep.axes]\nmu = [0.5]\n',
                           "sweep.design.points: expected a positive integer", True),
    "bad kind": ('[sweep.design]\nkind = "sobol"\n[sweep.axes]\nmu = [0.5]\n', "sweep.design.kind: expected one of",
                 True),
    "heat map axis": ('heatmaps = [["mu", "mass_kg"]]\n[sweep.axes]\nmu = [0.5]\n',
                      "sweep.heatmaps[0]: 'mass_kg' is not an axis", True),
    "cap": ("duration_cap_s = -1\n[sweep.axes]\nmu = [0.5]\n", "sweep.duration_cap_s: expected a positive number",
            True),
    "spacing": ("[sweep.placement]\nmin_base_spacing_m = 0\n[sweep.axes]\nmu = [0.5]\n",
                "sweep.placement.min_base_spacing_m: expected a positive number", True),
    "duplicate levels": ("[sweep.axes]\nmass_kg = [1, 1.0]\n", "sweep.axes.mass_kg: levels must be distinct", True),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_grid_raises_with_file_and_field(tmp_path, case):
    body, needle, with_header = BAD[case]
    p = _grid(tmp_path, body) if with_header else tmp_path / "g.toml"
    if not with_header:
        p.write_text('name = "x"\n')
    with pytest.raises(GridError) as e:
        load_grid(p)
    msg = str(e.value)
    assert msg.startswith(str(p)) and needle in msg and "\n" not in msg


def test_bad_base_is_named(tmp_path):
    p = tmp_path / "g.toml"
    p.write_text('[sweep]\nbase = "missing.toml"\n[sweep.axes]\nmu = [0.5]\n')
    with pytest.raises(GridError, match="sweep.base: .*missing.toml: file not found"):
        load_grid(p)
    bad = tmp_path / "bad_base.toml"
    bad.write_text(TRANSPORT.read_text().replace("mu = 0.8", "mu = -0.8"))
    p.write_text('[sweep]\nbase = "bad_base.toml"\n[sweep.axes]\nmu = [0.5]\n')
    with pytest.raises(GridError, match="sweep.base: .*object.mu: expected a positive number"):
        load_grid(p)


def test_cli_bad_grid_is_one_line_exit_2(tmp_path):
    p = _grid(tmp_path, "[sweep.axes]\npayload = [1.0]\n")
    r = subprocess.run([sys.executable, "-m", "qmhil.cli", "sweep", str(p), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(p) in lines[0] and "sweep.axes.payload" in lines[0]
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()
