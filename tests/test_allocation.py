"""Control allocation: hover split, exact unsaturated allocation, saturation priorities."""

import numpy as np
import pytest

from controllers.vehicle.allocation import ControlAllocator
from controllers.vehicle.model import FZ, TX, TY, TZ, VehicleModel
from tests.test_vehicle_model import MODEL_NAMES, compile_quadrotor, models


@pytest.fixture(scope="module")
def vehicles() -> dict[str, VehicleModel]:
    return {name: VehicleModel.from_mujoco(m, root) for name, (m, root) in models().items()}


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_hover_controls_split_the_weight(vehicles, name):
    v = vehicles[name]
    result = ControlAllocator(v).allocate(np.array([v.T_hover]), np.zeros((1, 3)))
    expected = {
        "quadrotor": np.full(4, v.m * v.g / 4),
        "hexarotor": np.full(6, v.m * v.g / 6),
        "single-site": np.array([v.m * v.g, 0.0, 0.0, 0.0]),
    }[name]
    np.testing.assert_allclose(result.ctrl[0], expected, atol=1e-12)
    np.testing.assert_allclose(v.B @ result.ctrl[0], [0, 0, v.m * v.g, 0, 0, 0], atol=1e-12)
    assert not result.saturated[0]


def test_hover_controls_scale_with_the_mass_written_in_the_mjcf():
    base = VehicleModel.from_mujoco(compile_quadrotor(), "base")
    heavy_model = compile_quadrotor(lambda xml: xml.replace('mass="0.64"', 'mass="1.04"'))
    heavy = VehicleModel.from_mujoco(heavy_model, "base")
    assert heavy.m == pytest.approx(1.6)
    u = [
        ControlAllocator(v).allocate(np.array([v.T_hover]), np.zeros((1, 3))).ctrl[0]
        for v in (base, heavy)
    ]
    np.testing.assert_allclose(u[1] / u[0], 1.6 / 1.2)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_feasible_demands_are_met_exactly(vehicles, name):
    v = vehicles[name]
    rng = np.random.default_rng(1)
    n = 50
    thrust = v.T_hover * rng.uniform(0.8, 1.2, n)
    torque = 0.02 * rng.standard_normal((n, 3)) * [1, 1, 0.2]
    result = ControlAllocator(v).allocate(thrust, torque)
    assert not result.saturated.any()
    wrench = result.ctrl @ v.B.T
    np.testing.assert_allclose(wrench[:, FZ], thrust, atol=1e-9)
    np.testing.assert_allclose(wrench[:, [TX, TY, TZ]], torque, atol=1e-9)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_any_demand_gives_controls_within_the_ranges(vehicles, name):
    v = vehicles[name]
    rng = np.random.default_rng(2)
    n = 400
    thrust = v.T_max * rng.uniform(-0.5, 1.5, n)
    torque = rng.standard_normal((n, 3)) * rng.choice([0.01, 1.0, 10.0], (n, 1))
    result = ControlAllocator(v).allocate(thrust, torque)
    assert np.all(result.ctrl >= v.ctrl_min - 1e-12)
    assert np.all(result.ctrl <= v.ctrl_max + 1e-12)
    np.testing.assert_allclose(result.ctrl @ v.B[[FZ, TX, TY, TZ]].T[:, 1:], result.torque)
    # Roll/pitch keep their direction, yaw its sign: scaling never flips a demand.
    kept_rp = (result.torque[:, :2] * torque[:, :2]).sum(axis=1)
    assert np.all(kept_rp >= -1e-12)
    assert np.all(result.torque[:, 2] * torque[:, 2] >= -1e-12)


def test_yaw_gives_way_before_roll_and_pitch(vehicles):
    v = vehicles["quadrotor"]
    torque = np.array([[0.3, -0.2, 2.0]])  # far more yaw than the rotors' drag can give
    result = ControlAllocator(v).allocate(np.array([v.T_hover]), torque)
    assert result.saturated[0] and result.s_rp[0] == 1.0 and 0.0 < result.s_yaw[0] < 1.0
    np.testing.assert_allclose(result.torque[0, :2], torque[0, :2], atol=1e-9)
    assert 0.0 < result.torque[0, 2] < 2.0


def test_collective_thrust_gives_way_before_torques(vehicles):
    v = vehicles["quadrotor"]
    torque = np.array([[0.2, 0.1, 0.01]])
    result = ControlAllocator(v).allocate(np.array([v.T_max]), torque)
    assert result.saturated[0] and result.s_rp[0] == 1.0 and result.s_yaw[0] == 1.0
    np.testing.assert_allclose(result.torque[0], torque[0], atol=1e-9)
    assert result.thrust[0] < v.T_max


def test_too_much_roll_is_scaled_keeping_its_direction(vehicles):
    v = vehicles["quadrotor"]
    torque = np.array([[30.0, 10.0, 0.0]])
    result = ControlAllocator(v).allocate(np.array([v.T_hover]), torque)
    assert 0.0 < result.s_rp[0] < 1.0
    np.testing.assert_allclose(result.torque[0, :2], result.s_rp[0] * torque[0, :2], atol=1e-9)
    assert np.any(np.isclose(result.ctrl[0], v.ctrl_min)) and np.any(
        np.isclose(result.ctrl[0], v.ctrl_max)
    )


def reference_max_scale(lo, hi, a, base, d, samples=4001):
    """Slow reference: the largest s on a grid for which some thrust on a grid fits."""
    T_grid = np.linspace(-5.0, 60.0, samples)
    best = 0.0
    for s in np.linspace(0.0, 1.0, 201):
        u = base + T_grid[:, None] * a + s * d
        if np.any(np.all((u >= lo - 1e-9) & (u <= hi + 1e-9), axis=1)):
            best = s
    return best


@pytest.mark.parametrize("name", ["quadrotor", "hexarotor", "single-site"])
def test_max_scale_matches_a_brute_force_search(vehicles, name):
    v = vehicles[name]
    alloc = ControlAllocator(v)
    M_pinv = np.linalg.pinv(v.B[[FZ, TX, TY, TZ]])
    rng = np.random.default_rng(3)
    for _ in range(5):
        base = (M_pinv[:, 1:] @ (0.05 * rng.standard_normal(3)))[None]
        d = (M_pinv[:, 1:] @ rng.standard_normal(3) * 2.0)[None]
        s = alloc.max_scale(base, d)[0]
        expected = reference_max_scale(v.ctrl_min, v.ctrl_max, M_pinv[:, 0], base[0], d[0])
        assert s == pytest.approx(expected, abs=0.006)


def test_allocation_is_vectorised_over_vehicles(vehicles):
    v = vehicles["hexarotor"]
    alloc = ControlAllocator(v)
    thrust = np.array([v.T_hover, 2 * v.T_max, 0.5 * v.T_hover])
    torque = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.5], [0.05, -0.05, 0.01]])
    together = alloc.allocate(thrust, torque).ctrl
    one_by_one = [alloc.allocate(thrust[i : i + 1], torque[i : i + 1]).ctrl[0] for i in range(3)]
    np.testing.assert_allclose(together, one_by_one)
