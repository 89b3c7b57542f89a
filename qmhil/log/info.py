"""``qmhil log info FILE``: what a recording holds, read by streaming (no summary section needed).

Duration; per channel its schema, message count, rate and gaps (a period longer than 5× the channel's median
period, counted over distinct log times so that several messages per tick — ``/tf`` — do not count as
zero periods); the metadata records; and whether the file was closed cleanly (footer present) or, for a
killed writer, how much of it is readable.
"""

from __future__ import annotations

import json
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qmhil.recording.reader import Recording

__all__ = ["GAP_FACTOR", "ChannelInfo", "info", "info_main"]

GAP_FACTOR = 5.0


@dataclass
class ChannelInfo:
    topic: str
    schema: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    rate_hz: float | None = None
    median_period_s: float | None = None
    gaps: list[tuple[float, float]] = field(default_factory=list)  # (start s, length s)


def info(path: str | Path) -> dict[str, Any]:
    """Everything ``qmhil log info`` prints, as plain data."""
    rec = Recording(path)
    chans: dict[str, ChannelInfo] = {}
    times: dict[str, array[int]] = {}
    for m in rec.messages():
        ci = chans.get(m.topic)
        if ci is None:
            ci = chans[m.topic] = ChannelInfo(m.topic, m.schema_name)
            times[m.topic] = array("q")
        ci.count += 1
        t = m.log_time_ns
        ts = times[m.topic]
        if not ts or ts[-1] != t:
            ts.append(t)
        ci.first_ns = t if ci.first_ns is None else min(ci.first_ns, t)
        ci.last_ns = t if ci.last_ns is None else max(ci.last_ns, t)
    for topic, ci in chans.items():
        _periods(ci, np.frombuffer(times[topic], dtype=np.int64) if len(times[topic]) else np.zeros(0, np.int64))
    times.clear()
    s = rec.scan
    firsts = [c.first_ns for c in chans.values() if c.first_ns is not None]
    lasts = [c.last_ns for c in chans.values() if c.last_ns is not None]
    start, end = (min(firsts), max(lasts)) if firsts else (None, None)
    return {
        "file": str(path),
        "size_bytes": Path(path).stat().st_size,
        "library": s.header.library if s.header else "",
        "closed_cleanly": s.closed_cleanly,
        "problem": s.problem,
        "readable_bytes": s.complete_bytes,
        "trailing_bytes": s.trailing_bytes,
        "chunks": s.chunks,
        "messages": sum(c.count for c in chans.values()),
        "start_ns": start,
        "end_ns": end,
        "duration_s": (end - start) * 1e-9 if start is not None and end is not None else 0.0,
        "channels": [c.__dict__ for c in sorted(chans.values(), key=lambda c: c.topic)],
        "metadata": s.metadata,
    }


def info_main(path: str, as_json: bool = False) -> int:
    """Print :func:`info` as rich tables (or JSON). Raises :class:`~qmhil.recording.NotMcapError`."""
    d = info(path)
    if as_json:
        print(json.dumps(d, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    con = Console()
    state = "[green]closed cleanly[/]" if d["closed_cleanly"] else (
        f"[red]not closed cleanly[/] ({d['problem'] or 'no footer'}; {d['readable_bytes']} bytes readable, "
        f"{d['trailing_bytes']} trailing bytes ignored)")
    con.print(f"[bold]{d['file']}[/]", soft_wrap=True)
    con.print(state, soft_wrap=True)
    con.print(f"{d['size_bytes'] / 1e6:.2f} MB, {d['chunks']} chunks, duration {d['duration_s']:.3f} s, "
              f"{d['messages']} messages, library {d['library']!r}", soft_wrap=True)
    t = Table(title="channels")
    for col in ("topic", "schema", "count", "rate Hz", "gaps", "largest gap"):
        t.add_column(col, justify="left" if col in ("topic", "schema") else "right")
    for c in d["channels"]:
        gaps = c["gaps"]
        big = max(gaps, key=lambda g: g[1]) if gaps else None
        t.add_row(c["topic"], c["schema"], str(c["count"]), "" if c["rate_hz"] is None else f"{c['rate_hz']:.1f}",
                  str(len(gaps)), "" if big is None else f"{big[1]:.3f} s at {big[0]:.3f} s")
    con.print(t)
    for name, kv in d["metadata"].items():
        keys = ", ".join(f"{k}={v if len(v) <= 40 else v[:37] + '...'}" for k, v in kv.items())
        con.print(f"metadata [bold]{name}[/]: {keys}", soft_wrap=True)
    return 0


def _periods(ci: ChannelInfo, t: np.ndarray) -> None:
    if len(t) < 2:
        return
    dt = np.diff(t)
    span = (t[-1] - t[0]) * 1e-9
    ci.rate_hz = (ci.count - 1) / span if span > 0 else None
    med = float(np.median(dt))
    ci.median_period_s = med * 1e-9
    if med > 0:
        idx = np.nonzero(dt > GAP_FACTOR * med)[0]
        ci.gaps = [(float(t[k]) * 1e-9, float(dt[k]) * 1e-9) for k in idx]
