"""The in-process run's recording: schemas, validation, Foxglove topics, metadata, sampling."""

import json
from collections import Counter

from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding

from qmhil.recording import Recording
from qmhil.recording.jsonschema import validate

RUN_TOPICS = {"/truth/tick", "/truth/object", "/truth/contacts", "/object/reference", "/supervisor/allocation",
              "/vehicle/0/status", "/vehicle/1/status", "/vehicle/2/status", "/plant/truth", "/tf", "/scene",
              "/run/end"}
MAVLINK = {("tx", "HEARTBEAT"), ("tx", "COMMAND_LONG"), ("tx", "SET_ATTITUDE_TARGET"), ("tx", "TIMESYNC"),
           ("rx", "HEARTBEAT"), ("rx", "COMMAND_ACK"), ("rx", "ATTITUDE_QUATERNION"), ("rx", "LOCAL_POSITION_NED"),
           ("rx", "EXTENDED_SYS_STATE"), ("rx", "ATTITUDE_TARGET"), ("rx", "SYS_STATUS"), ("rx", "TIMESYNC")}
"""What agent and autopilot say to each other in a run: the engagement, setpoints and the telemetry asked for."""


def test_every_channel_has_a_schema_and_every_message_validates(fig5_run):
    with open(fig5_run / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic for c in summary.channels.values()}
        assert {t for t in topics if "/mavlink/" not in t} == RUN_TOPICS
        assert {f"/vehicle/{i}/mavlink/{d}/{name}" for i in range(3) for d, name in MAVLINK} <= topics
        schemas = {}
        for c in summary.channels.values():
            assert c.schema_id != 0 and c.message_encoding == MessageEncoding.JSON
            s = summary.schemas[c.schema_id]
            assert s.encoding == SchemaEncoding.JSONSchema
            schemas[c.id] = json.loads(s.data)
            assert schemas[c.id]["type"] == "object"
            if "/mavlink/" in c.topic:
                assert s.name == "mavlink." + c.topic.rsplit("/", 1)[1]
                assert c.metadata["direction"] in ("agent → autopilot", "autopilot → agent")
        n = 0
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            errors = validate(json.loads(msg.data), schemas[channel.id])
            assert errors == [], (channel.topic, errors[:3])
            n += 1
        assert n == summary.statistics.message_count > 0


def test_topics_are_sampled_where_the_metrics_use_them(fig5_run):
    counts = Counter(m.topic for m in Recording(fig5_run / "run.mcap").messages())
    # every plant tick, in a window per agent period (200 Hz; fig5's grasps hold: no contact-event messages)
    assert counts["/truth/tick"] == 200
    assert counts["/truth/object"] == counts["/object/reference"] == counts["/supervisor/allocation"] == 100
    assert counts["/truth/contacts"] == counts["/vehicle/0/status"] == 200
    assert counts["/plant/truth"] == 100
    assert counts["/scene"] == 21 and counts["/tf"] == 7 * 21  # 20 Hz: object + 3 bases + 3 end-effectors
    assert counts["/run/end"] == 1


def test_the_mavlink_traffic_both_ways(fig5_run):
    """Every message of each agent's link is recorded, decoded as it was on the wire: the offboard entry with
    its ACKs during the pre-roll, then setpoints at the agent rate and telemetry at the requested rates."""
    rec = Recording(fig5_run / "run.mcap")
    end = next(iter(rec.messages(["/run/end"]))).decoded()
    preroll_ns = round(end["preroll_s"] * 1e9)
    assert 1.2e9 <= preroll_ns <= 5e9  # at least the PX4 pre-stream, then mode and arming confirmed by heartbeats
    v0 = "/vehicle/0/mavlink"
    run = Counter()
    acks, commands = [], []
    for m in rec.messages([f"{v0}/tx/SET_ATTITUDE_TARGET", f"{v0}/rx/ATTITUDE_QUATERNION",
                           f"{v0}/rx/LOCAL_POSITION_NED", f"{v0}/rx/COMMAND_ACK", f"{v0}/tx/COMMAND_LONG"]):
        p = m.decoded()
        assert p["mav_sysid"] == 1 and p["mav_compid"] == (191 if "/tx/" in m.topic else 1)
        if p["t_link_ns"] >= preroll_ns:
            assert p["t_ns"] == p["t_link_ns"] - preroll_ns  # scenario time after the release
            run[m.topic.rsplit("/", 1)[1]] += 1
        else:
            assert p["t_ns"] == 0
        if m.topic.endswith("COMMAND_ACK"):
            acks.append((p["command"], p["result"]))
        elif m.topic.endswith("COMMAND_LONG"):
            commands.append(p["command"])
        elif m.topic.endswith("SET_ATTITUDE_TARGET"):
            assert p["type_mask"] & 64 == 0 and 0.0 < p["thrust"] < 1.0  # never THROTTLE_IGNORE
            assert abs(sum(x * x for x in p["q"]) - 1.0) < 1e-6
    assert run["SET_ATTITUDE_TARGET"] == 200  # one per agent tick, 1 s at 200 Hz
    assert 95 <= run["ATTITUDE_QUATERNION"] <= 101 and 48 <= run["LOCAL_POSITION_NED"] <= 51  # as requested
    assert (176, 0) in acks and (400, 0) in acks  # DO_SET_MODE and ARM_DISARM accepted
    assert commands.count(511) == 7 and all(c == 511 for c in commands[:7])  # SET_MESSAGE_INTERVAL first


def test_foxglove_messages(fig5_run):
    rec = Recording(fig5_run / "run.mcap")
    tf_frames, scene = set(), None
    for m in rec.messages(["/tf", "/scene"]):
        if m.topic == "/tf":
            assert m.schema_name == "foxglove.FrameTransform"
            p = m.decoded()
            assert set(p) == {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}
            assert p["parent_frame_id"] == "world"
            assert p["timestamp"] == {"sec": m.log_time_ns // 10**9, "nsec": m.log_time_ns % 10**9}
            q = p["rotation"]
            assert abs(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 - 1.0) < 1e-9
            tf_frames.add(p["child_frame_id"])
        else:
            assert m.schema_name == "foxglove.SceneUpdate"
            scene = m.decoded()
    assert tf_frames == {"object", "qm0/base", "qm0/ee", "qm1/base", "qm1/ee", "qm2/base", "qm2/ee"}
    assert scene is not None
    ents = {e["id"]: e for e in scene["entities"]}
    assert set(ents) == {"object", "qm0", "qm1", "qm2", "environment"}
    assert len(ents["object"]["spheres"]) == 1
    assert abs(ents["object"]["spheres"][0]["size"]["x"] - 0.2) < 1e-12  # diameter of the 0.1 m sphere
    for name in ("qm0", "qm1", "qm2"):
        assert len(ents[name]["cubes"]) == 1 and len(ents[name]["cylinders"]) == 4 + 2  # rotors + links


def test_metadata(fig5_run):
    meta = Recording(fig5_run / "run.mcap").metadata()
    sc = json.loads(meta["scenario"]["toml_as_loaded"])
    assert sc["name"] == "paper_fig5" and sc["random_seed"] == 5
    assert meta["qmhil"]["version"] and meta["qmhil"]["git_revision"]
    assert meta["autopilot"]["COM_OF_LOSS_T"] == "1.0" and meta["autopilot"]["COM_OBL_RC_ACT"] == "5"
    assert "hostname" in meta["host"] and "wall_start_unix_ns" in meta["clock"]
    assert "NED" in meta["recording"]["world_frame"]


def test_the_end_effector_frame_touches_the_object(fig5_run):
    """The /tf end-effector frames sit on the object's surface (the grasp), so the scene is consistent."""
    frames: dict[str, list[float]] = {}
    for m in Recording(fig5_run / "run.mcap").messages(["/tf"]):
        p = m.decoded()
        frames[p["child_frame_id"]] = [p["translation"][k] for k in "xyz"]
        if len(frames) == 7:
            break
    o = frames["object"]
    for name in ("qm0", "qm1", "qm2"):
        e = frames[f"{name}/ee"]
        d = sum((a - b) ** 2 for a, b in zip(e, o, strict=True)) ** 0.5
        assert 0.05 < d < 0.15  # grasp points are ~0.1 m from the object centre
