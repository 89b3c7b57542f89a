"""A short paper_fig5 run shared by the recording tests."""

from pathlib import Path

import pytest

from qmhil.cli import run_main

ROOT = Path(__file__).resolve().parents[2]
FIG5 = ROOT / "configs" / "paper_fig5.toml"


@pytest.fixture(scope="session")
def fig5_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Output directory of ``qmhil run configs/paper_fig5.toml --duration 1`` (summary.json, run.mcap)."""
    out = tmp_path_factory.mktemp("fig5")
    # force=True: the provisional grasp-stability bound refuses paper_fig5 (tests/check); the recording is tested here
    assert run_main(str(FIG5), str(out), duration_s=1.0, quiet=True, force=True) == 0
    return out
