"""The compiled velocity cascade, allocation and command against the numpy ones, bit for bit."""

import numpy as np
import pytest

from controllers import kinematics
from controllers.vehicle.model import VehicleModel
from controllers.vehicle.velocity_loops import VelocityLoopController
from mjdmpc.sim import compiled_loops
from mjdmpc.sim.mujoco_plant import MujocoPlant
from tests.test_vehicle_model import MODEL_NAMES, models
from tests.vehicle_fixtures import assert_fly_alike, climbing_turn

pytestmark = pytest.mark.skipif(not compiled_loops.available(), reason="no C compiler")


@pytest.mark.parametrize("n", [1, 5, 20])
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_compiled_loops_equal_the_numpy_loops_bit_for_bit(name, n):
    """Same controls, accelerations, allocation and integrators, step after step, through
    demands that fit and demands (body rates of a few rad/s) that saturate the allocation."""
    model, root = models()[name]
    vehicle = VehicleModel.from_mujoco(model, root)
    controller, reference = VelocityLoopController(vehicle, n), VelocityLoopController(vehicle, n)
    compiled = compiled_loops.CompiledLoops(controller)
    rng = np.random.default_rng(n)
    R0 = kinematics.rotation_matrix(*rng.uniform(-0.3, 0.3, (3, n)))
    controller.reset(R0)
    reference.reset(R0)
    paths = set()
    for step in range(120):
        wild = 1.0 if step % 3 == 0 else 0.001  # a third of the steps saturate, the rest fit
        angles = rng.uniform(-0.5, 0.5, (3, n)) * [[wild], [wild], [1.0]]
        R = kinematics.rotation_matrix(*angles)
        if step % 3 == 1:  # the integrators of the wild step cleared, in both
            controller.reset(R)
            reference.reset(R)
        v, omega = rng.normal(0.0, 1.0, (n, 3)), rng.normal(0.0, 4.0 * wild, (n, 3))
        v_cmd = v + rng.normal(0.0, 5.0 * wild, (n, 3))
        psi_dot = rng.normal(0.0, 0.5 * wild, n)
        a = compiled.update(R, v, omega, v_cmd, psi_dot)
        b = reference.update(R, v, omega, v_cmd, psi_dot)
        paths.add(bool(b.allocation.saturated.any()))
        np.testing.assert_array_equal(a.accel_limited, b.accel_limited)
        np.testing.assert_array_equal(a.allocation.saturated, b.allocation.saturated)
        for x, y in (
            (a.ctrl, b.ctrl),
            (a.a_cmd, b.a_cmd),
            (a.allocation.thrust, b.allocation.thrust),
            (a.allocation.torque, b.allocation.torque),
            (a.allocation.s_rp, b.allocation.s_rp),
            (a.allocation.s_yaw, b.allocation.s_yaw),
            (controller.integrators, reference.integrators),
        ):
            np.testing.assert_array_equal(x, y)
    assert paths == {False, True}  # both the direct and the saturating allocation were taken


@pytest.mark.parametrize("vehicle", ["quadrotor", ["quadrotor", "hexarotor", "nanoquad"]])
def test_the_plant_flies_the_compiled_loops_as_the_numpy_loops(vehicle):
    """A climbing, turning flight of 2 s: the same states, bit for bit."""
    starts = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    yaws = np.array([0.3, -1.0, 2.0])
    compiled, reference = (
        MujocoPlant(starts, yaws, 0.2, model_path=vehicle, compiled=flag) for flag in (True, False)
    )
    assert all(isinstance(g.loops, compiled_loops.CompiledLoops) for g in compiled.vehicles.groups)
    assert all(g.loops is g.controller for g in reference.vehicles.groups)
    a = assert_fly_alike(compiled, reference, climbing_turn(), 10)
    assert a.state[:, kinematics.Z].min() > 0.4  # it climbed


@pytest.mark.parametrize("n", [1, 5, 20])
def test_the_compiled_command_is_the_numpy_command_bit_for_bit(n):
    """The command at the virtual state, and the advanced virtual roll and pitch, equal the
    plant's numpy command (itself kinematics.derivative_entries bit for bit)."""
    plant = MujocoPlant(np.arange(n)[:, None] * [3.0, 0.0, 0.0], np.zeros(n), 0.2, compiled=False)
    assert plant._compiled_command is None
    angles, u_rows = np.zeros((3, n)), np.zeros((6, n))
    command = compiled_loops.CompiledCommand(angles, u_rows, plant.rates.T_inner)
    rng = np.random.default_rng(n)
    for _ in range(50):
        virtual = rng.uniform(-1.5, 1.5, (n, 2))
        R = kinematics.rotation_matrix(*rng.uniform(-np.pi, np.pi, (3, n)))
        u_rows[:] = rng.normal(0.0, 2.0, (6, n))
        plant._virtual[:] = virtual
        v_cmd = np.empty((3, n))
        psi_dot = plant._command(R, u_rows, v_cmd)
        angles[:2] = virtual.T
        np.arctan2(R[:, 1, 0], R[:, 0, 0], out=angles[2])
        command()
        np.testing.assert_array_equal(command.v_cmd, v_cmd.T)
        np.testing.assert_array_equal(command.psi_dot, psi_dot)
        np.testing.assert_array_equal(angles[:2], plant._virtual.T)


@pytest.mark.parametrize("n", [1, 5, 20])
def test_the_compiled_force_turn_and_bounds_check_equal_numpy(n):
    """turn_forces writes actuation.world_force bit for bit; within_bounds answers as the
    fleet's numpy test (speeds, positions, tilt), also at a bound exactly and on a NaN."""
    from mjdmpc.sim.actuation import world_force

    rng = np.random.default_rng(n)
    qpos, qvel, qfrc = np.zeros((n, 7)), np.zeros((n, 6)), np.zeros((n, 6))
    xmat, body = np.zeros((n, 3, 3)), np.zeros((n, 6))
    v_max, w_max, p_max, tilt_max = 20.0, 30.0, 1000.0, 1.3
    bounds = np.array([v_max**2, w_max**2, p_max, np.cos(tilt_max)])
    checks = compiled_loops.CompiledFleetChecks(qpos, qvel, qfrc, xmat, body, bounds)

    def numpy_within() -> bool:
        sq = qvel * qvel
        within = np.add.reduce(sq.reshape(-1, 2, 3), axis=2) <= bounds[:2]
        return bool(
            np.logical_and.reduce(within, axis=None)
            and np.maximum.reduce(np.abs(qpos[:, :3]), axis=None) <= p_max
            and np.minimum.reduce(xmat[:, 2, 2]) >= bounds[3]
        )

    answers = set()
    for trial in range(200):
        xmat[:] = kinematics.rotation_matrix(*rng.uniform(-0.8, 0.8, (3, n)))
        body[:] = rng.normal(0.0, 5.0, (n, 6))
        qfrc[:, 3:] = body[:, 3:]
        checks.turn_forces()
        np.testing.assert_array_equal(qfrc[:, :3], world_force(xmat, body[:, :3]))
        np.testing.assert_array_equal(qfrc[:, 3:], body[:, 3:])  # the torques untouched
        qpos[:, :3] = rng.uniform(-900.0, 900.0, (n, 3))
        qvel[:] = rng.normal(0.0, 7.0, (n, 6))
        i = rng.integers(n)
        kind = trial % 6
        if kind == 1:
            qpos[i, rng.integers(3)] = rng.choice([p_max, -p_max, p_max * (1 + 1e-15), np.nan])
        elif kind == 2:
            qvel[i, :3] = [v_max, 0.0, 0.0] if trial % 12 < 6 else [np.nan, 0.0, 0.0]
        elif kind == 3:
            qvel[i, 3:] = [0.0, 0.0, w_max * rng.choice([1.0, 1.0 + 1e-15])]
        elif kind == 4:
            xmat[i, 2, 2] = rng.choice([bounds[3], np.nextafter(bounds[3], 0.0), np.nan])
        elif kind == 5:
            qvel[i, 4] = np.inf
        assert checks.within_bounds() == numpy_within()
        answers.add(checks.within_bounds())
    assert answers == {False, True}
