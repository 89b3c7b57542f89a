"""Compiled per-tick arithmetic of the QM force controller (one agent tick in two numba calls).

One tick is a few hundred floating-point operations on 3 × 8 data; done with numpy, the cost was the
calls, not the arithmetic. :func:`generalized_state` maps telemetry to Pinocchio's (q, v); after
Pinocchio's kinematics and dynamics (the caller's), :func:`tick` does the rest in one call: the
decomposition's block algebra (paper eq. (3)-(5): inertia split, B(r), Ḃṙ, C_E ṙ, manipulability),
the admittance (12), the manipulability-adaptive split (20), ζ(r), the QM force law (21), the
attitude + thrust conversion and the output check. The operations are those of the numpy version they
replace (products by the exact zeros and ones of the change of variables skipped), so results agree to
rounding. ``NUMBA_DISABLE_JIT=1`` runs the same code as plain Python. Compiled code is cached on disk
(``cache=True``): a process compiles once per machine, then loads.

Input vector ``x`` (see :func:`x_layout`): telemetry q_WB (4), ω_B, p_WB, v_WB, θ (m), θ̇ (m), then the
command f_e^d, p_o, v_o, a_o, n, p_ref, v_ref (3 each). State and output vectors: :data:`S_*` and
:data:`O_*` offsets below; ``prm`` holds the gains (:data:`P_*`) followed by the m joint torque limits.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numpy.typing import NDArray

from qmhil._nbmath import rot_to_quat_wxyz

Arr = NDArray[np.float64]

# controller state vector
S_P_E_D, S_INT_E_F, S_LPF, S_F_D_PREV, S_FDOT_D, S_PHI_DOT_PREV, S_PHI_DDOT = 0, 3, 6, 9, 12, 15, 18
S_THRUST, S_D_NOM = 21, 22
S_SIZE = 25
# outputs (after the new state, in the same vector)
O_Q_D, O_THRUST_NORM, O_SIGMA, O_OMEGA_C = 25, 29, 30, 31
O_E_F, O_P_E, O_TAU_L_D, O_FB, O_ZETA, O_TAU_JOINT = 32, 35, 38, 41, 44, 47
# parameters
(P_DT, P_A_F, P_A_PHI, P_K1, P_K2, P_BETA, P_GAMMA, P_EPS, P_KP, P_OM_MIN, P_OM_MAX, P_KS, P_KD, P_MAX_TILT,
 P_SIN_TILT, P_COS_TILT, P_TANGENT_HOLD, P_CFU, P_YAW_GAIN, P_YAW_MAX, P_SIGMA_MAX, P_THRUST_MAX,
 P_ROTOR_MAX, P_CURVE_A, P_GRAV_X, P_GRAV_Y, P_GRAV_Z) = range(27)
P_SIZE = 27


def x_layout(m: int) -> tuple[int, int]:
    """(offset of the command part, total size) of the input vector for an m-joint arm."""
    c = 13 + 2 * m
    return c, c + 21


def out_size(m: int) -> int:
    return O_TAU_JOINT + m


@njit(cache=True, error_model="numpy")
def generalized_state(x: Arr, m: int, q: Arr, v: Arr) -> None:
    """Pinocchio's q = [p; yaw, pitch, roll; θ] and v = q̇ from the telemetry part of ``x`` (ZYX Euler
    angles of the attitude quaternion, their rates from the body rates)."""
    w, qx, qy, qz = x[0], x[1], x[2], x[3]
    r00 = 1 - 2 * (qy * qy + qz * qz)
    r10 = 2 * (qx * qy + w * qz)
    r20 = 2 * (qx * qz - w * qy)
    r21 = 2 * (qy * qz + w * qx)
    r22 = 1 - 2 * (qx * qx + qy * qy)
    s = -1.0 if r20 < -1.0 else r20  # np.clip(r20, -1, 1), NaN kept
    s = 1.0 if s > 1.0 else s
    pitch = -math.asin(s)
    roll = math.atan2(r21, r22)
    yaw = math.atan2(r10, r00)
    p, qq, r = x[4], x[5], x[6]
    sr, cr = math.sin(roll), math.cos(roll)
    cp = math.cos(pitch)
    cp = cp if abs(cp) > 1e-6 else math.copysign(1e-6, cp)
    tp = math.sin(pitch) / cp
    for k in range(3):
        q[k] = x[7 + k]
        v[k] = x[10 + k]
    q[3], q[4], q[5] = yaw, pitch, roll
    v[3] = (qq * sr + r * cr) / cp
    v[4] = qq * cr - r * sr
    v[5] = p + (qq * sr + r * cr) * tp
    for k in range(m):
        q[6 + k] = x[13 + k]
        v[6 + k] = x[13 + m + k]


@njit(cache=True, error_model="numpy")
def _pymax(a: float, b: float) -> float:
    """Python's ``max(a, b)`` (a NaN first argument is kept)."""
    return b if b > a else a


@njit(cache=True, error_model="numpy")
def _pymin(a: float, b: float) -> float:
    return b if b < a else a


@njit(cache=True, error_model="numpy")
def _clip(a: float, lo: float, hi: float) -> float:
    """``np.clip`` of a float (NaN kept)."""
    if a < lo:
        a = lo
    if a > hi:
        a = hi
    return a


@njit(cache=True, error_model="numpy")
def _norm3(a0: float, a1: float, a2: float) -> float:
    return math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)


@njit(cache=True, error_model="numpy")
def _eliminate(A: Arr, b: Arr, det_only: bool) -> float:
    """Forward Gaussian elimination of ``A`` (and, unless ``det_only``, of the right-hand side ``b``) with
    partial pivoting, in place; the determinant of ``A``. With ``det_only`` an exact zero pivot stops it
    (determinant 0); otherwise it carries on, as a solve by division would."""
    n = A.shape[0]
    det = 1.0
    for k in range(n):
        piv = k
        amax = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > amax:
                amax = abs(A[i, k])
                piv = i
        if piv != k:
            for j in range(n):
                t = A[k, j]
                A[k, j] = A[piv, j]
                A[piv, j] = t
            if not det_only:
                t = b[k]
                b[k] = b[piv]
                b[piv] = t
            det = -det
        d = A[k, k]
        if det_only and d == 0.0:
            return 0.0
        det *= d
        for i in range(k + 1, n):
            lik = A[i, k] / d
            for j in range(k + 1, n):
                A[i, j] -= lik * A[k, j]
            if not det_only:
                b[i] -= lik * b[k]
    return det


@njit(cache=True, error_model="numpy")
def _det(A: Arr) -> float:
    """Determinant by LU with partial pivoting (``A`` is overwritten); 1 for an empty matrix."""
    return _eliminate(A, np.empty(0), True)


@njit(cache=True, error_model="numpy")
def _solve(A: Arr, b: Arr) -> Arr:
    """A⁻¹ b by Gaussian elimination with partial pivoting (``A`` and ``b`` are overwritten)."""
    n = A.shape[0]
    _eliminate(A, b, False)
    xs = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, n):
            acc -= A[i, j] * xs[j]
        xs[i] = acc / A[i, i]
    return xs


@njit(cache=True, error_model="numpy")
def arm_plane_normal(B_th: Arr) -> tuple[bool, float, float, float]:
    """Unit normal of the plane a 2-joint arm's columns of B(r) span: (ok, u); not ok for another number
    of joints or (near-)parallel columns."""
    if B_th.shape[1] != 2:
        return False, 0.0, 0.0, 0.0
    a0, a1, a2 = B_th[0, 0], B_th[1, 0], B_th[2, 0]
    b0, b1, b2 = B_th[0, 1], B_th[1, 1], B_th[2, 1]
    u0, u1, u2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    nu = _norm3(u0, u1, u2)
    if nu > 1e-9:
        return True, u0 / nu, u1 / nu, u2 / nu
    return False, 0.0, 0.0, 0.0


@njit(cache=True, error_model="numpy")
def unactuated_projector(B_th: Arr) -> Arr:
    """Projector onto the world directions the arm's joint columns of B(r) (3 × m) do not span: u uᵀ with
    the arm-plane normal for 2 joints, else I − Q_k Q_kᵀ with Q_k the columns of a Householder QR whose
    |R_kk| > 1e-9."""
    m = B_th.shape[1]
    P = np.eye(3)
    if m == 0:
        return P
    ok, u0, u1, u2 = arm_plane_normal(B_th)
    if ok:
        P[0, 0], P[0, 1], P[0, 2] = u0 * u0, u0 * u1, u0 * u2
        P[1, 0], P[1, 1], P[1, 2] = u1 * u0, u1 * u1, u1 * u2
        P[2, 0], P[2, 1], P[2, 2] = u2 * u0, u2 * u1, u2 * u2
        return P
    A = B_th.copy()
    kmax = min(3, m)
    V = np.zeros((3, kmax))
    tau = np.zeros(kmax)
    rdiag = np.zeros(kmax)
    for k in range(kmax):
        nx = 0.0
        for i in range(k, 3):
            nx += A[i, k] * A[i, k]
        nx = math.sqrt(nx)
        alpha = A[k, k]
        if nx == 0.0:
            rdiag[k] = 0.0
            continue
        beta = -math.copysign(nx, alpha)
        rdiag[k] = beta
        V[k, k] = 1.0
        for i in range(k + 1, 3):
            V[i, k] = A[i, k] / (alpha - beta)
        tau[k] = (beta - alpha) / beta
        for j in range(k, m):  # A ← (I − τ v vᵀ) A
            dot = 0.0
            for i in range(k, 3):
                dot += V[i, k] * A[i, j]
            for i in range(k, 3):
                A[i, j] -= tau[k] * V[i, k] * dot
    # Q = H_0 … H_{kmax-1} applied to the first kmax columns of I; keep the columns with |R_kk| > 1e-9
    for c in range(kmax):
        if not abs(rdiag[c]) > 1e-9:
            continue
        qc = np.zeros(3)
        qc[c] = 1.0
        for k in range(kmax - 1, -1, -1):
            dot = 0.0
            for i in range(k, 3):
                dot += V[i, k] * qc[i]
            for i in range(k, 3):
                qc[i] -= tau[k] * V[i, k] * dot
        for i in range(3):
            for j in range(3):
                P[i, j] -= qc[i] * qc[j]
    return P


@njit(cache=True, error_model="numpy")
def yaw_correction(B_th: Arr, e0: float, e1: float, e2: float, r0: float, r1: float, gain: float,
                   max_rad: float) -> float:
    """Yaw offset (rad) letting the end-effector yield along its arm's unactuated direction u by ``gain``
    times its error e_p: δψ = k (u·e_p) / (u·(e_z × r_BE)), clipped to ±``max_rad``; 0 without a 2-joint
    arm plane or for a lever under 5 cm (see QMForceController._yaw_correction)."""
    ok, u0, u1, u2 = arm_plane_normal(B_th)
    if not ok:
        return 0.0
    # e_z × r_BE = (−r_y, r_x, 0)
    lever = u0 * (0.0 * 0.0 - 1.0 * r1) + u1 * (1.0 * r0 - 0.0 * 0.0) + u2 * (0.0 * r1 - 0.0 * r0)
    if abs(lever) < 0.05:
        return 0.0
    dpsi = gain * (u0 * e0 + u1 * e1 + u2 * e2) / lever
    return _clip(dpsi, -max_rad, max_rad)


@njit(cache=True, error_model="numpy")
def tick(x: Arr, yaw_d: float, q: Arr, v: Arr, M: Arr, h: Arr, g: Arr, com: Arr, vcom: Arr, acom: Arr,
         Jcom: Arr, Je: Arr, ae: Arr, pe: Arr, Rwb: Arr, fe: Arr, s: Arr, prm: Arr, out: Arr) -> bool:
    """One controller tick into ``out`` (new state, then outputs); True if the outputs are finite.

    Pinocchio's terms at (q, v): M (upper triangle, CRBA), h = rnea(q, v, 0), g, the centre of mass and
    its velocity and drift acceleration, J_com, the end-effector's frame Jacobian Je (6 × nv, local world
    aligned), classical drift acceleration ae and position pe, and the base rotation Rwb. ``fe``: f̂ (3)
    then its rate (3)."""
    nv = q.shape[0]
    n = nv - 3
    m = n - 3
    c0 = 13 + 2 * m  # command part of x
    # ---- decomposition (3)-(5): T = [[I, J_com,r], [0, I]], paper order r = [roll, pitch, yaw, θ]
    perm = np.empty(n, dtype=np.int64)
    perm[0], perm[1], perm[2] = 2, 1, 0
    for k in range(3, n):
        perm[k] = k
    Ms = np.empty((nv, nv))
    for i in range(nv):
        for j in range(nv):
            Ms[i, j] = M[i, j] if i <= j else M[j, i]
    # W = (T⁻ᵀ M)[3:, :]
    W = np.empty((n, nv))
    for i in range(n):
        for k in range(nv):
            W[i, k] = -Jcom[0, 3 + i] * Ms[0, k] - Jcom[1, 3 + i] * Ms[1, k] - Jcom[2, 3 + i] * Ms[2, k] + Ms[3 + i, k]
    Mt = np.empty((n, n))  # (T⁻ᵀ M T⁻¹)[3:, 3:]
    for i in range(n):
        for j in range(n):
            Mt[i, j] = (-W[i, 0] * Jcom[0, 3 + j] - W[i, 1] * Jcom[1, 3 + j] - W[i, 2] * Jcom[2, 3 + j]
                        + W[i, 3 + j])
    rhs = np.empty(nv)  # M[:, :3] (−J̇_com v) + (h − g)
    for i in range(nv):
        rhs[i] = Ms[i, 0] * -acom[0] + Ms[i, 1] * -acom[1] + Ms[i, 2] * -acom[2] + (h[i] - g[i])
    ME = np.empty((n, n))
    CE = np.empty(n)
    B = np.empty((3, n))
    for a in range(n):
        pa = perm[a]
        for b in range(n):
            ME[a, b] = Mt[pa, perm[b]]
        CE[a] = -Jcom[0, 3 + pa] * rhs[0] - Jcom[1, 3 + pa] * rhs[1] - Jcom[2, 3 + pa] * rhs[2] + rhs[3 + pa]
        for i in range(3):
            B[i, a] = Je[i, 3 + pa] - Jcom[i, 3 + pa]
    rdot = np.empty(n)
    for a in range(n):
        rdot[a] = v[3 + perm[a]]
    Bdot = np.empty(3)
    p_e = np.empty(3)
    v_e = np.empty(3)
    d_int = np.empty(3)
    d_int_dot = np.empty(3)
    for i in range(3):
        Bdot[i] = ae[i] - acom[i]
        p_e[i] = pe[i]
        acc = 0.0
        for k in range(nv):
            acc += Je[i, k] * v[k]
        v_e[i] = acc
        d_int[i] = pe[i] - com[i]
        acc = 0.0
        for a in range(n):
            acc += B[i, a] * rdot[a]
        d_int_dot[i] = acc
    B_th = np.ascontiguousarray(B[:, 3:])
    G = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            G[i, j] = B_th[0, i] * B_th[0, j] + B_th[1, i] * B_th[1, j] + B_th[2, i] * B_th[2, j]
    sigma_raw = math.sqrt(_pymax(_det(G.copy()), 0.0))
    m_L = Ms[0, 0]
    gL = np.empty(3)
    gL[0], gL[1], gL[2] = -m_L * prm[P_GRAV_X], -m_L * prm[P_GRAV_Y], -m_L * prm[P_GRAV_Z]
    # ---- admittance (12) with the tangential impedance
    dt = prm[P_DT]
    k1, k2 = prm[P_K1], prm[P_K2]
    th = prm[P_TANGENT_HOLD]
    f_d = x[c0:c0 + 3]
    v_o = x[c0 + 6:c0 + 9]
    a_o = x[c0 + 9:c0 + 12]
    nn = x[c0 + 12:c0 + 15]
    p_ref = x[c0 + 15:c0 + 18]
    v_ref = x[c0 + 18:c0 + 21]
    f_hat = fe[0:3]
    fdot_hat = fe[3:6]
    Pn = np.empty((3, 3))
    Pt = np.zeros((3, 3))
    if th > 0.0:
        for i in range(3):
            for j in range(3):
                Pn[i, j] = nn[i] * nn[j]
                Pt[i, j] = (1.0 if i == j else 0.0) - Pn[i, j]
    else:
        for i in range(3):
            for j in range(3):
                Pn[i, j] = 1.0 if i == j else 0.0
    fdot_d = np.empty(3)
    e_f = np.empty(3)
    for i in range(3):
        fdot_d[i] = s[S_FDOT_D + i] + prm[P_A_F] * ((f_d[i] - s[S_F_D_PREV + i]) / dt - s[S_FDOT_D + i])
        e_f[i] = f_hat[i] - f_d[i]
    e_f_n = np.empty(3)
    for i in range(3):
        e_f_n[i] = Pn[i, 0] * e_f[0] + Pn[i, 1] * e_f[1] + Pn[i, 2] * e_f[2]
    int_e_f = np.empty(3)
    v_e_d = np.empty(3)
    acc_hat = np.empty(3)
    for i in range(3):
        int_e_f[i] = _clip(s[S_INT_E_F + i] + e_f_n[i] * dt, -20.0, 20.0)
    for i in range(3):
        v_e_d[i] = (k1 * e_f[i] + k2 * int_e_f[i]) + (Pn[i, 0] * v_o[0] + Pn[i, 1] * v_o[1] + Pn[i, 2] * v_o[2])
        acc_hat[i] = (k1 * (fdot_hat[i] - fdot_d[i]) + k2 * e_f_n[i]) + (
            Pn[i, 0] * a_o[0] + Pn[i, 1] * a_o[1] + Pn[i, 2] * a_o[2])
    if th > 0.0:
        w3 = np.empty(3)
        for i in range(3):
            w3[i] = th * (p_ref[i] - s[S_P_E_D + i]) + v_ref[i]
        for i in range(3):
            v_e_d[i] = v_e_d[i] + (Pt[i, 0] * w3[0] + Pt[i, 1] * w3[1] + Pt[i, 2] * w3[2])
            acc_hat[i] = acc_hat[i] + (Pt[i, 0] * a_o[0] + Pt[i, 1] * a_o[1] + Pt[i, 2] * a_o[2])
    p_e_d = np.empty(3)
    e_p = np.empty(3)
    e_p_dot = np.empty(3)
    for i in range(3):
        p_e_d[i] = s[S_P_E_D + i] + v_e_d[i] * dt
        e_p[i] = p_e[i] - p_e_d[i]
        e_p_dot[i] = v_e[i] - v_e_d[i]
    e_p_raw = e_p.copy()
    d_nom = s[S_D_NOM:S_D_NOM + 3]
    Pu = unactuated_projector(B_th)
    if prm[P_CFU] != 0.0:
        dd = np.empty(3)
        for i in range(3):
            dd[i] = d_int[i] - d_nom[i]
        for i in range(3):
            e_p[i] = e_p[i] - (Pu[i, 0] * dd[0] + Pu[i, 1] * dd[1] + Pu[i, 2] * dd[2])
            e_p_dot[i] = e_p_dot[i] - (Pu[i, 0] * d_int_dot[0] + Pu[i, 1] * d_int_dot[1] + Pu[i, 2] * d_int_dot[2])
    # ---- manipulability-adaptive split (20), ζ(r), the centroid force τ_L^d
    sigma_max = prm[P_SIGMA_MAX]
    sigma = _pymin(_pymax(sigma_raw, 0.0), sigma_max)
    omega_c = prm[P_OM_MIN] + (prm[P_OM_MAX] - prm[P_OM_MIN]) * (1.0 - sigma / sigma_max)
    c_lpf = 1.0 - math.exp(-omega_c * dt)
    lpf = np.empty(3)
    zeta = np.empty(3)
    fb = np.empty(3)
    tau_L_d = np.empty(3)
    for i in range(3):
        lpf[i] = s[S_LPF + i] + c_lpf * (acc_hat[i] - s[S_LPF + i])
    # the arm cannot take the fast part along its unactuated directions: there the quadrotor takes it all
    lpf_u = np.empty(3)
    for i in range(3):
        lpf_u[i] = lpf[i] + (Pu[i, 0] * (acc_hat[0] - lpf[0]) + Pu[i, 1] * (acc_hat[1] - lpf[1])
                             + Pu[i, 2] * (acc_hat[2] - lpf[2]))
    z3 = np.empty(3)
    for i in range(3):
        z3[i] = prm[P_KS] * (d_nom[i] - d_int[i]) - prm[P_KD] * d_int_dot[i]
    # ζ is the internal motion's share (m_L B r̈ → ζ): along the arm's unactuated directions no joint can take
    # it, and the centroid's −ζ would only drag the base after the end-effector's swing
    for i in range(3):
        zeta[i] = z3[i] - (Pu[i, 0] * z3[0] + Pu[i, 1] * z3[1] + Pu[i, 2] * z3[2])
        fb[i] = -prm[P_BETA] * e_p_dot[i] - prm[P_KP] * e_p[i]
        tau_L_d[i] = gL[i] + m_L * (lpf_u[i] + fb[i] - zeta[i]) - f_hat[i]
    # ---- attitude + thrust from τ_L^d
    yaw_cmd = yaw_d
    if prm[P_YAW_GAIN] > 0.0:
        yaw_cmd += yaw_correction(B_th, e_p_raw[0], e_p_raw[1], e_p_raw[2], p_e[0] - x[7], p_e[1] - x[8],
                                  prm[P_YAW_GAIN], prm[P_YAW_MAX])
    nt = _norm3(tau_L_d[0], tau_L_d[1], tau_L_d[2])
    if nt > 1e-6:
        b30, b31, b32 = -tau_L_d[0] / nt, -tau_L_d[1] / nt, -tau_L_d[2] / nt
    else:
        b30, b31, b32 = 0.0, 0.0, 1.0
    if b32 < 1e-3:  # never point the thrust downward
        b30, b31, b32 = 0.0, 0.0, 1.0
    tilt = math.acos(_pymin(1.0, b32))
    if tilt > prm[P_MAX_TILT]:
        nh = _norm3(b30, b31, 0.0)
        h0, h1 = b30 / nh, b31 / nh
        b30, b31, b32 = prm[P_SIN_TILT] * h0, prm[P_SIN_TILT] * h1, prm[P_COS_TILT]
    c1, s1 = math.cos(yaw_cmd), math.sin(yaw_cmd)
    # b2 = b3 × b1c with b1c = (cos, sin, 0), normalised; b1 = b2 × b3
    b20, b21, b22 = b31 * 0.0 - b32 * s1, b32 * c1 - b30 * 0.0, b30 * s1 - b31 * c1
    n2 = _norm3(b20, b21, b22)
    b20, b21, b22 = b20 / n2, b21 / n2, b22 / n2
    b10, b11, b12 = b21 * b32 - b22 * b31, b22 * b30 - b20 * b32, b20 * b31 - b21 * b30
    # R_d = [b1 b2 b3] → quaternion (Shepperd), w ≥ 0
    m00, m01, m02 = b10, b20, b30
    m10, m11, m12 = b11, b21, b31
    m20, m21, m22 = b12, b22, b32
    qw, qx, qy, qz = rot_to_quat_wxyz(m00, m01, m02, m10, m11, m12, m20, m21, m22)
    thrust = _pymax(-(tau_L_d[0] * Rwb[0, 2] + tau_L_d[1] * Rwb[1, 2] + tau_L_d[2] * Rwb[2, 2]), 0.0)
    thrust = _pymin(thrust, prm[P_THRUST_MAX])
    xc = _clip(thrust / 4.0 / prm[P_ROTOR_MAX], 0.0, 1.0)
    ca = prm[P_CURVE_A]
    if ca < 1e-9:
        thrust_norm = xc
    else:
        cb = 1.0 - ca
        thrust_norm = (-cb + math.sqrt(cb * cb + 4.0 * ca * xc)) / (2.0 * ca)
    # ---- arm (21): B r̈ = a_E given the thrust actually applied and the measured base motion
    thrust_prev = s[S_THRUST]
    a_e = np.empty(3)
    tau_L = np.empty(3)
    a_E = np.empty(3)
    phi_ddot = np.empty(3)
    for i in range(3):
        a_e[i] = acc_hat[i] + fb[i] + prm[P_GAMMA] * (e_f[i] + prm[P_EPS] * int_e_f[i])
        tau_L[i] = -thrust_prev * Rwb[i, 2]
        a_E[i] = a_e[i] - (tau_L[i] + f_hat[i] - gL[i]) / m_L - Bdot[i]
        phi_ddot[i] = s[S_PHI_DDOT + i] + prm[P_A_PHI] * ((rdot[i] - s[S_PHI_DOT_PREV + i]) / dt
                                                         - s[S_PHI_DDOT + i])
    rhs3 = np.empty(3)
    for i in range(3):
        rhs3[i] = a_E[i] - (B[i, 0] * phi_ddot[0] + B[i, 1] * phi_ddot[1] + B[i, 2] * phi_ddot[2])
    A = np.empty((m, m))
    bb = np.empty(m)
    for i in range(m):
        for j in range(m):
            A[i, j] = G[i, j] + (1e-4 if i == j else 0.0)
        bb[i] = B_th[0, i] * rhs3[0] + B_th[1, i] * rhs3[1] + B_th[2, i] * rhs3[2]
    theta_ddot = _solve(A, bb)
    r_ddot = np.empty(n)
    for i in range(3):
        r_ddot[i] = phi_ddot[i]
    for i in range(m):
        r_ddot[3 + i] = theta_ddot[i]
    valid = True
    for k in range(m):
        a = 3 + k
        acc = 0.0
        for b in range(n):
            acc += ME[a, b] * r_ddot[b]
        f_E = B[0, a] * f_hat[0] + B[1, a] * f_hat[1] + B[2, a] * f_hat[2]
        tau_E = acc + CE[a] - f_E
        # J_com,r's arm columns (the same in both orders)
        tj = tau_E + (Jcom[0, 6 + k] * tau_L[0] + Jcom[1, 6 + k] * tau_L[1] + Jcom[2, 6 + k] * tau_L[2])
        lim = prm[P_SIZE + k]
        tj = _clip(tj, -lim, lim)
        out[O_TAU_JOINT + k] = tj
        valid = valid and math.isfinite(tj)
    # ---- new state and outputs
    for i in range(3):
        out[S_P_E_D + i] = p_e_d[i]
        out[S_INT_E_F + i] = int_e_f[i]
        out[S_LPF + i] = lpf[i]
        out[S_F_D_PREV + i] = f_d[i]
        out[S_FDOT_D + i] = fdot_d[i]
        out[S_PHI_DOT_PREV + i] = rdot[i]
        out[S_PHI_DDOT + i] = phi_ddot[i]
        out[S_D_NOM + i] = d_nom[i]
        out[O_E_F + i] = e_f[i]
        out[O_P_E + i] = p_e[i]
        out[O_TAU_L_D + i] = tau_L_d[i]
        out[O_FB + i] = fb[i]
        out[O_ZETA + i] = zeta[i]
    out[S_THRUST] = thrust
    out[O_Q_D], out[O_Q_D + 1], out[O_Q_D + 2], out[O_Q_D + 3] = qw, qx, qy, qz
    out[O_THRUST_NORM] = thrust_norm
    out[O_SIGMA] = sigma
    out[O_OMEGA_C] = omega_c
    valid = (valid and math.isfinite(qw) and math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qz)
             and math.isfinite(thrust_norm))
    return valid


_F1 = types.float64[::1]
_F2 = types.float64[:, ::1]
_SIGNATURES = (
    (generalized_state, (_F1, types.int64, _F1, _F1)),
    (tick, (_F1, types.float64, _F1, _F1, _F2, _F1, _F1, _F1, _F1, _F1, _F2, _F2, _F1, _F1, _F2, _F1, _F1, _F1,
            _F1)),
)


def load_kernels() -> None:
    """Load the tick's machine code from numba's on-disk cache, compiling it if the cache has none (tens of
    seconds, once per machine); later calls return at once. The controller calls this when it is built,
    so that the first tick of a control loop does not pay for it. The arrays the controller passes are
    C-contiguous float64, the signatures compiled here."""
    for fn, sig in _SIGNATURES:
        compile_signature = getattr(fn, "compile", None)  # absent with NUMBA_DISABLE_JIT=1
        if compile_signature is not None and not fn.signatures:
            compile_signature(sig)
