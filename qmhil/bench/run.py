"""``qmhil bench run``: in-process real-time factor (sim time / wall time) against the team size N."""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from qmhil.config import load_scenario
from qmhil.runner.inprocess import run_scenario

__all__ = ["main", "run"]

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def run(sim_s: float = 1.0, repeats: int = 3) -> list[dict[str, float]]:
    """Real-time factor of ``qmhil run`` for the 3- and 6-vehicle transport scenarios, median and worst."""
    rows = []
    for name in ("transport.toml", "transport6.toml"):
        sc = load_scenario(CONFIGS / name)
        rtf = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            run_scenario(sc, duration_s=sim_s)
            rtf.append(sim_s / (time.perf_counter() - t0))
        rows.append({"n": len(sc.vehicles), "rtf_median": statistics.median(rtf), "rtf_min": min(rtf)})
    return rows


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console
    from rich.table import Table

    ap = argparse.ArgumentParser(prog="qmhil bench run")
    ap.add_argument("--sim-s", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    rows = run(a.sim_s, a.repeats)
    t = Table(title=f"in-process real-time factor ({a.sim_s} s simulated, {a.repeats} runs; 1.0 = real time)")
    for col in ("N", "RTF median", "RTF worst"):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(str(int(r["n"])), f"{r['rtf_median']:.2f}", f"{r['rtf_min']:.2f}")
    Console().print(t)
    return 0
