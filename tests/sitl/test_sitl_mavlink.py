"""``qmhil sitl``'s recording carries every MAVLink message of each agent's link, both ways, decoded, with the
message name as schema; and every message on every channel decodes against its channel's schema."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader
from sitl_helpers import kill_all, loopback_overrides, start_sitl

from qmhil.recording.jsonschema import validate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def sitl_out(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    out = tmp_path_factory.mktemp("sitl_mavlink")
    proc = start_sitl(out, 1.0, loopback_overrides())
    try:
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err.decode(errors="replace")[-3000:]
        yield out
    finally:
        kill_all(proc, out)


def test_every_message_decodes_against_its_channel_schema(sitl_out: Path) -> None:
    stats = json.loads((sitl_out / "summary.json").read_text())["sitl"]["processes"]["recorder"]["stats"]
    assert stats["invalid"] == 0 and stats["mavlink"] > 0
    with open(sitl_out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {}
        for c in summary.channels.values():
            assert c.schema_id != 0, c.topic
            schemas[c.id] = json.loads(summary.schemas[c.schema_id].data)
        n = 0
        for _s, channel, msg in reader.iter_messages(log_time_order=False):
            errors = validate(json.loads(msg.data), schemas[channel.id])
            assert errors == [], (channel.topic, errors[:3])
            n += 1
        assert n > 0


def test_mavlink_both_ways_per_vehicle(sitl_out: Path) -> None:
    team = "/qmhil/transport"
    with open(sitl_out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        acks: dict[int, set[tuple[int, int]]] = {i: set() for i in range(3)}
        counts: Counter[str] = Counter()
        for _s, channel, msg in reader.iter_messages(topics=[t for t in names if "/mavlink/" in t]):
            p = json.loads(msg.data)
            i = int(channel.topic.split("/")[4])
            assert p["mav_sysid"] == i + 1 and p["t_ns"] == p["t_link_ns"]  # the agent's clock is the shared one
            counts[channel.topic.split("/", 5)[5]] += 1
            if channel.topic.endswith("/rx/COMMAND_ACK"):
                acks[i].add((p["command"], p["result"]))
    for i in range(3):
        for leaf in ("tx/SET_ATTITUDE_TARGET", "tx/COMMAND_LONG", "tx/HEARTBEAT", "rx/HEARTBEAT", "rx/COMMAND_ACK",
                     "rx/ATTITUDE_QUATERNION", "rx/LOCAL_POSITION_NED"):
            topic = f"{team}/vehicle/{i}/mavlink/{leaf}"
            assert names.get(topic) == "mavlink." + leaf.split("/")[1], topic
        assert {(176, 0), (400, 0)} <= acks[i]  # DO_SET_MODE OFFBOARD and ARM accepted
    assert counts["mavlink/tx/SET_ATTITUDE_TARGET"] > 3 * 200  # pre-stream and 1 s of the run at 200 Hz
