"""MCAP writer for a run: one JSON channel per topic, each with a JSON Schema inferred from its first
message, chunked and zstd-compressed. Log time is the writer's receive time (in ``qmhil run``: the
simulated time); publish time is the message's own ``t_ns``.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

__all__ = ["McapRecorder", "json_schema_of"]


def json_schema_of(value: Any) -> dict[str, Any]:
    """A JSON Schema describing ``value``'s shape (objects, arrays, numbers, strings, booleans)."""
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int):
        return {"type": "integer"}
    if isinstance(value, float):
        return {"type": "number"}
    if isinstance(value, str):
        return {"type": "string"}
    if value is None:
        return {"type": "null"}
    if isinstance(value, list | tuple):
        items = json_schema_of(value[0]) if value else {}
        return {"type": "array", "items": items}
    if isinstance(value, dict):
        return {"type": "object", "properties": {k: json_schema_of(v) for k, v in value.items()}}
    raise TypeError(f"cannot describe {type(value).__name__} in JSON Schema")


class McapRecorder:
    """``with McapRecorder(path, metadata) as rec: rec.write(topic, t_ns, fields)``."""

    def __init__(self, path: str | Path, metadata: dict[str, dict[str, str]] | None = None,
                 chunk_size: int = 256 * 1024) -> None:
        self.path = Path(path)
        self._metadata = metadata or {}
        self._chunk_size = chunk_size
        self._f: BinaryIO | None = None
        self._w: Writer | None = None
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}

    def __enter__(self) -> McapRecorder:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")  # noqa: SIM115 - closed in __exit__
        self._w = Writer(self._f, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="qmhil")
        for name, data in self._metadata.items():
            self._w.add_metadata(name, data)
        return self

    def write(self, topic: str, t_ns: int, fields: dict[str, Any], log_time_ns: int | None = None) -> None:
        assert self._w is not None, "use McapRecorder in a with block"
        cid = self._channels.get(topic)
        if cid is None:
            schema = json_schema_of({"t_ns": t_ns, **fields})
            sid = self._w.register_schema(name=f"qmhil.{topic.replace('/', '.')}", encoding=SchemaEncoding.JSONSchema,
                                          data=json.dumps(schema).encode())
            cid = self._w.register_channel(topic=f"/{topic}", message_encoding=MessageEncoding.JSON, schema_id=sid)
            self._channels[topic] = cid
            self._seq[topic] = 0
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        data = json.dumps({"t_ns": t_ns, **fields}, separators=(",", ":")).encode()
        self._w.add_message(cid, log_time=t_ns if log_time_ns is None else log_time_ns, publish_time=t_ns,
                            sequence=seq, data=data)

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        if self._w is not None:
            self._w.finish()
        if self._f is not None:
            self._f.close()
