"""Frame conversions against known vectors, closed forms and independent constructions."""

import numpy as np
import pytest

from bridge import frames

EAST, NORTH, UP = np.eye(3)


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _angle_diff(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


def _random_attitudes(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.4, 1.4, n), rng.uniform(-np.pi, np.pi, n)]
    )


@pytest.mark.parametrize(
    ("enu", "ned"),
    [(EAST, [0, 1, 0]), (NORTH, [1, 0, 0]), (UP, [0, 0, -1]), ([1, 2, 3], [2, 1, -3])],
)
def test_world_vectors_known(enu, ned):
    np.testing.assert_array_equal(frames.enu_to_ned(enu), ned)
    np.testing.assert_array_equal(frames.ned_to_enu(ned), enu)


@pytest.mark.parametrize(
    ("flu", "frd"),
    [([1, 0, 0], [1, 0, 0]), ([0, 1, 0], [0, -1, 0]), ([0, 0, 1], [0, 0, -1])],
)
def test_body_vectors_known(flu, frd):
    np.testing.assert_array_equal(frames.flu_to_frd(flu), frd)
    np.testing.assert_array_equal(frames.frd_to_flu(frd), flu)


def test_change_of_basis_matrices_are_rotations_and_involutions():
    # Both frame pairs are right-handed: M and M_b are half-turns, their own inverses.
    for m in (frames.ENU_TO_NED, frames.FLU_TO_FRD):
        np.testing.assert_array_equal(m @ m, np.eye(3))
        assert np.linalg.det(m) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("psi_enu", "psi_ned"),
    [(0.0, np.pi / 2), (np.pi / 2, 0.0), (np.pi, -np.pi / 2), (-np.pi / 2, -np.pi)],
)
def test_yaw_known(psi_enu, psi_ned):
    """East is 90 deg in NED, north is 0, west is -90, south is +-180."""
    assert _angle_diff(frames.yaw_enu_to_ned(psi_enu), psi_ned) < 1e-12
    assert _angle_diff(frames.yaw_ned_to_enu(psi_ned), psi_enu) < 1e-12


def test_yaw_is_wrapped():
    psi = frames.yaw_enu_to_ned(np.linspace(-10.0, 10.0, 101))
    assert np.all(psi >= -np.pi) and np.all(psi < np.pi)


def test_random_round_trips():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(frames.ned_to_enu(frames.enu_to_ned(v)), v)
    np.testing.assert_allclose(frames.frd_to_flu(frames.flu_to_frd(v)), v)
    psi = rng.uniform(-np.pi, np.pi, 50)
    assert np.all(_angle_diff(frames.yaw_ned_to_enu(frames.yaw_enu_to_ned(psi)), psi) < 1e-12)
    att = _random_attitudes(rng, 50)
    back = frames.attitude_ned_to_enu(frames.attitude_enu_to_ned(att))
    assert np.all(_angle_diff(back, att) < 1e-9)


def test_rotation_matches_elementary_product_and_lead_formula():
    rng = np.random.default_rng(1)
    for phi, theta, psi in _random_attitudes(rng, 20):
        r = frames.rotation_from_euler([phi, theta, psi])
        np.testing.assert_allclose(r, _rz(psi) @ _ry(theta) @ _rx(phi), atol=1e-12)
        c, s = np.cos, np.sin
        lead = np.array(
            [
                [c(theta) * c(psi), s(phi) * s(theta) * c(psi) - c(phi) * s(psi),
                 c(phi) * s(theta) * c(psi) + s(phi) * s(psi)],
                [c(theta) * s(psi), s(phi) * s(theta) * s(psi) + c(phi) * c(psi),
                 c(phi) * s(theta) * s(psi) - s(phi) * c(psi)],
                [-s(theta), s(phi) * c(theta), c(phi) * c(theta)],
            ]
        )  # fmt: skip
        np.testing.assert_allclose(r, lead, atol=1e-12)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_euler_from_rotation_inverts():
    att = _random_attitudes(np.random.default_rng(2), 100)
    np.testing.assert_allclose(frames.euler_from_rotation(frames.rotation_from_euler(att)), att)


def test_attitude_closed_form():
    """Roll keeps its sign, pitch flips (nose-up is negative about FLU's y), yaw is pi/2 - psi."""
    att = _random_attitudes(np.random.default_rng(3), 100)
    ned = frames.attitude_enu_to_ned(att)
    expected = np.column_stack([att[:, 0], -att[:, 1], np.pi / 2 - att[:, 2]])
    assert np.all(_angle_diff(ned, expected) < 1e-9)


def test_attitude_consistent_with_rotating_vectors():
    rng = np.random.default_rng(4)
    att = _random_attitudes(rng, 100)
    b_flu = rng.normal(size=(100, 3))
    world_enu = frames.body_to_world(att, b_flu)
    world_ned = frames.body_to_world(frames.attitude_enu_to_ned(att), frames.flu_to_frd(b_flu))
    np.testing.assert_allclose(frames.enu_to_ned(world_enu), world_ned, atol=1e-12)


def test_nose_up_pitch():
    att_enu = np.array([0.0, -0.3, 0.0])  # rotation about the left axis by -0.3: nose up
    assert frames.body_to_world(att_enu, [1.0, 0.0, 0.0])[2] > 0
    att_ned = frames.attitude_enu_to_ned(att_enu)
    np.testing.assert_allclose(att_ned, [0.0, 0.3, np.pi / 2], atol=1e-12)
    assert frames.body_to_world(att_ned, [1.0, 0.0, 0.0])[2] < 0  # NED: up is -z


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _expm_so3(w: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(w)
    k = _skew(w / angle)
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * k @ k


def test_yaw_rate_matches_integrated_attitude():
    """psi_dot from body rates equals a finite difference of yaw along R_dot = R [w]x."""
    rng = np.random.default_rng(5)
    dt = 1e-6
    for att, rates in zip(_random_attitudes(rng, 20), rng.normal(size=(20, 3)), strict=True):
        r_next = frames.rotation_from_euler(att) @ _expm_so3(rates * dt)
        psi_next = frames.euler_from_rotation(r_next)[2]
        numeric = np.angle(np.exp(1j * (psi_next - att[2]))) / dt
        assert frames.yaw_rate_from_body_rates(att, rates) == pytest.approx(numeric, rel=1e-4)


def test_yaw_rate_sign_follows_yaw_conversion():
    psi, rate, dt = 0.4, 0.7, 1e-6
    numeric = (frames.yaw_enu_to_ned(psi + rate * dt) - frames.yaw_enu_to_ned(psi)) / dt
    assert frames.yaw_rate_enu_to_ned(rate) == pytest.approx(numeric, rel=1e-6)
    assert frames.yaw_rate_ned_to_enu(frames.yaw_rate_enu_to_ned(rate)) == rate


def test_vectorised_over_leading_axes():
    rng = np.random.default_rng(6)
    att = _random_attitudes(rng, 12).reshape(3, 4, 3)
    rates = rng.normal(size=(3, 4, 3))
    ned = frames.attitude_enu_to_ned(att)
    psi_dot = frames.yaw_rate_from_body_rates(att, rates)
    assert ned.shape == (3, 4, 3) and psi_dot.shape == (3, 4)
    assert frames.rotation_from_euler(att).shape == (3, 4, 3, 3)
    for i in range(3):
        for j in range(4):
            np.testing.assert_allclose(ned[i, j], frames.attitude_enu_to_ned(att[i, j]))
            assert psi_dot[i, j] == pytest.approx(
                frames.yaw_rate_from_body_rates(att[i, j], rates[i, j])
            )


@pytest.mark.parametrize(
    "call",
    [
        lambda: frames.enu_to_ned([1.0, 2.0]),
        lambda: frames.flu_to_frd(1.0),
        lambda: frames.rotation_from_euler(np.zeros((2, 4))),
        lambda: frames.euler_from_rotation(np.eye(2)),
    ],
)
def test_bad_shapes_raise(call):
    with pytest.raises(ValueError, match="shape"):
        call()
