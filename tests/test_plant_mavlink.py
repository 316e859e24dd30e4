"""MavlinkPlant: the paper's scenario flown by two processes talking MAVLink over 127.0.0.1."""

import dataclasses
import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    CommandRejectedError,
    EndAction,
    GeoPoint,
    LinkSigning,
    OffboardLostError,
    OriginSource,
    TakeoverSettings,
)
from bridge.codec.modes import Px4Mode
from controllers import kinematics
from controllers.mpc.distributed import DistributedMPC
from mjdmpc import loop, metrics, presets, scenario
from mjdmpc.mavlink.plant import MavlinkPlant, MavlinkPlantSettings, TelemetryTimeoutError
from mjdmpc.mavlink.sitl import SitlAutopilot, SitlSettings, SitlVehicles
from mjdmpc.sim.mujoco_plant import MujocoPlant
from tests.test_bridge_handshake import FakeVehicle, east_north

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
    # the SITL runs in a process of its own: on a shared machine it may fall behind once or
    # twice (each logged); the flight's properties above are what must hold
    assert vehicle["rejected"] == {} and vehicle["overruns"] <= 3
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
    # Wall-clock timing and the 20 Hz stream shift the flight by a few tens of milliseconds,
    # and on a busy machine a command can land one control interval late: at W = 1 m/s that is
    # T_C of climb (0.2 m, seen beside another test worker); more would be a wrong state.
    np.testing.assert_allclose(step.state[:, :3], expected.state[:, :3], atol=T_C * 1.0 + 0.05)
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


def test_a_step_that_starts_late_still_takes_the_newest_position():
    """Telemetry that queued while the controller computed is all read before a position is
    used: a step begun 10 ms before its interval ends, behind a backlog of 4000 positions
    (more than the reads of those 10 ms take in), returns the position sent last. Reading only
    while it waited out its interval, the plant fell ever further behind a 50-UAV fleet (up to
    0.8 s) and the controller planned from old positions (two UAVs came within 0.22 m)."""
    with FakeVehicle(autopilot=mavlink2.MAV_AUTOPILOT_GENERIC, armed=True) as vehicle:
        with MavlinkPlant(vehicle.url, 1, T_C) as plant:
            plant.reset()
            plant.step(np.zeros((1, 6)))
            interval_end = time.monotonic() + T_C
            for i in range(4000):  # north 0.000 .. 3.999 m: old news
                msg = mavlink2.MAVLink_local_position_ned_message(0, i * 1e-3, 0.0, 0.0, 0, 0, 0)
                vehicle.link.send(msg)
            vehicle.local_enu = np.array([0.0, 7.0, 0.0])  # what it publishes from now on
            time.sleep(max(0.0, interval_end - 0.01 - time.monotonic()))
            state = plant.step(np.zeros((1, 6))).state
    assert state[0, 1] == pytest.approx(7.0)


FAST = TakeoverSettings(stream_first_s=0.1, command_timeout_s=1.0, retry_s=0.2)


def test_vehicles_with_their_own_local_origins_are_placed_in_one_world():
    """Two autopilots, each reporting its position in its own frame, matched to the UAVs by
    their links (system ids 5 and 9), placed from their GPS_GLOBAL_ORIGINs."""
    home = GeoPoint(47.397742, 8.545594, 488.0)
    a = FakeVehicle(system_id=5, local_enu=(1.0, 2.0, 0.5), origin=home)
    b = FakeVehicle(system_id=9, local_enu=(-1.0, 0.5, 0.2), origin=east_north(home, 30.0, 10.0))
    origin_a = np.array([5.0, -3.0, 0.0])
    expected = np.array([origin_a + a.local_enu, origin_a + [30.0, 10.0, 0.0] + b.local_enu])
    starts = np.array([expected[0], [0.0, 0.0, 0.0]])  # B's start is wrong: its origin wins
    with a, b:
        settings = MavlinkPlantSettings(takeover=FAST)
        with MavlinkPlant([a.url, b.url], 2, T_C, settings, starts=starts) as plant:
            state = plant.reset()
            summary = plant.summary()
        assert plant.system_ids == (5, 9) and summary["origin_source"] == "home"
        np.testing.assert_allclose(state[:, :3], expected, atol=0.03)  # 1e-7 deg ~ 1 cm
        separation = np.linalg.norm(state[0, :3] - state[1, :3])
        assert separation == pytest.approx(np.linalg.norm(expected[0] - expected[1]), abs=0.03)
        assert [h["system_id"] for h in summary["handshakes"]] == [5, 9]
        assert plant.summary()["end"]["accepted"] == {"5": True, "9": True}  # landed at close

        only_stream = dataclasses.replace(settings, takeover=TakeoverSettings(enabled=False))
        for origin, origins, want in (
            (OriginSource.START, None, starts),
            (OriginSource.LOCAL, None, np.array([a.local_enu, b.local_enu])),
            (OriginSource.AUTO, ((1.0, 1.0, 1.0), (2.0, 2.0, 2.0)), [[2, 3, 1.5], [1, 2.5, 2.2]]),
        ):
            chosen = dataclasses.replace(only_stream, origin=origin, origins=origins)
            with MavlinkPlant(f"{a.url},{b.url}", 2, T_C, chosen, starts=starts) as plant:
                np.testing.assert_allclose(plant.reset()[:, :3], want, atol=1e-5)
    assert vehicle_commands(b) == [
        mavlink2.MAV_CMD_DO_SET_MODE,
        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink2.MAV_CMD_NAV_LAND,
    ]  # once: the runs without takeover only stream


def vehicle_commands(vehicle):
    return [c[0] for c in vehicle.commands if c[0] != mavlink2.MAV_CMD_REQUEST_MESSAGE]


def test_a_vehicle_that_refuses_to_arm_stops_the_run_before_it_starts():
    refuse = {mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: [mavlink2.MAV_RESULT_DENIED]}
    with FakeVehicle(system_id=1, answers=refuse) as vehicle:
        plant = MavlinkPlant(vehicle.url, 1, T_C, MavlinkPlantSettings(takeover=FAST))
        with pytest.raises(
            CommandRejectedError,
            match=r"system 1: MAV_CMD_COMPONENT_ARM_DISARM\(1\) was refused: MAV_RESULT_DENIED",
        ):
            plant.reset()
        assert not plant.takeover.taken and plant.summary()["handshakes"] == []


def test_an_autopilot_that_leaves_offboard_ends_the_run_with_the_reason():
    with FakeVehicle(system_id=1) as vehicle:
        with MavlinkPlant(vehicle.url, 1, T_C, MavlinkPlantSettings(takeover=FAST)) as plant:
            plant.reset()
            plant.step(np.zeros((1, 6)))
            vehicle.mode = Px4Mode(4, 3)  # AUTO.LOITER: a failsafe or a pilot
            with pytest.raises(OffboardLostError, match="left offboard control for AUTO.LOITER"):
                for _ in range(5):
                    plant.step(np.zeros((1, 6)))
            assert (
                plant.summary()["control_lost"] == "system 1 left offboard control for AUTO.LOITER"
            )


def _fly(url, scn, params, limits, settings, t_max):
    """The distributed MPC flies scn over --plant mavlink: at url, through the handshake and
    the end action; returns (recorder, outcome, error, the plant's summary)."""
    controller = DistributedMPC(scn.goals, params, limits)
    with MavlinkPlant(url, scn.n, params.T_c, settings, starts=scn.starts) as plant:
        rec, outcome, error = loop.run_closed_loop(controller, plant, scn.goals, t_max=t_max)
        plant.finish()
        return rec, outcome, error, plant.summary()


def test_paper_2_against_the_px4_stand_in_through_the_handshake(realtime):
    """`mjdmpc sitl` in its PX4 mode boots disarmed and only flies after the handshake."""
    t_start = time.perf_counter()
    scn = scenario.load("paper-2")
    preset = presets.get("safe")
    params, limits = scn.apply(preset.params_for("distributed"), preset.limits)
    sitl = subprocess.Popen(
        [sys.executable, "-m", "mjdmpc.mavlink.sitl_cli", "paper-2"]
        + ["--listen", "udpin:127.0.0.1:0", "--duration", "40"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        port = int(sitl.stdout.readline().rsplit(":", 1)[1])
        settings = MavlinkPlantSettings(takeover=TakeoverSettings(at_end=EndAction.HOLD))
        url = f"udpout:127.0.0.1:{port}"
        rec, outcome, error, summary = _fly(url, scn, params, limits, settings, t_max=25.0)
        sitl.terminate()
        out, _ = sitl.communicate(timeout=10)
    finally:
        sitl.kill()
    vehicle = json.loads(out[out.index("{") :])
    a = rec.arrays()
    dist = metrics.goal_distances(a["fine_positions"], a["goals"])
    arrival = metrics.arrival_times(a["fine_t"], dist, 0.5)
    separation = metrics.min_separation(a["fine_t"], a["fine_positions"])
    print(
        f"paper-2 on the PX4 stand-in: {outcome.value}, arrival {np.round(arrival, 2)} s, min "
        f"separation {separation.distance_m:.3f} m, handshakes "
        f"{[round(h['seconds'], 2) for h in summary['handshakes']]} s, vehicle modes "
        f"{vehicle.get('flight_modes')}, test {time.perf_counter() - t_start:.1f} s"
    )
    assert error is None and outcome is loop.Outcome.SETTLED
    assert [h["mode_after"] for h in summary["handshakes"]] == ["OFFBOARD", "OFFBOARD"]
    assert separation.distance_m >= params.D
    assert summary["end"] == {
        "action": "hold",
        "accepted": {"1": True, "2": True},
        "errors": {},
        "landed_s": {},
    }
    assert vehicle["flight_modes"] == {"1": "AUTO.LOITER", "2": "AUTO.LOITER"}


HOP = """
name = "hop"
[[agents]]
start = [0.0, 0.0, 0.0]
goal = [0.0, 0.0, 2.0]
[[agents]]
start = [5.0, 0.0, 0.0]
goal = [5.0, 0.0, 2.0]
"""


def _rogue_frames(port, key, count):
    """Send ``count`` MAVLink 2 arm commands and setpoints to system 1 as system 77 from a UDP
    socket of its own, signed by pymavlink's encoder with ``key`` (None: unsigned)."""
    encoder = mavlink2.MAVLink(None, 77, 190)
    if key is not None:
        encoder.signing.secret_key = key
        encoder.signing.link_id = 3
        encoder.signing.sign_outgoing = True
        encoder.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for k in range(count):
            if k % 2 == 0:
                msg = mavlink2.MAVLink_command_long_message(
                    1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                )
            else:
                msg = mavlink2.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, 1, 0x05C7, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0
                )
            sock.sendto(msg.pack(encoder), ("127.0.0.1", port))


def test_a_signed_sitl_flies_for_a_signed_client_and_drops_what_is_not(tmp_path, realtime):
    """`mjdmpc sitl --signing-key` and the plant with the same key: the handshake and a short
    climb go through; unsigned and wrongly signed frames from a third party are dropped and
    counted, one count per frame, and never reach the vehicles (none arms or flies for them)."""
    t_start = time.perf_counter()
    key = bytes(range(32))
    (tmp_path / "key.hex").write_text(key.hex() + "\n")
    (tmp_path / "hop.toml").write_text(HOP)
    scn = scenario.load(tmp_path / "hop.toml")
    preset = presets.get("safe")
    params, limits = scn.apply(preset.params_for("distributed"), preset.limits)
    sitl = subprocess.Popen(
        [sys.executable, "-m", "mjdmpc.mavlink.sitl_cli", str(tmp_path / "hop.toml")]
        + ["--listen", "udpin:127.0.0.1:0", "--duration", "30"]
        + ["--signing-key", str(tmp_path / "key.hex")],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        ready = sitl.stdout.readline()
        assert "system ids 1..2, signed, on 127.0.0.1:" in ready, ready
        port = int(ready.rsplit(":", 1)[1])
        url = f"udpout:127.0.0.1:{port}"
        _rogue_frames(port, None, 6)
        _rogue_frames(port, bytes(32), 4)
        signing = LinkSigning.from_key_file(tmp_path / "key.hex", link_id=1)
        takeover = dataclasses.replace(FAST, at_end=EndAction.HOLD)
        settings = MavlinkPlantSettings(takeover=takeover, signing=signing)
        rec, outcome, error, summary = _fly(url, scn, params, limits, settings, t_max=10.0)
        sitl.terminate()
        out, _ = sitl.communicate(timeout=10)
    finally:
        sitl.kill()
    vehicle = json.loads(out[out.index("{") :])
    a = rec.arrays()
    dist = metrics.goal_distances(a["fine_positions"], a["goals"])
    print(
        f"signed hop: {outcome.value}, final distances {np.round(dist[-1], 3)} m, handshakes "
        f"{[(h['mode_before'], round(h['seconds'], 2)) for h in summary['handshakes']]}, "
        f"dropped {vehicle['link']['bad_data']}, test {time.perf_counter() - t_start:.1f} s"
    )
    assert error is None and outcome is loop.Outcome.SETTLED and np.all(dist[-1] <= 0.5)
    # the rogue's arm commands were dropped: both vehicles were still disarmed in HOLD
    assert [(h["mode_before"], h["mode_after"]) for h in summary["handshakes"]] == [
        ("AUTO.LOITER", "OFFBOARD")
    ] * 2
    assert vehicle["link"]["bad_data"] == {"unsigned": 6, "bad_signature": 4}
    assert "77" not in vehicle["link"]["received"]
    assert all(not sources for sources in vehicle["foreign"].values())
    assert vehicle["armed"] == {"1": True, "2": True}
