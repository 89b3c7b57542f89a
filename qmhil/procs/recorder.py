"""``qmhil record``: every message on ``qmhil/<team>/**`` into one MCAP file (DESIGN §5).

Each bus message is validated with its schema (:data:`qmhil.bus.messages.MESSAGE_TYPES`) and written,
with all its fields, on the MCAP topic ``/<its key expression>`` (e.g. ``/qmhil/transport/vehicle/0/status``)
whose channel carries the message type's JSON Schema (``qmhil.bus.<Type>``); log time and publish time
are its ``t_ns`` (the shared clock). The schemas of every kind are also stored as MCAP metadata
``qmhil.bus.schemas``, beside the run metadata of :func:`qmhil.recording.recording_metadata`. Messages
that fail validation are kept on ``/qmhil/<team>/_invalid`` (key, error, the first bytes of the
payload); liveliness changes on ``/qmhil/<team>/_alive``.

Stops on SIGINT/SIGTERM: drains what has arrived, then finishes the file (summary and footer).
"""

from __future__ import annotations

import functools
import json
import platform
import queue
import time
from pathlib import Path

from qmhil import __version__
from qmhil.bus.keys import TeamKeys
from qmhil.bus.messages import MESSAGE_TYPES, BusMessage, MessageError, decode, schema, to_builtins
from qmhil.bus.session import Bus
from qmhil.config import Scenario, scenario_to_dict
from qmhil.procs.common import bus_config, emit_stats, log, stop_on_signals
from qmhil.recording import McapRecorder, TopicSpec
from qmhil.recording import recording_metadata as run_metadata

__all__ = ["main", "recording_metadata"]

_ALIVE = "@alive"


def recording_metadata(sc: Scenario) -> dict[str, dict[str, str]]:
    base = run_metadata(sc, autopilot_source="scenario.autopilot (set on each mock at start; not read back)")
    base["clock"]["log_time"] = "the message's t_ns: the plant's simulator clock, ns since the plant started"
    base["recording"]["topics"] = "/<Zenoh key>: qmhil.bus.messages (schema per kind in qmhil.bus.schemas)"
    return base | {
        "scenario": {"toml_as_loaded": json.dumps(scenario_to_dict(sc))},
        "qmhil": {"version": __version__, "runner": "sitl", "team": sc.team.name},
        "host": {"hostname": platform.node(), "python": platform.python_version(),
                 "clock": "simulator clock of the plant, ns since the plant started"},
        "qmhil.bus.schemas": {kind: json.dumps(schema(cls)) for kind, cls in MESSAGE_TYPES.items()},
    }  # fmt: skip


def main(scenario: Scenario, out: str | Path, *, endpoint: str | None = None) -> int:
    sc = scenario
    path = Path(out)
    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    counts: dict[str, int] = {"messages": 0, "invalid": 0, "alive_events": 0}
    last_t = 0
    registered: set[str] = set()
    with stop_on_signals() as stop, McapRecorder(path, recording_metadata(sc)) as rec:
        with Bus(bus_config(sc, endpoint=endpoint)) as bus:
            keys = bus.keys
            bus.subscribe_raw(keys.all(), lambda key, data: inbox.put((key, data)))
            bus.watch_liveliness(on_change=lambda key, alive: inbox.put((_ALIVE, json.dumps(
                {"key": key, "alive": alive, "wall_ns": time.time_ns()}).encode())))
            bus.token("recorder")
            log("recorder", f"recording {keys.all()} to {path}")
            while not stop.is_set():
                last_t = _drain(inbox, rec, keys, counts, last_t, 0.1, registered)
        last_t = _drain(inbox, rec, keys, counts, last_t, 0.0, registered)  # what arrived before the close
    emit_stats("recorder", 0, {"path": str(path), **counts})
    return 0


def _drain(inbox: queue.SimpleQueue[tuple[str, bytes]], rec: McapRecorder, keys: TeamKeys, counts: dict[str, int],
           last_t: int, timeout_s: float, registered: set[str]) -> int:
    try:
        item = inbox.get(timeout=timeout_s) if timeout_s > 0 else inbox.get_nowait()
    except queue.Empty:
        return last_t
    while True:
        key, data = item
        if key == _ALIVE:
            counts["alive_events"] += 1
            rec.write(f"{keys.prefix}/_alive", last_t, json.loads(data))
        else:
            last_t = _write(key, data, rec, keys, counts, last_t, registered)
        try:
            item = inbox.get_nowait()
        except queue.Empty:
            return last_t


@functools.lru_cache(maxsize=4096)
def _type_of(keys: TeamKeys, key: str) -> type[BusMessage] | None:
    info = keys.parse(key)
    return MESSAGE_TYPES.get(info.kind) if info is not None else None


def _write(key: str, data: bytes, rec: McapRecorder, keys: TeamKeys, counts: dict[str, int], last_t: int,
           registered: set[str]) -> int:
    cls = _type_of(keys, key)
    try:
        if cls is None:
            raise MessageError(f"no schema for key {key}")
        fields = to_builtins(decode(data, cls))
    except MessageError as e:
        counts["invalid"] += 1
        rec.write(f"{keys.prefix}/_invalid", last_t, {"key": key, "error": str(e)[:500],
                                                      "payload": data[:500].decode("utf-8", "replace")})
        return last_t
    if key not in registered:
        rec.register(key, TopicSpec(f"qmhil.bus.{cls.__name__}", schema(cls), stamp=False,
                                    metadata={"key": key, "schema_version": str(fields["v"])}))
        registered.add(key)
    t_ns = int(fields["t_ns"])
    rec.write(key, t_ns, fields)
    counts["messages"] += 1
    return max(last_t, t_ns)
