"""McapRecorder on its own: explicit and inferred schemas, NaN → null, flush every second of log time."""

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from qmhil.recording import McapRecorder, Recording, TopicSpec
from qmhil.recording.jsonschema import NUM, obj, validate, vec


def test_nan_becomes_null_and_validates(tmp_path):
    path = tmp_path / "nan.mcap"
    spec = TopicSpec("test.Vec", obj({"t_ns": {"type": "integer"}, "p": vec(3), "x": NUM}))
    with McapRecorder(path, {"m": {"k": 1}}, schemas=lambda t: None) as rec:
        rec.register("explicit", spec)
        rec.write("explicit", 0, {"p": [1.0, math.nan, math.inf], "x": np.float64("nan")})
        rec.write("inferred", 5, {"a": float("nan"), "n": 3, "ok": True, "v": np.array([1.0, 2.0])})
        rec.write("inferred", 6, {"a": 1.5, "n": 4, "ok": False, "v": [3.0, -math.inf]})
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        assert summary is not None
        assert {s.name for s in summary.schemas.values()} == {"test.Vec", "qmhil.inferred"}
        for schema, _channel, msg in r.iter_messages():
            payload = json.loads(msg.data)  # strict JSON: NaN would not even parse as a number here
            assert validate(payload, json.loads(schema.data)) == []
        assert dict(next(r.iter_metadata()).metadata) == {"k": "1"}
    msgs = [m.decoded() for m in Recording(path).messages()]
    assert msgs[0] == {"t_ns": 0, "p": [1.0, None, None], "x": None}
    assert msgs[1]["a"] is None and msgs[1]["v"] == [1.0, 2.0]
    assert msgs[2]["v"] == [3.0, None]


def test_unflushed_tail_is_lost_but_the_rest_reads(tmp_path):
    """A writer that never closes (killed) leaves every message up to its last once-a-second flush."""
    path = tmp_path / "open.mcap"
    rec = McapRecorder(path, {"scenario": {"toml_as_loaded": "{}"}}, schemas=lambda t: None).open()
    try:
        for k in range(26):  # 10 Hz for 2.5 s of log time: flushes after t = 1.0 s and t = 2.0 s
            rec.write("tick", k * 100_000_000, {"k": k})
        r = Recording(path)
        got = [m.decoded()["k"] for m in r.messages()]
        assert got == list(range(21))
        assert not r.scan.closed_cleanly
        assert r.scan.chunks == 2
        assert r.scan.metadata["scenario"] == {"toml_as_loaded": "{}"}
    finally:
        rec.close()
    r = Recording(path)
    assert [m.decoded()["k"] for m in r.messages()] == list(range(26))
    assert r.scan.closed_cleanly


def test_chunks_span_at_most_one_second_of_log_time(tmp_path):
    path = tmp_path / "chunks.mcap"
    with McapRecorder(path, schemas=lambda t: None) as rec:
        for k in range(1000):  # 200 Hz, 5 s
            rec.write("a", k * 5_000_000, {"k": k})
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    idx = sorted(summary.chunk_indexes, key=lambda c: c.message_start_time)
    assert len(idx) >= 5
    prev_end = 0
    for c in idx:
        assert c.message_end_time - prev_end <= 1_000_000_000
        prev_end = c.message_end_time


def test_register_after_first_message_is_refused(tmp_path):
    with McapRecorder(tmp_path / "x.mcap", schemas=lambda t: None) as rec:
        rec.write("a", 0, {"k": 1})
        with pytest.raises(ValueError):
            rec.register("a", TopicSpec("x", {"type": "object"}))
