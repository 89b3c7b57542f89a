"""The reference, sampled: the object wrench the contacts must apply for perfect tracking, per instant.

For ``qmhil check`` (no simulation): along the scenario's reference (``build_trajectory``, as the supervisor
builds it) every ``dt_s`` the object is where the reference says, so the contacts apply (world frame NED,
on the object, about its centre)

    f_o = m(t) (p̈_d − g_W) + f_push,      τ_o = I_W ω̇_d + ω_d × I_W ω_d,   I_W = R_d I_O R_dᵀ,

with m(t) the configured mass plus every ``add_mass`` fault at or before t (the true mass: the adaptive law
converges to it, and it is what the grasps carry either way). ``f_push`` is the static push of the behaviour
law where the reference runs into an environment block (the object stops at the face, the law presses with
its stiffness on the penetration: K e for impedance/transport, K_s Λ e for the adaptive law, ÷ (1 + α)).
The block's own friction on the object is neglected.

The wrench is split into a static part (weight, push) and a dynamic part (m p̈_d and the rotational terms):
slowing the whole reference down by σ scales the dynamic part by σ², which is how the check computes a carry
speed that would pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qmhil.behavior.trajectory import build_trajectory
from qmhil.config import Scenario

__all__ = ["DEFAULT_DT_S", "G_W", "WrenchSamples", "object_inertia_O", "sample_reference"]

Arr = NDArray[np.float64]

DEFAULT_DT_S = 0.025
"""Sampling period of the reference (s). A minimum-jerk segment of T seconds has its acceleration peak flat to
(π·dt/T)² ≈ 0.07 % for T = 3 s, so 25 ms misses nothing a shipped reference does."""

G_W = np.array([0.0, 0.0, 9.81])
"""Gravity, world frame NED (m/s²)."""

_H_S = 1e-4  # central-difference step for the reference's angular acceleration (s)


@dataclass(frozen=True)
class WrenchSamples:
    """The sampled reference and the wrench it needs; arrays over K samples."""

    t_s: Arr  # (K,) sample times from 0 to duration_s
    mass_kg: Arr  # (K,) object mass carried at t (faults included)
    p_W: Arr  # (K, 3) reference position of the object's centre
    v_W: Arr  # (K, 3) reference velocity
    a_W: Arr  # (K, 3) reference acceleration
    R_W_O: Arr  # (K, 3, 3) reference attitude
    static_W: Arr  # (K, 6) weight and environment push: [f_o; τ_o] at rest at the reference pose
    dynamic_W: Arr  # (K, 6) m p̈_d and the rotational terms: scales with σ² when the reference is slowed by σ
    push_W: Arr  # (K, 6) the environment push alone (part of static_W; does not scale with the mass)

    @property
    def wrench_W(self) -> Arr:
        """(K, 6) the whole wrench [f_o; τ_o] the contacts apply on the object."""
        return self.static_W + self.dynamic_W

    @property
    def speed_max_m_s(self) -> float:
        """The reference's top speed (m/s)."""
        return float(np.max(np.linalg.norm(self.v_W, axis=1), initial=0.0))


def sample_reference(sc: Scenario, dt_s: float = DEFAULT_DT_S) -> WrenchSamples:
    """Sample ``sc``'s reference every ``dt_s`` over [0, duration_s] (both ends included)."""
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be positive, got {dt_s}")
    o = sc.object
    traj = build_trajectory(sc.behavior.trajectory, np.asarray(o.initial_position_W_m, dtype=float))
    n = int(np.floor(sc.duration_s / dt_s + 1e-9)) + 1
    t: Arr = np.arange(n, dtype=np.float64) * dt_s
    if t[-1] < sc.duration_s - 1e-9:
        t = np.append(t, sc.duration_s)
    k = t.size
    p = np.empty((k, 3))
    v = np.empty((k, 3))
    a = np.empty((k, 3))
    omega = np.empty((k, 3))
    alpha = np.empty((k, 3))
    R = np.empty((k, 3, 3))
    from qmhil.rotations import quat_to_rot

    for i, ti in enumerate(t):
        ref = traj(float(ti))
        p[i], v[i], a[i], omega[i] = ref.p_W, ref.v_W, ref.a_W, ref.omega_W
        R[i] = quat_to_rot(ref.q_W_O)
        alpha[i] = (traj(float(ti) + _H_S).omega_W - traj(float(ti) - _H_S).omega_W) / (2.0 * _H_S)
    mass = np.full(k, o.mass_kg)
    for f in sc.faults:
        if f.kind == "add_mass":
            mass[t >= f.t_s] += f.mass_kg
    I_O = object_inertia_O(sc)
    scale = mass / o.mass_kg  # the inertia grows with the carried mass (an added mass at the centre, roughly)
    I_W = np.einsum("kij,jl,kml->kim", R, I_O, R) * scale[:, None, None]
    tau = np.einsum("kij,kj->ki", I_W, alpha) + np.cross(omega, np.einsum("kij,kj->ki", I_W, omega))
    push = np.array([_environment_push(sc, pi) for pi in p])
    push6 = np.concatenate([push, np.zeros((k, 3))], axis=1)
    static = np.concatenate([-mass[:, None] * G_W, np.zeros((k, 3))], axis=1) + push6
    dynamic = np.concatenate([mass[:, None] * a, tau], axis=1)
    return WrenchSamples(t, mass, p, v, a, R, static, dynamic, push6)


def object_inertia_O(sc: Scenario) -> Arr:
    """The object's inertia about its centre, object frame (kg m²): configured, else from shape and mass
    (the plant's formula)."""
    o = sc.object
    if o.inertia_kgm2 is not None:
        return np.diag(np.asarray(o.inertia_kgm2, dtype=float))
    if o.shape == "sphere":
        return np.eye(3) * 0.4 * o.mass_kg * o.size_m[0] ** 2
    a, b, c = (2.0 * s for s in o.size_m)
    m = o.mass_kg
    return np.diag([m * (b * b + c * c) / 12.0, m * (a * a + c * c) / 12.0, m * (a * a + b * b) / 12.0])


# ---------------------------------------------------------------------------------------------- private
def _object_half_extents(sc: Scenario) -> Arr:
    o = sc.object
    if o.shape == "sphere":
        return np.full(3, o.size_m[0])
    return np.asarray(o.size_m, dtype=float)


def _static_stiffness(sc: Scenario) -> Arr:
    """The behaviour law's force per metre of a held position error, at rest (N/m, per axis)."""
    b = sc.behavior
    if b.mode == "adaptive":
        k = np.asarray(b.damping_Ns_per_m, dtype=float) * b.adapt_lambda  # K_s Λ
    else:
        k = np.asarray(b.stiffness_N_per_m, dtype=float)
    alpha = 0.0 if b.mode == "transport" else b.alpha
    return k / (1.0 + alpha)


def _environment_push(sc: Scenario, p_d: Arr) -> Arr:
    """Force the contacts add where the reference runs into a block: the law's stiffness × penetration."""
    blocks = sc.environment.blocks
    if not blocks:
        return np.zeros(3)
    half_o = _object_half_extents(sc)
    e = np.zeros(3)
    for blk in blocks:
        d = p_d - np.asarray(blk.center_W_m, dtype=float)
        pen = np.asarray(blk.half_extents_m, dtype=float) + half_o - np.abs(d)
        if np.all(pen > 0.0):
            ax = int(np.argmin(pen))
            e[ax] += np.sign(d[ax]) * -pen[ax] if d[ax] != 0.0 else pen[ax]
    return _static_stiffness(sc) * e
