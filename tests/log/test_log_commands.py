"""``qmhil log info|summary|plot|export`` on a real run's recording, and the one-line error for non-MCAP."""

import csv
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from qmhil.cli import main
from qmhil.log.export import flatten
from qmhil.recording import Recording

ROOT = Path(__file__).resolve().parents[2]


def _json_out(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_summary_reproduces_summary_json(fig5_out, capsys):
    expected = json.loads((fig5_out / "summary.json").read_text())
    got = _json_out(capsys, ["log", "summary", str(fig5_out / "run.mcap"), "--json"])
    assert list(got) == list(expected)
    for k, v in expected.items():
        _close(got[k], v, k)


def test_summary_table(fig5_out, capsys):
    assert main(["log", "summary", str(fig5_out / "run.mcap")]) == 0
    out = capsys.readouterr().out
    assert "object_pos_err_rms_m" in out and "paper_fig5" in out


def test_info(fig5_out, capsys):
    d = _json_out(capsys, ["log", "info", str(fig5_out / "run.mcap"), "--json"])
    assert d["closed_cleanly"] and d["trailing_bytes"] == 0
    assert abs(d["duration_s"] - 1.0) < 1e-9
    ch = {c["topic"]: c for c in d["channels"]}
    # an agent period's window of plant ticks per message (fig5's grasps hold: no event messages in 1 s)
    assert ch["/truth/tick"]["count"] == 200 and abs(ch["/truth/tick"]["rate_hz"] - 200.0) < 1.0
    assert ch["/tf"]["schema"] == "foxglove.FrameTransform" and ch["/tf"]["gaps"] == []
    assert all(c["schema"] for c in d["channels"])
    assert main(["log", "info", str(fig5_out / "run.mcap")]) == 0
    assert "closed cleanly" in capsys.readouterr().out


def test_export_round_trip(fig5_out, tmp_path):
    out = tmp_path / "status.csv"
    assert main(["log", "export", str(fig5_out / "run.mcap"), "--topic", "vehicle/1/status", "--csv", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    msgs = list(Recording(fig5_out / "run.mcap").messages(["/vehicle/1/status"]))
    assert len(rows) == len(msgs) == 200
    assert list(rows[0])[:3] == ["log_time_ns", "t_ns", "f_hat_W_0"]
    for row, m in zip(rows, msgs, strict=True):
        assert int(row["log_time_ns"]) == m.log_time_ns
        for col, v in flatten(m.decoded()):
            assert float(row[col]) == v, col  # repr round-trips floats exactly


def test_export_nested_lists_and_stdout(fig5_out, capsys):
    assert main(["log", "export", str(fig5_out / "run.mcap"), "--topic", "/truth/contacts"]) == 0
    rows = list(csv.reader(io.StringIO(capsys.readouterr().out)))
    assert rows[0] == ["log_time_ns", "t_ns"] + [f"f_e_W_{i}_{k}" for i in range(3) for k in range(3)]
    assert len(rows) == 201


def test_export_unknown_topic(fig5_out, capsys):
    assert main(["log", "export", str(fig5_out / "run.mcap"), "--topic", "/nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "/nope" in err and "/truth/tick" in err


def test_plot_writes_the_figures(fig5_out, tmp_path, capsys):
    assert main(["log", "plot", str(fig5_out / "run.mcap"), "--out", str(tmp_path / "fig")]) == 0
    names = {p.name for p in (tmp_path / "fig").iterdir()}
    assert names == {"object_position.png", "contact_forces.png", "friction_margins.png", "attitude_thrust.png",
                     "loop_timing.png", "team_snapshots.png"}
    for p in (tmp_path / "fig").iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


@pytest.mark.parametrize("content", [b"", b"hello, world\n" * 10, b"\x89MCAP0\r\n", b"\x89MCAP0\r\n\x01\xff\xff"])
def test_not_mcap_is_one_line_and_exit_2(tmp_path, capsys, content):
    p = tmp_path / "bad.mcap"
    p.write_bytes(content)
    for cmd in (["info"], ["summary", "--json"], ["plot"], ["export", "--topic", "/x"]):
        assert main(["log", cmd[0], str(p), *cmd[1:]]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"qmhil: {p}: not an MCAP file (") and err.count("\n") == 1


def test_truncated_header_of_a_real_file(fig5_out, tmp_path, capsys):
    p = tmp_path / "cut.mcap"
    p.write_bytes((fig5_out / "run.mcap").read_bytes()[:20])
    assert main(["log", "info", str(p)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_missing_file_and_no_traceback_from_the_command_line(tmp_path):
    p = tmp_path / "bad.mcap"
    p.write_text("not mcap")
    for path in (p, tmp_path / "missing.mcap"):
        r = subprocess.run([sys.executable, "-m", "qmhil.cli", "log", "info", str(path)], capture_output=True,
                           text=True, cwd=ROOT, timeout=120)
        assert r.returncode == 2
        assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr


def _close(a, b, key):
    if isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), key
        for x, y in zip(a, b, strict=True):
            _close(x, y, key)
    elif isinstance(b, float):
        assert isinstance(a, float) and math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-12), (key, a, b)
    else:
        assert a == b, (key, a, b)
