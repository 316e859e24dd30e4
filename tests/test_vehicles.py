"""Any multirotor MJCF flies: the built-in vehicles and published-style models of the three
classes (four thrust sites, six, one wrench site) hover, follow velocity steps, fly paper-2 on
MuJoCo with D kept; a mixed fleet flies paper-3; unflyable models are refused in one line.

Measured (distributed MPC, safe preset): paper-2 flight / min separation: quadrotor 13.30 s /
2.168 m, hexarotor 13.35 s / 2.167 m, nanoquad 13.31 s / 2.168 m, x2-style quad 13.76 s /
2.102 m, hand hexarotor 13.34 s / 2.167 m, cf2-style nano (thrust-to-weight 1.32, --limits
from-vehicle) 15.43 s / 2.132 m; the mixed paper-3 14.08 s / 2.289 m. Centralized: quadrotor
12.51 s / 2.134 m, hexarotor 12.51 s / 2.136 m, x2-style 13.33 s / 2.112 m, cf2-style nano
14.50 s / 2.012 m.
"""

import math
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from controllers.vehicle.allocation import ControlAllocator
from controllers.vehicle.model import VehicleModel
from controllers.vehicle.tuning import derive_gains
from controllers.vehicle.velocity_loops import LoopRates, VelocityLoopGains
from mjdmpc import runner, scenario
from mjdmpc.cli import build_parser, main
from mjdmpc.render import frames
from mjdmpc.runner import ControllerKind, RunRequest
from mjdmpc.sim import vehicles
from mjdmpc.sim.mujoco_plant import MujocoPlant
from mjdmpc.sim.mujoco_vehicles import Disturbances, MujocoVehicles, SimulationUnstableError
from mjdmpc.sim.scene import compile_vehicle
from mjdmpc.sim.step_response import StepAxis, step_response
from mjdmpc.sim.vehicle_limits import VehicleLimitsError
from tests.vehicle_fixtures import (
    FLYABLE,
    NANO_PUBLISHED,
    QUAD_X2,
    QUAD_X2_PUBLISHED_YAW,
    write,
)

BUILTINS = tuple(vehicles.BUILTIN)
FIXTURES = tuple(FLYABLE)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("vehicles")


def vehicle_path(folder: Path, name: str) -> str:
    """A built-in's name, or a fixture written as a file."""
    return name if name in vehicles.BUILTIN else str(write(folder, name, FLYABLE[name]))


ALL = BUILTINS + FIXTURES


def test_the_quadrotors_derived_gains_are_its_tuning():
    vehicle, tuning = vehicles.tuning_of(vehicles.BUILTIN["quadrotor"])
    derived = derive_gains(vehicle)
    assert derived.gains == vehicles.BUILTIN["quadrotor"].gains == VelocityLoopGains()
    assert derived.s_rp == derived.s_yaw == 1.0


def test_weaker_authority_slows_the_cascade_by_the_square_root(tmp_path):
    """The rate loop's demand K_omega omega_max scales with s^2, so s follows the square root of
    the angular acceleration the actuators give."""
    weak = vehicles.tuning_of(vehicles.resolve(write(tmp_path, "cf2-pub", NANO_PUBLISHED)))[1]
    alpha = min(weak.authority.alpha_max[:2])
    assert alpha == pytest.approx(1e-5 / 2.3951e-5)
    assert weak.s_rp == pytest.approx(math.sqrt(0.8 * alpha / 80.0))
    assert weak.demand_rp == pytest.approx(0.8 * alpha)  # within the authority, with margin


def test_registry_lists_names_and_resolves_paths(folder):
    assert {"quadrotor", "hexarotor", "nanoquad"} <= set(vehicles.BUILTIN)
    assert vehicles.resolve(None).name == "quadrotor"
    assert vehicles.resolve(str(vehicles.BUILTIN["hexarotor"].path)).name == "hexarotor"
    path = write(folder, "x2-style quad", QUAD_X2)
    entry = vehicles.resolve(path)
    assert entry.name == "x2-style-quad" and entry.gains is None
    with pytest.raises(ValueError, match="unknown vehicle 'nope'"):
        vehicles.resolve("nope")


@pytest.mark.parametrize("name", ALL)
def test_hover_thrust_is_the_weight_and_the_allocation_is_mujocos_wrench(folder, name):
    model, body = compile_vehicle(vehicles.resolve(vehicle_path(folder, name)).path)
    vehicle = VehicleModel.from_mujoco(model, model.body(body).name)
    hover = ControlAllocator(vehicle).allocate(np.array([vehicle.T_hover]), np.zeros((1, 3)))
    data = mujoco.MjData(model)
    adr = model.jnt_qposadr[model.body_jntadr[body]]
    data.qpos[adr : adr + 7] = [0, 0, 0, 1, 0, 0, 0]
    data.ctrl[list(vehicle.actuator_ids)] = hover.ctrl[0]
    mujoco.mj_forward(model, data)
    dof = model.jnt_dofadr[model.body_jntadr[body]]
    force = data.qfrc_actuator[dof : dof + 3]
    np.testing.assert_allclose(force, [0, 0, vehicle.m * vehicle.g], rtol=1e-12, atol=1e-12)
    torque_com = data.qfrc_actuator[dof + 3 : dof + 6] - np.cross(vehicle.r_com, force)
    np.testing.assert_allclose(torque_com, 0.0, atol=1e-12)


@pytest.mark.parametrize("name", ALL)
def test_step_responses_rise_within_the_stated_time_without_overshoot(folder, name):
    """Stated: the step reaches 90 % within the time of a ramp at half the loop's acceleration
    bound plus 0.3 s (yaw rate: 0.3 s); overshoot below 10 %; no allocation saturation."""
    path = vehicle_path(folder, name)
    _, tuning = vehicles.tuning_of(vehicles.resolve(path))
    gains = tuning.gains
    bounds = {StepAxis.U: gains.a_max_xy, StepAxis.W: gains.a_max_z}
    for axis in StepAxis:
        r = step_response(path, axis)
        stated = r.amplitude / (0.5 * bounds[axis]) + 0.3 if axis in bounds else 0.3
        assert r.rise_time < stated, (axis, r.rise_time, stated)
        assert r.overshoot < 0.1, (axis, r.overshoot)
        assert r.settling_time < stated + 0.5, (axis, r.settling_time)
        assert r.saturated_fraction < 0.01
        assert r.tilt_max_deg < math.degrees(gains.tilt_max) + 1.0


@pytest.mark.parametrize("controller", [ControllerKind.DISTRIBUTED, ControllerKind.CENTRALIZED])
@pytest.mark.parametrize("name", ALL)
def test_paper_2_on_mujoco_keeps_d_without_contact(folder, name, controller):
    path = vehicle_path(folder, name)
    entry = vehicles.resolve(path)
    needs_limits = name == "cf2-style nano"  # thrust-to-weight 1.32: slower vertical ramps
    req = RunRequest(
        scenario.paper_scenario(2),
        controller,
        "safe",
        "mujoco",
        t_max=40.0,
        vehicle=str(entry.path),
        limits_from_vehicle=needs_limits,
    )
    s = runner.execute(req, progress=False).summary()
    print(
        f"{name} {controller.value}: flight {s['flight_time_s']:.2f} s, min separation "
        f"{s['min_separation_m']:.3f} m,"
        f" saturation {s['plant_summary']['saturation_time_s']:.2f} s, tilt "
        f"{s['plant_summary']['tilt_max_deg']:.1f} deg"
    )
    assert s["error"] is None and s["reached"]
    assert s["min_separation_m"] >= s["D_m"]
    assert s["plant_summary"]["uav_collision"] is False
    assert s["plant_summary"]["vehicle"] == [entry.name] * 2
    assert s["plant_summary"]["saturation_fraction_max_uav"] < 0.01


def test_a_mixed_fleet_flies_paper_3(tmp_path):
    text = "".join(
        f"[[agents]]\nstart = {list(map(float, scenario.PAPER_STARTS[i]))}\n"
        f"goal = {list(map(float, scenario.PAPER_GOALS[i]))}\nvehicle = {v!r}\n"
        for i, v in enumerate(("quadrotor", "hexarotor", "nanoquad"))
    ).replace("'", '"')
    path = tmp_path / "mixed.toml"
    path.write_text(f'name = "mixed-3"\n{text}')
    scn = scenario.load(path)
    assert scn.vehicles == ("quadrotor", "hexarotor", "nanoquad")
    req = RunRequest(scn, ControllerKind.DISTRIBUTED, "safe", "mujoco", t_max=40.0)
    s = runner.execute(req, progress=False).summary()
    print(f"mixed paper-3: flight {s['flight_time_s']:.2f} s, sep {s['min_separation_m']:.3f} m")
    assert s["error"] is None and s["reached"]
    assert s["plant_summary"]["uav_collision"] is False
    assert s["min_separation_m"] >= s["D_m"]
    assert s["plant_summary"]["vehicle"] == ["quadrotor", "hexarotor", "nanoquad"]
    assert set(s["plant_summary"]["vehicle_gains"]) == {"quadrotor", "hexarotor", "nanoquad"}


def test_starts_are_exact_and_the_models_timestep_is_kept(folder):
    path = write(folder, "x2-style quad", QUAD_X2)  # root pos 0 0 0.1, timestep 0.01
    starts = np.array([[0.0, 0.0, 0.0], [5.0, 1.0, 2.0]])
    plant = MujocoPlant(starts, np.array([0.0, 0.5]), 0.2, model_path=path)
    np.testing.assert_allclose(plant.reset()[:, :3], starts, atol=1e-12)
    assert plant.rates.dt == 0.01


def test_a_timestep_override_is_reported(folder, caplog):
    path = write(folder, "x2-style quad", QUAD_X2)
    with caplog.at_level("WARNING"):
        plant = MujocoPlant(np.zeros((1, 3)), np.zeros(1), 0.2, model_path=path, dt=0.0025)
    assert plant.model.opt.timestep == 0.0025
    assert "timestep 0.01 s overridden by the requested physics step 0.0025 s" in caplog.text
    odd = write(folder, "odd-step", QUAD_X2.replace('timestep="0.01"', 'timestep="0.003"'))
    caplog.clear()
    with caplog.at_level("WARNING"):
        plant = MujocoPlant(np.zeros((1, 3)), np.zeros(1), 0.2, model_path=odd)
    # its rate loop, K_omega = 16 1/s (s_rp = 0.80), allows 2 * 0.025 / 16 = 3.1 ms: 2.5 ms
    assert plant.vehicles.controller.gains.K_omega_xy == pytest.approx(16.0, rel=0.01)
    assert plant.rates.dt == 0.0025
    assert "timestep 0.003 s overridden by 0.0025 s" in caplog.text


def test_weak_authority_is_refused_with_numbers_and_derived_limits_fly_it(folder):
    path = write(folder, "cf2-published", NANO_PUBLISHED)
    with pytest.raises(VehicleLimitsError, match=r"0.113 m/s\^2 ramp .* 0.418 rad/s\^2"):
        MujocoPlant(
            np.zeros((1, 3)),
            np.zeros(1),
            0.2,
            model_path=path,
            limits=RunRequest(scenario.paper_scenario(2)).parameters()[1],
        )
    _, limits = RunRequest(
        scenario.paper_scenario(2), plant="mujoco", vehicle=str(path), limits_from_vehicle=True
    ).parameters()
    assert limits.dv_max == pytest.approx(0.113 * 0.2, rel=0.01)
    MujocoPlant(np.zeros((1, 3)), np.zeros(1), 0.2, model_path=path, limits=limits)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            QUAD_X2_PUBLISHED_YAW,
            r"x-broken.xml: vehicle 'x2': its actuators \(thrust1, .*thrust4\) cannot produce "
            r"roll torque, yaw torque",
        ),
        (NANO_PUBLISHED, r"vehicle 'x-cf2-published' cannot follow the MPC's limits"),
        (
            "<mujoco><worldbody><body name='craft'><geom size='0.1'/></body></worldbody></mujoco>",
            r"no body has a free joint.*bodies: craft",
        ),
        ("<mujoco><worldbody><body></mujoco>", r"x-broken.xml'"),
    ],
    ids=["rank-deficient", "weak", "no-free-joint", "broken"],
)
def test_unflyable_models_exit_2_with_one_line(tmp_path, capsys, text, message):
    name = "x-cf2-published" if text is NANO_PUBLISHED else "x-broken"
    path = write(tmp_path, name, text)
    argv = ["run", "paper-2", "--plant", "mujoco", "--vehicle", str(path), "--quiet"]
    assert main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith("mjdmpc run: error: ")
    assert re.search(message, err), err


def test_vehicles_command_lists_and_reports(tmp_path, capsys):
    assert main(["vehicles"]) == 0
    listing = capsys.readouterr().out
    for name in BUILTINS:
        assert name in listing
    plot = tmp_path / "steps.png"
    assert main(["vehicles", "nanoquad", "--plot", str(plot)]) == 0
    report = capsys.readouterr().out
    for needle in ("mass 0.03 kg", "authority at hover", "K_omega_xy", "step responses", "U "):
        assert needle in report
    assert plot.stat().st_size > 10_000


def test_run_validate_and_render_take_the_vehicle_and_a_run_remembers_it():
    parser = build_parser()
    for argv in (["run", "paper-2"], ["validate", "paper-2"]):
        args = parser.parse_args([*argv, "--vehicle", "hexarotor", "--limits", "from-vehicle"])
        assert (args.vehicle, args.limits) == ("hexarotor", "from-vehicle")
    args = parser.parse_args(["render", "x.npz", "--video", "x.gif", "--vehicle", "nanoquad"])
    assert args.vehicle == "nanoquad"
    flown = [str(vehicles.BUILTIN[v].path) for v in ("quadrotor", "nanoquad")]
    summary = {"plant_summary": {"vehicle_paths": flown}}
    assert [p.name for p in frames.run_vehicles(summary, 2)] == ["quadrotor.xml", "nanoquad.xml"]
    assert [p.name for p in frames.run_vehicles(summary, 2, "hexarotor")] == ["hexarotor.xml"] * 2
    assert [p.name for p in frames.run_vehicles({}, 2)] == ["quadrotor.xml"] * 2  # kinematic


def test_a_run_with_another_vehicle_gets_its_own_file_stem():
    req = RunRequest(scenario.paper_scenario(2), plant="mujoco", vehicle="hexarotor")
    assert req.stem.endswith("-mujoco-hexarotor")
    assert RunRequest(scenario.paper_scenario(2), plant="mujoco").stem.endswith("-mujoco")
    derived = RunRequest(scenario.paper_scenario(2), plant="mujoco", limits_from_vehicle=True)
    assert derived.stem.endswith("-vehicle-limits")
    assert derived.parameters()[1] == RunRequest(scenario.paper_scenario(2)).parameters()[1]


def test_the_published_nano_quad_flies_on_derived_gains_where_the_reference_gains_flip_it(
    tmp_path,
):
    """Menagerie's crazyflie as published (moments +-1e-5 N m) in a vacuum: the quadrotor's gains
    ask ~100 times its moments, saturate and lose it within seconds; the derived gains (s_rp
    0.065) follow a 0.2 m/s step without saturating."""
    path = write(tmp_path, "cf2-published", NANO_PUBLISHED)
    rates = LoopRates(T_c=0.01)
    vacuum = Disturbances(c_d=0.0)
    step = np.array([[0.2, 0.0, 0.0]])
    start = np.array([[0.0, 0.0, 5.0]])
    reference = MujocoVehicles(
        start, np.zeros(1), rates, model_path=path, gains=VelocityLoopGains(), disturbances=vacuum
    )
    with pytest.raises(SimulationUnstableError, match="uav0 lost attitude control"):
        for _ in range(2000):
            reference.step(step, np.zeros(1))
    derived = MujocoVehicles(start, np.zeros(1), rates, model_path=path, disturbances=vacuum)
    saturated = 0
    for _ in range(4000):
        saturated += int(derived.step(step, np.zeros(1)).saturated[0])
    assert saturated == 0
    np.testing.assert_allclose(derived.twist[0, :3], step[0], atol=0.02)
