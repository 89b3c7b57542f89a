"""The command-line face of the check: ``qmhil check``, and the pre-flight of ``qmhil run`` / ``qmhil sitl``.

``qmhil check SCENARIO [--set K=V] [--json]`` prints the table (or the report as JSON) and exits
:data:`EXIT_ACCEPTED` or :data:`EXIT_REFUSED`; a bad config is the CLI's ``ConfigError`` (exit 2).
:func:`preflight` runs the same check before anything flies: refused without ``--force``, the caller writes
:func:`refused_summary` and exits 3; with ``--force`` the sentence is a warning and the team flies.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from qmhil.check.core import check_scenario
from qmhil.check.report import CheckReport, CheckRow
from qmhil.config import Scenario, load_scenario

__all__ = ["EXIT_ACCEPTED", "EXIT_REFUSED", "check_main", "preflight", "refused_summary", "render_report"]

EXIT_ACCEPTED = 0
EXIT_REFUSED = 3


def check_main(scenario: str, overrides: dict[str, Any] | None = None, as_json: bool = False) -> int:
    """``qmhil check``: 0 accepted, 3 refused (ConfigError propagates: the CLI prints it, exit 2)."""
    sc = load_scenario(scenario, overrides)
    t0 = time.perf_counter()
    report = check_scenario(sc)
    elapsed = time.perf_counter() - t0
    if as_json:
        print(json.dumps(report.to_dict(), indent=2, ensure_ascii=False))
    else:
        from rich.console import Console

        render_report(report, Console(), elapsed)
    return EXIT_ACCEPTED if report.accepted else EXIT_REFUSED


def preflight(sc: Scenario, force: bool) -> CheckReport:
    """The check before flight; a refusal is printed on stderr (an error, or with ``force`` a warning)."""
    report = check_scenario(sc)
    if not report.accepted:
        if force:
            print(f"qmhil: warning: {sc.name}: {report.sentence} (flying anyway: --force)", file=sys.stderr)
        else:
            print(f"qmhil: {sc.name}: {report.sentence} (`qmhil check {sc.source or sc.name}` shows every limit; "
                  "--force flies anyway)", file=sys.stderr)
    return report


def refused_summary(sc: Scenario, report: CheckReport, out_dir: Path) -> Path:
    """Write ``summary.json`` for a run that never flew: ``outcome`` "refused" and the check report."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {"scenario": sc.name, "seed": sc.random_seed, "outcome": "refused", "reason": report.sentence,
               "check": report.to_dict()}
    path = out_dir / "summary.json"
    path.write_text(json.dumps(summary, indent=2, ensure_ascii=False) + "\n")
    return path


def render_report(report: CheckReport, console: Any, elapsed_s: float | None = None) -> None:
    """The short table (one row per limit, its worst vehicle) and the verdict."""
    from rich.table import Table

    title = f"qmhil check: {report.scenario} ({report.samples} reference samples every {report.dt_s * 1e3:g} ms"
    title += f", {elapsed_s:.2f} s)" if elapsed_s is not None else ")"
    table = Table(title=title, title_justify="left")
    for col, justify in (("limit", "left"), ("worst", "left"), ("required", "right"), ("available", "right"),
                         ("margin", "right"), ("at", "right"), ("", "left")):
        table.add_column(col, justify=justify)  # type: ignore[arg-type]
    style = {"ok": "green", "warn": "yellow", "fail": "bold red"}
    for row in report.rows:
        w = row.worst
        table.add_row(row.limit, w.vehicle, _fmt(w.required, row), _fmt(w.available, row), _margin(row),
                      "" if w.t_s is None else f"{w.t_s:.2f} s", f"[{style[row.status]}]{row.status}[/]")
    console.print(table)
    console.print("* advisory: reported, never refuses", style="dim")
    if report.accepted:
        warn = f" ({len(report.warnings)} advisory warning(s))" if report.warnings else ""
        console.print(f"[green]accepted[/]{warn}")
    else:
        console.print(report.sentence, style="bold red", soft_wrap=True, markup=False)


def _fmt(x: float, row: CheckRow) -> str:
    if not math.isfinite(x):
        return "—"
    unit = f" {row.unit}" if row.unit else ""
    return f"{x:.3g}{unit}" if abs(x) >= 0.01 or x == 0.0 else f"{x:.2e}{unit}"


def _margin(row: CheckRow) -> str:
    """available − required, relative to available (absolute where available is 0)."""
    m, a = row.margin, row.available
    if not math.isfinite(m):
        return "—"
    if math.isfinite(a) and abs(a) > 1e-12:
        return f"{100.0 * m / a:+.0f} %"
    return f"{m:+.3g} {row.unit}".rstrip()
