"""Streaming reader for run recordings, tolerant of files whose writer was killed.

:class:`Recording` walks the file record by record in file order (for a recording written by one process,
the order the messages were written), holding at most one decompressed chunk in memory. It never needs the
summary section: a file that ends early (no footer) yields every message of its complete chunks and then
reports, in :attr:`Recording.scan`, that it was not closed cleanly and how many trailing bytes it ignored.
A file that is not MCAP at all, or whose header is cut short, raises :class:`NotMcapError`.
"""

from __future__ import annotations

import io
import json
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import msgspec
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import breakup_chunk

__all__ = ["NotMcapError", "Recording", "RecordedMessage", "ScanResult", "MAGIC"]

MAGIC = b"\x89MCAP0\r\n"
_decode = msgspec.json.Decoder().decode


class NotMcapError(Exception):
    """The file is not an MCAP file (bad magic, or a header that is cut short or malformed)."""


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes

    def decoded(self) -> Any:
        """The JSON payload (``null`` for a non-finite float)."""
        try:
            return _decode(self.data)
        except msgspec.DecodeError:  # e.g. a NaN literal from another writer: the lenient stdlib parser
            return json.loads(self.data)


@dataclass
class ScanResult:
    """What a pass over the file found besides messages (complete once the pass has ended)."""

    header: Header | None = None
    closed_cleanly: bool = False  # a footer and the closing magic were read
    data_end: bool = False  # the data section was ended (the writer's finish() ran)
    chunks: int = 0
    complete_bytes: int = 0  # file offset just after the last complete record
    trailing_bytes: int = 0  # bytes after it that did not form a complete record
    problem: str | None = None  # why the pass stopped early, if it did
    statistics: Statistics | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)


class Recording:
    """``Recording(path)`` checks the magic and header; :meth:`messages` streams the messages."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.scan = ScanResult()
        try:
            with open(self.path, "rb") as f:
                head = f.read(len(MAGIC) + 9)
                if len(head) < len(MAGIC) or head[: len(MAGIC)] != MAGIC:
                    raise NotMcapError("bad magic" if len(head) >= len(MAGIC) else "file too short")
                if len(head) < len(MAGIC) + 9 or head[len(MAGIC)] != Opcode.HEADER:
                    raise NotMcapError("no header record after the magic")
                (length,) = struct.unpack("<Q", head[len(MAGIC) + 1:])
                body = f.read(length) if length < 1 << 20 else b""
                if len(body) != length:
                    raise NotMcapError("header record cut short")
                try:
                    self.scan.header = Header.read(ReadDataStream(io.BytesIO(body)))
                except (McapError, struct.error, UnicodeDecodeError) as e:
                    raise NotMcapError(f"malformed header: {e}") from None
        except IsADirectoryError:
            raise NotMcapError("is a directory") from None

    # ------------------------------------------------------------------------------------- reading
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """Messages in file order; ``topics`` (with or without the leading ``/``) filters before decoding."""
        want = None if topics is None else {"/" + t.lstrip("/") for t in topics}
        names: dict[int, tuple[str, str] | None] = {}
        for rec in self.records():
            if isinstance(rec, Message):
                key = names.get(rec.channel_id, ...)
                if key is ...:
                    key = self._channel_key(rec.channel_id, want)
                    names[rec.channel_id] = key
                if key is None:
                    continue
                yield RecordedMessage(key[0], key[1], rec.log_time, rec.publish_time, rec.sequence, rec.data)

    def records(self, decompress: bool = True) -> Iterator[Any]:
        """Every record in file order, chunks broken up into their records (unless ``decompress`` is false).

        Resets and fills :attr:`scan`; stops quietly at the first incomplete or unreadable record.
        """
        self.scan = ScanResult(header=self.scan.header)
        s = self.scan
        with open(self.path, "rb") as f:
            f.read(len(MAGIC))
            s.complete_bytes = len(MAGIC)
            in_summary = False
            while True:
                head = f.read(9)
                if not head:
                    break
                if len(head) < 9:
                    s.trailing_bytes = len(head)
                    s.problem = "file ends inside a record header"
                    break
                opcode, length = struct.unpack("<BQ", head)
                body = _read_exact(f, length)
                if body is None:
                    s.trailing_bytes = f.tell() - s.complete_bytes
                    s.problem = f"file ends inside a {_opname(opcode)} record"
                    break
                try:
                    rec = _parse(opcode, body)
                    inner = breakup_chunk(rec) if decompress and isinstance(rec, Chunk) else None
                except Exception as e:  # noqa: BLE001 - corrupt bytes: stop where the good data ends
                    s.trailing_bytes = _file_size(f) - s.complete_bytes
                    s.problem = f"unreadable {_opname(opcode)} record at offset {s.complete_bytes}: {e}"
                    break
                s.complete_bytes += 9 + length
                if isinstance(rec, Chunk):
                    s.chunks += 1
                    for r in inner or ():
                        self._note(r)
                        yield r
                    if not decompress:
                        yield rec
                    continue
                if opcode == Opcode.DATA_END:
                    s.data_end = in_summary = True
                if isinstance(rec, Footer):
                    tail = f.read(len(MAGIC))
                    s.closed_cleanly = tail == MAGIC
                    if not s.closed_cleanly:
                        s.problem = "footer without the closing magic"
                    break
                if isinstance(rec, Statistics):
                    s.statistics = rec
                if rec is not None and not (in_summary and isinstance(rec, Schema | Channel)):
                    self._note(rec)
                    yield rec

    def metadata(self) -> dict[str, dict[str, str]]:
        """The MCAP metadata records (a pass over the file that skips chunk decompression)."""
        if not self.scan.metadata:
            for _ in self.records(decompress=False):
                pass
        return self.scan.metadata

    # ------------------------------------------------------------------------------------- private
    def _note(self, rec: Any) -> None:
        if isinstance(rec, Schema):
            self.scan.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.scan.channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            self.scan.metadata[rec.name] = dict(rec.metadata)

    def _channel_key(self, cid: int, want: set[str] | None) -> tuple[str, str] | None:
        ch = self.scan.channels.get(cid)
        if ch is None:
            raise McapError(f"message on unknown channel {cid}")
        if want is not None and ch.topic not in want:
            return None
        sch = self.scan.schemas.get(ch.schema_id)
        return ch.topic, sch.name if sch is not None else ""


def _read_exact(f: BinaryIO, n: int) -> bytes | None:
    if n > 1 << 34:  # a garbage length: treat as truncated
        return None
    data = f.read(n)
    return data if len(data) == n else None


def _file_size(f: BinaryIO) -> int:
    return f.seek(0, io.SEEK_END)


def _opname(op: int) -> str:
    try:
        return Opcode(op).name.lower()
    except ValueError:
        return f"opcode-{op:#x}"


def _parse(opcode: int, body: bytes) -> Any:
    st = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.MESSAGE:
        return Message.read(st, len(body))
    reader: Any = _READERS.get(opcode)
    return reader.read(st) if reader is not None else None


_READERS: dict[int, Any] = {Opcode.CHUNK: Chunk, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
                            Opcode.METADATA: Metadata, Opcode.STATISTICS: Statistics, Opcode.FOOTER: Footer,
                            Opcode.HEADER: Header}
