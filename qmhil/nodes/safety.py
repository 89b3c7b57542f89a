"""The team's grasp watch and its reaction to a lost grasp (DESIGN §6), transport-free and pure.

Every supervisor tick :func:`watch` reads what the team can measure — each agent's force estimate and the
force it was asked for, which agents are alive, the object's measured pose against its reference — and moves
the team's safety mode on:

``track``     following the task's trajectory;
``hold``      a fault was seen: the trajectory stops where the object is, for ``hold_s``;
``set_down``  the object is lowered to its resting height on the ground at ≤ ``set_down_speed_m_s`` (a
              quintic profile whose peak speed is that bound), keeping the grasps the team still has;
``release``   the object rests: the desired forces ramp to zero over ``release_s``;
``landed``    every vehicle backs off its contact and lands (vehicles whose grasp was lost do this at once,
              from the moment their grasp is declared lost).

Faults (each a :class:`SafetyEvent` with its time and who saw it):

* a grasp lost: the measured normal force below ``lost_fraction`` of the desired one for ``lost_after_s``
  (the agent's F/T estimate against its setpoint), or an agent gone (liveliness);
* a grasp that may be slipping: the measured force at the friction cone's edge (|f_t| ≥ ``slip_ratio`` μ f_n
  for ``slip_after_s``) is recorded (``slip_suspect``) but is no fault by itself: the F/T noise puts a
  grasp near its cone's edge there often enough to stop sound runs, and a slip that matters ends in a
  lost grasp or a turned object, which are;
* the object off its reference by more than ``track_error_m`` or turned by more than ``turn_error_rad``.

A vehicle whose grasp is lost is commanded free of the object (no force, position control of its
end-effector): it backs off ``backoff_m`` along the outward normal, holds ``hold_s``, then descends at
``land_speed_m_s`` until its end-effector is ``land_clearance_m`` above the ground, and idles its motors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from qmhil.behavior.trajectory import min_jerk
from qmhil.config import Scenario

__all__ = [
    "MODES",
    "GraspReading",
    "SafetyEvent",
    "SafetyParams",
    "SafetyState",
    "descent_duration_s",
    "descent_profile",
    "safety_params",
    "watch",
]

Arr = NDArray[np.float64]

MODES = ("track", "hold", "set_down", "release", "landed")


@dataclass(frozen=True)
class SafetyParams:
    mu: float
    rest_z_W_m: float  # the object's centre when it rests on the ground (NED)
    ground_z_W_m: float
    lost_fraction: float = 0.3
    lost_after_s: float = 0.1
    slip_ratio: float = 1.0
    slip_after_s: float = 0.1
    track_error_m: float = 0.15
    turn_error_rad: float = math.radians(45.0)
    hold_s: float = 0.5
    set_down_speed_m_s: float = 0.25
    release_s: float = 1.0
    backoff_m: float = 0.1
    land_speed_m_s: float = 0.3
    land_clearance_m: float = 0.02


@dataclass(frozen=True)
class GraspReading:
    """What agent i reports: its force estimate and the desired force it uses (world, N), alive or not."""

    f_hat_W: Arr | None
    f_d_W: Arr | None
    alive: bool = True


@dataclass(frozen=True)
class SafetyEvent:
    t_s: float
    kind: str  # grasp_lost | slip | agent_lost | tracking | turned | mode
    vehicle: int | None
    detail: str


@dataclass(frozen=True)
class SafetyState:
    mode: str = "track"
    t_mode_s: float = 0.0
    lost: tuple[bool, ...] = ()
    t_lost_s: tuple[float | None, ...] = ()
    p_lost_W: tuple[tuple[float, float, float] | None, ...] = ()  # contact point when the grasp was lost
    n_lost_W: tuple[tuple[float, float, float] | None, ...] = ()
    low_since_s: tuple[float | None, ...] = ()
    slip_since_s: tuple[float | None, ...] = ()
    hold_p_W: tuple[float, float, float] | None = None
    events: tuple[SafetyEvent, ...] = field(default_factory=tuple)

    @staticmethod
    def initial(n: int) -> SafetyState:
        none: tuple[None, ...] = (None,) * n
        return SafetyState(lost=(False,) * n, t_lost_s=none, p_lost_W=none, n_lost_W=none, low_since_s=none,
                           slip_since_s=none)


def safety_params(sc: Scenario) -> SafetyParams:
    """The watch's parameters for a scenario: the object's resting height from its shape and the ground."""
    env, o = sc.environment, sc.object
    half_height = o.size_m[0] if o.shape == "sphere" else o.size_m[2]
    ground = env.ground_z_m if env.ground else float(o.initial_position_W_m[2]) + half_height
    return SafetyParams(mu=o.mu, rest_z_W_m=ground - half_height, ground_z_W_m=ground)


def watch(st: SafetyState, prm: SafetyParams, t_s: float, readings: Sequence[GraspReading], normals_W: Arr,
          points_W: Arr, p_obj_W: Arr, p_ref_W: Arr, turn_rad: float) -> SafetyState:
    """The safety state after this tick's measurements (see the module docstring)."""
    n = len(readings)
    lost, t_lost, p_lost, n_lost = list(st.lost), list(st.t_lost_s), list(st.p_lost_W), list(st.n_lost_W)
    low, slip = list(st.low_since_s), list(st.slip_since_s)
    events = list(st.events)
    faults: list[SafetyEvent] = []
    notes: list[SafetyEvent] = []  # seen and recorded, no reaction
    releasing = st.mode in ("release", "landed")
    for i, r in enumerate(readings):
        if lost[i]:
            continue
        why = ""
        if not r.alive:
            why = "agent_lost"
        elif r.f_hat_W is not None and r.f_d_W is not None and not releasing:
            nrm = normals_W[i]
            fn_d = -float(np.dot(r.f_d_W, nrm))
            fn = -float(np.dot(r.f_hat_W, nrm))
            ft = float(np.linalg.norm(-np.asarray(r.f_hat_W) - fn * nrm))
            if fn_d > 0.5 and fn < prm.lost_fraction * fn_d:
                since = low[i]
                low[i] = since = t_s if since is None else since
                if t_s - since >= prm.lost_after_s:
                    why = "grasp_lost"
            else:
                low[i] = None
            if fn > 0.5 and ft >= prm.slip_ratio * prm.mu * fn:
                since_s = slip[i]
                slip[i] = since_s = t_s if since_s is None else since_s
                if t_s - since_s >= prm.slip_after_s:
                    notes.append(SafetyEvent(t_s, "slip_suspect", i, f"|f_t| {ft:.2f} N at the cone's edge "
                                                                     f"(f_n {fn:.2f} N)"))
                    slip[i] = None
            else:
                slip[i] = None
        if why:
            lost[i] = True
            t_lost[i] = t_s
            p_lost[i] = tuple(float(x) for x in points_W[i])  # type: ignore[assignment]
            n_lost[i] = tuple(float(x) for x in normals_W[i])  # type: ignore[assignment]
            faults.append(SafetyEvent(t_s, why, i, "grasp lost: the vehicle backs off and lands"))
    if st.mode == "track":
        err = float(np.linalg.norm(np.asarray(p_obj_W) - np.asarray(p_ref_W)))
        if err > prm.track_error_m:
            faults.append(SafetyEvent(t_s, "tracking", None, f"object {err * 100:.0f} cm off its reference"))
        if abs(turn_rad) > prm.turn_error_rad:
            faults.append(SafetyEvent(t_s, "turned", None, f"object turned {math.degrees(turn_rad):.0f}° in the grasp"))
    events.extend(notes)
    events.extend(faults)
    mode, t_mode, hold_p = st.mode, st.t_mode_s, st.hold_p_W
    if mode == "track" and faults:
        mode, t_mode = "hold", t_s
        hold_p = tuple(float(x) for x in p_obj_W)  # type: ignore[assignment]
        events.append(SafetyEvent(t_s, "mode", None, f"hold: {faults[0].kind}"))
    elif mode == "hold" and t_s - t_mode >= prm.hold_s:
        mode, t_mode = "set_down", t_s
        events.append(SafetyEvent(t_s, "mode", None, "set_down"))
    elif mode == "set_down" and hold_p is not None \
            and t_s - t_mode >= descent_duration_s(hold_p[2], prm.rest_z_W_m, prm.set_down_speed_m_s) + 0.5:
        mode, t_mode = "release", t_s
        events.append(SafetyEvent(t_s, "mode", None, "release"))
    elif mode == "release" and t_s - t_mode >= prm.release_s:
        mode, t_mode = "landed", t_s
        for i in range(n):
            if not lost[i]:
                lost[i], t_lost[i] = True, t_s
                p_lost[i] = tuple(float(x) for x in points_W[i])  # type: ignore[assignment]
                n_lost[i] = tuple(float(x) for x in normals_W[i])  # type: ignore[assignment]
        events.append(SafetyEvent(t_s, "mode", None, "landed: every vehicle backs off and lands"))
    if all(lost) and mode in ("track", "hold", "set_down"):
        mode, t_mode = "landed", t_s
        events.append(SafetyEvent(t_s, "mode", None, "landed: no grasp left"))
    return SafetyState(mode, t_mode, tuple(lost), tuple(t_lost), tuple(p_lost), tuple(n_lost), tuple(low),
                       tuple(slip), hold_p, tuple(events))


def descent_duration_s(z0: float, z1: float, v_max: float) -> float:
    """How long :func:`descent_profile` takes from z0 to z1: a minimum-jerk move peaks at 1.875 × its mean speed."""
    return 1.875 * abs(z1 - z0) / v_max


def descent_profile(z0: float, z1: float, t_s: float, v_max: float) -> tuple[float, float, float]:
    """(z, ż, z̈) of a minimum-jerk move from z0 to z1 whose peak speed is ``v_max``, ``t_s`` after its start."""
    dz = z1 - z0
    if abs(dz) < 1e-9:
        return z1, 0.0, 0.0
    T = descent_duration_s(z0, z1, v_max)
    s, ds, dds = min_jerk(t_s / T)
    return z0 + dz * s, dz * ds / T, dz * dds / T**2
