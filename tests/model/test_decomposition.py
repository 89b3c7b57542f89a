"""The decomposition (3)-(5) proven numerically on the Pinocchio model (random states)."""

import numpy as np
import pinocchio as pin
import pytest

from qmhil.config import LinkConfig, VehicleConfig
from qmhil.model import build_qm_model, coriolis_matrix_E, decompose, inertia_decomposed

VEHICLE = VehicleConfig(
    base_mass_kg=2.0,
    base_inertia_kgm2=(0.03, 0.04, 0.05),
    arm_mount_B_m=(0.05, 0.01, 0.08),
    links=(LinkConfig(mass_kg=0.5, length_m=0.4), LinkConfig(mass_kg=0.4, length_m=0.3)),
)


def _random_state(qm, rng):
    q = np.concatenate([rng.normal(size=3), rng.uniform(-0.6, 0.6, 3), rng.uniform(-1.5, 1.5, qm.n_arm)])
    v = rng.normal(size=qm.nv)
    return q, v


@pytest.fixture(scope="module")
def qm():
    return build_qm_model(VEHICLE)


def test_inertia_block_diagonal_in_pL_r(qm):
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, v = _random_state(qm, rng)
        Mt = inertia_decomposed(qm, q)
        d = decompose(qm, q, v)
        assert np.abs(Mt[:3, 3:]).max() < 1e-12
        np.testing.assert_allclose(Mt[:3, :3], d.m_L * np.eye(3), atol=1e-12)
        assert d.m_L == pytest.approx(2.9)
        np.testing.assert_allclose(d.M_E, d.M_E.T, atol=1e-14)
        assert np.linalg.eigvalsh(d.M_E).min() > 0


def test_com_acceleration_independent_of_internal_torques(qm):
    """p̈_L from forward dynamics does not change with any torque on r (base torques or joints)."""
    rng = np.random.default_rng(2)
    model, data = qm.model, qm.data
    for _ in range(10):
        q, v = _random_state(qm, rng)
        tau0 = np.zeros(qm.nv)
        tau0[:3] = rng.normal(size=3) * 10  # some thrust-like force on the base translation
        accs = []
        for k in range(4):
            tau = tau0.copy()
            if k:
                tau[3:] += rng.normal(size=qm.nv - 3) * 5
            a = pin.aba(model, data, q, v, tau)
            pin.centerOfMass(model, data, q, v, a)
            accs.append(np.array(data.acom[0]))
        for a in accs[1:]:
            np.testing.assert_allclose(a, accs[0], atol=1e-9)


def test_gravity_absent_from_internal_dynamics(qm):
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, v = _random_state(qm, rng)
        g = pin.computeGeneralizedGravity(qm.model, qm.data, q)
        T_inv = np.eye(qm.nv)
        T_inv[:3, 3:] = -pin.jacobianCenterOfMass(qm.model, qm.data, q, False)[:, 3:]
        g_t = T_inv.T @ g
        assert np.abs(g_t[3:]).max() < 1e-12
        np.testing.assert_allclose(g_t[:3], [0, 0, -2.9 * 9.81], atol=1e-12)


def test_MEdot_minus_2CE_is_skew(qm):
    """Ṁ_E − 2C_E skew, with C_E from the Christoffel symbols of Pinocchio's M_E(r); the decomposition's
    C_E ṙ (from RNEA) equals C_E ṙ of that matrix, so the passivity identity holds for what the loops use."""
    rng = np.random.default_rng(4)
    for _ in range(10):
        q, v = _random_state(qm, rng)
        M_E, C_E = coriolis_matrix_E(qm, q, v)
        d = decompose(qm, q, v)
        np.testing.assert_allclose(d.M_E, M_E, atol=1e-12)
        np.testing.assert_allclose(d.C_E_rdot, C_E @ d.rdot, atol=1e-6)
        eps = 1e-6
        Mp = decompose(qm, pin.integrate(qm.model, q, v * eps), v).M_E
        Mm = decompose(qm, pin.integrate(qm.model, q, -v * eps), v).M_E
        S = (Mp - Mm) / (2 * eps) - 2 * C_E
        assert np.abs(S + S.T).max() < 1e-6
        assert abs(d.rdot @ ((Mp - Mm) / (2 * eps)) @ d.rdot - 2 * d.rdot @ d.C_E_rdot) < 1e-6


def test_end_effector_velocity_relation(qm):
    """ṗ_e = ṗ_L + B ṙ (5) and p̈_e = p̈_L + B r̈ + Ḃṙ against Pinocchio's frame kinematics."""
    rng = np.random.default_rng(5)
    model, data = qm.model, qm.data
    for _ in range(10):
        q, v = _random_state(qm, rng)
        d = decompose(qm, q, v)
        np.testing.assert_allclose(d.v_e_W, d.v_L_W + d.B @ d.rdot, atol=1e-12)
        a = rng.normal(size=qm.nv)
        pin.forwardKinematics(model, data, q, v, a)
        pin.updateFramePlacements(model, data)
        a_e = pin.getFrameClassicalAcceleration(model, data, qm.ee_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        pin.centerOfMass(model, data, q, v, a)
        a_L = np.array(data.acom[0])
        rddot = qm.perm @ a[3:]
        np.testing.assert_allclose(np.array(a_e.linear), a_L + d.B @ rddot + d.Bdot_rdot, atol=1e-9)


def test_internal_dynamics_match_forward_dynamics(qm):
    """M_E r̈ + C_E ṙ = τ_E with τ_E = [T⁻ᵀ τ]_r, r̈ from ABA: (4) holds for the full model."""
    rng = np.random.default_rng(6)
    model, data = qm.model, qm.data
    for _ in range(10):
        q, v = _random_state(qm, rng)
        tau = rng.normal(size=qm.nv) * 3
        a = pin.aba(model, data, q, v, tau)
        d = decompose(qm, q, v)
        J_com_r_pin = d.J_com_r @ qm.perm  # back to Pinocchio order
        tau_E = qm.perm @ (tau[3:] - J_com_r_pin.T @ tau[:3])
        np.testing.assert_allclose(d.M_E @ (qm.perm @ a[3:]) + d.C_E_rdot, tau_E, atol=1e-9)
        # and (3): m_L p̈_L + g_L = τ_L
        pin.centerOfMass(model, data, q, v, a)
        np.testing.assert_allclose(d.m_L * np.array(data.acom[0]) + d.g_L, tau[:3], atol=1e-9)


def test_manipulability_zero_at_singularity(qm):
    q = np.zeros(qm.nq)
    d_straight = decompose(qm, q, np.zeros(qm.nv))
    q[7] = 1.0
    d_bent = decompose(qm, q, np.zeros(qm.nv))
    assert d_straight.sigma < 1e-9
    assert d_bent.sigma > 1e-3
