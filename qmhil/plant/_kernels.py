"""Compiled arithmetic of :class:`qmhil.plant.physics.Plant`: the per-step glue around Pinocchio, in numba.

One plant step is a few hundred floating-point operations on 3- and 4-vectors (grasp contacts with
stick/slip, the object's semi-implicit Euler, the environment's penalty contacts, the motor lag and rotor
wrench, the joint-torque model, the RK4 combinations), so numpy's per-call overhead costs far more than
the arithmetic. The plant therefore calls Pinocchio (forward kinematics, ABA) on one model of the whole
team and does everything between those calls in the kernels below, on plain float64 arrays:

* the plant state is packed in one flat block (:class:`Layout` gives the offsets), read by the kernels and
  written as a fresh block each step; the returned state's arrays are views of that block;
* Pinocchio's ``data.oMi``, ``data.oMf``, ``data.v`` and the external forces are read (written) through
  numpy views of their storage (``(n, 12)`` rows: column-major rotation then translation; ``(n, 6)`` rows:
  linear then angular), see :func:`qmhil.plant.physics` for how they are made and checked.

The operations and their order are those of the plain numpy/Python code they replace, element by element
(a 3×3 product is the row-wise sum ``r0 x0 + r1 x1 + r2 x2``), so results agree with it to rounding.
``cache=True``: compiled once per machine, then loaded. ``NUMBA_DISABLE_JIT=1`` runs them as Python.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from qmhil._nbmath import rot_to_quat_wxyz

__all__ = [
    "G_DT",
    "G_K_O",
    "G_D_O",
    "G_MU",
    "G_RAD",
    "G_GROUND",
    "G_GROUND_Z",
    "G_GROUND_K",
    "G_GROUND_D",
    "G_GROUND_MU",
    "G_SIZE",
    "VF_SIZE",
    "VI_SIZE",
    "environment",
    "grasp_contact",
    "rk4_stage",
    "sense",
    "step_inputs",
]

Arr = NDArray[np.float64]

JOINT_LIMIT_STIFFNESS = 200.0  # N·m/rad beyond a joint limit
JOINT_LIMIT_DAMPING = 5.0
ENV_SLIP_VEL = 0.005  # m/s, regularisation of environment Coulomb friction

# glob: scalar parameters
G_DT, G_K_O, G_D_O, G_MU, G_RAD, G_GROUND, G_GROUND_Z, G_GROUND_K, G_GROUND_D, G_GROUND_MU = range(10)
G_SIZE = 10
# vf: per-vehicle float parameters (row of an (N, VF_SIZE + 4 L) array; links (limit, viscous, lower, upper))
VF_NORMAL, VF_PLACE, VF_ALPHA, VF_TMAX, VF_CURVE, VF_W = 0, 3, 6, 7, 8, 9
VF_SIZE = 25
# vi: per-vehicle integers
VI_OFF, VI_NARM, VI_JBASE, VI_JEE, VI_FEE, VI_QAT = 0, 1, 2, 3, 4, 5  # VI_QAT: noise offset of attitude or −1
VI_ZGYRO, VI_ZACC, VI_ZPOS, VI_ZVEL, VI_ZTH, VI_ZTHD, VI_ZFT = 6, 7, 8, 9, 10, 11, 12
VI_SIZE = 13
# layout of the state block (see Layout in physics.py): offsets passed as an int array
L_Q, L_V, L_A, L_THR, L_ANC, L_FE, L_OBJ, L_FENV = range(8)
L_FN, L_FT, L_MARGIN, L_ENG, L_SLIP, L_ENV, L_NSLIP, L_NLOSS = range(8, 16)
L_SIZE = 16


# ----------------------------------------------------------------------------------------- small algebra
@njit(cache=True, error_model="numpy")
def _mv(R: Arr, x0: float, x1: float, x2: float, i: int) -> float:
    """Row i of R @ x."""
    return R[i, 0] * x0 + R[i, 1] * x1 + R[i, 2] * x2


@njit(cache=True, error_model="numpy")
def _mtv(R: Arr, x0: float, x1: float, x2: float, i: int) -> float:
    """Row i of Rᵀ @ x."""
    return R[0, i] * x0 + R[1, i] * x1 + R[2, i] * x2


@njit(cache=True, error_model="numpy")
def _se3_mtv(blk: Arr, j: int, x0: float, x1: float, x2: float, i: int) -> float:
    """Row i of Rᵀ @ x for the rotation stored column-major in row j of an (n, 12) SE3 block."""
    b = 3 * i
    return blk[j, b] * x0 + blk[j, b + 1] * x1 + blk[j, b + 2] * x2


@njit(cache=True, error_model="numpy")
def _se3_mv(blk: Arr, j: int, x0: float, x1: float, x2: float, i: int) -> float:
    """Row i of R @ x for the rotation stored column-major in row j of an (n, 12) SE3 block."""
    return blk[j, i] * x0 + blk[j, 3 + i] * x1 + blk[j, 6 + i] * x2


@njit(cache=True, error_model="numpy")
def _quat_to_rot(q: Arr, R: Arr) -> None:
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True, error_model="numpy")
def _norm3(a: float, b: float, c: float) -> float:
    return math.sqrt(a * a + b * b + c * c)


# ----------------------------------------------------------------------------------------- grasp contact
@njit(cache=True, error_model="numpy")
def grasp_contact(engaged: bool, anchor_O: Arr, n_O: Arr, p_e: Arr, v_e: Arr, p_o: Arr, v_o: Arr, R_o: Arr,
                  omega_W: Arr, k_o: float, d_o: float, mu: float, anchor_out: Arr, f_e_out: Arr,
                  scal_out: Arr) -> tuple[bool, bool]:
    """Unilateral stiffness contact with Coulomb stick/slip at one grasp.

    Writes the new anchor (object frame), the force on the end-effector and (f_n, f_t, margin); returns
    (engaged, slipping)."""
    nW0 = _mv(R_o, n_O[0], n_O[1], n_O[2], 0)
    nW1 = _mv(R_o, n_O[0], n_O[1], n_O[2], 1)
    nW2 = _mv(R_o, n_O[0], n_O[1], n_O[2], 2)
    a0, a1, a2 = anchor_O[0], anchor_O[1], anchor_O[2]
    r0 = _mv(R_o, a0, a1, a2, 0)
    r1 = _mv(R_o, a0, a1, a2, 1)
    r2 = _mv(R_o, a0, a1, a2, 2)
    pa0, pa1, pa2 = p_o[0] + r0, p_o[1] + r1, p_o[2] + r2
    w0, w1, w2 = omega_W[0], omega_W[1], omega_W[2]
    va0 = v_o[0] + (w1 * r2 - w2 * r1)
    va1 = v_o[1] + (w2 * r0 - w0 * r2)
    va2 = v_o[2] + (w0 * r1 - w1 * r0)
    d0, d1, d2 = p_e[0] - pa0, p_e[1] - pa1, p_e[2] - pa2
    depth = d0 * nW0 + d1 * nW1 + d2 * nW2
    anchor_out[0], anchor_out[1], anchor_out[2] = a0, a1, a2
    f_e_out[0] = f_e_out[1] = f_e_out[2] = 0.0
    scal_out[0] = scal_out[1] = scal_out[2] = 0.0
    if depth <= 0.0:
        return False, False
    if not engaged:  # (re)touch: the anchor is where the end-effector meets the surface
        t0, t1, t2 = d0 - depth * nW0, d1 - depth * nW1, d2 - depth * nW2
        s0, s1, s2 = r0 + t0, r1 + t1, r2 + t2
        a0 = _mtv(R_o, s0, s1, s2, 0)
        a1 = _mtv(R_o, s0, s1, s2, 1)
        a2 = _mtv(R_o, s0, s1, s2, 2)
        d0, d1, d2 = depth * nW0, depth * nW1, depth * nW2
    dd0, dd1, dd2 = v_e[0] - va0, v_e[1] - va1, v_e[2] - va2
    f0 = k_o * d0 + d_o * dd0  # force on the object
    f1 = k_o * d1 + d_o * dd1
    f2 = k_o * d2 + d_o * dd2
    f_n = f0 * nW0 + f1 * nW1 + f2 * nW2
    if f_n <= 0.0:
        anchor_out[0], anchor_out[1], anchor_out[2] = a0, a1, a2
        return True, False
    ft0, ft1, ft2 = f0 - f_n * nW0, f1 - f_n * nW1, f2 - f_n * nW2
    f_t = _norm3(ft0, ft1, ft2)
    limit = mu * f_n
    slipping = False
    if f_t > limit:
        slipping = True
        # slide the anchor so the spring's tangential force sits on the cone boundary
        dn = d0 * nW0 + d1 * nW1 + d2 * nW2
        t0, t1, t2 = d0 - dn * nW0, d1 - dn * nW1, d2 - dn * nW2
        u0, u1, u2 = ft0 / f_t, ft1 / f_t, ft2 / f_t
        s = limit / k_o
        e0, e1, e2 = t0 - u0 * s, t1 - u1 * s, t2 - u2 * s
        a0 = a0 + _mtv(R_o, e0, e1, e2, 0)
        a1 = a1 + _mtv(R_o, e0, e1, e2, 1)
        a2 = a2 + _mtv(R_o, e0, e1, e2, 2)
        ft0, ft1, ft2 = u0 * limit, u1 * limit, u2 * limit
        f_t = limit
        f0, f1, f2 = f_n * nW0 + ft0, f_n * nW1 + ft1, f_n * nW2 + ft2
    anchor_out[0], anchor_out[1], anchor_out[2] = a0, a1, a2
    f_e_out[0], f_e_out[1], f_e_out[2] = -f0, -f1, -f2
    scal_out[0], scal_out[1], scal_out[2] = f_n, f_t, limit - f_t
    return True, slipping


# ----------------------------------------------------------------------------------------- environment
@njit(cache=True, error_model="numpy")
def _env_force(pen: float, n0: float, n1: float, n2: float, k: float, dmp: float, mu: float, v0: float,
               v1: float, v2: float, r0: float, r1: float, r2: float, rad: float, out: Arr) -> None:
    """Adds one penalty contact's force (out[0:3]) and torque about the object's origin (out[3:6])."""
    vn = v0 * n0 + v1 * n1 + v2 * n2
    fn = k * pen - dmp * vn
    if 0.0 > fn:  # Python's max(x, 0.0)
        fn = 0.0
    vt0, vt1, vt2 = v0 - vn * n0, v1 - vn * n1, v2 - vn * n2
    svt = _norm3(vt0, vt1, vt2)
    den = svt
    if ENV_SLIP_VEL > den:
        den = ENV_SLIP_VEL
    c = -mu * fn
    f0 = fn * n0 + c * vt0 / den
    f1 = fn * n1 + c * vt1 / den
    f2 = fn * n2 + c * vt2 / den
    m0, m1, m2 = r0 - rad * n0, r1 - rad * n1, r2 - rad * n2
    out[0] += f0
    out[1] += f1
    out[2] += f2
    out[3] += m1 * f2 - m2 * f1
    out[4] += m2 * f0 - m0 * f2
    out[5] += m0 * f1 - m1 * f0


@njit(cache=True, error_model="numpy")
def environment(p_o: Arr, v_o: Arr, R_o: Arr, omega_W: Arr, points_O: Arr, blocks: Arr, glob: Arr,
                out: Arr) -> bool:
    """Ground and box penalty contacts with regularised Coulomb friction: the total force on the object
    (out[0:3], world) and its torque about the object's origin (out[3:6]); returns whether any touches.

    ``blocks`` rows: centre (3), half extents (3), stiffness, damping, μ."""
    for k in range(6):
        out[k] = 0.0
    touching = False
    rad = glob[G_RAD]
    ground = glob[G_GROUND] != 0.0
    w0, w1, w2 = omega_W[0], omega_W[1], omega_W[2]
    for ip in range(points_O.shape[0]):
        x0, x1, x2 = points_O[ip, 0], points_O[ip, 1], points_O[ip, 2]
        r0 = _mv(R_o, x0, x1, x2, 0)
        r1 = _mv(R_o, x0, x1, x2, 1)
        r2 = _mv(R_o, x0, x1, x2, 2)
        p0, p1, p2 = p_o[0] + r0, p_o[1] + r1, p_o[2] + r2
        v0 = v_o[0] + (w1 * r2 - w2 * r1)
        v1 = v_o[1] + (w2 * r0 - w0 * r2)
        v2 = v_o[2] + (w0 * r1 - w1 * r0)
        if ground:
            pen = p2 + rad - glob[G_GROUND_Z]
            if pen > 0:
                touching = True
                _env_force(pen, 0.0, 0.0, -1.0, glob[G_GROUND_K], glob[G_GROUND_D], glob[G_GROUND_MU],
                           v0, v1, v2, r0, r1, r2, rad, out)
        for ib in range(blocks.shape[0]):
            dd0, dd1, dd2 = p0 - blocks[ib, 0], p1 - blocks[ib, 1], p2 - blocks[ib, 2]
            h0, h1, h2 = blocks[ib, 3], blocks[ib, 4], blocks[ib, 5]
            c0 = min(max(dd0, -h0), h0)
            c1 = min(max(dd1, -h1), h1)
            c2 = min(max(dd2, -h2), h2)
            g0, g1, g2 = dd0 - c0, dd1 - c1, dd2 - c2
            dist = _norm3(g0, g1, g2)
            if dist > 1e-12:
                pen = rad - dist
                n0, n1, n2 = g0 / dist, g1 / dist, g2 / dist
            else:  # inside the box: push out along the nearest face (np.argmin: first minimum)
                m0, m1, m2 = h0 - abs(dd0), h1 - abs(dd1), h2 - abs(dd2)
                ax = 0
                best = m0
                if not math.isnan(best):
                    if m1 < best or math.isnan(m1):
                        ax, best = 1, m1
                    if not math.isnan(best) and (m2 < best or math.isnan(m2)):
                        ax, best = 2, m2
                n0 = n1 = n2 = 0.0
                if ax == 0:
                    n0 = 1.0 if dd0 >= 0 else -1.0
                    pen = rad + (h0 - abs(dd0))
                elif ax == 1:
                    n1 = 1.0 if dd1 >= 0 else -1.0
                    pen = rad + (h1 - abs(dd1))
                else:
                    n2 = 1.0 if dd2 >= 0 else -1.0
                    pen = rad + (h2 - abs(dd2))
            if pen > 0:
                touching = True
                _env_force(pen, n0, n1, n2, blocks[ib, 6], blocks[ib, 7], blocks[ib, 8], v0, v1, v2, r0, r1, r2,
                           rad, out)
    return touching


# ----------------------------------------------------------------------------------------- step
@njit(cache=True, error_model="numpy")
def step_inputs(x: Arr, out: Arr, lay: NDArray[np.int64], mass: float, gravity: Arr, motor: Arr, torque: Arr,
                glob: Arr, vf: Arr, vi: NDArray[np.int64], inertia: Arr, inertia_inv: Arr, points_O: Arr,
                blocks: Arr, oMi: Arr, oMf: Arr, vel: Arr, fext: Arr, tau: Arr) -> None:
    """Everything of one plant step before the ABA calls, with the team's forward kinematics at the state in
    ``x`` already in ``oMi``, ``oMf``, ``vel``.

    Reads the state block ``x``; writes into ``out`` (the next state's block) the contacts, slip/loss
    counts, the object's new state, the environment force and the lagged rotor thrusts; writes the ABA
    inputs ``fext`` (rotor wrench on each base, contact force on each end-effector joint) and ``tau``."""
    n = vi.shape[0]
    dt = glob[G_DT]
    k_o, d_o, mu = glob[G_K_O], glob[G_D_O], glob[G_MU]
    o = lay[L_OBJ]
    p_o = x[o:o + 3]
    v_o = x[o + 3:o + 6]
    q_o = x[o + 6:o + 10]
    w_b = x[o + 10:o + 13]
    R_o = np.empty((3, 3))
    _quat_to_rot(q_o, R_o)
    omega_W = np.empty(3)
    for i in range(3):
        omega_W[i] = _mv(R_o, w_b[0], w_b[1], w_b[2], i)
    p_e = np.empty(3)
    v_e = np.empty(3)
    f_obj = np.zeros(3)
    tau_obj = np.zeros(3)
    scal = np.empty(3)
    wr = np.empty(4)
    slips = 0
    losses = 0
    for iv in range(n):
        jee, fee = vi[iv, VI_JEE], vi[iv, VI_FEE]
        p_e[0], p_e[1], p_e[2] = oMf[fee, 9], oMf[fee, 10], oMf[fee, 11]
        # end-effector velocity, LOCAL_WORLD_ALIGNED: R_j (v_j + ω_j × t_placement)
        pl0, pl1, pl2 = vf[iv, VF_PLACE], vf[iv, VF_PLACE + 1], vf[iv, VF_PLACE + 2]
        om0, om1, om2 = vel[jee, 3], vel[jee, 4], vel[jee, 5]
        l0 = vel[jee, 0] + (om1 * pl2 - om2 * pl1)
        l1 = vel[jee, 1] + (om2 * pl0 - om0 * pl2)
        l2 = vel[jee, 2] + (om0 * pl1 - om1 * pl0)
        for i in range(3):
            v_e[i] = _se3_mv(oMi, jee, l0, l1, l2, i)
        engaged_in = x[lay[L_ENG] + iv] != 0.0
        slipping_in = x[lay[L_SLIP] + iv] != 0.0
        a_in = x[lay[L_ANC] + 3 * iv:lay[L_ANC] + 3 * iv + 3]
        a_out = out[lay[L_ANC] + 3 * iv:lay[L_ANC] + 3 * iv + 3]
        fe_out = out[lay[L_FE] + 3 * iv:lay[L_FE] + 3 * iv + 3]
        eng, slip = grasp_contact(engaged_in, a_in, vf[iv, VF_NORMAL:VF_NORMAL + 3], p_e, v_e, p_o, v_o, R_o,
                                  omega_W, k_o, d_o, mu, a_out, fe_out, scal)
        out[lay[L_FN] + iv] = scal[0]
        out[lay[L_FT] + iv] = scal[1]
        out[lay[L_MARGIN] + iv] = scal[2]
        out[lay[L_ENG] + iv] = 1.0 if eng else 0.0
        out[lay[L_SLIP] + iv] = 1.0 if slip else 0.0
        if engaged_in and not eng:
            losses += 1
        if slip and not slipping_in:
            slips += 1
        fo0, fo1, fo2 = -fe_out[0], -fe_out[1], -fe_out[2]
        r0 = _mv(R_o, a_out[0], a_out[1], a_out[2], 0)
        r1 = _mv(R_o, a_out[0], a_out[1], a_out[2], 1)
        r2 = _mv(R_o, a_out[0], a_out[1], a_out[2], 2)
        f_obj[0] += fo0
        f_obj[1] += fo1
        f_obj[2] += fo2
        tau_obj[0] += r1 * fo2 - r2 * fo1
        tau_obj[1] += r2 * fo0 - r0 * fo2
        tau_obj[2] += r0 * fo1 - r1 * fo0
        # ---- this vehicle's ABA inputs: motor lag and rotor wrench on the base
        tb = lay[L_THR] + 4 * iv
        t_max, ac = vf[iv, VF_TMAX], vf[iv, VF_CURVE]
        bc = 1.0 - ac
        alpha = vf[iv, VF_ALPHA]
        for r in range(4):
            u = motor[iv, r]
            if not math.isfinite(u):
                u = 0.0
            u = 0.0 if u < 0.0 else u
            u = 1.0 if u > 1.0 else u
            target = t_max * (ac * u * u + bc * u)
            out[tb + r] = x[tb + r] + alpha * (target - x[tb + r])
        for r in range(4):
            wb = VF_W + 4 * r
            wr[r] = (vf[iv, wb] * out[tb] + vf[iv, wb + 1] * out[tb + 1] + vf[iv, wb + 2] * out[tb + 2]
                     + vf[iv, wb + 3] * out[tb + 3])
        jb = vi[iv, VI_JBASE]
        fext[jb, 0] = 0.0
        fext[jb, 1] = 0.0
        fext[jb, 2] = -wr[0]
        fext[jb, 3] = wr[1]
        fext[jb, 4] = wr[2]
        fext[jb, 5] = wr[3]
        # contact force on the end-effector joint, in its local frame, about its origin
        fw0, fw1, fw2 = fe_out[0], fe_out[1], fe_out[2]
        fl0 = _se3_mtv(oMi, jee, fw0, fw1, fw2, 0)
        fl1 = _se3_mtv(oMi, jee, fw0, fw1, fw2, 1)
        fl2 = _se3_mtv(oMi, jee, fw0, fw1, fw2, 2)
        dp0, dp1, dp2 = p_e[0] - oMi[jee, 9], p_e[1] - oMi[jee, 10], p_e[2] - oMi[jee, 11]
        rl0 = _se3_mtv(oMi, jee, dp0, dp1, dp2, 0)
        rl1 = _se3_mtv(oMi, jee, dp0, dp1, dp2, 1)
        rl2 = _se3_mtv(oMi, jee, dp0, dp1, dp2, 2)
        fext[jee, 0] = fl0
        fext[jee, 1] = fl1
        fext[jee, 2] = fl2
        fext[jee, 3] = rl1 * fl2 - rl2 * fl1
        fext[jee, 4] = rl2 * fl0 - rl0 * fl2
        fext[jee, 5] = rl0 * fl1 - rl1 * fl0
        # joint torques: limits, viscous friction, joint-limit springs
        off = vi[iv, VI_OFF]
        for k in range(6):
            tau[off + k] = 0.0
        qv = lay[L_Q] + off + 6
        vv = lay[L_V] + off + 6
        for k in range(vi[iv, VI_NARM]):
            lb = VF_SIZE + 4 * k
            lim, visc, lower, upper = vf[iv, lb], vf[iv, lb + 1], vf[iv, lb + 2], vf[iv, lb + 3]
            t_in = torque[iv, k]
            if math.isfinite(t_in):
                t_k = t_in
                if -lim > t_k:
                    t_k = -lim
                if lim < t_k:
                    t_k = lim
            else:
                t_k = 0.0
            th, thd = x[qv + k], x[vv + k]
            t_k -= visc * thd
            if th > upper:
                t_k -= JOINT_LIMIT_STIFFNESS * (th - upper) + JOINT_LIMIT_DAMPING * thd
            elif th < lower:
                t_k -= JOINT_LIMIT_STIFFNESS * (th - lower) + JOINT_LIMIT_DAMPING * thd
            tau[off + 6 + k] = t_k
    env = np.empty(6)
    touching = environment(p_o, v_o, R_o, omega_W, points_O, blocks, glob, env)
    # object: semi-implicit Euler
    po = out[o:o + 3]
    vo = out[o + 3:o + 6]
    ao = out[o + 13:o + 16]
    for i in range(3):
        ao[i] = gravity[i] + (f_obj[i] + env[i]) / mass
        vo[i] = v_o[i] + ao[i] * dt
        po[i] = p_o[i] + vo[i] * dt
    t0, t1, t2 = tau_obj[0] + env[3], tau_obj[1] + env[4], tau_obj[2] + env[5]
    tb0 = _mtv(R_o, t0, t1, t2, 0)
    tb1 = _mtv(R_o, t0, t1, t2, 1)
    tb2 = _mtv(R_o, t0, t1, t2, 2)
    w0, w1, w2 = w_b[0], w_b[1], w_b[2]
    h0 = _mv(inertia, w0, w1, w2, 0)
    h1 = _mv(inertia, w0, w1, w2, 1)
    h2 = _mv(inertia, w0, w1, w2, 2)
    e0, e1, e2 = tb0 - (w1 * h2 - w2 * h1), tb1 - (w2 * h0 - w0 * h2), tb2 - (w0 * h1 - w1 * h0)
    wn = out[o + 10:o + 13]
    for i in range(3):
        wn[i] = w_b[i] + _mv(inertia_inv, e0, e1, e2, i) * dt
    _quat_integrate(q_o, wn, dt, out[o + 6:o + 10])
    fe = lay[L_FENV]
    out[fe], out[fe + 1], out[fe + 2] = env[0], env[1], env[2]
    out[lay[L_ENV]] = 1.0 if touching else 0.0
    out[lay[L_NSLIP]] = slips
    out[lay[L_NLOSS]] = losses


@njit(cache=True, error_model="numpy")
def _quat_integrate(q: Arr, w: Arr, dt: float, out: Arr) -> None:
    th0, th1, th2 = w[0] * dt, w[1] * dt, w[2] * dt
    a = _norm3(th0, th1, th2)
    if not math.isfinite(a):  # a diverged simulation propagates NaN, it does not raise
        for i in range(4):
            out[i] = math.nan
        return
    if a < 1e-12:
        bw, bx, by, bz = 1.0, 0.5 * th0, 0.5 * th1, 0.5 * th2
    else:
        s = math.sin(a / 2) / a
        bw, bx, by, bz = math.cos(a / 2), th0 * s, th1 * s, th2 * s
    aw, ax, ay, az = q[0], q[1], q[2], q[3]
    rw = aw * bw - ax * bx - ay * by - az * bz
    rx = aw * bx + ax * bw + ay * bz - az * by
    ry = aw * by - ax * bz + ay * bw + az * bx
    rz = aw * bz + ax * by - ay * bx + az * bw
    nrm = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    out[0], out[1], out[2], out[3] = rw / nrm, rx / nrm, ry / nrm, rz / nrm


@njit(cache=True, error_model="numpy")
def rk4_stage(stage: int, acc: Arr, x: Arr, work: Arr, out: Arr, lay: NDArray[np.int64], dt: float) -> None:
    """RK4 bookkeeping after ABA call ``stage`` (1-4) returned ``acc``: the next call's (q, v) in ``work``
    rows (0, 1), (2, 3), (4, 5), and after the fourth the new (q, v) and the first call's acceleration into
    ``out``. Every joint is a vector-space joint, so q integrates as q + v dt."""
    n = acc.shape[0]
    q0 = x[lay[L_Q]:lay[L_Q] + n]
    v0 = x[lay[L_V]:lay[L_V] + n]
    half = 0.5 * dt
    if stage == 1:
        a1 = out[lay[L_A]:lay[L_A] + n]
        for i in range(n):
            a1[i] = acc[i]
            work[0, i] = q0[i] + half * v0[i]
            work[1, i] = v0[i] + half * acc[i]
    elif stage == 2:
        for i in range(n):
            work[6, i] = acc[i]
            work[2, i] = q0[i] + half * work[1, i]
            work[3, i] = v0[i] + half * acc[i]
    elif stage == 3:
        for i in range(n):
            work[7, i] = acc[i]
            work[4, i] = q0[i] + dt * work[3, i]
            work[5, i] = v0[i] + dt * acc[i]
    else:
        sixth = dt / 6.0
        a1 = out[lay[L_A]:lay[L_A] + n]
        qn = out[lay[L_Q]:lay[L_Q] + n]
        vn = out[lay[L_V]:lay[L_V] + n]
        for i in range(n):
            qn[i] = q0[i] + sixth * (v0[i] + 2.0 * work[1, i] + 2.0 * work[3, i] + work[5, i])
            vn[i] = v0[i] + sixth * (a1[i] + 2.0 * work[6, i] + 2.0 * work[7, i] + acc[i])


# ----------------------------------------------------------------------------------------- sensors
@njit(cache=True, error_model="numpy")
def sense(x: Arr, z: Arr, lay: NDArray[np.int64], gravity: Arr, vi: NDArray[np.int64], so: NDArray[np.int64],
          oMi: Arr, oMf: Arr, vel: Arr, out: Arr) -> None:
    """The noisy sensor readings of the state block ``x`` (forward kinematics already in ``oMi``, ``oMf``,
    ``vel``) with the scaled noise ``z`` (draw order of ``Plant._noise_layout``), into ``out``: per vehicle
    (rows of ``so``: offsets of q_WB, ω_B, accel_B, p_WB, v_WB, θ, θ̇, F/T), then the object's mocap."""
    n = vi.shape[0]
    for iv in range(n):
        jb, fee = vi[iv, VI_JBASE], vi[iv, VI_FEE]
        off = vi[iv, VI_OFF]
        m = vi[iv, VI_NARM]
        # attitude: rot_to_quat (Shepperd), then the small-angle noise
        m00, m01, m02 = oMi[jb, 0], oMi[jb, 3], oMi[jb, 6]
        m10, m11, m12 = oMi[jb, 1], oMi[jb, 4], oMi[jb, 7]
        m20, m21, m22 = oMi[jb, 2], oMi[jb, 5], oMi[jb, 8]
        qw, qx, qy, qz = rot_to_quat_wxyz(m00, m01, m02, m10, m11, m12, m20, m21, m22)
        za = vi[iv, VI_QAT]
        if za >= 0:
            bx, by, bz = 0.5 * z[za], 0.5 * z[za + 1], 0.5 * z[za + 2]
            rw = qw * 1.0 - qx * bx - qy * by - qz * bz
            rx = qw * bx + qx * 1.0 + qy * bz - qz * by
            ry = qw * by - qx * bz + qy * 1.0 + qz * bx
            rz = qw * bz + qx * by - qy * bx + qz * 1.0
            nq = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
            qw, qx, qy, qz = rw / nq, rx / nq, ry / nq, rz / nq
        b = so[iv, 0]
        out[b], out[b + 1], out[b + 2], out[b + 3] = qw, qx, qy, qz
        b, zz = so[iv, 1], vi[iv, VI_ZGYRO]
        for i in range(3):
            out[b + i] = vel[jb, 3 + i] + z[zz + i]
        b, zz = so[iv, 2], vi[iv, VI_ZACC]
        ab = lay[L_A] + off
        g0, g1, g2 = x[ab] - gravity[0], x[ab + 1] - gravity[1], x[ab + 2] - gravity[2]
        for i in range(3):
            out[b + i] = _se3_mtv(oMi, jb, g0, g1, g2, i) + z[zz + i]
        b, zz = so[iv, 3], vi[iv, VI_ZPOS]
        for i in range(3):
            out[b + i] = x[lay[L_Q] + off + i] + z[zz + i]
        b, zz = so[iv, 4], vi[iv, VI_ZVEL]
        for i in range(3):
            out[b + i] = x[lay[L_V] + off + i] + z[zz + i]
        b, zz = so[iv, 5], vi[iv, VI_ZTH]
        for i in range(m):
            out[b + i] = x[lay[L_Q] + off + 6 + i] + z[zz + i]
        b, zz = so[iv, 6], vi[iv, VI_ZTHD]
        for i in range(m):
            out[b + i] = x[lay[L_V] + off + 6 + i] + z[zz + i]
        b, zz = so[iv, 7], vi[iv, VI_ZFT]
        fb = lay[L_FE] + 3 * iv
        for i in range(3):
            out[b + i] = _se3_mtv(oMf, fee, x[fb], x[fb + 1], x[fb + 2], i) + z[zz + i]
    # the object's mocap: p (noisy), v, q, ω_W
    o = lay[L_OBJ]
    b = so[n, 0]
    nz = z.shape[0]
    for i in range(3):
        out[b + i] = x[o + i] + z[nz - 3 + i]
        out[b + 3 + i] = x[o + 3 + i]
    for i in range(4):
        out[b + 6 + i] = x[o + 6 + i]
    R_o = np.empty((3, 3))
    _quat_to_rot(x[o + 6:o + 10], R_o)
    for i in range(3):
        out[b + 10 + i] = _mv(R_o, x[o + 10], x[o + 11], x[o + 12], i)
