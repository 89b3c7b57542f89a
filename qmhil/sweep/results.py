"""Sweep results: the per-case table (CSV, and Parquet with pyarrow), held / refused / lost heat maps, report.md.

Every function but the writers is pure. A row (:func:`case_row`) has the case id, every axis, the derived
geometry, the check verdict and its binding limit, the outcome and the run's metrics:

* ``slip_events``, ``contact_losses``, ``min_friction_margin`` (N), ``object_pos_err_rms_m``,
  ``object_pos_err_rms_last5s_m`` — from the run summary;
* ``force_err_rms_settled_max_n`` — the largest over vehicles of ``force_err_rms_settled_n``;
* ``kf_lpf_ratio_max`` — the largest over vehicles of ``estimator_err_rms_n[i] / lpf_baseline_err_rms_n[i]``
  (the Kalman estimate's RMS error over the paper's LPF's; < 1 is better);
* ``diverged_at_s``, ``flown_s``, ``wall_s`` and, for an error, its stage and message.

Categories (:func:`category`): **held** = outcome ``completed`` with 0 slips and 0 contact losses; **refused**
= the check refused it (not flown); **error** = the case could not be built or run; **lost** = every other
flown case (set down, dropped, crashed, or completed with a slip or a lost contact). A heat-map cell's colour
is held / (held + refused + lost) of the cases at that pair of levels (errors left out), annotated with the
three counts.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CATEGORIES",
    "METRIC_COLUMNS",
    "HeatmapCells",
    "ReportMeta",
    "case_row",
    "category",
    "columns",
    "heatmap_cells",
    "heatmap_filename",
    "plot_heatmap",
    "report_markdown",
    "write_table",
]

CATEGORIES = ("held", "refused", "lost", "error")

METRIC_COLUMNS = (
    "standoff_m", "base_spacing_m", "reach_frac", "check", "binding", "outcome", "held", "slip_events",
    "contact_losses", "min_friction_margin", "object_pos_err_rms_m", "object_pos_err_rms_last5s_m",
    "force_err_rms_settled_max_n", "kf_lpf_ratio_max", "diverged_at_s", "flown_s", "wall_s", "error_stage",
    "error",
)  # fmt: skip
"""The columns after the case id and the axes."""


@dataclass(frozen=True)
class HeatmapCells:
    """Counts per (level of a, level of b, category) for one pair of axes."""

    axis_a: str
    axis_b: str
    levels_a: tuple[Any, ...]
    levels_b: tuple[Any, ...]
    counts: NDArray[np.int64]  # (len(levels_a), len(levels_b), len(CATEGORIES))

    def held_fraction(self) -> NDArray[np.float64]:
        """held / (held + refused + lost) per cell; NaN where the cell has no such case."""
        c = self.counts.astype(float)
        total = c[..., 0] + c[..., 1] + c[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(total > 0, c[..., 0] / total, np.nan)


@dataclass(frozen=True)
class ReportMeta:
    grid_name: str
    grid_path: str
    base_path: str
    design: str  # one line describing the design
    duration_cap_s: float | None
    executor: str  # "local process pool" | "dask at <address>"
    workers: int
    wall_s: float  # this invocation
    cases_run: int  # flown (or attempted) by this invocation
    cases_skipped: int  # finished before
    heatmaps: tuple[str, ...] = ()  # PNG file names, relative to the report


# ---------------------------------------------------------------------------------------------- rows
def columns(axis_names: Sequence[str]) -> list[str]:
    return ["case_id", *axis_names, *METRIC_COLUMNS]


def case_row(rec: Mapping[str, Any], axis_names: Sequence[str]) -> dict[str, Any]:
    """One table row from a case record."""
    s = rec.get("summary") or {}
    geo = rec.get("geometry") or {}
    err = rec.get("error") or {}
    axes = rec.get("axes") or {}
    row: dict[str, Any] = {"case_id": rec["case_id"]}
    for a in axis_names:
        row[a] = axes.get(a)
    settled = [x for x in (s.get("force_err_rms_settled_n") or []) if _finite(x)]
    row.update({
        "standoff_m": geo.get("standoff_m"), "base_spacing_m": geo.get("base_spacing_m"),
        "reach_frac": geo.get("reach_frac"), "check": rec.get("check", "n/a"), "binding": rec.get("binding", ""),
        "outcome": rec.get("outcome"), "held": None, "slip_events": s.get("slip_events"),
        "contact_losses": s.get("contact_losses"), "min_friction_margin": s.get("min_friction_margin"),
        "object_pos_err_rms_m": s.get("object_pos_err_rms_m"),
        "object_pos_err_rms_last5s_m": s.get("object_pos_err_rms_last5s_m"),
        "force_err_rms_settled_max_n": max(settled) if settled else None,
        "kf_lpf_ratio_max": _kf_lpf_ratio(s), "diverged_at_s": rec.get("diverged_at_s"),
        "flown_s": rec.get("flown_s"), "wall_s": rec.get("wall_s"), "error_stage": err.get("stage", ""),
        "error": err.get("message", ""),
    })  # fmt: skip
    row["held"] = category(row) == "held"
    return row


def category(row: Mapping[str, Any]) -> str:
    """held | refused | lost | error (see the module docstring)."""
    out = row.get("outcome")
    if out == "error" or out is None:
        return "error"
    if out == "refused":
        return "refused"
    if out == "completed" and row.get("slip_events") == 0 and row.get("contact_losses") == 0:
        return "held"
    return "lost"


# ---------------------------------------------------------------------------------------------- table
def write_table(rows: Sequence[Mapping[str, Any]], cols: Sequence[str], out_dir: Path) -> list[Path]:
    """``results.csv`` (and ``results.parquet`` if pyarrow imports); the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / "results.csv"
    tmp = out_dir / ".results.csv.tmp"
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(cols))
        w.writeheader()
        for r in rows:
            w.writerow({c: _cell(r.get(c)) for c in cols})
    tmp.replace(csv_path)
    written = [csv_path]
    try:
        import pyarrow as pa  # optional
        import pyarrow.parquet as pq
    except ImportError:
        return written
    try:
        table = pa.table({c: [_parquet_cell(r.get(c)) for r in rows] for c in cols})
    except (pa.ArrowInvalid, pa.ArrowTypeError):  # a column of mixed types (an override axis): CSV only
        return written
    pq.write_table(table, out_dir / "results.parquet")
    written.append(out_dir / "results.parquet")
    return written


# ---------------------------------------------------------------------------------------------- heat maps
def heatmap_cells(rows: Sequence[Mapping[str, Any]], a: str, b: str, levels_a: Sequence[Any],
                  levels_b: Sequence[Any]) -> HeatmapCells:
    """Category counts of ``rows`` per (level of ``a``, level of ``b``)."""
    ia = {_key(v): i for i, v in enumerate(levels_a)}
    ib = {_key(v): j for j, v in enumerate(levels_b)}
    counts = np.zeros((len(levels_a), len(levels_b), len(CATEGORIES)), dtype=np.int64)
    for r in rows:
        i, j = ia.get(_key(r.get(a))), ib.get(_key(r.get(b)))
        if i is not None and j is not None:
            counts[i, j, CATEGORIES.index(category(r))] += 1
    return HeatmapCells(a, b, tuple(levels_a), tuple(levels_b), counts)


def heatmap_filename(a: str, b: str) -> str:
    return f"heatmap_{a.replace('.', '-')}__{b.replace('.', '-')}.png"


def plot_heatmap(cells: HeatmapCells, path: Path, title: str = "") -> Path:
    """PNG of the held fraction per cell (red 0 → green 1, grey: no case), each cell annotated
    ``held/refused/lost`` (and ``+Ne`` errors)."""
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    frac = cells.held_fraction()
    la, lb = len(cells.levels_a), len(cells.levels_b)
    fig = Figure(figsize=(1.1 * lb + 2.6, 0.6 * la + 1.8))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    cmap = colormaps["RdYlGn"].with_extremes(bad="#d9d9d9")  # grey: a cell without a case
    im = ax.imshow(np.ma.masked_invalid(frac), cmap=cmap, vmin=0.0, vmax=1.0, aspect="auto", origin="lower")
    for i in range(la):
        for j in range(lb):
            h, r, lo, e = (int(x) for x in cells.counts[i, j])
            if h + r + lo + e == 0:
                continue
            text = f"{h}/{r}/{lo}" + (f"\n+{e}e" if e else "")
            ax.text(j, i, text, ha="center", va="center", fontsize=8)
    ax.set_xticks(range(lb), [_label(v) for v in cells.levels_b])
    ax.set_yticks(range(la), [_label(v) for v in cells.levels_a])
    ax.set_xlabel(cells.axis_b)
    ax.set_ylabel(cells.axis_a)
    ax.set_title((title + "\n" if title else "") + "fraction held; cells: held/refused/lost", fontsize=9)
    fig.colorbar(im, ax=ax, label="held / (held + refused + lost)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


# ---------------------------------------------------------------------------------------------- report
def report_markdown(rows: Sequence[Mapping[str, Any]], meta: ReportMeta, class_axes: Sequence[str] = ()) -> str:
    """``report.md``: the overall table, outcomes, check verdicts, per-class table, heat maps, how it ran."""
    cats = Counter(category(r) for r in rows)
    accepted = [r for r in rows if r.get("check") == "accepted"]
    flown = [r for r in rows if category(r) in ("held", "lost")]
    held_acc = sum(1 for r in accepted if category(r) == "held")
    diverged = sum(1 for r in rows if r.get("diverged_at_s") is not None)
    lines = [
        f"# Envelope sweep `{meta.grid_name}`",
        "",
        f"Grid `{meta.grid_path}` on base `{meta.base_path}`; design: {meta.design}; "
        + (f"each case flown at most {meta.duration_cap_s:g} s." if meta.duration_cap_s else "full durations."),
        "",
        "| cases | check accepted | of accepted: held (0 slips, 0 contact losses) | refused | flown | "
        "of flown: held | errors | diverged (numerical) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
        f"| {len(rows)} | {len(accepted)} | {_frac(held_acc, len(accepted))} | {cats['refused']} | {len(flown)} | "
        f"{_frac(cats['held'], len(flown))} | {cats['error']} | {diverged} |",
        "",
        "**Outcomes**: " + _counts(Counter(str(r.get("outcome")) for r in rows)),
        "",
        "**Check verdicts**: " + _counts(Counter(str(r.get("check")) for r in rows)),
        "",
    ]
    ratios = [r["kf_lpf_ratio_max"] for r in flown if _finite(r.get("kf_lpf_ratio_max"))]
    if ratios:
        lines += [f"**KF/LPF RMS force-error ratio** (worst vehicle per case, flown cases): median "
                  f"{float(np.median(ratios)):.2f}, max {max(ratios):.2f}.", ""]
    cls = [a for a in class_axes if rows and a in rows[0]]
    if cls:
        lines += _class_table(rows, cls)
    errors = [r for r in rows if category(r) == "error"]
    if errors:
        lines += ["## Errors", "", "| case | stage | message |", "|---|---|---|"]
        lines += [f"| {r['case_id']} | {r.get('error_stage', '')} | {_md(str(r.get('error', '')))} |"
                  for r in errors[:50]]
        if len(errors) > 50:
            lines.append(f"| … | | {len(errors) - 50} more in results.csv |")
        lines.append("")
    if meta.heatmaps:
        lines += ["## Heat maps", "", "Colour: fraction held of held + refused + lost; cells: held/refused/lost.", ""]
        lines += [f"![{h}]({h})" for h in meta.heatmaps]
        lines.append("")
    lines += [
        "## How it ran",
        "",
        f"{meta.executor}, {meta.workers} worker(s); this invocation: {meta.cases_run} case(s) run, "
        f"{meta.cases_skipped} already finished (skipped), wall time {meta.wall_s:.1f} s; sum of the cases' own "
        f"wall times {sum(float(r.get('wall_s') or 0.0) for r in rows):.1f} s.",
        "",
        "held = outcome `completed` with 0 slips and 0 contact losses; lost = any other flown case.",
        "",
    ]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- helpers
def _class_table(rows: Sequence[Mapping[str, Any]], cls: Sequence[str]) -> list[str]:
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault(" / ".join(_label(r.get(a)) for a in cls), []).append(r)
    out = [f"## Per class ({' × '.join(cls)})", "",
           "| class | cases | accepted | held of accepted | held of flown | max KF/LPF | min friction margin (N) |",
           "|---|---:|---:|---:|---:|---:|---:|"]
    for name in sorted(groups):
        g = groups[name]
        acc = [r for r in g if r.get("check") == "accepted"]
        flown = [r for r in g if category(r) in ("held", "lost")]
        ratios = [r["kf_lpf_ratio_max"] for r in flown if _finite(r.get("kf_lpf_ratio_max"))]
        margins = [r["min_friction_margin"] for r in flown if _finite(r.get("min_friction_margin"))]
        worst = f"{max(ratios):.2f}" if ratios else "–"
        margin = f"{min(margins):.3f}" if margins else "–"
        held_acc = _frac(sum(category(r) == "held" for r in acc), len(acc))
        held_flown = _frac(sum(category(r) == "held" for r in flown), len(flown))
        out.append(f"| {name} | {len(g)} | {len(acc)} | {held_acc} | {held_flown} | {worst} | {margin} |")
    out.append("")
    return out


def _kf_lpf_ratio(s: Mapping[str, Any]) -> float | None:
    est, lpf = s.get("estimator_err_rms_n") or [], s.get("lpf_baseline_err_rms_n") or []
    ratios = [float(e) / float(lo) for e, lo in zip(est, lpf, strict=False) if _finite(e) and _finite(lo) and lo > 0]
    return max(ratios) if ratios else None


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _frac(k: int, n: int) -> str:
    return f"{k} ({100.0 * k / n:.1f} %)" if n else "–"


def _counts(c: Counter[str]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(c.items(), key=lambda kv: (-kv[1], kv[0]))) or "–"


def _md(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ")


def _key(x: Any) -> str:
    return json.dumps(x, sort_keys=True)


def _label(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list | tuple):
        return "×".join(_label(x) for x in v)
    return str(v)


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, list | tuple | dict):
        return json.dumps(v)
    return v


def _parquet_cell(v: Any) -> Any:
    return json.dumps(v) if isinstance(v, list | tuple | dict) else v
