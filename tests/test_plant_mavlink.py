"""MavlinkPlant: the paper's scenario flown by two processes talking MAVLink over 127.0.0.1."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from controllers import kinematics
from controllers.mpc.distributed import DistributedMPC
from mjdmpc import loop, metrics, presets, scenario
from mjdmpc.mavlink.plant import MavlinkPlant, MavlinkPlantSettings, TelemetryTimeoutError
from mjdmpc.mavlink.sitl import SitlAutopilot, SitlSettings, SitlVehicles
from mjdmpc.sim.mujoco_plant import MujocoPlant

T_C = 0.2
PLAIN = SitlSettings(autopilot=SitlAutopilot.PLAIN)  # the plant sends setpoints without arming


def test_two_processes_fly_paper_2_and_the_failsafe_engages_when_the_controller_stops(realtime):
    t_start = time.perf_counter()
    scn = scenario.load("paper-2")
    preset = presets.get("safe")
    params, limits = scn.apply(preset.params_for("distributed"), preset.limits)
    sitl = subprocess.Popen(
        [sys.executable, "-m", "mjdmpc.mavlink.sitl_cli", "paper-2"]
        + ["--listen", "udpin:127.0.0.1:0", "--duration", "35", "--autopilot", "plain"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        ready = sitl.stdout.readline()
        assert "system ids 1..2" in ready, ready
        port = int(ready.rsplit(":", 1)[1])
        controller = DistributedMPC(scn.goals, params, limits)
        with MavlinkPlant(f"udpout:127.0.0.1:{port}", scn.n, params.T_c) as plant:
            rec, outcome, error = loop.run_closed_loop(controller, plant, scn.goals, t_max=22.0)
            flown = time.perf_counter()
            summary = plant.summary()
        time.sleep(1.0)  # setpoints stopped with the plant: the vehicles' failsafe engages
        sitl.terminate()
        out, _ = sitl.communicate(timeout=10)
    finally:
        sitl.kill()
    assert sitl.returncode == 0
    vehicle = json.loads(out[out.index("{") :])

    a = rec.arrays()
    dist = metrics.goal_distances(a["fine_positions"], a["goals"])
    arrival = metrics.arrival_times(a["fine_t"], dist, 0.5)
    separation = metrics.min_separation(a["fine_t"], a["fine_positions"])
    print(
        f"paper-2 over MAVLink: {outcome.value}, flight {arrival.max():.2f} s, final distances "
        f"{np.round(dist[-1], 3)} m, min separation {separation.distance_m:.3f} m, "
        f"{len(rec.steps)} steps; plant {summary}; vehicle {vehicle}; "
        f"test {time.perf_counter() - t_start:.1f} s"
    )
    assert error is None and outcome is loop.Outcome.SETTLED
    assert np.all(dist[-1] <= 0.5)
    assert separation.distance_m >= params.D
    assert summary["overruns"] == 0 and max(summary["stale_intervals"].values()) <= 2
    for system_id in ("1", "2"):
        sent = summary["setpoints_sent"][system_id]
        assert sent == pytest.approx(len(rec.steps) * T_C * 20.0, rel=0.1)  # 20 Hz
        assert summary["messages_received"][system_id]["LOCAL_POSITION_NED"] > 45 * T_C * len(
            rec.steps
        )
        assert vehicle["failsafes"][system_id] == 1  # once, after the controller stopped
        assert vehicle["setpoints"][system_id] == pytest.approx(sent, abs=2)
    assert summary["rtt_median_ms"] < 20.0
    assert vehicle["rejected"] == {} and vehicle["overruns"] == 0
    assert flown - t_start < 35.0


def test_it_presents_the_state_mujoco_plant_would():
    """Same start, same commands: the virtual roll/pitch agree exactly, position and yaw closely."""
    starts, yaws = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]), np.array([0.0, np.pi / 2])
    u = np.zeros((2, 6))
    u[:, kinematics.W] = 1.0
    u[:, kinematics.P] = 0.05
    u[:, kinematics.Q] = -0.04
    u[:, kinematics.R] = 0.075
    reference = MujocoPlant(starts, yaws, T_C)
    initial = reference.reset()
    with SitlVehicles("udpin:127.0.0.1:0", starts, yaws, PLAIN) as sitl:
        sitl.start()
        url = f"udpout:127.0.0.1:{sitl.local_address[1]}"
        with MavlinkPlant(url, 2, T_C) as plant:
            state = plant.reset()
            np.testing.assert_allclose(state, initial, atol=1e-3)
            for _ in range(8):
                step = plant.step(u)
                expected = reference.step(u)
    np.testing.assert_allclose(step.state[:, 3:5], expected.state[:, 3:5], rtol=1e-12)
    # Wall-clock timing and the 20 Hz stream shift the flight by a few tens of milliseconds.
    np.testing.assert_allclose(step.state[:, :3], expected.state[:, :3], atol=0.15)
    np.testing.assert_allclose(step.state[:, 5], expected.state[:, 5], atol=0.02)
    assert step.fine_positions.shape == (20, 2, 3)
    np.testing.assert_array_equal(step.fine_positions[-1], step.state[:, :3])
    assert np.all(np.diff(step.fine_positions[:, :, 2], axis=0) >= 0.0)  # climbing, held values


def test_reset_names_the_url_and_the_silent_system_ids():
    settings = MavlinkPlantSettings(connect_timeout_s=0.3)
    with SitlVehicles("udpin:127.0.0.1:0", np.zeros((1, 3)), np.zeros(1), PLAIN) as sitl:
        sitl.start()
        url = f"udpout:127.0.0.1:{sitl.local_address[1]}"
        plant = MavlinkPlant(url, 3, T_C, settings)
        with pytest.raises(TelemetryTimeoutError, match=r"system ids \[2, 3\] on 'udpout:127"):
            plant.reset()
    with pytest.raises(ValueError, match="fine_steps"):
        MavlinkPlantSettings(fine_steps=0)


def test_a_silent_vehicle_ends_the_run():
    settings = MavlinkPlantSettings(telemetry_timeout_s=0.3)
    sitl = SitlVehicles("udpin:127.0.0.1:0", np.zeros((1, 3)), np.zeros(1), PLAIN)
    with sitl, MavlinkPlant(f"udpout:127.0.0.1:{sitl.local_address[1]}", 1, T_C, settings) as plant:
        sitl.start()
        plant.reset()
        plant.step(np.zeros((1, 6)))
        sitl.stop()
        with pytest.raises(TelemetryTimeoutError, match=r"system ids \[1\]"):
            for _ in range(3):
                plant.step(np.zeros((1, 6)))
