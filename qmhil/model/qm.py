"""The quadrotor-manipulator rigid-body model (Pinocchio) and its decomposition, paper eq. (3)-(5).

Pinocchio's coordinates: q = [p_WB (3); yaw, pitch, roll (SphericalZYX); θ (m)], v = q̇.
The paper orders the internal coordinates r = [roll; pitch; yaw; θ]; :func:`decompose` returns every
internal quantity in the paper's order (``r`` below), mapping explicitly.

Nothing here is hand-derived: masses, CoM, Jacobians, inertia and Coriolis terms all come from Pinocchio;
the decomposition is the change of variables (p, r) → (p_L, r) with T = [[I, J_com,r], [0, I]].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from qmhil.config import VehicleConfig

__all__ = [
    "QMModel",
    "Decomposition",
    "build_qm_model",
    "decompose",
    "ModelTerms",
    "model_terms",
    "coriolis_matrix_E",
    "ee_position",
    "inertia_decomposed",
]

Arr = NDArray[np.float64]

BASE_JOINT = 2  # joint index of the base body (after universe=0, translation=1)
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class QMModel:
    """Parameters only: the Pinocchio model, its data buffer and index bookkeeping (Pinocchio's model/data)."""

    model: pin.Model
    data: pin.Data
    ee_frame: int
    ee_joint: int
    ee_offset_m: float  # tip position along the last link's x axis
    n_arm: int
    perm: Arr  # r_paper = perm @ v[3:]
    mass_kg: float
    thrust_max_N: float

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def nv(self) -> int:
        return int(self.model.nv)


@dataclass(frozen=True)
class Decomposition:
    """Eq. (3)-(5) at one state. Internal vectors in the paper's order r = [roll, pitch, yaw, θ]."""

    m_L: float
    p_L_W: Arr
    v_L_W: Arr
    p_e_W: Arr
    v_e_W: Arr
    r: Arr
    rdot: Arr
    B: Arr  # 3 × (3 + m): ṗ_e = ṗ_L + B ṙ
    Bdot_rdot: Arr  # Ḃ ṙ
    J_com_r: Arr  # 3 × (3 + m)
    M_E: Arr
    C_E_rdot: Arr
    g_L: Arr  # potential gradient of the centroid: −m_L g_W
    sigma: float  # arm manipulability √det(B_θᵀ B_θ)
    R_WB: Arr


def build_qm_model(v: VehicleConfig, inertia_scale: float = 1.0, *, base: Literal["zyx", "quaternion"] = "zyx"
                   ) -> QMModel:
    """Pinocchio model of one QM: translation + SphericalZYX base, revolute (body-y) arm joints.

    ``inertia_scale`` multiplies every rotational inertia (not the masses): the paper's controller
    model carries +20 % inertia error.

    ``base="quaternion"``: the base rotation is a quaternion Spherical joint instead (q = [p_WB; x, y, z, w; θ],
    v = [ṗ_WB; ω_B; θ̇]), singularity-free at any attitude: the plant's model. The decomposition below and
    ``perm`` assume the ZYX base.
    """
    model = pin.Model()
    model.gravity.linear = np.array([0.0, 0.0, 9.81])  # NED
    jt = model.addJoint(0, pin.JointModelTranslation(), pin.SE3.Identity(), "base_translation")
    rot = pin.JointModelSphericalZYX() if base == "zyx" else pin.JointModelSpherical()
    jb = model.addJoint(jt, rot, pin.SE3.Identity(), "base_rotation")
    model.appendBodyToJoint(
        jb, pin.Inertia(v.base_mass_kg, np.zeros(3), np.diag(np.asarray(v.base_inertia_kgm2) * inertia_scale)),
        pin.SE3.Identity(),
    )
    parent = jb
    placement = pin.SE3(np.eye(3), np.asarray(v.arm_mount_B_m, dtype=float))
    for k, link in enumerate(v.links):
        j = model.addJoint(parent, pin.JointModelRY(), placement, f"arm{k + 1}")
        m, ln, rad = link.mass_kg, link.length_m, link.radius_m
        ixx = 0.5 * m * rad**2
        iyy = m * (3 * rad**2 + ln**2) / 12.0
        inertia = pin.Inertia(m, np.array([ln / 2, 0.0, 0.0]), np.diag([ixx, iyy, iyy]) * inertia_scale)
        model.appendBodyToJoint(j, inertia, pin.SE3.Identity())
        model.lowerPositionLimit[model.joints[j].idx_q] = link.lower_rad
        model.upperPositionLimit[model.joints[j].idx_q] = link.upper_rad
        parent = j
        placement = pin.SE3(np.eye(3), np.array([ln, 0.0, 0.0]))
    ee_offset = v.links[-1].length_m
    ee_frame = model.addFrame(pin.Frame("ee", parent, 0, placement, pin.FrameType.OP_FRAME))
    n_arm = len(v.links)
    perm = np.zeros((3 + n_arm, 3 + n_arm))
    perm[0, 2] = perm[1, 1] = perm[2, 0] = 1.0  # [roll, pitch, yaw] ← [yaw, pitch, roll]
    perm[3:, 3:] = np.eye(n_arm)
    mass = v.base_mass_kg + sum(link.mass_kg for link in v.links)
    return QMModel(
        model=model,
        data=model.createData(),
        ee_frame=int(ee_frame),
        ee_joint=int(parent),
        ee_offset_m=float(ee_offset),
        n_arm=n_arm,
        perm=perm,
        mass_kg=float(mass),
        thrust_max_N=4.0 * v.rotors.max_thrust_per_rotor_N,
    )


def ee_position(qm: QMModel, q: Arr) -> Arr:
    pin.framesForwardKinematics(qm.model, qm.data, q)
    return np.array(qm.data.oMf[qm.ee_frame].translation)


class ModelTerms(NamedTuple):
    """What Pinocchio gives at (q, v) for the decomposition (and the agent's compiled tick)."""

    M_upper: Arr  # CRBA: the upper triangle of M(q) filled
    h: Arr  # Coriolis + gravity, rnea(q, v, 0)
    g: Arr  # generalized gravity
    com: Arr  # p_L
    vcom: Arr  # ṗ_L
    acom: Arr  # J̇_com v (the centroid's acceleration at zero joint acceleration)
    J_com: Arr
    J_e: Arr  # 6 × nv end-effector frame Jacobian, LOCAL_WORLD_ALIGNED
    a_e: Arr  # end-effector classical acceleration at zero joint acceleration (linear part)
    p_e: Arr
    R_ee: Arr
    R_WB: Arr  # base rotation, C-contiguous


def model_terms(qm: QMModel, q: Arr, v: Arr, zero: Arr | None = None) -> ModelTerms:
    """Pinocchio's kinematics and dynamics at (q, v), into ``qm.data`` and returned (copies where Pinocchio
    would overwrite them). ``zero``: a zero vector of length nv (allocated if not given)."""
    model, data = qm.model, qm.data
    if zero is None:
        zero = np.zeros(model.nv)
    pin.forwardKinematics(model, data, q, v, zero)
    pin.updateFramePlacements(model, data)
    pin.computeJointJacobians(model, data, q)
    M = pin.crba(model, data, q)
    h = pin.rnea(model, data, q, v, zero)
    g = pin.computeGeneralizedGravity(model, data, q)
    pin.centerOfMass(model, data, q, v, zero)
    com, vcom, acom = np.array(data.com[0]), np.array(data.vcom[0]), np.array(data.acom[0])
    J_com = pin.jacobianCenterOfMass(model, data, q, False)
    J_e = pin.getFrameJacobian(model, data, qm.ee_frame, _LWA)
    a_e = np.array(pin.getFrameClassicalAcceleration(model, data, qm.ee_frame, _LWA).linear)
    oMf = data.oMf[qm.ee_frame]
    return ModelTerms(M, h, g, com, vcom, acom, J_com, J_e, a_e, np.array(oMf.translation), np.array(oMf.rotation),
                      np.array(data.oMi[BASE_JOINT].rotation, order="C"))


def decompose(qm: QMModel, q: Arr, v: Arr) -> Decomposition:
    """Centroid / internal decomposition (3)-(5) of the model at (q, v)."""
    model = qm.model
    nv = model.nv
    t = model_terms(qm, q, v)
    M = _symmetric_from_upper(t.M_upper)
    h, g = t.h, t.g
    p_L, v_L, Jdot_com_v = t.com, t.vcom, t.acom
    J_com = t.J_com
    J_e = t.J_e[:3]
    p_e = t.p_e
    v_e = J_e @ v
    J_com_r_pin = J_com[:, 3:]
    T_inv = _eye(nv)
    T_inv[:3, 3:] = -J_com_r_pin
    M_t = T_inv.T @ M @ T_inv
    rhs = M[:, :3] @ (-Jdot_com_v) + (h - g)
    h_t = T_inv.T @ rhs
    P = qm.perm
    M_E = P @ M_t[3:, 3:] @ P.T
    C_E_rdot = P @ h_t[3:]
    B = P @ (J_e[:, 3:] - J_com_r_pin).T
    B = B.T
    Bdot_rdot = t.a_e - Jdot_com_v
    B_theta = B[:, 3:]
    sigma = float(np.sqrt(max(np.linalg.det(B_theta.T @ B_theta), 0.0)))
    m_L = float(M[0, 0])
    return Decomposition(
        m_L=m_L,
        p_L_W=p_L,
        v_L_W=v_L,
        p_e_W=p_e,
        v_e_W=v_e,
        r=P @ q[3:],
        rdot=P @ v[3:],
        B=B,
        Bdot_rdot=Bdot_rdot,
        J_com_r=(P @ J_com_r_pin.T).T,
        M_E=M_E,
        C_E_rdot=C_E_rdot,
        g_L=-m_L * np.asarray(model.gravity.linear),
        sigma=sigma,
        R_WB=t.R_WB,
    )


def inertia_decomposed(qm: QMModel, q: Arr) -> Arr:
    """M̃ = T⁻ᵀ M T⁻¹: the inertia in (p_L, r_pin) coordinates; block-diagonal (m_L I, M_E)."""
    model, data = qm.model, qm.data
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    T_inv = np.eye(model.nv)
    T_inv[:3, 3:] = -pin.jacobianCenterOfMass(model, data, q, False)[:, 3:]
    return T_inv.T @ M @ T_inv


def coriolis_matrix_E(qm: QMModel, q: Arr, v: Arr, eps: float = 1e-6) -> tuple[Arr, Arr]:
    """(M_E, C_E) in the paper's order, C_E from the Christoffel symbols of Pinocchio's M_E(r).

    For tests and analysis (finite differences of Pinocchio's CRBA; not used in the loops).
    """
    P = qm.perm
    n = qm.nv - 3
    M_E = P @ inertia_decomposed(qm, q)[3:, 3:] @ P.T
    dM = np.zeros((n, n, n))  # dM[k] = ∂M_E/∂r_k (paper order)
    for k in range(n):
        dq = np.zeros(qm.nv)
        dq[3:] = P.T[:, k] * eps
        Mp = P @ inertia_decomposed(qm, q + dq)[3:, 3:] @ P.T
        Mm = P @ inertia_decomposed(qm, q - dq)[3:, 3:] @ P.T
        dM[k] = (Mp - Mm) / (2 * eps)
    rdot = P @ v[3:]
    C = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            C[i, j] = 0.5 * sum((dM[k][i, j] + dM[j][i, k] - dM[i][j, k]) * rdot[k] for k in range(n))
    return M_E, C


_EYES: dict[int, Arr] = {}
_LOWER: dict[int, tuple[NDArray[np.intp], NDArray[np.intp]]] = {}


def _eye(n: int) -> Arr:
    """A fresh n × n identity (a copy of a cached one: np.eye is slow for a per-tick call)."""
    e = _EYES.get(n)
    if e is None:
        e = _EYES[n] = np.eye(n)
    return e.copy()


def _symmetric_from_upper(M: Arr) -> Arr:
    """``np.triu(M) + np.triu(M, 1).T`` (CRBA fills the upper triangle), without the two triu copies.

    Every element is the same sum with an exact zero as there (``x + 0.0``, so even a ``-0.0`` comes out
    as ``np.triu`` would give it)."""
    n = M.shape[0]
    il = _LOWER.get(n)
    if il is None:
        il = _LOWER[n] = np.tril_indices(n, -1)
    S = np.array(M)
    S[il] = S.T[il]
    S += 0.0
    return S
