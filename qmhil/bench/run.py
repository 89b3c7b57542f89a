"""``qmhil bench run``: in-process real-time factor (simulated time / wall time) against the team size N.

Per scenario (transport, N = 3; transport6, N = 6; paper_fig5, N = 3, the issue's ≥ 5× target), each run
in the same process, back to back:

* *loop*: the closed loop's real-time factor, ``summary.json``'s ``realtime_factor`` (scenario time over the
  wall time after the pre-roll), with no recording;
* *loop, recorded*: the same with the MCAP recorder attached, as ``qmhil run`` records (its sink, into a
  temporary file): the recording's share of the loop is the difference;
* *whole call*: simulated time over the wall time of the whole ``run_scenario`` call without recording
  (building the plant and nodes, loading the compiled kernels, the ≈ 3 s link-time pre-roll): what a short
  run costs.

Median and worst of ``--repeats`` runs each; 1.0 is real time.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from qmhil.config import Scenario, load_scenario
from qmhil.recording import McapRecorder, recording_metadata
from qmhil.runner.inprocess import run_scenario

__all__ = ["FIG5_TARGET", "SCENARIOS", "main", "run", "run_once"]

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SCENARIOS = ("transport.toml", "transport6.toml", "paper_fig5.toml")
FIG5_TARGET = 5.0
"""The in-process real-time factor asked of paper_fig5 (the control-stack issue's benchmark line)."""


def run_once(sc: Scenario, sim_s: float, record: bool) -> tuple[float, float]:
    """(closed-loop real-time factor, whole-call real-time factor) of one in-process run of ``sim_s``."""
    with np.errstate(over="ignore", invalid="ignore"), tempfile.TemporaryDirectory(prefix="qmhil-bench-") as tmp:
        t0 = time.perf_counter()
        if record:
            with McapRecorder(Path(tmp) / "run.mcap", recording_metadata(sc)) as rec:
                result = run_scenario(sc, duration_s=sim_s, sink=rec.write)
        else:
            result = run_scenario(sc, duration_s=sim_s)
        whole = time.perf_counter() - t0
    return float(result.summary["realtime_factor"]), sim_s / whole


def run(sim_s: float = 1.0, repeats: int = 3, fig5_s: float | None = None,
        scenarios: tuple[str, ...] = SCENARIOS) -> list[dict[str, Any]]:
    """One row per scenario: N, simulated seconds, and the median and worst of each real-time factor.
    ``fig5_s``: paper_fig5's simulated time (default: its whole scenario, which the target is about)."""
    rows = []
    for name in scenarios:
        sc = load_scenario(CONFIGS / name)
        s = sim_s
        if name == "paper_fig5.toml":
            s = sc.duration_s if fig5_s is None else fig5_s
        loop, whole, recorded = [], [], []
        for _ in range(repeats):
            lp, wh = run_once(sc, s, record=False)
            loop.append(lp)
            whole.append(wh)
            recorded.append(run_once(sc, s, record=True)[0])
        rows.append({
            "scenario": sc.name, "n": len(sc.vehicles), "sim_s": s,
            "loop_median": statistics.median(loop), "loop_worst": min(loop),
            "recorded_median": statistics.median(recorded), "recorded_worst": min(recorded),
            "whole_median": statistics.median(whole), "whole_worst": min(whole),
        })  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console
    from rich.table import Table

    ap = argparse.ArgumentParser(prog="qmhil bench run", description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--sim-s", type=float, default=1.0, help="simulated seconds of the transport scenarios")
    ap.add_argument("--fig5-s", type=float, default=None, help="simulated seconds of paper_fig5 (default: all 24)")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    if a.repeats < 1 or a.sim_s <= 0 or (a.fig5_s is not None and a.fig5_s <= 0):
        ap.error("--repeats must be ≥ 1 and the simulated times positive")
    rows = run(a.sim_s, a.repeats, a.fig5_s)
    t = Table(title=f"in-process real-time factor, median / worst of {a.repeats} (1.0 = real time; "
                    f"paper_fig5's target ≥ {FIG5_TARGET:g})")
    for col in ("scenario", "N", "sim s", "loop", "loop, recorded", "whole call"):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(r["scenario"], str(r["n"]), f"{r['sim_s']:g}", f"{r['loop_median']:.2f} / {r['loop_worst']:.2f}",
                  f"{r['recorded_median']:.2f} / {r['recorded_worst']:.2f}",
                  f"{r['whole_median']:.2f} / {r['whole_worst']:.2f}")
    Console().print(t)
    return 0
