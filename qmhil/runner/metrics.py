"""Run metrics (the fields of ``summary.json``), accumulated from the recorded messages alone.

:class:`MetricsAccumulator` reads nothing but the payload dicts of the run's topics, in emission order: the
in-process runner feeds it the same dicts it records (see :mod:`qmhil.recording.topics`), and
``qmhil log summary`` feeds it the messages read back from the MCAP file, so both give the same summary.
Topics used (without the leading ``/``), each at the sampling its metric needs:

* ``truth/object`` and ``object/reference`` at the supervisor tick: object position error;
* ``supervisor/allocation``: solve time (µs), feasibility, mass estimate;
* ``truth/contacts`` and ``vehicle/<i>/status`` at the agent tick: true, desired, estimated contact force;
* ``truth/tick`` of every plant tick (a message per agent period and per contact event, see the topic): grasp
  engaged flags, smallest friction margin, environment contact, slip and contact-loss counters, each vehicle's
  crash and touchdown counters with its latest impact speed (an event where a counter moves: ``crashes`` and
  ``touchdowns``), the saturated / non-finite input counters; its last ``t_ns`` is the run's duration;
* ``run/end``: the wall time of the run (for the real-time factor), absent in a killed run's recording.

``None`` in a numeric field (how the recorder writes NaN) counts as NaN; a summary value that is not finite
is reported as ``None`` so ``summary.json`` stays valid JSON.
"""

from __future__ import annotations

import functools
import math
from array import array
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from qmhil.rotations import vec_norm

__all__ = [
    "MetricsAccumulator",
    "SETTLE_S",
    "TOPICS",
    "finite_or_none",
    "force_error_fields",
    "object_error_fields",
    "outcome_of",
    "rms",
    "solve_time_fields",
]

SETTLE_S = 1.0  # force errors are "settled" this long after the start and after each new contact

TOPICS = ("truth/tick", "truth/object", "truth/contacts", "object/reference", "supervisor/allocation",
          "supervisor/event", "truth/event", "vehicle/*/status", "run/end")

DROP_SPEED_M_S = 0.6
"""An object moving down faster than this (twice the set-down's bound) is falling: the outcome is ``dropped``."""


class MetricsAccumulator:
    """``on_message(topic, t_ns, payload)`` for each message in order, then :meth:`summary`."""

    def __init__(self, n_vehicles: int = 0) -> None:
        self.n = 0
        self.t_pos = array("d")
        self.pos_err = array("d")
        self.f_t: list[array[float]] = []
        self.f_err: list[array[float]] = []
        self.est_err: list[array[float]] = []
        self.lpf_err: list[array[float]] = []
        self.solve_us = array("d")
        self.infeasible = 0
        self.min_margin = math.inf
        self.new_contact_t: list[float] = []
        self.m_hat: list[float | None] = []
        self.slip_events = 0
        self.contact_losses = 0
        self.crashes: list[dict[str, Any]] = []
        """Touchdowns faster than the vehicle's crash speed: vehicle, time (s), impact speed (m/s)."""
        self.touchdowns: list[dict[str, Any]] = []
        """Gentle touchdowns (landings), the same fields."""
        self.inputs_saturated = 0
        self.inputs_nonfinite = 0
        self._ground_counts: list[tuple[int, int]] = []  # per vehicle (crashes, touchdowns) of the last tick
        self.last_tick_ns: int | None = None
        self.wall_s: float | None = None
        self._engaged: list[bool] = []
        self._env = False
        self._p_obj: tuple[int, np.ndarray] | None = None
        self.events: list[dict[str, Any]] = []
        self.modes_seen: set[str] = set()
        self.max_fall_speed = 0.0
        self.crashed = False
        self._f_true: tuple[int, np.ndarray] | None = None
        self._handlers: dict[str, Callable[[int, Mapping[str, Any]], None]] = {
            "truth/tick": self._on_tick, "truth/contacts": self._on_contacts, "truth/object": self._on_object,
            "object/reference": self._on_reference, "supervisor/allocation": self._on_allocation,
            "run/end": self._on_end, "supervisor/event": self._on_event, "truth/event": self._on_truth_event,
        }
        self.ensure_vehicles(n_vehicles)

    def on_message(self, topic: str, t_ns: int, p: Mapping[str, Any]) -> None:
        handler = self._handlers.get(topic)
        if handler is None:
            handler = self._handler(topic)
        handler(t_ns, p)

    def _handler(self, topic: str) -> Callable[[int, Mapping[str, Any]], None]:
        """The handler of ``topic`` (with or without the leading ``/``), cached; a no-op for other topics."""
        name = topic.lstrip("/")
        handler: Callable[[int, Mapping[str, Any]], None]
        if name.startswith("vehicle/") and name.endswith("/status"):
            i = int(name.split("/")[1])  # raises (uncached) on a malformed vehicle topic
            handler = functools.partial(self._on_vehicle_status, i)
        else:
            handler = self._handlers.get(name, _ignore)
        self._handlers[topic] = handler
        return handler

    def summary(self) -> dict[str, Any]:
        duration_s = (self.last_tick_ns or 0) * 1e-9
        per_vehicle = [(_np(self.f_t[i]), _np(self.f_err[i]), _np(self.est_err[i]), _np(self.lpf_err[i]))
                       for i in range(self.n)]
        wall = self.wall_s
        out = {
            "duration_s": round(duration_s, 9),
            "realtime_factor": round(duration_s / wall, 3) if wall is not None and wall > 0 else None,
            **object_error_fields(_np(self.pos_err), _np(self.t_pos)),
            **force_error_fields(per_vehicle, self.new_contact_t),
            "slip_events": int(self.slip_events),
            "contact_losses": int(self.contact_losses),
            "min_friction_margin": float(self.min_margin) if math.isfinite(self.min_margin) else None,
            "allocation_infeasible_ticks": int(self.infeasible),
            **solve_time_fields(_np(self.solve_us)),
            "new_contacts_s": [round(x, 6) for x in self.new_contact_t],
            "final_mass_estimate_kg": self.m_hat[-1] if self.m_hat else None,
            "crashes": list(self.crashes),
            "touchdowns": list(self.touchdowns),
            "inputs_saturated": int(self.inputs_saturated),
            "inputs_nonfinite": int(self.inputs_nonfinite),
            "outcome": self.outcome(),
            "max_object_fall_speed_m_s": round(self.max_fall_speed, 4),
            "events": list(self.events),
        }
        return {k: finite_or_none(v) for k, v in out.items()}

    def outcome(self) -> str:
        return outcome_of(self.crashed or bool(self.crashes), self.max_fall_speed, self.modes_seen)

    # ------------------------------------------------------------------------------------- per topic
    def ensure_vehicles(self, n: int) -> None:
        """Per-vehicle series for vehicles ``0..n-1`` (a replay may learn the team size from the messages)."""
        while self.n < n:
            for series in (self.f_t, self.f_err, self.est_err, self.lpf_err):
                series.append(array("d"))
            self._engaged.append(True)  # every grasp starts engaged
            self.n += 1

    def _on_tick(self, t_ns: int, p: Mapping[str, Any]) -> None:
        t = t_ns * 1e-9
        engaged = p["engaged"]
        was = self._engaged
        if engaged != was:  # a grasp engaged or released (the common tick changes nothing here)
            if len(engaged) > self.n:
                self.ensure_vehicles(len(engaged))
            for i, eng in enumerate(engaged):
                if eng and not was[i]:
                    self.new_contact_t.append(t)
                was[i] = bool(eng)
        m = p.get("margin_min_N")
        if m is not None and m < self.min_margin and math.isfinite(m):
            self.min_margin = float(m)
        env = bool(p["env_contact"])
        if env and not self._env:
            self.new_contact_t.append(t)
        self._env = env
        self.slip_events = int(p["slip_events"])
        self.contact_losses = int(p["contact_losses"])
        crashes, touchdowns = p.get("crashes"), p.get("touchdowns")  # absent in recordings before they existed
        if crashes is not None and touchdowns is not None:
            self._on_ground_counts(t, crashes, touchdowns, p.get("impact_speed_m_s") or [])
        self.inputs_saturated = int(p.get("inputs_saturated") or 0)
        self.inputs_nonfinite = int(p.get("inputs_nonfinite") or 0)
        self.last_tick_ns = t_ns

    def _on_ground_counts(self, t: float, crashes: list[int], touchdowns: list[int], impact: list[Any]) -> None:
        """A crash / touchdown event for each vehicle whose counter moved since the previous tick."""
        counts = self._ground_counts
        while len(counts) < len(crashes):
            counts.append((0, 0))
        for i, (c, d) in enumerate(zip(crashes, touchdowns, strict=True)):
            c0, d0 = counts[i]
            if c == c0 and d == d0:
                continue
            speed = impact[i] if i < len(impact) else None
            event = {"vehicle": i, "t_s": round(t, 6), "impact_speed_m_s": None if speed is None else float(speed)}
            if c > c0:
                self.crashes.append(event)
            if d > d0:
                self.touchdowns.append(dict(event))
            counts[i] = (int(c), int(d))

    def _on_vehicle_status(self, i: int, t_ns: int, p: Mapping[str, Any]) -> None:
        if self._f_true is None:
            return
        if i >= self.n:
            self.ensure_vehicles(i + 1)
        f_true = self._f_true[1][i]
        # f_d, f_hat, f_lpf minus the true force in one array operation; |f_true − f_d| = |f_d − f_true|
        d_f, d_est, d_lpf = _arr((p["f_d_W"], p["f_hat_W"], p["f_lpf_W"])) - f_true
        self.f_t[i].append(t_ns * 1e-9)
        self.f_err[i].append(vec_norm(d_f))
        self.est_err[i].append(vec_norm(d_est))
        self.lpf_err[i].append(vec_norm(d_lpf))

    def _on_contacts(self, t_ns: int, p: Mapping[str, Any]) -> None:
        self._f_true = (t_ns, _arr(p["f_e_W"]))

    def _on_object(self, t_ns: int, p: Mapping[str, Any]) -> None:
        self._p_obj = (t_ns, _arr(p["p_W"]))
        vz = p.get("v_W", (0.0, 0.0, 0.0))[2]
        if vz is not None and vz > self.max_fall_speed and math.isfinite(vz):
            self.max_fall_speed = float(vz)

    def _on_event(self, t_ns: int, p: Mapping[str, Any]) -> None:
        v = p.get("vehicle", -1)
        self.events.append({"t_s": round(float(p["t_s"]), 6), "kind": str(p["kind"]),
                            "vehicle": None if v is None or v < 0 else int(v), "detail": str(p.get("detail", ""))})

    def _on_truth_event(self, t_ns: int, p: Mapping[str, Any]) -> None:
        self._on_event(t_ns, p)
        if p.get("kind") in ("diverged", "crash"):
            self.crashed = True

    def _on_reference(self, t_ns: int, p: Mapping[str, Any]) -> None:
        if self._p_obj is not None:
            self.t_pos.append(t_ns * 1e-9)
            self.pos_err.append(vec_norm(self._p_obj[1] - _arr(p["p_W"])))

    def _on_allocation(self, t_ns: int, p: Mapping[str, Any]) -> None:
        mode = p.get("mode")
        if mode is not None:
            self.modes_seen.add(str(mode))
        self.solve_us.append(_num(p.get("solve_us")))
        if not p["feasible"]:
            self.infeasible += 1
        self.m_hat.append(p.get("m_hat"))

    def _on_end(self, t_ns: int, p: Mapping[str, Any]) -> None:
        self.wall_s = p.get("wall_s")


# ---------------------------------------------------------------------------------------------- private
def _arr(x: Any) -> np.ndarray:
    """A float array from (nested) lists; ``None`` becomes NaN."""
    return np.asarray(x, dtype=np.float64)


def _ignore(t_ns: int, p: Mapping[str, Any]) -> None:
    pass


def _num(x: Any) -> float:
    return math.nan if x is None else float(x)


def _np(a: array[float]) -> np.ndarray:
    return np.frombuffer(a, dtype=np.float64) if len(a) else np.zeros(0)



def outcome_of(crashed: bool, fall_speed_m_s: float, modes: set[str]) -> str:
    """How a run ended: ``crashed`` (a diverged plant or a vehicle's crash), ``dropped`` (the object fell
    faster than :data:`DROP_SPEED_M_S`), ``set_down`` (the safety watch left ``track``: the task stopped and
    the object came down under control), else ``completed``."""
    if crashed:
        return "crashed"
    if fall_speed_m_s > DROP_SPEED_M_S:
        return "dropped"
    if modes - {"track"}:
        return "set_down"
    return "completed"


def object_error_fields(e: np.ndarray, t_s: np.ndarray) -> dict[str, float]:
    """Object tracking error |p_o − p_o^d| sampled at ``t_s``: RMS, RMS over the last 5 s, max."""
    last5 = e[t_s >= t_s[-1] - 5.0] if len(t_s) else e
    return {
        "object_pos_err_rms_m": rms(e),
        "object_pos_err_rms_last5s_m": rms(last5),
        "object_pos_err_max_m": float(e.max()) if len(e) else 0.0,
    }


def force_error_fields(per_vehicle: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
                       new_contacts_s: list[float]) -> dict[str, list[float]]:
    """Per vehicle (t_s, |f_true − f_d|, |f_hat − f_true|, |f_lpf − f_true|): RMS force error, the same
    without the first SETTLE_S of the run and of each new contact, and the two estimators' RMS errors."""
    f_rms, f_rms_settled, est_rms, lpf_rms = [], [], [], []
    for tt, fe, ee, le in per_vehicle:
        mask = tt >= SETTLE_S
        for tc in new_contacts_s:
            mask &= ~((tt >= tc) & (tt < tc + SETTLE_S))
        f_rms.append(rms(fe))
        f_rms_settled.append(rms(fe[mask]))
        est_rms.append(rms(ee))
        lpf_rms.append(rms(le))
    return {"force_err_rms_n": f_rms, "force_err_rms_settled_n": f_rms_settled, "estimator_err_rms_n": est_rms,
            "lpf_baseline_err_rms_n": lpf_rms}


def solve_time_fields(solve_us: np.ndarray) -> dict[str, float | None]:
    return {
        "allocation_solve_us_p50": float(np.percentile(solve_us, 50)) if len(solve_us) else None,
        "allocation_solve_us_p99": float(np.percentile(solve_us, 99)) if len(solve_us) else None,
    }

def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else 0.0


def finite_or_none(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, list):
        return [finite_or_none(x) for x in v]
    if isinstance(v, dict):
        return {k: finite_or_none(x) for k, x in v.items()}
    return v
