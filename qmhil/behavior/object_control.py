"""Object behaviour laws (paper III-A, CONTROL.md "Object layer"): the wrench the contacts must apply.

Object dynamics (world NED, g_W = [0, 0, +9.81] m/s²): m p̈ = m g_W + f_o + f_ext,
I ω̇ + ω × I ω = τ_o + τ_ext. Every law here returns F_o = [f_o; τ_o], the resultant the
end-effectors must apply ON the object, in the world frame; with gravity along +z the support force
is −m g_W (upward).

* :func:`impedance_wrench` — f_o = α f_ext − m g_W + m p̈^d + D(ṗ^d − ṗ) + K(p^d − p). The closed loop
  is m ë + D ė + K e = −(1 + α) f_ext with e = p^d − p: apparent mass and stiffness scale by
  1/(1 + α), and the static deflection under a constant f_ext is p − p^d = (1 + α) K⁻¹ f_ext.
* :func:`rotational_torque` — τ_o = −γ (ω − ω^d) − σ R_o (R_dᵀR_o − R_oᵀR_d)^∨, world frame (the vee is
  taken in the object frame and rotated by R_o). With ω^d = 0 this is the paper's law; we subtract the
  reference rate (zero for every set-point) so rotating references are not damped towards rest.
* :func:`adaptive_step` — Slotine–Li mass adaptation (ours): e = p^d − p, s = ė + Λe,
  p̈_r = p̈^d + Λė, Y = p̈_r − g_W, f_o = m̂ Y + K_s s + α f_ext, m̂̇ = Γ Yᵀs projected onto
  [m_min, m_max]. With V = ½ m sᵀs + ½ Γ⁻¹ m̃², m̃ = m − m̂: V̇ = −sᵀK_s s (for f_ext = 0).
* :class:`ObjectBehavior` — one ``step`` for the supervisor that picks "impedance", "transport"
  (impedance with α = 0, f_ext ignored) or "adaptive" (translation adaptive, rotation as impedance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qmhil.behavior.trajectory import ObjectReference
from qmhil.rotations import quat_to_rot, vee

__all__ = [
    "G_W_MPS2",
    "MODES",
    "ImpedanceParams",
    "AdaptiveParams",
    "AdaptiveState",
    "ObjectState",
    "ObjectStateLike",
    "BehaviorParams",
    "ObjectBehavior",
    "impedance_force",
    "impedance_wrench",
    "rotational_torque",
    "adaptive_step",
]

Vec = NDArray[np.float64]

G_W_MPS2 = np.array([0.0, 0.0, 9.81])  # gravity in the world frame (NED: down is +z)
G_W_MPS2.flags.writeable = False

MODES = ("impedance", "transport", "adaptive")


def _gravity() -> Vec:
    return np.array(G_W_MPS2)


@dataclass(frozen=True, eq=False)
class ImpedanceParams:
    """Impedance behaviour of the object (paper III-A)."""

    mass_kg: float  # object mass the law assumes (kg)
    inertia: Vec  # (3, 3) object inertia about its centre, object frame (kg m²); for plants/feed-forward
    K: Vec  # (3, 3) translational stiffness (N/m), symmetric positive definite
    D: Vec  # (3, 3) translational damping (N s/m), symmetric positive definite
    alpha: float = 0.0  # external-force scaling (apparent mass and stiffness ÷ (1 + α)); 0 = plain impedance
    gamma_rot: float = 0.0  # rotational damping γ (N m s/rad)
    sigma_rot: float = 0.0  # rotational spring σ (N m); torque −σ (R_dᵀR − RᵀR_d)^∨
    g_W: Vec = field(default_factory=_gravity)  # gravity, world frame (m/s²)

    def __post_init__(self) -> None:
        for name in ("inertia", "K", "D"):
            object.__setattr__(self, name, _mat3(getattr(self, name), name))
        object.__setattr__(self, "g_W", _vec3(self.g_W, "g_W"))
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0.0):
            raise ValueError(f"mass_kg must be > 0, got {self.mass_kg}")
        if self.alpha <= -1.0:
            raise ValueError(f"alpha must be > -1 (apparent mass m/(1 + α) > 0), got {self.alpha}")
        if self.gamma_rot < 0.0 or self.sigma_rot < 0.0:
            raise ValueError("gamma_rot and sigma_rot must be >= 0")


@dataclass(frozen=True, eq=False)
class AdaptiveParams:
    """Slotine–Li mass adaptation for the translational part (CONTROL.md)."""

    m_hat0: float  # initial mass estimate (kg)
    m_min: float  # projection bounds of the estimate (kg)
    m_max: float
    Lambda: Vec  # (3, 3) sliding-surface gain Λ (1/s), positive definite
    K_s: Vec  # (3, 3) feedback on s (N s/m), positive definite
    Gamma: float  # adaptation gain Γ (kg s²/m²): m̂̇ = Γ Yᵀs; 0 freezes the estimate
    alpha: float = 0.0  # external-force term α f_ext, as in the impedance law
    g_W: Vec = field(default_factory=_gravity)  # gravity, world frame (m/s²)

    def __post_init__(self) -> None:
        object.__setattr__(self, "Lambda", _mat3(self.Lambda, "Lambda"))
        object.__setattr__(self, "K_s", _mat3(self.K_s, "K_s"))
        object.__setattr__(self, "g_W", _vec3(self.g_W, "g_W"))
        if not (0.0 <= self.m_min <= self.m_hat0 <= self.m_max and math.isfinite(self.m_max)):
            raise ValueError("need 0 <= m_min <= m_hat0 <= m_max < inf")
        if not (math.isfinite(self.Gamma) and self.Gamma >= 0.0):
            raise ValueError(f"Gamma must be finite and >= 0, got {self.Gamma}")


@dataclass(frozen=True)
class AdaptiveState:
    """State of the adaptive law: the mass estimate."""

    m_hat: float  # kg


@dataclass(frozen=True, eq=False)
class ObjectState:
    """Measured object motion (world frame); any object with these attributes will do."""

    p_W: Vec  # m, (3,)
    v_W: Vec  # m/s, (3,)
    q_W_O: Vec  # (4,) object → world, (w, x, y, z)
    omega_W: Vec  # rad/s, (3,)


class ObjectStateLike(Protocol):
    @property
    def p_W(self) -> Vec: ...
    @property
    def v_W(self) -> Vec: ...
    @property
    def q_W_O(self) -> Vec: ...
    @property
    def omega_W(self) -> Vec: ...


def impedance_force(
    ref: ObjectReference, p_W: ArrayLike, v_W: ArrayLike, f_ext_W: ArrayLike | None, params: ImpedanceParams
) -> Vec:
    """f_o = α f_ext − m g_W + m p̈^d + D(ṗ^d − ṗ) + K(p^d − p), world frame (N)."""
    m = params.mass_kg
    f_ext = np.zeros(3) if f_ext_W is None else np.asarray(f_ext_W, dtype=float)
    e = ref.p_W - np.asarray(p_W, dtype=float)
    e_dot = ref.v_W - np.asarray(v_W, dtype=float)
    f: Vec = params.alpha * f_ext - m * params.g_W + m * ref.a_W + params.D @ e_dot + params.K @ e
    return f


def rotational_torque(
    ref: ObjectReference, q_W_O: ArrayLike, omega_W: ArrayLike, gamma_rot: float, sigma_rot: float
) -> Vec:
    """τ_o = −γ (ω − ω^d) − σ R_o (R_dᵀR_o − R_oᵀR_d)^∨, world frame (N m)."""
    R_o = quat_to_rot(np.asarray(q_W_O, dtype=float))
    R_d = quat_to_rot(ref.q_W_O)
    R_e = R_d.T @ R_o
    tau_O = -sigma_rot * vee(R_e - R_e.T)
    tau_W: Vec = -gamma_rot * (np.asarray(omega_W, dtype=float) - ref.omega_W) + R_o @ tau_O
    return tau_W


def impedance_wrench(
    ref: ObjectReference,
    p_W: ArrayLike,
    v_W: ArrayLike,
    q_W_O: ArrayLike,
    omega_W: ArrayLike,
    f_ext_W: ArrayLike | None,
    params: ImpedanceParams,
) -> tuple[Vec, Vec]:
    """(f_o_W, tau_o_W) of the impedance behaviour; see the module docstring."""
    f_o = impedance_force(ref, p_W, v_W, f_ext_W, params)
    tau_o = rotational_torque(ref, q_W_O, omega_W, params.gamma_rot, params.sigma_rot)
    return f_o, tau_o


def adaptive_step(
    state: AdaptiveState,
    ref: ObjectReference,
    p_W: ArrayLike,
    v_W: ArrayLike,
    f_ext_W: ArrayLike | None,
    params: AdaptiveParams,
    dt: float,
) -> tuple[AdaptiveState, Vec]:
    """One step of the adaptive law: returns the new m̂ and f_o_W computed with the current m̂.

    The estimate is integrated explicitly (m̂_{k+1} = clip(m̂_k + dt Γ Yᵀs, m_min, m_max)).
    """
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ValueError(f"dt must be finite and >= 0, got {dt}")
    e = ref.p_W - np.asarray(p_W, dtype=float)
    e_dot = ref.v_W - np.asarray(v_W, dtype=float)
    s = e_dot + params.Lambda @ e
    a_r = ref.a_W + params.Lambda @ e_dot
    Y = a_r - params.g_W
    f_ext = np.zeros(3) if f_ext_W is None else np.asarray(f_ext_W, dtype=float)
    f_o: Vec = state.m_hat * Y + params.K_s @ s + params.alpha * f_ext
    m_dot = params.Gamma * float(Y @ s)
    m_new = float(np.clip(state.m_hat + dt * m_dot, params.m_min, params.m_max))
    if not math.isfinite(m_new):
        m_new = state.m_hat
    return AdaptiveState(m_hat=m_new), f_o


@dataclass(frozen=True)
class BehaviorParams:
    """Which behaviour the supervisor runs and its gains. ``adaptive`` is required for mode "adaptive".

    In "adaptive" mode the rotational gains come from ``impedance`` (γ, σ), the translation from
    ``adaptive``; ``impedance.mass_kg`` is then unused.
    """

    mode: str
    impedance: ImpedanceParams
    adaptive: AdaptiveParams | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.mode == "adaptive" and self.adaptive is None:
            raise ValueError('mode "adaptive" needs adaptive parameters')


class ObjectBehavior:
    """The object layer's one entry point; holds only parameters, the state goes in and out."""

    def __init__(self, params: BehaviorParams) -> None:
        self.params = params
        if params.mode == "transport":
            imp = params.impedance
            self._impedance = ImpedanceParams(
                mass_kg=imp.mass_kg, inertia=imp.inertia, K=imp.K, D=imp.D, alpha=0.0,
                gamma_rot=imp.gamma_rot, sigma_rot=imp.sigma_rot, g_W=imp.g_W,
            )  # fmt: skip
        else:
            self._impedance = params.impedance

    def init_state(self) -> AdaptiveState:
        """m̂ = the adaptive law's initial estimate, or the impedance mass (constant) otherwise."""
        if self.params.mode == "adaptive":
            assert self.params.adaptive is not None
            return AdaptiveState(m_hat=self.params.adaptive.m_hat0)
        return AdaptiveState(m_hat=self.params.impedance.mass_kg)

    def step(
        self,
        state: AdaptiveState,
        ref: ObjectReference,
        object_state: ObjectStateLike,
        f_ext_W: ArrayLike | None,
        dt: float,
    ) -> tuple[AdaptiveState, Vec]:
        """Returns the new state and the object wrench [f_o_W; tau_o_W] (6,) the contacts must apply."""
        mode = self.params.mode
        imp = self._impedance
        tau_o = rotational_torque(ref, object_state.q_W_O, object_state.omega_W, imp.gamma_rot, imp.sigma_rot)
        if mode == "adaptive":
            assert self.params.adaptive is not None
            state, f_o = adaptive_step(
                state, ref, object_state.p_W, object_state.v_W, f_ext_W, self.params.adaptive, dt
            )
        else:
            f_ext = None if mode == "transport" else f_ext_W
            f_o = impedance_force(ref, object_state.p_W, object_state.v_W, f_ext, imp)
        return state, np.concatenate((f_o, tau_o))


# --------------------------------------------------------------------------------------------------
# private helpers


def _mat3(x: ArrayLike, name: str) -> Vec:
    a = np.asarray(x, dtype=float)
    if a.shape == (3,):
        a = np.diag(a)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3x3 matrix (or a 3-vector diagonal), got shape {a.shape}")
    a = a.copy()
    a.flags.writeable = False
    return a


def _vec3(x: ArrayLike, name: str) -> Vec:
    v = np.array(x, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite 3-vector")
    v.flags.writeable = False
    return v
