"""``qmhil sweep GRID.toml [--workers N] [--scheduler ADDRESS] [--out DIR]``: fly a grid, resumably, and report.

:func:`run_sweep` loads the finished records of the grid's cases from ``DIR/cases/`` (same case id and grid
fingerprint), flies the rest (local process pool, or Dask with a scheduler address) with a progress bar,
writing each case's record as it finishes, then writes ``DIR/results.csv`` (``results.parquet`` with pyarrow),
one ``heatmap_<a>__<b>.png`` per configured pair and ``DIR/report.md`` over every case of the grid.
"""

from __future__ import annotations

import os
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qmhil.sweep.execute import (
    CaseTask,
    SweepInterrupted,
    SweepSetupError,
    load_record,
    run_dask,
    run_local,
    write_record,
)
from qmhil.sweep.grid import Grid, fingerprint, grid_cases, load_grid
from qmhil.sweep.results import (
    ReportMeta,
    case_row,
    category,
    columns,
    heatmap_cells,
    heatmap_filename,
    plot_heatmap,
    report_markdown,
    write_table,
)

__all__ = ["SweepResult", "default_out", "describe_design", "run_sweep", "sweep_main"]

CLASS_AXES = ("n_vehicles", "shape")
"""Axes whose combinations are the report's case classes (when the grid has them)."""


@dataclass(frozen=True)
class SweepResult:
    out_dir: Path
    n_cases: int
    n_run: int  # flown by this invocation
    n_skipped: int  # finished before
    workers: int
    wall_s: float
    categories: dict[str, int]  # held / refused / lost / error over every case of the grid
    files: tuple[Path, ...]


def default_out(grid: Grid) -> Path:
    return Path("runs") / "sweep" / grid.name


def describe_design(grid: Grid) -> str:
    d = grid.design
    n_cross = 1
    for a in d.cross:
        n_cross *= len(grid.levels(a))
    head = {"factorial": "full factorial", "random": f"random sample of {d.points} points (seed {d.seed})",
            "lhs": f"Latin hypercube of {d.points} points on the levels (seed {d.seed})",
            "slices": "base point with one-axis slices and the heat-map pairs' 2-D grids"}[d.kind]
    cross = f", each × {n_cross} ({', '.join(d.cross)})" if d.cross else ""
    excl = f", {len(d.exclude)} exclusion rule(s)" if d.exclude else ""
    return head + cross + excl


def run_sweep(grid: Grid, out_dir: Path | None = None, *, workers: int | None = None, scheduler: str | None = None,
              rerun_errors: bool = False, progress: bool = True) -> SweepResult:
    """Fly the grid's unfinished cases and write the results (see the module docstring)."""
    out = Path(out_dir) if out_dir is not None else default_out(grid)
    cases_dir = out / "cases"
    fp = fingerprint(grid)
    cases = grid_cases(grid)
    records: dict[str, dict[str, Any]] = {}
    for c in cases:
        rec = load_record(cases_dir, c.case_id, fp)
        if rec is not None and not (rerun_errors and rec.get("outcome") == "error"):
            records[c.case_id] = rec
    todo = [CaseTask(c.case_id, c.axes, grid.base_raw, str(grid.base_path), grid.fixed, grid.placement,
                     grid.duration_cap_s, fp) for c in cases if c.case_id not in records]
    n_skipped = len(cases) - len(todo)
    n_workers = max(1, workers if workers is not None else (os.cpu_count() or 1))
    t0 = time.perf_counter()
    interrupted: SweepInterrupted | None = None
    bar = _Progress(grid.name, len(todo), enabled=progress)

    def done(rec: dict[str, Any]) -> None:
        write_record(cases_dir, rec)
        records[rec["case_id"]] = rec
        bar.tick(str(rec.get("outcome")))

    try:
        if scheduler:
            n_workers = run_dask(todo, scheduler, done, on_start=bar.start)
        else:
            run_local(todo, n_workers, done, on_start=bar.start)
    except SweepInterrupted as e:
        interrupted = e
    finally:
        bar.stop()
    wall = time.perf_counter() - t0
    rows = [case_row(records[c.case_id], grid.axis_names) for c in cases if c.case_id in records]
    files = write_table(rows, columns(grid.axis_names), out)
    pngs = []
    for a, b in grid.heatmaps:
        cells = heatmap_cells(rows, a, b, grid.levels(a), grid.levels(b))
        pngs.append(plot_heatmap(cells, out / heatmap_filename(a, b), title=f"{grid.name}: {a} × {b}"))
    meta = ReportMeta(
        grid_name=grid.name, grid_path=_rel(grid.path), base_path=_rel(grid.base_path), design=describe_design(grid),
        duration_cap_s=grid.duration_cap_s,
        executor=f"Dask distributed at {scheduler}" if scheduler else "local process pool",
        workers=n_workers, wall_s=wall, cases_run=len(todo), cases_skipped=n_skipped,
        heatmaps=tuple(p.name for p in pngs),
    )
    report = out / "report.md"
    report.write_text(report_markdown(rows, meta, CLASS_AXES))
    cats = Counter(category(r) for r in rows)
    result = SweepResult(out, len(cases), len(todo), n_skipped, n_workers, wall, dict(cats),
                         (*files, *pngs, report))
    if interrupted is not None:
        raise SweepInterrupted(f"{interrupted}; results so far in {out}")
    return result


def sweep_main(grid_path: str, *, workers: int | None = None, scheduler: str | None = None,
               out: str | None = None, rerun_errors: bool = False, quiet: bool = False) -> int:
    """``qmhil sweep``: 0 when every case finished, 1 if some were left unfinished, 2 on a setup error."""
    grid = load_grid(grid_path)  # GridError (a ConfigError): the CLI prints one line, exit 2
    try:
        res = run_sweep(grid, Path(out) if out else None, workers=workers, scheduler=scheduler,
                        rerun_errors=rerun_errors, progress=not quiet)
    except SweepSetupError as e:
        print(f"qmhil: sweep: {e}", file=sys.stderr)
        return 2
    except SweepInterrupted as e:
        print(f"qmhil: sweep: {e}", file=sys.stderr)
        return 1
    cats = ", ".join(f"{k} {res.categories.get(k, 0)}" for k in ("held", "refused", "lost", "error"))
    print(f"sweep {grid.name}: {res.n_cases} cases ({res.n_run} run, {res.n_skipped} already finished) in "
          f"{res.wall_s:.1f} s on {res.workers} worker(s): {cats} → {res.out_dir / 'report.md'}")
    return 0


def _rel(p: Path) -> str:
    """``p`` relative to the working directory when it is below it (the report is copied into docs/)."""
    try:
        return str(Path(p).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


class _Progress:
    """A rich progress bar on stderr (off when not a terminal), started once the workers are up."""

    def __init__(self, name: str, total: int, enabled: bool) -> None:
        self.name, self.total, self.enabled = name, total, enabled
        self.counts: Counter[str] = Counter()
        self.prog: Any = None
        self.task: Any = None

    def start(self) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        err = Console(stderr=True)
        self.prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                             TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[counts]}"),
                             console=err, disable=not self.enabled or not err.is_terminal)
        self.prog.start()
        self.task = self.prog.add_task(f"sweep {self.name}", total=self.total, counts="")

    def tick(self, outcome: str) -> None:
        self.counts[outcome] += 1
        if self.prog is not None:
            text = " ".join(f"{k} {v}" for k, v in sorted(self.counts.items()))
            self.prog.update(self.task, advance=1, counts=text)

    def stop(self) -> None:
        if self.prog is not None:
            self.prog.stop()
            self.prog = None
