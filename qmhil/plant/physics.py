"""The SITL plant: N quadrotor-manipulators, one grasped rigid object and the environment (DESIGN §3).

Per vehicle: Pinocchio forward dynamics (ABA) of base + arm under rotor thrusts/torques (first-order motor
lag), arm joint torques (limits, viscous friction), gravity, the grasp contact and the ground. The object is a
6-DOF rigid body. Each grasp is a point contact with the stiffness model (11), f_e = −K_o(p_e − p_o,i) plus a
little damping, unilateral (it never pulls), with Coulomb stick/slip against μ: when the tangential force
would exceed μ f_n the contact's anchor slides (a *slip event*); it is the grasp's tangent plane only within
:attr:`Plant.grasp_patch_m` of the grasp point. The environment (ground, blocks) are stiff penalty contacts
with regularised Coulomb friction for the object (semi-implicit Euler at the plant rate), and the ground for
every vehicle's rotor hubs, landing-gear feet, arm joints and tip (:class:`GroundPoint`): a touchdown faster
than the vehicle's ``crash_speed_m_s`` is a *crash*, a slower one a landing, each counted with its impact
speed (:class:`VehicleState`).

Nothing a controller sends makes the state non-finite: motor commands and joint torques are saturated at the
plant's input to what the hardware can do (counted: :attr:`PlantState.inputs_saturated`, ``inputs_nonfinite``);
the base rotation is a quaternion (no attitude is singular; the ZYX angles of ``VehicleState.q`` are derived
output), integrated on the group (Runge-Kutta-Munthe-Kaas); every contact and joint-limit damper is held to
what the explicit 1 kHz step takes on its effective mass (:data:`qmhil.plant._kernels.STEP_SHARE`).

:class:`Plant` holds parameters only; :class:`PlantState` goes in and a new one comes out of :meth:`Plant.step`.
Sensors are read with :meth:`Plant.sense` using the caller's seeded ``numpy.random.Generator``.

Speed: the dynamics run on one Pinocchio model of the whole team (:class:`_Team`: the vehicles' models appended
as independent subtrees, so ABA and forward kinematics do each vehicle's own arithmetic), one call per RK4
stage instead of one per vehicle; everything between those calls is compiled (:mod:`qmhil.plant._kernels`) and
works on a flat state block (:class:`_Layout`). A returned state's arrays are views of its block, which the
next :meth:`Plant.step`/:meth:`Plant.sense` on that state reuses instead of gathering it again.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from qmhil._fastnew import fast_constructor
from qmhil.config import Scenario, VehicleConfig
from qmhil.model.qm import BASE_JOINT, QMModel, build_qm_model
from qmhil.model.rotors import RotorLayout, rotor_layout
from qmhil.plant import _kernels as _k

__all__ = [
    "GroundPoint",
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


@dataclass(frozen=True)
class VehicleState:
    """One vehicle's state. The physics integrates ``q_plant`` (a quaternion base: no attitude is singular);
    ``q`` is derived from it every step, in the controller model's coordinates, for the outputs."""

    q: Arr  # [p_WB; yaw, pitch, roll; θ] (ZYX, the controller model's; yaw and roll unwrapped step to step)
    v: Arr  # [ṗ_WB (NED, m/s); ω_B (body FRD, rad/s); θ̇ (rad/s)]: the plant model's velocity
    rotor_thrust_N: Arr  # (4,) actual (lagged) rotor thrusts
    a: Arr  # last generalized acceleration, the rate of v (for the accelerometer)
    q_plant: Arr | None = None
    """The plant model's configuration [p_WB; base quaternion x, y, z, w (Pinocchio's order); θ]: what
    :meth:`Plant.step` integrates. ``None`` (a state built by hand): taken from ``q``."""
    on_ground: bool = False  # some contact point touches the ground (until all are 1 cm clear again)
    crashes: int = 0  # touchdowns faster than the vehicle's crash_speed_m_s
    touchdowns: int = 0  # gentle touchdowns (landings), the others
    impact_speed_m_s: float = 0.0  # normal speed of the latest touchdown's first contact point
    max_impact_speed_m_s: float = 0.0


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
    inputs_saturated: int = 0
    """Input samples (one motor command or joint torque of one step) beyond the actuator's range, saturated."""
    inputs_nonfinite: int = 0
    """Non-finite input samples (NaN, ±inf), taken as 0: motor stopped, joint unpowered."""
    ground_changes: int = 0
    """Changes of the vehicles' on-ground flags so far (touchdowns and lift-offs): one number to watch."""

    @property
    def crashes(self) -> int:
        return sum(v.crashes for v in self.vehicles)

    @property
    def touchdowns(self) -> int:
        return sum(v.touchdowns for v in self.vehicles)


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


_new_vehicle_state = fast_constructor(VehicleState)
_new_object_state = fast_constructor(ObjectState)
_new_contact_state = fast_constructor(ContactState)
_new_plant_state = fast_constructor(PlantState)
_new_vehicle_sensors = fast_constructor(VehicleSensors)
_new_object_mocap = fast_constructor(ObjectMocap)


@dataclass(frozen=True)
class GroundPoint:
    """A point of a vehicle that touches the ground: a rotor hub, a landing-gear foot, an arm joint, the tip."""

    name: str
    joint: int  # joint of the vehicle's plant model the point is fixed to
    p_J_m: tuple[float, float, float]  # in that joint's frame
    m_eff_min_kg: float  # smallest effective mass there over the arm's range (any direction)
    stiffness_N_per_m: float
    damping_Ns_per_m: float
    slope_max_Ns_per_m: float  # STEP_SHARE · m_eff_min / dt: the largest damper the explicit step takes there


@dataclass(frozen=True)
class _Vehicle:
    cfg: VehicleConfig
    qm: QMModel  # the controller model's coordinates (ZYX base): VehicleState.q
    pm: QMModel  # the plant's model (quaternion base): what the dynamics integrate
    rotors: RotorLayout
    grasp_O: Arr
    normal_O: Arr
    # per-link constants of the joint-torque model, as Python floats: torque limit, viscous friction, lower,
    # upper, joint-limit stiffness and damping (the latter two as the step takes them, see _joint_limit_gains)
    links: tuple[tuple[float, float, float, float, float, float], ...] = ()
    lag_alpha: float = 0.0  # motor lag factor 1 − exp(−dt/τ) at the plant rate
    ground_points: tuple[GroundPoint, ...] = ()


class Plant:
    """Physics of one scenario. Construct once; :meth:`step` is a function of (state, inputs)."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.dt_s = 1.0 / scenario.rates.plant_hz
        self.dt_ns = round(1e9 / scenario.rates.plant_hz)
        env = scenario.environment
        vs = []
        for v in scenario.vehicles:
            qm = build_qm_model(v)
            pm = build_qm_model(v, base="quaternion")
            n = np.asarray(v.grasp_normal_O, dtype=float)
            lay = rotor_layout(v.rotors)
            m_pts, i_joints = _effective_masses(v)
            links = tuple((float(lk.torque_limit_Nm), float(lk.viscous_friction_Nms), float(lk.lower_rad),
                           float(lk.upper_rad), *_joint_limit_gains(v.name, k, lk.viscous_friction_Nms, i_joints[k],
                                                                    self.dt_s))
                          for k, lk in enumerate(v.links))
            alpha = 1.0 - math.exp(-self.dt_s / lay.time_constant_s)
            points = _ground_points(v, pm, m_pts, env.ground_stiffness_N_per_m, env.ground_damping_Ns_per_m,
                                    self.dt_s)
            vs.append(_Vehicle(v, qm, pm, lay, np.asarray(v.grasp_point_O_m, float), n / np.linalg.norm(n), links,
                               alpha, points))
        self.vehicles: tuple[_Vehicle, ...] = tuple(vs)
        o = scenario.object
        self.object_inertia = _object_inertia(o.shape, o.size_m, o.mass_kg, o.inertia_kgm2)
        self.object_inertia_inv = np.asarray(np.linalg.inv(self.object_inertia), dtype=np.float64)
        self.k_o = o.contact_stiffness_N_per_m
        self.d_o = o.contact_damping_Ns_per_m
        self.mu = o.mu
        self._env_points_O = _env_points(o.shape, o.size_m)
        self._env_radius = o.size_m[0] if o.shape == "sphere" else 0.0
        self.grasp_patch_m = float(o.size_m[0] if o.shape == "sphere" else min(o.size_m))
        """Each grasp's contact is its tangent plane within this of the grasp point, at most this deep: the
        sphere's radius, the box's smallest half extent (see :func:`qmhil.plant._kernels.grasp_contact`)."""
        self._gravity = np.array([0.0, 0.0, 9.81])
        self._noise = self._noise_layout()
        self._team = _Team(self.vehicles)
        self._lay = _Layout(self.vehicles, self._team)
        self._params = self._kernel_params()
        self._last: tuple[PlantState | None, Arr] = (None, np.empty(0))  # the last step's output and its block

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
        """Advance one plant period. ``motor_cmd`` (N×4) in [0, 1], ``joint_torque`` (N×m) N·m.

        One forward kinematics of the team, the compiled contact/object/environment/actuator arithmetic
        (:func:`qmhil.plant._kernels.step_inputs`), then RK4 of the vehicles with four ABA calls."""
        obj = s.object
        mass = obj.mass_kg
        faults_applied = s.faults_applied
        t_next = s.t_ns + self.dt_ns
        for k, f in enumerate(self.sc.faults):
            if k >= faults_applied and f.kind == "add_mass" and t_next >= round(f.t_s * 1e9):
                mass += f.mass_kg
                faults_applied = k + 1
        motor = np.asarray(motor_cmd, dtype=np.float64)
        torque = np.asarray(joint_torque, dtype=np.float64)
        lay, tm = self._lay, self._team
        if motor.ndim != 2 or motor.shape[0] < lay.n or motor.shape[1] < 4 or torque.ndim != 2 \
                or torque.shape[0] < lay.n or torque.shape[1] < lay.max_arm:
            raise ValueError(f"motor_cmd {motor.shape} / joint_torque {torque.shape}: expected "
                             f"({lay.n}, 4) / ({lay.n}, {lay.max_arm})")
        x = self._pack(s)
        out = np.empty(lay.size)
        model, data, fext, tau, work, wq, wv = tm.model, tm.data, tm.fext, tm.tau, tm.work, tm.work_q, tm.work_v
        q0, v0 = x[lay.qp], x[lay.v]
        pin.forwardKinematics(model, data, q0, v0)
        pin.updateFramePlacements(model, data)
        p = self._params
        _k.step_inputs(x, out, lay.offsets, mass, self._gravity, motor, torque, p.glob, p.vf, p.vi,
                       self.object_inertia, self.object_inertia_inv, p.points_O, p.blocks, p.gpi, p.gpf, tm.oMi,
                       tm.oMf, tm.vel, tm.fext_rows, tau)
        # RK4 with the inputs held over the period (pin.aba returns a new array each call)
        aba, rk, dt, rl = pin.aba, _k.rk4_stage, self.dt_s, p.rl
        rk(1, aba(model, data, q0, v0, tau, fext), x, work, out, rl, dt)
        rk(2, aba(model, data, wq[0], wv[0], tau, fext), x, work, out, rl, dt)
        rk(3, aba(model, data, wq[1], wv[1], tau, fext), x, work, out, rl, dt)
        rk(4, aba(model, data, wq[2], wv[2], tau, fext), x, work, out, rl, dt)
        return self._unpack(out, t_next, mass, s, faults_applied)

    def load_kernels(self) -> None:
        """Compile (once per machine: seconds) or load from numba's disk cache the kernels of :meth:`step` and
        :meth:`sense` now, so that the first step of a timed loop does not pay for it. Optional: they load
        on first use otherwise (which is what a process that never steps wants)."""
        lay, tm, p = self._lay, self._team, self._params
        x, out = np.zeros(lay.size), np.empty(lay.size)
        x[lay.object_slices[2].start] = 1.0  # unit quaternions, so the dummy step stays finite
        x[lay.qp] = pin.neutral(tm.model)
        _k.step_inputs(x, out, lay.offsets, 1.0, self._gravity, np.zeros((lay.n, 4)), np.zeros((lay.n, lay.max_arm)),
                       p.glob, p.vf, p.vi, self.object_inertia, self.object_inertia_inv, p.points_O, p.blocks, p.gpi,
                       p.gpf, tm.oMi, tm.oMf, tm.vel, tm.fext_rows, tm.tau)
        for stage in (1, 2, 3, 4):
            _k.rk4_stage(stage, np.zeros(tm.model.nv), x, tm.work, out, p.rl, self.dt_s)
        _k.sense(x, np.zeros(self._noise[0].size), lay.offsets, self._gravity, p.vi, lay.sense_offsets, tm.oMi,
                 tm.oMf, tm.vel, np.empty(lay.sense_size))
        tm.fext_rows[:] = 0.0
        tm.tau[:] = 0.0
        tm.work[:] = 0.0

    def _pack(self, s: PlantState) -> Arr:
        """The state block of ``s`` (:class:`_Layout`): the previous step's output block when ``s`` is that
        step's state (its arrays are views of the block), otherwise gathered from ``s``."""
        last, block = self._last
        if s is last:
            return block
        lay = self._lay
        vs, cs, o = s.vehicles, s.contacts, s.object
        if len(vs) != lay.n or len(cs) != lay.n:
            raise ValueError(f"state has {len(vs)} vehicles / {len(cs)} contacts, the plant {lay.n}")
        scal = [c.f_n_N for c in cs] + [c.f_t_N for c in cs] + [c.margin_N for c in cs]
        scal += [float(c.engaged) for c in cs] + [float(c.slipping) for c in cs]
        scal += [float(v.on_ground) for v in vs] + [float(v.crashes) for v in vs] + [float(v.touchdowns) for v in vs]
        scal += [float(v.impact_speed_m_s) for v in vs] + [float(v.max_impact_speed_m_s) for v in vs]
        scal += [float(s.env_in_contact), 0.0, 0.0, 0.0, 0.0, 0.0]
        parts = [v.q for v in vs] + [v.v for v in vs] + [v.a for v in vs] + [v.rotor_thrust_N for v in vs]
        parts += [c.anchor_O for c in cs] + [c.f_e_W for c in cs]
        parts += [o.p_W, o.v_W, o.q_WO, o.omega_O, o.a_W, s.f_env_W]
        parts += [_plant_configuration(v.q, veh.qm.n_arm) if v.q_plant is None else v.q_plant
                  for v, veh in zip(vs, self.vehicles, strict=True)]
        parts += [np.asarray(scal)]
        x = np.concatenate(parts, dtype=np.float64)
        if x.shape != (lay.size,):
            raise ValueError(f"state arrays have {x.size} elements, the plant's layout {lay.size}")
        return x

    def _unpack(self, out: Arr, t_ns: int, mass: float, s: PlantState, faults_applied: int) -> PlantState:
        """The PlantState whose arrays are views of the block ``out``."""
        lay = self._lay
        sc = out[lay.scalars].tolist()
        n = lay.n
        vs, cs = _new_vehicle_state, _new_contact_state
        vehicles = tuple([vs(out[q], out[v], out[t], out[a], out[qp], sc[g] != 0.0, int(sc[c]), int(sc[d]), sc[m],
                             sc[mx]) for (q, v, t, a, qp), (g, c, d, m, mx) in lay.vehicle_slices_scalars])
        contacts = tuple([cs(out[an], sc[3 * n + i] != 0.0, sc[4 * n + i] != 0.0, out[fe], sc[i], sc[n + i],
                             sc[2 * n + i]) for i, (an, fe) in enumerate(lay.contact_slices)])
        po, vo, qo, wo, ao = lay.object_slices
        new_obj = _new_object_state(out[po], out[vo], out[qo], out[wo], mass, out[ao])
        e = 10 * n
        ps = _new_plant_state(t_ns, vehicles, new_obj, contacts, out[lay.f_env], sc[e] != 0.0,
                              s.slip_events + int(sc[e + 1]), s.contact_losses + int(sc[e + 2]), faults_applied,
                              s.inputs_saturated + int(sc[e + 3]), s.inputs_nonfinite + int(sc[e + 4]),
                              s.ground_changes + int(sc[e + 5]))
        self._last = (ps, out)
        return ps

    def _grasp_contact(self, c: ContactState, n_O: Arr, p_e: Arr, v_e: Arr, p_o: Arr, v_o: Arr, R_o: Arr,
                       omega_W: Arr, grasp_O: Arr | None = None) -> ContactState:
        """Unilateral stiffness contact with Coulomb stick/slip at one grasp (the step's compiled kernel), its
        patch around ``grasp_O`` (default: the contact's anchor)."""
        anchor, f_e, scal = np.empty(3), np.empty(3), np.empty(3)
        f64 = np.float64
        if grasp_O is None:
            grasp_O = c.anchor_O
        engaged, slipping = _k.grasp_contact(
            bool(c.engaged), np.asarray(c.anchor_O, f64), np.asarray(n_O, f64), np.asarray(grasp_O, f64),
            np.asarray(p_e, f64), np.asarray(v_e, f64), np.asarray(p_o, f64), np.asarray(v_o, f64),
            np.ascontiguousarray(R_o, f64), np.asarray(omega_W, f64), float(self.k_o), float(self.d_o),
            float(self.mu), self.grasp_patch_m, anchor, f_e, scal)
        f_n, f_t, margin = scal.tolist()
        return ContactState(anchor, bool(engaged), bool(slipping), f_e, f_n, f_t, margin)

    def _environment(self, p_o: Arr, v_o: Arr, R_o: Arr, omega_W: Arr) -> tuple[Arr, Arr, bool]:
        """Total environment force on the object (world), its torque about the object's origin, touching."""
        f64 = np.float64
        out = np.empty(6)
        p = self._params
        touching = _k.environment(np.asarray(p_o, f64), np.asarray(v_o, f64), np.ascontiguousarray(R_o, f64),
                                  np.asarray(omega_W, f64), p.points_O, p.blocks, p.glob, out)
        return out[:3].copy(), out[3:].copy(), bool(touching)

    def _kernel_params(self) -> _KernelParams:
        env = self.sc.environment
        glob = np.zeros(_k.G_SIZE)
        glob[_k.G_DT], glob[_k.G_K_O], glob[_k.G_D_O], glob[_k.G_MU] = self.dt_s, self.k_o, self.d_o, self.mu
        glob[_k.G_RAD] = self._env_radius
        glob[_k.G_GROUND] = 1.0 if env.ground else 0.0
        glob[_k.G_GROUND_Z], glob[_k.G_GROUND_K] = env.ground_z_m, env.ground_stiffness_N_per_m
        glob[_k.G_GROUND_D], glob[_k.G_GROUND_MU] = env.ground_damping_Ns_per_m, env.ground_mu
        glob[_k.G_PATCH] = self.grasp_patch_m
        blocks = np.array([[*b.center_W_m, *b.half_extents_m, b.stiffness_N_per_m, b.damping_Ns_per_m, b.mu]
                           for b in env.blocks], dtype=np.float64).reshape(-1, 9)
        lay, tm = self._lay, self._team
        vf = np.zeros((lay.n, _k.VF_SIZE + _k.VF_LINK * lay.max_arm))
        vi = np.zeros((lay.n, _k.VI_SIZE), dtype=np.int64)
        gpi_rows: list[tuple[int, int]] = []
        gpf_rows: list[tuple[float, ...]] = []
        for i, veh in enumerate(self.vehicles):
            r = veh.rotors
            vf[i, _k.VF_NORMAL:_k.VF_NORMAL + 3] = veh.normal_O
            vf[i, _k.VF_PLACE:_k.VF_PLACE + 3] = tm.ee_placement[i]
            vf[i, _k.VF_ALPHA], vf[i, _k.VF_TMAX], vf[i, _k.VF_CURVE] = (veh.lag_alpha, r.max_thrust_N,
                                                                         r.curve_quadratic_frac)
            vf[i, _k.VF_W:_k.VF_W + 16] = np.asarray(r.wrench_matrix, dtype=np.float64).reshape(16)
            vf[i, _k.VF_GRASP:_k.VF_GRASP + 3] = veh.grasp_O
            vf[i, _k.VF_CRASH] = veh.cfg.crash_speed_m_s
            for k, link in enumerate(veh.links):
                vf[i, _k.VF_SIZE + _k.VF_LINK * k:_k.VF_SIZE + _k.VF_LINK * (k + 1)] = link
            vi[i, _k.VI_OFF], vi[i, _k.VI_NARM] = tm.offsets[i], veh.qm.n_arm
            vi[i, _k.VI_P0] = len(gpi_rows)
            for gp in veh.ground_points:  # the vehicle model's joint j is the team's j + (its base joint − 2)
                gpi_rows.append((gp.joint + tm.base_joints[i] - BASE_JOINT, i))
                gpf_rows.append((*gp.p_J_m, gp.stiffness_N_per_m, gp.damping_Ns_per_m, gp.slope_max_Ns_per_m))
            vi[i, _k.VI_P1] = len(gpi_rows)
            vi[i, _k.VI_JBASE], vi[i, _k.VI_JEE], vi[i, _k.VI_FEE] = tm.base_joints[i], tm.ee_joints[i], tm.ee_frames[i]
            att, gyro, acc, pos, vel, th, thd, ft = self._noise[1][i]
            vi[i, _k.VI_QAT] = -1 if att is None else att.start
            for col, sl in zip((_k.VI_ZGYRO, _k.VI_ZACC, _k.VI_ZPOS, _k.VI_ZVEL, _k.VI_ZTH, _k.VI_ZTHD, _k.VI_ZFT),
                               (gyro, acc, pos, vel, th, thd, ft), strict=True):
                assert sl is not None
                vi[i, col] = sl.start
        points = np.array(self._env_points_O, dtype=np.float64).reshape(-1, 3)
        gpi = np.array(gpi_rows, dtype=np.int64).reshape(-1, 2)
        gpf = np.array(gpf_rows, dtype=np.float64).reshape(-1, _k.GP_SIZE)
        off = lay.offsets
        rl = [off[_k.L_Q], off[_k.L_V], off[_k.L_A], off[_k.L_QP], tm.model.nq, lay.n]
        for i, veh in enumerate(self.vehicles):
            rl += [tm.offsets_q[i], tm.offsets[i], veh.qm.n_arm]
        return _KernelParams(glob, vf, vi, points, blocks, gpi, gpf, np.array(rl, dtype=np.int64))

    # ------------------------------------------------------------------------------------- sensors
    def sense(self, s: PlantState, rng: np.random.Generator) -> tuple[list[VehicleSensors], ObjectMocap]:
        # All noise of this call in one draw, consumed in the order the per-sensor draws were made
        # (``rng.normal(0, σ, k)`` is ``σ · standard_normal(k)``: the same numbers, one call).
        scales, _ = self._noise
        z = rng.standard_normal(scales.size) * scales
        x = self._pack(s)
        lay, tm = self._lay, self._team
        pin.forwardKinematics(tm.model, tm.data, x[lay.qp], x[lay.v])
        pin.updateFramePlacements(tm.model, tm.data)
        out = np.empty(lay.sense_size)
        _k.sense(x, z, lay.offsets, self._gravity, self._params.vi, lay.sense_offsets, tm.oMi, tm.oMf, tm.vel, out)
        t = s.t_ns
        new = _new_vehicle_sensors
        sensors = [new(t, out[a], out[b], out[c], out[d], out[e], out[f], out[g], out[h])
                   for a, b, c, d, e, f, g, h in lay.sense_slices]
        po, vo, qo, wo = lay.mocap_slices
        return sensors, _new_object_mocap(t, out[po], out[vo], out[qo], out[wo])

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

    def ground_points_W(self, s: PlantState) -> list[Arr]:
        """Per vehicle, the world positions (P×3, NED) of its ground contact points (:class:`GroundPoint`, in the
        order of ``vehicles[i].ground_points``): how far each is above (z < ground) or in the ground."""
        x, lay, tm = self._pack(s), self._lay, self._team
        data = tm.model.createData()
        pin.forwardKinematics(tm.model, data, np.array(x[lay.qp]))
        out = []
        for i, veh in enumerate(self.vehicles):
            rows = []
            for gp in veh.ground_points:
                m = data.oMi[gp.joint + tm.base_joints[i] - BASE_JOINT]
                rows.append(m.rotation @ np.asarray(gp.p_J_m) + m.translation)
            out.append(np.array(rows))
        return out

    def energy(self, s: PlantState) -> float:
        """Kinetic + gravitational potential energy of vehicles and object (contacts excluded), of the model
        the dynamics run on (the team's, with its gravity)."""
        x, lay, tm = self._pack(s), self._lay, self._team
        q, v = np.array(x[lay.qp]), np.array(x[lay.v])
        e = float(pin.computeKineticEnergy(tm.model, tm.data, q, v))
        e += float(pin.computePotentialEnergy(tm.model, tm.data, q))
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


def _plant_configuration(q_zyx: Arr, n_arm: int) -> Arr:
    """The plant model's configuration [p; quaternion x, y, z, w; θ] of a ZYX one [p; yaw, pitch, roll; θ]."""
    q = np.asarray(q_zyx, dtype=np.float64)
    hy, hp, hr = 0.5 * q[3], 0.5 * q[4], 0.5 * q[5]
    cy, sy, cp, sp, cr, sr = math.cos(hy), math.sin(hy), math.cos(hp), math.sin(hp), math.cos(hr), math.sin(hr)
    quat = [cy * cp * sr - sy * sp * cr, cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr,
            cy * cp * cr + sy * sp * sr]
    return np.concatenate([q[:3], quat, q[6:6 + n_arm]])


@functools.lru_cache(maxsize=32)
def _effective_masses(v: VehicleConfig, samples: int = 7) -> tuple[dict[str, float], tuple[float, ...]]:
    """The smallest effective mass (kg, over every direction) at each of the vehicle's ground points
    (:func:`_ground_point_geometry`), and the smallest effective inertia 1/(M⁻¹)_jj (kg·m²) of each arm joint,
    over the arm's range (``samples`` values per joint in its limits clipped to ±π; 64 seeded random
    configurations beyond 3 joints). With the base free, these do not depend on the base's pose: the explicit
    step's stability bounds at the contact and joint-limit dampers (:data:`qmhil.plant._kernels.STEP_SHARE`)."""
    qm = build_qm_model(v, base="quaternion")
    model, data = qm.model, qm.data
    m = qm.n_arm
    ranges = [np.linspace(max(lk.lower_rad, -math.pi), min(lk.upper_rad, math.pi), samples) for lk in v.links]
    if m <= 3:
        grid = np.stack(np.meshgrid(*ranges, indexing="ij"), axis=-1).reshape(-1, m)
    else:
        rng = np.random.default_rng(0)
        grid = np.stack([rng.uniform(r[0], r[-1], 64) for r in ranges], axis=-1)
    geometry = _ground_point_geometry(v, qm)
    m_pts = {name: math.inf for name, _, _ in geometry}
    i_joint = [math.inf] * m
    q = pin.neutral(model)
    for theta in grid:
        q[7:] = theta
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        Minv = np.linalg.inv(M)
        pin.computeJointJacobians(model, data, q)
        for k in range(m):
            i_joint[k] = min(i_joint[k], 1.0 / Minv[6 + k, 6 + k])
        for name, joint, p_J in geometry:
            J = pin.getJointJacobian(model, data, joint, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            r_W = data.oMi[joint].rotation @ np.asarray(p_J)
            Jp = J[:3] - np.cross(r_W, J[3:].T).T  # v_point = v_joint + ω × r
            lam = np.linalg.eigvalsh(Jp @ Minv @ Jp.T)[-1]
            m_pts[name] = min(m_pts[name], 1.0 / lam)
    return m_pts, tuple(i_joint)


def _ground_point_geometry(v: VehicleConfig, qm: QMModel) -> list[tuple[str, int, tuple[float, float, float]]]:
    """(name, joint of the vehicle's model, point in the joint's frame) of every point of the vehicle that
    touches the ground: the four rotor hubs (the rotor disc's edge at the arms' ends), four landing-gear feet
    ``landing_gear_height_m`` below the base under the arms at half their length, every arm joint's axis and
    the end-effector tip. The arm's links are segments between these, which a plane cannot cut without one of
    them below it."""
    lay = rotor_layout(v.rotors)
    h = float(v.landing_gear_height_m)
    out: list[tuple[str, int, tuple[float, float, float]]] = []
    for r, (x, y) in enumerate(np.asarray(lay.positions_B_m).tolist()):
        out.append((f"hub{r + 1}", BASE_JOINT, (float(x), float(y), 0.0)))
    for r, (x, y) in enumerate(np.asarray(lay.positions_B_m).tolist()):
        out.append((f"foot{r + 1}", BASE_JOINT, (0.5 * x, 0.5 * y, h)))
    for k in range(qm.n_arm):
        out.append((f"joint{k + 1}", BASE_JOINT + 1 + k, (0.0, 0.0, 0.0)))
    tip = np.asarray(qm.model.frames[qm.ee_frame].placement.translation, dtype=float).tolist()
    out.append(("tip", qm.ee_joint, (tip[0], tip[1], tip[2])))
    return out


def _ground_points(v: VehicleConfig, pm: QMModel, m_pts: dict[str, float], stiffness: float, damping: float,
                   dt: float) -> tuple[GroundPoint, ...]:
    """The vehicle's ground points with their contact gains: the ground's stiffness and damping per point
    (``environment.ground_*``, the object's), each damper held to the point's step bound
    ``STEP_SHARE · m_eff_min / dt`` and the stiffness to damping/dt (an explicit step needs d > k dt / 2)."""
    out = []
    for name, joint, p_J in _ground_point_geometry(v, pm):
        c_max = _k.STEP_SHARE * m_pts[name] / dt
        d = min(damping, c_max)
        out.append(GroundPoint(name, joint, p_J, float(m_pts[name]), float(min(stiffness, d / dt)), float(d),
                               float(c_max)))
    return tuple(out)


def _joint_limit_gains(vehicle: str, k: int, viscous: float, inertia: float, dt: float) -> tuple[float, float]:
    """The joint-limit spring and damper of arm joint ``k`` as the explicit step takes them: the damper held to
    ``STEP_SHARE · I_min / dt``, the spring to damping/dt; a viscous friction beyond that bound is a
    configuration the plant cannot integrate (ValueError)."""
    c_max = _k.STEP_SHARE * inertia / dt
    if viscous > c_max:
        raise ValueError(f"vehicle {vehicle!r}, link {k + 1}: viscous friction {viscous:g} N·m·s/rad exceeds "
                         f"{c_max:.3g}, what the plant's explicit {dt * 1e3:g} ms step takes on its smallest "
                         f"effective inertia ({inertia:.3g} kg·m²)")
    d = float(min(_k.JOINT_LIMIT_DAMPING, c_max))
    return float(min(_k.JOINT_LIMIT_STIFFNESS, d / dt)), d


@dataclass(frozen=True)
class _KernelParams:
    glob: Arr  # scalars, indexed by _kernels.G_*
    vf: Arr  # (N, VF_SIZE + VF_LINK m_max) per-vehicle floats, _kernels.VF_*
    vi: NDArray[np.int64]  # (N, VI_SIZE) per-vehicle indices, _kernels.VI_*
    points_O: Arr  # (k, 3) the object's environment contact points
    blocks: Arr  # (b, 9) centre, half extents, stiffness, damping, μ
    gpi: NDArray[np.int64]  # (P, 2) vehicles' ground points: team joint, vehicle
    gpf: Arr  # (P, GP_SIZE) point in the joint frame, stiffness, damping, largest damper slope
    rl: NDArray[np.int64]  # the integrator's offsets, _kernels.RL_*


class _Team:
    """One Pinocchio model of the whole team (each vehicle's model appended as a subtree of the universe),
    its data and external forces, and numpy views of the data's storage for the compiled kernels.

    ABA and forward kinematics of independent subtrees do exactly the per-vehicle arithmetic, so one call
    on the team gives each vehicle's result at a fraction of the per-call cost."""

    def __init__(self, vehicles: tuple[_Vehicle, ...]) -> None:
        model: pin.Model | None = None
        for i, veh in enumerate(vehicles):
            m = pin.Model(veh.pm.model)
            for j in range(1, m.njoints):
                m.names[j] = f"{i}/{m.names[j]}"
            for k in range(m.nframes):
                fr = m.frames[k]
                fr.name = f"{i}/{fr.name}"
                m.frames[k] = fr
            model = m if model is None else pin.appendModel(model, m, 0, pin.SE3.Identity())
        assert model is not None
        g = np.array(vehicles[0].pm.model.gravity.vector)
        for veh in vehicles:
            if not np.array_equal(np.array(veh.pm.model.gravity.vector), g):
                raise ValueError("the vehicles' models have different gravity")
        model.gravity = pin.Motion(g)
        self.model = model
        self.data = model.createData()
        self.offsets: list[int] = []  # each vehicle's offset in the team's v
        self.offsets_q: list[int] = []  # and in its q
        self.base_joints: list[int] = []
        self.ee_joints: list[int] = []
        self.ee_frames: list[int] = []
        self.ee_placement: list[Arr] = []
        for i, veh in enumerate(vehicles):
            vm = veh.pm.model
            ids = [int(model.getJointId(f"{i}/{vm.names[j]}")) for j in range(1, vm.njoints)]
            off, off_q = int(model.joints[ids[0]].idx_v), int(model.joints[ids[0]].idx_q)
            for j, tj in zip(range(1, vm.njoints), ids, strict=True):
                jm, jv = model.joints[tj], vm.joints[j]
                if jm.idx_v != off + jv.idx_v or jm.idx_q != off_q + jv.idx_q:
                    raise ValueError(f"vehicle {i}: the team model's coordinates are not contiguous")
            if (vm.nq, vm.nv) != (7 + veh.pm.n_arm, 6 + veh.pm.n_arm) or vm.joints[BASE_JOINT].nq != 4:
                raise ValueError(f"vehicle {i}: the plant integrates [translation; quaternion; revolute arm] bases")
            self.offsets.append(off)
            self.offsets_q.append(off_q)
            self.base_joints.append(ids[BASE_JOINT - 1])
            self.ee_joints.append(ids[veh.pm.ee_joint - 1])
            fr = vm.frames[veh.pm.ee_frame]
            self.ee_frames.append(int(model.getFrameId(f"{i}/{fr.name}")))
            self.ee_placement.append(np.array(fr.placement.translation, dtype=np.float64))
            if self.ee_joints[-1] == self.base_joints[-1]:
                raise ValueError(f"vehicle {i}: the end-effector is on the base joint")
        self.fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            self.fext.append(pin.Force.Zero())
        self.tau = np.zeros(model.nv)
        # the RK4 stages' configurations (calls 2-4), their velocities, local-coordinate rates, a2, a3 (rk4_stage)
        self.work = np.zeros((11, model.nq))
        self.work_q = (self.work[0], self.work[1], self.work[2])
        nv = model.nv
        self.work_v = (self.work[3, :nv], self.work[4, :nv], self.work[5, :nv])
        self.oMi = _se3_rows(self.data.oMi, model.njoints)
        self.oMf = _se3_rows(self.data.oMf, model.nframes)
        self.vel = _vec6_rows(self.data.v, model.njoints)
        self.fext_rows = _vec6_rows(self.fext, model.njoints)
        self._check_views()

    def _check_views(self) -> None:
        """The storage views read what Pinocchio's accessors read (else the layout assumption is wrong)."""
        model, data = self.model, self.data
        rng = np.random.default_rng(0)
        q = rng.normal(size=model.nq)
        for j in range(1, model.njoints):
            if model.joints[j].nq == 4:  # a base quaternion: unit
                iq = model.joints[j].idx_q
                q[iq:iq + 4] /= np.linalg.norm(q[iq:iq + 4])
        pin.forwardKinematics(model, data, q, rng.normal(size=model.nv))
        pin.updateFramePlacements(model, data)
        ok = True
        for rows, vec, n in ((self.oMi, data.oMi, model.njoints), (self.oMf, data.oMf, model.nframes)):
            for k in range(n):
                ok &= np.array_equal(rows[k, :9].reshape(3, 3, order="F"), vec[k].rotation)
                ok &= np.array_equal(rows[k, 9:], vec[k].translation)
        for k in range(model.njoints):
            ok &= np.array_equal(self.vel[k, :3], data.v[k].linear)
            ok &= np.array_equal(self.vel[k, 3:], data.v[k].angular)
            self.fext_rows[k] = np.arange(6.0) + k
            ok &= np.array_equal(np.array(self.fext[k].linear), np.arange(3.0) + k)
            ok &= np.array_equal(np.array(self.fext[k].angular), np.arange(3.0, 6.0) + k)
        self.fext_rows[:] = 0.0
        if not ok:
            raise RuntimeError("unexpected Pinocchio memory layout of SE3/Motion/Force vectors")


class _Layout:
    """Offsets of the flat state block (float64): Q (the ZYX output configuration), V, A (team vectors, vehicle i
    at its team v offset), rotor thrusts (4N), anchors (3N), contact forces (3N), object (p, v, q, ω, a: 16),
    environment force (3), QP (the plant configuration, vehicle i at its team q offset), then the scalars f_n,
    f_t, margin, engaged, slipping, on ground, crashes, touchdowns, impact speed, max impact speed (N each), env
    contact, new slips, new losses, new saturated inputs, new non-finite inputs, new on-ground changes; and of the
    sensor block."""

    def __init__(self, vehicles: tuple[_Vehicle, ...], team: _Team) -> None:
        n = self.n = len(vehicles)
        self.max_arm = max(veh.qm.n_arm for veh in vehicles)
        nv, nq = int(team.model.nv), int(team.model.nq)
        sizes = [nv, nv, nv, 4 * n, 3 * n, 3 * n, 16, 3, nq] + [n] * 10 + [1] * 6
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        assert starts.size == _k.L_SIZE
        self.offsets = starts
        self.size = int(sum(sizes))
        st = [int(x) for x in starts]
        self.q = slice(st[_k.L_Q], st[_k.L_Q] + nv)
        self.qp = slice(st[_k.L_QP], st[_k.L_QP] + nq)
        self.v = slice(st[_k.L_V], st[_k.L_V] + nv)
        self.scalars = slice(st[_k.L_FN], self.size)
        self.vehicle_slices = []
        self.contact_slices = []
        for i, veh in enumerate(vehicles):
            o, oq, m, mq = team.offsets[i], team.offsets_q[i], veh.pm.nv, veh.pm.nq
            self.vehicle_slices.append((slice(st[_k.L_Q] + o, st[_k.L_Q] + o + m),
                                        slice(st[_k.L_V] + o, st[_k.L_V] + o + m),
                                        slice(st[_k.L_THR] + 4 * i, st[_k.L_THR] + 4 * i + 4),
                                        slice(st[_k.L_A] + o, st[_k.L_A] + o + m),
                                        slice(st[_k.L_QP] + oq, st[_k.L_QP] + oq + mq)))
            self.contact_slices.append((slice(st[_k.L_ANC] + 3 * i, st[_k.L_ANC] + 3 * i + 3),
                                        slice(st[_k.L_FE] + 3 * i, st[_k.L_FE] + 3 * i + 3)))
        # each vehicle's slices with the indices of its ground scalars in the scalar list (_unpack)
        self.vehicle_slices_scalars = [(sl, tuple(k * n + i for k in range(5, 10)))
                                       for i, sl in enumerate(self.vehicle_slices)]
        ob = st[_k.L_OBJ]
        self.object_slices = (slice(ob, ob + 3), slice(ob + 3, ob + 6), slice(ob + 6, ob + 10),
                              slice(ob + 10, ob + 13), slice(ob + 13, ob + 16))
        self.f_env = slice(st[_k.L_FENV], st[_k.L_FENV] + 3)
        # sensor block: per vehicle q_WB (4), ω_B, accel_B, p_WB, v_WB (3 each), θ, θ̇ (m each), F/T (3);
        # then the mocap p, v (3 each), q (4), ω_W (3)
        so = np.zeros((n + 1, 8), dtype=np.int64)
        self.sense_slices = []
        at = 0
        for i, veh in enumerate(vehicles):
            m = veh.qm.n_arm
            sl = []
            for col, k in enumerate((4, 3, 3, 3, 3, m, m, 3)):
                so[i, col] = at
                sl.append(slice(at, at + k))
                at += k
            self.sense_slices.append(tuple(sl))
        so[n, 0] = at
        self.mocap_slices = (slice(at, at + 3), slice(at + 3, at + 6), slice(at + 6, at + 10), slice(at + 10, at + 13))
        self.sense_size = at + 13
        self.sense_offsets = so


def _se3_rows(vec: Any, n: int) -> Arr:
    """An (n, 12) view of a Pinocchio std::vector of SE3 (rotation column-major, then translation)."""
    rots = [vec[k].rotation for k in range(n)]
    trans = [vec[k].translation for k in range(n)]
    addr = [r.__array_interface__["data"][0] for r in rots]
    stride = addr[1] - addr[0] if n > 1 else 96
    for k in range(n):
        if (addr[k] != addr[0] + k * stride or rots[k].strides != (8, 24)
                or trans[k].__array_interface__["data"][0] != addr[k] + 72):
            raise RuntimeError("unexpected Pinocchio memory layout of an SE3 vector")
    return np.lib.stride_tricks.as_strided(rots[0], shape=(n, 12), strides=(stride, 8))


def _vec6_rows(vec: Any, n: int) -> Arr:
    """An (n, 6) view of a Pinocchio std::vector of Motion or Force (linear, then angular)."""
    views = [vec[k].vector for k in range(n)]
    addr = [v.__array_interface__["data"][0] for v in views]
    stride = addr[1] - addr[0] if n > 1 else 48
    for k in range(n):
        if addr[k] != addr[0] + k * stride or views[k].strides != (8,):
            raise RuntimeError("unexpected Pinocchio memory layout of a Motion/Force vector")
    return np.lib.stride_tricks.as_strided(views[0], shape=(n, 6), strides=(stride, 8))
