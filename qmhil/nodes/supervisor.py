"""The supervisor's logic (layers 1-2): object behaviour design and optimal force distribution.

Transport-free: :class:`SupervisorLogic` holds parameters, :meth:`SupervisorLogic.step` maps the object's
measured state (mocap) and the time to one :class:`VehicleCommand` per vehicle plus an allocation report.
The same object runs in ``qmhil run`` (simulated clock) and in the ``qmhil supervisor`` process.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from qmhil.allocation.pyramid import PyramidAllocator
from qmhil.allocation.result import AllocationResult
from qmhil.allocation.socp import SocpAllocator
from qmhil.behavior import (
    AdaptiveParams,
    AdaptiveState,
    BehaviorParams,
    ImpedanceParams,
    ObjectBehavior,
    ObjectReference,
    build_trajectory,
    min_jerk,
)
from qmhil.config import Scenario
from qmhil.nodes.safety import GraspReading, SafetyState, descent_duration_s, descent_profile, safety_params, watch
from qmhil.rotations import cross3, quat_to_rot

__all__ = ["SupervisorLogic", "SupervisorState", "VehicleCommand", "ObjectEstimate", "build_trajectory"]

Arr = NDArray[np.float64]


@dataclass(frozen=True)
class ObjectEstimate:
    t_ns: int
    p_W: Arr
    v_W: Arr
    q_W_O: Arr
    omega_W: Arr


@dataclass(frozen=True)
class VehicleCommand:
    """Supervisor → agent i: desired contact force and the contact point's motion."""

    f_e_d_W: Arr
    p_o_W: Arr
    v_o_W: Arr
    a_o_W: Arr
    yaw_d_rad: float
    n_W: Arr  # inward contact normal
    p_ref_W: Arr  # contact point at the object's reference pose
    v_ref_W: Arr
    t_ns: int | None = None
    """Stamp of the object state it was computed from (shared clock); None: handed over directly, unstamped."""
    seq: int | None = None
    """The publisher's sequence number (the bus's), for the agent's input gate (qmhil/nodes/gate.py)."""
    mode: str = "grasp"
    """``grasp``: force control at the contact; ``free``: no contact, the end-effector tracks ``p_ref_W`` /
    ``v_ref_W`` (backing off, landing); ``idle``: landed, motors idle."""


@dataclass(frozen=True)
class SupervisorState:
    behavior: AdaptiveState
    last_forces_O_W: Arr  # last feasible allocation (N×3), reused when a solve fails
    safety: SafetyState


def _with_yaw_of(R: Arr, R_yaw: Arr) -> Arr:
    """``R`` turned about the world vertical so that its yaw (ZYX) is ``R_yaw``'s; its tilt is kept.

    The grasp geometry the team is commanded with (ours): the object's measured tilt, the reference's yaw.
    The agents hold their end-effectors at the reference pose's contact points (tangential impedance), so a
    desired force turned with the object's measured yaw would push along a line that misses the centre by
    ≈ r·Δψ: a torque along the turn, Σ f_n·r·Δψ, that let the objects turn away in the grasp (fig5: 35–65°
    over the run; fig4 and transport: a growing ~0.5 Hz yaw oscillation) until grasps slipped."""
    dpsi = math.atan2(R_yaw[1, 0], R_yaw[0, 0]) - math.atan2(R[1, 0], R[0, 0])
    c, s = math.cos(dpsi), math.sin(dpsi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R


class SupervisorLogic:
    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        o = sc.object
        b = sc.behavior
        m_nom = o.mass_kg if b.nominal_object_mass_kg is None else b.nominal_object_mass_kg
        inertia = np.eye(3) * 0.4 * m_nom * o.size_m[0] ** 2
        imp = ImpedanceParams(
            mass_kg=m_nom, inertia=inertia, K=np.diag(b.stiffness_N_per_m), D=np.diag(b.damping_Ns_per_m),
            alpha=b.alpha, gamma_rot=b.rot_damping_Nms, sigma_rot=b.rot_stiffness_Nm,
        )  # fmt: skip
        adaptive = None
        if b.mode == "adaptive":
            lam = b.adapt_lambda
            adaptive = AdaptiveParams(
                m_hat0=m_nom, m_min=b.adapt_mass_min_kg, m_max=b.adapt_mass_max_kg, Lambda=np.eye(3) * lam,
                K_s=np.diag(b.damping_Ns_per_m), Gamma=b.adapt_gain if b.adapt else 0.0, alpha=b.alpha,
            )  # fmt: skip
        self.behavior = ObjectBehavior(BehaviorParams(mode=b.mode, impedance=imp, adaptive=adaptive))
        self.trajectory = build_trajectory(b.trajectory, np.asarray(o.initial_position_W_m, dtype=float))
        self.n = len(sc.vehicles)
        self.allocator = self._make_allocator(self.n)
        # the allocators of the teams left after agents are lost, built on first use (redistribution)
        self._subset_allocators: dict[tuple[int, ...], PyramidAllocator | SocpAllocator] = {}
        self.grasp_O = np.array([v.grasp_point_O_m for v in sc.vehicles], dtype=float)
        nrm = np.array([v.grasp_normal_O for v in sc.vehicles], dtype=float)
        self.normal_O = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
        self.fn_max = np.full(self.n, sc.allocation.fn_max_N)
        self.dt_s = 1.0 / sc.rates.supervisor_hz
        # yaw of each vehicle: facing the object along the horizontal inward normal
        self.yaw_d = np.array([np.arctan2(n[1], n[0]) for n in self.normal_O])
        self.safety = safety_params(sc)

    def _make_allocator(self, n: int) -> PyramidAllocator | SocpAllocator:
        a, mu = self.sc.allocation, self.sc.object.mu
        if a.method == "osqp":
            return PyramidAllocator(n, mu, a.alpha_s, a.alpha_n, slip_margin=a.slip_margin, fn_min=a.fn_min_N,
                                    pyramid_facets=a.pyramid_facets)
        return SocpAllocator(n, mu, a.alpha_s, a.alpha_n, slip_margin=a.slip_margin, fn_min=a.fn_min_N)

    def _allocate(self, wrench: Arr, pts: Arr, normals: Arr, com: Arr, active: Sequence[bool] | None
                  ) -> AllocationResult:
        """The wrench over the active contacts only; a lost vehicle's contact carries nothing."""
        if active is None or all(active):
            return self.allocator.solve(wrench, pts, normals, com, self.fn_max)
        idx = tuple(i for i, a in enumerate(active) if a)
        if len(idx) < 2:  # one grasp (or none) cannot hold the object against its weight
            z = np.zeros(self.n)
            return AllocationResult(np.zeros((self.n, 3)), z, np.zeros((self.n, 2)), False,
                                    float(np.linalg.norm(wrench)), 0.0, "infeasible", "wrench", z, 0)
        alloc = self._subset_allocators.get(idx)
        if alloc is None:
            alloc = self._subset_allocators[idx] = self._make_allocator(len(idx))
        sel = list(idx)
        sub = alloc.solve(wrench, pts[sel], normals[sel], com, self.fn_max[sel])

        def full(x: Arr) -> Arr:
            out = np.zeros((self.n, *x.shape[1:]))
            out[sel] = x
            return out

        return replace(sub, forces_W=full(sub.forces_W), f_n=full(sub.f_n), f_s=full(sub.f_s),
                       friction_margin=full(sub.friction_margin))

    def init_state(self) -> SupervisorState:
        return SupervisorState(self.behavior.init_state(), np.zeros((self.n, 3)), SafetyState.initial(self.n))

    def reference(self, t_s: float, safety: SafetyState | None = None) -> ObjectReference:
        """The task's reference, or, once the safety watch has stopped the task, the hold or set-down one."""
        ref = self.trajectory(t_s)
        if safety is None or safety.mode == "track" or safety.hold_p_W is None:
            return ref
        p = np.array(safety.hold_p_W)
        v, a = np.zeros(3), np.zeros(3)
        if safety.mode != "hold":
            t_sd = t_s - safety.t_mode_s if safety.mode == "set_down" else math.inf
            z, vz, az = descent_profile(p[2], self.safety.rest_z_W_m, t_sd, self.safety.set_down_speed_m_s)
            p[2], v[2], a[2] = z, vz, az
        return ObjectReference(p, v, a, ref.q_W_O, np.zeros(3))

    def step(self, st: SupervisorState, t_s: float, obj: ObjectEstimate, f_ext_W: Arr | None = None,
             active: Sequence[bool] | None = None, readings: Sequence[GraspReading] | None = None
             ) -> tuple[SupervisorState, list[VehicleCommand], AllocationResult, ObjectReference, Arr]:
        """One tick. ``active`` (per vehicle, default all): agents still alive; the wrench is redistributed
        over those (DESIGN §6), and ``AllocationResult.feasible`` False then says the rest cannot hold it.
        ``readings`` (per vehicle): what the agents measure, for the grasp watch (:mod:`qmhil.nodes.safety`);
        without them only liveliness (``active``) and the object's own tracking are watched."""
        sf = st.safety
        ref = self.reference(t_s, sf)
        grasping = [not lost and (active is None or bool(active[i])) for i, lost in enumerate(sf.lost)]
        bstate, wrench = self.behavior.step(st.behavior, ref, obj, f_ext_W, self.dt_s)
        R_o = quat_to_rot(obj.q_W_O)
        R_d = quat_to_rot(ref.q_W_O)
        R_g = _with_yaw_of(R_o, R_d) if self.sc.allocation.contact_yaw == "reference" else R_o
        r = self.grasp_O @ R_g.T  # contact offsets in the world
        pts = obj.p_W + r
        normals = self.normal_O @ R_g.T
        res = self._allocate(wrench, pts, normals, obj.p_W, None if all(grasping) else grasping)
        if res.feasible:
            forces = res.forces_W
        else:
            forces = st.last_forces_O_W.copy()
            forces[[i for i, g in enumerate(grasping) if not g]] = 0.0
        if sf.mode == "release":  # the object rests: the squeeze ramps out
            forces = forces * max(0.0, 1.0 - (t_s - sf.t_mode_s) / self.safety.release_s)
        r_ref = self.grasp_O @ R_d.T
        # anchor of the agents' tangential impedance: the reference pose, but never more than
        # tangent_anchor_max_m from the measured object (an object blocked by the world must not be
        # squeezed by springs pulling toward where it cannot go)
        dp = ref.p_W - obj.p_W
        dmax = self.sc.agent.tangent_anchor_max_m
        ndp = float(np.linalg.norm(dp))
        if ndp > dmax:
            p_anchor, v_anchor = obj.p_W + dp * (dmax / ndp), obj.v_W
        else:
            p_anchor, v_anchor = ref.p_W, ref.v_W
        cmds = []
        for i in range(self.n):
            if sf.lost[i]:
                cmds.append(self._free_command(sf, i, t_s))
                continue
            v_c = obj.v_W + cross3(obj.omega_W, r[i])
            cmds.append(VehicleCommand(-forces[i], pts[i], v_c, ref.a_W, float(self.yaw_d[i]), normals[i],
                                       p_anchor + r_ref[i], v_anchor + cross3(ref.omega_W, r_ref[i])))
        dR = R_d.T @ R_o
        turn = math.acos(max(-1.0, min(1.0, (float(np.trace(dR)) - 1.0) / 2.0)))
        if readings is None:
            readings = [GraspReading(None, None, True if active is None else bool(active[i])) for i in range(self.n)]
        nsf = watch(sf, self.safety, t_s, readings, normals, pts, obj.p_W, ref.p_W, turn)
        return SupervisorState(bstate, forces, nsf), cmds, res, ref, wrench

    def _free_command(self, sf: SafetyState, i: int, t_s: float) -> VehicleCommand:
        """Vehicle ``i`` off the object: back off along the outward normal, hold, descend, idle (see
        :mod:`qmhil.nodes.safety`)."""
        prm = self.safety
        p0 = np.array(sf.p_lost_W[i])
        n_in = np.array(sf.n_lost_W[i])
        t0 = sf.t_lost_s[i] or 0.0
        dt = t_s - t0
        zero = np.zeros(3)
        back = p0 - prm.backoff_m * n_in
        z_land = prm.ground_z_W_m - prm.land_clearance_m
        t_land = descent_duration_s(back[2], z_land, prm.land_speed_m_s)
        if dt < prm.hold_s:  # back off (minimum jerk over the hold time)
            w, wd, _ = min_jerk(dt / prm.hold_s)
            p, v = p0 + (back - p0) * w, (back - p0) * (wd / prm.hold_s)
            mode = "free"
        elif dt < 2 * prm.hold_s + t_land:
            z, vz, _ = descent_profile(back[2], z_land, dt - 2 * prm.hold_s, prm.land_speed_m_s)
            p, v = np.array([back[0], back[1], z]), np.array([0.0, 0.0, vz])
            mode = "free"
        else:
            p, v = np.array([back[0], back[1], z_land]), zero
            mode = "idle"
        return VehicleCommand(zero, p, zero, zero, float(self.yaw_d[i]), zero, p, v, mode=mode)
