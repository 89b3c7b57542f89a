"""``qmhil record``: every message on ``qmhil/<team>/**`` into one MCAP file (DESIGN §5).

Each bus message is validated with its schema (:data:`qmhil.bus.messages.MESSAGE_TYPES`) and written
unchanged (the JSON bytes as they came off the wire) on the MCAP topic ``/<its key expression>`` (e.g.
``/qmhil/transport/vehicle/0/status``) whose channel carries the message type's JSON Schema
(``qmhil.bus.<Type>``). Log time is the recorder's receive time (wall clock, ``time.time_ns``, ns since the
Unix epoch, taken in the Zenoh callback); publish time is the message's own ``t_ns`` (the plant's simulator
clock). The schemas of every kind are also stored as MCAP metadata ``qmhil.bus.schemas``, beside the run
metadata of :func:`qmhil.recording.recording_metadata`. Messages that fail validation are kept on
``/qmhil/<team>/_invalid`` (key, error, the first bytes of the payload); liveliness changes on
``/qmhil/<team>/_alive``.

MAVLink: each agent publishes the frames of its autopilot link, a batch per tick, on ``vehicle/<i>/mavlink``
(:class:`~qmhil.recording.mavlink.MavlinkFrames`); the recorder decodes each frame onto
``vehicle/<i>/mavlink/<tx|rx>/<NAME>``, each channel with the message's schema ``mavlink.<NAME>``
(:mod:`qmhil.recording.mavlink`), publish time the link's time of the frame. A batch that does not decode, or a
frame that is not a message of the dialect, goes to ``_invalid``.

Autopilot parameters: each agent reads its autopilot's parameters back over MAVLink at start and publishes
them on ``vehicle/<i>/params`` (recorded like any message); when the recording ends, the newest set of each
vehicle is also written as the MCAP metadata record ``autopilot.readback`` (``<i>.<NAME>`` → value; MCAP
allows metadata anywhere before the summary section, so a killed recorder's file lacks only this record).

Foxglove: from the plant's truth (which carries every vehicle's generalised coordinates) the recorder writes
``/tf`` (``foxglove.FrameTransform``: object, each base and end-effector) and ``/scene``
(``foxglove.SceneUpdate``: object, bases, rotors, arm links, ground, blocks) at 20 Hz, as the in-process
runner does, so Foxglove's 3D panel shows the team moving.

Stops on SIGINT/SIGTERM: drains what has arrived, then finishes the file (summary and footer).
"""

from __future__ import annotations

import functools
import json
import platform
import queue
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from qmhil import __version__
from qmhil.bus.keys import TeamKeys
from qmhil.bus.messages import MESSAGE_TYPES, AutopilotParams, BusMessage, MessageError, PlantTruth, decode, schema
from qmhil.bus.session import Bus
from qmhil.config import Scenario, scenario_to_dict
from qmhil.procs.common import bus_config, emit_stats, log, stop_on_signals
from qmhil.recording import McapRecorder, TopicSpec
from qmhil.recording import recording_metadata as run_metadata
from qmhil.recording.foxglove import TeamScene
from qmhil.recording.mavlink import DIRECTIONS, decode_frames, frame_fields, mavlink_spec, mavlink_topic
from qmhil.recording.topics import SCENE_HZ

__all__ = ["main", "readback_metadata", "recording_metadata"]

_ALIVE = "@alive"


def recording_metadata(sc: Scenario, duration_s: float | None = None) -> dict[str, dict[str, str]]:
    base = run_metadata(sc, autopilot_source="scenario.autopilot (set on each mock at start); the values read "
                                             "back from each vehicle: metadata autopilot.readback, topics "
                                             "vehicle/<i>/params")
    base["clock"]["log_time"] = "the recorder's receive time: wall clock (time.time_ns), ns since the Unix epoch"
    base["clock"]["publish_time"] = "the message's t_ns: the plant's simulator clock, ns since the plant started"
    base["recording"]["topics"] = "/<Zenoh key>: qmhil.bus.messages (schema per kind in qmhil.bus.schemas)"
    run = {"requested_duration_s": repr(float(duration_s))} if duration_s is not None else {}
    return base | {
        "scenario": {"toml_as_loaded": json.dumps(scenario_to_dict(sc))},
        "qmhil": {"version": __version__, "runner": "sitl", "team": sc.team.name, **run},
        "host": {"hostname": platform.node(), "python": platform.python_version(),
                 "clock": "simulator clock of the plant, ns since the plant started"},
        "qmhil.bus.schemas": {kind: json.dumps(schema(cls)) for kind, cls in MESSAGE_TYPES.items()},
    }  # fmt: skip


def readback_metadata(params: dict[int, AutopilotParams]) -> dict[str, str]:
    """The ``autopilot.readback`` metadata record: ``<i>.<NAME>`` → value of each vehicle's newest read-back."""
    out = {"source": "MAVLink parameter protocol (PARAM_REQUEST_READ → PARAM_VALUE), read by each agent at start",
           "vehicles": ",".join(str(i) for i in sorted(params))}
    for i, p in sorted(params.items()):
        out |= {f"{i}.{name}": repr(value) for name, value in sorted(p.params.items())}
        if p.missing:
            out[f"{i}.missing"] = ",".join(p.missing)
    return out


def main(scenario: Scenario, out: str | Path, *, endpoint: str | None = None, duration_s: float | None = None) -> int:
    """Record until SIGINT/SIGTERM. ``duration_s``: the run's requested scenario duration (metadata only)."""
    sc = scenario
    path = Path(out)
    inbox: queue.SimpleQueue[tuple[str, bytes, int]] = queue.SimpleQueue()
    counts: dict[str, int] = {"messages": 0, "invalid": 0, "alive_events": 0}
    st = _State(sc)
    with stop_on_signals() as stop, McapRecorder(path, recording_metadata(sc, duration_s)) as rec:
        with Bus(bus_config(sc, endpoint=endpoint, role="recorder")) as bus:
            keys = bus.keys
            bus.subscribe_raw(keys.all(), lambda key, data: inbox.put((key, data, time.time_ns())))
            bus.watch_liveliness(on_change=lambda key, alive: inbox.put((_ALIVE, json.dumps(
                {"key": key, "alive": alive, "wall_ns": time.time_ns()}).encode(), time.time_ns())))
            bus.token("recorder")
            log("recorder", f"recording {keys.all()} to {path}")
            while not stop.is_set():
                _drain(inbox, rec, keys, counts, st, 0.1)
            _drain(inbox, rec, keys, counts, st, 0.0)  # what arrived before the stop
            if st.params:
                rec.add_metadata("autopilot.readback", readback_metadata(st.params))
            # finish the file before closing the bus session: that close can stall when the router is
            # already gone (a team stopping all at once), and the recording must not depend on it
            rec.close()
    emit_stats("recorder", 0, {"path": str(path), **counts, "params_vehicles": sorted(st.params)})
    return 0


class _State:
    def __init__(self, sc: Scenario | None = None) -> None:
        self.sc = sc  # None: no Foxglove scene (nothing to build the vehicles' kinematics from)
        self.last_t = 0
        self.registered: set[str] = set()
        self.params: dict[int, AutopilotParams] = {}
        self.scene: TeamScene | None = None
        self.next_scene_ns = 0
        self.types: dict[str, type[BusMessage] | None] = {}
        """Bus key → its message type (``None``: no schema), parsed once per key."""
        self.mav_keys: dict[str, int | None] = {}
        """MAVLink batch key → its vehicle (``None``: not a ``vehicle/<i>/mavlink`` key of the team)."""
        self.mav_topics: dict[tuple[str, str, str], str] = {}
        """(batch key, direction, message name) → the frame's registered MCAP topic."""


def _write_scene(msg: PlantTruth, rx_ns: int, rec: McapRecorder, st: _State) -> None:
    """``/tf`` and ``/scene`` (Foxglove's schemas) from the plant's truth, at most :data:`SCENE_HZ`, as in
    process: the object, every base, rotor, arm link and end-effector, the ground and the blocks."""
    assert st.sc is not None
    if st.scene is None:
        from qmhil.plant import Plant  # the vehicles' Pinocchio models for the arm kinematics

        st.scene = TeamScene(Plant(st.sc))
    period = round(1e9 / SCENE_HZ)
    st.next_scene_ns = (msg.t_ns // period + 1) * period
    if len(msg.vehicle_q) != len(st.sc.vehicles):
        return
    ps = SimpleNamespace(t_ns=msg.t_ns,
                         object=SimpleNamespace(p_W=np.asarray(msg.object_p_W), q_WO=np.asarray(msg.object_q_W_O)),
                         vehicles=[SimpleNamespace(q=np.asarray(q, dtype=float)) for q in msg.vehicle_q])
    for tf in st.scene.transforms(ps):
        rec.write("tf", msg.t_ns, tf, log_time_ns=rx_ns)
    rec.write("scene", msg.t_ns, st.scene.update(ps), log_time_ns=rx_ns)


def _drain(inbox: queue.SimpleQueue[tuple[str, bytes, int]], rec: McapRecorder, keys: TeamKeys,
           counts: dict[str, int], st: _State, timeout_s: float) -> None:
    try:
        item = inbox.get(timeout=timeout_s) if timeout_s > 0 else inbox.get_nowait()
    except queue.Empty:
        return
    while True:
        key, data, rx_ns = item
        if key == _ALIVE:
            counts["alive_events"] += 1
            rec.write(f"{keys.prefix}/_alive", st.last_t, json.loads(data), log_time_ns=rx_ns)
        else:
            _write(key, data, rx_ns, rec, keys, counts, st)
        try:
            item = inbox.get_nowait()
        except queue.Empty:
            return


def _type_of(keys: TeamKeys, key: str) -> type[BusMessage] | None:
    info = keys.parse(key)
    return MESSAGE_TYPES.get(info.kind) if info is not None else None


@functools.cache
def _bus_schema(cls: type[BusMessage]) -> dict[str, object]:
    return schema(cls)


def _write(key: str, data: bytes, rx_ns: int, rec: McapRecorder, keys: TeamKeys, counts: dict[str, int],
           st: _State) -> None:
    if key.endswith("/mavlink"):
        _write_mavlink(key, data, rx_ns, rec, keys, counts, st)
        return
    try:
        cls = st.types[key]
    except KeyError:
        cls = st.types[key] = _type_of(keys, key)
    try:
        if cls is None:
            raise MessageError(f"no schema for key {key}")
        msg = decode(data, cls)  # validated; recorded as received
    except MessageError as e:
        _invalid(key, str(e), data, rx_ns, rec, keys, counts, st)
        return
    if key not in st.registered:
        rec.register(key, TopicSpec(f"qmhil.bus.{cls.__name__}", _bus_schema(cls), stamp=False,
                                    metadata={"key": key, "schema_version": str(msg.v)}))
        st.registered.add(key)
    t_ns = msg.t_ns
    rec.write_raw(key, data, t_ns, rx_ns)
    counts["messages"] += 1
    if isinstance(msg, PlantTruth):
        if msg.vehicle_q and st.sc is not None and t_ns >= st.next_scene_ns:
            _write_scene(msg, rx_ns, rec, st)
    elif isinstance(msg, AutopilotParams):
        st.params[msg.vehicle] = msg
    if t_ns > st.last_t:
        st.last_t = t_ns


def _write_mavlink(key: str, data: bytes, rx_ns: int, rec: McapRecorder, keys: TeamKeys, counts: dict[str, int],
                   st: _State) -> None:
    """One :class:`~qmhil.recording.mavlink.MavlinkFrames` batch: each frame on its own channel, decoded."""
    try:
        vehicle = st.mav_keys[key]
    except KeyError:
        info = keys.parse(key)
        ok = info is not None and info.vehicle is not None and info.kind == "vehicle/mavlink"
        vehicle = st.mav_keys[key] = info.vehicle if ok and info is not None else None
    try:
        if vehicle is None:
            raise ValueError(f"no schema for key {key}")
        batch = decode_frames(data)
        if batch.vehicle != vehicle:
            raise ValueError(f"MavlinkFrames of vehicle {batch.vehicle} on {key}")
    except ValueError as e:
        _invalid(key, str(e), data, rx_ns, rec, keys, counts, st)
        return
    topics = st.mav_topics
    write = rec.write
    written = 0
    for direction, t_link_ns, frame in batch.frames:
        try:
            name, fields = frame_fields(frame, t_link_ns)
        except ValueError as e:
            _invalid(key, f"{direction} frame at t_link_ns={t_link_ns}: {e}", frame, rx_ns, rec, keys, counts, st)
            continue
        topic = topics.get((key, direction, name))
        if topic is None:
            topic = topics[key, direction, name] = _mavlink_channel(key, vehicle, direction, name, rec, keys, st)
        write(topic, t_link_ns, fields, rx_ns)  # stamped with the frame's link time
        written += 1
    if written:
        counts["messages"] += written
        counts["mavlink"] = counts.get("mavlink", 0) + written


def _mavlink_channel(key: str, vehicle: int, direction: str, name: str, rec: McapRecorder, keys: TeamKeys,
                     st: _State) -> str:
    """The MCAP topic of message ``name`` of vehicle ``vehicle``'s frames in ``direction``, registered."""
    topic = f"{keys.prefix}/{mavlink_topic(vehicle, direction, name)}"
    if topic not in st.registered:
        spec = mavlink_spec(name)
        assert spec is not None  # frame_fields knows only the dialect's messages
        rec.register(topic, TopicSpec(spec.schema_name, spec.schema, metadata={
            "key": key, "vehicle": str(vehicle), "direction": DIRECTIONS[direction]}))
        st.registered.add(topic)
    return topic


def _invalid(key: str, error: str, data: bytes, rx_ns: int, rec: McapRecorder, keys: TeamKeys,
             counts: dict[str, int], st: _State) -> None:
    counts["invalid"] += 1
    rec.write(f"{keys.prefix}/_invalid", st.last_t, {"key": key, "error": error[:500],
                                                     "payload": data[:500].decode("utf-8", "replace")},
              log_time_ns=rx_ns)
