"""The kinematic model against theory and an independent composition."""

import casadi as ca
import numpy as np
import pytest

from controllers import kinematics
from mjdmpc.sim.plant import KinematicPlant


def elementary(phi, theta, psi):
    cx, sx = np.cos(phi), np.sin(phi)
    cy, sy = np.cos(theta), np.sin(theta)
    cz, sz = np.cos(psi), np.sin(psi)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


@pytest.fixture
def angles():
    rng = np.random.default_rng(7)
    return rng.uniform([-np.pi, -1.4, -np.pi], [np.pi, 1.4, np.pi], size=(50, 3))


def test_rotation_is_orthonormal_and_matches_elementary_composition(angles):
    for phi, theta, psi in angles:
        r = kinematics.rotation_matrix(phi, theta, psi)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(r, elementary(phi, theta, psi), atol=1e-12)


def test_rotation_matrix_is_vectorised(angles):
    r = kinematics.rotation_matrix(angles[:, 0], angles[:, 1], angles[:, 2])
    assert r.shape == (50, 3, 3)
    np.testing.assert_allclose(r[3], elementary(*angles[3]), atol=1e-12)


def test_euler_rates_are_consistent_with_rotation(angles):
    """d/dt R(phi, theta, psi) = R skew(omega) when the Euler rates are T(phi, theta) omega."""
    rng = np.random.default_rng(8)
    h = 1e-6
    for phi, theta, psi in angles:
        omega = rng.normal(size=3)
        rates = kinematics.euler_rate_matrix(phi, theta) @ omega
        a = np.array([phi, theta, psi])
        d_r = (
            kinematics.rotation_matrix(*(a + h * rates))
            - kinematics.rotation_matrix(*(a - h * rates))
        ) / (2 * h)
        np.testing.assert_allclose(d_r, elementary(*a) @ skew(omega), atol=1e-6)


def test_derivative_uses_R_and_T(angles):
    rng = np.random.default_rng(9)
    state = np.hstack([rng.normal(size=(50, 3)), angles])
    u = rng.normal(size=(50, 6))
    d = kinematics.derivative(state, u)
    for i in range(50):
        np.testing.assert_allclose(d[i, :3], elementary(*angles[i]) @ u[i, :3], atol=1e-12)
        np.testing.assert_allclose(
            d[i, 3:], kinematics.euler_rate_matrix(*angles[i, :2]) @ u[i, 3:], atol=1e-12
        )


@pytest.mark.parametrize("theta", [np.pi / 2, -np.pi / 2, np.pi / 2 - 1e-5])
def test_singular_pitch_raises(theta):
    state = np.array([[0, 0, 0, 0.1, theta, 0.2]])
    with pytest.raises(kinematics.SingularPitchError, match="singularity"):
        kinematics.derivative(state, np.zeros((1, 6)))
    with pytest.raises(kinematics.SingularPitchError):
        kinematics.euler_rate_matrix(0.1, theta)
    plant = KinematicPlant(state, T_c=0.2)
    with pytest.raises(kinematics.SingularPitchError):
        plant.step(np.zeros((1, 6)))


def test_casadi_and_numpy_rk4_agree():
    rng = np.random.default_rng(3)
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 6)
    f = ca.Function("f", [x, u], [kinematics.casadi_rk4(x, u, 0.2)])
    for _ in range(20):
        x0 = rng.normal(size=6) * [5, 5, 5, 0.5, 0.5, 2]
        u0 = rng.normal(size=6)
        np.testing.assert_allclose(
            f(x0, u0).full().ravel(), kinematics.rk4_step(x0[None], u0[None], 0.2)[0], atol=1e-12
        )


def test_plant_integrates_finer_than_T_c_and_is_exact_on_a_straight_line():
    """Level attitude, no rates: the path is a straight line at R(psi) [U V W]."""
    psi = 0.7
    plant = KinematicPlant(np.array([[1.0, 2.0, 3.0, 0.0, 0.0, psi]]), T_c=0.2, substeps=10)
    plant.reset()
    u = np.array([[1.0, -0.5, 0.3, 0, 0, 0]])
    step = plant.step(u)
    assert step.fine_positions.shape == (10, 1, 3)
    v = elementary(0, 0, psi) @ u[0, :3]
    np.testing.assert_allclose(step.state[0, :3], [1, 2, 3] + 0.2 * v, atol=1e-12)
    np.testing.assert_allclose(step.fine_positions[4, 0], [1, 2, 3] + 0.1 * v, atol=1e-12)
    np.testing.assert_allclose(step.fine_positions[-1], step.state[:, :3])


def test_plant_rk4_converges_at_fourth_order():
    x0 = np.array([[0.0, 0.0, 0.0, 0.3, 0.2, 0.1]])
    u = np.array([[1.0, 0.5, -0.2, 0.5, 0.4, 0.3]])

    def end(substeps):
        p = KinematicPlant(x0, T_c=1.0, substeps=substeps)
        p.reset()
        return p.step(u).state

    ref = end(512)
    e1 = np.abs(end(4) - ref).max()
    e2 = np.abs(end(8) - ref).max()
    assert 12 < e1 / e2 < 20  # 2^4 = 16
