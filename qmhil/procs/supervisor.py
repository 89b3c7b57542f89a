"""``qmhil supervisor``: object behaviour design and force distribution for the team (DESIGN §1, III-A/B).

Runs :class:`~qmhil.nodes.supervisor.SupervisorLogic` at ``rates.supervisor_hz`` of the shared clock:
a tick is due every supervisor period and runs on the first ``object/state`` (mocap; the plant in SITL)
at or past the due time; the trajectory time is the message's scenario time ``t_run_ns``. Each tick
publishes ``vehicle/<i>/setpoint`` (stamped with the object state's ``t_ns``), ``object/reference``
and ``supervisor/allocation`` (solve time, feasibility, margins, which agents are alive).

An object state that stops arriving stops the supervisor (its setpoints then go stale at the agents,
which hold and land). Agent liveliness is watched (DESIGN §6): once an agent's token is gone its vehicle
is out of the team and the wrench is redistributed over the others; if they cannot hold the object, the
supervisor aborts (exit 4, its liveliness dropped), so every agent holds its grasp and then lands.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from qmhil.bus import messages as bm
from qmhil.bus.messages import vec
from qmhil.bus.session import Bus
from qmhil.config import Scenario
from qmhil.nodes.safety import GraspReading
from qmhil.nodes.supervisor import ObjectEstimate, SupervisorLogic
from qmhil.procs.common import LoopMeter, bus_config, emit_stats, log, stop_on_signals

__all__ = ["main"]


def main(scenario: Scenario, *, endpoint: str | None = None) -> int:
    sc = scenario
    n = len(sc.vehicles)
    logic = SupervisorLogic(sc)
    state = logic.init_state()
    period_ns = round(1e9 / sc.rates.supervisor_hz)
    meter = LoopMeter(period_ns)
    wake = threading.Event()
    lost_agents: list[tuple[int, int]] = []
    rc = 0
    with stop_on_signals() as stop, Bus(bus_config(sc, endpoint=endpoint, role="supervisor")) as bus:
        k = bus.keys
        obj_in = bus.latest(k.object_state(), bm.ObjectState, on_update=lambda _m: wake.set())
        sp_out = [bus.publisher(k.setpoint(i), bm.VehicleSetpoint) for i in range(n)]
        ref_out = bus.publisher(k.object_reference(), bm.ObjectReference)
        alloc_out = bus.publisher(k.allocation(), bm.AllocationReport)
        last_t = [0]

        def on_agent(key: str, alive: bool) -> None:
            parsed = k.parse_alive(key)
            if parsed is not None and not alive:
                lost_agents.append((last_t[0], parsed[1]))
                log("supervisor", f"t={last_t[0] * 1e-9:.3f}: agent {parsed[1]} liveliness lost")

        status_in = [bus.latest(k.status(i), bm.AgentStatus) for i in range(n)]
        events_sent = 0
        agents = bus.watch_liveliness("agent", on_change=on_agent)
        bus.token("supervisor")
        log("supervisor", f"{n} vehicles, {sc.rates.supervisor_hz:g} Hz; waiting for object/state")
        next_due: int | None = None
        last_tick_ns, last_cue_seq, reanswers = -1, -1, 0
        last_report: bm.AllocationReport | None = None
        while not stop.is_set():
            if not wake.wait(0.1):
                continue
            wake.clear()
            o = obj_in.peek()
            if o is None:
                continue
            if o.t_ns == last_tick_ns and o.seq != last_cue_seq and last_report is not None:
                alloc_out.put(last_report)  # the plant repeated its cue: our answer was lost, repeat it
                last_cue_seq = o.seq
                reanswers += 1
                continue
            if next_due is not None and o.t_ns < next_due:
                continue
            last_tick_ns, last_cue_seq = o.t_ns, o.seq
            c0 = time.perf_counter_ns()
            due = o.t_ns if next_due is None else next_due
            next_due = due + period_ns
            if o.t_ns >= next_due:
                next_due = o.t_ns - (o.t_ns - due) % period_ns + period_ns
            last_t[0] = o.t_ns
            est = ObjectEstimate(o.t_ns, np.array(o.p_W), np.array(o.v_W), np.array(o.q_W_O), np.array(o.omega_W))
            t0 = time.perf_counter_ns()
            lost = {i for _, i in lost_agents}
            active = [i not in lost for i in range(n)] if lost else None
            readings = []
            for i in range(n):
                st_i = status_in[i].peek()
                ok = st_i is not None and st_i.control == "active"
                readings.append(GraspReading(np.array(st_i.f_hat_W) if ok else None,  # type: ignore[union-attr]
                                             np.array(st_i.f_d_W) if ok else None,  # type: ignore[union-attr]
                                             i not in lost))
            state, cmds, alloc, ref, wrench = logic.step(state, o.t_run_ns * 1e-9, est, active=active,
                                                         readings=readings)
            new_events = state.safety.events[events_sent:]
            events_sent = len(state.safety.events)
            for ev in new_events:
                log("supervisor", f"t={ev.t_s:.3f}: {ev.kind}"
                    f"{'' if ev.vehicle is None else f' (vehicle {ev.vehicle})'}: {ev.detail}")
            if lost and not alloc.feasible:
                # controlled abort (DESIGN §6): the agents left cannot hold the object; stop commanding and
                # drop our liveliness, so every agent holds its grasp and then lands on its own
                log("supervisor", f"t={o.t_ns * 1e-9:.3f}: agents {sorted(set(range(n)) - lost)} cannot hold the "
                    f"object without {sorted(lost)} ({alloc.violated}): aborting")
                rc = 4
                break
            solve_us = (time.perf_counter_ns() - t0) * 1e-3
            for i, cmd in enumerate(cmds):
                sp_out[i].put(bm.VehicleSetpoint.from_command(cmd, vehicle=i, t_ns=o.t_ns, pub_wall_ns=time.time_ns()))
            ref_out.put(bm.ObjectReference(t_ns=o.t_ns, t_run_ns=o.t_run_ns, p_W=vec(ref.p_W), v_W=vec(ref.v_W),
                                           a_W=vec(ref.a_W), q_W_O=vec(ref.q_W_O / np.linalg.norm(ref.q_W_O)),
                                           omega_W=vec(ref.omega_W)))  # fmt: skip
            meter.tick(due, o.t_ns, time.perf_counter_ns() - c0)
            last_report = bm.AllocationReport(
                t_ns=o.t_ns, t_run_ns=o.t_run_ns, feasible=bool(alloc.feasible), status=str(alloc.status),
                residual=float(alloc.residual), solve_us=float(solve_us), wrench_W=vec(wrench),
                m_hat_kg=float(state.behavior.m_hat), forces_W=tuple(vec(f) for f in alloc.forces_W),
                friction_margin_N=vec(alloc.friction_margin),
                agents_alive=tuple(sorted(agents.alive("agent"))), loop=meter.stats(), mode=state.safety.mode,
                events=tuple(bm.SafetyEventMsg(t_s=e.t_s, kind=e.kind, vehicle=-1 if e.vehicle is None else e.vehicle,
                                               detail=e.detail) for e in new_events),
            )  # fmt: skip
            alloc_out.put(last_report)
    emit_stats("supervisor", 0, {"loop": meter.as_dict(), "agents_lost": lost_agents,
                                 "setpoints_refused": sum(p.refused for p in sp_out),
                                 "reports_refused": alloc_out.refused, "object_rejected": obj_in.rejected,
                                 "reanswers": reanswers, "aborted": rc != 0})
    return rc

