"""MujocoPlant: Euler angles, the velocity-command mapping, flights, contacts, divergence."""

import dataclasses
import json

import mujoco
import numpy as np
import pytest

from controllers import kinematics
from controllers.vehicle.velocity_loops import LoopRates, VelocityLoopGains
from mjdmpc.sim import mujoco_vehicles, physics_step
from mjdmpc.sim.actuation import UnsupportedActuatorError
from mjdmpc.sim.mujoco_plant import (
    Disturbances,
    MujocoPlant,
    MujocoVehicles,
    SafetyBounds,
    SimulationUnstableError,
    quat_to_euler_zyx,
)
from mjdmpc.sim.plant import PlantStep
from mjdmpc.sim.scene import MODEL_PATH, build_scene
from tests.vehicle_fixtures import assert_fly_alike, climbing_turn

T_C = 0.2


def composed_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rz(psi) Ry(theta) Rx(phi) as a quaternion, composed with MuJoCo's quaternion product."""
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for axis, angle in (([0, 0, 1], psi), ([0, 1, 0], theta), ([1, 0, 0], phi)):
        step = np.zeros(4)
        mujoco.mju_axisAngle2Quat(step, np.array(axis, float), angle)
        mujoco.mju_mulQuat(q, q.copy(), step)
    return q


def test_quat_to_euler_inverts_an_independent_composition():
    rng = np.random.default_rng(5)
    euler = np.column_stack(
        [
            rng.uniform(-np.pi, np.pi, 200),
            rng.uniform(-1.5, 1.5, 200),
            rng.uniform(-np.pi, np.pi, 200),
        ]
    )
    quats = np.array([composed_quat(*e) for e in euler])
    np.testing.assert_allclose(quat_to_euler_zyx(quats), euler, atol=1e-9)
    np.testing.assert_allclose(quat_to_euler_zyx(-quats), euler, atol=1e-9)  # q and -q agree
    for q, e in zip(quats[:20], euler[:20], strict=True):
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q)
        np.testing.assert_allclose(R.reshape(3, 3), kinematics.rotation_matrix(*e), atol=1e-12)


def test_quat_to_euler_at_gimbal_lock_keeps_the_rotation():
    q = composed_quat(0.3, np.pi / 2, 0.2)
    phi, theta, psi = quat_to_euler_zyx(q)
    assert theta == pytest.approx(np.pi / 2, abs=1e-6)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    np.testing.assert_allclose(
        kinematics.rotation_matrix(phi, theta, psi), R.reshape(3, 3), atol=1e-6
    )


@pytest.fixture(scope="module")
def two_uavs() -> MujocoPlant:
    return MujocoPlant(
        np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]), np.array([0.0, np.pi / 2]), T_C
    )


def test_reset_gives_the_start_state_on_the_ground(two_uavs):
    state = two_uavs.reset()
    np.testing.assert_allclose(state, [[0, 0, 0, 0, 0, 0], [5, 0, 0, 0, 0, np.pi / 2]], atol=1e-9)


def test_constant_command_moves_the_state_accordingly(two_uavs):
    """Climb at W = 1 m/s, then add U = 1 m/s: the yawed vehicle moves along world y."""
    state0 = two_uavs.reset()
    u = np.zeros((2, 6))
    u[:, kinematics.W] = 1.0
    for _ in range(10):
        step = two_uavs.step(u)
    assert isinstance(step, PlantStep)
    assert step.state[:, kinematics.Z] == pytest.approx(2.0, abs=0.3)
    u[:, kinematics.U] = 1.0
    for _ in range(15):
        step = two_uavs.step(u)
    moved = step.state[:, :3] - state0[:, :3]
    assert moved[0, 0] == pytest.approx(3.0, abs=0.5) and abs(moved[0, 1]) < 0.05
    assert moved[1, 1] == pytest.approx(3.0, abs=0.5) and abs(moved[1, 0]) < 0.05
    assert np.all(moved[:, 2] == pytest.approx(5.0, abs=0.4))
    np.testing.assert_allclose(step.info["v_w"], [[1, 0, 1], [0, 1, 1]], atol=0.1)
    n_inner = round(T_C * 100)
    assert step.fine_positions.shape == (n_inner, 2, 3)
    np.testing.assert_array_equal(step.fine_positions[-1], step.state[:, :3])
    assert np.all(np.diff(step.fine_positions[:, :, 2], axis=0) > 0)  # climbing within T_c
    summary = two_uavs.summary()
    json.dumps(summary)
    assert summary["sim_time_s"] == pytest.approx(25 * T_C)
    assert not summary["uav_collision"] and summary["first_uav_contact_time_s"] is None
    K_v = two_uavs.controller.gains.K_v_xy  # the 1 m/s step in U asks for K_v * 1 m/s^2 at most
    assert summary["tilt_max_deg"] < np.degrees(np.arctan(K_v * 1.0 / 9.81)) + 1.0
    for key in ("v_cmd_w", "v_w", "tilt_max", "saturated", "v_err_rms", "euler_measured"):
        assert step.info[key].shape[0] == 2


@pytest.mark.parametrize("n", [1, 2, 7])
def test_the_loops_command_is_the_kinematic_models_derivative_bit_for_bit(n):
    """The plant's command (each sine and cosine once) against
    kinematics.derivative_entries at [x, y, z, phi_c, theta_c, psi], psi measured."""
    plant = MujocoPlant(
        np.zeros((n, 3)) + np.arange(n)[:, None] * [3.0, 0.0, 0.0], np.zeros(n), T_C
    )
    rng = np.random.default_rng(n)
    for _ in range(20):
        virtual = rng.uniform(-1.0, 1.0, (n, 2))
        R = kinematics.rotation_matrix(*rng.uniform(-np.pi, np.pi, (3, n)))
        u = rng.normal(0.0, 1.0, (n, 6))
        plant._virtual[:] = virtual
        v_cmd = np.empty((3, n))
        psi_dot = plant._command(R, np.ascontiguousarray(u.T), v_cmd)
        psi = np.arctan2(R[:, 1, 0], R[:, 0, 0])
        state = (None, None, None, virtual[:, 0], virtual[:, 1], psi)
        rates = kinematics.derivative_entries(state, tuple(u.T), np.sin, np.cos)
        np.testing.assert_array_equal(v_cmd, np.array(rates[: kinematics.PHI]))
        np.testing.assert_array_equal(psi_dot, rates[kinematics.PSI])
        T = plant.rates.T_inner
        np.testing.assert_array_equal(
            plant._virtual[:, 0], virtual[:, 0] + T * rates[kinematics.PHI]
        )
        np.testing.assert_array_equal(
            plant._virtual[:, 1], virtual[:, 1] + T * rates[kinematics.THETA]
        )


def test_virtual_roll_and_pitch_follow_the_commanded_rates(two_uavs):
    """P, Q integrate into the MPC's roll and pitch; the vehicle tracks R(phi_c, theta_c, psi) u."""
    two_uavs.reset()
    u = np.zeros((2, 6))
    u[:, kinematics.W] = 1.0
    for _ in range(5):
        two_uavs.step(u)
    u[:, kinematics.P] = 0.05
    u[:, kinematics.Q] = -0.04
    for _ in range(10):
        step = two_uavs.step(u)
    expected = kinematics.rk4_step(np.array([[0, 0, 0, 0, 0, 0.0]]), u[:1], 2.0)[0]
    np.testing.assert_allclose(step.state[:, kinematics.PHI], expected[kinematics.PHI], atol=2e-3)
    np.testing.assert_allclose(
        step.state[:, kinematics.THETA], expected[kinematics.THETA], atol=2e-3
    )
    psi = step.state[:, kinematics.PSI]
    R = kinematics.rotation_matrix(step.state[:, 3], step.state[:, 4], psi)
    w_cmd = np.einsum("nij,j->ni", R, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(step.info["v_cmd_w"], w_cmd, atol=0.01)
    assert np.all(np.abs(step.info["euler_measured"][:, :2]) < 0.05)  # real attitude near level


def test_mass_mismatch_and_motor_lag_edit_the_simulated_model_only():
    """The loops keep the nominal mass; their velocity integrator carries the extra weight.

    Theory: the integral term settles at (s - 1) g (nominal-mass units), so the altitude lost,
    the integral of the velocity error, is (s - 1) g / K_i_z = 0.25 * 9.81 / 1.0 = 2.45 m.
    """
    dist = Disturbances(mass_scale=1.25, motor_tau=0.03, c_d=0.0)
    plant = MujocoPlant(np.array([[0.0, 0.0, 5.0]]), np.zeros(1), T_C, disturbances=dist)
    root = plant.model.body("uav0/base").id
    assert plant.model.body_subtreemass[root] == pytest.approx(1.25 * plant.vehicle.m)
    assert plant.vehicle.m == pytest.approx(1.2)
    np.testing.assert_allclose(plant.vehicles.groups[0].actuation.taus, 0.03)
    for _ in range(100):
        step = plant.step(np.zeros((1, 6)))
    K_i_z = plant.controller.gains.K_i_z
    assert 5.0 - step.state[0, 2] == pytest.approx(0.25 * 9.81 / K_i_z, rel=0.05)
    assert abs(step.info["v_w"][0, 2]) < 0.02


def test_wind_pushes_and_the_loops_hold_velocity():
    dist = Disturbances(wind=(4.0, 0.0, 0.0), gust_std=0.5)
    plant = MujocoPlant(
        np.array([[0.0, 0.0, 5.0]]),
        np.zeros(1),
        T_C,
        disturbances=dist,
        rng=np.random.default_rng(7),
    )
    steps = [plant.step(np.zeros((1, 6))) for _ in range(40)]
    assert steps[3].state[0, 0] > 0.02  # drift downwind before the integrator catches up
    assert abs(steps[-1].info["v_w"][0, 0]) < 0.3
    assert steps[-1].info["tilt_max"][0] > 0.03  # leaning into the wind


def test_uav_uav_contact_is_counted_and_ground_contact_is_not():
    plant = MujocoPlant(np.array([[0.0, 0.0, 2.0], [0.9, 0.0, 2.0]]), np.array([0.0, np.pi]), T_C)
    u = np.zeros((2, 6))
    for _ in range(3):
        plant.step(u)
    assert not plant.summary()["uav_collision"]
    u[:, kinematics.U] = 1.0  # head-on
    for _ in range(5):
        plant.step(u)
    summary = plant.summary()
    assert summary["uav_collision"] and summary["first_uav_contact_pair"] == [0, 1]
    assert 0.6 < summary["first_uav_contact_time_s"] < 1.6
    assert summary["uav_contact_samples"] > 0


def test_resting_on_the_ground_counts_no_uav_contact(two_uavs):
    two_uavs.reset()
    u = np.zeros((2, 6))
    u[:, kinematics.W] = -0.5  # pressed onto the ground: the hulls carry load
    for _ in range(5):
        two_uavs.step(u)
    model, data = two_uavs.model, two_uavs.data
    ground = model.geom("ground").id
    pairs = data.contact.geom[: data.ncon]
    on_ground = pairs[(pairs == ground).any(axis=1)].max(axis=1)
    owners = [model.body(model.geom_bodyid[g]).name.split("/")[0] for g in on_ground]
    # a cylinder standing on a plane: MuJoCo gives three or four support points
    assert owners.count("uav0") >= 3 and owners.count("uav1") >= 3
    assert not two_uavs.summary()["uav_collision"]


def test_sluggish_motors_lose_the_vehicle_and_raise():
    """A 0.5 s motor lag under a 25 1/s rate loop: the attitude oscillation grows until it flips."""
    plant = MujocoPlant(
        np.array([[0.0, 0.0, 10.0]]), np.zeros(1), T_C, disturbances=Disturbances(motor_tau=0.5)
    )
    u = np.zeros((1, 6))
    u[0, kinematics.U] = 1.0
    with pytest.raises(SimulationUnstableError, match=r"uav0 lost attitude control at t = \d"):
        for _ in range(50):
            plant.step(u)
    assert plant.summary()["tilt_max_deg"] > 30.0


def test_nan_state_raises_with_mujocos_warning(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    plant = MujocoPlant(np.array([[0.0, 0.0, 3.0], [4.0, 0.0, 3.0]]), np.zeros(2), T_C)
    plant.step(np.zeros((2, 6)))
    plant.data.qvel[plant.model.jnt_dofadr[1]] = np.nan
    # the first physics step carries the NaN into the pose, which MuJoCo checks first
    with pytest.raises(SimulationUnstableError, match=r"mjWARN_BADQPOS at t = 0.2\d* s .*uav1"):
        plant.step(np.zeros((2, 6)))


def test_runaway_speed_raises_naming_the_vehicle():
    plant = MujocoPlant(
        np.array([[0.0, 0.0, 3.0], [4.0, 0.0, 3.0]]),
        np.zeros(2),
        T_C,
        bounds=SafetyBounds(v_max=1.5),
    )
    u = np.zeros((2, 6))
    u[1, kinematics.U] = 2.5
    with pytest.raises(SimulationUnstableError, match=r"uav1 ran away at t = .* above 1.5 m/s"):
        for _ in range(20):
            plant.step(u)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mass_scale": 0.0}, "mass_scale must be positive"),
        ({"motor_tau": -0.1}, "motor_tau must be finite and non-negative"),
        ({"wind": (1.0, 0.0, 0.0), "c_d": 0.0}, "need c_d > 0"),
    ],
)
def test_bad_disturbances_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Disturbances(**kwargs)


def test_rates_that_do_not_divide_t_c_are_refused():
    with pytest.raises(ValueError, match="T_c = 0.25 s must be a whole multiple"):
        MujocoPlant(np.zeros((1, 3)), np.zeros(1), 0.25, f_inner=40.0 / 3.0)


def test_bad_command_shape_is_refused(two_uavs):
    with pytest.raises(ValueError, match=r"shape \(2, 6\)"):
        two_uavs.step(np.zeros((3, 6)))


def test_a_mixed_fleet_flies_each_vehicle_as_it_flies_alone():
    """One group of loops per model: far apart and off the ground, a quadrotor and a hexarotor
    in one scene follow exactly what each does in a scene of its own."""
    starts = np.array([[0.0, 0.0, 3.0], [8.0, 0.0, 3.0]])
    yaws = np.array([0.3, -0.4])
    u = np.zeros((2, 6))
    u[:, kinematics.U] = [1.0, 0.5]
    u[:, kinematics.W] = [0.5, -0.3]
    u[:, kinematics.R] = [0.05, -0.05]
    mixed = MujocoPlant(starts, yaws, T_C, model_path=["quadrotor", "hexarotor"])
    alone = [
        MujocoPlant(starts[i : i + 1], yaws[i : i + 1], T_C, model_path=name)
        for i, name in enumerate(("quadrotor", "hexarotor"))
    ]
    for _ in range(10):
        together = mixed.step(u).state
        apart = [plant.step(u[i : i + 1]).state[0] for i, plant in enumerate(alone)]
    np.testing.assert_allclose(together, np.array(apart), atol=1e-9)
    summary = mixed.summary()
    assert summary["vehicle"] == ["quadrotor", "hexarotor"]
    assert summary["vehicle_gains"]["hexarotor"]["c_d"] == pytest.approx(0.25 * 2.0 / 1.2)
    assert [g.vehicle.n_act for g in mixed.vehicles.groups] == [4, 6]


@pytest.mark.parametrize(
    ("vehicle", "motor_tau"),
    [("quadrotor", 0.0), ("quadrotor", 0.03), (["quadrotor", "hexarotor", "nanoquad"], 0.0)],
)
def test_views_bound_once_fly_as_indexing_data_at_every_step(vehicle, motor_tau):
    """The fleet's views of ``qpos``, ``qvel``, ``qfrc_applied``, ``xmat`` and ``xfrc_applied``
    (bound at construction) fly bit for bit as indexing ``data`` at every step does (the path
    of a scene whose vehicles' entries are not consecutive), with and without actuator lags,
    in the default drag."""
    starts = np.array([[0.0, 0.0, 1.0], [4.0, 0.0, 1.0], [0.0, 4.0, 1.0]])
    yaws = np.array([0.3, -1.0, 2.0])
    dist = Disturbances(motor_tau=motor_tau)
    bound, indexed = (
        MujocoPlant(starts, yaws, T_C, model_path=vehicle, disturbances=dist) for _ in range(2)
    )
    indexed.vehicles._views = mujoco_vehicles._FleetViews(None, None, None, None, None)
    assert bound.vehicles._views.qfrc is not None and bound.vehicles._views.xmat is not None
    a = assert_fly_alike(bound, indexed, climbing_turn(), 5)
    assert a.state[:, kinematics.Z].min() > 1.1  # it climbed


@pytest.mark.parametrize(("vehicle", "motor_tau"), [("quadrotor", 0.03), ("nanoquad", 0.0)])
def test_actuator_wrenches_fly_as_mujocos_own_site_actuators(vehicle, motor_tau):
    """The plant's scene has no actuators; the wrench it applies per physics step gives the
    trajectory MuJoCo's site actuators (and their filterexact lag) give, to rounding."""
    starts, yaws = np.array([[0.0, 0.0, 3.0], [3.0, 0.0, 3.0]]), np.array([0.3, -1.0])
    rates = LoopRates(dt=0.0025, f_inner=100.0, T_c=0.01)
    dist = Disturbances(c_d=0.0, motor_tau=motor_tau)
    fleet = MujocoVehicles(starts, yaws, rates, model_path=vehicle, disturbances=dist)
    spec = build_scene(fleet.entries[0].path, starts, yaws, timestep=rates.dt)
    for actuator in spec.actuators if motor_tau else ():
        actuator.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
        actuator.dynprm[0] = motor_tau
    reference = spec.compile()
    data = mujoco.MjData(reference)
    mujoco.mj_forward(reference, data)
    v, group = fleet.vehicle, fleet.groups[0]
    rng = np.random.default_rng(3)
    for _ in range(60):
        ctrl = v.ctrl_min + (v.ctrl_max - v.ctrl_min) * rng.uniform(0.35, 0.65, (2, v.n_act))
        group.actuation.set_ctrl(ctrl)
        fleet._fly(fleet.rotations)  # the loops bypassed: both fly the same controls
        fleet._R, fleet._twist = fleet._measure()
        data.ctrl[:] = ctrl.ravel()
        mujoco.mj_step(reference, data, rates.n_physics)
    assert fleet.model.nu == 0 and np.abs(data.qvel).max() > 0.5  # it moved
    np.testing.assert_allclose(fleet.data.qpos, data.qpos, atol=1e-10)
    np.testing.assert_allclose(fleet.data.qvel, data.qvel, atol=1e-9)


def test_physics_step_is_chosen_from_the_fastest_loop_and_lag():
    """h = T / ceil(T / h_max) with h_max = 2 * 0.025 rad / omega_fast (and half the contact
    time constant): the quadrotor's 20 1/s rate loop gives 2.5 ms, a 30 ms motor lag 10/7 ms,
    a cascade slowed to s = 0.25 (its vertical velocity gain, 5 1/s, the fastest) 10 ms."""
    quad = VelocityLoopGains()
    slow = dataclasses.replace(
        quad, K_omega_xy=5.0, K_omega_z=5.0, K_R=2.0, K_yaw=0.5, K_v_xy=0.875
    )
    assert physics_step.fastest_rate([quad]) == 20.0
    assert physics_step.from_dynamics(20.0, 0.01) == pytest.approx(0.0025)
    assert physics_step.from_dynamics(physics_step.fastest_rate([quad], [0.03]), 0.01) == (
        pytest.approx(0.01 / 7)
    )
    assert physics_step.fastest_rate([slow]) == 5.0  # K_v_z
    assert physics_step.from_dynamics(5.0, 0.01) == pytest.approx(0.01)
    assert physics_step.from_dynamics(1.0, 0.01, tau_contact=0.01) == pytest.approx(0.005)
    for omega in (3.0, 7.0, 20.0, 33.3, 80.0):
        h = physics_step.from_dynamics(omega, 0.01)
        assert omega * h / 2.0 <= physics_step.PHASE_ERROR_MAX + 1e-12
        assert round(0.01 / h) * h == pytest.approx(0.01)
    plant = MujocoPlant(np.zeros((1, 3)), np.zeros(1), T_C)
    assert plant.rates.dt == pytest.approx(0.0025) and plant.rates.n_physics == 4
    lagged = MujocoPlant(
        np.zeros((1, 3)), np.zeros(1), T_C, disturbances=Disturbances(motor_tau=0.03)
    )
    assert lagged.rates.dt == pytest.approx(0.01 / 7) and lagged.rates.n_physics == 7


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            ('<general name="thrust_fr"', '<general name="thrust_fr" dyntype="integrator"'),
            r"actuator 'thrust_fr' of 'base' has dynamics mjDYN_INTEGRATOR",
        ),
        (
            (
                '<site name="rotor_fr" pos=" 0.12 -0.12 0.035" size="0.005"/>',
                '<body name="hub_fr" pos="0.12 -0.12 0.035"><joint name="spin" axis="0 0 1"/>'
                '<geom size="0.01" mass="0.001"/><site name="rotor_fr" size="0.005"/></body>',
            ),
            r"actuator 'thrust_fr' of 'base': its site is on body 'hub_fr', which a joint moves",
        ),
    ],
    ids=["integrator", "jointed-site"],
)
def test_actuators_the_plant_cannot_apply_as_mujoco_would_are_refused(tmp_path, edit, message):
    text = MODEL_PATH.read_text().replace(
        'meshdir="meshes"', f'meshdir="{MODEL_PATH.parent}/meshes"'
    )
    assert edit[0] in text
    path = tmp_path / "edited.xml"
    path.write_text(text.replace(edit[0], edit[1]))
    with pytest.raises(UnsupportedActuatorError, match=message):
        MujocoPlant(np.array([[0.0, 0.0, 1.0]]), np.zeros(1), T_C, model_path=path)
