"""The plant's side of PX4's simulator protocol, without sockets: HIL encoding, framing, divergence checks."""

from __future__ import annotations

import dataclasses
import random

import numpy as np
from sitl_helpers import TRANSPORT

from firmware_mocks.px4 import Px4Mock
from qmhil.config import load_scenario
from qmhil.link.codec import MavCodec
from qmhil.link.codec import mavlink as M
from qmhil.plant import Plant
from qmhil.procs.plant import _nonfinite_vehicles, _state_finite, initial_plant_state
from qmhil.sitl.hil import StreamFramer, armed, hil_messages, motor_commands
from qmhil.sitl.px4_sitl import mock_config


def test_hil_round_trip_through_the_mock_in_lockstep() -> None:
    sc = load_scenario(TRANSPORT)
    plant = Plant(sc)
    ps = initial_plant_state(sc, plant)
    sensors, _ = plant.sense(ps, np.random.default_rng(0))
    mock = Px4Mock(mock_config(sc, 0))
    sim = MavCodec(1, 51)
    framer = StreamFramer(MavCodec(1, 51))
    rng = random.Random(3)
    replies = []
    for k in range(1, 26):
        t = k * 4_000_000
        stream = b"".join(sim.encode(m, t) for m in hil_messages(sim.mav, t, sensors[0]))
        i = 0
        while i < len(stream):  # TCP may cut the stream anywhere
            n = rng.randint(1, 60)
            mock.receive_sim(stream[i : i + n])
            i += n
        for ep, d in mock.outbox():
            if ep == "sim":
                cut = rng.randint(0, len(d))
                replies += framer.feed(d[:cut]) + framer.feed(d[cut:])
    acts = [m for m in replies if m.get_msgId() == M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS]
    assert [a.time_usec for a in acts] == [k * 4000 for k in range(1, 26)]
    assert not armed(acts[-1]) and np.all(motor_commands(acts[-1]) == 0.0)
    est = mock.estimate
    assert est is not None
    np.testing.assert_allclose(est.p_WB, sensors[0].p_WB, atol=0.02)  # 1e-7 deg ≈ 1.1 cm on the wire
    np.testing.assert_allclose(est.q_WB, sensors[0].q_WB, atol=1e-6)


def test_motor_commands_reach_the_plant_as_sent_and_it_saturates_and_counts_them() -> None:
    class Msg:
        controls = [float("nan"), 1.5, -0.2, 0.4] + [0.0] * 12

    u = motor_commands(Msg())
    np.testing.assert_array_equal(u, [np.nan, 1.5, -0.2, 0.4])
    sc = load_scenario(TRANSPORT)
    plant = Plant(sc)
    ps = initial_plant_state(sc, plant)
    n = len(sc.vehicles)
    motor = np.full((n, 4), 0.5)
    motor[0] = u
    out = plant.step(ps, motor, np.zeros((n, 2)))
    assert (out.inputs_saturated, out.inputs_nonfinite) == (2, 1)
    ref = plant.step(ps, np.vstack([[0.0, 1.0, 0.0, 0.4], motor[1:]]), np.zeros((n, 2)))
    np.testing.assert_array_equal(out.vehicles[0].rotor_thrust_N, ref.vehicles[0].rotor_thrust_N)


def test_divergence_is_detected() -> None:
    sc = load_scenario(TRANSPORT)
    plant = Plant(sc)
    ps = initial_plant_state(sc, plant)
    assert _state_finite(ps) and _nonfinite_vehicles(ps) == []
    v1 = dataclasses.replace(ps.vehicles[1], q=np.full_like(ps.vehicles[1].q, np.nan))
    bad = dataclasses.replace(ps, vehicles=(ps.vehicles[0], v1, ps.vehicles[2]))
    assert not _state_finite(bad) and _nonfinite_vehicles(bad) == [1]


def test_the_sitl_plant_logs_every_crash_and_touchdown_and_its_summary_lists_them() -> None:
    """The SITL plant's contact log sees every physics step: a vehicle dropped with its motors off is a crash
    with its impact speed in the plant/truth message, and the SITL summary lists it as the in-process one."""
    import json

    from qmhil.bus import messages as bm
    from qmhil.procs.plant import ContactLog, _truth
    from qmhil.sitl.summary import SitlRecording, summarize

    sc = load_scenario(TRANSPORT)
    plant = Plant(sc)
    ps = initial_plant_state(sc, plant)
    n = len(sc.vehicles)
    log = ContactLog(n)
    motor = np.zeros((n, 4))  # the team drops from its hover, its feet ~0.3 m above the ground
    truth = []
    for k in range(1500):
        ps = plant.step(ps, motor, np.zeros((n, 2)))
        log.on_plant(ps)
        if k % 10 == 9:
            msg = _truth(ps.t_ns, "run", ps, log, 1.0, bm.LoopStats())
            truth.append(json.loads(bm.encode(msg)))
    assert sorted({e.vehicle for e in log.crashes}) == [0, 1, 2]
    first = log.crashes[0]
    assert 1.0 < first.impact_speed_m_s < 4.0 and 0.1 < first.t_s < 0.6
    assert all(truth[-1]["vehicle_on_ground"]) and truth[-1]["crashes"][0]["vehicle"] == first.vehicle
    s = summarize(SitlRecording(truth=truth, rx_ns={id(m): m["t_ns"] for m in truth}), n)
    assert s["crashes"] == [{"vehicle": e.vehicle, "t_s": e.t_s, "impact_speed_m_s": e.impact_speed_m_s}
                            for e in log.crashes]
    assert s["touchdowns"] == [{"vehicle": e.vehicle, "t_s": e.t_s, "impact_speed_m_s": e.impact_speed_m_s}
                               for e in log.touchdowns]
    assert (s["inputs_saturated"], s["inputs_nonfinite"]) == (0, 0)
