"""The recorder's one-write MCAP message append: the same file, byte for byte, as mcap's ``Writer.add_message``."""

import io

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from qmhil.recording import McapRecorder
from qmhil.recording.writer import _lean_add_message


def _write(lean: bool, rng_seed: int, chunk_size: int, compression: CompressionType) -> bytes:
    rng = np.random.default_rng(rng_seed)
    out = io.BytesIO()
    w = Writer(out, chunk_size=chunk_size, compression=compression)
    w.start(profile="", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    channels = [w.register_channel(f"/t{i}", "json", sid) for i in range(5)]
    add = _lean_add_message(w) if lean else w.add_message
    assert add is not None
    t = 1_000
    for k in range(3000):
        t += int(rng.integers(-50, 200))  # log times out of order now and then: start/end are min/max
        cid = channels[int(rng.integers(len(channels)))]
        data = rng.bytes(int(rng.integers(0, 300)))
        add(cid, max(t, 0), data, int(rng.integers(0, 2**40)), int(rng.integers(0, 2**32)))
        if k % 700 == 699:
            w.flush()  # the recorder's once-a-second chunk end
        if k == 1500:
            w.add_metadata("mid", {"k": "v"})
    w.finish()
    return out.getvalue()


def test_same_bytes_as_mcap_add_message():
    for seed, chunk, comp in [(1, 1024, CompressionType.NONE), (2, 64 * 1024, CompressionType.ZSTD),
                              (3, 1 << 20, CompressionType.LZ4), (4, 1, CompressionType.NONE)]:
        stock, lean = _write(False, seed, chunk, comp), _write(True, seed, chunk, comp)
        assert lean == stock, (seed, chunk, comp)
    reader = make_reader(io.BytesIO(lean))
    assert sum(1 for _ in reader.iter_messages()) == 3000


def test_recorder_uses_it_and_reads_back(tmp_path):
    path = tmp_path / "r.mcap"
    with McapRecorder(path, schemas=lambda t: None, chunk_size=2048) as rec:
        assert rec._add_message != rec._w.add_message  # the lean path is in use with this mcap
        for i in range(500):
            rec.write("a" if i % 3 else "b", i * 1_000_000, {"i": i, "x": [float(i), 0.5]})
    with open(path, "rb") as f:
        got = [(c.topic, m.sequence, m.log_time) for _s, c, m in make_reader(f).iter_messages()]
    assert len(got) == 500
    assert [s for t, s, _ in got if t == "/b"] == list(range(167))
    assert [lt for _t, _s, lt in got] == [i * 1_000_000 for i in range(500)]


def test_unexpected_writer_falls_back():
    class Other:
        pass

    assert _lean_add_message(Other()) is None  # type: ignore[arg-type]
