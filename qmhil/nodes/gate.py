"""The agent's input gate: a supervisor setpoint is acted on only if it is plausible (DESIGN §6 *Inputs*).

Pure: :meth:`SetpointGate.step` maps (gate state, the setpoint just received, the time, the end-effector's
position) to (new state, the setpoint to act on). A setpoint is rejected, and counted by reason
(:data:`REASONS`), when

* ``nonfinite``: a non-finite force, contact point, velocity or yaw;
* ``stale``: its stamp ``t_ns`` is more than ``ttl`` from now on the shared clock, either way (the bus TTL
  of ``vehicle/setpoint``, :data:`qmhil.bus.session.DEFAULT_TTL_S`; the agent process used to apply it when
  reading the bus, it is applied here now);
* ``seq``: its sequence number is lower than the last accepted one's (the same one again is fine: the agent
  ticks twice per supervisor period);
* ``force``: ``|f_e_d| > f_max``, more than the vehicle can exert: ``f_max = n_rotors · T_max − m_QM · g``
  (its whole thrust budget pointed up, minus its own weight);
* ``jump``: ``|f_e_d − f_last| > Δf_max`` against the last accepted setpoint. The allocation is a continuous
  function of the object's wrench, which changes smoothly with a smooth reference (measured on transport:
  ≤ 0.03 N per agent tick); the largest legitimate step within one supervisor period is a redistribution
  after a vehicle is lost: at most the whole object load moving onto one vehicle,
  ``Δf_max = m_o · (g + a_max)`` with ``m_o`` the object's mass plus the scenario's added masses and
  ``a_max`` the reference trajectory's largest acceleration (sampled at the supervisor rate);
* ``contact``: ``|p_o − p_e| > 3 · f_max / k_o + D_o``: the contact point is farther from the end-effector
  than three contact deflections under the largest force the vehicle can exert (``k_o``: the object's
  contact stiffness) plus the object's largest extent ``D_o`` (sphere: its diameter; box: its diagonal).

On a rejection the gate *holds*: it hands back the last accepted setpoint while that one is itself within
``ttl`` of now, else nothing (None: the caller holds its last output, as for any stale input). Counters and
the last accepted ``seq`` survive; :meth:`SetpointGate.init_state` starts over (an explicit re-synchronisation
with a returning supervisor, whose ``seq`` restarts). A setpoint without a stamp (``t_ns``/``seq`` None: the
in-process runner's direct hand-over before the release) skips the ``stale`` and ``seq`` checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from qmhil.behavior.trajectory import max_reference_acceleration
from qmhil.config import Scenario
from qmhil.nodes.supervisor import VehicleCommand

__all__ = ["REASONS", "CONTACT_DEFLECTIONS", "GateParams", "GateState", "SetpointGate"]

REASONS = ("nonfinite", "stale", "seq", "force", "jump", "contact")
"""Rejection reasons, in the order they are checked."""
CONTACT_DEFLECTIONS = 3.0
"""How many contact deflections (under the largest force) the contact point may be from the end-effector."""
_G = 9.81


@dataclass(frozen=True)
class GateParams:
    f_max_N: float
    """Largest force the vehicle can exert on the object: n_rotors · T_max − m_QM · g."""
    df_max_N: float
    """Largest change of the desired force from one accepted setpoint to the next: m_o · (g + a_max)."""
    contact_max_m: float
    """Largest distance contact point ↔ end-effector: 3 · f_max / k_o + D_o."""
    ttl_ns: int
    """Setpoints older (or newer) than this on the shared clock are stale."""

    @classmethod
    def from_scenario(cls, sc: Scenario, index: int, ttl_s: float | None = None) -> GateParams:
        """The bounds of vehicle ``index`` derived from the scenario (module docstring)."""
        from qmhil.bus.session import DEFAULT_TTL_S

        v = sc.vehicles[index]
        m_qm = v.base_mass_kg + sum(link.mass_kg for link in v.links)
        f_max = 4 * v.rotors.max_thrust_per_rotor_N - m_qm * _G  # quad_x: four rotors
        o = sc.object
        m_o = max(o.mass_kg, sc.behavior.nominal_object_mass_kg or 0.0) + sum(f.mass_kg for f in sc.faults)
        df_max = m_o * (_G + max_reference_acceleration(sc))
        extent = 2.0 * o.size_m[0] if o.shape == "sphere" else 2.0 * math.sqrt(sum(s * s for s in o.size_m))
        contact = CONTACT_DEFLECTIONS * f_max / o.contact_stiffness_N_per_m + extent
        ttl = DEFAULT_TTL_S["vehicle/setpoint"] if ttl_s is None else ttl_s
        return cls(f_max, df_max, contact, int(round(ttl * 1e9)))


@dataclass(frozen=True)
class GateState:
    last: VehicleCommand | None = None
    """The last accepted setpoint (what a rejection holds)."""
    last_t_ns: int | None = None
    """Its stamp, or, for an unstamped one, the time it was accepted."""
    last_seq: int | None = None
    accepted: int = 0
    rejected: tuple[int, ...] = (0,) * len(REASONS)
    """Per reason of :data:`REASONS`."""
    last_reason: str | None = None
    """The reason of the last rejection (None after an accepted setpoint)."""

    def counts(self) -> dict[str, int]:
        """Rejections per reason (the non-zero ones)."""
        return {r: n for r, n in zip(REASONS, self.rejected, strict=True) if n}

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected)


class SetpointGate:
    """The plausibility gate of one vehicle (parameters only; the state goes in and comes out)."""

    def __init__(self, params: GateParams) -> None:
        self.params = params

    def init_state(self) -> GateState:
        return GateState()

    def step(self, st: GateState, cmd: VehicleCommand, now_ns: int, p_e_W: ArrayLike
             ) -> tuple[GateState, VehicleCommand | None]:
        """(new state, the setpoint to act on: ``cmd`` if accepted, else the held last accepted one if it is
        still fresh, else None)."""
        reason = self._verdict(st, cmd, int(now_ns), p_e_W)
        if reason is None:
            t = cmd.t_ns if cmd.t_ns is not None else int(now_ns)
            seq = cmd.seq if cmd.seq is not None else st.last_seq
            return GateState(cmd, t, seq, st.accepted + 1, st.rejected, None), cmd
        k = REASONS.index(reason)
        counts = st.rejected[:k] + (st.rejected[k] + 1,) + st.rejected[k + 1:]
        new = replace(st, rejected=counts, last_reason=reason)
        held = st.last
        if held is None or st.last_t_ns is None or abs(int(now_ns) - st.last_t_ns) > self.params.ttl_ns:
            return new, None
        return new, held

    def _verdict(self, st: GateState, cmd: VehicleCommand, now_ns: int, p_e_W: ArrayLike) -> str | None:
        p = self.params
        f = _floats3(cmd.f_e_d_W)
        po = _floats3(cmd.p_o_W)
        pe = _floats3(p_e_W)
        if (f is None or po is None or pe is None or not math.isfinite(float(cmd.yaw_d_rad))
                or not _finite(cmd.v_o_W) or not _finite(cmd.a_o_W) or not _finite(cmd.n_W)
                or not _finite(cmd.p_ref_W) or not _finite(cmd.v_ref_W)):
            return "nonfinite"
        if cmd.t_ns is not None and abs(now_ns - cmd.t_ns) > p.ttl_ns:
            return "stale"
        if cmd.seq is not None and st.last_seq is not None and cmd.seq < st.last_seq:
            return "seq"
        if math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]) > p.f_max_N:
            return "force"
        if st.last is not None:
            g = _floats3(st.last.f_e_d_W)
            assert g is not None  # accepted setpoints are finite
            d0, d1, d2 = f[0] - g[0], f[1] - g[1], f[2] - g[2]
            if math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) > p.df_max_N:
                return "jump"
        e0, e1, e2 = po[0] - pe[0], po[1] - pe[1], po[2] - pe[2]
        if math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) > p.contact_max_m:
            return "contact"
        return None


def _floats3(v: Any) -> tuple[float, float, float] | None:
    try:
        a, b, c = v.tolist() if isinstance(v, np.ndarray) else v
        a, b, c = float(a), float(b), float(c)
    except (ValueError, TypeError):
        return None
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        return None
    return a, b, c


def _finite(v: Any) -> bool:
    return _floats3(v) is not None
