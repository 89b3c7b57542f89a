"""Compiled arithmetic of :class:`qmhil.plant.physics.Plant`: the per-step glue around Pinocchio, in numba.

One plant step is a few hundred floating-point operations on 3- and 4-vectors (grasp contacts with
stick/slip, the object's semi-implicit Euler, the environment's penalty contacts, the vehicles' ground
contacts and touchdowns, the motor lag and rotor wrench with the inputs' saturation, the joint-torque model,
the RK4 (Munthe-Kaas on the base quaternions) combinations), so numpy's per-call overhead costs far more than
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
    "G_PATCH",
    "G_SIZE",
    "GROUND_CLEAR_M",
    "STEP_SHARE",
    "GP_SIZE",
    "VF_SIZE",
    "VF_LINK",
    "VI_SIZE",
    "environment",
    "grasp_contact",
    "ground_contacts",
    "quat_xyzw_to_zyx",
    "rk4_stage",
    "sense",
    "step_inputs",
]

Arr = NDArray[np.float64]

JOINT_LIMIT_STIFFNESS = 200.0  # N·m/rad beyond a joint limit (lowered per joint to what the step can take)
JOINT_LIMIT_DAMPING = 5.0  # N·m·s/rad (likewise)
ENV_SLIP_VEL = 0.005  # m/s, regularisation of environment Coulomb friction
STEP_SHARE = 0.4
"""Every contact and joint-limit force is evaluated once per step at its start and held (the RK4 stages share it),
an explicit step: a damper c on an effective mass m is stable for c·dt/m < 2. Each damper (and the regularised
friction's slope μ f_n / v_slip) is held to c ≤ STEP_SHARE · m_min / dt, m_min the smallest effective mass there
over the arm's range (:func:`qmhil.plant.physics._effective_masses`), so that a few at once stay stable."""
GROUND_CLEAR_M = 0.01
"""A vehicle on the ground is airborne again once every one of its contact points is this far above it (the
hysteresis that keeps a resting vehicle's micro-bounces from counting as touchdowns)."""

# glob: scalar parameters
(G_DT, G_K_O, G_D_O, G_MU, G_RAD, G_GROUND, G_GROUND_Z, G_GROUND_K, G_GROUND_D, G_GROUND_MU,
 G_PATCH) = range(11)
G_SIZE = 11
# vf: per-vehicle float parameters (row of an (N, VF_SIZE + VF_LINK m) array; per link: torque limit, viscous
# friction, lower, upper, joint-limit stiffness, joint-limit damping)
VF_NORMAL, VF_PLACE, VF_ALPHA, VF_TMAX, VF_CURVE, VF_W, VF_GRASP, VF_CRASH = 0, 3, 6, 7, 8, 9, 25, 28
VF_SIZE = 29
VF_LINK = 6
# vi: per-vehicle integers
VI_OFF, VI_NARM, VI_JBASE, VI_JEE, VI_FEE, VI_QAT = 0, 1, 2, 3, 4, 5  # VI_QAT: noise offset of attitude or −1
VI_ZGYRO, VI_ZACC, VI_ZPOS, VI_ZVEL, VI_ZTH, VI_ZTHD, VI_ZFT = 6, 7, 8, 9, 10, 11, 12
VI_P0, VI_P1 = 13, 14  # the vehicle's ground points [P0, P1)
VI_SIZE = 15
# ground points: gpi rows (team joint, vehicle); gpf rows (point in the joint frame (3), stiffness N/m, damping
# N·s/m, largest damping slope the step takes there N·s/m)
GP_K, GP_DAMP, GP_CMAX = 3, 4, 5
GP_SIZE = 6
# layout of the state block (see Layout in physics.py): offsets passed as an int array
L_Q, L_V, L_A, L_THR, L_ANC, L_FE, L_OBJ, L_FENV, L_QP = range(9)
L_FN, L_FT, L_MARGIN, L_ENG, L_SLIP, L_GND, L_CRASH, L_LAND, L_IMP, L_IMPMAX = range(9, 19)
L_ENV, L_NSLIP, L_NLOSS, L_NSAT, L_NNAN, L_NGCH = range(19, 25)
L_SIZE = 25
# rl, the integrator's index array: block offsets of Q, V, A, QP, the team's nq, the number of vehicles, then
# per vehicle (offset in q, offset in v, arm joints)
RL_Q, RL_V, RL_A, RL_QP, RL_NQ, RL_N, RL_VEHICLES = range(7)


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
def grasp_contact(engaged: bool, anchor_O: Arr, n_O: Arr, grasp_O: Arr, p_e: Arr, v_e: Arr, p_o: Arr, v_o: Arr,
                  R_o: Arr, omega_W: Arr, k_o: float, d_o: float, mu: float, patch: float, anchor_out: Arr,
                  f_e_out: Arr, scal_out: Arr) -> tuple[bool, bool]:
    """Unilateral stiffness contact with Coulomb stick/slip at one grasp.

    The contact is the grasp's tangent plane (normal ``n_O`` through the anchor) within ``patch`` (m) of the
    grasp point ``grasp_O``: an end-effector deeper than ``patch`` (through the object), touching it farther
    than ``patch`` from the grasp point, or whose anchor slides off that far, has no contact. (Without that
    bound the plane is unbounded: an end-effector metres away behind it was a contact metres deep.)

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
    if not (depth > 0.0 and depth <= patch):  # clear of the surface, through the object, or NaN
        return False, False
    if not engaged:  # (re)touch: the anchor is where the end-effector meets the surface
        t0, t1, t2 = d0 - depth * nW0, d1 - depth * nW1, d2 - depth * nW2
        s0, s1, s2 = r0 + t0, r1 + t1, r2 + t2
        b0 = _mtv(R_o, s0, s1, s2, 0)
        b1 = _mtv(R_o, s0, s1, s2, 1)
        b2 = _mtv(R_o, s0, s1, s2, 2)
        if not _norm3(b0 - grasp_O[0], b1 - grasp_O[1], b2 - grasp_O[2]) <= patch:
            return False, False  # touching the plane outside the grasp's patch: not this contact
        a0, a1, a2 = b0, b1, b2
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
        if not _norm3(a0 - grasp_O[0], a1 - grasp_O[1], a2 - grasp_O[2]) <= patch:
            anchor_out[0], anchor_out[1], anchor_out[2] = a0, a1, a2
            return False, False  # slid off the grasp's patch: released (a contact loss)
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


# ----------------------------------------------------------------------------------------- vehicles' ground
@njit(cache=True, error_model="numpy")
def ground_contacts(p0: int, p1: int, gpi: NDArray[np.int64], gpf: Arr, oMi: Arr, vel: Arr, glob: Arr,
                    fext: Arr) -> tuple[float, float, bool]:
    """Penalty contacts of the ground points ``p0 ≤ ip < p1`` (one vehicle's: rotor hubs, landing-gear feet, arm
    joints and tip) with the plane z = ``G_GROUND_Z`` (NED: below it is z greater): per touching point the normal
    force k·pen + d·v_down (never pulling; the point's k, d in ``gpf``) and regularised Coulomb friction
    −μ f_n v_t / max(|v_t|, v_slip), v_slip at least :data:`ENV_SLIP_VEL` and large enough that the friction's
    slope stays within the point's step bound (``gpf[ip, GP_CMAX]``, see :data:`STEP_SHARE`); added to the
    point's joint row of ``fext`` (its local frame, about its origin). Kinematics (``oMi``, ``vel``) at the
    step's state.

    Returns (largest penetration over the points, m: negative is the smallest clearance; largest downward
    normal speed of a touching point, m/s; whether any point touches)."""
    zg, mu = glob[G_GROUND_Z], glob[G_GROUND_MU]
    pen_max = -math.inf
    v_down = 0.0
    touching = False
    for ip in range(p0, p1):
        j = gpi[ip, 0]
        r0, r1, r2 = gpf[ip, 0], gpf[ip, 1], gpf[ip, 2]
        pen = oMi[j, 11] + _se3_mv(oMi, j, r0, r1, r2, 2) - zg
        if pen > pen_max:
            pen_max = pen
        if not pen > 0.0:
            continue
        om0, om1, om2 = vel[j, 3], vel[j, 4], vel[j, 5]
        l0 = vel[j, 0] + (om1 * r2 - om2 * r1)
        l1 = vel[j, 1] + (om2 * r0 - om0 * r2)
        l2 = vel[j, 2] + (om0 * r1 - om1 * r0)
        w0 = _se3_mv(oMi, j, l0, l1, l2, 0)
        w1 = _se3_mv(oMi, j, l0, l1, l2, 1)
        w2 = _se3_mv(oMi, j, l0, l1, l2, 2)
        touching = True
        if w2 > v_down:
            v_down = w2
        fn = gpf[ip, GP_K] * pen + gpf[ip, GP_DAMP] * w2
        if 0.0 > fn:
            fn = 0.0
        den = math.sqrt(w0 * w0 + w1 * w1)
        if ENV_SLIP_VEL > den:
            den = ENV_SLIP_VEL
        v_slip = mu * fn / gpf[ip, GP_CMAX]
        if v_slip > den:
            den = v_slip
        c = -mu * fn / den
        f0, f1, f2 = c * w0, c * w1, -fn
        fl0 = _se3_mtv(oMi, j, f0, f1, f2, 0)
        fl1 = _se3_mtv(oMi, j, f0, f1, f2, 1)
        fl2 = _se3_mtv(oMi, j, f0, f1, f2, 2)
        fext[j, 0] += fl0
        fext[j, 1] += fl1
        fext[j, 2] += fl2
        fext[j, 3] += r1 * fl2 - r2 * fl1
        fext[j, 4] += r2 * fl0 - r0 * fl2
        fext[j, 5] += r0 * fl1 - r1 * fl0
    return pen_max, v_down, touching


# ----------------------------------------------------------------------------------------- step
@njit(cache=True, error_model="numpy")
def step_inputs(x: Arr, out: Arr, lay: NDArray[np.int64], mass: float, gravity: Arr, motor: Arr, torque: Arr,
                glob: Arr, vf: Arr, vi: NDArray[np.int64], inertia: Arr, inertia_inv: Arr, points_O: Arr,
                blocks: Arr, gpi: NDArray[np.int64], gpf: Arr, oMi: Arr, oMf: Arr, vel: Arr, fext: Arr,
                tau: Arr) -> None:
    """Everything of one plant step before the ABA calls, with the team's forward kinematics at the state in
    ``x`` already in ``oMi``, ``oMf``, ``vel``.

    Reads the state block ``x``; writes into ``out`` (the next state's block) the contacts, slip/loss
    counts, the object's new state, the environment force, the lagged rotor thrusts, each vehicle's ground
    state (on-ground flag, touchdown and crash counts, impact speeds), the counts of saturated and non-finite
    inputs and of on-ground flag changes; writes the ABA inputs ``fext`` (rotor wrench on each base, contact
    force on each end-effector joint, ground forces on the joints of touching points) and ``tau``.

    Inputs at the plant's boundary, as the hardware takes them: a motor command outside [0, 1] is saturated
    there, a joint torque beyond ±its limit to the limit (each such sample counted, ``L_NSAT``); a non-finite
    one is 0 (motor stopped, joint unpowered; counted, ``L_NNAN``)."""
    n = vi.shape[0]
    for j in range(fext.shape[0]):
        for c in range(6):
            fext[j, c] = 0.0
    ground = glob[G_GROUND] != 0.0
    patch = glob[G_PATCH]
    n_sat = 0
    n_nan = 0
    n_gch = 0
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
        eng, slip = grasp_contact(engaged_in, a_in, vf[iv, VF_NORMAL:VF_NORMAL + 3], vf[iv, VF_GRASP:VF_GRASP + 3],
                                  p_e, v_e, p_o, v_o, R_o, omega_W, k_o, d_o, mu, patch, a_out, fe_out, scal)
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
                n_nan += 1
            elif u < 0.0:
                u = 0.0
                n_sat += 1
            elif u > 1.0:
                u = 1.0
                n_sat += 1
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
            lb = VF_SIZE + VF_LINK * k
            lim, visc, lower, upper = vf[iv, lb], vf[iv, lb + 1], vf[iv, lb + 2], vf[iv, lb + 3]
            t_in = torque[iv, k]
            if not math.isfinite(t_in):
                t_k = 0.0
                n_nan += 1
            elif -lim > t_in:
                t_k = -lim
                n_sat += 1
            elif t_in > lim:
                t_k = lim
                n_sat += 1
            else:
                t_k = t_in
            th, thd = x[qv + k], x[vv + k]
            t_k -= visc * thd
            if th > upper:
                t_k -= vf[iv, lb + 4] * (th - upper) + vf[iv, lb + 5] * thd
            elif th < lower:
                t_k -= vf[iv, lb + 4] * (th - lower) + vf[iv, lb + 5] * thd
            tau[off + 6 + k] = t_k
        # ---- ground: this vehicle's contact points, touchdowns (a crash above the vehicle's crash speed)
        was = x[lay[L_GND] + iv] != 0.0
        on = was
        for col in (L_CRASH, L_LAND, L_IMP, L_IMPMAX):
            out[lay[col] + iv] = x[lay[col] + iv]
        if ground:
            pen_max, v_down, touching = ground_contacts(vi[iv, VI_P0], vi[iv, VI_P1], gpi, gpf, oMi, vel, glob,
                                                        fext)
            if touching and not was:  # first contact: v_down is the touchdown's impact speed (no force yet)
                on = True
                out[lay[L_IMP] + iv] = v_down
                if v_down > out[lay[L_IMPMAX] + iv]:
                    out[lay[L_IMPMAX] + iv] = v_down
                if v_down > vf[iv, VF_CRASH]:
                    out[lay[L_CRASH] + iv] += 1.0
                else:
                    out[lay[L_LAND] + iv] += 1.0
            elif was and pen_max < -GROUND_CLEAR_M:
                on = False
        out[lay[L_GND] + iv] = 1.0 if on else 0.0
        if on != was:
            n_gch += 1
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
    out[lay[L_NSAT]] = n_sat
    out[lay[L_NNAN]] = n_nan
    out[lay[L_NGCH]] = n_gch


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
def _exp_right(q: Arr, iq: int, u0: float, u1: float, u2: float, out: Arr, io: int) -> None:
    """out[io:io+4] = q[iq:iq+4] ⊗ exp(u) (quaternions x, y, z, w as Pinocchio stores them; u a rotation vector
    in the body frame: Pinocchio's ``integrate`` of a Spherical joint), normalised."""
    a2 = u0 * u0 + u1 * u1 + u2 * u2
    if a2 < 2.5e-3:  # |u| < 0.05 rad (every step but a violent tumble's): the series, exact to rounding
        sa = 0.5 - a2 * (1.0 / 48.0 - a2 * (1.0 / 3840.0 - a2 / 645120.0))
        ca = 1.0 - a2 * (1.0 / 8.0 - a2 * (1.0 / 384.0 - a2 / 46080.0))
    else:
        a = math.sqrt(a2)
        sa = math.sin(0.5 * a) / a
        ca = math.cos(0.5 * a)
    bw, bx, by, bz = ca, u0 * sa, u1 * sa, u2 * sa
    ax, ay, az, aw = q[iq], q[iq + 1], q[iq + 2], q[iq + 3]
    rw = aw * bw - ax * bx - ay * by - az * bz
    rx = aw * bx + ax * bw + ay * bz - az * by
    ry = aw * by - ax * bz + ay * bw + az * bx
    rz = aw * bz + ax * by - ay * bx + az * bw
    nrm = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    out[io], out[io + 1], out[io + 2], out[io + 3] = rx / nrm, ry / nrm, rz / nrm, rw / nrm


@njit(cache=True, error_model="numpy")
def _dexpinv(u0: float, u1: float, u2: float, w0: float, w1: float, w2: float) -> tuple[float, float, float]:
    """J_r(u)⁻¹ w: the rate of the rotation vector u of q = q0 ⊗ exp(u) whose body angular velocity is w (the
    inverse right Jacobian of SO(3): w + ½ u × w + c u × (u × w), c = 1/θ² − (1 + cos θ)/(2θ sin θ))."""
    th2 = u0 * u0 + u1 * u1 + u2 * u2
    if th2 < 2.5e-3:  # |u| < 0.05 rad: the series, exact to rounding
        c = 1.0 / 12.0 + th2 * (1.0 / 720.0 + th2 * (1.0 / 30240.0 + th2 / 1209600.0))
    else:
        th = math.sqrt(th2)
        c = 1.0 / th2 - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    x0, x1, x2 = u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0
    y0, y1, y2 = u1 * x2 - u2 * x1, u2 * x0 - u0 * x2, u0 * x1 - u1 * x0
    return w0 + 0.5 * x0 + c * y0, w1 + 0.5 * x1 + c * y1, w2 + 0.5 * x2 + c * y2


@njit(cache=True, error_model="numpy")
def _retract(q0: Arr, u: Arr, scale: float, qout: Arr, rl: NDArray[np.int64]) -> None:
    """qout = q0 ⊕ scale·u over the team: vector-space coordinates q0 + scale·u, each base quaternion
    q0 ⊗ exp(scale·ω-part of u)."""
    for iv in range(rl[RL_N]):
        b = RL_VEHICLES + 3 * iv
        oq, ov = rl[b], rl[b + 1]
        for i in range(3):
            qout[oq + i] = q0[oq + i] + scale * u[ov + i]
        _exp_right(q0, oq + 3, scale * u[ov + 3], scale * u[ov + 4], scale * u[ov + 5], qout, oq + 3)
        for k in range(rl[b + 2]):
            qout[oq + 7 + k] = q0[oq + 7 + k] + scale * u[ov + 6 + k]


@njit(cache=True, error_model="numpy")
def _stage_rates(u: Arr, scale: float, v: Arr, k_out: Arr, rl: NDArray[np.int64]) -> None:
    """k_out = the rate of the local coordinates at the stage where they are scale·u and the velocity is v:
    v itself, except each base rotation's J_r(scale·u)⁻¹ ω."""
    for i in range(v.shape[0]):
        k_out[i] = v[i]
    for iv in range(rl[RL_N]):
        o = rl[RL_VEHICLES + 3 * iv + 1] + 3
        k_out[o], k_out[o + 1], k_out[o + 2] = _dexpinv(scale * u[o], scale * u[o + 1], scale * u[o + 2],
                                                        v[o], v[o + 1], v[o + 2])


@njit(cache=True, error_model="numpy")
def rk4_stage(stage: int, acc: Arr, x: Arr, work: Arr, out: Arr, rl: NDArray[np.int64], dt: float) -> None:
    """RK4 bookkeeping after ABA call ``stage`` (1-4) returned ``acc``: the next call's configuration in row
    ``stage − 1`` of ``work`` and velocity in row ``stage + 2`` (first nv entries), and after the fourth the new
    plant configuration, velocity, ZYX output configuration and the first call's acceleration into ``out``.

    Runge-Kutta-Munthe-Kaas on the base quaternions (each stage's configuration is q0 ⊕ u for local coordinates
    u integrated with the rates J_r(u)⁻¹ ω, see :func:`_stage_rates`), plain RK4 on the vector-space coordinates
    (p, θ: q0 + u, rates v). ``work`` rows (11 × nq): 0-2 the stage configurations of calls 2-4; then in their
    first nv entries 3-5 the stage velocities v2-v4, 6-8 their local-coordinate rates k2-k4, 9-10 the
    accelerations of calls 2 and 3. ``rl``: the block offsets and the vehicles' (:data:`RL_VEHICLES`)."""
    nv = acc.shape[0]
    nq = rl[RL_NQ]
    q0 = x[rl[RL_QP]:rl[RL_QP] + nq]
    v0 = x[rl[RL_V]:rl[RL_V] + nv]
    half = 0.5 * dt
    if stage == 1:
        a1 = out[rl[RL_A]:rl[RL_A] + nv]
        for i in range(nv):
            a1[i] = acc[i]
            work[3, i] = v0[i] + half * acc[i]
        _retract(q0, v0, half, work[0], rl)  # k1 = v0
        _stage_rates(v0, half, work[3, :nv], work[6], rl)
    elif stage == 2:
        for i in range(nv):
            work[9, i] = acc[i]
            work[4, i] = v0[i] + half * acc[i]
        _retract(q0, work[6], half, work[1], rl)
        _stage_rates(work[6], half, work[4, :nv], work[7], rl)
    elif stage == 3:
        for i in range(nv):
            work[10, i] = acc[i]
            work[5, i] = v0[i] + dt * acc[i]
        _retract(q0, work[7], dt, work[2], rl)
        _stage_rates(work[7], dt, work[5, :nv], work[8], rl)
    else:
        sixth = dt / 6.0
        a1 = out[rl[RL_A]:rl[RL_A] + nv]
        vn = out[rl[RL_V]:rl[RL_V] + nv]
        u = work[3]  # v2 is spent: the scratch row of the combined local coordinates
        for i in range(nv):
            u[i] = v0[i] + 2.0 * work[6, i] + 2.0 * work[7, i] + work[8, i]
            vn[i] = v0[i] + sixth * (a1[i] + 2.0 * work[9, i] + 2.0 * work[10, i] + acc[i])
        qn = out[rl[RL_QP]:rl[RL_QP] + nq]
        _retract(q0, u, sixth, qn, rl)
        _zyx_output(qn, x, out, rl)


@njit(cache=True, error_model="numpy")
def quat_xyzw_to_zyx(qx: float, qy: float, qz: float, qw: float) -> tuple[float, float, float]:
    """(yaw, pitch, roll) of R = Rz(yaw) Ry(pitch) Rx(roll) (Pinocchio's SphericalZYX) for a unit quaternion;
    pitch in [−π/2, π/2]. At pitch ±π/2 only yaw ∓ roll is defined; atan2 picks a split."""
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r10 = 2.0 * (qx * qy + qw * qz)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    sp = -r20
    if sp > 1.0:
        sp = 1.0
    elif sp < -1.0:
        sp = -1.0
    return math.atan2(r10, r00), math.asin(sp), math.atan2(r21, r22)


@njit(cache=True, error_model="numpy")
def _unwrap(angle: float, prev: float) -> float:
    """``angle`` plus the multiple of 2π that puts it nearest ``prev`` (continuous output angles)."""
    two_pi = 2.0 * math.pi
    turns = (prev - angle) / two_pi + 0.5
    if not abs(turns) < 1e12:  # no (finite) previous angle to follow
        return angle
    return angle + two_pi * math.floor(turns)


@njit(cache=True, error_model="numpy")
def _zyx_output(qn: Arr, x: Arr, out: Arr, rl: NDArray[np.int64]) -> None:
    """The output configuration [p; yaw, pitch, roll; θ] (the controller model's coordinates, at the team's
    velocity offsets) of the plant configuration ``qn``, yaw and roll unwrapped against the previous one's."""
    qz = rl[RL_Q]
    for iv in range(rl[RL_N]):
        b = RL_VEHICLES + 3 * iv
        oq, ov = rl[b], rl[b + 1]
        for i in range(3):
            out[qz + ov + i] = qn[oq + i]
        yaw, pitch, roll = quat_xyzw_to_zyx(qn[oq + 3], qn[oq + 4], qn[oq + 5], qn[oq + 6])
        out[qz + ov + 3] = _unwrap(yaw, x[qz + ov + 3])
        out[qz + ov + 4] = pitch
        out[qz + ov + 5] = _unwrap(roll, x[qz + ov + 5])
        for k in range(rl[b + 2]):
            out[qz + ov + 6 + k] = qn[oq + 7 + k]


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
