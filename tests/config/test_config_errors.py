"""Bad scenario files: one line naming the file and the field, exit 2, no traceback."""

import subprocess
import sys
from pathlib import Path

import pytest

from qmhil.config import ConfigError, load_scenario
from qmhil.sweep.grid import is_grid_file

# scenario files only: the sweep grids (a top-level [sweep] table) are tested in tests/sweep
CONFIGS = sorted(p for p in Path(__file__).resolve().parents[2].joinpath("configs").glob("*.toml")
                 if not is_grid_file(p))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_shipped_configs_load(path):
    sc = load_scenario(path)
    assert len(sc.vehicles) == sc.team.n_vehicles


def _write(tmp_path, text):
    src = CONFIGS[0].read_text()
    p = tmp_path / "bad.toml"
    p.write_text(text(src))
    return p


CASES = {
    "unknown key": (lambda s: s.replace("[object]\n", "[object]\nmas_kg = 1.0\n", 1), "object.mas_kg: unknown key"),
    "negative mass": (lambda s: s.replace("[object]\nmass_kg = 0.4", "[object]\nmass_kg = -0.4"),
                      "object.mass_kg: expected a positive number"),
    "mu zero": (lambda s: s.replace("mu = 0.8", "mu = 0.0"), "object.mu: expected a positive number"),
    "missing vehicle": (lambda s: s.replace("n_vehicles = 3", "n_vehicles = 4"), "vehicles: expected 4 vehicle tables"),
    "vehicle field": (lambda s: s.replace('name = "qm1"', 'name = "qm1"\nbase_mass_kg = -2.0'),
                      "vehicles[1].base_mass_kg: expected a positive number"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_config_raises_with_file_and_field(tmp_path, case):
    edit, needle = CASES[case]
    p = _write(tmp_path, edit)
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert msg.startswith(str(p)) and needle in msg and "\n" not in msg


def test_cli_exits_2_with_one_line(tmp_path):
    p = _write(tmp_path, CASES["negative mass"][0])
    r = subprocess.run([sys.executable, "-m", "qmhil.cli", "run", str(p), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "object.mass_kg" in lines[0] and "Traceback" not in r.stderr
