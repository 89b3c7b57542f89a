"""The in-process runner's topics: one JSON Schema per topic, the payload built beside it, and
:class:`RunTopics`, the single path by which the runner emits a message to both the recording and the
:class:`~qmhil.runner.metrics.MetricsAccumulator` (so ``qmhil log summary`` can recompute ``summary.json``).

Topics (without the leading ``/``; every payload gets ``t_ns``, its publish time, as first field):

================================  ==============  =============================================================
topic                             rate            content
================================  ==============  =============================================================
``supervisor/allocation``         supervisor      allocator output, solve time (µs), object wrench, mass estimate
``object/reference``              supervisor      object reference position and velocity (NED, m, m/s)
``vehicle/<i>/status``            agent           agent output: force estimates, desired force, setpoints
``truth/object``                  supervisor      true object pose at the supervisor tick
``truth/contacts``                agent           true contact force on each end-effector at the agent tick
``truth/tick``                    agent + events  grasp engaged flags, min friction margin, env contact, counters
``plant/truth``                   plant / 10      full ground truth (vehicle configurations, contacts, object)
``tf``                            20 Hz           ``foxglove.FrameTransform`` per frame (object, bases, EEs)
``scene``                         20 Hz           ``foxglove.SceneUpdate``: object, bases, rotors, links, world
``run/end``                       once            simulated duration, wall time, plant steps, pre-roll times
``vehicle/<i>/mavlink/<d>/<NAME>``  per message     every MAVLink message of agent i's link (see below)
================================  ==============  =============================================================

MAVLink (:mod:`qmhil.recording.mavlink`): ``d`` is ``tx`` (agent → autopilot) or ``rx`` (autopilot → agent),
``NAME`` the message name, the schema ``mavlink.<NAME>``; decoded fields as on the wire, the link's clock in
``t_link_ns``. Messages of the pre-roll (before the release at t = 0, see :mod:`qmhil.runner.inprocess`) are
stamped ``t_ns = 0``; ``t_link_ns`` orders them. Recorded only with a sink (they do not feed the metrics).

All vectors are in the world frame (NED), forces in N, quaternions (w, x, y, z) unless the topic is a Foxglove
one (x, y, z, w).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any

from qmhil.recording.foxglove import FRAME_TRANSFORM_SCHEMA, SCENE_UPDATE_SCHEMA, TeamScene
from qmhil.recording.jsonschema import BOOL, INT, NUM, arr, obj, vec, vecs
from qmhil.recording.mavlink import DIRECTIONS, frame_fields, mavlink_spec, mavlink_topic, parse_mavlink_topic
from qmhil.recording.writer import TopicSpec

__all__ = ["SPECS", "RunTopics", "schema_for", "plant_truth"]

Sink = Callable[[str, int, dict[str, Any]], None]
_Tick = tuple[int, list[bool], bool, int, int, int, Any]
"""A plant tick for ``truth/tick``: t_ns, engaged flags, env contact, slips, losses, on-ground changes (the
fields whose change emits a message) and its plant state (the vehicles' ground fields, the input counters)."""

SCENE_HZ = 20.0
TRUTH_DECIMATION = 10  # plant/truth every 10th plant tick

_T = {"t_ns": INT | {"description": "publish time, ns since the start of the run"}}


def _stamped(title: str, props: dict[str, dict[str, Any]], desc: str = "") -> dict[str, Any]:
    return obj(_T | props, title=title, desc=desc)


_NUMS = arr(NUM)
_CONTACT = obj({
    "anchor_O": vec(3, "undeformed contact point on the object, object frame, m"),
    "engaged": BOOL, "slipping": BOOL,
    "f_e_W": vec(3, "force of the object on the end-effector, N"),
    "f_n_N": NUM, "f_t_N": NUM, "margin_N": NUM | {"description": "μ f_n − |f_t|, N"},
})

SPECS: dict[str, TopicSpec] = {
    "supervisor/allocation": TopicSpec("qmhil.supervisor.Allocation", _stamped("qmhil.supervisor.Allocation", {
        "feasible": BOOL, "residual": NUM, "solve_us": NUM | {"description": "allocation solve time, µs"},
        "wrench": _NUMS | {"description": "desired object wrench"},
        "m_hat": NUM | {"description": "object mass estimate, kg"},
        "forces": vecs(3, "allocated contact force on the object per vehicle, N"),
        "mode": {"type": "string", "description": "the team's safety mode: track, hold, set_down, release, landed"},
    })),
    "supervisor/event": TopicSpec("qmhil.supervisor.Event", _stamped("qmhil.supervisor.Event", {
        "t_s": NUM, "kind": {"type": "string", "description": "grasp_lost, slip, agent_lost, tracking, turned, mode"},
        "vehicle": INT | {"description": "the vehicle concerned, −1 for the team"},
        "detail": {"type": "string"},
    }, "a fault the supervisor's grasp watch saw, or a change of the team's safety mode")),
    "object/reference": TopicSpec("qmhil.supervisor.ObjectReference", _stamped("qmhil.supervisor.ObjectReference", {
        "p_W": vec(3, "m"), "v_W": vec(3, "m/s"),
    })),
    "vehicle/status": TopicSpec("qmhil.agent.Status", _stamped("qmhil.agent.Status", {
        "f_hat_W": vec(3, "estimated contact force (Kalman), N"),
        "f_lpf_W": vec(3, "estimated contact force (LPF baseline), N"),
        "f_d_W": vec(3, "desired contact force (from the allocation), N"),
        "q_d": vec(4, "attitude setpoint (w, x, y, z)"), "thrust_norm": NUM | {"description": "0..1"},
        "sigma": NUM, "omega_c": NUM, "joint_torque": _NUMS, "acc_lpf_W": vec(3), "feedback_W": vec(3),
        "zeta_W": _NUMS, "e_p_W": vec(3, "end-effector position error, m"),
    })),
    "truth/event": TopicSpec("qmhil.truth.Event", _stamped("qmhil.truth.Event", {
        "t_s": NUM, "kind": {"type": "string", "description": "diverged, crash, touchdown"},
        "vehicle": INT | {"description": "the vehicle concerned, −1 for the world"}, "detail": {"type": "string"},
    }, "a plant event (ground truth)")),
    "truth/object": TopicSpec("qmhil.truth.Object", _stamped("qmhil.truth.Object", {
        "p_W": vec(3, "m"), "v_W": vec(3, "m/s"), "q_WO": vec(4, "(w, x, y, z)"),
    }, "true object state at the supervisor tick")),
    "truth/contacts": TopicSpec("qmhil.truth.Contacts", _stamped("qmhil.truth.Contacts", {
        "f_e_W": vecs(3, "force of the object on each end-effector, N"),
    }, "true contact forces at the agent tick")),
    "truth/tick": TopicSpec("qmhil.truth.Tick", _stamped("qmhil.truth.Tick", {
        "engaged": arr(BOOL), "margin_min_N": NUM | {"description": "smallest μ f_n − |f_t| over engaged grasps"},
        "env_contact": BOOL, "slip_events": INT, "contact_losses": INT,
        "on_ground": arr(BOOL) | {"description": "per vehicle: some contact point of it touches the ground"},
        "crashes": arr(INT) | {"description": "per vehicle: touchdowns so far faster than its crash speed"},
        "touchdowns": arr(INT) | {"description": "per vehicle: gentle touchdowns (landings) so far"},
        "impact_speed_m_s": _NUMS | {"description": "per vehicle: normal speed of its latest touchdown's first "
                                                    "contact point, m/s (0 before any)"},
        "inputs_saturated": INT | {"description": "motor command / joint torque samples saturated at the plant's "
                                                 "input so far"},
        "inputs_nonfinite": INT | {"description": "non-finite input samples (taken as 0) so far"},
    }, "what the metrics need of every plant tick: one message per window of plant ticks (the runner's: an agent "
       "period) and one at each tick where a grasp engages or releases, the environment contact or a vehicle's "
       "ground contact changes or an event counter moves; the flags and counters are the message's tick's, the "
       "margin the smallest over the ticks since the previous message")),
    "plant/truth": TopicSpec("qmhil.truth.Plant", _stamped("qmhil.truth.Plant", {
        "object": obj({"p_W": vec(3), "v_W": vec(3), "q_WO": vec(4), "mass_kg": NUM}),
        "vehicles": arr(obj({
            "q": _NUMS | {"description": "[p_WB; yaw, pitch, roll; θ]"},
            "v": _NUMS | {"description": "[ṗ_WB (NED, m/s); ω_B (body FRD, rad/s); θ̇]"},
            "rotor_thrust_N": vec(4),
            "q_WB": vec(4, "base attitude (w, x, y, z): what the plant integrates"),
            "on_ground": BOOL, "crashes": INT, "touchdowns": INT,
            "impact_speed_m_s": NUM | {"description": "latest touchdown's, m/s"},
            "max_impact_speed_m_s": NUM,
        })),
        "contacts": arr(_CONTACT), "slip_events": INT, "contact_losses": INT,
        "inputs_saturated": INT, "inputs_nonfinite": INT,
    }, "full ground truth, decimated")),
    "run/end": TopicSpec("qmhil.run.End", _stamped("qmhil.run.End", {
        "duration_s": NUM, "wall_s": NUM | {"description": "wall time after the release, s"}, "steps": INT,
        "preroll_s": NUM | {"description": "link time before the release (plant held, links engaging), s"},
        "preroll_wall_s": NUM | {"description": "wall time of the pre-roll, s"},
    })),
    "tf": TopicSpec("foxglove.FrameTransform", FRAME_TRANSFORM_SCHEMA, stamp=False),
    "scene": TopicSpec("foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA, stamp=False),
}


def schema_for(topic: str) -> TopicSpec | None:
    """The spec of a runner topic (``vehicle/3/status`` → the ``vehicle/status`` spec), or ``None``."""
    topic = topic.strip("/")
    parts = topic.split("/")
    if len(parts) == 5 and parts[2] == "mavlink":
        parsed = parse_mavlink_topic(topic)
        spec = mavlink_spec(parsed[2]) if parsed is not None else None
        if parsed is None or spec is None:
            return None
        return dataclasses.replace(spec, metadata={"vehicle": str(parsed[0]), "direction": DIRECTIONS[parsed[1]]})
    if len(parts) == 3 and parts[0] == "vehicle" and parts[1].isdigit():
        spec = SPECS.get(f"vehicle/{parts[2]}")
        if spec is not None:
            return dataclasses.replace(spec, metadata={"vehicle": parts[1]})
        return None
    return SPECS.get(topic)


def plant_truth(ps: Any) -> dict[str, Any]:
    """The ``plant/truth`` payload of a :class:`~qmhil.plant.PlantState`."""
    o = ps.object
    return {
        "object": {"p_W": o.p_W.tolist(), "v_W": o.v_W.tolist(), "q_WO": o.q_WO.tolist(), "mass_kg": o.mass_kg},
        "vehicles": [{"q": v.q.tolist(), "v": v.v.tolist(), "rotor_thrust_N": v.rotor_thrust_N.tolist(),
                      "q_WB": _q_wxyz(v), "on_ground": bool(v.on_ground), "crashes": int(v.crashes),
                      "touchdowns": int(v.touchdowns), "impact_speed_m_s": float(v.impact_speed_m_s),
                      "max_impact_speed_m_s": float(v.max_impact_speed_m_s)} for v in ps.vehicles],
        "contacts": [{"anchor_O": c.anchor_O.tolist(), "engaged": bool(c.engaged), "slipping": bool(c.slipping),
                      "f_e_W": c.f_e_W.tolist(), "f_n_N": float(c.f_n_N), "f_t_N": float(c.f_t_N),
                      "margin_N": float(c.margin_N)} for c in ps.contacts],
        "slip_events": int(ps.slip_events), "contact_losses": int(ps.contact_losses),
        "inputs_saturated": int(ps.inputs_saturated), "inputs_nonfinite": int(ps.inputs_nonfinite),
    }


def _q_wxyz(v: Any) -> list[float]:
    """A vehicle state's base quaternion (w, x, y, z): its plant configuration's (x, y, z, w at 3:7), or of its
    ZYX angles for a state built by hand without one."""
    qp = getattr(v, "q_plant", None)
    if qp is not None:
        return [float(qp[6]), float(qp[3]), float(qp[4]), float(qp[5])]
    hy, hp, hr = (0.5 * float(a) for a in v.q[3:6])
    cy, sy, cp, sp, cr, sr = math.cos(hy), math.sin(hy), math.cos(hp), math.sin(hp), math.cos(hr), math.sin(hr)
    return [cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr, cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr]


class RunTopics:
    """Builds the runner's payloads and emits each to ``metrics.on_message`` and ``sink`` (if any).

    Topics only the recording needs (``plant/truth``, ``tf``, ``scene``) are built only with a sink, and go to it
    alone.
    """

    def __init__(self, plant: Any, sink: Sink | None, metrics: Any, *, scene_hz: float = SCENE_HZ,
                 truth_decimation: int = TRUTH_DECIMATION, tick_window: int | None = None) -> None:
        self.sink = sink
        if tick_window is None:  # an agent period of the plant's scenario (1 without one)
            rates = getattr(getattr(plant, "sc", None), "rates", None)
            tick_window = round(rates.plant_hz / rates.agent_hz) if rates is not None else 1
        self.tick_window = max(1, int(tick_window))
        """``truth/tick`` at every this many plant ticks (step ``k`` with ``k + 1`` a multiple), and at the ticks
        where a contact or a counter changes."""
        self._tick_margin = math.inf  # smallest margin of the open window's ticks
        # the last emitted tick's flags and counters; before the first, what the metrics assume: all engaged
        self._tick_last: _Tick | None = None
        self._tick_pending: _Tick | None = None  # the open window's newest
        self.metrics = metrics
        self._on_message = metrics.on_message
        self._plant = plant
        self._scene: TeamScene | None = None
        self._scene_period_ns = round(1e9 / scene_hz)
        self._next_scene_ns = 0
        self._truth_decimation = truth_decimation
        self.link_offset_ns: int | None = None
        """Link clock minus scenario time (the pre-roll), once the team is released; before: pre-roll."""
        self._mav_topics: dict[tuple[int, str, str], str] = {}
        self.mavlink_messages = 0
        self._events_sent = 0

    def emit(self, topic: str, t_ns: int, payload: dict[str, Any]) -> None:
        """The one path out of the runner: the metrics and the recording see the same dict."""
        self._on_message(topic, t_ns, payload)
        sink = self.sink
        if sink is not None:
            sink(topic, t_ns, payload)

    def supervisor(self, t_ns: int, ps: Any, ref: Any, alloc: Any, wrench: Any, solve_us: float,
                   m_hat: float, safety: Any = None) -> None:
        o = ps.object
        self.emit("truth/object", t_ns, {"p_W": o.p_W.tolist(), "v_W": o.v_W.tolist(), "q_WO": o.q_WO.tolist()})
        self.emit("supervisor/allocation", t_ns, {
            "feasible": bool(alloc.feasible), "residual": float(alloc.residual), "solve_us": float(solve_us),
            "wrench": wrench.tolist(), "m_hat": float(m_hat), "forces": alloc.forces_W.tolist(),
            "mode": "track" if safety is None else str(safety.mode),
        })
        if safety is not None:
            for ev in safety.events[self._events_sent:]:
                self.emit("supervisor/event", t_ns, {"t_s": float(ev.t_s), "kind": ev.kind,
                                                     "vehicle": -1 if ev.vehicle is None else int(ev.vehicle),
                                                     "detail": ev.detail})
            self._events_sent = len(safety.events)
        self.emit("object/reference", t_ns, {"p_W": ref.p_W.tolist(), "v_W": ref.v_W.tolist()})

    def contacts(self, t_ns: int, ps: Any) -> None:
        self.emit("truth/contacts", t_ns, {"f_e_W": [c.f_e_W.tolist() for c in ps.contacts]})

    def agent(self, t_ns: int, i: int, cmd: Any, out: Any) -> None:
        c = out.ctrl
        self.emit(f"vehicle/{i}/status", t_ns, {
            "f_hat_W": out.f_hat_W.tolist(), "f_lpf_W": out.f_lpf_W.tolist(), "f_d_W": cmd.f_e_d_W.tolist(),
            "q_d": out.q_d_WB.tolist(), "thrust_norm": float(out.thrust_norm),
            "sigma": float(c.sigma), "omega_c": float(c.omega_c), "joint_torque": out.joint_torque_Nm.tolist(),
            "acc_lpf_W": c.acc_lpf_W.tolist(), "feedback_W": c.feedback_W.tolist(), "zeta_W": c.zeta_W.tolist(),
            "e_p_W": (c.p_e_W - c.p_e_d_W).tolist(),
        })

    def plant(self, k: int, ps: Any) -> None:
        """After plant step ``k`` (``ps.t_ns`` = (k + 1) plant periods)."""
        margin = self._tick_margin
        engaged = []
        for c in ps.contacts:
            e = bool(c.engaged)
            engaged.append(e)
            m = c.margin_N
            if e and m < margin:  # NaN never compares smaller: a diverged contact is skipped
                margin = m
        t_ns = ps.t_ns
        tick = (t_ns, engaged, bool(ps.env_in_contact), int(ps.slip_events), int(ps.contact_losses),
                int(ps.ground_changes), ps)
        last = self._tick_last
        if last is None:
            last = self._tick_last = (0, [True] * len(engaged), False, 0, 0, 0, None)
        if (k + 1) % self.tick_window == 0 or tick[1:6] != last[1:6]:
            self._emit_tick(tick, margin)  # a window's end, or a contact or counter changed: at this very tick
        else:
            self._tick_margin = margin
            self._tick_pending = tick
        sink = self.sink
        if sink is None:
            return
        # the recording's own topics (the metrics read none of them) go straight to the sink
        if k % self._truth_decimation == 0:
            sink("plant/truth", t_ns, plant_truth(ps))
        if t_ns >= self._next_scene_ns:
            self._next_scene_ns = (t_ns // self._scene_period_ns + 1) * self._scene_period_ns
            if self._scene is None:
                self._scene = TeamScene(self._plant)
            for tf in self._scene.transforms(ps):
                sink("tf", t_ns, tf)
            sink("scene", t_ns, self._scene.update(ps))

    def mavlink(self, vehicle: int, direction: str, frame: bytes, t_link_ns: int) -> None:
        """One MAVLink frame of vehicle ``vehicle``'s link (an :class:`~qmhil.link.AgentLink` tap)."""
        sink = self.sink
        if sink is None:
            return
        name, fields = frame_fields(frame, t_link_ns)
        key = (vehicle, direction, name)
        topic = self._mav_topics.get(key)
        if topic is None:
            topic = self._mav_topics[key] = mavlink_topic(vehicle, direction, name)
        off = self.link_offset_ns
        t_ns = 0 if off is None else max(0, int(t_link_ns) - off)
        sink(topic, t_ns, fields)
        self.mavlink_messages += 1

    def mavlink_tap(self, vehicle: int) -> Callable[[str, bytes, int], None] | None:
        """The tap for vehicle ``vehicle``'s link, or ``None`` without a sink (nothing to record)."""
        if self.sink is None:
            return None
        return functools.partial(self.mavlink, vehicle)

    def _emit_tick(self, tick: _Tick, margin: float) -> None:
        t_ns, engaged, env, slips, losses, _, ps = tick
        vs = ps.vehicles
        self.emit("truth/tick", t_ns, {
            "engaged": engaged, "margin_min_N": float(margin) if math.isfinite(margin) else None,
            "env_contact": env, "slip_events": slips, "contact_losses": losses,
            "on_ground": [bool(v.on_ground) for v in vs],
            "crashes": [int(v.crashes) for v in vs],
            "touchdowns": [int(v.touchdowns) for v in vs],
            "impact_speed_m_s": [float(v.impact_speed_m_s) for v in vs],
            "inputs_saturated": int(ps.inputs_saturated),
            "inputs_nonfinite": int(ps.inputs_nonfinite),
        })
        self._tick_last, self._tick_pending, self._tick_margin = tick, None, math.inf

    def flush_ticks(self) -> None:
        """Emit the ``truth/tick`` window still open (the run's last plant tick; :meth:`end` calls it)."""
        if self._tick_pending is not None:
            self._emit_tick(self._tick_pending, self._tick_margin)

    def end(self, t_ns: int, duration_s: float, wall_s: float, steps: int, preroll_s: float = 0.0,
            preroll_wall_s: float = 0.0) -> None:
        self.flush_ticks()
        self.emit("run/end", t_ns, {"duration_s": duration_s, "wall_s": wall_s, "steps": steps,
                                    "preroll_s": preroll_s, "preroll_wall_s": preroll_wall_s})
