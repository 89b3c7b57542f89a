"""Every controller gain, allocation weight and estimator noise, derived from the vehicle, object and task.

A scenario states physics (vehicles, object, world), the task (trajectory) and rates; the gains follow from
them here, each with its formula (docs/control.md derives them). A scenario file may still set a gain
explicitly (an experiment, a test): :func:`derive` leaves every field the file set alone.

Chain of bandwidths, from the autopilot up:

* the autopilot's roll/pitch loop ``k_att`` (``autopilot.attitude_p``, rad/s) is the fastest loop the agent
  can lean on; the agent's end-effector position loop sits a factor 2.2 below it:
  ω_p = k_att / 2.2, ``position_gain_per_s2`` K_p = ω_p², ``beta_per_s`` β = 2 ω_p (critically damped);
* the object's impedance sits a factor 1.8 above ω_p (it acts through the contact forces, which the agents'
  admittance realises faster than their positions): ω_o = 1.8 ω_p, K = m_o ω_o², D = 2 ζ_o m_o ω_o with
  ζ_o = 1.4 (over-damped: the object must not ring in the grasp); rotational σ = I_o ω_o², γ = 2 ζ_r I_o ω_o,
  ζ_r = 1.2; the mass adaptation's Λ = ω_o / 3 and Γ = 2.5 m_o (kg per m²/s³: a 50 % mass error is learnt in
  about a second at the errors the impedance leaves);
* the Kalman force estimator's measurement noise is the F/T sensor's (``noise.ft_std_N``²), its process
  noise on the force's second derivative sets its bandwidth ω_f = (q / r)^¼ at the loop that uses the
  estimate, the agent's ω_p (faster only passes noise into the setpoints): q = r ω_p⁴;
* the allocation weighs normal force at α_n / α_s = 0.15 (α1 > α2, paper III-B: the cheaper normal force
  buys friction margin), floors each normal force at what the F/T noise asks for a tangential force to stay
  inside the cone (3 σ_F/T / μ_eff, μ_eff = (1 − slip margin) μ) and at 1.5 times what friction needs at rest,
  but not past the grasp-stability bound below, and caps it at the vehicle's spare
  thrust (four rotors' thrust, 30 % kept for attitude control, less its own weight);
* the agents' tangential anchor (the reference contact point) stays within d of the measured object: the larger
  of ½ μ_eff fn_min k1 / k_hold (the tangential force the anchor's offset then asks, k_hold d, is half the
  grip's friction) and 3 m_o a_max / K, the lag the object's impedance has at the task's largest reference
  acceleration: a blocked object is not pulled at, a carried one is.

Grasp stability (CONTROL.md, docs/control.md): a force-controlled point contact pressed with normal force
f_n at distance r from the object's centre gives the object a rotational stiffness −f_n r per contact; the
end-effector's closed-loop tangential stiffness k_t restores k_t r². Statically stable when, per contact,
f_n < k_t r / (1 + margin). :func:`grasp_limits` evaluates that bound.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Set
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qmhil.behavior.trajectory import max_reference_acceleration
from qmhil.config import Scenario

__all__ = [
    "ATTITUDE_TO_POSITION",
    "GraspLimits",
    "STABILITY_MARGIN",
    "THRUST_RESERVE",
    "contact_radius_m",
    "derive",
    "derived_values",
    "friction_floor_N",
    "grasp_limits",
]

Arr = NDArray[np.float64]

ATTITUDE_TO_POSITION = 2.2
"""Bandwidth ratio between the autopilot's attitude loop and the agent's end-effector position loop."""
OBJECT_TO_POSITION = 1.8
"""Bandwidth ratio between the object's impedance and the agents' position loop."""
ZETA_OBJECT = 1.4
ZETA_ROTATION = 1.2
ALPHA_N_RATIO = 0.15
GRIP_OVER_FRICTION = 1.5
"""The grip floor over what friction needs to hold the object at rest."""
THRUST_RESERVE = 0.3
"""Share of the rotors' thrust kept for attitude control."""
STABILITY_MARGIN = 0.05
"""Relative margin kept between the squeeze and the bound k_t·r (the bound is checked against closed-loop
runs, see :func:`grasp_limits`)."""


@dataclass(frozen=True)
class GraspLimits:
    """Per vehicle (arrays of length N)."""

    r_contact_m: Arr  # centre to the contact's tangent plane
    k_t_N_per_m: Arr  # end-effector tangential stiffness (closed loop)
    fn_max_stable_N: Arr  # k_t·r / (1 + margin)


def derived_values(sc: Scenario, explicit: Set[str] = frozenset()) -> dict[str, float | tuple[float, float, float]]:
    """The derived value of every gain field, by dotted path (see the module docstring)."""
    k_att = float(min(sc.autopilot.attitude_p[0], sc.autopilot.attitude_p[1]))
    w_p = k_att / ATTITUDE_TO_POSITION
    w_o = OBJECT_TO_POSITION * w_p
    o = sc.object
    b = sc.behavior
    m_o = o.mass_kg if b.nominal_object_mass_kg is None else b.nominal_object_mass_kg
    i_o = _object_inertia_kgm2(o.shape, o.size_m, m_o)
    K = m_o * w_o**2
    D = 2.0 * ZETA_OBJECT * m_o * w_o
    r_ft = max(sc.noise.ft_std_N, 1e-3) ** 2
    mu_eff = (1.0 - sc.allocation.slip_margin) * o.mu
    # the grip: 1.5 times what friction needs at rest (the dynamic load, the force-tracking error), but not
    # past the stability bound, and never under what friction needs nor what the F/T noise asks (3σ / μ_eff)
    fn_noise = 3.0 * math.sqrt(r_ft) / max(mu_eff, 1e-6)
    fn_fric = float(np.max(friction_floor_N(sc))) if sc.vehicles else 0.0
    fn_stab = float(np.min(grasp_limits(sc).fn_max_stable_N)) if sc.vehicles else math.inf
    fn_max = min(_spare_thrust_N(v) for v in sc.vehicles) if sc.vehicles else 30.0
    fn_min = min(max(fn_fric, min(max(fn_noise, GRIP_OVER_FRICTION * fn_fric), fn_stab)), fn_max)
    a_max = max_reference_acceleration(sc, dt_s=0.02)
    fn_min_set = sc.allocation.fn_min_N if "allocation.fn_min_N" in explicit else fn_min
    return {
        "agent.position_gain_per_s2": w_p**2,
        "agent.beta_per_s": 2.0 * w_p,
        "agent.tangent_anchor_max_m": max(0.5 * mu_eff * fn_min_set * sc.agent.k1_m_per_Ns / sc.agent.tangent_hold_per_s
                                          if sc.agent.tangent_hold_per_s > 0 else 0.0, 3.0 * m_o * a_max / K),
        "behavior.stiffness_N_per_m": (K, K, K),
        "behavior.damping_Ns_per_m": (D, D, D),
        "behavior.rot_stiffness_Nm": i_o * w_o**2,
        "behavior.rot_damping_Nms": 2.0 * ZETA_ROTATION * i_o * w_o,
        "behavior.adapt_lambda": w_o / 3.0,
        "behavior.adapt_gain": 2.5 * m_o,
        "estimator.kf_ft_variance_N2": r_ft,
        "estimator.kf_process_noise": r_ft * w_p**4,
        "allocation.alpha_s": 1.0,
        "allocation.alpha_n": ALPHA_N_RATIO,
        "allocation.fn_min_N": fn_min,
        "allocation.fn_max_N": fn_max,
    }


def derive(sc: Scenario, explicit: Set[str] = frozenset()) -> Scenario:
    """``sc`` with every gain field the scenario file did not set (``explicit``: dotted paths it set) replaced
    by its derived value."""
    values = derived_values(sc, explicit)
    groups: dict[str, dict[str, object]] = {}
    for path, value in values.items():
        if path in explicit:
            continue
        table, name = path.split(".")
        groups.setdefault(table, {})[name] = value
    return dataclasses.replace(sc, **{t: dataclasses.replace(getattr(sc, t), **kv) for t, kv in groups.items()})


def contact_radius_m(sc: Scenario) -> Arr:
    """Distance from the object's centre to each contact's tangent plane, |c_i · n_i| (m)."""
    out = []
    for v in sc.vehicles:
        c = np.asarray(v.grasp_point_O_m, dtype=float)
        n = np.asarray(v.grasp_normal_O, dtype=float)
        out.append(abs(float(c @ n)) / float(np.linalg.norm(n)))
    return np.array(out)


def grasp_limits(sc: Scenario, margin: float | None = None) -> GraspLimits:
    """The stability bound on each contact's normal force for scenario ``sc``.

    k_t: the end-effector's tangential stiffness along the direction its planar arm cannot move it, which
    only the base provides. The agent cancels the measured contact force through the thrust (τ_L^d's −f̂), so
    its position loop does not yield to it; what yields is (1) the hanging end-effector: to push sideways with
    f the base tilts by f/W, which swings an end-effector h below the centroid by h f/W, and (2) the
    admittance target, which a tangential force error moves against the tangential anchor by k1 f / k_hold:
    1/k_t = h / (m_L g) + k1 / k_hold. Checked against closed-loop runs (transport: 0.6 kg at μ 0.6, f_n 2.7 N
    against a bound of 2.96 N, held; 0.8 kg, f_n 3.6 N, and a 3.5 N squeeze of the 0.4 kg sphere diverged)."""
    mg = STABILITY_MARGIN if margin is None else margin
    r = contact_radius_m(sc)
    g = sc.agent
    k_adm = g.tangent_hold_per_s / g.k1_m_per_Ns if g.tangent_hold_per_s > 0 else 0.0
    k_t = []
    for v in sc.vehicles:
        compliance = _hang_m(v) / (_vehicle_mass_kg(v) * 9.81) + (1.0 / k_adm if k_adm > 0 else math.inf)
        k_t.append(1.0 / compliance if compliance > 0 else math.inf)
    kt = np.array(k_t)
    return GraspLimits(r, kt, kt * r / (1.0 + mg))


def friction_floor_N(sc: Scenario) -> Arr:
    """Per contact, the normal force friction needs to carry an equal share of the object's weight at rest
    with the slip margin: W / (N (sin ε + μ_eff cos ε)), ε the inward normal's elevation (up positive)."""
    n = max(len(sc.vehicles), 1)
    w = sc.object.mass_kg * 9.81 / n
    mu_eff = (1.0 - sc.allocation.slip_margin) * sc.object.mu
    out = []
    for v in sc.vehicles:
        nrm = np.asarray(v.grasp_normal_O, dtype=float)
        nrm = nrm / np.linalg.norm(nrm)
        up = -float(nrm[2])  # NED: −z is up
        horiz = math.sqrt(max(0.0, 1.0 - up * up))
        den = up + mu_eff * horiz
        out.append(w / den if den > 1e-6 else math.inf)
    return np.array(out)


# ---------------------------------------------------------------------------------------------- private
def _hang_m(v) -> float:  # noqa: ANN001 (VehicleConfig)
    """How far below the vehicle's centroid its end-effector hangs at the grasp (the base is
    ``base_above_grasp_m`` above the grasp point; the centroid sits between base and arm by their masses)."""
    m_b = v.base_mass_kg
    m_arm = sum(link.mass_kg for link in v.links)
    # the arm's mass hangs about half way down to the grasp
    z_c = (m_arm * 0.5 * v.base_above_grasp_m) / (m_b + m_arm)
    return max(v.base_above_grasp_m - z_c, 0.0)


def _vehicle_mass_kg(v) -> float:  # noqa: ANN001 (VehicleConfig)
    """Base and arm links: the QM's total mass (what Pinocchio's model of it sums to)."""
    return float(v.base_mass_kg + sum(link.mass_kg for link in v.links))


def _spare_thrust_N(v) -> float:  # noqa: ANN001 (VehicleConfig)
    total = 4.0 * v.rotors.max_thrust_per_rotor_N * (1.0 - THRUST_RESERVE)
    return max(total - _vehicle_mass_kg(v) * 9.81, 1.0)


def _object_inertia_kgm2(shape: str, size: tuple[float, float, float], mass: float) -> float:
    """The smallest principal inertia of the object (sphere: 2/5 m r²; box of half extents a, b, c)."""
    if shape == "sphere":
        return 0.4 * mass * size[0] ** 2
    a, b, c = size
    return min(mass * (b * b + c * c), mass * (a * a + c * c), mass * (a * a + b * b)) / 3.0
