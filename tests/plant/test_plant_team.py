"""The plant's one-model-for-the-team dynamics and its compiled kernels, against Pinocchio and closed forms."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from qmhil.config import load_scenario
from qmhil.plant import ContactState, Plant, VehicleState


@pytest.fixture(scope="module", params=["configs/paper_fig5.toml", "configs/transport6.toml"])
def plant(request):
    return Plant(load_scenario(request.param))


def _random_team_state(pl, rng):
    qs = [rng.normal(size=veh.qm.nq) * 0.3 for veh in pl.vehicles]
    vs = [rng.normal(size=veh.qm.nv) for veh in pl.vehicles]
    return qs, vs


def test_team_aba_is_each_vehicles_aba(plant):
    """ABA of the appended team model equals each vehicle's own ABA (same external forces)."""
    tm, rng = plant._team, np.random.default_rng(1)
    for _ in range(5):
        qs, vs = _random_team_state(plant, rng)
        taus = [rng.normal(size=veh.qm.nv) for veh in plant.vehicles]
        fexts, expected = [], []
        for i, veh in enumerate(plant.vehicles):
            f = pin.StdVec_Force()
            for _ in range(veh.qm.model.njoints):
                f.append(pin.Force(rng.normal(size=6)))
            fexts.append(f)
            expected.append(pin.aba(veh.qm.model, veh.qm.data, qs[i], vs[i], taus[i], f))
            for j in range(1, veh.qm.model.njoints):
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
        model, data = veh.qm.model, veh.qm.data
        pin.forwardKinematics(model, data, qs[i], vs[i])
        pin.updateFramePlacement(model, data, veh.qm.ee_frame)
        fr = tm.ee_frames[i]
        np.testing.assert_array_equal(tm.oMf[fr, 9:], data.oMf[veh.qm.ee_frame].translation)
        np.testing.assert_array_equal(tm.oMf[fr, :9].reshape(3, 3, order="F"), data.oMf[veh.qm.ee_frame].rotation)
        jb = tm.base_joints[i]
        np.testing.assert_array_equal(tm.vel[jb, 3:], data.v[2].angular)
        v_e = pin.getFrameVelocity(model, data, veh.qm.ee_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).linear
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
        s, vehicles=tuple(VehicleState(v.q.copy(), v.v.copy(), v.rotor_thrust_N.copy(), v.a.copy())
                          for v in s.vehicles),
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
    for veh, vs, vn in zip(pl.vehicles, s.vehicles, out.vehicles, strict=True):
        tau = np.zeros(veh.qm.nv)
        tau[6:] = -np.array([lk[1] for lk in veh.links]) * vs.v[6:]
        fext = pin.StdVec_Force()
        for _ in range(veh.qm.model.njoints):
            fext.append(pin.Force.Zero())
        def f(q, v, tau=tau, fext=fext, veh=veh):
            return pin.aba(veh.qm.model, veh.qm.data, q, v, tau, fext)
        k1 = f(vs.q, vs.v)
        k2 = f(vs.q + 0.5 * dt * vs.v, vs.v + 0.5 * dt * k1)
        k3 = f(vs.q + 0.5 * dt * (vs.v + 0.5 * dt * k1), vs.v + 0.5 * dt * k2)
        k4 = f(vs.q + dt * (vs.v + 0.5 * dt * k2), vs.v + dt * k3)
        v_new = vs.v + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        np.testing.assert_allclose(vn.v, v_new, rtol=0, atol=1e-12)
        np.testing.assert_allclose(vn.a, k1, rtol=0, atol=1e-12)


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
