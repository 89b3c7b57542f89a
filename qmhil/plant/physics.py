"""The SITL plant: N quadrotor-manipulators, one grasped rigid object and the environment (DESIGN §3).

Per vehicle: Pinocchio forward dynamics (ABA) of base + arm under rotor thrusts/torques (first-order motor
lag), arm joint torques (limits, viscous friction), gravity and the grasp contact. The object is a 6-DOF
rigid body. Each grasp is a point contact with the stiffness model (11), f_e = −K_o(p_e − p_o,i) plus a
little damping, unilateral (it never pulls), with Coulomb stick/slip against μ: when the tangential force
would exceed μ f_n the contact's anchor slides (a *slip event*). The environment (ground, blocks) are stiff
penalty contacts with regularised Coulomb friction. Semi-implicit Euler at the plant rate.

:class:`Plant` holds parameters only; :class:`PlantState` goes in and a new one comes out of :meth:`Plant.step`.
Sensors are read with :meth:`Plant.sense` using the caller's seeded ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from qmhil.config import Scenario, VehicleConfig
from qmhil.model.qm import BASE_JOINT, QMModel, build_qm_model
from qmhil.model.rotors import RotorLayout, command_to_thrust, rotor_layout
from qmhil.rotations import cross3, quat_mul, quat_to_rot, rot_to_quat, vec_norm

__all__ = [
    "Plant",
    "PlantState",
    "VehicleState",
    "ObjectState",
    "ContactState",
    "VehicleSensors",
    "ObjectMocap",
    "arm_ik",
    "initial_configuration",
    "state_is_sane",
]

Arr = NDArray[np.float64]

_JOINT_LIMIT_STIFFNESS = 200.0  # N·m/rad beyond a joint limit
_JOINT_LIMIT_DAMPING = 5.0
_ENV_SLIP_VEL = 0.005  # m/s, regularisation of environment Coulomb friction


@dataclass(frozen=True)
class VehicleState:
    q: Arr  # Pinocchio configuration [p_WB; yaw, pitch, roll; θ]
    v: Arr  # its rate
    rotor_thrust_N: Arr  # (4,) actual (lagged) rotor thrusts
    a: Arr  # last generalized acceleration (for the accelerometer)


@dataclass(frozen=True)
class ObjectState:
    p_W: Arr
    v_W: Arr
    q_WO: Arr  # (w, x, y, z)
    omega_O: Arr  # body-frame angular velocity
    mass_kg: float
    a_W: Arr


@dataclass(frozen=True)
class ContactState:
    anchor_O: Arr  # the undeformed contact point on the object (object frame); moves when slipping
    engaged: bool
    slipping: bool
    f_e_W: Arr  # force the object applies to the end-effector (world)
    f_n_N: float  # normal force on the object (≥ 0)
    f_t_N: float  # tangential force magnitude
    margin_N: float  # μ f_n − |f_t|


@dataclass(frozen=True)
class PlantState:
    t_ns: int
    vehicles: tuple[VehicleState, ...]
    object: ObjectState
    contacts: tuple[ContactState, ...]
    f_env_W: Arr  # total environment force on the object
    env_in_contact: bool
    slip_events: int = 0
    contact_losses: int = 0
    faults_applied: int = 0


@dataclass(frozen=True)
class VehicleSensors:
    """What vehicle i's devices report (noisy): autopilot sensors and the companion's devices."""

    t_ns: int
    q_WB: Arr  # attitude (w, x, y, z)
    omega_B: Arr  # gyro, rad/s
    accel_B: Arr  # specific force, m/s²
    p_WB: Arr  # position NED
    v_WB: Arr  # velocity NED
    theta: Arr  # joint angles
    theta_dot: Arr
    ft_S: Arr  # F/T reading in the end-effector frame: force of the object on the end-effector, N


@dataclass(frozen=True)
class ObjectMocap:
    t_ns: int
    p_W: Arr
    v_W: Arr
    q_WO: Arr
    omega_W: Arr


@dataclass(frozen=True)
class _Vehicle:
    cfg: VehicleConfig
    qm: QMModel
    rotors: RotorLayout
    grasp_O: Arr
    normal_O: Arr
    fext: pin.StdVec_Force = field(repr=False)
    # per-link constants of the joint-torque model, as Python floats (the loop runs every step)
    links: tuple[tuple[float, float, float, float], ...] = ()  # (torque limit, viscous, lower, upper)
    lag_alpha: float = 0.0  # motor lag factor 1 − exp(−dt/τ) at the plant rate


class Plant:
    """Physics of one scenario. Construct once; :meth:`step` is a function of (state, inputs)."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.dt_s = 1.0 / scenario.rates.plant_hz
        self.dt_ns = round(1e9 / scenario.rates.plant_hz)
        vs = []
        for v in scenario.vehicles:
            qm = build_qm_model(v)
            n = np.asarray(v.grasp_normal_O, dtype=float)
            fext = pin.StdVec_Force()
            for _ in range(qm.model.njoints):
                fext.append(pin.Force.Zero())
            lay = rotor_layout(v.rotors)
            links = tuple((float(lk.torque_limit_Nm), float(lk.viscous_friction_Nms), float(lk.lower_rad),
                           float(lk.upper_rad)) for lk in v.links)
            alpha = 1.0 - math.exp(-self.dt_s / lay.time_constant_s)
            vs.append(_Vehicle(v, qm, lay, np.asarray(v.grasp_point_O_m, float), n / np.linalg.norm(n), fext,
                               links, alpha))
        self.vehicles: tuple[_Vehicle, ...] = tuple(vs)
        o = scenario.object
        self.object_inertia = _object_inertia(o.shape, o.size_m, o.mass_kg, o.inertia_kgm2)
        self.object_inertia_inv = np.linalg.inv(self.object_inertia)
        self.k_o = o.contact_stiffness_N_per_m
        self.d_o = o.contact_damping_Ns_per_m
        self.mu = o.mu
        self._env_points_O = _env_points(o.shape, o.size_m)
        self._env_radius = o.size_m[0] if o.shape == "sphere" else 0.0
        self._gravity = np.array([0.0, 0.0, 9.81])
        self._noise = self._noise_layout()

    # ------------------------------------------------------------------------------------- initial
    def initial_state(self, preload_forces_O: Arr | None = None) -> PlantState:
        """Trimmed start: object at rest, each end-effector pressed into its grasp point.

        ``preload_forces_O`` (N×3): the force each contact applies to the object at t = 0 (from the
        allocator); the end-effector starts at the deformation that produces it.
        """
        o = self.sc.object
        p_o = np.asarray(o.initial_position_W_m, dtype=float)
        vehicles, contacts = [], []
        for i, veh in enumerate(self.vehicles):
            f0 = np.zeros(3) if preload_forces_O is None else np.asarray(preload_forces_O[i])
            q0 = initial_configuration(veh.cfg, veh.qm, p_o + veh.grasp_O + f0 / self.k_o, veh.normal_O)
            nv = veh.qm.nv
            hover = veh.qm.mass_kg * 9.81 / 4.0
            vehicles.append(VehicleState(q0, np.zeros(nv), np.full(4, hover), np.zeros(nv)))
            contacts.append(ContactState(veh.grasp_O.copy(), True, False, -f0, float(f0 @ veh.normal_O),
                                         0.0, 0.0))
        obj = ObjectState(p_o, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), o.mass_kg, np.zeros(3))
        return PlantState(0, tuple(vehicles), obj, tuple(contacts), np.zeros(3), False)

    # ------------------------------------------------------------------------------------- step
    def step(self, s: PlantState, motor_cmd: Arr, joint_torque: Arr) -> PlantState:
        """Advance one plant period. ``motor_cmd`` (N×4) in [0, 1], ``joint_torque`` (N×m) N·m."""
        dt = self.dt_s
        obj = s.object
        mass = obj.mass_kg
        faults_applied = s.faults_applied
        t_next = s.t_ns + self.dt_ns
        for k, f in enumerate(self.sc.faults):
            if k >= faults_applied and f.kind == "add_mass" and t_next >= round(f.t_s * 1e9):
                mass += f.mass_kg
                faults_applied = k + 1
        R_o = quat_to_rot(obj.q_WO)
        omega_W = R_o @ obj.omega_O
        f_obj = np.zeros(3)
        tau_obj = np.zeros(3)
        new_contacts = []
        slip_events, losses = s.slip_events, s.contact_losses
        ee = []
        for veh, vs in zip(self.vehicles, s.vehicles, strict=True):
            model, data = veh.qm.model, veh.qm.data
            pin.forwardKinematics(model, data, vs.q, vs.v)
            pin.updateFramePlacement(model, data, veh.qm.ee_frame)
            p_e = np.array(data.oMf[veh.qm.ee_frame].translation)
            v_e = np.array(pin.getFrameVelocity(model, data, veh.qm.ee_frame,
                                                pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).linear)
            ee.append((p_e, v_e))
        for i, (veh, c) in enumerate(zip(self.vehicles, s.contacts, strict=True)):
            p_e, v_e = ee[i]
            c_new = self._grasp_contact(c, veh.normal_O, p_e, v_e, obj.p_W, obj.v_W, R_o, omega_W)
            if c.engaged and not c_new.engaged:
                losses += 1
            if c_new.slipping and not c.slipping:
                slip_events += 1
            new_contacts.append(c_new)
            f_o = -c_new.f_e_W
            r = R_o @ c_new.anchor_O
            f_obj += f_o
            tau_obj += cross3(r, f_o)
        f_env, tau_env, in_env = self._environment(obj.p_W, obj.v_W, R_o, omega_W)
        # object: semi-implicit Euler
        a_o = self._gravity + (f_obj + f_env) / mass
        v_o = obj.v_W + a_o * dt
        p_o = obj.p_W + v_o * dt
        tau_B = R_o.T @ (tau_obj + tau_env)
        I_o = self.object_inertia
        w = obj.omega_O
        w_dot = self.object_inertia_inv @ (tau_B - cross3(w, I_o @ w))
        w_new = w + w_dot * dt
        q_o = _quat_integrate(obj.q_WO, w_new, dt)
        new_obj = ObjectState(p_o, v_o, q_o, w_new, mass, a_o)
        # vehicles
        new_vehicles = []
        for i, (veh, vs) in enumerate(zip(self.vehicles, s.vehicles, strict=True)):
            new_vehicles.append(
                self._vehicle_step(veh, vs, motor_cmd[i], joint_torque[i], new_contacts[i].f_e_W, ee[i][0])
            )
        return PlantState(t_next, tuple(new_vehicles), new_obj, tuple(new_contacts), f_env + 0.0,
                          in_env, slip_events, losses, faults_applied)

    def _vehicle_step(self, veh: _Vehicle, vs: VehicleState, u: Arr, tau_arm: Arr, f_e_W: Arr,
                      p_e: Arr) -> VehicleState:
        dt = self.dt_s
        model, data = veh.qm.model, veh.qm.data
        lay = veh.rotors
        target = command_to_thrust(np.where(np.isfinite(u), u, 0.0), lay)
        thrust = vs.rotor_thrust_N + veh.lag_alpha * (target - vs.rotor_thrust_N)
        w = lay.wrench(thrust)
        fext = veh.fext
        fext[BASE_JOINT] = pin.Force(np.array([0.0, 0.0, -w[0]]), w[1:4].copy())
        j = veh.qm.ee_joint
        oMj = data.oMi[j]
        R_j = oMj.rotation
        f_loc = R_j.T @ f_e_W
        r_loc = R_j.T @ (p_e - oMj.translation)
        fext[j] = pin.Force(f_loc, cross3(r_loc, f_loc))
        tau = np.zeros(model.nv)
        theta = vs.q[6:].tolist()
        theta_dot = vs.v[6:].tolist()
        tau_in = tau_arm.tolist()
        for k, (lim, visc, lower, upper) in enumerate(veh.links):
            t_in = tau_in[k]
            t_k = min(max(t_in, -lim), lim) if math.isfinite(t_in) else 0.0
            t_k -= visc * theta_dot[k]
            if theta[k] > upper:
                t_k -= _JOINT_LIMIT_STIFFNESS * (theta[k] - upper) + _JOINT_LIMIT_DAMPING * theta_dot[k]
            elif theta[k] < lower:
                t_k -= _JOINT_LIMIT_STIFFNESS * (theta[k] - lower) + _JOINT_LIMIT_DAMPING * theta_dot[k]
            tau[6 + k] = t_k
        # RK4 with the inputs held over the period; every joint here is a vector-space joint
        # (translation, ZYX angles, revolute), so q integrates as q + v dt. (pin.aba returns a new
        # array each call, so its results are kept without copying.)
        aba = pin.aba
        half = 0.5 * dt
        q0, v0 = vs.q, vs.v
        a1 = aba(model, data, q0, v0, tau, fext)
        v2 = v0 + half * a1
        a2 = aba(model, data, q0 + half * v0, v2, tau, fext)
        v3 = v0 + half * a2
        a3 = aba(model, data, q0 + half * v2, v3, tau, fext)
        v4 = v0 + dt * a3
        a4 = aba(model, data, q0 + dt * v3, v4, tau, fext)
        sixth = dt / 6.0
        q_new = q0 + sixth * (v0 + 2.0 * v2 + 2.0 * v3 + v4)
        v_new = v0 + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return VehicleState(q_new, v_new, thrust, a1)

    def _grasp_contact(self, c: ContactState, n_O: Arr, p_e: Arr, v_e: Arr, p_o: Arr, v_o: Arr, R_o: Arr,
                       omega_W: Arr) -> ContactState:
        """Unilateral stiffness contact with Coulomb stick/slip at one grasp."""
        n_W = R_o @ n_O
        anchor_O = c.anchor_O
        r = R_o @ anchor_O
        p_a = p_o + r
        v_a = v_o + cross3(omega_W, r)
        delta = p_e - p_a  # end-effector position relative to the undeformed contact point
        depth = float(delta @ n_W)  # > 0: pressed into the object
        if depth <= 0.0:
            return ContactState(anchor_O, False, False, np.zeros(3), 0.0, 0.0, 0.0)
        if not c.engaged:  # (re)touch: the anchor is where the end-effector meets the surface
            delta_t = delta - depth * n_W
            anchor_O = R_o.T @ (r + delta_t)
            delta = depth * n_W
        ddot = v_e - v_a
        f_o = self.k_o * delta + self.d_o * ddot  # force on the object
        f_n = float(f_o @ n_W)
        if f_n <= 0.0:
            return ContactState(anchor_O, True, False, np.zeros(3), 0.0, 0.0, 0.0)
        f_t_vec = f_o - f_n * n_W
        f_t = vec_norm(f_t_vec)
        limit = self.mu * f_n
        slipping = False
        if f_t > limit:
            slipping = True
            # slide the anchor so the spring's tangential force sits on the cone boundary
            delta_t = delta - float(delta @ n_W) * n_W
            dir_t = f_t_vec / f_t
            new_delta_t = dir_t * (limit / self.k_o)
            anchor_O = anchor_O + R_o.T @ (delta_t - new_delta_t)
            f_t_vec = dir_t * limit
            f_t = limit
            f_o = f_n * n_W + f_t_vec
        return ContactState(anchor_O, True, slipping, -f_o, f_n, f_t, limit - f_t)

    def _environment(self, p_o: Arr, v_o: Arr, R_o: Arr, omega_W: Arr) -> tuple[Arr, Arr, bool]:
        env = self.sc.environment
        f_tot = np.zeros(3)
        tau_tot = np.zeros(3)
        touching = False
        rad = self._env_radius
        for pt_O in self._env_points_O:
            r = R_o @ pt_O
            p = p_o + r
            v = v_o + cross3(omega_W, r)
            contacts = []
            if env.ground:
                pen = p[2] + rad - env.ground_z_m
                if pen > 0:
                    contacts.append((pen, np.array([0.0, 0.0, -1.0]), env.ground_stiffness_N_per_m,
                                     env.ground_damping_Ns_per_m, env.ground_mu))
            for b in env.blocks:
                c = np.asarray(b.center_W_m)
                h = np.asarray(b.half_extents_m)
                d = p - c
                cp = np.clip(d, -h, h)
                gap = d - cp
                dist = vec_norm(gap)
                if dist > 1e-12:
                    pen = rad - dist
                    nrm = gap / dist
                else:  # inside the box: push out along the nearest face
                    ax = int(np.argmin(h - np.abs(d)))
                    nrm = np.zeros(3)
                    nrm[ax] = 1.0 if d[ax] >= 0 else -1.0
                    pen = rad + float(h[ax] - abs(d[ax]))
                if pen > 0:
                    contacts.append((pen, nrm, b.stiffness_N_per_m, b.damping_Ns_per_m, b.mu))
            for pen, nrm, k, dmp, mu in contacts:
                touching = True
                vn = float(v @ nrm)
                fn = max(k * pen - dmp * vn, 0.0)
                vt = v - vn * nrm
                svt = vec_norm(vt)
                ft = -mu * fn * vt / max(svt, _ENV_SLIP_VEL)
                f = fn * nrm + ft
                arm = r - rad * nrm
                f_tot += f
                tau_tot += cross3(arm, f)
        return f_tot, tau_tot, touching

    # ------------------------------------------------------------------------------------- sensors
    def sense(self, s: PlantState, rng: np.random.Generator) -> tuple[list[VehicleSensors], ObjectMocap]:
        # All noise of this call in one draw, consumed in the order the per-sensor draws were made
        # (``rng.normal(0, σ, k)`` is ``σ · standard_normal(k)``: the same numbers, one call).
        scales, slices = self._noise
        z = rng.standard_normal(scales.size) * scales
        out = []
        for veh, vs, c, sl in zip(self.vehicles, s.vehicles, s.contacts, slices, strict=True):
            model, data = veh.qm.model, veh.qm.data
            pin.forwardKinematics(model, data, vs.q, vs.v)
            pin.updateFramePlacement(model, data, veh.qm.ee_frame)
            R = np.array(data.oMi[BASE_JOINT].rotation)
            omega = np.array(data.v[BASE_JOINT].angular)
            R_ee = data.oMf[veh.qm.ee_frame].rotation
            accel = R.T @ (vs.a[:3] - self._gravity)
            q_att = rot_to_quat(R)
            att, gyro, acc, pos, vel, th, thd, ft = sl
            if att is not None:
                dth = z[att]
                q_att = quat_mul(q_att, np.array([1.0, *(0.5 * dth)]))
                q_att /= vec_norm(q_att)
            out.append(VehicleSensors(
                t_ns=s.t_ns,
                q_WB=q_att,
                omega_B=omega + z[gyro],
                accel_B=accel + z[acc],
                p_WB=vs.q[:3] + z[pos],
                v_WB=vs.v[:3] + z[vel],
                theta=vs.q[6:] + z[th],
                theta_dot=vs.v[6:] + z[thd],
                ft_S=R_ee.T @ c.f_e_W + z[ft],
            ))
        o = s.object
        R_o = quat_to_rot(o.q_WO)
        mocap = ObjectMocap(s.t_ns, o.p_W + z[-3:], o.v_W.copy(), o.q_WO.copy(), R_o @ o.omega_O)
        return out, mocap

    def _noise_layout(self) -> tuple[Arr, list[tuple[slice | None, ...]]]:
        """Standard deviations of one :meth:`sense` call's noise, in draw order, and each vehicle's
        slices (attitude (or None when off), gyro, accel, position, velocity, θ, θ̇, F/T); the object's
        position noise is last."""
        nz = self.sc.noise
        stds: list[float] = []
        slices: list[tuple[slice | None, ...]] = []

        def take(k: int, std: float) -> slice:
            start = len(stds)
            stds.extend([std] * k)
            return slice(start, start + k)

        for veh in self.vehicles:
            m = veh.qm.n_arm
            att = take(3, nz.attitude_std_rad) if nz.attitude_std_rad > 0 else None
            slices.append((
                att,
                take(3, nz.gyro_std_rad_s),
                take(3, nz.accel_std_m_s2),
                take(3, nz.position_std_m),
                take(3, nz.position_std_m * 10),
                take(m, nz.joint_std_rad),
                take(m, nz.joint_std_rad * 10),
                take(3, nz.ft_std_N),
            ))
        take(3, nz.position_std_m)
        return np.asarray(stds, dtype=np.float64), slices

    # ------------------------------------------------------------------------------------- truth
    def ee_positions(self, s: PlantState) -> list[Arr]:
        out = []
        for veh, vs in zip(self.vehicles, s.vehicles, strict=True):
            pin.framesForwardKinematics(veh.qm.model, veh.qm.data, vs.q)
            out.append(np.array(veh.qm.data.oMf[veh.qm.ee_frame].translation))
        return out

    def energy(self, s: PlantState) -> float:
        """Kinetic + gravitational potential energy of vehicles and object (contacts excluded)."""
        e = 0.0
        for veh, vs in zip(self.vehicles, s.vehicles, strict=True):
            e += float(pin.computeKineticEnergy(veh.qm.model, veh.qm.data, vs.q, vs.v))
            e += float(pin.computePotentialEnergy(veh.qm.model, veh.qm.data, vs.q))
        o = s.object
        e += 0.5 * o.mass_kg * float(o.v_W @ o.v_W) + 0.5 * float(o.omega_O @ self.object_inertia @ o.omega_O)
        e -= o.mass_kg * float(self._gravity @ o.p_W)
        return e


# ----------------------------------------------------------------------------------------- helpers
def arm_ik(x: float, z: float, l1: float, l2: float) -> tuple[float, float]:
    """Two-link planar IK in the body x–z plane (z down), elbow up. Returns joint angles about body y."""
    d2 = x * x + z * z
    c2 = (d2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    c2 = min(max(c2, -1.0), 1.0)
    phi2 = math.acos(c2)  # angle below the first link's direction
    phi1 = math.atan2(z, x) - math.atan2(l2 * math.sin(phi2), l1 + l2 * math.cos(phi2))
    return -phi1, -phi2


def initial_configuration(v: VehicleConfig, qm: QMModel, target_W: Arr, normal_O: Arr) -> Arr:
    """Level base facing the object, placed so the end-effector tip sits at ``target_W``."""
    n_h = np.array([normal_O[0], normal_O[1], 0.0])
    if np.linalg.norm(n_h) < 1e-9:
        n_h = np.array([1.0, 0.0, 0.0])
    inward = n_h / np.linalg.norm(n_h)  # direction from the vehicle toward the object
    yaw = math.atan2(inward[1], inward[0])
    p_base = target_W - v.standoff_m * inward + np.array([0.0, 0.0, -v.base_above_grasp_m])
    mount = np.asarray(v.arm_mount_B_m)
    x_t = v.standoff_m - mount[0]
    z_t = v.base_above_grasp_m - mount[2]
    q = np.zeros(qm.nq)
    q[3] = yaw
    if len(v.links) >= 2:
        t1, t2 = arm_ik(x_t, z_t, v.links[0].length_m, v.links[1].length_m)
        q[6], q[7] = t1, t2
        for k in range(2, len(v.links)):
            q[6 + k] = v.links[k].initial_rad
    else:
        q[6] = -math.atan2(z_t, x_t)
    # correct the base so the tip lands exactly on the target (mount y offset, extra links)
    q[:3] = p_base
    pin.framesForwardKinematics(qm.model, qm.data, q)
    tip = np.array(qm.data.oMf[qm.ee_frame].translation)
    q[:3] = p_base + (target_W - tip)
    return q


def _quat_integrate(q: Arr, omega_B: Arr, dt: float) -> Arr:
    th = omega_B * dt
    a = vec_norm(th)
    if not math.isfinite(a):  # a diverged simulation propagates NaN, it does not raise
        return np.full(4, math.nan)
    if a < 1e-12:
        dq = np.array([1.0, 0.5 * th[0], 0.5 * th[1], 0.5 * th[2]])
    else:
        s = math.sin(a / 2) / a
        dq = np.array([math.cos(a / 2), th[0] * s, th[1] * s, th[2] * s])
    out = quat_mul(q, dq)
    return out / vec_norm(out)


def _object_inertia(shape: str, size: tuple[float, float, float], mass: float,
                    inertia: tuple[float, float, float] | None) -> Arr:
    if inertia is not None:
        return np.diag(np.asarray(inertia, dtype=float))
    if shape == "sphere":
        r = size[0]
        return np.eye(3) * 0.4 * mass * r * r
    a, b, c = (2 * s for s in size)
    return np.diag([mass * (b * b + c * c) / 12, mass * (a * a + c * c) / 12, mass * (a * a + b * b) / 12])


def _env_points(shape: str, size: tuple[float, float, float]) -> list[Arr]:
    if shape == "sphere":
        return [np.zeros(3)]
    hx, hy, hz = size
    return [np.array([sx * hx, sy * hy, sz * hz]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]


def state_is_sane(ps: PlantState, bound_m: float = 1.0e4) -> bool:
    """Every pose and velocity finite and within ``bound_m`` (m, m/s) of the origin: False once the closed
    loop has blown up (before the wire encoders overflow)."""
    o = ps.object
    parts = [o.p_W, o.v_W, o.q_WO] + [a for v in ps.vehicles for a in (v.q, v.v)]
    # one comparison over everything: |x| < bound is False for NaN and ±inf, so it is the finiteness test too
    return bool((np.abs(np.concatenate(parts)) < bound_m).all())
