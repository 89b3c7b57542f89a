"""``qmhil log export FILE --topic T [--csv OUT]``: one channel as CSV, streamed.

Each message's JSON is flattened: nested objects join their keys with ``.`` (``translation.x``), lists index
with ``_`` (``f_e_W_0_2`` is vehicle 0, z). The columns are ``log_time_ns`` then the flattened fields of the
channel's first message; a later message's extra fields are dropped and missing ones left empty. ``null``
(a non-finite value) is an empty cell, booleans are ``true``/``false``, floats keep their shortest
round-trip form.
"""

from __future__ import annotations

import csv
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

from qmhil.log import LogError
from qmhil.recording.reader import Recording

__all__ = ["flatten", "export_csv", "export_main"]


def flatten(value: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(column, scalar)`` pairs of a JSON value."""
    if isinstance(value, dict):
        for k, v in value.items():
            yield from flatten(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from flatten(v, f"{prefix}_{i}" if prefix else f"col_{i}")
    else:
        yield prefix or "value", value


def export_csv(path: str | Path, topic: str, out: TextIO) -> int:
    """Write ``topic``'s messages as CSV to ``out``; returns the number of rows."""
    rec = Recording(path)
    want = "/" + topic.lstrip("/")
    writer: Any = None
    columns: list[str] = []
    rows = 0
    for m in rec.messages([want]):
        flat = dict(flatten(m.decoded()))
        if writer is None:
            columns = list(flat)
            writer = csv.writer(out, lineterminator="\n")
            writer.writerow(["log_time_ns", *columns])
        writer.writerow([m.log_time_ns, *(_cell(flat.get(c)) for c in columns)])
        rows += 1
    if writer is None:
        topics = sorted(ch.topic for ch in rec.scan.channels.values())
        raise LogError(f"no messages on {want} (channels: {', '.join(topics) or 'none'})")
    return rows


def export_main(path: str, topic: str, csv_out: str | None = None) -> int:
    if csv_out is None:
        export_csv(path, topic, sys.stdout)
        return 0
    out = Path(csv_out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="", encoding="utf-8") as f:
        n = export_csv(path, topic, f)
    print(f"{out}: {n} rows", file=sys.stderr)
    return 0


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)
