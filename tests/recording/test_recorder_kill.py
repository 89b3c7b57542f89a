"""A recorder killed with SIGKILL mid-run leaves a file that ``qmhil log`` reads up to its last flush."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from qmhil.cli import main
from qmhil.recording import Recording

ROOT = Path(__file__).resolve().parents[2]
FIG5 = ROOT / "configs" / "paper_fig5.toml"  # 24 s simulated: far longer than the test waits


def _chunks(path: Path) -> int:
    if not path.exists():
        return 0
    try:
        r = Recording(path)
    except Exception:  # noqa: BLE001 - header not written yet
        return 0
    for _ in r.records(decompress=False):
        pass
    return r.scan.chunks


@pytest.mark.slow
def test_sigkill_leaves_a_readable_file(tmp_path, capsys):
    out = tmp_path / "run"
    mcap = out / "run.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    argv = [sys.executable, "-m", "qmhil.cli", "run", str(FIG5), "--out", str(out), "--quiet",
            "--force"]  # the provisional grasp-stability bound refuses paper_fig5 (tests/check)
    proc = subprocess.Popen(argv,
                            cwd=ROOT, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300  # a guard against a hung child, not a timing assertion
        while _chunks(mcap) < 3:
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "the run never wrote three chunks"
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=60) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
        if proc.stderr:
            proc.stderr.close()

    assert not (out / "summary.json").exists()
    assert main(["log", "info", str(mcap), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert not info["closed_cleanly"] and info["messages"] > 0 and info["chunks"] >= 3
    # what is lost is at most the chunk in progress: under one chunk (1 MiB) plus its message indexes
    assert info["readable_bytes"] + info["trailing_bytes"] == info["size_bytes"]
    assert info["trailing_bytes"] < 2 * 1024 * 1024
    ch = {c["topic"]: c for c in info["channels"]}
    tick = ch["/truth/tick"]
    # every agent period's window of plant ticks (and any contact event's tick) from the first to the last flushed
    # one, no holes: the file is good up to its last flush
    assert tick["gaps"] == [] and tick["count"] >= tick["last_ns"] // 5_000_000
    assert tick["last_ns"] >= 1_000_000_000  # at least one once-a-second flush happened
    assert set(ch) >= {"/truth/object", "/supervisor/allocation", "/vehicle/0/status", "/tf", "/scene"}
    assert "/run/end" not in ch

    assert main(["log", "info", str(mcap)]) == 0
    assert "not closed cleanly" in " ".join(capsys.readouterr().out.split())

    assert main(["log", "summary", str(mcap), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["scenario"] == "paper_fig5" and s["realtime_factor"] is None
    assert s["duration_s"] == round(tick["last_ns"] * 1e-9, 9)
