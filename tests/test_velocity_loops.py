"""Velocity loops on MuJoCo vehicles: hover, step responses, limits, rates, vectorisation.

Measured with the default gains and rates (dt 2.5 ms, loops at 100 Hz), quadrotor, commands of
2.5 m/s and 0.075 rad/s from hover at yaw 0.7 rad, no drag: overshoot 2.4 % in U and V, 1.5 %
in W and 7.8 % in yaw rate; within 10 % of the command from 0.73 s (U, V), 0.65 s (W) and
0.1 s (yaw rate) on; peak tilt 23 deg (the 4 m/s^2 acceleration limit). The hover tests sag
6 mm at most.
"""

from dataclasses import dataclass

import mujoco
import numpy as np
import pytest

from controllers.vehicle.allocation import ControlAllocator
from controllers.vehicle.model import VehicleModel
from controllers.vehicle.tuning import derive_gains
from controllers.vehicle.velocity_loops import (
    LoopRates,
    VelocityLoopController,
    VelocityLoopGains,
    yaw_of,
)
from tests.test_vehicle_model import MODEL_NAMES, SINGLE_SITE_XML, models


@dataclass
class Flight:
    """Time series of one simulated flight, sampled at the loop rate."""

    t: np.ndarray  # (k,) s
    p: np.ndarray  # (k, 3) m, world
    v: np.ndarray  # (k, 3) m/s, world
    psi: np.ndarray  # (k,) rad, unwrapped
    tilt: np.ndarray  # (k,) rad
    ctrl: np.ndarray  # (k, n_act)
    vehicle: VehicleModel


def yaw_quat(psi: float, roll: float = 0.0, pitch: float = 0.0) -> np.ndarray:
    """Quaternion of Rz(psi) Ry(pitch) Rx(roll) via MuJoCo's own composition."""
    q = np.array([1.0, 0, 0, 0])
    for axis, angle in (([0, 0, 1], psi), ([0, 1, 0], pitch), ([1, 0, 0], roll)):
        step = np.zeros(4)
        mujoco.mju_axisAngle2Quat(step, np.array(axis, float), angle)
        mujoco.mju_mulQuat(q, q.copy(), step)
    return q


def fly(
    model: mujoco.MjModel,
    root: str,
    seconds: float,
    v_cmd: np.ndarray,
    psi_dot_cmd: float = 0.0,
    *,
    quat: np.ndarray | None = None,
    gains: VelocityLoopGains | None = None,
    rates: LoopRates | None = None,
    force: np.ndarray | None = None,
) -> Flight:
    """Fly one vehicle from rest at its model pose under a constant world-velocity command."""
    rates = LoopRates() if rates is None else rates
    model.opt.timestep = rates.dt
    vehicle = VehicleModel.from_mujoco(model, root)
    body = model.body(root).id
    qadr = model.jnt_qposadr[model.body_jntadr[body]]
    vadr = model.jnt_dofadr[model.body_jntadr[body]]
    data = mujoco.MjData(model)
    if quat is not None:
        data.qpos[qadr + 3 : qadr + 7] = quat
    mujoco.mj_forward(model, data)
    loops = VelocityLoopController(vehicle, 1, gains, rates)
    loops.reset(data.xmat[body].reshape(1, 3, 3))
    if force is not None:
        data.xfrc_applied[body, :3] = force
    steps = round(seconds * rates.f_inner)
    log = {key: [] for key in ("p", "v", "psi", "tilt", "ctrl")}
    for _ in range(steps):
        R = data.xmat[body].reshape(1, 3, 3)
        out = loops.update(
            R,
            data.qvel[None, vadr : vadr + 3],
            data.qvel[None, vadr + 3 : vadr + 6],
            np.asarray(v_cmd, float)[None],
            np.array([psi_dot_cmd]),
        )
        data.ctrl[list(vehicle.actuator_ids)] = out.ctrl[0]
        mujoco.mj_step(model, data, rates.n_physics)
        mujoco.mj_kinematics(model, data)
        R = data.xmat[body].reshape(3, 3)
        log["p"].append(data.qpos[qadr : qadr + 3].copy())
        log["v"].append(data.qvel[vadr : vadr + 3].copy())
        log["psi"].append(yaw_of(R[None])[0])
        log["tilt"].append(np.arccos(min(R[2, 2], 1.0)))
        log["ctrl"].append(out.ctrl[0].copy())
    arrays = {key: np.array(value) for key, value in log.items()}
    arrays["psi"] = np.unwrap(arrays["psi"])
    return Flight(t=np.arange(1, steps + 1) * rates.T_inner, vehicle=vehicle, **arrays)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_hover_holds_altitude_and_uses_the_allocated_hover_controls(name):
    """From rest, tipped by 0.15 rad roll and -0.1 rad pitch, zero velocity command, 10 s."""
    model, root = models()[name]
    z0 = model.body(root).pos[2]
    flight = fly(model, root, 10.0, np.zeros(3), quat=yaw_quat(0.3, roll=0.15, pitch=-0.1))
    assert np.max(np.abs(flight.p[:, 2] - z0)) < 0.05
    assert flight.tilt[-1] < 1e-3
    v = flight.vehicle
    hover = ControlAllocator(v).allocate(np.array([v.T_hover]), np.zeros((1, 3))).ctrl[0]
    np.testing.assert_allclose(flight.ctrl[-1], hover, rtol=1e-4, atol=1e-4)


STEP_AXES = {"U": 0, "V": 1, "W": 2, "yaw rate": 3}


@pytest.mark.parametrize("axis", STEP_AXES)
def test_step_response_settles_within_10_percent_in_2_s(axis):
    model, root = models()["quadrotor"]
    psi0 = 0.7
    rz = np.array([[np.cos(psi0), -np.sin(psi0), 0], [np.sin(psi0), np.cos(psi0), 0], [0, 0, 1]])
    body_cmd = np.zeros(3)
    psi_dot = 0.0
    if axis == "yaw rate":
        psi_dot = 0.075
    else:
        body_cmd[STEP_AXES[axis]] = 2.5
    gains = VelocityLoopGains()
    flight = fly(model, root, 5.0, rz @ body_cmd, psi_dot, quat=yaw_quat(psi0), gains=gains)
    if axis == "yaw rate":
        response = np.gradient(flight.psi, flight.t) / psi_dot
        others = flight.v
    else:
        v_body = flight.v @ rz  # rows: R_z^T v; yaw stays at psi0 without a yaw command
        response = v_body[:, STEP_AXES[axis]] / 2.5
        others = np.delete(v_body, STEP_AXES[axis], axis=1)
    late = flight.t >= 2.0
    assert np.all(np.abs(response[late] - 1.0) <= 0.1)
    assert response.max() - 1.0 < 0.1  # overshoot (measured values in the module docstring)
    assert np.max(np.abs(others[late])) < 0.1
    assert flight.tilt.max() <= gains.tilt_max
    v = flight.vehicle
    assert np.all((flight.ctrl >= v.ctrl_min) & (flight.ctrl <= v.ctrl_max))


def test_tilt_limit_holds_when_acceleration_is_not_limited():
    model, root = models()["quadrotor"]
    gains = VelocityLoopGains(a_max_xy=30.0, tilt_max=0.35)
    flight = fly(model, root, 3.0, np.array([8.0, 0.0, 0.0]), gains=gains)
    assert flight.tilt.max() == pytest.approx(0.35, abs=0.03)
    assert flight.v[-1, 0] > 7.0


def test_climbing_at_full_demand_keeps_controls_within_ranges():
    model, root = models()["quadrotor"]
    flight = fly(model, root, 3.0, np.array([6.0, -6.0, 6.0]), 1.0)
    v = flight.vehicle
    assert np.all((flight.ctrl >= v.ctrl_min - 1e-12) & (flight.ctrl <= v.ctrl_max + 1e-12))
    assert np.any(np.isclose(flight.ctrl, v.ctrl_max))  # the demand did saturate
    assert flight.tilt.max() <= VelocityLoopGains().tilt_max
    assert flight.v[-1, 2] > 5.0


def test_integral_action_rejects_a_constant_force():
    model, root = models()["hexarotor"]
    flight = fly(model, root, 12.0, np.array([1.0, 0.0, 0.0]), force=np.array([-2.0, 1.0, -3.0]))
    np.testing.assert_allclose(flight.v[-1], [1.0, 0.0, 0.0], atol=0.03)


def test_vectorised_loops_equal_one_loop_per_vehicle():
    model, root = models()["quadrotor"]
    vehicle = VehicleModel.from_mujoco(model, root)
    rng = np.random.default_rng(4)
    n = 3
    R = np.stack([mujoco_matrix(yaw_quat(*rng.uniform(-0.3, 0.3, 3))) for _ in range(n)])
    together = VelocityLoopController(vehicle, n)
    alone = [VelocityLoopController(vehicle, 1) for _ in range(n)]
    together.reset(R)
    for i in range(n):
        alone[i].reset(R[i : i + 1])
    for _ in range(3):
        v, omega, v_cmd = (rng.standard_normal((n, 3)) for _ in range(3))
        psi_dot = rng.uniform(-0.1, 0.1, n)
        out = together.update(R, v, omega, v_cmd, psi_dot)
        for i in range(n):
            one = alone[i].update(
                R[i : i + 1], v[i : i + 1], omega[i : i + 1], v_cmd[i : i + 1], psi_dot[i : i + 1]
            )
            np.testing.assert_allclose(out.ctrl[i], one.ctrl[0])
            np.testing.assert_allclose(out.a_cmd[i], one.a_cmd[0])


def mujoco_matrix(quat: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, quat)
    return out.reshape(3, 3)


def test_rates_count_whole_steps():
    rates = LoopRates(dt=0.0025, f_inner=100.0, T_c=0.2)
    assert (rates.n_physics, rates.n_inner) == (4, 20)
    assert rates.T_inner == pytest.approx(0.01)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"dt": 0.003}, r"1/f_inner = 0.01 s must be a whole multiple of dt = 0.003 s"),
        ({"T_c": 0.205}, r"T_c = 0.205 s must be a whole multiple of 1/f_inner = 0.01 s"),
        ({"f_inner": 300.0, "dt": 0.0025}, "1/f_inner"),
        ({"dt": 0.0}, "dt must be positive"),
    ],
)
def test_rates_that_do_not_divide_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LoopRates(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"K_R": -1.0}, "K_R must be positive"),
        ({"a_max_xy": float("nan")}, "a_max_xy must be positive"),
        ({"tilt_max": 1.6}, "tilt_max must be below"),
    ],
)
def test_bad_gains_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        VelocityLoopGains(**kwargs)


def test_vertical_acceleration_limit_must_leave_thrust_positive():
    model, root = models()["quadrotor"]
    vehicle = VehicleModel.from_mujoco(model, root)
    with pytest.raises(ValueError, match="a_max_z must be below g"):
        VelocityLoopController(vehicle, 1, VelocityLoopGains(a_max_z=10.0))


def test_derived_gains_slow_the_cascade_in_time_by_s():
    """Theory (controllers/vehicle/tuning.py): scaling every horizontal bandwidth by s and the
    integral gain by s^2 makes the horizontal response the reference's, slowed by 1/s. The
    single-site model with a tenth of its roll/pitch moment range has a tenth of the angular
    acceleration, so s = sqrt(0.8 alpha / 80); a small U step (no acceleration limit) then
    follows v_weak(t) = v_ref(s t)."""
    strong_model = mujoco.MjModel.from_xml_string(SINGLE_SITE_XML)
    weak_model = mujoco.MjModel.from_xml_string(
        SINGLE_SITE_XML.replace(
            'gear="0 0 0 1 0 0" ctrlrange="-1 1"', 'gear="0 0 0 1 0 0" ctrlrange="-0.1 0.1"'
        ).replace('gear="0 0 0 0 1 0" ctrlrange="-1 1"', 'gear="0 0 0 0 1 0" ctrlrange="-0.1 0.1"')
    )
    strong = derive_gains(VehicleModel.from_mujoco(strong_model, "craft"))
    weak = derive_gains(VehicleModel.from_mujoco(weak_model, "craft"))
    assert strong.s_rp == 1.0
    alpha = min(weak.authority.alpha_max[:2])
    assert alpha == pytest.approx(0.1 / VehicleModel.from_mujoco(weak_model, "craft").J[0, 0])
    s = weak.s_rp
    assert s == pytest.approx(np.sqrt(0.8 * alpha / 80.0)) and 0.3 < s < 0.7
    step = np.array([0.3, 0.0, 0.0])
    ref = fly(strong_model, "craft", 4.0, step, gains=strong.gains)
    slow = fly(weak_model, "craft", 4.0 / s, step, gains=weak.gains)
    v_slow_at = np.interp(ref.t / s, slow.t, slow.v[:, 0])
    np.testing.assert_allclose(v_slow_at / 0.3, ref.v[:, 0] / 0.3, atol=0.02)  # measured 0.007
    assert np.all(np.abs(slow.ctrl[:, 1:3]) < 0.1 - 1e-9)  # roll/pitch never saturate
