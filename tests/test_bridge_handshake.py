"""The offboard handshake against small fake autopilots made with pymavlink on 127.0.0.1."""

import math
import re
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    CommandRejectedError,
    CommandTimeoutError,
    EndAction,
    GeoPoint,
    MavIdentity,
    MavLink,
    OffboardLostError,
    OffboardTakeover,
    TakeoverError,
    TakeoverSettings,
    Vehicle,
)
from bridge.codec.modes import PX4_HOLD, PX4_LAND, PX4_OFFBOARD, CopterMode, Px4Mode
from bridge.frames import WGS84_A, WGS84_F, enu_to_ned

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
FAST = TakeoverSettings(stream_first_s=0.1, command_timeout_s=1.0, retry_s=0.2)


def east_north(origin, east, north):
    """The geodetic point ``east``, ``north`` metres from ``origin`` (WGS-84 radii)."""
    lat = math.radians(origin.lat_deg)
    e2 = WGS84_F * (2.0 - WGS84_F)
    n = WGS84_A / math.sqrt(1.0 - e2 * math.sin(lat) ** 2)
    m = WGS84_A * (1.0 - e2) / (1.0 - e2 * math.sin(lat) ** 2) ** 1.5
    return GeoPoint(
        origin.lat_deg + math.degrees(north / m),
        origin.lon_deg + math.degrees(east / (n * math.cos(lat))),
        origin.alt_m,
    )


class FakeVehicle:
    """A vehicle on its own UDP port: heartbeats, position, attitude, GPS origin; it answers
    COMMAND_LONG by a policy and keeps a PX4-like mode and armed state.

    Args:
        system_id: Its system id.
        autopilot: HEARTBEAT.autopilot.
        local_enu: Its position in its own local frame, ENU m (fixed: it does not fly).
        origin: Geodetic position of its local frame's origin, published as GPS_GLOBAL_ORIGIN.
        answers: MAV_CMD -> list of MAV_RESULTs to answer in turn (the last repeats); None in
            the list: no answer. Commands not listed are accepted.
    """

    def __init__(
        self,
        system_id=1,
        autopilot=mavlink2.MAV_AUTOPILOT_PX4,
        local_enu=(0.0, 0.0, 0.0),
        origin=None,
        answers=None,
        armed=False,
    ):
        self.system_id = system_id
        self.autopilot = autopilot
        self.local_enu = np.asarray(local_enu, dtype=float)
        self.origin = origin
        self.answers = {k: list(v) for k, v in (answers or {}).items()}
        self.mode = Px4Mode.from_custom_mode(PX4_HOLD.custom_mode)
        self.copter_mode = CopterMode.LOITER  # ArduPilot's custom_mode, when it plays one
        self.armed = armed
        self.commands = []  # (command, params, confirmation)
        self.setpoints = []
        self.link = MavLink("udpin:127.0.0.1:0", MavIdentity(system_id, 1))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def url(self):
        return f"udpout:127.0.0.1:{self.link.local_address[1]}"

    def __enter__(self):
        self.link.open()
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.link.close()

    def _heartbeat(self):
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
        ardupilot = self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
        custom = int(self.copter_mode) if ardupilot else self.mode.custom_mode
        return mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, self.autopilot, base, custom, state, 3
        )

    def _run(self):
        tick = 0
        while not self._stop.is_set():
            for msg in self.link.receive(timeout=0.02):
                self._handle(msg)
            if tick % 10 == 0:
                self.link.send(self._heartbeat())
                if self.origin is not None:
                    o = self.origin
                    self.link.send(
                        mavlink2.MAVLink_gps_global_origin_message(
                            int(o.lat_deg * 1e7), int(o.lon_deg * 1e7), int(o.alt_m * 1e3)
                        )
                    )
            ned = enu_to_ned(self.local_enu)
            self.link.send(mavlink2.MAVLink_local_position_ned_message(0, *ned, 0, 0, 0))
            self.link.send(mavlink2.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0))
            tick += 1

    def _handle(self, msg):
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints.append(msg)
        if kind != "COMMAND_LONG":
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6)
        self.commands.append((msg.command, params, msg.confirmation))
        queue = self.answers.get(msg.command, [ACCEPTED])
        result = queue.pop(0) if len(queue) > 1 else queue[0]
        if result is None:
            return
        if result == ACCEPTED:
            if msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
                self.mode = Px4Mode.from_command(msg.param2, msg.param3)
                if self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
                    self.copter_mode = CopterMode(int(msg.param2))
                    if self.copter_mode is CopterMode.LAND:
                        threading.Timer(0.3, self._touch_down).start()
            elif msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = msg.param1 == 1.0
            elif msg.command == mavlink2.MAV_CMD_NAV_LAND:
                self.mode = PX4_LAND
                threading.Timer(0.3, self._touch_down).start()
        self.link.send(mavlink2.MAVLink_command_ack_message(msg.command, result))
        self.link.send(self._heartbeat())

    def _touch_down(self):
        self.armed = False

    def sent(self, command):
        return [c for c in self.commands if c[0] == command]


def _takeover(vehicle, settings=FAST):
    """A link to the fake and a takeover that reads it through its pump, as the plant does."""
    link = MavLink(vehicle.url, MavIdentity(vehicle.system_id)).open()

    def pump(timeout):
        takeover.absorb(link.receive(timeout=timeout))

    vehicles = [Vehicle(link, MavIdentity(vehicle.system_id), vehicle.system_id)]
    takeover = OffboardTakeover(vehicles, settings, pump=pump)
    link.send(mavlink2.MAVLink_timesync_message(0, 1))  # the fake answers whoever wrote to it
    return link, takeover


def test_px4_is_taken_into_offboard_then_armed_and_landed():
    with FakeVehicle() as vehicle:
        link, takeover = _takeover(vehicle)
        try:
            statuses = takeover.wait_for_heartbeats()
            assert statuses[1].mode == "AUTO.LOITER" and not statuses[1].armed
            t0 = time.monotonic()
            (record,) = takeover.take_control(t0)
            assert time.monotonic() - t0 >= FAST.stream_first_s  # setpoints streamed first
            assert (record.mode_before, record.mode_after) == ("AUTO.LOITER", "OFFBOARD")
            assert [c.command for c in record.commands] == [
                "MAV_CMD_DO_SET_MODE(1, 6)",
                "MAV_CMD_COMPONENT_ARM_DISARM(1)",
            ]
            assert [c[0] for c in vehicle.commands] == [
                mavlink2.MAV_CMD_DO_SET_MODE,
                mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
            ]
            assert record.seconds < 1.0 and takeover.taken == (1,)
            takeover.check()  # armed, in OFFBOARD
            end = takeover.finish(EndAction.LAND)
            assert vehicle.sent(mavlink2.MAV_CMD_NAV_LAND) and not vehicle.armed
            assert end.accepted == {1: True} and 0.2 < end.landed_s[1] < 1.5
            assert takeover.finish() is end and takeover.taken == ()
        finally:
            link.close()


def test_a_vehicle_that_refuses_to_arm_names_itself_the_command_and_the_result():
    refuse = {mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: [mavlink2.MAV_RESULT_DENIED]}
    with FakeVehicle(system_id=3, answers=refuse) as vehicle:
        link, takeover = _takeover(vehicle)
        try:
            takeover.wait_for_heartbeats()
            with pytest.raises(CommandRejectedError) as info:
                takeover.take_control(time.monotonic())
        finally:
            link.close()
    message = str(info.value)
    assert re.search(
        r"system 3: MAV_CMD_COMPONENT_ARM_DISARM\(1\) was refused: MAV_RESULT_DENIED", message
    )
    assert (info.value.system_id, info.value.result) == (3, mavlink2.MAV_RESULT_DENIED)
    assert len(vehicle.sent(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)) == 1  # refused: not resent


def test_commands_are_resent_until_answered_and_temporary_refusals_retried():
    temporarily = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    answers = {
        mavlink2.MAV_CMD_DO_SET_MODE: [None, None, ACCEPTED],  # two frames lost
        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: [temporarily, ACCEPTED],
    }
    with FakeVehicle(answers=answers) as vehicle:
        link, takeover = _takeover(vehicle)
        try:
            takeover.wait_for_heartbeats()
            (record,) = takeover.take_control(time.monotonic())
        finally:
            link.close()
    set_mode, arm = record.commands
    assert set_mode.attempts == 3 and arm.attempts == 2
    assert [c[2] for c in vehicle.sent(mavlink2.MAV_CMD_DO_SET_MODE)] == [0, 1, 2]  # confirmation
    assert set_mode.seconds == pytest.approx(2 * FAST.retry_s, abs=0.1)


def test_an_unanswered_command_times_out_and_a_lasting_refusal_is_reported():
    silent = {mavlink2.MAV_CMD_DO_SET_MODE: [None]}
    with FakeVehicle(answers=silent) as vehicle:
        link, takeover = _takeover(vehicle)
        try:
            takeover.wait_for_heartbeats()
            with pytest.raises(
                CommandTimeoutError,
                match=r"system 1: no COMMAND_ACK for MAV_CMD_DO_SET_MODE\(1, 6\) within 1 s "
                r"\(5 attempt",
            ):
                takeover.take_control(time.monotonic())
        finally:
            link.close()
    busy = {mavlink2.MAV_CMD_DO_SET_MODE: [mavlink2.MAV_RESULT_TEMPORARILY_REJECTED]}
    with FakeVehicle(answers=busy) as vehicle:
        link, takeover = _takeover(vehicle)
        try:
            takeover.wait_for_heartbeats()
            with pytest.raises(
                CommandRejectedError, match="MAV_RESULT_TEMPORARILY_REJECTED \\(still"
            ):
                takeover.take_control(time.monotonic())
        finally:
            link.close()


def test_leaving_offboard_or_disarming_is_reported():
    with FakeVehicle() as vehicle:
        link, takeover = _takeover(vehicle)
        try:
            takeover.wait_for_heartbeats()
            takeover.take_control(time.monotonic())
            vehicle.mode = PX4_HOLD  # a pilot took over, or a failsafe
            time.sleep(0.3)
            takeover.absorb(link.receive(timeout=0.1))
            with pytest.raises(
                OffboardLostError, match="system 1 left offboard control for AUTO.LOITER"
            ):
                takeover.check()
            assert takeover.lost == "system 1 left offboard control for AUTO.LOITER"
            vehicle.mode, vehicle.armed = PX4_OFFBOARD, False
            time.sleep(0.3)
            takeover.absorb(link.receive(timeout=0.1))
            with pytest.raises(OffboardLostError, match=r"system 1 disarmed \(in OFFBOARD\)"):
                takeover.check()
            end = takeover.finish(EndAction.HOLD)
            assert vehicle.sent(mavlink2.MAV_CMD_DO_SET_MODE)[-1][1][:3] == (1.0, 4.0, 3.0)
            assert end.action == "hold" and end.landed_s == {}
        finally:
            link.close()


def test_vehicles_that_are_not_autopilots_are_left_alone():
    with FakeVehicle(autopilot=mavlink2.MAV_AUTOPILOT_GENERIC, armed=True) as vehicle:
        link, takeover = _takeover(vehicle)
        try:
            takeover.wait_for_heartbeats()
            assert takeover.take_control(time.monotonic()) == []
            assert takeover.finish().accepted == {}
        finally:
            link.close()
    assert vehicle.commands == []


def test_no_heartbeat_is_a_takeover_error():
    link = MavLink("udpin:127.0.0.1:0", MavIdentity(1)).open()
    try:
        takeover = OffboardTakeover(
            [Vehicle(link, MavIdentity(1), 1)],
            TakeoverSettings(heartbeat_timeout_s=0.2),
            pump=time.sleep,
        )
        with pytest.raises(
            TakeoverError,
            match=r"no HEARTBEAT from system ids \[1\] on \['udpin:127.0.0.1:0'\] within 0.2 s",
        ):
            takeover.wait_for_heartbeats()
    finally:
        link.close()
    with pytest.raises(ValueError, match="stream_first_s"):
        TakeoverSettings(stream_first_s=0.0)
    assert GeoPoint(1.0, 2.0, 3.0).alt_m == 3.0


def test_ardupilot_is_taken_into_guided_armed_and_takes_off_then_lands():
    with FakeVehicle(autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA) as vehicle:
        link, takeover = _takeover(vehicle)
        try:
            takeover.wait_for_heartbeats()
            (record,) = takeover.take_control(time.monotonic())
            assert (record.autopilot, record.mode_before, record.mode_after) == (
                "ardupilot",
                "LOITER",
                "GUIDED",
            )
            assert [c.command for c in record.commands] == [
                "MAV_CMD_DO_SET_MODE(1, 4)",
                "MAV_CMD_COMPONENT_ARM_DISARM(1)",
                "MAV_CMD_NAV_TAKEOFF(0, 0, 0, nan, 0, 0, 2)",
            ]
            takeover.finish(EndAction.LAND)
            assert vehicle.sent(mavlink2.MAV_CMD_DO_SET_MODE)[-1][1][:2] == (1.0, 9.0)  # LAND
        finally:
            link.close()
