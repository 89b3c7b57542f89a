"""Validation of every number of every message, the publisher's refusal, and the latest-value holder.

Every float position of every example message (top-level fields, nested structs, vectors of vectors, maps)
is made NaN or ±inf in turn: :func:`encode` must refuse it naming the top-level field, and a publisher must
count the refusal and put nothing. The documented overflow rule and list-valued vectors are checked too.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import msgspec
import numpy as np
import pytest
from test_messages import _examples

from qmhil.bus import messages as bm
from qmhil.bus.keys import TeamKeys
from qmhil.bus.session import Latest, LivelinessWatch, TypedPublisher

BAD = (float("nan"), float("inf"), float("-inf"))


def _with(value: Any, path: tuple[Any, ...], new: Any) -> Any:
    """``value`` with the element at ``path`` (field names, indices, map keys) replaced by ``new``."""
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(value, msgspec.Struct):
        return msgspec.structs.replace(value, **{head: _with(getattr(value, head), rest, new)})
    if isinstance(value, dict):
        return {**value, head: _with(value[head], rest, new)}
    items = list(value)
    items[head] = _with(items[head], rest, new)
    return type(value)(items)


def _float_paths(value: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Where ``value`` holds a float (or, in a float field, an int): every number a NaN could replace."""
    if isinstance(value, bool):
        return
    if isinstance(value, float):
        yield path
    elif isinstance(value, msgspec.Struct):
        for f in msgspec.structs.fields(value):
            if path or f.name not in ("v", "t_ns", "seq"):
                yield from _float_paths(getattr(value, f.name), (*path, f.name))
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _float_paths(v, (*path, k))
    elif isinstance(value, (tuple, list)):
        for i, v in enumerate(value):
            yield from _float_paths(v, (*path, i))


class _Sink:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.sent.append(data)


@pytest.mark.parametrize("msg", _examples(), ids=lambda m: type(m).__name__)
def test_every_non_finite_number_is_refused_and_named(msg: bm.BusMessage) -> None:
    paths = list(_float_paths(msg))
    assert paths, type(msg).__name__
    pub = TypedPublisher(_Sink(), type(msg), "k")
    for path in paths:
        for bad in BAD:
            broken = _with(msg, path, bad)
            with pytest.raises(bm.MessageError, match=f"{type(msg).__name__}.{path[0]}: non-finite"):
                bm.encode(broken)
            assert not pub.put(broken)
            assert pub.last_error is not None and f".{path[0]}:" in pub.last_error
    assert pub.refused == 3 * len(paths) and pub.sent == 0 and pub._pub.sent == []
    assert pub.put(msg) and pub.seq == 1  # the valid one still goes out, stamped seq 0
    assert bm.decode(pub._pub.sent[0], type(msg)) == msgspec.structs.replace(msg, seq=0)


def test_a_vector_whose_finite_components_overflow_is_refused() -> None:
    big = (1e308, 1e308, 0.0)  # each component finite, the sum is not (documented in validate)
    with pytest.raises(bm.MessageError, match="FtSample.f_S: non-finite"):
        bm.encode(bm.FtSample(t_ns=1, vehicle=0, f_S=big))
    # two fields that are each fine, though together they would overflow: accepted, round trip exact
    sp = msgspec.structs.replace(_examples()[2], f_e_d_W=(1e308, 0.0, 0.0), p_o_W=(1e308, 0.0, 0.0))
    assert bm.decode(bm.encode(sp), bm.VehicleSetpoint) == sp


def test_list_vectors_are_checked_and_encode_like_tuples() -> None:
    good = bm.ArmCommand(t_ns=1, vehicle=0, joint_torque_Nm=[1.0, -1.0])  # type: ignore[arg-type]
    assert bm.encode(good) == bm.encode(bm.ArmCommand(t_ns=1, vehicle=0, joint_torque_Nm=(1.0, -1.0)))
    with pytest.raises(bm.MessageError, match="joint_torque_Nm: non-finite"):
        bm.encode(bm.ArmCommand(t_ns=1, vehicle=0, joint_torque_Nm=[1.0, float("nan")]))  # type: ignore[arg-type]


def test_numpy_scalars_encode_as_numbers_and_unencodable_values_are_refused() -> None:
    plain = bm.ArmCommand(t_ns=5, vehicle=0, joint_torque_Nm=(0.5, -0.25))
    numpy = bm.ArmCommand(t_ns=5, vehicle=np.int64(0),  # type: ignore[arg-type]
                          joint_torque_Nm=(np.float64(0.5), np.float32(-0.25)))
    assert bm.encode(numpy) == bm.encode(plain)
    pub = TypedPublisher(_Sink(), bm.ArmCommand, "k")
    odd = bm.ArmCommand(t_ns=5, vehicle=0, joint_torque_Nm=(object(), 1.0))  # type: ignore[arg-type]
    with pytest.raises(bm.MessageError, match="ArmCommand: cannot be encoded"):
        bm.encode(odd)
    assert not pub.put(odd) and pub.refused == 1 and pub._pub.sent == []  # refused and counted, never raised
    assert pub.put(numpy) and bm.decode(pub._pub.sent[0], bm.ArmCommand).joint_torque_Nm == (0.5, -0.25)


def test_header_and_quaternion_checks_on_both_paths() -> None:
    obj = _examples()[0]
    for bad, what in ((dict(v=2), "schema version"), (dict(t_ns=-1), "negative"),
                      (dict(q_W_O=(0.9, 0.0, 0.0, 0.0)), "unit quaternion")):  # fmt: skip
        broken = msgspec.structs.replace(obj, **bad)
        with pytest.raises(bm.MessageError, match=what):
            bm.encode(broken)
        with pytest.raises(bm.MessageError, match=what):
            bm.decode(msgspec.json.encode(broken), bm.ObjectState)
    raw = msgspec.json.encode(msgspec.structs.replace(_examples()[5], seq=-3))
    with pytest.raises(bm.MessageError, match="negative t_ns or seq"):
        bm.decode(raw, bm.FtSample)


def test_latest_keeps_the_newest_across_threads_and_counts_everything() -> None:
    seen: list[int] = []
    holder = Latest(bm.FtSample, ttl_ns=1000, on_update=lambda m: seen.append(m.t_ns))
    payloads = [bm.encode(bm.FtSample(t_ns=t, vehicle=0, f_S=(1.0, 2.0, 3.0))) for t in range(2000)]
    threads = [threading.Thread(target=lambda part=payloads[k::4]: [holder.offer(p) for p in part]) for k in range(4)]
    reads: list[bm.FtSample | None] = []
    for th in threads:
        th.start()
    while any(th.is_alive() for th in threads):
        reads.append(holder.peek())
    for th in threads:
        th.join()
    assert holder.received + holder.out_of_order == 2000 and holder.rejected == 0
    assert len(seen) == holder.received
    msg = holder.peek()
    assert msg is not None and msg.t_ns == 1999
    assert all(r is None or isinstance(r, bm.FtSample) for r in reads)
    assert holder.get(1999 + 1000) is msg and holder.age_ns(2000) == 1 and holder.stale_reads == 0
    assert holder.get(1999 + 1001) is None and holder.get(1999 - 1001) is None and holder.stale_reads == 2
    assert holder.offer(b"{") is None and holder.rejected == 1 and holder.last_error is not None


class _Sample:
    def __init__(self, key: str, put: bool) -> None:
        import zenoh

        self.key_expr = key
        self.kind = zenoh.SampleKind.PUT if put else zenoh.SampleKind.DELETE


def test_liveliness_watch_follows_tokens_after_the_first_ask() -> None:
    keys = TeamKeys("t")
    w = LivelinessWatch(keys)
    assert not w.is_alive("supervisor")
    w.on_sample(_Sample(keys.alive("supervisor"), True))
    assert w.is_alive("supervisor") and w.is_alive("supervisor", 0) and not w.is_alive("agent", 1)
    w.on_sample(_Sample(keys.alive("agent", 1), True))
    w.on_sample(_Sample(keys.alive("supervisor"), False))
    assert not w.is_alive("supervisor") and w.is_alive("agent", 1) and w.alive("agent") == {1}
    with pytest.raises(ValueError):
        w.is_alive("intruder")
