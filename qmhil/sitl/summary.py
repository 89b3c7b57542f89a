"""The SITL run summary, computed from the run's MCAP recording (what the recorder saw on the bus).

Same fields as ``qmhil run``'s ``summary.json`` (:data:`SUMMARY_KEYS`), from these bus messages (scenario
time ``t_run`` ≥ 0 only, i.e. after the plant released the team, up to the requested duration):

* object position error: ``plant/truth`` object position vs ``object/reference`` of the same instant
  (the supervisor stamps its reference with the ``t_ns`` of the object state it used, which the plant
  published together with the truth sample);
* force errors: each ``vehicle/<i>/status`` (desired and estimated force) vs the newest truth sample
  at or before it; "settled" excludes the first second and a second after every new contact;
* friction margin, slips, contact losses, new contacts, the vehicles' crashes and touchdowns (vehicle, time,
  impact speed), saturated and non-finite inputs: the plant's running values in its last truth sample (it
  tracks them over every physics step);
* allocation: ``supervisor/allocation`` (feasibility, solve time, mass estimate);

and, SITL only (:data:`SITL_KEYS`), over the same window (plant release → the last truth sample in it):

* ``loops``: per process (``plant``, ``supervisor``, ``agent-<i>``), the ticks and late ticks (run a full
  period or more after they were due) between the first and the last of its messages in the window, from
  the :class:`~qmhil.bus.messages.LoopStats` each message carries; ``rate_hz_sim`` per second of the shared
  clock, ``rate_hz_wall`` per second of the recorder's receive time (the log time);
* ``latency_us``: p50/p99/count over every event the agents reported in their statuses
  (:class:`~qmhil.bus.messages.AgentTiming`): ``supervisor_to_agent`` (setpoint publish → agent receipt,
  over Zenoh), ``telemetry_to_setpoint`` (ATTITUDE_QUATERNION receipt in the agent → the
  SET_ATTITUDE_TARGET sent after it), ``agent_compute`` (one control tick), overall and per vehicle;
* ``mode_events``: each vehicle's (control, autopilot mode, armed) at the release and at every change;
  ``failsafe_events``: the changes into ``hold``/``land`` or out of the autopilot's OFFBOARD mode.

Times in events are scenario seconds (``t_s``, rounded to 1 µs).
"""

from __future__ import annotations

import bisect
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qmhil.recording import Recording
from qmhil.runner.metrics import (
    finite_or_none,
    force_error_fields,
    object_error_fields,
    outcome_of,
    solve_time_fields,
)

__all__ = ["SITL_KEYS", "SUMMARY_KEYS", "SitlRecording", "read_recording", "summarize"]

SUMMARY_KEYS = (
    "duration_s", "realtime_factor", "object_pos_err_rms_m", "object_pos_err_rms_last5s_m", "object_pos_err_max_m",
    "force_err_rms_n", "force_err_rms_settled_n", "estimator_err_rms_n", "lpf_baseline_err_rms_n", "slip_events",
    "contact_losses", "min_friction_margin", "allocation_infeasible_ticks", "allocation_solve_us_p50",
    "allocation_solve_us_p99", "new_contacts_s", "final_mass_estimate_kg", "crashes", "touchdowns",
    "inputs_saturated", "inputs_nonfinite", "outcome", "max_object_fall_speed_m_s", "events",
)  # fmt: skip
SITL_KEYS = (*SUMMARY_KEYS, "loops", "latency_us", "mode_events", "failsafe_events")


@dataclass
class SitlRecording:
    """The messages the summary needs, by kind, in file order."""

    truth: list[dict[str, Any]] = field(default_factory=list)
    reference: list[dict[str, Any]] = field(default_factory=list)
    allocation: list[dict[str, Any]] = field(default_factory=list)
    status: dict[int, list[dict[str, Any]]] = field(default_factory=dict)
    rx_ns: dict[int, int] = field(default_factory=dict)
    """The recorder's receive time (log time) of each kept truth, allocation and status message, by ``id()``."""
    messages: int = 0
    topics: set[str] = field(default_factory=set)
    closed_cleanly: bool = False
    """The writer finished the file (summary and footer); False for a killed recorder's file."""


def read_recording(path: str | Path, on_other: Callable[[Any], None] | None = None) -> SitlRecording:
    """Read a SITL recording (:class:`qmhil.recording.NotMcapError` if it is not MCAP; a file whose writer
    was killed yields the messages of its complete chunks). ``on_other``, if given, is called with every
    message this reader does not keep (e.g. ``/tf``, the MAVLink channels), in file order, in the same pass."""
    rec = SitlRecording()
    r = Recording(path)
    for m in r.messages():
        topic, data = m.topic, m.data
        rec.messages += 1
        rec.topics.add(topic)
        parts = topic.strip("/").split("/")
        if len(parts) < 4 or parts[0] != "qmhil":
            if on_other is not None:
                on_other(m)
            continue
        rest = parts[2:]
        if rest == ["plant", "truth"]:
            rec.truth.append(msg := json.loads(data))
        elif rest == ["object", "reference"]:
            rec.reference.append(json.loads(data))
            continue
        elif rest == ["supervisor", "allocation"]:
            rec.allocation.append(msg := json.loads(data))
        elif len(rest) == 3 and rest[0] == "vehicle" and rest[2] == "status" and rest[1].isdigit():
            rec.status.setdefault(int(rest[1]), []).append(msg := json.loads(data))
        else:
            if on_other is not None:
                on_other(m)
            continue
        rec.rx_ns[id(msg)] = m.log_time_ns
    rec.closed_cleanly = r.scan.closed_cleanly
    return rec


def summarize(rec: SitlRecording, n_vehicles: int, duration_s: float | None = None) -> dict[str, Any]:
    """The ``qmhil run`` summary fields and the SITL ones (:data:`SITL_KEYS`) from a SITL recording."""
    end_ns = math.inf if duration_s is None else duration_s * 1e9
    truth = sorted((m for m in rec.truth if m["phase"] == "run" and m["t_run_ns"] <= end_ns), key=lambda m: m["t_ns"])
    by_t = {m["t_ns"]: m for m in truth}
    t_truth = [m["t_ns"] for m in truth]
    last = truth[-1] if truth else None
    # object position error at the supervisor instants
    t_pos, e_pos = [], []
    for r in sorted(rec.reference, key=lambda m: m["t_ns"]):
        tr = by_t.get(r["t_ns"])
        if tr is not None:
            t_pos.append(tr["t_run_ns"] * 1e-9)
            e_pos.append(float(np.linalg.norm(np.subtract(tr["object_p_W"], r["p_W"]))))
    new_contacts = list(last["new_contacts_s"]) if last else []
    per_vehicle = []
    for i in range(n_vehicles):
        tt, fe, ee, le = [], [], [], []
        for s in rec.status.get(i, []):
            if s["control"] != "active":
                continue
            k = bisect.bisect_right(t_truth, s["t_ns"]) - 1
            if k < 0 or s["t_ns"] - t_truth[k] > 20_000_000:
                continue  # before the release, or no truth sample close enough
            tr = truth[k]
            f_true = np.asarray(tr["contact_f_e_W"][i])
            tt.append(tr["t_run_ns"] * 1e-9 + (s["t_ns"] - tr["t_ns"]) * 1e-9)
            fe.append(float(np.linalg.norm(f_true - np.asarray(s["f_d_W"]))))
            ee.append(float(np.linalg.norm(np.asarray(s["f_hat_W"]) - f_true)))
            le.append(float(np.linalg.norm(np.asarray(s["f_lpf_W"]) - f_true)))
        per_vehicle.append((np.asarray(tt), np.asarray(fe), np.asarray(ee), np.asarray(le)))
    alloc = [a for a in rec.allocation if 0 <= a["t_run_ns"] <= end_ns and _released(a["t_ns"], truth)]
    solve = np.asarray([a["solve_us"] for a in alloc])
    out: dict[str, Any] = {
        "duration_s": round(last["t_run_ns"] * 1e-9, 9) if last else 0.0,
        "realtime_factor": round(float(last["realtime_factor"]), 3) if last else None,
        **object_error_fields(np.asarray(e_pos), np.asarray(t_pos)),
        **force_error_fields(per_vehicle, new_contacts),
        "slip_events": int(last["slip_events"]) if last else 0,
        "contact_losses": int(last["contact_losses"]) if last else 0,
        "min_friction_margin": last["min_friction_margin_N"] if last else None,
        "allocation_infeasible_ticks": sum(1 for a in alloc if not a["feasible"]),
        **solve_time_fields(solve),
        "new_contacts_s": [round(x, 6) for x in new_contacts],
        "final_mass_estimate_kg": float(alloc[-1]["m_hat_kg"]) if alloc else None,
        "crashes": [_ground_event(e) for e in last.get("crashes", ())] if last else [],
        "touchdowns": [_ground_event(e) for e in last.get("touchdowns", ())] if last else [],
        "inputs_saturated": int(last.get("inputs_saturated", 0)) if last else 0,
        "inputs_nonfinite": int(last.get("inputs_nonfinite", 0)) if last else 0,
        **_outcome(truth, alloc, bool(last and last.get("crashes"))),
    }
    t_lo, t_hi = (truth[0]["t_ns"], truth[-1]["t_ns"]) if truth else (0, -1)
    t_release = truth[0]["t_ns"] - truth[0]["t_run_ns"] if truth else 0
    status = {i: [s for s in rec.status.get(i, []) if t_lo <= s["t_ns"] <= t_hi] for i in range(n_vehicles)}
    rx = rec.rx_ns
    loops = {"plant": _loop(truth, rx),
             "supervisor": _loop([a for a in rec.allocation if t_lo <= a["t_ns"] <= t_hi], rx)}
    loops |= {f"agent-{i}": _loop(status[i], rx) for i in range(n_vehicles)}
    out |= {"loops": loops, "latency_us": _latency(status), **_events(status, t_release)}
    return {k: finite_or_none(out[k]) for k in SITL_KEYS}


def _outcome(truth: list[dict[str, Any]], alloc: list[dict[str, Any]], crashed: bool = False) -> dict[str, Any]:
    """``outcome``, the events and the object's largest fall speed, by the in-process metrics' rules
    (:func:`qmhil.runner.metrics.outcome_of`)."""
    fall = max((float(m["object_v_W"][2]) for m in truth if m.get("object_v_W") is not None), default=0.0)
    modes = {str(a.get("mode", "track")) for a in alloc}
    events = [{"t_s": round(float(e["t_s"]), 6), "kind": str(e["kind"]),
               "vehicle": None if e.get("vehicle", -1) < 0 else int(e["vehicle"]), "detail": str(e.get("detail", ""))}
              for a in alloc for e in a.get("events", ())]
    diverged = bool(truth) and not all(math.isfinite(x) for x in truth[-1]["object_p_W"])
    return {"outcome": outcome_of(diverged or crashed, fall, modes),
            "max_object_fall_speed_m_s": round(max(fall, 0.0), 4), "events": events}


def _loop(msgs: list[dict[str, Any]], rx_ns: dict[int, int]) -> dict[str, Any] | None:
    """Loop health between the first and the last message of one process (see the module docstring)."""
    if len(msgs) < 2:
        return None
    a, b = msgs[0], msgs[-1]
    ticks = int(b["loop"]["ticks"]) - int(a["loop"]["ticks"])
    late = int(b["loop"]["late"]) - int(a["loop"]["late"])
    sim_s, wall_s = (b["t_ns"] - a["t_ns"]) * 1e-9, (rx_ns[id(b)] - rx_ns[id(a)]) * 1e-9
    return {
        "ticks": ticks, "late": late, "late_share": late / ticks if ticks > 0 else None,
        "rate_hz_sim": ticks / sim_s if sim_s > 0 else None, "rate_hz_wall": ticks / wall_s if wall_s > 0 else None,
    }  # fmt: skip


_TIMING = (("supervisor_to_agent", "setpoint_latency_us"), ("telemetry_to_setpoint", "telemetry_to_setpoint_us"),
           ("agent_compute", "compute_us"))


def _latency(status: dict[int, list[dict[str, Any]]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, field_name in _TIMING:
        per = {i: [x for s in msgs for x in (s.get("timing") or {}).get(field_name, ())] for i, msgs in status.items()}
        every = [x for xs in per.values() for x in xs]
        out[name] = _pcts(every) | {"per_vehicle": [_pcts(per[i]) for i in sorted(per)]}
    return out


def _pcts(x: list[float]) -> dict[str, Any]:
    if not x:
        return {"p50": None, "p99": None, "n": 0}
    p50, p99 = np.percentile(np.asarray(x, dtype=float), (50, 99))
    return {"p50": float(p50), "p99": float(p99), "n": len(x)}


def _events(status: dict[int, list[dict[str, Any]]], t_release_ns: int) -> dict[str, list[dict[str, Any]]]:
    modes: list[dict[str, Any]] = []
    failsafes: list[dict[str, Any]] = []
    for i, msgs in sorted(status.items()):
        prev: tuple[str, str, bool] | None = None
        for s in msgs:
            cur = (s["control"], s["mode"], bool(s["armed"]))
            if cur == prev:
                continue
            t_s = round((s["t_ns"] - t_release_ns) * 1e-9, 6)
            modes.append({"t_s": t_s, "vehicle": i, "control": cur[0], "mode": cur[1], "armed": cur[2]})
            if prev is not None:
                if cur[0] in ("hold", "land") and cur[0] != prev[0]:
                    failsafes.append({"t_s": t_s, "vehicle": i, "event": f"agent {cur[0]}"})
                if prev[1] == "OFFBOARD" and cur[1] != "OFFBOARD":
                    failsafes.append({"t_s": t_s, "vehicle": i, "event": f"autopilot left OFFBOARD for {cur[1]}"})
                if prev[2] and not cur[2]:
                    failsafes.append({"t_s": t_s, "vehicle": i, "event": "disarmed"})
            prev = cur
    modes.sort(key=lambda e: (e["t_s"], e["vehicle"]))
    failsafes.sort(key=lambda e: (e["t_s"], e["vehicle"]))
    return {"mode_events": modes, "failsafe_events": failsafes}


def _ground_event(e: dict[str, Any]) -> dict[str, Any]:
    """A crash / touchdown of a truth sample as the in-process summary lists it."""
    return {"vehicle": int(e["vehicle"]), "t_s": float(e["t_s"]), "impact_speed_m_s": float(e["impact_speed_m_s"])}


def _released(t_ns: int, truth: list[dict[str, Any]]) -> bool:
    return bool(truth) and t_ns >= truth[0]["t_ns"]


