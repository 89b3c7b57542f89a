"""``check_scenario``: every limit of DESIGN §6 "Before flight", evaluated from the model and the scenario only.

1. Thrust per vehicle: ‖m_L (p̈_d − g_W) + f_o,i‖ (its own weight and acceleration, its share of the object's
   weight and dynamic load as the allocation asks it, the tilt to accelerate included in the vector's norm)
   against 4 × max_thrust_per_rotor with :data:`THRUST_RESERVE`; the rotor split of the trim moment (arm and
   contact) against each rotor's maximum with :data:`ROTOR_RESERVE`; the thrust vector's tilt against
   ``agent.max_tilt_rad``.
2. Arm joint torques at the nominal grasp posture (links' gravity and inertia + J_eᵀ f_o) against
   ``torque_limit_Nm``.
3. Friction along the reference: the exact cone program at μ_eff = (1 − slip_margin) μ at every sample; the
   smallest μ that holds every sample; the least normal force friction needs per vehicle.
4. Stability: that least normal force with the allocation's floor ``fn_min_N`` (and ceiling ``fn_max_N``)
   against :func:`qmhil.control.derived.grasp_limits` ``fn_max_stable_N``: one exact program per sample
   decides whether a distribution exists inside every vehicle's interval.
5. Geometry: inward grasp normals, arm reach, the reference above the ground, rotor clearance (advisory).

See :mod:`qmhil.check.samples` for the wrench, :mod:`qmhil.check.vehicle` for the loads and
:mod:`qmhil.check.cones` for the programs; :mod:`qmhil.check.advice` words a refusal.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qmhil.allocation.grasp import contact_frames, local_wrench_matrix
from qmhil.check.cones import ConePrograms
from qmhil.check.report import KINDS, CheckReport, CheckRow, VehicleValue
from qmhil.check.samples import DEFAULT_DT_S, G_W, WrenchSamples, sample_reference
from qmhil.check.vehicle import VehicleLoads, VehicleStatics, vehicle_loads, vehicle_statics
from qmhil.config import Scenario

__all__ = ["ROTOR_RESERVE", "THRUST_RESERVE", "CheckContext", "check_scenario", "contact_forces", "evaluate",
           "max_threshold"]

Arr = NDArray[np.float64]

THRUST_RESERVE = 0.30
"""Share of each vehicle's total thrust (4 × max_thrust_per_rotor) kept free for attitude control. A quad-X
makes roll and pitch torque by differential thrust: near full collective thrust the mixer has to give up
thrust to keep attitude (PX4's mixer does, and the vehicle sinks) or attitude to keep thrust. 30 % keeps
every rotor, on average, 0.3 T_max below saturation for the trim moment of the arm and the contact, the
attitude loop's transients and gusts, and the 10–15 % thrust a battery loses as it sags; it is also the usual
multirotor design rule (hover at ≤ 50–70 % throttle)."""

ROTOR_RESERVE = 0.0
"""Share of each rotor's maximum kept free at trim: none. The per-rotor split is the trim's hard feasibility
(the mixer must realise the thrust and the roll/pitch trim moment of the arm and the grasp with every rotor
between 0 and its maximum); the attitude loop's allowance is :data:`THRUST_RESERVE` on the total. (The shipped
transport's front rotors run at 83 % of their maximum at rest: a 10 % reserve here would be a second, uneven
reserve on the same thrust.)"""

_MU_FLOOR = 1e-4  # "no friction" in the μ search (a zero-width cone is degenerate for an interior-point solver)
_MU_CAP = 20.0  # the μ search gives up above this effective μ: the geometry cannot hold the wrench at all
_REL_TOL = 1e-3  # relative resolution of the bisections
_GROUND_TOL_M = 0.005  # a reference may rest the object on the ground (contact); deeper is an error


@dataclass(frozen=True)
class CheckContext:
    """What a refusal's advice needs beyond the rows (built by :func:`check_scenario`)."""

    sc: Scenario
    samples: WrenchSamples
    statics: tuple[VehicleStatics, ...]
    bound_N: Arr  # (N,) fn_max_stable_N
    mu_eff: float
    geometry: Callable[[int], tuple[ConePrograms, Arr]]  # sample index → its programs and contact frames
    friction_need: Arr  # (K, N) least normal force friction needs (no floor), NaN where infeasible
    squeeze_need: Arr  # (K, N) with the floor and the ceiling, NaN where infeasible
    forces_W: Arr  # (K, N, 3) the allocation's contact forces on the object (zeros where infeasible)
    loads: tuple[VehicleLoads, ...]
    mu_needed: float  # smallest μ (raw, before the slip margin) holding every sample; inf if none does
    mu_sample: int  # the sample that needs it (−1 if none)
    unique: tuple[int, ...]  # one sample per distinct (wrench, attitude): a hold repeats its first sample


def check_scenario(sc: Scenario, dt_s: float = DEFAULT_DT_S) -> CheckReport:
    """Evaluate every pre-flight limit of ``sc``; accepted, or refused with the binding limit in one sentence."""
    ctx, rows = evaluate(sc, dt_s)
    failed = [r for r in rows if r.status == "fail"]
    if not failed:
        return CheckReport(sc.name, True, "", "", tuple(rows), ctx.samples.t_s.size, dt_s)
    failed.sort(key=lambda r: KINDS.index(r.kind))  # stable: within a kind, the rows' order (the main limit first)
    binding = failed[0]
    from qmhil.check.advice import advise

    sentence, facts = advise(binding, ctx)
    return CheckReport(sc.name, False, binding.kind, sentence, tuple(rows), ctx.samples.t_s.size, dt_s, facts)


def evaluate(sc: Scenario, dt_s: float = DEFAULT_DT_S) -> tuple[CheckContext, list[CheckRow]]:
    """The context and the rows of :func:`check_scenario` (the verdict is the caller's)."""
    from qmhil.control.derived import grasp_limits

    smp = sample_reference(sc, dt_s)
    n = len(sc.vehicles)
    names = [v.name for v in sc.vehicles]
    statics = tuple(vehicle_statics(sc, i) for i in range(n))
    bound = np.asarray(grasp_limits(sc).fn_max_stable_N, dtype=float)
    al = sc.allocation
    mu_eff = (1.0 - al.slip_margin) * sc.object.mu
    scale = np.where(np.isfinite(bound) & (bound > 0.0), bound, 1.0)  # the squeeze program's per-vehicle unit
    force_scale = max(float(np.max(smp.mass_kg)) * float(G_W[2]), 1.0)
    grasp_O = np.array([v.grasp_point_O_m for v in sc.vehicles], dtype=float)
    nrm = np.array([v.grasp_normal_O for v in sc.vehicles], dtype=float)
    normal_O = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)

    geometries: dict[bytes, tuple[ConePrograms, Arr]] = {}

    def geometry(k: int) -> tuple[ConePrograms, Arr]:
        R = smp.R_W_O[k]
        key = R.tobytes()
        g = geometries.get(key)
        if g is None:
            normals = normal_O @ R.T
            M = local_wrench_matrix(grasp_O @ R.T, normals, np.zeros(3))
            g = geometries[key] = (ConePrograms(M, mu_eff, scale, al.alpha_s, al.alpha_n, force_scale),
                                   contact_frames(normals))
        return g

    K = smp.t_s.size
    W = smp.wrench_W
    friction_need = np.full((K, n), np.nan)
    squeeze_need = np.full((K, n), np.nan)
    forces = np.zeros((K, n, 3))
    seen: dict[bytes, int] = {}
    for k in range(K):
        key = W[k].tobytes() + smp.R_W_O[k].tobytes()
        j = seen.get(key)
        if j is not None:  # a hold: the same wrench at the same pose
            friction_need[k], squeeze_need[k], forces[k] = friction_need[j], squeeze_need[j], forces[j]
            continue
        seen[key] = k
        progs, frames = geometry(k)
        f = progs.squeeze(W[k], 0.0, None)
        if f.ok:
            friction_need[k] = f.s * scale
        s = progs.squeeze(W[k], al.fn_min_N, al.fn_max_N)
        if s.ok:
            squeeze_need[k] = s.s * scale
        forces[k] = contact_forces(progs, frames, W[k], al.fn_min_N, al.fn_max_N)
    loads = tuple(vehicle_loads(statics[i], smp.a_W, forces[:, i]) for i in range(n))
    uniq = sorted(seen.values())
    mu_star, mu_k = max_threshold(
        uniq, lambda k, mu: geometry(k)[0].feasible(W[k], 0.0, None, mu), _MU_FLOOR, mu_eff, _MU_CAP,
        known_hi_ok=[bool(np.all(np.isfinite(friction_need[k]))) for k in uniq],
    )
    mu_needed = 0.0 if mu_k < 0 else mu_star / (1.0 - al.slip_margin)  # −1: the normal forces alone hold it
    ctx = CheckContext(sc, smp, statics, bound, mu_eff, geometry, friction_need, squeeze_need,
                       forces, loads, mu_needed, mu_k, tuple(uniq))
    rows = _geometry_rows(sc, smp, statics) + _vehicle_rows(sc, smp, statics, loads)
    rows += _grasp_rows(ctx, names)
    return ctx, rows


def max_threshold(cands: Sequence[int], feasible: Callable[[int, float], bool], lo: float, hi: float, cap: float,
                  known_hi_ok: Sequence[bool] | None = None, rel_tol: float = _REL_TOL,
                  guess: float | None = None) -> tuple[float, int]:
    """max over ``cands`` of the least x at which ``feasible(k, x)`` holds (monotone in x), and its k.

    Bisection on the candidates still infeasible at the lower end: a candidate feasible at a trial x cannot
    be the maximum once another is infeasible there, so the set shrinks with every infeasible trial and most
    samples are solved once or twice. ``(lo, -1)`` when every candidate holds at ``lo``; ``(inf, k)`` when one
    does not hold even at ``cap``. ``known_hi_ok``: per candidate, already known to hold at ``hi``; ``guess``:
    an estimate of the answer, probed first with a point 2 % below it (a tight bracket in two passes).
    """
    cand = [k for k in cands if not feasible(k, lo)]
    if not cand:
        return lo, -1
    if known_hi_ok is not None:
        ok = dict(zip(cands, known_hi_ok, strict=True))
        bad = [k for k in cand if not ok[k]]
    else:
        bad = [k for k in cand if not feasible(k, hi)]
    while bad:  # not even hi: raise it
        lo, cand = hi, bad
        if hi >= cap:
            return math.inf, cand[0]
        hi = min(2.0 * hi, cap)
        bad = [k for k in cand if not feasible(k, hi)]
    probes = [] if guess is None else [guess, guess - 0.02 * (guess - lo)]
    while hi - lo > rel_tol * hi:
        mid = probes.pop(0) if probes else 0.5 * (lo + hi)
        if not lo < mid < hi:
            continue
        bad = [k for k in cand if not feasible(k, mid)]
        if bad:
            lo, cand = mid, bad
        else:
            hi = mid
    return hi, cand[0]


# ---------------------------------------------------------------------------------------------- rows
def _geometry_rows(sc: Scenario, smp: WrenchSamples, statics: Sequence[VehicleStatics]) -> list[CheckRow]:
    rows = []
    inward = []
    for v in sc.vehicles:
        c = np.asarray(v.grasp_point_O_m, dtype=float)
        nn = np.asarray(v.grasp_normal_O, dtype=float)
        cos = -float(c @ nn) / max(float(np.linalg.norm(c) * np.linalg.norm(nn)), 1e-12)
        inward.append(VehicleValue(v.name, 0.0, cos))
    rows.append(CheckRow("normal_inward", "normal inward", "geometry", "", tuple(inward),
                         "cosine between the normal and the contact → centre direction; must be > 0"))
    rows.append(CheckRow("arm_reach", "arm reach", "geometry", "m", tuple(
        VehicleValue(s.name, s.reach_required_m, s.reach_available_m) for s in statics),
        "mount → grasp point in the arm's plane (standoff_m, base_above_grasp_m) against the links' lengths"))
    ground = sc.environment
    if ground.ground:
        half_z = sc.object.size_m[0] if sc.object.shape == "sphere" else sc.object.size_m[2]
        p0 = np.asarray(sc.object.initial_position_W_m, dtype=float)
        p = smp.p_W
        clear = ground.ground_z_m - p[:, 2]
        k = int(np.argmin(clear))
        rows.append(CheckRow("object_ground", "object over ground", "geometry", "m",
                             (VehicleValue("object", half_z - _GROUND_TOL_M, float(clear[k]), float(smp.t_s[k])),),
                             "reference centre's height over the ground against the object's half height"))
        base_clear = []
        for s in statics:
            cz = ground.ground_z_m - (s.base_W[2] + p[:, 2] - p0[2])
            kk = int(np.argmin(cz))
            base_clear.append(VehicleValue(s.name, 0.0, float(cz[kk]), float(smp.t_s[kk])))
        rows.append(CheckRow("vehicle_ground", "base over ground", "geometry", "m", tuple(base_clear),
                             "base height over the ground as the team follows the reference"))
    if len(statics) > 1:
        vals = []
        for i, s in enumerate(statics):
            others = np.concatenate([o.hubs_W for j, o in enumerate(statics) if j != i])
            d = np.linalg.norm(s.hubs_W[:, None, :] - others[None, :, :], axis=2).min()
            need = math.sqrt(2.0) * sc.vehicles[i].rotors.arm_length_m
            vals.append(VehicleValue(s.name, need, float(d)))
        rows.append(CheckRow("rotor_clearance", "rotor clearance*", "geometry", "m", tuple(vals),
                             "nearest rotor hub of another vehicle at t = 0 against two propeller radii, the "
                             "largest propeller a quad-X frame takes being arm_length/√2; the plant does not "
                             "model vehicle–vehicle contact", warn_only=True))
    return rows


def _vehicle_rows(sc: Scenario, smp: WrenchSamples, statics: Sequence[VehicleStatics],
                  loads: Sequence[VehicleLoads]) -> list[CheckRow]:
    t = smp.t_s
    thrust, rotor, tilt, torque, pull, yaw = [], [], [], [], [], []
    for s, ld in zip(statics, loads, strict=True):
        k = int(np.argmax(ld.thrust_N))
        thrust.append(VehicleValue(s.name, float(ld.thrust_N[k]), (1.0 - THRUST_RESERVE) * s.thrust_max_N,
                                   float(t[k])))
        rmax = ld.rotor_N.max(axis=1)
        k = int(np.argmax(rmax))
        rotor.append(VehicleValue(s.name, float(rmax[k]), (1.0 - ROTOR_RESERVE) * s.rotor_max_N, float(t[k])))
        rmin = ld.rotor_N.min(axis=1)
        k = int(np.argmin(rmin))
        pull.append(VehicleValue(s.name, float(-rmin[k]), 0.0, float(t[k])))
        short = np.abs(ld.yaw_Nm) - ld.yaw_available_Nm
        k = int(np.argmax(short))
        yaw.append(VehicleValue(s.name, float(abs(ld.yaw_Nm[k])), float(ld.yaw_available_Nm[k]), float(t[k])))
        k = int(np.argmax(ld.tilt_rad))
        tilt.append(VehicleValue(s.name, math.degrees(float(ld.tilt_rad[k])), math.degrees(s.max_tilt_rad),
                                 float(t[k])))
        ratio = np.abs(ld.joint_Nm) / s.torque_limit_Nm
        k, j = (int(x) for x in np.unravel_index(int(np.argmax(ratio)), ratio.shape))
        torque.append(VehicleValue(f"{s.name} j{j + 1}", float(abs(ld.joint_Nm[k, j])),
                                   float(s.torque_limit_Nm[j]), float(t[k])))
    rows = [
        CheckRow("thrust", f"thrust, {THRUST_RESERVE * 100:.0f} % kept", "thrust", "N", tuple(thrust),
                 "‖m_L(p̈_d − g) + f_o,i‖ against (1 − reserve)·4·max_thrust_per_rotor"),
        CheckRow("rotor_max", "rotor at trim", "thrust", "N", tuple(rotor),
                 "the mixer's split of the thrust and the roll/pitch trim moment (arm, contact) at the level "
                 "base, against max_thrust_per_rotor"),
        CheckRow("yaw_torque", "yaw torque*", "thrust", "N·m", tuple(yaw),
                 "yaw trim of the grasp's lateral force against what the rotor drag can add at that split; "
                 "mixers give yaw up first (the vehicle turns), so it does not refuse", warn_only=True),
        CheckRow("tilt", "tilt", "tilt", "deg", tuple(tilt),
                 "thrust vector from the vertical against agent.max_tilt_rad"),
        CheckRow("joint_torque", "joint torque", "torque", "N·m", tuple(torque),
                 "links' gravity and inertia + J_eᵀ f_o at the nominal grasp posture, worst joint"),
    ]
    if any(v.required > 0.0 for v in pull):  # a rotor would have to pull: shown only when it happens
        rows.insert(2, CheckRow("rotor_pull", "rotor pull", "thrust", "N", tuple(pull),
                                "minus the lowest rotor thrust at trim"))
    return rows


def _grasp_rows(ctx: CheckContext, names: Sequence[str]) -> list[CheckRow]:
    sc, t = ctx.sc, ctx.samples.t_s
    al = sc.allocation
    rows = [CheckRow("friction_mu", f"μ, slip {al.slip_margin * 100:.0f} %", "friction", "",
                     (VehicleValue("team", ctx.mu_needed, sc.object.mu,
                                   float(t[ctx.mu_sample]) if ctx.mu_sample >= 0 else None),),
                     "smallest μ whose cones, shrunk by the slip margin, hold the wrench at every sample")]
    fric, stab = [], []
    # where friction alone could hold the wrench under the ceiling but not with the floor as well (the
    # allocation's bounds exclude every distribution), the need is unbounded
    conflict = (np.isnan(ctx.squeeze_need).any(axis=1) & ~np.isnan(ctx.friction_need).any(axis=1)
                & (np.nanmax(np.nan_to_num(ctx.friction_need, nan=0.0), axis=1) <= al.fn_max_N))
    for i, name in enumerate(names):
        fk, fv = _worst(np.where(conflict, np.inf, ctx.friction_need[:, i]))
        fric.append(VehicleValue(name, fv, al.fn_max_N, float(t[fk])))
        sk, sv = _worst(ctx.squeeze_need[:, i])
        stab.append(VehicleValue(name, sv, float(ctx.bound_N[i]), float(t[sk])))
    rows.append(CheckRow("friction_fn", "f_n for friction", "friction", "N", tuple(fric),
                         "least squeeze (min of the largest f_n / its stability bound) the cones need, against "
                         "allocation.fn_max_N"))
    rows.append(CheckRow("stability", "f_n ≤ stable", "stability", "N", tuple(stab),
                         f"least squeeze with the floor fn_min_N = {al.fn_min_N:g} N against grasp_limits' "
                         "fn_max_stable_N"))
    return rows


def contact_forces(progs: ConePrograms, frames: Arr, w: Arr, lo: float, hi: float) -> Arr:
    """World-frame forces (N, 3) the allocation asks of each contact for wrench ``w``. When its ceiling ``hi``
    makes that infeasible, without the ceiling; when friction cannot hold ``w`` at all, the least-norm split of
    the grasp map (the load the vehicles carry whatever the grasp does)."""
    for ceiling in (hi, None):
        q = progs.allocate(w, lo, ceiling)
        if q.ok and q.x is not None:
            return np.asarray(np.einsum("nij,nj->ni", frames, q.x))
    n = frames.shape[0]
    x = np.linalg.lstsq(progs.M, w, rcond=None)[0].reshape(n, 3)
    return np.asarray(np.einsum("nij,nj->ni", frames, x))


def _worst(x: Arr) -> tuple[int, float]:
    """Index and value of the largest entry, NaN (infeasible) counting as +inf."""
    y = np.where(np.isnan(x), np.inf, x)
    k = int(np.argmax(y))
    return k, float(y[k])
