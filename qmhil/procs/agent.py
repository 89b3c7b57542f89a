"""``qmhil agent --vehicle I``: one vehicle's companion computer.

Runs :class:`~qmhil.nodes.agent.AgentLogic` (force estimate, admittance, QM force control) at
``rates.agent_hz`` and talks to its autopilot only over MAVLink (:class:`~qmhil.link.AgentLink` on its
own UDP socket: bound to ``network.mavlink_agent_port_base + I``, sending to
``network.mavlink_autopilot_port_base + I``; one datagram parsed at a time). Its devices — the wrist F/T
sensor and the arm's encoders and drives — are on Zenoh (``vehicle/I/ft``, ``vehicle/I/arm/state``,
``vehicle/I/arm/command``); the supervisor's setpoint arrives on ``vehicle/I/setpoint`` and the agent
publishes ``vehicle/I/status``.

Clock: the shared clock of the device messages (SITL: the plant's). A tick is due every agent period of
that clock; it runs when an arm-state sample at or past the due time arrives (so the agent never
outruns the plant, and a stopped plant stops the agent's heartbeats too).

Security: the link to the autopilot is signed with the vehicle's key (``security.signing``): everything sent
is signed, nothing unsigned is accepted, bad frames are counted (``bad_packets``) and dropped; the bus session
uses agent ``I``'s credentials (``security.zenoh_auth``).

Safety (DESIGN §6): every input must be fresh (its TTL on the shared clock) and valid, and the
supervisor's liveliness token present (once seen); the setpoint goes through the agent's input gate
(:mod:`qmhil.nodes.gate`, staleness included), which counts what it rejects (``gate_rejected`` in the
stats) and holds the last accepted setpoint while that one is fresh. Without a usable input the agent
holds its last safe output (``control = "hold"``); after ``hold_before_land_s`` it asks the autopilot to
land (``"land"``). It never re-enters offboard on its own (the link goes LOST).
"""

from __future__ import annotations

import select
import socket
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from qmhil.bus import messages as bm
from qmhil.bus.messages import vec
from qmhil.bus.session import Bus, Wakeup
from qmhil.config import ConfigError, Scenario
from qmhil.link.agent_io import AGENT_TELEMETRY_HZ, agent_link, control_telemetry, telemetry_fresh
from qmhil.link.backend import AutopilotLink, link_stats, open_autopilot_link
from qmhil.nodes.agent import AgentLogic, AgentOutput, AgentState
from qmhil.procs.common import (
    AgentTimer,
    LoopMeter,
    ParamReadback,
    StampedReceiver,
    bus_config,
    emit_stats,
    log,
    stop_on_signals,
)
from qmhil.recording.mavlink import MavlinkBusTap, zenoh_put
from qmhil.security.setup import agent_signing, wall_clock_offset_10us

__all__ = ["AgentParams", "main"]

Control = Literal["wait", "active", "hold", "land"]


@dataclass(frozen=True)
class AgentParams:
    telemetry_ttl_s: float = 0.1
    """Autopilot attitude/position telemetry older than this (shared clock) is stale."""
    hold_before_land_s: float = 1.0
    """How long the last safe output is held on stale inputs before a landing is requested."""
    status_every: int = 2
    """Publish ``vehicle/I/status`` every this many ticks."""
    telemetry_hz: tuple[tuple[int, float], ...] = AGENT_TELEMETRY_HZ
    """SET_MESSAGE_INTERVAL requests (Hz, 0 = off): what the control law uses, nothing it does not."""
    publish_mavlink: bool = True
    """Publish the link's MAVLink frames on ``vehicle/I/mavlink`` in batches (the recorder decodes them onto
    ``vehicle/I/mavlink/<tx|rx>/<NAME>``, each frame stamped with its own link time)."""
    mavlink_batch_ticks: int = 10
    """Publish the frames every this many ticks (each batch is a bus message: one per tick cost the team more
    than the frames' content is worth to a recorder that only needs them eventually)."""
    mavlink_idle_flush_s: float = 0.2
    """Between ticks (waiting for the plant clock), frames wait at most this long (wall) for the next batch (long
    enough that a run slower than real time still batches ``mavlink_batch_ticks`` ticks)."""
    same_instant_wait_s: float = 0.02
    """Wall time a tick waits for the inputs of its own instant: the F/T sample stamped with the arm state's
    time and, at a supervisor instant, the supervisor's setpoint of that instant (they travel other routes
    than the tick's cue and can arrive just after it). Then the tick runs on the newest ones. 0 = never wait."""


def main(scenario: Scenario, vehicle: int, *, endpoint: str | None = None, params: AgentParams | None = None,
         autopilot_backend: str = "pymavlink") -> int:
    sc = scenario
    if not 0 <= vehicle < len(sc.vehicles):
        raise ConfigError(f"--vehicle {vehicle}: the scenario has {len(sc.vehicles)} vehicles")
    p = params or AgentParams()
    net = sc.network
    role = f"agent {vehicle}"
    logic = AgentLogic(sc, vehicle)
    mav_tap = MavlinkBusTap(None, f"qmhil/{sc.team.name}", vehicle) if p.publish_mavlink else None
    if autopilot_backend == "mavsdk" and sc.security.signing:
        raise ConfigError("--autopilot-backend mavsdk cannot sign MAVLink: set security.signing = false")
    signing = agent_signing(sc, vehicle, wall_clock_offset_10us())  # the vehicle's key (signing on)
    chosen_link = open_autopilot_link(autopilot_backend, agent_link(vehicle, p.telemetry_hz, tap=mav_tap,
                                                                    signing=signing))
    period_ns = round(1e9 / sc.rates.agent_hz)
    sup_period_ns = round(1e9 / sc.rates.supervisor_hz)
    meter = LoopMeter(period_ns)
    timer = AgentTimer()  # latencies and compute time, carried in the status
    readback = ParamReadback(vehicle)  # autopilot parameters, read back once at start
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind((net.host, net.mavlink_agent_port_base + vehicle))
    udp.setblocking(False)
    udp_rx = StampedReceiver(udp)
    remote = (net.host, net.mavlink_autopilot_port_base + vehicle)
    wake = Wakeup()
    wake_fds = [wake.fileno()]
    n_joints = len(sc.vehicles[vehicle].links)
    counters = {"stale_inputs": 0, "ticks_wait": 0, "ticks_hold": 0, "udp_in": 0, "udp_out": 0, "land_requests": 0,
                "reanswers": 0, "waited_same_instant": 0, "ran_without_same_instant": 0}
    try:
        with stop_on_signals() as stop, Bus(bus_config(sc, endpoint=endpoint, role="agent", index=vehicle)) as bus, \
                chosen_link as link:
            k = bus.keys
            if mav_tap is not None:
                mav_tap.put = zenoh_put(bus.session)  # the link's MAVLink frames, per tick, for the recorder
            awaiting = [False]  # a due tick is checking for, or waiting for, its instant's F/T and setpoint

            def on_input(_m: bm.BusMessage) -> None:
                if awaiting[0]:
                    wake.notify()  # only then: an F/T sample before its arm state (the usual order) wakes nobody

            def on_setpoint(m: bm.VehicleSetpoint) -> None:
                timer.on_setpoint(m)
                on_input(m)

            # direct callbacks: decoded in Zenoh's receiving thread, no hop through a Python callback thread
            sp_in = bus.latest(k.setpoint(vehicle), bm.VehicleSetpoint, on_update=on_setpoint, direct=True)
            ft_in = bus.latest(k.ft(vehicle), bm.FtSample, on_update=on_input, direct=True)
            arm_in = bus.latest(k.arm_state(vehicle), bm.ArmState, on_update=lambda _m: wake.notify(), direct=True)
            cmd_out = bus.publisher(k.arm_command(vehicle), bm.ArmCommand)
            status_out = bus.publisher(k.status(vehicle), bm.AgentStatus)
            params_out = bus.publisher(k.params(vehicle), bm.AutopilotParams)
            sup_watch = bus.watch_liveliness("supervisor")
            sup_seen = False
            bus.token("agent", vehicle)
            log(role, f"MAVLink udp {udp.getsockname()[1]} -> {remote[1]} ({autopilot_backend}); "
                      "waiting for the plant clock")
            state: AgentState | None = None
            out: AgentOutput | None = None
            control: Control = "wait"
            f_d: tuple[float, float, float] = (0.0, 0.0, 0.0)
            last_active_ns: int | None = None
            land_requested = False
            next_due: int | None = None
            now = 0
            last_tick_ns, last_cue_seq = -1, -1
            last_cmd: bm.ArmCommand | None = None
            waiting_since: tuple[int, float] | None = None  # (cue t_ns, monotonic s) of a tick awaiting inputs
            while not stop.is_set():
                # the arm state wakes the loop, the F/T sample and the setpoint too while a due tick waits for them;
                # such a tick wakes at the end of its wait at the latest, an idle loop every 0.1 s. Datagrams do not
                # wake it: they wait in the socket for the next wake (they are handled with the last tick's time
                # either way, and nothing the link answers leaves before a tick), one wake per tick instead of two.
                timeout = 0.1 if waiting_since is None else max(
                    0.0, p.same_instant_wait_s - (time.monotonic() - waiting_since[1]))
                if select.select(wake_fds, [], [], timeout)[0]:
                    wake.drain()
                for _ in range(256):
                    try:
                        d, rx_wall_ns = udp_rx.recv()
                    except (BlockingIOError, ConnectionRefusedError):
                        break
                    counters["udp_in"] += 1
                    timer.on_datagram(d, rx_wall_ns)
                    link.receive(d, now)
                if mav_tap is not None:
                    mav_tap.flush(now, older_than_s=p.mavlink_idle_flush_s)
                arm_latest = arm_in.peek()
                if arm_latest is None:
                    continue
                if arm_latest.t_ns == last_tick_ns and arm_latest.seq != last_cue_seq and last_cmd is not None:
                    cmd_out.put(last_cmd)  # the plant repeated its cue: our answer was lost, repeat it
                    last_cue_seq = arm_latest.seq
                    counters["reanswers"] += 1
                    continue
                if next_due is not None and arm_latest.t_ns < next_due:
                    continue
                awaiting[0] = True  # before the check: an input arriving after it wakes the loop
                if p.same_instant_wait_s > 0 and not _same_instant_inputs(
                        arm_latest.t_ns, ft_in.peek(), sp_in.peek(), sup_period_ns,
                        sup_seen and sup_watch.is_alive("supervisor")):
                    mono = time.monotonic()
                    if waiting_since is None or waiting_since[0] != arm_latest.t_ns:
                        waiting_since = (arm_latest.t_ns, mono)
                        counters["waited_same_instant"] += 1
                    if mono - waiting_since[1] < p.same_instant_wait_s:
                        continue
                    counters["ran_without_same_instant"] += 1
                awaiting[0] = False
                waiting_since = None
                last_tick_ns, last_cue_seq = arm_latest.t_ns, arm_latest.seq
                c0 = time.perf_counter_ns()
                now = arm_latest.t_ns
                due = now if next_due is None else next_due
                next_due = due + period_ns
                if now >= next_due:  # fell behind: skip to the present
                    next_due = now - (now - due) % period_ns + period_ns
                link.tick(now)
                if (read_back := readback.tick(link, now)) is not None:
                    params_out.put(read_back)
                tel = link.telemetry(now)
                # the newest setpoint whatever its age: the input gate (qmhil/nodes/gate.py) judges its staleness
                sp, ft, arm = sp_in.peek(), ft_in.get(now), arm_in.get(now)
                if sup_watch.is_alive("supervisor"):
                    sup_seen = True
                elif sup_seen:
                    sp = None  # its liveliness token is gone: do not wait for the setpoint's TTL
                fresh_tel = telemetry_fresh(tel, now, p.telemetry_ttl_s)
                ok = sp is not None and ft is not None and arm is not None and fresh_tel
                ok = ok and arm is not None and len(arm.theta_rad) == n_joints
                if ok:
                    assert sp is not None and ft is not None and arm is not None
                    tm = control_telemetry(tel, now, arm.theta_rad, arm.theta_dot_rad_s)
                    cmd = sp.to_command()
                    try:
                        if state is None:
                            state = logic.init_state(tm, cmd)
                        state, out = logic.step(state, tm, np.asarray(ft.f_S), cmd)
                        if out.held:  # no command to act on (stale, or gated out with none fresh to hold)
                            ok = False
                        else:
                            control, last_active_ns, land_requested = "active", now, False
                            if state.gate.last is not None:
                                f_d = vec(state.gate.last.f_e_d_W)
                    except RuntimeError:  # no safe output yet (first inputs unusable)
                        ok = False
                if not ok:
                    counters["stale_inputs"] += 1
                    if out is None:
                        control = "wait"
                        counters["ticks_wait"] += 1
                    else:
                        counters["ticks_hold"] += 1
                        control = "hold"
                        held = now - (last_active_ns or now)
                        if held >= p.hold_before_land_s * 1e9:
                            control = "land"
                            if not land_requested and tel.offboard:
                                link.request_land(now)
                                land_requested = True
                                counters["land_requests"] += 1
                                log(role, f"t={now * 1e-9:.3f}: inputs stale for {held * 1e-9:.2f} s, landing")
                if out is not None:
                    link.send_attitude_target(now, out.q_d_WB, float(out.thrust_norm))
                for d in link.outbox():  # the setpoint leaves before the arm command (the plant's lockstep cue)
                    try:
                        udp.sendto(d, remote)
                        counters["udp_out"] += 1
                    except (ConnectionRefusedError, BlockingIOError):
                        pass
                if out is not None:
                    timer.on_setpoint_sent()
                    last_cmd = bm.ArmCommand(t_ns=now, vehicle=vehicle, joint_torque_Nm=vec(out.joint_torque_Nm))
                    cmd_out.put(last_cmd)
                compute_ns = time.perf_counter_ns() - c0
                meter.tick(due, now, compute_ns)
                timer.on_tick(compute_ns)
                if meter.ticks % p.status_every == 0:
                    status_out.put(_status(vehicle, now, control, f_d, link, tel, out, state, counters, meter,
                                           timer.take()))
                if mav_tap is not None and meter.ticks % p.mavlink_batch_ticks == 0:
                    mav_tap.flush(now)
            if mav_tap is not None:
                mav_tap.flush(now)
    finally:
        udp.close()
        wake.close()
    emit_stats("agent", vehicle, {
        "loop": meter.as_dict(), "link_state": link.state.value, "link_error": link.last_error,
        "setpoints_sent": link.setpoints_sent, "setpoints_refused": link.setpoints_refused,
        "gate_accepted": state.gate.accepted if state is not None else 0,
        "gate_rejected": state.gate.counts() if state is not None else {},
        **link_stats(link), **counters,
        **({"mavlink_frames": mav_tap.sent, "mavlink_batches": mav_tap.batches} if mav_tap is not None else {}),
    })  # fmt: skip
    return 0


def _same_instant_inputs(t_ns: int, ft: bm.FtSample | None, sp: bm.VehicleSetpoint | None, sup_period_ns: int,
                         supervisor_alive: bool) -> bool:
    """The tick at ``t_ns`` has its own instant's F/T sample and, at a supervisor instant of a live
    supervisor that has already sent setpoints, that instant's setpoint (the in-process runner's order) when
    the one it holds is the previous instant's (a supervisor further behind is free-running: not awaited)."""
    if ft is None or ft.t_ns < t_ns:
        return False
    if supervisor_alive and sp is not None and t_ns % sup_period_ns == 0 and t_ns - sup_period_ns <= sp.t_ns < t_ns:
        return False
    return True


def _status(i: int, now: int, control: Control, f_d: tuple[float, float, float], link: AutopilotLink, tel: Any,
            out: AgentOutput | None, state: AgentState | None, counters: dict[str, int],
            meter: LoopMeter, timing: bm.AgentTiming) -> bm.AgentStatus:
    z3 = (0.0, 0.0, 0.0)
    if out is not None:
        ctrl = out.ctrl
        extra = {
            "f_hat_W": vec(out.f_hat_W), "f_lpf_W": vec(out.f_lpf_W), "f_d_W": f_d, "q_d_WB": vec(out.q_d_WB),
            "thrust_norm": float(out.thrust_norm), "sigma": float(ctrl.sigma), "omega_c": float(ctrl.omega_c),
            "joint_torque_Nm": vec(out.joint_torque_Nm),
        }  # fmt: skip
    else:
        extra = {"f_hat_W": z3, "f_lpf_W": z3, "f_d_W": z3, "q_d_WB": (1.0, 0.0, 0.0, 0.0), "thrust_norm": 0.0,
                 "sigma": 0.0, "omega_c": 0.0, "joint_torque_Nm": ()}  # fmt: skip
    return bm.AgentStatus(
        t_ns=now, vehicle=i, control=control, link_state=link.state.value, mode=tel.mode, armed=bool(tel.armed),
        offboard=bool(tel.offboard), link_healthy=bool(tel.link_healthy),
        rejected_inputs=state.rejected_inputs + state.gate.rejected_total if state is not None else 0,
        stale_inputs=counters["stale_inputs"],
        setpoints_sent=link.setpoints_sent, setpoints_refused=link.setpoints_refused, bad_packets=tel.bad_packets,
        timesync_rtt_ns=tel.timesync_rtt_ns, loop=meter.stats(), timing=timing, **extra,
    )  # fmt: skip

