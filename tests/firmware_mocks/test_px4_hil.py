"""PX4 mock's simulator link: lockstep HIL_SENSOR → HIL_ACTUATOR_CONTROLS, TCP stream framing, closed loop."""

from __future__ import annotations

import random

import numpy as np

from firmware_mocks.core import quat
from firmware_mocks.core.controller import ControllerParams
from firmware_mocks.px4 import NavState, Px4Mock, Px4MockConfig
from firmware_mocks.testing import MavPeer, RigidBodyQuad
from qmhil.link.codec import MavCodec
from qmhil.link.codec import mavlink as M
from qmhil.link.px4_modes import Px4MainMode

DT_NS = 4_000_000


def _actuator_msgs(mock: Px4Mock, sim: MavCodec) -> list[object]:
    out: list[object] = []
    for ep, d in mock.outbox():
        if ep == "sim":
            out.extend(sim.decode_datagram(d))
    return out


def test_lockstep_one_actuator_message_per_sensor_message() -> None:
    body = RigidBodyQuad()
    mock = Px4Mock(Px4MockConfig(controller=ControllerParams(geometry=body.geometry)))
    sim = MavCodec(1, 51)
    times = []
    for k in range(1, 201):
        t = k * DT_NS
        times.append(t // 1000)
        for msg in body.hil_messages(sim.mav, t):
            mock.receive_sim(sim.encode(msg, t))
    acts = _actuator_msgs(mock, sim)
    assert [a.time_usec for a in acts] == times  # type: ignore[attr-defined]
    assert all(a.flags & M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP for a in acts)  # type: ignore[attr-defined]
    assert all(len(a.controls) == 16 and max(a.controls) == 0.0 for a in acts)  # type: ignore[attr-defined]
    assert not acts[-1].mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # type: ignore[attr-defined]
    est = mock.estimate
    assert est is not None and est.t_ns == 200 * DT_NS
    np.testing.assert_allclose(est.p_WB, 0.0, atol=0.02)


def test_tcp_stream_split_anywhere() -> None:
    body = RigidBodyQuad()
    mock = Px4Mock(Px4MockConfig(controller=ControllerParams(geometry=body.geometry)))
    sim = MavCodec(1, 51)
    stream = b"".join(sim.encode(m, k * DT_NS) for k in range(1, 51) for m in body.hil_messages(sim.mav, k * DT_NS))
    rng = random.Random(2)
    i = 0
    while i < len(stream):
        n = rng.randint(1, 90)
        mock.receive_sim(stream[i : i + n])
        i += n
    assert len(_actuator_msgs(mock, sim)) == 50
    assert mock.counters.sim_messages == 100


def test_closed_loop_over_hil_bytes_tracks_attitude_setpoint() -> None:
    body = RigidBodyQuad(mass_kg=2.0)
    mock = Px4Mock(Px4MockConfig(mass_kg=2.0, controller=ControllerParams(geometry=body.geometry)))
    sim = MavCodec(1, 51)
    agent = MavPeer(1, 191)
    hover = mock.params.get_float("MPC_THR_HOVER")
    q_sp = quat.from_euler_zyx(np.radians(10.0), 0.0, np.radians(30.0))
    t = 0
    controls = [0.0] * 4
    rolls = []
    for k in range(1, 1500):
        t = k * DT_NS
        body.step(controls, DT_NS / 1e9)
        for msg in body.hil_messages(sim.mav, t):
            mock.receive_sim(sim.encode(msg, t))
        if k % 5 == 0:  # 50 Hz setpoints
            thrust = hover * 1.05 if k * DT_NS < 2.5e9 else hover / np.cos(np.radians(10.0))
            mock.receive(agent.attitude_target(q_sp if t > 2.5e9 else (1, 0, 0, 0), thrust, 7, now_ns=t), t)
        if k == 300:
            mock.receive(agent.command_long(1, 1, M.MAV_CMD_DO_SET_MODE, 1, Px4MainMode.OFFBOARD), t)
            mock.receive(agent.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1), t)
        for ep, d in mock.outbox():
            if ep == "sim":
                for a in sim.decode_datagram(d):
                    controls = list(a.controls[:4])
            else:
                agent.feed([d])
        rolls.append(quat.euler_zyx(body.q_WB))
    assert [a.result for a in agent.acks()] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]
    assert mock.nav_state == NavState.OFFBOARD and mock.armed
    roll, pitch, yaw = rolls[-1]
    assert abs(np.degrees(roll) - 10.0) < 1.0 and abs(np.degrees(pitch)) < 1.0
    assert abs(np.degrees(yaw) - 30.0) < 2.0
    assert body.p_W[2] < -0.5  # flying


def _track_estimate(tau_s: float, accel_W: np.ndarray, v0: np.ndarray, seconds: float = 3.0) -> np.ndarray:
    """Errors of the mock's position estimate along a constant-acceleration track sent as HIL bytes."""
    from types import SimpleNamespace

    from qmhil.sitl.hil import hil_messages

    mock = Px4Mock(Px4MockConfig(nav_filter_tau_s=tau_s))
    sim = MavCodec(1, 51)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    errs = []
    for k in range(1, int(seconds * 250) + 1):
        t = k * DT_NS
        ts = t * 1e-9
        p = np.array([0.003, -0.004, -1.5]) + v0 * ts + 0.5 * accel_W * ts * ts
        v = v0 + accel_W * ts
        f_B = accel_W - np.array([0.0, 0.0, 9.81])  # specific force, level attitude
        s = SimpleNamespace(p_WB=p, v_WB=v, q_WB=q, omega_B=np.zeros(3), accel_B=f_B)
        for msg in hil_messages(sim.mav, t, s):
            mock.receive_sim(sim.encode(msg, t))
        est = mock.estimate
        assert est is not None
        if ts > 1.0:
            errs.append(np.concatenate([est.p_WB - p, est.v_WB - v]))
    return np.array(errs)


def test_position_estimate_smooths_the_hil_quantisation_without_lag() -> None:
    # HIL_STATE_QUATERNION carries position in 1e-7 deg (~1.1 cm) and velocity in cm/s: used raw, the
    # estimate jumps by those steps; the inertial-aided filter tracks a manoeuvre with no lag and far less error
    a, v0 = np.array([0.4, -0.3, 0.1]), np.array([0.05, 0.2, 0.0])
    raw = _track_estimate(0.0, a, v0)
    fused = _track_estimate(0.1, a, v0)
    rms = lambda e: np.sqrt(np.mean(e**2, axis=0))  # noqa: E731
    assert rms(raw)[0] > 2e-3 and rms(raw)[3] > 2e-3  # the quantisation the raw fixes carry (north)
    assert np.all(rms(fused)[:2] < 0.5 * rms(raw)[:2])  # horizontal position
    assert np.all(rms(fused)[3:5] < 0.5 * rms(raw)[3:5])  # horizontal velocity
    assert np.all(np.abs(fused.mean(axis=0)) < 2e-3)  # no lag bias on an accelerating track


def _first_controls_after_arming(trim: tuple[float, float, float] | None) -> list[float]:
    """Actuator controls of the first lockstep step after arming in OFFBOARD, level and still, level setpoint."""
    body = RigidBodyQuad(mass_kg=2.0)
    mock = Px4Mock(Px4MockConfig(mass_kg=2.0, controller=ControllerParams(geometry=body.geometry),
                                 bench_rate_integrator=trim))
    sim, agent = MavCodec(1, 51), MavPeer(1, 191)
    hover = mock.params.get_float("MPC_THR_HOVER")
    controls: list[float] = []
    for k in range(1, 400):
        t = k * DT_NS
        for msg in body.hil_messages(sim.mav, t):  # the body is never stepped: held still, as on a bench
            mock.receive_sim(sim.encode(msg, t))
        if k % 5 == 0:
            mock.receive(agent.attitude_target((1, 0, 0, 0), hover, 7, now_ns=t), t)
        if k == 300:
            mock.receive(agent.command_long(1, 1, M.MAV_CMD_DO_SET_MODE, 1, Px4MainMode.OFFBOARD), t)
            mock.receive(agent.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1), t)
        for ep, d in mock.outbox():
            if ep == "sim" and mock.armed and not controls:
                for a in sim.decode_datagram(d):
                    if max(a.controls[:4]) > 0.0:  # the first control step after the arming
                        controls = list(a.controls[:4])
            elif ep != "sim":
                agent.feed([d])
    assert mock.armed and controls
    return controls


def test_bench_rate_integrator_arms_trimmed() -> None:
    # the test bench's trimmed hover: the flight core arms with its rate integrator holding a pitch moment
    plain = _first_controls_after_arming(None)
    up = _first_controls_after_arming((0.0, 8.0, 0.0))
    down = _first_controls_after_arming((0.0, -8.0, 0.0))
    assert max(plain) - min(plain) < 1e-6  # level and still, zero integrator: every rotor alike
    d_up = np.subtract(up, plain)
    d_down = np.subtract(down, plain)
    assert np.max(np.abs(d_up)) > 0.02  # the trim moves the rotors apart...
    assert np.all(np.sign(d_up) == -np.sign(d_down))  # ...as a moment: opposite trims, opposite split
    assert np.all(d_up[[0, 2]] * d_up[[1, 3]] < 0)  # front pair against back pair (PX4 quad-x order)


def test_absurd_simulator_states_are_refused_not_fatal() -> None:
    """A zero attitude quaternion in HIL_STATE_QUATERNION is refused (counted, the estimate kept), and a
    specific force far beyond any IMU's range is not integrated into the position estimate: the mock keeps
    answering the lockstep and its telemetry stays packable."""
    body = RigidBodyQuad()
    mock = Px4Mock(Px4MockConfig(controller=ControllerParams(geometry=body.geometry)))
    sim = MavCodec(1, 51)
    for k in range(1, 51):
        t = k * DT_NS
        msgs = body.hil_messages(sim.mav, t)
        if 20 <= k < 25:
            msgs[0].attitude_quaternion = [0.0, 0.0, 0.0, 0.0]
        if 30 <= k < 35:
            msgs[1].xacc = msgs[1].yacc = msgs[1].zacc = 3.0e38  # HIL_SENSOR at float32's edge
        for msg in msgs:
            mock.receive_sim(sim.encode(msg, t))
        mock.tick(t)
    assert len(_actuator_msgs(mock, sim)) == 50
    assert mock.counters.sim_refused == 5
    est = mock.estimate
    assert est is not None and np.isfinite(est.p_WB).all() and np.isfinite(est.v_WB).all()
    assert abs(np.linalg.norm(est.q_WB) - 1.0) < 1e-6
