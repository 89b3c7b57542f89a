"""MCAP writer for a run, usable from any process (the in-process runner, a SITL recorder).

One JSON channel per topic, each with an explicit JSON Schema: from a :class:`TopicSpec` registered with
:meth:`McapRecorder.register`, from the ``schemas`` lookup (by default the project's topic registry,
:func:`qmhil.recording.topics.schema_for`), or, for an unknown topic, inferred from its first message with
every number nullable. Chunked, zstd-compressed; the current chunk is finished and the file flushed whenever
``flush_period_ns`` of log time (default 1 s) has passed since the last flush, so a killed process leaves a
file readable up to its last flush. Non-finite floats are written as ``null`` (JSON has no NaN).

Log time is the writer's receive time (in ``qmhil run``: the simulated time, ns from the start of the run);
publish time is the message's own ``t_ns``. Unless its spec says otherwise, a message gets ``t_ns`` as its
first field.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import msgspec
import numpy as np
from mcap.records import MessageIndex
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

__all__ = ["McapRecorder", "TopicSpec", "SchemaLookup", "json_schema_of", "sanitize", "encode"]

FLUSH_PERIOD_NS = 1_000_000_000


@dataclass(frozen=True)
class TopicSpec:
    """How a topic is recorded: its schema's name and JSON Schema, and whether ``t_ns`` is prepended."""

    schema_name: str
    schema: dict[str, Any]
    stamp: bool = True  # prepend "t_ns" (publish time) to each payload; False for Foxglove's own schemas
    metadata: Mapping[str, str] = field(default_factory=dict)


SchemaLookup = Callable[[str], TopicSpec | None]


def json_schema_of(value: Any) -> dict[str, Any]:
    """A JSON Schema describing ``value``'s shape; numbers (and ``None``) are nullable numbers."""
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int):
        return {"type": "integer"}
    if isinstance(value, float) or value is None:
        return {"type": ["number", "null"]}
    if isinstance(value, str):
        return {"type": "string"}
    if isinstance(value, list | tuple):
        items = json_schema_of(value[0]) if value else {}
        return {"type": "array", "items": items}
    if isinstance(value, dict):
        return {"type": "object", "properties": {k: json_schema_of(v) for k, v in value.items()}}
    raise TypeError(f"cannot describe {type(value).__name__} in JSON Schema")


def sanitize(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None`` and numpy values made plain."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: sanitize(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [sanitize(v) for v in value]
    if isinstance(value, np.ndarray):
        return sanitize(value.tolist())
    if isinstance(value, np.generic):
        return sanitize(value.item())
    return value


def encode(payload: Mapping[str, Any]) -> bytes:
    """Compact JSON; non-finite floats become ``null``.

    msgspec's encoder (several times faster than ``json.dumps`` on the runner's per-tick payloads): the
    same values, written in the shortest round-trip form (``1e-05`` is ``0.00001``), NaN and ±inf as ``null``.
    """
    return _ENCODER.encode(payload)


class McapRecorder:
    """``with McapRecorder(path, metadata) as rec: rec.write(topic, t_ns, fields)``.

    ``metadata`` maps record names to string key/value maps (MCAP metadata records); ``schemas`` maps a
    topic (without the leading ``/``) to its :class:`TopicSpec` or ``None`` (then the schema is inferred).
    """

    def __init__(self, path: str | Path, metadata: Mapping[str, Mapping[str, Any]] | None = None, *,
                 schemas: SchemaLookup | None = None, chunk_size: int = 1024 * 1024,
                 flush_period_ns: int = FLUSH_PERIOD_NS, compression: str = "zstd") -> None:
        self.path = Path(path)
        self._metadata = dict(metadata or {})
        if schemas is None:
            from qmhil.recording.topics import schema_for

            schemas = schema_for
        self._lookup = schemas
        self._chunk_size = chunk_size
        self._flush_period_ns = flush_period_ns
        self._compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                             "none": CompressionType.NONE}[compression]
        self._f: BinaryIO | None = None
        self._w: Writer | None = None
        self._add_message: Callable[[int, int, bytes, int, int], None] = _not_open
        """The open writer's ``add_message(channel_id, log_time, data, publish_time, sequence)``."""
        self._specs: dict[str, TopicSpec] = {}
        self._channels: dict[str, _Channel] = {}
        self._schema_ids: dict[tuple[str, str], int] = {}
        self._next_flush_ns: int | None = None
        """Log time from which the next message finishes the chunk and flushes (``None``: no message yet)."""
        self.messages_written = 0

    # ------------------------------------------------------------------------------------- lifecycle
    def open(self) -> McapRecorder:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._f, chunk_size=self._chunk_size, compression=self._compression)
        self._w.start(profile="", library="qmhil")
        for name, data in self._metadata.items():
            self._w.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._w.flush()  # header and metadata reach the file before the first message
        self._add_message = _lean_add_message(self._w) or self._w.add_message
        return self

    def close(self) -> None:
        """Write the summary and footer (the file is then "closed cleanly") and close it."""
        if self._w is not None:
            self._add_message = _not_open
            self._w.finish()
            self._w = None
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> McapRecorder:
        return self.open()

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # ------------------------------------------------------------------------------------- writing
    def register(self, topic: str, spec: TopicSpec) -> None:
        """Fix ``topic``'s schema before its first message (overrides the lookup)."""
        if topic in self._channels:
            raise ValueError(f"topic {topic!r} already has a channel")
        self._specs[topic] = spec

    def write(self, topic: str, t_ns: int, fields: Mapping[str, Any], log_time_ns: int | None = None) -> None:
        """Record one message on ``/topic``; ``t_ns`` is its publish time, ``log_time_ns`` its receive time."""
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channel(topic, t_ns, fields)
        seq = ch.seq
        ch.seq = seq + 1
        data = _ENCODER.encode({"t_ns": t_ns, **fields} if ch.stamp else fields)
        self._add(ch.id, t_ns if log_time_ns is None else log_time_ns, t_ns, seq, data)

    def write_raw(self, topic: str, data: bytes, publish_time_ns: int, log_time_ns: int) -> None:
        """Record an already-encoded JSON payload unchanged on ``/topic`` (registered with ``stamp=False``)."""
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channel(topic, publish_time_ns, {})
        seq = ch.seq
        ch.seq = seq + 1
        self._add(ch.id, log_time_ns, publish_time_ns, seq, data)

    def _add(self, cid: int, log_ns: int, publish_ns: int, seq: int, data: bytes) -> None:
        """Add one message; the first one starts the flush period, a later one a period after the last flush
        finishes the chunk and flushes the file."""
        self._add_message(cid, log_ns, data, publish_ns, seq)
        self.messages_written += 1
        nxt = self._next_flush_ns
        if nxt is None or log_ns >= nxt:
            if nxt is not None:
                assert self._w is not None
                self._w.flush()
            self._next_flush_ns = log_ns + self._flush_period_ns

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """A metadata record now (MCAP allows them anywhere before the summary section)."""
        assert self._w is not None, "use McapRecorder in a with block (or call open())"
        self._w.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def flush(self) -> None:
        """Finish the current chunk and flush the file now."""
        if self._w is not None:
            self._w.flush()

    def _channel(self, topic: str, t_ns: int, fields: Mapping[str, Any]) -> _Channel:
        w = self._w
        assert w is not None, "use McapRecorder in a with block (or call open())"
        spec = self._specs.get(topic) or self._lookup(topic)
        if spec is None:
            spec = TopicSpec(f"qmhil.{topic.strip('/').replace('/', '.')}",
                             json_schema_of(sanitize({"t_ns": t_ns, **fields})) | {"title": topic})
        key = (spec.schema_name, json.dumps(spec.schema, sort_keys=True))
        sid = self._schema_ids.get(key)
        if sid is None:
            sid = w.register_schema(name=spec.schema_name, encoding=SchemaEncoding.JSONSchema,
                                    data=json.dumps(spec.schema, separators=(",", ":")).encode())
            self._schema_ids[key] = sid
        cid = w.register_channel(topic=f"/{topic.lstrip('/')}", message_encoding=MessageEncoding.JSON,
                                 schema_id=sid, metadata=dict(spec.metadata))
        ch = self._channels[topic] = _Channel(cid, spec.stamp)
        return ch


class _Channel:
    """A recorded topic's MCAP channel id, whether its payloads get ``t_ns``, and its next sequence number."""

    __slots__ = ("id", "stamp", "seq")

    def __init__(self, cid: int, stamp: bool) -> None:
        self.id = cid
        self.stamp = stamp
        self.seq = 0


_MESSAGE_RECORD = struct.Struct("<BQHIQQ")
"""An MCAP Message record's opcode, length and fixed fields (channel id, sequence, log and publish time)."""
_MESSAGE_OPCODE = 0x05
_MESSAGE_FIXED = 2 + 4 + 8 + 8


def _lean_add_message(w: Writer) -> Callable[[int, int, bytes, int, int], None] | None:
    """``w.add_message`` for a chunked writer, with the same effect on the file, in one buffer write.

    mcap's own ``add_message`` builds a ``Message`` record object and writes it field by field (seven writes and
    two seeks into the chunk's buffer) besides the statistics' and chunk index's bookkeeping: 5.1–6.9 µs per
    message against 1.5–1.8 µs for this (zstd chunks of 1 MiB, 140-byte payloads, compression included), and a
    SITL recorder writes ≈ 10,000 messages per simulated second of transport6. This does the same bookkeeping on
    the writer's statistics and current chunk and appends the record as one packed header plus the payload. It
    reaches into the writer's private state (mcap 1.x), so it checks that state's shape first and returns
    ``None`` (use ``w.add_message``) when it is not what it expects; tests compare the files byte for byte.
    """
    stats = getattr(w, "_Writer__statistics", None)
    chunk = getattr(w, "_Writer__chunk_builder", None)
    chunk_size = getattr(w, "_Writer__chunk_size", None)
    finalize = getattr(w, "_Writer__finalize_chunk", None)
    buf = getattr(getattr(chunk, "record_writer", None), "_buffer", None)
    if (stats is None or chunk is None or not isinstance(chunk_size, int) or finalize is None
            or not hasattr(buf, "tell") or not hasattr(chunk, "message_indices")
            or not hasattr(stats, "channel_message_counts")):
        return None
    pack = _MESSAGE_RECORD.pack
    counts = stats.channel_message_counts
    indices = chunk.message_indices

    def add_message(channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        counts[channel_id] += 1
        stats.message_count += 1
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        out = chunk.record_writer._buffer  # replaced by a fresh buffer whenever a chunk is finished
        index = indices.get(channel_id)
        if index is None:
            index = indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, out.tell()))
        chunk.num_messages += 1
        out.write(pack(_MESSAGE_OPCODE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time, publish_time))
        out.write(data)
        if out.tell() > chunk_size:
            finalize()

    return add_message


def _not_open(channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
    raise AssertionError("use McapRecorder in a with block (or call open())")


def _plain(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


_ENCODER = msgspec.json.Encoder(enc_hook=_plain)
