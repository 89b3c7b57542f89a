"""``qmhil run``: supervisor, agents, PX4 mock autopilots and plant stepped in one process on a simulated clock.

The nodes are the SITL team's, on the same wires, in memory instead of sockets:

* agent i ↔ autopilot i: MAVLink 2 bytes through a :class:`~qmhil.link.pipe.LoopbackLink` between the agent's
  :class:`~qmhil.link.AgentLink` (built by :func:`qmhil.link.agent_io.agent_link`, as the SITL agent process
  builds it: heartbeat, SET_MESSAGE_INTERVAL, setpoint pre-stream, DO_SET_MODE OFFBOARD and arming with checked
  COMMAND_ACKs, SET_ATTITUDE_TARGET at the agent rate) and a PX4-personality
  :class:`~firmware_mocks.px4.Px4Mock` (the SITL mock's configuration, :func:`qmhil.sitl.px4_sitl.mock_config`,
  API link only). The agent's base attitude, rates, position and velocity are the link's decoded telemetry
  (ATTITUDE_QUATERNION, LOCAL_POSITION_NED, with the same freshness rule as the SITL agent); the link is signed
  as in SITL (``security.signing``; see :func:`vehicle_wires`); its F/T sensor and
  arm encoders are companion-computer devices read from the plant's sensors (SITL serves the same on Zenoh);
* plant ↔ autopilot i: PX4's simulator protocol as bytes — HIL_STATE_QUATERNION + HIL_SENSOR of the plant's
  vehicle sensors (:func:`qmhil.sitl.hil.hil_frames`, the SITL plant's encoder, with the wire's quantisation)
  in, one HIL_ACTUATOR_CONTROLS of the same ``time_usec`` out, lockstep at ``rates.autopilot_hz``; its motor
  commands drive the plant's rotors;
* supervisor → agents: the :class:`~qmhil.nodes.supervisor.VehicleCommand` objects directly (no bus).

Order within an instant (as the SITL plant's node lockstep orders it): sense, supervisor, agents (each sends its
setpoint, delivered to its autopilot at once), autopilots (HIL; their telemetry is delivered to the agents at
once, to be used at the next agent tick), physics.

Start. The run begins, as before the wires existed, from a trimmed hover: the grasps preloaded with the t = 0
allocation and each autopilot's rate integrator holding its arm's moment (:func:`hover_trim_torque_B`). Real
autopilots boot disarmed, so first comes a *pre-roll*, as ``qmhil sitl`` does it: the plant is held still at
its initial state (its t = 0 sensor sample repeated to the autopilots, no physics, no noise drawn), the links
run their whole sequence against the mocks — the agent streams the setpoint of its t = 0 inputs (computed from
a fresh initial state that it then discards) — and once every link reports OFFBOARD_ACTIVE (armed, in OFFBOARD,
both confirmed by heartbeats) the team is released at the next instant where every node's schedule lines up.
Each mock arms with the trimmed-hover rate integrator (``bench_rate_integrator`` of its configuration, a
test-bench initial condition like the preload; the SITL mocks arm with the same) and, at the release, its
flight core is restarted with it (:meth:`~firmware_mocks.px4.Px4Mock.preset_rate_integrator`: what the held
pre-roll integrated is discarded); each agent starts from its initial state on its link's telemetry. A link
that does not engage within :data:`MAX_PREROLL_S` of link time fails the run (``RuntimeError`` naming the
vehicle, link state and error).

Clocks (integer ns, nothing reads the wall clock except the real-time-factor measurement): scenario time ``t``
counts from the release and stamps every recorded topic; the MAVLink and HIL wires run on the link clock,
``t + preroll_ns`` (ns since the links started). ``realtime_factor`` is scenario time over the wall time after
the release; the pre-roll's link and wall time are in ``run/end``. Deterministic for a given scenario and seed.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_mocks.px4 import Px4Mock
from qmhil.bus.messages import AutopilotParams
from qmhil.config import Scenario
from qmhil.link.agent_io import AGENT_TELEMETRY_HZ, agent_link, control_telemetry, telemetry_fresh
from qmhil.link.codec import MavCodec, mavlink
from qmhil.link.mavlink_link import AgentLink, LinkState
from qmhil.link.pipe import LoopbackLink
from qmhil.nodes.agent import AgentLogic, AgentOutput, AgentState
from qmhil.nodes.safety import GraspReading
from qmhil.nodes.supervisor import ObjectEstimate, SupervisorLogic, VehicleCommand
from qmhil.plant import Plant, PlantState, VehicleSensors, state_is_sane
from qmhil.procs.common import ParamReadback
from qmhil.recording.topics import RunTopics
from qmhil.runner.metrics import MetricsAccumulator
from qmhil.security.setup import INPROCESS_SIGNING_OFFSET_10US, agent_signing, autopilot_signing, inprocess_key
from qmhil.sitl.hil import StreamFramer, hil_frames, motor_commands
from qmhil.sitl.hil import load_kernel as load_hil_kernel
from qmhil.sitl.px4_sitl import bench_trim, mock_config

__all__ = ["MAX_PREROLL_S", "TELEMETRY_TTL_S", "RunResult", "VehicleWires", "run_scenario"]

Sink = Callable[[str, int, dict[str, Any]], None]

MAX_PREROLL_S = 10.0
"""Link time allowed for every link to reach OFFBOARD_ACTIVE before the run fails."""
TELEMETRY_TTL_S = 0.1
"""Autopilot telemetry older than this is stale (the SITL agent's default ``telemetry_ttl_s``)."""
_SIM_COMPID = 51  # the simulator's MAVLink component id on the HIL link (as the SITL plant)
_M = mavlink


@dataclass
class RunResult:
    summary: dict[str, Any]
    final_state: PlantState
    links: list[dict[str, Any]] = field(default_factory=list)
    """Per vehicle: link state and counters, the mock's mode and counters (not part of ``summary.json``)."""
    diverged_at_s: float | None = None
    """Scenario time at which the plant state went non-finite (the last-resort guard); the run stopped there."""
    autopilot_readback: dict[int, AutopilotParams] = field(default_factory=dict)
    """Per vehicle: the autopilot parameters its agent read back over MAVLink during the pre-roll."""


@dataclass
class VehicleWires:
    """One vehicle's wires: the agent's link, its mock autopilot, the MAVLink pipe and the HIL byte link."""

    index: int
    link: AgentLink
    mock: Px4Mock
    pipe: LoopbackLink
    hil_codec: MavCodec
    """The plant's side of the HIL link (encodes HIL_STATE_QUATERNION / HIL_SENSOR)."""
    hil_framer: StreamFramer
    """Decodes the mock's HIL_ACTUATOR_CONTROLS stream."""
    stale_ticks: int = 0
    """Agent ticks whose autopilot telemetry was stale (the last output was held)."""

    def hil_step(self, t_link_ns: int, s: VehicleSensors) -> np.ndarray:
        """Send the HIL pair for ``s`` at ``t_link_ns``; the motor commands of the mock's lockstep answer."""
        self.mock.receive_sim(hil_frames(self.hil_codec, t_link_ns, s))
        self.pipe.pump(t_link_ns)  # telemetry to the agent; the simulator's bytes land in pipe.other
        time_usec = t_link_ns // 1000
        motor: np.ndarray | None = None
        for ep, data in self.pipe.other:
            if ep != self.mock.config.sim_endpoint:
                continue
            for msg in self.hil_framer.feed(data):
                if msg.get_msgId() == _M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS and int(msg.time_usec) == time_usec:
                    motor = motor_commands(msg)
        self.pipe.other.clear()
        self.mock.drain_events()
        if motor is None:
            raise RuntimeError(f"vehicle {self.index}: no HIL_ACTUATOR_CONTROLS for time_usec {time_usec} "
                               "(lockstep broken)")
        return motor

    def stats(self) -> dict[str, Any]:
        c = self.mock.counters
        return {
            "link_state": self.link.state.value, "link_error": self.link.last_error,
            "setpoints_sent": self.link.setpoints_sent, "setpoints_refused": self.link.setpoints_refused,
            "link_bad_packets": self.link.codec_stats.bad_total, "stale_telemetry_ticks": self.stale_ticks,
            "mock_nav_state": self.mock.nav_state.value, "mock_armed": self.mock.armed,
            "mock_failsafes": c.failsafes, "mock_setpoints_used": c.setpoints_used,
            "mock_setpoints_rejected": c.setpoints_rejected, "link_signed_ok": self.link.codec_stats.signed_ok,
            "mock_signing_drops": c.unsigned_rejected + c.bad_signature + c.replayed + c.stale_timestamp,
        }  # fmt: skip


def vehicle_wires(sc: Scenario, i: int, bench_rate_integrator: tuple[float, float, float] | None = None
                  ) -> VehicleWires:
    """Agent link, mock autopilot (the SITL mock's configuration, no GCS link) and pipes of vehicle ``i``; with
    ``security.signing``, both ends sign and verify as in SITL, with a key derived from the scenario and a fixed
    signing epoch (:mod:`qmhil.security.setup`: deterministic, no key files)."""
    key, offset = inprocess_key(sc, i), INPROCESS_SIGNING_OFFSET_10US
    mock = Px4Mock(mock_config(sc, i, bench_rate_integrator=bench_rate_integrator, gcs=False,
                               signing=autopilot_signing(sc, i, offset, key)))
    link = agent_link(i, AGENT_TELEMETRY_HZ, signing=agent_signing(sc, i, offset, key))
    return VehicleWires(i, link, mock, LoopbackLink(link, mock, endpoint="api"), MavCodec(i + 1, _SIM_COMPID),
                        StreamFramer(MavCodec(i + 1, _SIM_COMPID, lean=True)))


def run_scenario(sc: Scenario, *, duration_s: float | None = None, progress: Callable[[float], None] | None = None,
                 sink: Sink | None = None) -> RunResult:
    """Run ``sc`` to its end (or ``duration_s``). ``sink(topic, t_ns, fields)`` receives the time series.

    Every message goes through one :class:`~qmhil.recording.topics.RunTopics` path to both the sink and the
    metrics, so the summary can be recomputed from the recording.
    """
    rng = np.random.default_rng(sc.random_seed)
    duration = sc.duration_s if duration_s is None else duration_s
    plant = Plant(sc)
    plant.load_kernels()  # not inside the timed loop
    load_hil_kernel()
    sup = SupervisorLogic(sc)
    n = len(sc.vehicles)
    agents = [AgentLogic(sc, i) for i in range(n)]
    m_arm = [len(v.links) for v in sc.vehicles]

    # t = 0: the allocation for holding the object at rest sets the grasp preload
    sup_state = sup.init_state()
    o0 = ObjectEstimate(0, np.asarray(sc.object.initial_position_W_m, float), np.zeros(3),
                        np.array([1.0, 0, 0, 0]), np.zeros(3))
    sup_state, cmds, alloc, ref, wrench = sup.step(sup_state, 0.0, o0)
    preload = np.array([-c.f_e_d_W for c in cmds])
    ps = plant.initial_state(preload)
    sensors, mocap = plant.sense(ps, rng)

    dt_ns = plant.dt_ns
    periods = {
        "supervisor": round(1e9 / sc.rates.supervisor_hz),
        "agent": round(1e9 / sc.rates.agent_hz),
        "autopilot": round(1e9 / sc.rates.autopilot_hz),
    }
    metrics = MetricsAccumulator(n)
    topics = RunTopics(plant, sink, metrics)
    # each mock arms with its trimmed hover's rate integrator (the SITL mocks too: a test-bench condition)
    wires = [vehicle_wires(sc, i, bench_trim(sc, i, plant, ps)) for i in range(n)]
    for i, w in enumerate(wires):
        w.link.tap = topics.mavlink_tap(i)  # every MAVLink message both ways, recorded (with a sink)
    wall_pre0 = time.perf_counter()
    preroll_ns, readback = _preroll(wires, agents, sensors, cmds, dt_ns, periods)
    preroll_wall = time.perf_counter() - wall_pre0
    topics.link_offset_ns = preroll_ns
    for w in wires:  # released from the trimmed hover: what the held pre-roll integrated is discarded
        trim = w.mock.config.bench_rate_integrator
        assert trim is not None
        w.mock.preset_rate_integrator(np.asarray(trim))

    ag_states: list[AgentState | None] = [None] * n
    outs: list[AgentOutput | None] = [None] * n
    motor = np.zeros((n, 4))
    torque = np.zeros((n, max(m_arm)))
    steps = int(round(duration * 1e9 / dt_ns))
    wall0 = time.perf_counter()
    last_progress = 0
    commands: list[VehicleCommand] = cmds
    sup_seq = 0
    diverged_at: float | None = None
    for k in range(steps):
        t_ns = k * dt_ns
        t_link = t_ns + preroll_ns
        due_sup = t_ns % periods["supervisor"] == 0
        due_ag = t_ns % periods["agent"] == 0
        due_ap = t_ns % periods["autopilot"] == 0
        if due_sup or due_ag or due_ap:
            sensors, mocap = plant.sense(ps, rng)
        if due_sup:
            obj = ObjectEstimate(t_ns, mocap.p_W, mocap.v_W, mocap.q_WO, mocap.omega_W)
            readings = [GraspReading(o.f_hat_W, c.f_e_d_W if c.mode == "grasp" else None) if o is not None
                        else GraspReading(None, None) for o, c in zip(outs, commands, strict=True)]
            t0 = time.perf_counter_ns()
            sup_state, commands, alloc, ref, wrench = sup.step(sup_state, t_ns * 1e-9, obj, readings=readings)
            solve_us = (time.perf_counter_ns() - t0) * 1e-3
            sup_seq += 1  # stamped as the bus stamps them (link clock, per-publisher seq): the agents' gate checks both
            commands = [_stamp(c, t_link, sup_seq) for c in commands]
            topics.supervisor(t_ns, ps, ref, alloc, wrench, solve_us, sup_state.behavior.m_hat, sup_state.safety)
        if due_ag:
            topics.contacts(t_ns, ps)
            for i, w in enumerate(wires):
                s = sensors[i]
                w.link.tick(t_link)
                tel = w.link.telemetry(t_link)
                out = outs[i]
                if telemetry_fresh(tel, t_link, TELEMETRY_TTL_S):
                    tm = control_telemetry(tel, t_link, s.theta, s.theta_dot)
                    st = ag_states[i]
                    if st is None:
                        st = agents[i].init_state(tm, cmds[i])
                    ag_states[i], out = agents[i].step(st, tm, s.ft_S, commands[i])
                    outs[i] = out
                    topics.agent(t_ns, i, commands[i], out)
                else:
                    w.stale_ticks += 1  # hold the last output, as the SITL agent does
                if out is None:
                    raise RuntimeError(f"vehicle {i}: no fresh autopilot telemetry at the release "
                                       f"(link {w.link.state.value}: {w.link.last_error})")
                w.link.send_attitude_target(t_link, out.q_d_WB, float(out.thrust_norm))
                w.pipe.pump(t_link)
                torque[i, : m_arm[i]] = out.joint_torque_Nm
        if due_ap:
            # the last-resort guard: the plant stays finite for any input (saturated at its boundary, ground
            # contacts, a singularity-free base), so this stops a run only if that failed; keep what was recorded
            if not state_is_sane(ps, math.inf):
                diverged_at = t_ns * 1e-9
                topics.emit("truth/event", t_ns, {"t_s": diverged_at, "kind": "diverged", "vehicle": -1,
                                                  "detail": "non-finite or unbounded plant state"})
                break
            for i, w in enumerate(wires):
                motor[i] = w.hil_step(t_link, sensors[i])
        ps = plant.step(ps, motor, torque)
        topics.plant(k, ps)
        if progress is not None and k - last_progress >= 500:
            last_progress = k
            progress(ps.t_ns * 1e-9)
    wall = time.perf_counter() - wall0
    reached_s = (steps * dt_ns if diverged_at is None else ps.t_ns) * 1e-9
    topics.end(ps.t_ns, duration_s=reached_s, wall_s=wall, steps=steps, preroll_s=preroll_ns * 1e-9,
               preroll_wall_s=preroll_wall)
    summary = metrics.summary()
    links = [w.stats() | {"gate_rejected": st.gate.counts() if st is not None else {}}
             for w, st in zip(wires, ag_states, strict=True)]
    return RunResult(summary, ps, links, diverged_at, readback)


def _stamp(c: VehicleCommand, t_ns: int, seq: int) -> VehicleCommand:
    return dataclasses.replace(c, t_ns=t_ns, seq=seq)


def _preroll(wires: list[VehicleWires], agents: list[AgentLogic], sensors0: list[VehicleSensors],
             cmds: list[VehicleCommand], dt_ns: int, periods: dict[str, int]
             ) -> tuple[int, dict[int, AutopilotParams]]:
    """Engage every link with the plant held still; the link time (ns) at which the team is released, and
    the autopilot parameters each agent read back over MAVLink meanwhile (as the SITL agents do)."""
    readers = [ParamReadback(w.index) for w in wires]
    readback: dict[int, AutopilotParams] = {}
    align = math.lcm(dt_ns, *periods.values())
    if align > 1_000_000_000:
        align = math.lcm(dt_ns, periods["autopilot"])
    setpoints: list[tuple[np.ndarray, float] | None] = [None] * len(wires)
    max_ns = int(MAX_PREROLL_S * 1e9)
    engaged = False
    t = 0
    while not (engaged and t % align == 0):
        if t > max_ns:
            bad = [f"vehicle {w.index}: link {w.link.state.value} ({w.link.last_error}), mock "
                   f"{w.mock.nav_state.value}{' armed' if w.mock.armed else ''}"
                   for w in wires if w.link.state != LinkState.OFFBOARD_ACTIVE]
            raise RuntimeError(f"autopilots not in OFFBOARD after {MAX_PREROLL_S:g} s of pre-roll: {'; '.join(bad)}")
        if t % periods["agent"] == 0:
            for i, w in enumerate(wires):
                w.link.tick(t)
                tel = w.link.telemetry(t)
                if setpoints[i] is None and telemetry_fresh(tel, t, TELEMETRY_TTL_S):
                    s = sensors0[i]
                    tm = control_telemetry(tel, t, s.theta, s.theta_dot)
                    _, out = agents[i].step(agents[i].init_state(tm, cmds[i]), tm, s.ft_S, cmds[i])
                    setpoints[i] = (out.q_d_WB, float(out.thrust_norm))
                sp = setpoints[i]
                if sp is not None:
                    w.link.send_attitude_target(t, sp[0], sp[1])
                if (got := readers[i].tick(w.link, t)) is not None:
                    readback[w.index] = got
                w.pipe.pump(t)
        if t % periods["autopilot"] == 0:
            for i, w in enumerate(wires):
                w.hil_step(t, sensors0[i])  # held still: the motor commands move nothing
        t += dt_ns
        engaged = engaged or all(w.link.state == LinkState.OFFBOARD_ACTIVE for w in wires)
    return t, readback
