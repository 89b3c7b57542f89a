"""The SITL mock's command line: a bad ``--bench-trim`` is a one-line error and exit 2, before any socket opens."""

from __future__ import annotations

import subprocess
import sys

from sitl_helpers import TRANSPORT, child_env


def test_a_bad_bench_trim_is_one_line_and_exit_2() -> None:
    for bad in ("1,2", "1,2,x", "1,nan,3"):
        p = subprocess.run([sys.executable, "-m", "qmhil.sitl.px4_sitl", str(TRANSPORT), "--instance", "0",
                            f"--bench-trim={bad}"], capture_output=True, text=True, timeout=120, env=child_env())
        assert p.returncode == 2, p.stderr
        assert p.stderr.count("\n") == 1 and "--bench-trim" in p.stderr and "Traceback" not in p.stderr
