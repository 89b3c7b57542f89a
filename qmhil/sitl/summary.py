"""The SITL run summary, computed from the run's MCAP recording (what the recorder saw on the bus).

Same fields as ``qmhil run``'s ``summary.json`` (:data:`SUMMARY_KEYS`), from these bus messages (scenario
time ``t_run`` ≥ 0 only, i.e. after the plant released the team, up to the requested duration):

* object position error: ``plant/truth`` object position vs ``object/reference`` of the same instant
  (the supervisor stamps its reference with the ``t_ns`` of the object state it used, which the plant
  published together with the truth sample);
* force errors: each ``vehicle/<i>/status`` (desired and estimated force) vs the newest truth sample
  at or before it; "settled" excludes the first second and a second after every new contact;
* friction margin, slips, contact losses, new contacts: the plant's running values in its last truth
  sample (it tracks them over every physics step);
* allocation: ``supervisor/allocation`` (feasibility, solve time, mass estimate).
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qmhil.recording import Recording
from qmhil.runner.metrics import finite_or_none, force_error_fields, object_error_fields, solve_time_fields

__all__ = ["SUMMARY_KEYS", "SitlRecording", "read_recording", "summarize"]

SUMMARY_KEYS = (
    "duration_s", "realtime_factor", "object_pos_err_rms_m", "object_pos_err_rms_last5s_m", "object_pos_err_max_m",
    "force_err_rms_n", "force_err_rms_settled_n", "estimator_err_rms_n", "lpf_baseline_err_rms_n", "slip_events",
    "contact_losses", "min_friction_margin", "allocation_infeasible_ticks", "allocation_solve_us_p50",
    "allocation_solve_us_p99", "new_contacts_s", "final_mass_estimate_kg",
)  # fmt: skip


@dataclass
class SitlRecording:
    """The messages the summary needs, by kind, in file order."""

    truth: list[dict[str, Any]] = field(default_factory=list)
    reference: list[dict[str, Any]] = field(default_factory=list)
    allocation: list[dict[str, Any]] = field(default_factory=list)
    status: dict[int, list[dict[str, Any]]] = field(default_factory=dict)
    messages: int = 0
    topics: set[str] = field(default_factory=set)
    closed_cleanly: bool = False
    """The writer finished the file (summary and footer); False for a killed recorder's file."""


def read_recording(path: str | Path) -> SitlRecording:
    """Read a SITL recording (:class:`qmhil.recording.NotMcapError` if it is not MCAP; a file whose writer
    was killed yields the messages of its complete chunks)."""
    rec = SitlRecording()
    r = Recording(path)
    for m in r.messages():
        topic, data = m.topic, m.data
        rec.messages += 1
        rec.topics.add(topic)
        parts = topic.strip("/").split("/")
        if len(parts) < 4 or parts[0] != "qmhil":
            continue
        rest = parts[2:]
        if rest == ["plant", "truth"]:
            rec.truth.append(json.loads(data))
        elif rest == ["object", "reference"]:
            rec.reference.append(json.loads(data))
        elif rest == ["supervisor", "allocation"]:
            rec.allocation.append(json.loads(data))
        elif len(rest) == 3 and rest[0] == "vehicle" and rest[2] == "status" and rest[1].isdigit():
            rec.status.setdefault(int(rest[1]), []).append(json.loads(data))
    rec.closed_cleanly = r.scan.closed_cleanly
    return rec


def summarize(rec: SitlRecording, n_vehicles: int, duration_s: float | None = None) -> dict[str, Any]:
    """The ``qmhil run`` summary fields from a SITL recording."""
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
    }
    return {k: finite_or_none(out[k]) for k in SUMMARY_KEYS}


def _released(t_ns: int, truth: list[dict[str, Any]]) -> bool:
    return bool(truth) and t_ns >= truth[0]["t_ns"]


