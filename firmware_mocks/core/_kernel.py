"""The mock flight core's flight law, compiled (numba; ``NUMBA_DISABLE_JIT=1`` runs the same code as Python).

:func:`rate_setpoint` (the attitude P law) and :func:`rate_pid` (the rate PID with its anti-windup) are the
one implementation of the attitude and rate loops: :mod:`firmware_mocks.core.attitude`'s functions call them.
:func:`control_step` is a whole control step in one call, as the mock runs it: collective thrust, rate setpoint
(or a clipped body-rate setpoint), rate PID, then the mixer's exact allocation (:func:`mix_feasible`, which
:func:`firmware_mocks.core.mixer.mix` calls too) and the mock's output clip of the motor commands. A request
the mixer cannot meet exactly (its prioritised, saturated path) is left to the Python
:func:`~firmware_mocks.core.mixer.mix`: :func:`control_step` then returns :data:`MIX_IN_PYTHON` with the torque
and collective computed. Compiled code is cached on disk (``cache=True``): a process compiles once per machine,
then loads.

Memory vector ``mem`` (:data:`M_*`): rate integrator (3), previous body rate (3), filtered angular
acceleration (3), initialised flag, the mixer's saturation flag of the previous step. Parameter vector
``prm`` (:data:`P_*`, :attr:`firmware_mocks.core.attitude.AttitudeParams.kernel_params`). Output vector ``out``
(:data:`O_*`, then the rotor thrusts and motor commands of the n rotors).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numpy.typing import NDArray

Arr = NDArray[np.float64]

M_INT, M_OMEGA_PREV, M_OMEGA_DOT, M_INIT, M_SAT = 0, 3, 6, 9, 10
M_SIZE = 11
(P_K_ATT, P_MAX_RATE, P_KP, P_KI, P_KD, P_INT_LIM, P_J) = 0, 3, 6, 9, 12, 15, 18
P_YAW_WEIGHT, P_D_LPF_HZ = 27, 28
P_SIZE = 29
O_RATE_SP, O_TORQUE, O_THRUST_N = 0, 3, 6
O_ROTORS = 7
"""Rotor thrusts N (n), then motor commands (n), then the clipped commands sent to the motors (n)."""

DONE = 0
MIX_IN_PYTHON = 1

_F8 = types.float64
_A1 = types.Array(types.float64, 1, "C")
_A2 = types.Array(types.float64, 2, "C")


def out_size(n_rotors: int) -> int:
    return O_ROTORS + 3 * n_rotors


@njit(cache=True, error_model="numpy")
def _clip(x: float, lim: float) -> float:
    """``attitude._clip``: np.clip(x, -lim, lim) on one float (NaN passes)."""
    x = -lim if x < -lim else x
    return lim if x > lim else x


@njit(cache=True, error_model="numpy")
def _mul(aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float
         ) -> tuple[float, float, float, float]:
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@njit(cache=True, error_model="numpy")
def rate_setpoint(q: Arr, qd: Arr, yaw_rate_ff: float, prm: Arr, rate: Arr) -> None:
    """The attitude P law into ``rate`` (rad/s, body FRD), steering attitude ``q`` to ``qd`` (both body → world,
    w x y z): the reduced (thrust-axis) attitude first, then the yaw error scaled by the yaw weight, P gains
    ``2 k`` on the error quaternion's vector part, the world-down yaw-rate feed-forward (NaN: none), the rate
    limits. Zeros for a zero or non-finite quaternion (never an exception in the loop)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    dw, dx, dy, dz = qd[0], qd[1], qd[2], qd[3]
    nd = math.sqrt(dw * dw + dx * dx + dy * dy + dz * dz)
    if not math.isfinite(n) or n < 1e-12 or not math.isfinite(nd) or nd < 1e-12:
        rate[0] = 0.0
        rate[1] = 0.0
        rate[2] = 0.0
        return
    w, x, y, z = w / n, x / n, y / n, z / n
    dw, dx, dy, dz = dw / nd, dx / nd, dy / nd, dz / nd
    u0, u1, u2 = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
    v0, v1, v2 = 2 * (dx * dz + dw * dy), 2 * (dy * dz - dw * dx), 1 - 2 * (dx * dx + dy * dy)
    c = u0 * v0 + u1 * v1 + u2 * v2
    if c < -1.0 + 1e-9:
        rw, rx, ry, rz = dw, dx, dy, dz
    else:
        t0, t1, t2, t3 = 1.0 + c, u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
        nt = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2 + t3 * t3)
        rw, rx, ry, rz = _mul(t0 / nt, t1 / nt, t2 / nt, t3 / nt, w, x, y, z)
    mw, mx, my, mz = _mul(rw, -rx, -ry, -rz, dw, dx, dy, dz)
    if mw < 0.0:
        mw, mz = -mw, -mz
    h = 0.5 * (prm[P_YAW_WEIGHT] * (2.0 * math.atan2(mz, mw)))
    gw, gx, gy, gz = _mul(rw, rx, ry, rz, math.cos(h), 0.0, 0.0, math.sin(h))
    ew, ex, ey, ez = _mul(w, -x, -y, -z, gw, gx, gy, gz)
    if ew < 0.0:
        ex, ey, ez = -ex, -ey, -ez
    r0 = 2.0 * prm[P_K_ATT] * ex
    r1 = 2.0 * prm[P_K_ATT + 1] * ey
    r2 = 2.0 * prm[P_K_ATT + 2] * ez
    if math.isfinite(yaw_rate_ff):
        r0 = r0 + (2 * (x * z - w * y)) * yaw_rate_ff
        r1 = r1 + (2 * (y * z + w * x)) * yaw_rate_ff
        r2 = r2 + (1 - 2 * (x * x + y * y)) * yaw_rate_ff
    rate[0] = _clip(r0, prm[P_MAX_RATE])
    rate[1] = _clip(r1, prm[P_MAX_RATE + 1])
    rate[2] = _clip(r2, prm[P_MAX_RATE + 2])


@njit(cache=True, error_model="numpy")
def rate_pid(omega: Arr, rate: Arr, dt_s: float, mem: Arr, prm: Arr, torque: Arr) -> None:
    """One rate-PID step into ``torque`` (N·m, body FRD): P on the rate error, I with its clamp and, while the
    mixer's flag ``mem[M_SAT]`` is set, no integrator growth (anti-windup), D on the low-passed measured angular
    acceleration (none on the first step), times the inertia. Updates the rate-loop part of ``mem`` in place.
    Non-finite inputs or ``dt_s <= 0``: zero torque, ``mem`` untouched."""
    o0, o1, o2 = omega[0], omega[1], omega[2]
    r0, r1, r2 = rate[0], rate[1], rate[2]
    if not (math.isfinite(o0) and math.isfinite(o1) and math.isfinite(o2) and math.isfinite(r0)
            and math.isfinite(r1) and math.isfinite(r2) and math.isfinite(dt_s) and dt_s > 0):
        t0 = t1 = t2 = 0.0
    else:
        e0, e1, e2 = r0 - o0, r1 - o1, r2 - o2
        if mem[M_INIT] != 0.0:
            alpha = dt_s / (dt_s + 1.0 / (2.0 * math.pi * prm[P_D_LPF_HZ]))
            p0, p1, p2 = mem[M_OMEGA_PREV], mem[M_OMEGA_PREV + 1], mem[M_OMEGA_PREV + 2]
            f0, f1, f2 = mem[M_OMEGA_DOT], mem[M_OMEGA_DOT + 1], mem[M_OMEGA_DOT + 2]
            d0 = f0 + alpha * ((o0 - p0) / dt_s - f0)
            d1 = f1 + alpha * ((o1 - p1) / dt_s - f1)
            d2 = f2 + alpha * ((o2 - p2) / dt_s - f2)
        else:
            d0 = d1 = d2 = 0.0
        io0, io1, io2 = mem[M_INT], mem[M_INT + 1], mem[M_INT + 2]
        i0 = io0 + prm[P_KI] * e0 * dt_s
        i1 = io1 + prm[P_KI + 1] * e1 * dt_s
        i2 = io2 + prm[P_KI + 2] * e2 * dt_s
        if mem[M_SAT] != 0.0:
            i0 = i0 if abs(i0) < abs(io0) else io0
            i1 = i1 if abs(i1) < abs(io1) else io1
            i2 = i2 if abs(i2) < abs(io2) else io2
        i0 = _clip(i0, prm[P_INT_LIM])
        i1 = _clip(i1, prm[P_INT_LIM + 1])
        i2 = _clip(i2, prm[P_INT_LIM + 2])
        a0 = prm[P_KP] * e0 + i0 - prm[P_KD] * d0
        a1 = prm[P_KP + 1] * e1 + i1 - prm[P_KD + 1] * d1
        a2 = prm[P_KP + 2] * e2 + i2 - prm[P_KD + 2] * d2
        j = P_J
        t0 = prm[j] * a0 + prm[j + 1] * a1 + prm[j + 2] * a2
        t1 = prm[j + 3] * a0 + prm[j + 4] * a1 + prm[j + 5] * a2
        t2 = prm[j + 6] * a0 + prm[j + 7] * a1 + prm[j + 8] * a2
        mem[M_INT], mem[M_INT + 1], mem[M_INT + 2] = i0, i1, i2
        mem[M_OMEGA_PREV], mem[M_OMEGA_PREV + 1], mem[M_OMEGA_PREV + 2] = o0, o1, o2
        mem[M_OMEGA_DOT], mem[M_OMEGA_DOT + 1], mem[M_OMEGA_DOT + 2] = d0, d1, d2
        mem[M_INIT] = 1.0
    torque[0], torque[1], torque[2] = t0, t1, t2


@njit(cache=True, error_model="numpy")
def mix_feasible(thrust: float, t0: float, t1: float, t2: float, rows: Arr, f_max: Arr, curve: Arr, thr: Arr,
                 cmd: Arr) -> bool:
    """The mixer's exact allocation of a collective ``thrust`` (N) and body torque (N·m): rotor thrusts
    ``rows @ (thrust, t0, t1, t2)`` into ``thr`` and their motor commands (the thrust curve inverted) into
    ``cmd``, True; False (``cmd`` unwritten) when the collective is negative or a rotor leaves [0, f_max], which
    is :func:`firmware_mocks.core.mixer.mix`'s prioritised path. Finite inputs only."""
    n = f_max.shape[0]
    feasible = thrust >= 0.0
    for i in range(n):
        x = (rows[i, 1] * t0 + rows[i, 2] * t1) + thrust * rows[i, 0] + rows[i, 3] * t2
        thr[i] = x
        if not (0.0 <= x <= f_max[i]):
            feasible = False
    if not feasible:
        return False
    for i in range(n):
        f = thr[i] / f_max[i]
        f = 0.0 if f < 0.0 else f
        f = 1.0 if f > 1.0 else f
        a = curve[i]
        b = 1.0 - a
        den = b + math.sqrt(b * b + 4.0 * a * f)
        u = 2.0 * f / den if den > 0.0 else 0.0
        u = 0.0 if u < 0.0 else u
        cmd[i] = 1.0 if u > 1.0 else u
    return True


@njit(cache=True, error_model="numpy")
def control_step(q: Arr, omega: Arr, sp: Arr, use_rate: bool, yaw_rate_ff: float, thrust_norm: float,
                 dt_s: float, mem: Arr, prm: Arr, rows: Arr, f_max: Arr, curve: Arr, out: Arr) -> int:
    """One ``controller_step`` + the mock's output clip; updates ``mem`` in place, writes ``out``.

    ``sp``: the attitude setpoint q_sp (4) or, with ``use_rate``, the body-rate setpoint (first 3).
    ``rows``: the pseudo-inverse of the allocation matrix (n × 4). Returns :data:`DONE`, or
    :data:`MIX_IN_PYTHON` when the mixer's saturated path is needed: then ``mem`` holds the new rate-loop
    memory (not the saturation flag) and ``out`` the rate setpoint, torque and collective only."""
    n = f_max.shape[0]
    # collective thrust, N (thrust_norm_to_newtons; 0 for a non-finite request)
    thrust = 0.0
    if math.isfinite(thrust_norm):
        uf = 0.0 if thrust_norm < 0.0 else thrust_norm
        uf = 1.0 if uf > 1.0 else uf
        for i in range(n):
            a = curve[i]
            thrust = thrust + f_max[i] * (a * uf * uf + (1.0 - a) * uf)
    out[O_THRUST_N] = thrust
    rate = out[O_RATE_SP:O_RATE_SP + 3]
    if use_rate:
        for k in range(3):
            lim = prm[P_MAX_RATE + k]
            r = sp[k]
            if r < -lim:
                r = -lim
            if r > lim:
                r = lim
            rate[k] = r
    else:
        rate_setpoint(q, sp, yaw_rate_ff, prm, rate)
    rate_pid(omega, rate, dt_s, mem, prm, out[O_TORQUE:O_TORQUE + 3])
    t0, t1, t2 = out[O_TORQUE], out[O_TORQUE + 1], out[O_TORQUE + 2]
    # mixer (mix): non-finite → zeros, saturated; feasible → exact; otherwise the Python priorities
    thr = out[O_ROTORS:O_ROTORS + n]
    cmd = out[O_ROTORS + n:O_ROTORS + 2 * n]
    if not (math.isfinite(thrust) and math.isfinite(t0) and math.isfinite(t1) and math.isfinite(t2)):
        for i in range(n):
            thr[i] = 0.0
            cmd[i] = 0.0
        saturated = True
    elif mix_feasible(thrust, t0, t1, t2, rows, f_max, curve, thr, cmd):
        saturated = False
    else:
        return MIX_IN_PYTHON
    mem[M_SAT] = 1.0 if saturated else 0.0
    clip_commands(out, n)
    return DONE


@njit(cache=True, error_model="numpy")
def clip_commands(out: Arr, n: int) -> None:
    """The mock's motor output: NaN → 0, clipped to [0, 1] with np.clip's comparisons (−0.0 stays)."""
    for i in range(n):
        x = out[O_ROTORS + n + i]
        out[O_ROTORS + 2 * n + i] = 0.0 if x != x else (0.0 if x < 0.0 else (1.0 if x > 1.0 else x))


_SIGNATURES = (
    (rate_setpoint, (_A1, _A1, _F8, _A1, _A1)),
    (rate_pid, (_A1, _A1, _F8, _A1, _A1, _A1)),
    (mix_feasible, (_F8, _F8, _F8, _F8, _A2, _A1, _A1, _A1, _A1)),
    (control_step, (_A1, _A1, _A1, types.boolean, _F8, _F8, _F8, _A1, _A1, _A2, _A1, _A1, _A1)),
    (clip_commands, (_A1, types.intp)),
)


def load_kernels() -> None:
    """Load the control step's machine code from numba's on-disk cache, compiling it if the cache has none
    (seconds, once per machine); later calls return at once. The mock calls this when it is built. The
    arrays it passes are C-contiguous float64, the signatures compiled here."""
    for fn, sig in _SIGNATURES:
        compile_signature = getattr(fn, "compile", None)  # absent with NUMBA_DISABLE_JIT=1
        if compile_signature is not None and not fn.signatures:
            compile_signature(sig)
