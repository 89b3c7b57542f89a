"""A refusal in one sentence: the binding limit, its numbers, and what would lift it, computed where possible.

The suggestions come from the same models as the limits:

* *carry speed*: slowing the reference by σ scales its dynamic wrench (and the vehicles' acceleration) by σ²;
  the largest σ² that passes at every sample is found by bisection (:func:`qmhil.check.core.max_threshold`
  on 1 − σ²), the speed is σ times the reference's top speed. Offered only when the reference at rest passes.
* *payload*: the object's force scales with its mass (exactly for the friction need, which is homogeneous in
  the wrench; roughly for the allocation, whose floor fn_min_N does not scale), so the largest mass is the
  current one times the largest admissible scale: a root of ‖A + sB‖ = T for the thrust, a linear bound for a
  joint, bound / need for the squeeze.
* *vehicles*: each vehicle's share of the object falls as 1/N with more vehicles on the same ring, so N' =
  ⌈N / s⌉ with the same scale s (an estimate: a different ring changes the geometry).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qmhil.check.core import ROTOR_RESERVE, THRUST_RESERVE, CheckContext, contact_forces, max_threshold
from qmhil.check.report import CheckRow
from qmhil.check.samples import G_W
from qmhil.check.vehicle import VehicleLoads, VehicleStatics, vehicle_loads

__all__ = ["advise"]

Arr = NDArray[np.float64]


def advise(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    """The sentence for the binding ``row`` and the numbers behind its suggestion."""
    handler = _HANDLERS.get(row.key, _generic)
    sentence, facts = handler(row, ctx)
    return "refused: " + sentence, facts


# ---------------------------------------------------------------------------------------------- geometry
def _normal(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    return (f"{w.vehicle}'s grasp normal points out of the object (cosine {w.available:.2f} with the inward "
            f"direction): the inward normal at a contact c is along −c, fix grasp_normal_O", {})


def _reach(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    return (f"{w.vehicle}'s arm cannot reach its grasp point: it is {w.required:.2f} m from the arm's mount, the "
            f"links span {w.available:.2f} m: lower standoff_m or base_above_grasp_m, or lengthen the links", {})


def _object_ground(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    depth = w.required - w.available
    return (f"the reference takes the object {depth * 100:.1f} cm into the ground at t = {w.t_s:.2f} s: raise the "
            "trajectory's waypoints or the initial position", {"depth_m": depth})


def _vehicle_ground(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    return (f"{w.vehicle} would fly {-w.available:.2f} m below the ground at t = {w.t_s:.2f} s: raise the "
            "trajectory or lower base_above_grasp_m", {})


# ---------------------------------------------------------------------------------------------- thrust
def _thrust(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    i = _vehicle_index(ctx, w.vehicle)
    st = ctx.statics[i]
    k = _sample_index(ctx, w.t_s)
    self_N = float(np.linalg.norm(st.mass_kg * (ctx.samples.a_W[k] - G_W)))
    m = float(np.max(ctx.samples.mass_kg))
    if self_N >= w.available:
        return (f"{w.vehicle} needs {self_N:.1f} N of thrust for itself at t = {w.t_s:.2f} s, more than the "
                f"{w.available:.1f} N it may use of its {st.thrust_max_N:.0f} N with a {THRUST_RESERVE * 100:.0f} % "
                "reserve: stronger rotors or a lighter vehicle", {"self_N": self_N})
    s = min(_scale_for_norm(ctx.statics[j].mass_kg * (ctx.samples.a_W - G_W), ctx.forces_W[:, j],
                            (1.0 - THRUST_RESERVE) * ctx.statics[j].thrust_max_N) for j in range(len(ctx.statics)))
    n_need = _vehicles_needed(len(ctx.statics), s)
    facts: dict[str, Any] = {"self_N": self_N, "load_scale": s, "mass_max_kg": s * m, "vehicles_needed": n_need}
    parts = [f"add vehicles (≈ {n_need} in all)", f"lighten the payload to ≤ {s * m:.2f} kg{_of(ctx)}"]
    speed = _speed_that_passes(ctx, lambda k, lam: _loads_ok(
        ctx, k, lam, lambda st, ld: float(ld.thrust_N[0]) <= (1.0 - THRUST_RESERVE) * st.thrust_max_N))
    if speed is not None:
        parts.append(f"lower the carry speed to ≤ {speed:.2f} m/s")
        facts["speed_max_m_s"] = speed
    return (f"{w.vehicle} needs {w.required:.1f} N of thrust at t = {w.t_s:.2f} s for its share of the {m:.3g} kg "
            f"object and itself ({self_N:.1f} N), but may use {w.available:.1f} N of its {st.thrust_max_N:.0f} N "
            f"with a {THRUST_RESERVE * 100:.0f} % reserve: {_either(parts)}", facts)


def _rotor(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    st = ctx.statics[_vehicle_index(ctx, w.vehicle)]
    tail = "a lighter arm or payload, or rotors further out (rotors.arm_length_m)"
    speed = _speed_that_passes(ctx, lambda k, lam: _loads_ok(
        ctx, k, lam, lambda st, ld: float(ld.rotor_N[0].max()) <= (1.0 - ROTOR_RESERVE) * st.rotor_max_N))
    if speed is not None:
        tail += f", or a carry speed ≤ {speed:.2f} m/s"
    return (f"{w.vehicle}'s most loaded rotor needs {w.required:.1f} N at t = {w.t_s:.2f} s to hold the thrust and "
            f"the trim moment of its arm and grasp, above its {st.rotor_max_N:g} N: {tail}", {"speed_max_m_s": speed})


def _pull(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    return (f"{w.vehicle} would need a rotor to pull {w.required:.1f} N at t = {w.t_s:.2f} s (its mixer cannot make "
            "the torque of the arm and the grasp with positive thrusts): a lighter arm or payload, or a larger "
            "yaw_moment_coeff_m", {})


def _tilt(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    speed = _speed_that_passes(ctx, lambda k, lam: _loads_ok(
        ctx, k, lam, lambda st, ld: float(ld.tilt_rad[0]) <= st.max_tilt_rad))
    tail = (f": lower the carry speed to ≤ {speed:.2f} m/s (the reference peaks at "
            f"{ctx.samples.speed_max_m_s:.2f} m/s)" if speed is not None else
            ": it tilts this far at rest, the grasp's lateral forces exceed what the thrust can lean against")
    return (f"{w.vehicle} needs a {w.required:.0f}° tilt at t = {w.t_s:.2f} s, beyond agent.max_tilt_rad "
            f"({w.available:.0f}°){tail}", {"speed_max_m_s": speed})


# ---------------------------------------------------------------------------------------------- torque
def _torque(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    name, _, j_txt = w.vehicle.rpartition(" j")
    i = _vehicle_index(ctx, name)
    j = int(j_txt) - 1
    st = ctx.statics[i]
    a = ctx.samples.a_W
    tau0 = (a @ st.A.T + st.g)[:, 6 + j]  # the arm itself
    tau1 = (ctx.forces_W[:, i] @ st.Jt.T)[:, 6 + j]  # the grasp load
    lim = float(st.torque_limit_Nm[j])
    m = float(np.max(ctx.samples.mass_kg))
    if float(np.max(np.abs(tau0))) > lim:
        return (f"joint {j + 1} of {name} needs {float(np.max(np.abs(tau0))):.1f} N·m to hold the arm itself, above "
                f"its {lim:g} N·m limit: a stronger joint or a lighter arm", {})
    with np.errstate(divide="ignore", invalid="ignore"):
        s_each = np.where(tau1 > 0, (lim - tau0) / tau1, np.where(tau1 < 0, (lim + tau0) / -tau1, np.inf))
    s = float(np.min(s_each))
    return (f"joint {j + 1} of {name} needs {w.required:.1f} N·m at t = {w.t_s:.2f} s, its limit is {lim:g} N·m: a "
            f"stronger joint, or a payload ≤ {s * m:.2f} kg{_of(ctx)}", {"mass_max_kg": s * m})


# ---------------------------------------------------------------------------------------------- friction
def _friction_mu(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    sc = ctx.sc
    w = row.worst
    slip = sc.allocation.slip_margin
    mu = sc.object.mu
    if not math.isfinite(ctx.mu_needed):
        return (f"no friction coefficient holds the wrench at t = {w.t_s:.2f} s: the grasp's contacts cannot apply "
                "it (contacts and normals too nearly aligned for the object's weight and motion): move the grasp "
                "points or add vehicles", {"mu_needed": None})
    mu_eff_need = ctx.mu_needed * (1.0 - slip)
    parts = [f"a grippier contact (μ ≥ {ctx.mu_needed:.2f})"]
    facts: dict[str, Any] = {"mu_needed": ctx.mu_needed}
    if mu_eff_need < mu:
        slip_max = 1.0 - mu_eff_need / mu
        parts.append(f"allocation.slip_margin ≤ {slip_max:.2f}")
        facts["slip_margin_max"] = slip_max

    def ok(k: int, lam: float) -> bool:
        progs, _ = ctx.geometry(k)
        return progs.feasible(_wrench(ctx, k, lam), 0.0, None)

    speed = _speed_that_passes(ctx, ok)
    if speed is not None:
        parts.append(f"a carry speed ≤ {speed:.2f} m/s")
        facts["speed_max_m_s"] = speed
    return (f"the grasp needs μ ≥ {ctx.mu_needed:.2f} at t = {w.t_s:.2f} s to hold with the {slip * 100:.0f} % slip "
            f"margin, the object has μ = {mu:g}: {_either(parts)}", facts)


def _friction_fn(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    al = ctx.sc.allocation
    if not math.isfinite(w.required):
        return (f"no distribution with every f_n in [fn_min_N, fn_max_N] = [{al.fn_min_N:g}, {al.fn_max_N:g}] N "
                f"holds the wrench at t = {w.t_s:.2f} s, although friction alone could: lower allocation.fn_min_N "
                "or raise allocation.fn_max_N", {})
    return (f"friction needs f_n ≥ {w.required:.1f} N from {w.vehicle} at t = {w.t_s:.2f} s, above "
            f"allocation.fn_max_N = {w.available:g} N: raise allocation.fn_max_N or lighten the load",
            {"fn_needed_N": w.required})


# ---------------------------------------------------------------------------------------------- stability
def _stability(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    sc = ctx.sc
    al = sc.allocation
    w = row.worst
    i = _vehicle_index(ctx, w.vehicle)
    fric = np.where(np.isnan(ctx.friction_need), np.inf, ctx.friction_need)
    need = float(np.max(fric[:, i]))
    bound = float(ctx.bound_N[i])
    ratio = float(np.max(fric / ctx.bound_N))  # friction alone, worst vehicle, relative to its bound
    if ratio <= 1.0 and al.fn_min_N > float(np.min(ctx.bound_N)):
        return (f"the allocation's floor fn_min_N = {al.fn_min_N:g} N squeezes harder than this team is stable for "
                f"(up to {float(np.min(ctx.bound_N)):.2f} N; friction needs only {need:.2f} N): lower "
                f"allocation.fn_min_N to ≤ {float(np.min(ctx.bound_N)):.2f} N",
                {"fn_needed_N": need, "fn_stable_N": bound, "fn_min_max_N": float(np.min(ctx.bound_N))})
    parts = []
    facts: dict[str, Any] = {"fn_needed_N": need, "fn_stable_N": bound}

    def holds(w: Arr, k: int) -> bool:
        s = ctx.geometry(k)[0].squeeze(w, al.fn_min_N, al.fn_max_N)
        return s.ok and s.s <= 1.0

    if math.isfinite(ratio) and ratio > 1.0:
        n_need = _vehicles_needed(len(ctx.statics), 1.0 / ratio)
        parts.append(f"add vehicles (≈ {n_need} in all)")
        facts["vehicles_needed"] = n_need
    mass = _mass_that_passes(ctx, holds)
    if mass is not None:
        parts.append(f"lighten the payload to ≤ {mass:.2f} kg{_of(ctx)}")
        facts["mass_max_kg"] = mass
    speed = _speed_that_passes(ctx, lambda k, lam: holds(_wrench(ctx, k, lam), k))
    if speed is not None:
        parts.append(f"lower the carry speed to ≤ {speed:.2f} m/s")
        facts["speed_max_m_s"] = speed
    parts.append("give the grasp a larger contact radius or stiffer tangential loops")
    floor = ""
    if al.fn_min_N > float(np.min(ctx.bound_N)):  # no remedy helps while the floor itself is above the bound
        floor = f"lower allocation.fn_min_N to ≤ {float(np.min(ctx.bound_N)):.2f} N and "
        facts["fn_min_max_N"] = float(np.min(ctx.bound_N))
    return (f"needs f_n ≥ {need:.2f} N for friction from {w.vehicle} at t = {w.t_s:.2f} s; this team is "
            f"stable up to {bound:.2f} N of squeeze: {floor}{_either(parts)}", facts)


def _generic(row: CheckRow, ctx: CheckContext) -> tuple[str, dict[str, Any]]:
    w = row.worst
    return (f"{row.limit}: {w.vehicle} needs {w.required:.3g} {row.unit}, {w.available:.3g} {row.unit} "
            "available", {})


_HANDLERS: dict[str, Callable[[CheckRow, CheckContext], tuple[str, dict[str, Any]]]] = {
    "normal_inward": _normal,
    "arm_reach": _reach,
    "object_ground": _object_ground,
    "vehicle_ground": _vehicle_ground,
    "thrust": _thrust,
    "rotor_max": _rotor,
    "rotor_pull": _pull,
    "tilt": _tilt,
    "joint_torque": _torque,
    "friction_mu": _friction_mu,
    "friction_fn": _friction_fn,
    "stability": _stability,
}


# ---------------------------------------------------------------------------------------------- helpers
def _either(parts: list[str]) -> str:
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " or " + parts[-1]


def _of(ctx: CheckContext) -> str:
    """' (of the 0.6 kg carried)' when faults add mass to the configured object, else ''."""
    m = float(np.max(ctx.samples.mass_kg))
    return f" (of the {m:g} kg carried with the added mass)" if m > ctx.sc.object.mass_kg else ""


def _vehicle_index(ctx: CheckContext, name: str) -> int:
    return [v.name for v in ctx.sc.vehicles].index(name)


def _sample_index(ctx: CheckContext, t_s: float | None) -> int:
    return 0 if t_s is None else int(np.argmin(np.abs(ctx.samples.t_s - t_s)))


def _vehicles_needed(n: int, scale: float) -> int:
    """Vehicles for which each one's share of the object is ``scale`` times today's or less."""
    return n if scale >= 1.0 else math.ceil(n / max(scale, 1e-9) - 1e-9)


def _scale_for_norm(A: Arr, B: Arr, T: float) -> float:
    """Largest s ≥ 0 with ‖A_k + s B_k‖ ≤ T for every k (A, B (K, 3); ‖A_k‖ ≤ T assumed)."""
    bb = np.einsum("ki,ki->k", B, B)
    ab = np.einsum("ki,ki->k", A, B)
    aa = np.einsum("ki,ki->k", A, A)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (-ab + np.sqrt(np.maximum(ab * ab - bb * (aa - T * T), 0.0))) / bb
    s = np.where(bb > 1e-18, s, np.inf)
    return float(max(np.min(s), 0.0))


def _wrench(ctx: CheckContext, k: int, lam: float) -> Arr:
    return np.asarray(ctx.samples.static_W[k] + lam * ctx.samples.dynamic_W[k])


def _forces_at(ctx: CheckContext, k: int, lam: float) -> Arr:
    """The allocation's world-frame contact forces (N, 3) for sample k with its dynamic part scaled by lam."""
    al = ctx.sc.allocation
    progs, frames = ctx.geometry(k)
    return contact_forces(progs, frames, _wrench(ctx, k, lam), al.fn_min_N, al.fn_max_N)


def _mass_that_passes(ctx: CheckContext, holds: Callable[[Arr, int], bool]) -> float | None:
    """The largest carried mass (scaling every sample's mass, the environment push kept) for which
    ``holds(wrench, k)`` at every sample, or None (not even a weightless object)."""
    smp = ctx.samples
    mass_part = smp.static_W + smp.dynamic_W - smp.push_W
    # the squeeze is homogeneous in the wrench but for the floor and the push: s = bound / need is near
    ratio = np.nanmax(np.where(np.isnan(ctx.squeeze_need), np.inf, ctx.squeeze_need) / ctx.bound_N, axis=1)
    worst = float(np.max(ratio))
    guess = 1.0 - 1.0 / worst if math.isfinite(worst) and worst > 1.0 else None
    x, _ = max_threshold(list(ctx.unique), lambda k, x: holds(smp.push_W[k] + (1.0 - x) * mass_part[k], k),
                         0.0, 1.0, 1.0, guess=guess)
    if not math.isfinite(x) or x >= 1.0:
        return None
    return (1.0 - x) * float(np.max(smp.mass_kg))


def _loads_ok(ctx: CheckContext, k: int, lam: float, test: Callable[[VehicleStatics, VehicleLoads], bool]) -> bool:
    """``test`` holds for every vehicle's loads at sample k with the dynamic part scaled by lam."""
    f = _forces_at(ctx, k, lam)
    a = lam * ctx.samples.a_W[k : k + 1]
    return all(test(st, vehicle_loads(st, a, f[None, i])) for i, st in enumerate(ctx.statics))


def _speed_that_passes(ctx: CheckContext, ok: Callable[[int, float], bool]) -> float | None:
    """The top speed of the slowest uniformly slowed reference that passes ``ok(k, σ²)`` everywhere, or None
    (the reference at rest fails too, or it does not move)."""
    dyn = np.linalg.norm(ctx.samples.dynamic_W, axis=1) > 0.0
    v_max = ctx.samples.speed_max_m_s
    if not np.any(dyn) or v_max <= 0.0:
        return None
    cands = [k for k in ctx.unique if dyn[k]]
    x, _ = max_threshold(cands, lambda k, x: ok(k, 1.0 - x), 0.0, 1.0, 1.0)
    lam = 1.0 - x
    if not math.isfinite(x) or lam <= 0.0:
        return None
    return math.sqrt(lam) * v_max
