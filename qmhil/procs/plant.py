"""``qmhil plant``: the SITL physics behind PX4's simulator interface, and the companion devices on Zenoh.

Clock: the plant owns time. ``t_ns`` on every wire is the simulator clock (ns since the plant started);
it advances one physics period (``rates.plant_hz``) per step, paced against the wall clock at ``speed``
(1.0 = real time; slower if the machine cannot keep up).

Autopilots (PX4 SITL or a mock) connect as TCP clients to ``network.simulator_port_base + i``. Lockstep
at ``rates.autopilot_hz``: the plant sends HIL_STATE_QUATERNION + HIL_SENSOR to every autopilot, waits
for each one's HIL_ACTUATOR_CONTROLS of that instant, then integrates with those motor commands held.

Start: the team begins grasping the object in a trimmed hover (the same initial condition as
``qmhil run``), but real autopilots boot disarmed. So the plant *holds* the world still
(``phase = "hold"``: sensors keep reporting, physics does not integrate) until every autopilot reports
armed in its actuator messages, then releases it (``phase = "run"``); scenario time ``t_run_ns`` counts
from the release.

Node lockstep (default on): the plant also waits, at each instant it publishes, for the supervisor's
allocation report and every engaged agent's arm command stamped with that instant, so the companion
computers never fall behind the simulated world however loaded the machine is (PX4's lockstep, carried
to the bus nodes); the order within an instant is the in-process runner's (supervisor, agents,
autopilots, physics). Off: the nodes free-run against the paced clock. ``--node-lag N`` keeps a bound but
lets it trail by N of each node's periods: at an instant the plant publishes the cues and waits only for the
answers to the instant N periods before, so the round trips (two Zenoh hops each way and the nodes' compute)
overlap the integration instead of adding to it. An answer then takes effect when it arrives, up to N periods
late, as with free-running nodes. A node further behind holds the world until it answers; it answers the
newest cue, so the ticks in between are skipped (an agent counts them as late ticks).

Zenoh: ``vehicle/<i>/ft`` and ``vehicle/<i>/arm/state`` at ``rates.agent_hz``; ``object/state`` (mocap)
and ``plant/truth`` (for the recorder) at ``rates.supervisor_hz``, at the same instants. Joint torques come
from ``vehicle/<i>/arm/command``; a missing, stale or malformed command leaves that arm unpowered.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qmhil.bus import messages as bm
from qmhil.bus.messages import vec
from qmhil.bus.session import Bus, Latest, TypedPublisher
from qmhil.config import Scenario
from qmhil.link.codec import MavCodec, mavlink
from qmhil.nodes.supervisor import ObjectEstimate, SupervisorLogic
from qmhil.plant import Plant, PlantState, state_is_sane
from qmhil.procs.common import LoopMeter, bus_config, emit_stats, log, stop_on_signals
from qmhil.sitl.hil import StreamFramer, armed, hil_frames, motor_commands
from qmhil.sitl.hil import load_kernel as load_hil_kernel

__all__ = ["ContactLog", "initial_plant_state", "main"]

_SIM_COMPID = 51
REPUBLISH_S = 0.05
"""Node lockstep: wall time after which an unanswered cue (object state, arm state) is sent again."""
_MAX_NEW_CONTACTS = 1000


class PlantError(RuntimeError):
    pass


def initial_plant_state(sc: Scenario, plant: Plant) -> PlantState:
    """The scenario's initial condition: each grasp preloaded with the allocation for the object at rest."""
    sup = SupervisorLogic(sc)
    o0 = ObjectEstimate(0, np.asarray(sc.object.initial_position_W_m, float), np.zeros(3),
                        np.array([1.0, 0, 0, 0]), np.zeros(3))  # fmt: skip
    _, cmds, *_ = sup.step(sup.init_state(), 0.0, o0)
    return plant.initial_state(np.array([-c.f_e_d_W for c in cmds]))


class ContactLog:
    """Contact events over every physics step (the summary's friction margin, new-contact times, and the
    vehicles' crashes and touchdowns with their impact speeds)."""

    def __init__(self, n: int) -> None:
        self.min_margin = math.inf
        self.new_contact_t: list[float] = []
        self.crashes: list[bm.GroundEvent] = []
        self.touchdowns: list[bm.GroundEvent] = []
        self._engaged = [True] * n  # every grasp starts engaged
        self._env = False
        self._ground_changes = 0
        self._counts = [(0, 0)] * n  # per vehicle (crashes, touchdowns) seen

    def on_plant(self, ps: PlantState) -> None:
        t = ps.t_ns * 1e-9
        for i, c in enumerate(ps.contacts):
            if c.engaged:
                if c.margin_N < self.min_margin:  # NaN never compares smaller
                    self.min_margin = float(c.margin_N)
                if not self._engaged[i]:
                    self.new_contact_t.append(t)
            self._engaged[i] = bool(c.engaged)
        if ps.env_in_contact and not self._env:
            self.new_contact_t.append(t)
        self._env = bool(ps.env_in_contact)
        if ps.ground_changes != self._ground_changes:  # a touchdown or a lift-off somewhere (rare)
            self._ground_changes = ps.ground_changes
            for i, v in enumerate(ps.vehicles):
                c0, d0 = self._counts[i]
                if (v.crashes, v.touchdowns) == (c0, d0):
                    continue
                ev = bm.GroundEvent(vehicle=i, t_s=round(t, 6), impact_speed_m_s=float(v.impact_speed_m_s))
                (self.crashes if v.crashes > c0 else self.touchdowns).append(ev)
                self._counts[i] = (v.crashes, v.touchdowns)


class NodeSync:
    """Lockstep of the bus nodes: which instant each supervisor/agent has answered, and waiting for it.

    A node is *engaged* once it has answered any instant; :meth:`wait` returns when every engaged node of
    a role has answered instant ``t_ns`` (or later), or after the timeout, which disengages the late
    ones until they answer again (a dead node stalls the plant once, not every tick).

    ``lag_ns`` per role: a wait at ``t_ns`` asks only for the answer to ``t_ns - lag_ns`` (the plant's
    ``--node-lag``: a node's answer to one cue may arrive while the plant integrates the next period, and the
    plant stops only for a node more than the lag behind; an answer to a later instant counts, so such a node
    catches up by answering the newest cue).
    """

    def __init__(self, timeout_s: float, lag_ns: dict[str, int] | None = None) -> None:
        self.timeout_s = timeout_s
        self.lag_ns = dict(lag_ns or {})
        self._cond = threading.Condition()
        self._seen: dict[tuple[str, int], int] = {}
        self._engaged: set[tuple[str, int]] = set()
        self._awaiting: tuple[str, int] | None = None  # (role, t_ns) of the wait in progress
        self.waits = 0
        self.republished = 0
        self.timeouts: dict[str, int] = {}

    def answer(self, role: str, i: int) -> Any:
        def on(msg: bm.BusMessage) -> None:
            with self._cond:
                node = (role, i)
                self._seen[node] = max(self._seen.get(node, -1), msg.t_ns)
                self._engaged.add(node)
                # wake the waiting loop only when this answer completes what it waits for, not once per node
                if self._awaiting is not None and self._awaiting[0] == role and not self._late(*self._awaiting):
                    self._cond.notify_all()

        return on

    def _late(self, role: str, t_ns: int) -> list[tuple[str, int]]:
        return [n for n in self._engaged if n[0] == role and self._seen.get(n, -1) < t_ns]

    def wait(self, role: str, t_ns: int, stop: threading.Event,
             republish: Callable[[list[int]], None] | None = None) -> list[str]:
        """Wait for every engaged ``role`` node to answer ``t_ns`` (less the role's lag); the names of those
        that did not.

        Every :data:`REPUBLISH_S` without an answer, ``republish(indices)`` sends the cue again (a DROP
        topic may lose a message; the nodes answer a repeated cue with their last answer).
        """
        t_ns -= self.lag_ns.get(role, 0)
        start = time.monotonic()
        end = start + self.timeout_s
        next_cue = start + REPUBLISH_S
        with self._cond:
            self.waits += 1
            self._awaiting = (role, t_ns)
            try:
                return self._wait(role, t_ns, stop, republish, end, next_cue)
            finally:
                self._awaiting = None

    def _wait(self, role: str, t_ns: int, stop: threading.Event, republish: Callable[[list[int]], None] | None,
              end: float, next_cue: float) -> list[str]:
        """:meth:`wait`'s loop, with the condition held."""
        while True:
            late = self._late(role, t_ns)
            if not late or stop.is_set():
                return []
            now = time.monotonic()
            if republish is not None and now >= next_cue:
                self.republished += len(late)
                self._cond.release()
                try:
                    republish([n[1] for n in late])
                finally:
                    self._cond.acquire()
                next_cue = now + REPUBLISH_S
            left = end - time.monotonic()
            if left <= 0:
                for n in late:
                    self._engaged.discard(n)
                    name = f"{n[0]}-{n[1]}"
                    self.timeouts[name] = self.timeouts.get(name, 0) + 1
                    log("plant", f"lockstep: {name} did not answer t = {t_ns * 1e-9:.3f} s within "
                                 f"{self.timeout_s:g} s; not waiting for it until it answers again")
                return [f"{n[0]}-{n[1]}" for n in late]
            self._cond.wait(min(left, REPUBLISH_S))


@dataclass
class _Autopilot:
    index: int
    sock: socket.socket
    framer: StreamFramer
    codec: MavCodec
    armed: bool = False
    bytes_in: int = 0
    actuator_msgs: int = 0
    stale_actuators: int = 0


@dataclass
class _Pubs:
    ft: list[TypedPublisher[bm.FtSample]]
    arm: list[TypedPublisher[bm.ArmState]]
    obj: TypedPublisher[bm.ObjectState]
    truth: TypedPublisher[bm.PlantTruth]
    arm_cmd: list[Latest[bm.ArmCommand]] = field(default_factory=list)


def main(scenario: Scenario, *, speed: float = 1.0, duration_s: float | None = None,
         endpoint: str | None = None, node_lockstep: bool = True, node_lag: int = 0,
         node_timeout_s: float = 1.0) -> int:
    """Run the plant until SIGINT/SIGTERM (or ``duration_s`` of scenario time after the release).

    ``node_lockstep``: also wait, at each instant it publishes, for the supervisor's report and every
    engaged agent's arm command (at most ``node_timeout_s`` of wall time each): of that instant with
    ``node_lag`` 0, else of the instant ``node_lag`` of the node's periods before (see the module docstring).
    """
    if not speed > 0:
        raise ValueError("speed must be positive")
    if node_lag < 0:
        raise ValueError("node_lag must be >= 0")
    sc = scenario
    net = sc.network
    n = len(sc.vehicles)
    with stop_on_signals() as stop:
        servers = [_listen(net.host, net.simulator_port_base + i) for i in range(n)]
        try:
            with Bus(bus_config(sc, endpoint=endpoint, role="plant")) as bus:
                k = bus.keys
                lag = {"agent": node_lag * round(1e9 / sc.rates.agent_hz),
                       "supervisor": node_lag * round(1e9 / sc.rates.supervisor_hz)}
                sync = NodeSync(node_timeout_s, lag) if node_lockstep else None
                pubs = _Pubs(
                    ft=[bus.publisher(k.ft(i), bm.FtSample) for i in range(n)],
                    arm=[bus.publisher(k.arm_state(i), bm.ArmState) for i in range(n)],
                    obj=bus.publisher(k.object_state(), bm.ObjectState),
                    truth=bus.publisher(k.plant_truth(), bm.PlantTruth),
                    arm_cmd=[bus.latest(k.arm_command(i), bm.ArmCommand,
                                        on_update=sync.answer("agent", i) if sync else None) for i in range(n)],
                )
                if sync is not None:
                    bus.latest(k.allocation(), bm.AllocationReport, on_update=sync.answer("supervisor", 0))
                bus.token("plant")
                log("plant", f"simulator ports {net.simulator_port_base}..{net.simulator_port_base + n - 1}, "
                             f"waiting for {n} autopilots")
                aps = _accept_all(servers, stop)
                if aps is None:
                    emit_stats("plant", 0, {"stopped": "before autopilots connected"})
                    return 0
                log("plant", "all autopilots connected; holding the team until every autopilot is armed")
                stats = _run(sc, aps, pubs, stop, speed, duration_s, sync)
                emit_stats("plant", 0, stats)
                return 0
        except PlantError as e:
            log("plant", f"error: {e}")
            return 3
        finally:
            for s in servers:
                s.close()


def _run(sc: Scenario, aps: list[_Autopilot], pubs: _Pubs, stop: threading.Event, speed: float,
         duration_s: float | None, sync: NodeSync | None) -> dict[str, Any]:
    plant = Plant(sc)
    plant.load_kernels()  # before the autopilots' first lockstep wait, not inside it
    load_hil_kernel()
    rng = np.random.default_rng(sc.random_seed)
    ps = initial_plant_state(sc, plant)
    n = len(sc.vehicles)
    m_arm = [len(v.links) for v in sc.vehicles]
    dt_ns = plant.dt_ns
    hil_ns = round(1e9 / sc.rates.autopilot_hz)
    ag_ns = round(1e9 / sc.rates.agent_hz)
    sup_ns = round(1e9 / sc.rates.supervisor_hz)
    metrics = ContactLog(n)
    meter = LoopMeter(hil_ns)
    motor = np.zeros((n, 4))
    torque = np.zeros((n, max(m_arm)))
    torque_from: list[bm.ArmCommand | None] = [None] * n  # the command each row of ``torque`` holds (None: zero)
    stale_torque = [0] * n
    phase: bm.Phase = "hold"
    t = 0
    next_hil = next_ag = next_sup = 0
    wall0 = time.monotonic_ns()
    wall_release: int | None = None
    t_release: int | None = None
    waits_us: list[float] = []
    round_trip_us: dict[str, list[float]] = {"supervisor": [], "agent": []}
    sensors: Any = None
    mocap: Any = None
    while not stop.is_set():
        c0 = time.perf_counter_ns()
        node_wait_ns = 0
        due_hil, due_ag, due_sup = t >= next_hil, t >= next_ag, t >= next_sup
        if due_hil or due_ag or due_sup:
            if due_hil and not _state_finite(ps):
                raise PlantError(f"physics diverged: non-finite state at t_run = {ps.t_ns * 1e-9:.3f} s "
                                 f"(vehicles {_nonfinite_vehicles(ps)}, object finite: "
                                 f"{bool(np.all(np.isfinite(ps.object.p_W)))})")
            sensors, mocap = plant.sense(ps, rng)
        t_run = ps.t_ns
        if due_sup:
            next_sup += sup_ns
            rtf = (t_run / (time.monotonic_ns() - wall_release)) if wall_release and t_run else 0.0
            pubs.truth.put(_truth(t, phase, ps, metrics, rtf, meter.stats()))
            obj_msg = bm.ObjectState(t_ns=t, t_run_ns=t_run, phase=phase, p_W=vec(mocap.p_W), v_W=vec(mocap.v_W),
                                     q_W_O=vec(mocap.q_WO / np.linalg.norm(mocap.q_WO)), omega_W=vec(mocap.omega_W))
            pubs.obj.put(obj_msg)
            if sync is not None:
                w0 = time.perf_counter_ns()
                sync.wait("supervisor", t, stop, _reput(pubs.obj, obj_msg))
                dw = time.perf_counter_ns() - w0
                node_wait_ns += dw
                round_trip_us["supervisor"].append(dw * 1e-3)
        if due_ag:
            next_ag += ag_ns
            cues = [(bm.FtSample(t_ns=t, vehicle=i, f_S=vec(s.ft_S)),
                     bm.ArmState(t_ns=t, vehicle=i, theta_rad=vec(s.theta), theta_dot_rad_s=vec(s.theta_dot)))
                    for i, s in enumerate(sensors)]  # fmt: skip

            def cue(indices: list[int], cues: list[tuple[bm.FtSample, bm.ArmState]] = cues) -> None:
                for i in indices:
                    pubs.ft[i].put(cues[i][0])
                    pubs.arm[i].put(cues[i][1])  # the arm state is the agent's tick cue: after the F/T

            cue(list(range(n)))
            if sync is not None:
                w0 = time.perf_counter_ns()
                sync.wait("agent", t, stop, cue)
                dw = time.perf_counter_ns() - w0
                node_wait_ns += dw
                round_trip_us["agent"].append(dw * 1e-3)
        for i in range(n):
            cmd = pubs.arm_cmd[i].get(t)
            if cmd is not None and cmd.vehicle == i and len(cmd.joint_torque_Nm) == m_arm[i]:
                if cmd is not torque_from[i]:  # a command holds until the next one (or until it goes stale)
                    torque[i, : m_arm[i]] = cmd.joint_torque_Nm
                    torque_from[i] = cmd
            else:
                if torque_from[i] is not None:
                    torque[i, :] = 0.0
                    torque_from[i] = None
                stale_torque[i] += phase == "run"
        wait_ns = 0
        if due_hil:
            next_hil += hil_ns
            for ap in aps:
                try:
                    data = hil_frames(ap.codec, t, sensors[ap.index])
                except (struct.error, OverflowError, ValueError) as e:  # a state beyond the wire's ranges
                    raise PlantError(f"vehicle {ap.index}: state not representable in HIL messages at "
                                     f"t_run = {ps.t_ns * 1e-9:.3f} s ({e})") from None
                _send(ap, data)
            w0 = time.perf_counter_ns()
            if not _await_actuators(aps, t // 1000, motor, stop):
                break
            wait_ns = time.perf_counter_ns() - w0
            waits_us.append(wait_ns * 1e-3)
            if phase == "hold" and all(ap.armed for ap in aps):
                phase, t_release, wall_release = "run", t, time.monotonic_ns()
                log("plant", f"all autopilots armed at t = {t * 1e-9:.3f} s: releasing the team")
        if phase == "run":
            ps = plant.step(ps, motor, torque)
            metrics.on_plant(ps)
        t += dt_ns
        if due_hil:
            busy_ns = time.perf_counter_ns() - c0 - wait_ns - node_wait_ns
            meter.tick(t - dt_ns, int((time.monotonic_ns() - wall0) * speed), busy_ns)
            ahead_ns = int(t / speed) - (time.monotonic_ns() - wall0)
            if ahead_ns > 0:
                time.sleep(ahead_ns * 1e-9)
            elif -ahead_ns > 50 * hil_ns / speed:
                wall0 = time.monotonic_ns() - int(t / speed)  # far behind: do not burst to catch up
        if duration_s is not None and phase == "run" and ps.t_ns >= duration_s * 1e9:
            break
    wall = (time.monotonic_ns() - wall_release) * 1e-9 if wall_release else 0.0
    return {
        "t_sim_s": t * 1e-9,
        "t_release_s": None if t_release is None else t_release * 1e-9,
        "t_run_s": ps.t_ns * 1e-9,
        "realtime_factor": (ps.t_ns * 1e-9 / wall) if wall > 0 else None,
        "physics_hz_wall": (ps.t_ns / dt_ns / wall) if wall > 0 else None,
        "lockstep": meter.as_dict(),
        "lockstep_wait_us_p50": _pct(waits_us, 50),
        "lockstep_wait_us_p99": _pct(waits_us, 99),
        "actuator_msgs": [ap.actuator_msgs for ap in aps],
        "stale_arm_command_steps": stale_torque,
        "arm_command_rejected": [h.rejected for h in pubs.arm_cmd],
        "node_lockstep": None if sync is None else {
            "waits": sync.waits, "republished": sync.republished, "timeouts": sync.timeouts, "lag_ns": sync.lag_ns,
            # cue published → every node's answer received (Zenoh both ways + the nodes' compute), µs; with a lag,
            # the plant's wait for the answers to the cue a lag before
            "round_trip_us": {role: {"p50": _pct(v, 50), "p99": _pct(v, 99)} for role, v in round_trip_us.items()},
        },
        "slip_events": ps.slip_events,
        "crashes": len(metrics.crashes),
        "touchdowns": len(metrics.touchdowns),
        "inputs_saturated": ps.inputs_saturated,
        "inputs_nonfinite": ps.inputs_nonfinite,
    }


def _pct(x: list[float], q: float) -> float | None:
    return float(np.percentile(x, q)) if x else None


def _reput(pub: TypedPublisher[Any], msg: Any) -> Callable[[list[int]], None]:
    return lambda _late: None if pub.put(msg) else None


def _state_finite(ps: PlantState) -> bool:
    return state_is_sane(ps, math.inf)  # |x| < inf: the finiteness test, in one comparison over the whole state


def _nonfinite_vehicles(ps: PlantState) -> list[int]:
    return [i for i, v in enumerate(ps.vehicles) if not (np.all(np.isfinite(v.q)) and np.all(np.isfinite(v.v)))]


def _truth(t: int, phase: bm.Phase, ps: PlantState, metrics: ContactLog, rtf: float,
           loop: bm.LoopStats) -> bm.PlantTruth:
    o = ps.object
    margin = metrics.min_margin
    return bm.PlantTruth(
        t_ns=t, t_run_ns=ps.t_ns, phase=phase, object_p_W=vec(o.p_W), object_v_W=vec(o.v_W),
        object_q_W_O=vec(o.q_WO / np.linalg.norm(o.q_WO)), object_mass_kg=float(o.mass_kg),
        contact_f_e_W=tuple(vec(c.f_e_W) for c in ps.contacts),
        contact_engaged=tuple(bool(c.engaged) for c in ps.contacts),
        contact_margin_N=tuple(float(c.margin_N) for c in ps.contacts), env_in_contact=bool(ps.env_in_contact),
        slip_events=int(ps.slip_events), contact_losses=int(ps.contact_losses),
        min_friction_margin_N=float(margin) if np.isfinite(margin) else None,
        new_contacts_s=tuple(round(x, 6) for x in metrics.new_contact_t[:_MAX_NEW_CONTACTS]),
        realtime_factor=float(rtf), loop=loop, vehicle_q=tuple(tuple(float(x) for x in v.q) for v in ps.vehicles),
        vehicle_on_ground=tuple(bool(v.on_ground) for v in ps.vehicles),
        crashes=tuple(metrics.crashes[:_MAX_NEW_CONTACTS]), touchdowns=tuple(metrics.touchdowns[:_MAX_NEW_CONTACTS]),
        inputs_saturated=int(ps.inputs_saturated), inputs_nonfinite=int(ps.inputs_nonfinite),
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------- sockets
def _listen(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        raise PlantError(f"cannot listen on {host}:{port}: {e}") from None
    s.listen(1)
    s.setblocking(False)
    return s


def _accept_all(servers: list[socket.socket], stop: threading.Event) -> list[_Autopilot] | None:
    conns: dict[int, socket.socket] = {}
    while len(conns) < len(servers):
        if stop.is_set():
            for c in conns.values():
                c.close()
            return None
        pending = [s for i, s in enumerate(servers) if i not in conns]
        readable, _, _ = select.select(pending, [], [], 0.2)
        for s in readable:
            i = servers.index(s)
            try:
                c, addr = s.accept()
            except BlockingIOError:
                continue
            c.setblocking(True)
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conns[i] = c
            log("plant", f"autopilot {i} connected from {addr[0]}:{addr[1]}")
    return [_Autopilot(i, c, StreamFramer(MavCodec(i + 1, _SIM_COMPID, lean=True)), MavCodec(i + 1, _SIM_COMPID))
            for i, c in sorted(conns.items())]  # fmt: skip


def _send(ap: _Autopilot, data: bytes) -> None:
    try:
        ap.sock.sendall(data)
    except OSError as e:
        raise PlantError(f"autopilot {ap.index}: connection lost ({e})") from None


def _await_actuators(aps: list[_Autopilot], time_usec: int, motor: np.ndarray, stop: threading.Event) -> bool:
    """Wait for every autopilot's HIL_ACTUATOR_CONTROLS of ``time_usec``. False if asked to stop.

    One autopilot after the other (all are needed): read what has arrived, and only if its answer is not in yet,
    wait on that socket (up to 0.2 s at a time, to see a stop)."""
    warned = time.monotonic() + 5.0
    for ap in aps:
        sock = ap.sock
        while True:
            try:
                data = sock.recv(65536, socket.MSG_DONTWAIT)
            except BlockingIOError:
                if stop.is_set():
                    return False
                readable, _, _ = select.select([sock], [], [], 0.2)
                if not readable and time.monotonic() > warned:
                    log("plant", f"lockstep: still waiting for autopilot {ap.index}")
                    warned = time.monotonic() + 5.0
                continue
            except OSError as e:
                raise PlantError(f"autopilot {ap.index}: connection lost ({e})") from None
            if not data:
                raise PlantError(f"autopilot {ap.index} closed the simulator connection")
            ap.bytes_in += len(data)
            if _take_actuators(ap, data, time_usec, motor):
                break
    return True


def _take_actuators(ap: _Autopilot, data: bytes, time_usec: int, motor: np.ndarray) -> bool:
    """Feed ``data`` to ``ap``'s framer; True once its HIL_ACTUATOR_CONTROLS of ``time_usec`` is in ``motor``."""
    done = False
    for msg in ap.framer.feed(data):
        if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            continue
        ap.actuator_msgs += 1
        if int(msg.time_usec) != time_usec:
            ap.stale_actuators += 1
            continue
        motor[ap.index] = motor_commands(msg)
        ap.armed = armed(msg)
        done = True
    return done
