"""``qmhil log summary FILE [--json]``: the run's metrics recomputed from the recording alone.

The messages the metrics need are streamed through the same
:class:`~qmhil.runner.metrics.MetricsAccumulator` the runner used, in file (= emission) order, so the result
has the keys of ``summary.json`` and, for a complete recording, its values. ``scenario`` and ``seed`` come
from the ``scenario`` metadata record. The real-time factor comes from ``/run/end`` (the run's wall time);
a recording cut short by a kill has none, so it is ``None`` and the duration is that of the last plant tick.

A SITL recording (metadata ``qmhil.runner = "sitl"``, written by ``qmhil record``) goes through the same
:func:`qmhil.sitl.summary.summarize` that ``qmhil sitl`` used for its ``summary.json``, with the run's
requested duration from the metadata, so the result is that file without its ``sitl`` section (process exit
codes and exit-time stats, which only the orchestrator saw): the run metrics, per-process loop rates and late
ticks, supervisor → agent and telemetry → setpoint latency, failsafe and mode events.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from qmhil.recording.reader import Recording
from qmhil.runner.metrics import MetricsAccumulator

__all__ = ["recompute", "summary_main", "scenario_of"]

_TOPICS = ("/truth/tick", "/truth/object", "/truth/contacts", "/object/reference", "/supervisor/allocation",
           "/run/end")


def scenario_of(metadata: dict[str, dict[str, str]]) -> dict[str, Any]:
    """The scenario as loaded (plain data) from a recording's metadata, or ``{}``."""
    raw = metadata.get("scenario", {}).get("toml_as_loaded")
    try:
        return json.loads(raw) if raw else {}
    except json.JSONDecodeError:
        return {}


def recompute(path: str | Path) -> dict[str, Any]:
    """``summary.json``'s content from the recording at ``path`` (streamed; bounded memory)."""
    rec = Recording(path)
    meta = rec.metadata()
    if meta.get("qmhil", {}).get("runner") == "sitl":
        return _recompute_sitl(path, meta)
    metrics = MetricsAccumulator()
    sized = False
    for m in rec.messages():
        topic = m.topic
        if not (topic in _TOPICS or (topic.startswith("/vehicle/") and topic.endswith("/status"))):
            continue
        if not sized:  # the metadata records precede the messages
            metrics.ensure_vehicles(len(scenario_of(rec.scan.metadata).get("vehicles", ())))
            sized = True
        metrics.on_message(topic, m.publish_time_ns, m.decoded())
    sc = scenario_of(rec.scan.metadata)
    return {"scenario": sc.get("name"), "seed": sc.get("random_seed"), **metrics.summary()}


def _recompute_sitl(path: str | Path, meta: dict[str, dict[str, str]]) -> dict[str, Any]:
    from qmhil.sitl.summary import read_recording, summarize

    sc = scenario_of(meta)
    raw = meta.get("qmhil", {}).get("requested_duration_s")
    duration = float(raw) if raw else None
    metrics = summarize(read_recording(path), len(sc.get("vehicles", ())), duration)
    return {"scenario": sc.get("name"), "seed": sc.get("random_seed"), **metrics}


def summary_main(path: str, as_json: bool = False) -> int:
    """Print :func:`recompute` as JSON or as a rich table."""
    s = recompute(path)
    if as_json:
        print(json.dumps(s, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{s.get('scenario')} (seed {s.get('seed')}) — recomputed from {path}")
    t.add_column("metric")
    t.add_column("value", justify="right")
    for k, v in s.items():
        if k in ("scenario", "seed"):
            continue
        t.add_row(k, _fmt(v))
    Console().print(t)
    return 0


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k}={_fmt(x)}" for k, x in v.items())
    return str(v)
