"""The plant's one-model-for-the-team dynamics and its compiled kernels, against Pinocchio and closed forms."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from qmhil.config import load_scenario
from qmhil.plant import ContactState, Plant, VehicleState, physics


@pytest.fixture(scope="module", params=["configs/paper_fig5.toml", "configs/transport6.toml"])
def plant(request):
    return Plant(load_scenario(request.param))


def _random_team_state(pl, rng):
    """Random plant configurations (unit base quaternions) and velocities of each vehicle's plant model."""
    qs = []
    for veh in pl.vehicles:
        q = rng.normal(size=veh.pm.nq) * 0.3
        q[3:7] = rng.normal(size=4)
        q[3:7] /= np.linalg.norm(q[3:7])
        qs.append(q)
    vs = [rng.normal(size=veh.pm.nv) for veh in pl.vehicles]
    return qs, vs


def test_team_aba_is_each_vehicles_aba(plant):
    """ABA of the appended team model equals each vehicle's own ABA (same external forces)."""
    tm, rng = plant._team, np.random.default_rng(1)
    for _ in range(5):
        qs, vs = _random_team_state(plant, rng)
        taus = [rng.normal(size=veh.pm.nv) for veh in plant.vehicles]
        fexts, expected = [], []
        for i, veh in enumerate(plant.vehicles):
            f = pin.StdVec_Force()
            for _ in range(veh.pm.model.njoints):
                f.append(pin.Force(rng.normal(size=6)))
            fexts.append(f)
            expected.append(pin.aba(veh.pm.model, veh.pm.data, qs[i], vs[i], taus[i], f))
            for j in range(1, veh.pm.model.njoints):
                tm.fext_rows[tm.base_joints[i] - 2 + j] = f[j].vector
        q, v, tau = np.concatenate(qs), np.concatenate(vs), np.concatenate(taus)
        got = pin.aba(tm.model, tm.data, q, v, tau, tm.fext)
        np.testing.assert_array_equal(got, np.concatenate(expected))
    tm.fext_rows[:] = 0.0


def test_storage_views_read_the_kinematics(plant):
    """The kernels' views of data.oMi/oMf/v hold what Pinocchio's accessors return, and the kernel's
    end-effector velocity is Pinocchio's LOCAL_WORLD_ALIGNED frame velocity."""
    tm, rng = plant._team, np.random.default_rng(2)
    qs, vs = _random_team_state(plant, rng)
    pin.forwardKinematics(tm.model, tm.data, np.concatenate(qs), np.concatenate(vs))
    pin.updateFramePlacements(tm.model, tm.data)
    for i, veh in enumerate(plant.vehicles):
        model, data = veh.pm.model, veh.pm.data
        pin.forwardKinematics(model, data, qs[i], vs[i])
        pin.updateFramePlacement(model, data, veh.pm.ee_frame)
        fr = tm.ee_frames[i]
        np.testing.assert_array_equal(tm.oMf[fr, 9:], data.oMf[veh.pm.ee_frame].translation)
        np.testing.assert_array_equal(tm.oMf[fr, :9].reshape(3, 3, order="F"), data.oMf[veh.pm.ee_frame].rotation)
        jb = tm.base_joints[i]
        np.testing.assert_array_equal(tm.vel[jb, 3:], data.v[2].angular)
        v_e = pin.getFrameVelocity(model, data, veh.pm.ee_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).linear
        je, pl = tm.ee_joints[i], tm.ee_placement[i]
        v_loc = tm.vel[je, :3] + np.cross(tm.vel[je, 3:], pl)
        np.testing.assert_allclose(tm.oMi[je, :9].reshape(3, 3, order="F") @ v_loc, v_e, rtol=0, atol=1e-14)


def test_step_from_a_rebuilt_state_is_the_same(plant):
    """The step reuses its own output block; a state rebuilt from copies gives bit-identical results."""
    s = plant.initial_state()
    n, m = len(plant.vehicles), plant._lay.max_arm
    rng = np.random.default_rng(3)
    for _ in range(20):
        s = plant.step(s, 0.4 + 0.1 * rng.random((n, 4)), rng.normal(size=(n, m)))
    copy = dataclasses.replace(
        s, vehicles=tuple(dataclasses.replace(v, q=v.q.copy(), v=v.v.copy(), rotor_thrust_N=v.rotor_thrust_N.copy(),
                                              a=v.a.copy(), q_plant=v.q_plant.copy()) for v in s.vehicles),
        contacts=tuple(dataclasses.replace(c, anchor_O=c.anchor_O.copy(), f_e_W=c.f_e_W.copy()) for c in s.contacts),
        object=dataclasses.replace(s.object, p_W=s.object.p_W.copy()))
    u, tau = 0.4 + 0.1 * rng.random((n, 4)), rng.normal(size=(n, m))
    a = plant.step(s, u, tau)
    a_sense = plant.sense(a, np.random.default_rng(5))
    b = plant.step(copy, u, tau)
    b_sense = plant.sense(b, np.random.default_rng(5))
    for va, vb in zip(a.vehicles, b.vehicles, strict=True):
        np.testing.assert_array_equal(va.q, vb.q)
        np.testing.assert_array_equal(va.v, vb.v)
    np.testing.assert_array_equal(a.object.q_WO, b.object.q_WO)
    for x, y in zip(a_sense[0], b_sense[0], strict=True):
        np.testing.assert_array_equal(x.ft_S, y.ft_S)
        np.testing.assert_array_equal(x.q_WB, y.q_WB)
    assert (a.slip_events, a.contact_losses) == (b.slip_events, b.contact_losses)


def test_free_contact_leaves_the_dynamics_to_pinocchio():
    """Contacts released, no motors: one step is RK4 of pin.aba with the per-vehicle model."""
    pl = Plant(load_scenario("configs/paper_fig5.toml"))
    s = pl.initial_state()
    free = tuple(ContactState(100.0 * veh.normal_O, False, False, np.zeros(3), 0.0, 0.0, 0.0) for veh in pl.vehicles)
    s = dataclasses.replace(s, contacts=free, vehicles=tuple(VehicleState(v.q, v.v, np.zeros(4), v.a)
                                                              for v in s.vehicles))
    n, m = len(pl.vehicles), pl._lay.max_arm
    out = pl.step(s, np.zeros((n, 4)), np.zeros((n, m)))
    dt = pl.dt_s
    rng = np.random.default_rng(4)
    # and from a tumbling state (near the ZYX chart's pitch singularity, spinning)
    tumbling = dataclasses.replace(s, vehicles=tuple(
        VehicleState(np.concatenate([v.q[:3], [0.3, 1.5, -2.0], v.q[6:]]), rng.normal(size=v.v.size) * 5.0,
                     np.zeros(4), v.a) for v in s.vehicles))
    out_t = pl.step(tumbling, np.zeros((n, 4)), np.zeros((n, m)))
    for start, end in ((s, out), (tumbling, out_t)):
        for veh, vs, vn in zip(pl.vehicles, start.vehicles, end.vehicles, strict=True):
            _assert_rkmk_step(veh, vs, vn, dt)


def _assert_rkmk_step(veh, vs, vn, dt):
    """One plant step of a free vehicle is Runge-Kutta-Munthe-Kaas of pin.aba on its plant model: stage
    configurations q0 ⊕ u (pin.integrate), base-rotation rates Jexp3(u)⁻¹ ω (Pinocchio's right Jacobian)."""
    model, data = veh.pm.model, veh.pm.data
    tau = np.zeros(veh.pm.nv)
    tau[6:] = -np.array([lk[1] for lk in veh.links]) * vs.v[6:]
    fext = pin.StdVec_Force()
    for _ in range(model.njoints):
        fext.append(pin.Force.Zero())
    q0 = physics._plant_configuration(vs.q, veh.qm.n_arm)

    def rates(u, v):  # the local coordinates' rate at q0 ⊕ u with velocity v
        k = v.copy()
        k[3:6] = np.linalg.solve(pin.Jexp3(u[3:6]), v[3:6])
        return k

    def acc(u, v):
        return pin.aba(model, data, pin.integrate(model, q0, u), v, tau, fext)

    v0 = vs.v
    a1 = acc(np.zeros_like(v0), v0)
    k1 = v0
    u2, v2 = 0.5 * dt * k1, v0 + 0.5 * dt * a1
    k2, a2 = rates(u2, v2), acc(u2, v2)
    u3, v3 = 0.5 * dt * k2, v0 + 0.5 * dt * a2
    k3, a3 = rates(u3, v3), acc(u3, v3)
    u4, v4 = dt * k3, v0 + dt * a3
    k4, a4 = rates(u4, v4), acc(u4, v4)
    q_new = pin.integrate(model, q0, dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4))
    v_new = v0 + dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
    np.testing.assert_allclose(vn.v, v_new, rtol=0, atol=1e-11)
    np.testing.assert_allclose(vn.a, a1, rtol=0, atol=1e-11)
    np.testing.assert_allclose(vn.q_plant[:3], q_new[:3], rtol=0, atol=1e-14)
    np.testing.assert_allclose(vn.q_plant[7:], q_new[7:], rtol=0, atol=1e-14)
    assert min(np.abs(vn.q_plant[3:7] - q_new[3:7]).max(), np.abs(vn.q_plant[3:7] + q_new[3:7]).max()) < 1e-14
    # the output configuration is its ZYX chart: the same base rotation
    R_out = pin.rpy.rpyToMatrix(vn.q[5], vn.q[4], vn.q[3])
    np.testing.assert_allclose(R_out, pin.Quaternion(q_new[3:7]).toRotationMatrix(), rtol=0, atol=1e-12)


def test_environment_block_contact_closed_form():
    """fig4's block: a sphere pressed into the face y = 0.14 by 1 cm, sliding along x: normal force k·pen − d·v_n
    along −y, friction −μ f_n along the slide, torque of the force at the contact point."""
    sc = load_scenario("configs/paper_fig4.toml")
    pl = Plant(sc)
    b = sc.environment.blocks[0]
    rad = sc.object.size_m[0]
    face = b.center_W_m[1] - b.half_extents_m[1]
    p = np.array([0.0, face - rad + 0.01, -1.5])
    v = np.array([0.2, 0.003, 0.0])
    f, tau, touching = pl._environment(p, v, np.eye(3), np.zeros(3))
    assert touching
    fn = b.stiffness_N_per_m * 0.01 + b.damping_Ns_per_m * 0.003  # approaching: v_n = −0.003 along n = −y
    np.testing.assert_allclose(f, [-b.mu * fn, -fn, 0.0], rtol=1e-12)
    arm = np.array([0.0, rad, 0.0])
    np.testing.assert_allclose(tau, np.cross(arm, f), rtol=1e-12, atol=1e-15)
    # inside the box (centre past the face): pushed out along the nearest face
    f, _, touching = pl._environment(np.array([0.0, face + 0.02, -1.5]), np.zeros(3), np.eye(3), np.zeros(3))
    assert touching and f[1] < 0 and abs(f[0]) < 1e-12 and abs(f[2]) < 1e-12
    np.testing.assert_allclose(-f[1], b.stiffness_N_per_m * (rad + 0.02), rtol=1e-12)
    # clear of everything
    f, tau, touching = pl._environment(np.array([0.0, -0.5, -1.5]), v, np.eye(3), np.zeros(3))
    assert not touching and not f.any() and not tau.any()


def test_fast_constructors_build_the_same_dataclasses():
    from qmhil.plant import physics

    a = np.arange(3.0)
    for cls, new in ((physics.ContactState, physics._new_contact_state),
                     (physics.VehicleState, physics._new_vehicle_state),
                     (physics.ObjectMocap, physics._new_object_mocap)):
        n = len(dataclasses.fields(cls))
        args = [a] * n
        x, y = cls(*args), new(*args)
        assert type(y) is cls and x.__dict__.keys() == y.__dict__.keys()
        assert all(getattr(x, f.name) is getattr(y, f.name) for f in dataclasses.fields(cls))
        with pytest.raises(dataclasses.FrozenInstanceError):
            y.t_ns = 0
        assert dataclasses.replace(y, **{dataclasses.fields(cls)[0].name: None}) is not y


def test_load_kernels_changes_nothing():
    sc = load_scenario("configs/paper_fig5.toml")
    a, b = Plant(sc), Plant(sc)
    b.load_kernels()
    assert not b._team.fext_rows.any() and not b._team.tau.any()
    n, m = len(a.vehicles), a._lay.max_arm
    sa, sb = a.initial_state(), b.initial_state()
    for _ in range(3):
        sa, sb = a.step(sa, np.full((n, 4), 0.4), np.ones((n, m))), b.step(sb, np.full((n, 4), 0.4), np.ones((n, m)))
    for va, vb in zip(sa.vehicles, sb.vehicles, strict=True):
        np.testing.assert_array_equal(va.q, vb.q)
