"""Invariants of the recording's fast paths: a scene does not depend on which state came before, the metrics'
topic dispatch, the writer's per-channel sequence numbers and times."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from qmhil.config import load_scenario
from qmhil.plant import Plant
from qmhil.recording.foxglove import TeamScene
from qmhil.recording.writer import McapRecorder, TopicSpec, encode
from qmhil.runner.metrics import MetricsAccumulator

FIG5 = Path(__file__).resolve().parents[2] / "configs" / "paper_fig5.toml"


@pytest.fixture(scope="module")
def plant_states() -> tuple[Plant, list]:
    sc = load_scenario(FIG5)
    plant = Plant(sc)
    ps = plant.initial_state(np.zeros((len(sc.vehicles), 3)))
    rng = np.random.default_rng(3)
    moved = dataclasses.replace(ps, t_ns=5_000_000, vehicles=tuple(
        dataclasses.replace(v, q=v.q + rng.normal(scale=0.2, size=v.q.shape)) for v in ps.vehicles))
    return plant, [ps, moved]


def test_a_scene_is_a_function_of_its_state_alone(plant_states):
    plant, (a, b) = plant_states
    warm = TeamScene(plant)
    warm.transforms(a)
    warm.update(a)
    got = (encode({"tf": warm.transforms(b)}), encode(warm.update(b)))
    fresh = TeamScene(plant)
    assert got == (encode({"tf": fresh.transforms(b)}), encode(fresh.update(b))) != (
        encode({"tf": fresh.transforms(a)}), encode(fresh.update(a)))


def test_rotor_discs_are_oriented_as_their_base_and_payloads_are_not_shared(plant_states):
    plant, (_, b) = plant_states
    scene = TeamScene(plant)
    tfs = {tf["child_frame_id"]: tf for tf in scene.transforms(b)}
    first = scene.update(b)
    for name, ent in zip(scene.names, first["entities"][1:], strict=False):
        q = tfs[f"{name}/base"]["rotation"]
        assert ent["cubes"][0]["pose"]["orientation"] == q
        assert [c["pose"]["orientation"] for c in ent["cylinders"][:4]] == [q] * 4
    first["entities"][1]["cubes"][0]["size"]["x"] = -1.0  # a consumer editing its payload
    assert scene.update(b)["entities"][1]["cubes"][0]["size"]["x"] > 0


def _messages() -> list[tuple[str, int, dict]]:
    ms = 1_000_000
    f = [[1.0, 0.0, -2.0], [0.5, 0.5, 0.0]]
    return [
        ("truth/tick", 1 * ms, {"engaged": [True, False], "margin_min_N": 0.5, "env_contact": False,
                                "slip_events": 0, "contact_losses": 1}),
        ("truth/object", 1 * ms, {"p_W": [0.0, 0.0, -1.0]}),
        ("object/reference", 1 * ms, {"p_W": [0.0, 0.3, -1.4]}),
        ("truth/contacts", 2 * ms, {"f_e_W": f}),
        ("vehicle/1/status", 2 * ms, {"f_d_W": [0.5, 0.5, 3.0], "f_hat_W": [0.5, 0.1, 0.0], "f_lpf_W": [0.0] * 3}),
        ("tf", 2 * ms, {}),
        ("truth/tick", 1500 * ms, {"engaged": [True, True], "margin_min_N": None, "env_contact": True,
                                   "slip_events": 2, "contact_losses": 1}),
        ("supervisor/allocation", 1500 * ms, {"feasible": False, "solve_us": 12.0, "m_hat": 0.7}),
    ]


def test_metrics_dispatch_with_and_without_the_leading_slash():
    live, replay = MetricsAccumulator(2), MetricsAccumulator()
    for topic, t, p in _messages():
        live.on_message(topic, t, p)
        replay.on_message("/" + topic, t, p)
    s = live.summary()
    assert s == replay.summary()
    assert s["object_pos_err_rms_m"] == pytest.approx(0.5)  # |(0, -0.3, 0.4)|
    assert s["force_err_rms_n"][1] == pytest.approx(3.0)  # |(0.5, 0.5, 0) − (0.5, 0.5, 3)|
    assert s["estimator_err_rms_n"][1] == pytest.approx(0.4)  # |(0.5, 0.1, 0) − (0.5, 0.5, 0)|
    assert s["new_contacts_s"] == [1.5, 1.5]  # grasp 1 re-engaged, environment contact began
    assert (s["slip_events"], s["allocation_infeasible_ticks"], s["final_mass_estimate_kg"]) == (2, 1, 0.7)
    for _ in range(2):  # a malformed vehicle topic is an error every time
        with pytest.raises(ValueError):
            live.on_message("vehicle/x/status", 0, {})


def test_sequence_numbers_count_per_channel_and_times_are_kept(tmp_path):
    path = tmp_path / "seq.mcap"
    with McapRecorder(path, flush_period_ns=10) as rec:
        rec.register("raw", TopicSpec("raw", {"type": "object"}, stamp=False))
        for k in range(5):
            rec.write("a", 10 * k, {"k": k})
            rec.write("b", 10 * k + 1, {"k": k}, log_time_ns=10 * k + 7)
            rec.write_raw("raw", b'{"k":%d}' % k, 10 * k + 2, 10 * k + 3)
    with open(path, "rb") as f:
        got = [(ch.topic, m.sequence, m.publish_time, m.log_time, m.data)
               for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    for topic, pub, log, stamp in (("/a", 0, 0, True), ("/b", 1, 7, True), ("/raw", 2, 3, False)):
        rows = [g for g in got if g[0] == topic]
        assert [r[1:4] for r in rows] == [(k, 10 * k + pub, 10 * k + log) for k in range(5)]
        assert [r[4] for r in rows] == [
            (b'{"t_ns":%d,"k":%d}' % (10 * k + pub, k) if stamp else b'{"k":%d}' % k) for k in range(5)]
