"""MAVSDK (the native ``mavsdk`` 4 binding) flies ``mjdmpc sitl`` as it would fly PX4 SITL.

Each test starts the SITL as a subprocess on 127.0.0.1 and connects MAVSDK to it, once dialling
the SITL and once listening while the SITL sends to it (PX4's port convention); it arms, starts
offboard with a NED velocity, checks the climb rate and the flight mode, stops offboard, lands
and waits for the disarm. The same flight against the real PX4 (``../shared/px4-sitl``, where
there is one) checks that the flight itself is what PX4 takes.
"""

import asyncio
import json
import math
import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import (
    OffboardAsync,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink2

from bridge.codec.modes import Px4Mode
from tests import px4_fixtures

CLIMB_M_S = 1.0
"""Commanded climb rate (m/s): NED down = -1."""

CLIMB_SAMPLES = 31
"""Positions read 0.1 s apart to measure the climb rate by a least-squares line (3 s)."""

PX4_CLIMB_TOLERANCE_M_S = 0.15
"""The same for the real PX4, whose SIH on this shared machine measured 0.91-1.0 m/s."""

FORWARD_M_S = 1.0
"""Commanded forward speed of the body-frame leg (m/s)."""

CLIMB_TOLERANCE_M_S = 0.1
"""Allowed error of the measured climb rate: the velocity loop settles within a few tenths of
a second, and the rate is measured over the 1.5 s after that."""


PX4_SITL = px4_fixtures.PX4_SITL
PX4_INSTANCE = 9
"""Real PX4 instance used here: system 10, sending from 14589 to 14549 (clear of the instances
0 and 1 that other tests start)."""


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture
def start_sitl() -> Iterator[Callable[..., tuple[subprocess.Popen, int]]]:
    """Starts ``mjdmpc sitl paper-2`` (PX4 face) with extra arguments; kills it afterwards."""
    started: list[subprocess.Popen] = []

    def start(*extra: str) -> tuple[subprocess.Popen, int]:
        proc = subprocess.Popen(
            [sys.executable, "-m", "mjdmpc.mavlink.sitl_cli", "paper-2", "--duration", "55"]
            + list(extra),
            stdout=subprocess.PIPE,
            text=True,
        )
        started.append(proc)
        ready = proc.stdout.readline()
        assert "system ids 1..2" in ready, ready
        return proc, int(ready.rsplit(":", 1)[1])

    yield start
    for proc in started:
        proc.kill()
        proc.communicate(timeout=10)


def _stop(proc: subprocess.Popen) -> dict:
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0
    return json.loads(out[out.index("{") :])


async def _until(check: Callable[[], object], timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if await check():
            return
        await asyncio.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


async def _arm(action: ActionAsync, timeout: float) -> None:
    """Arm, retrying while the autopilot is not ready yet (a real PX4 needs seconds after boot)."""
    end = time.monotonic() + timeout
    while True:
        try:
            await action.arm()
            return
        except ActionError:
            if time.monotonic() > end:
                raise
            await asyncio.sleep(1.0)


async def _fly(url: str, settle_s: float = 1.0, body_settle_s: float = 2.0) -> dict:
    """The MAVSDK flight; returns what it measured. ``settle_s``, ``body_settle_s``: time in
    offboard before the climb rate is measured, and on the body-frame leg before its speed is."""
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None, f"no autopilot on {url}"
        action, offboard = ActionAsync(system), OffboardAsync(system)
        telemetry = TelemetryAsync(system)
        await _until(lambda: _eq(telemetry.landed_state(), LandedState.ON_GROUND), 5.0, "ON_GROUND")
        assert not await telemetry.armed()
        assert await telemetry.flight_mode() == FlightMode.HOLD

        await _arm(action, 30.0)
        await _until(telemetry.armed, 3.0, "armed")
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -CLIMB_M_S, 0.0))
        await offboard.start()
        await _until(lambda: _eq(telemetry.flight_mode(), FlightMode.OFFBOARD), 3.0, "OFFBOARD")
        await asyncio.sleep(settle_s)  # the velocity loop settles (PX4: spool-up, takeoff)
        samples = []
        for _ in range(CLIMB_SAMPLES):
            pv = await telemetry.position_velocity_ned()
            samples.append((time.monotonic(), pv.position.down_m, pv.velocity.down_m_s))
            await asyncio.sleep(0.1)
        t, z, vz = (np.array(c) for c in zip(*samples, strict=True))
        # the slope of a line through every sample, over wall-clock time: a position that
        # arrives late at either end (telemetry on a busy machine) moves it little
        climb = -float(np.polyfit(t - t[0], z, 1)[0])
        climb_reported = -float(vz.mean())  # the vehicle's own
        mode_in_offboard = await telemetry.flight_mode()
        in_air = await telemetry.landed_state()

        # Body velocity (MAV_FRAME_BODY_NED): 1 m/s forward, facing north (the NED yaw 0 above).
        await offboard.set_velocity_body(VelocityBodyYawspeed(FORWARD_M_S, 0.0, 0.0, 0.0))
        await asyncio.sleep(body_settle_s)
        start = await telemetry.position_velocity_ned()
        t_start = time.monotonic()
        await asyncio.sleep(1.0)
        end = await telemetry.position_velocity_ned()
        elapsed = time.monotonic() - t_start
        north = (end.position.north_m - start.position.north_m) / elapsed
        east = (end.position.east_m - start.position.east_m) / elapsed
        heading = (await telemetry.heading()).heading_deg

        await offboard.stop()
        await _until(lambda: _eq(telemetry.flight_mode(), FlightMode.HOLD), 3.0, "HOLD")
        await action.land()
        await _until(lambda: _eq(telemetry.flight_mode(), FlightMode.LAND), 3.0, "LAND")
        await _until(lambda: _not(telemetry.armed()), 30.0, "the disarm after landing")
        landed = await telemetry.landed_state()
        return {
            "climb": climb,
            "climb_reported": climb_reported,
            "forward": (north, east),
            "heading_deg": heading,
            "mode": mode_in_offboard,
            "in_air": in_air,
            "landed": landed,
        }


async def _eq(value, expected) -> bool:
    return (await value) == expected


async def _not(value) -> bool:
    return not await value


def _check_forward(flight: dict) -> None:
    """The body-frame leg went north (the heading) at the commanded speed."""
    north, east = flight["forward"]
    assert math.remainder(flight["heading_deg"], 360.0) == pytest.approx(0.0, abs=5.0)
    assert north == pytest.approx(FORWARD_M_S, abs=0.15) and abs(east) < 0.15


def _check(flight: dict, stats: dict, label: str, seconds: float) -> None:
    print(
        f"MAVSDK {label}: climb {flight['climb']:.3f} m/s (commanded {CLIMB_M_S}), body leg "
        f"north/east {flight['forward'][0]:.3f}/{flight['forward'][1]:.3f} m/s, "
        f"acks {stats['acks']}, setpoint arrival to the period that flies it "
        f"{stats['setpoint_latency_ms']}, {seconds:.1f} s"
    )
    assert flight["climb"] == pytest.approx(CLIMB_M_S, abs=CLIMB_TOLERANCE_M_S)
    assert flight["climb_reported"] == pytest.approx(CLIMB_M_S, abs=CLIMB_TOLERANCE_M_S)
    assert flight["mode"] == FlightMode.OFFBOARD
    assert flight["in_air"] == LandedState.IN_AIR
    assert flight["landed"] == LandedState.ON_GROUND
    _check_forward(flight)
    flown = [sid for sid, n in stats["setpoints"].items() if n]
    assert len(flown) == 1  # MAVSDK flew one of the two vehicles
    assert stats["setpoints"][flown[0]] > 40  # 20 Hz for several seconds
    assert stats["armed"][flown[0]] is False and stats["flight_modes"][flown[0]] == "AUTO.LAND"
    assert stats["acks"]["ACCEPTED"] >= 4  # arm, offboard, hold, land
    # the SITL process may fall behind real time once or twice on a shared machine
    assert stats["rejected"] == {} and stats["foreign"] == {} and stats["overruns"] <= 3
    assert stats["failsafes"][flown[0]] == 0
    assert stats["setpoint_latency_ms"]["max"] < 50.0


def test_mavsdk_dials_the_sitl_and_flies_offboard(start_sitl):
    t0 = time.perf_counter()
    proc, port = start_sitl("--listen", "udpin:127.0.0.1:0")
    flight = asyncio.run(asyncio.wait_for(_fly(f"udpout://127.0.0.1:{port}"), 50.0))
    _check(flight, _stop(proc), "dialling", time.perf_counter() - t0)


def test_mavsdk_listens_and_the_sitl_sends_to_it(start_sitl):
    t0 = time.perf_counter()
    client_port = _free_udp_port()
    proc, _ = start_sitl("--listen", "udpin:127.0.0.1:0", "--send-to", f"127.0.0.1:{client_port}")
    flight = asyncio.run(asyncio.wait_for(_fly(f"udpin://127.0.0.1:{client_port}"), 50.0))
    _check(flight, _stop(proc), "listening", time.perf_counter() - t0)


class RealPx4:
    """One real PX4 instance shared by this module's tests, and the state it was left in."""

    BOOT = "boot"
    """As it booted: disarmed on the ground in HOLD, nothing asked of it yet."""
    HOLD = "hold"
    """Disarmed on the ground in HOLD, after commands."""

    def __init__(self, tmp: Path):
        self.launcher = px4_fixtures.launcher(tmp)
        self.work = tmp / "work"
        self.env = dict(os.environ, PX4_SITL_WORK=str(self.work))
        self.port = 14540 + PX4_INSTANCE
        self.state: str | None = None
        """BOOT, HOLD or None (not started, or left in a state a test cannot start from)."""

    def ready(self, *states: str) -> int:
        """The port to listen on, once PX4 is in one of ``states`` (restarted otherwise); the
        test sets ``state`` to what it leaves."""
        if self.state not in states:
            self.stop()
            subprocess.run(
                [str(self.launcher), "start", str(PX4_INSTANCE)],
                env=self.env,
                check=True,
                timeout=60,
            )
            self.state = self.BOOT
        self.state = None
        return self.port

    def stop(self) -> None:
        px4_fixtures.stop_instance(self.launcher, self.env, PX4_INSTANCE)
        self.state = None


@pytest.fixture(scope="module")
def real_px4(tmp_path_factory) -> Iterator[RealPx4]:
    """A real PX4 instance shared by this module's tests (its launch and boot take seconds);
    stopped at the end."""
    if not PX4_SITL.is_file():
        pytest.skip(f"no PX4 SITL at {PX4_SITL}")
    for port in (14540 + PX4_INSTANCE, 14580 + PX4_INSTANCE):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                pytest.skip(f"UDP port {port} on 127.0.0.1 is in use")
    px4 = RealPx4(tmp_path_factory.mktemp("px4"))
    try:
        yield px4
    finally:
        px4.stop()


class RawClient:
    """A pymavlink client that listens on a UDP port (PX4's convention) as 245:190 and talks to
    one system: commands with their acks, and the latest heartbeat."""

    def __init__(self, port: int, target: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.02)
        self.target, self.peer = target, None
        self.encoder, self.parser = mavlink2.MAVLink(None, 245, 190), mavlink2.MAVLink(None)
        self.received = []

    def close(self):
        self.sock.close()

    def send(self, msg):
        self.sock.sendto(msg.pack(self.encoder), self.peer)
        self.encoder.seq = (self.encoder.seq + 1) % 256

    def pump(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, self.peer = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_srcSystem() == self.target and msg.get_srcComponent() == 1:
                    self.received.append(msg)

    def heartbeat(self):
        return next(m for m in reversed(self.received) if m.get_type() == "HEARTBEAT")

    HEARTBEAT_WAIT_S = 4.0  # a 1 Hz heartbeat; PX4 beside CPU-bound processes sends it late

    def next_heartbeat(self, after: int, settle_s: float = 0.1, why: str = ""):
        """The first HEARTBEAT received at least ``settle_s`` after message ``after`` (a 1 Hz
        heartbeat, so within about a second on a quiet machine): it shows the state the
        acknowledged command left."""
        self.pump(settle_s)
        start = max(after, len(self.received))
        end = time.monotonic() + self.HEARTBEAT_WAIT_S
        while time.monotonic() < end:
            beats = [m for m in self.received[start:] if m.get_type() == "HEARTBEAT"]
            if beats:
                return beats[0]
            self.pump(0.02)
        raise AssertionError(
            f"no HEARTBEAT from system {self.target} within {self.HEARTBEAT_WAIT_S} s{why}"
        )

    def command(self, command, *params):
        """Sends a COMMAND_LONG, resent each second without an answer (confirmation counted
        up, as MAVSDK and MAVProxy resend), for up to 6 s; its answer."""
        params = list(params) + [0.0] * (7 - len(params))
        start = len(self.received)
        end = time.monotonic() + 6.0
        confirmation, resend = 0, 0.0
        while time.monotonic() < end:
            if time.monotonic() >= resend and confirmation < 6:
                msg = mavlink2.MAVLink_command_long_message(
                    self.target, 1, command, confirmation, *params
                )
                self.send(msg)
                confirmation, resend = confirmation + 1, time.monotonic() + 1.0
            self.pump(0.05)
            acks = [
                m
                for m in self.received[start:]
                if m.get_type() == "COMMAND_ACK" and m.command == command
            ]
            if acks:
                beat = self.next_heartbeat(
                    after=len(self.received), why=f" after the ack of command {command}"
                )
                result = mavlink2.enums["MAV_RESULT"][acks[0].result].name
                mode = Px4Mode.from_custom_mode(beat.custom_mode).name
                return (command, result.removeprefix("MAV_RESULT_"), mode, beat.base_mode)
        return (command, None)


def _answers(port: int, target: int) -> list:
    """The same commands, in the same order, to a PX4 (real or not); what came back."""
    client = RawClient(port, target)
    try:
        end = time.monotonic() + 30.0
        while time.monotonic() < end:  # a real PX4 is STANDBY (ready) some seconds after boot
            client.pump(0.5)
            beats = [m for m in client.received if m.get_type() == "HEARTBEAT"]
            if beats and beats[-1].system_status == mavlink2.MAV_STATE_STANDBY:
                break
        beat = client.heartbeat()
        answers = [("boot", beat.autopilot, beat.type, beat.base_mode, beat.custom_mode)]
        for command in [
            (512, 148),  # REQUEST_MESSAGE AUTOPILOT_VERSION
            (520, 1),  # REQUEST_AUTOPILOT_CAPABILITIES
            (512, 242),  # REQUEST_MESSAGE HOME_POSITION
            (511, 245, 1e6),  # SET_MESSAGE_INTERVAL EXTENDED_SYS_STATE 1 Hz
            (512, 9999),  # REQUEST_MESSAGE of no message
            (31000,),  # no such command
            (400, 0),  # disarm, disarmed
            (176, 1, 6),  # OFFBOARD, disarmed, no setpoints
            (176, 1, 4, 3),  # HOLD
            (400, 1),  # arm
            (176, 129, 6),  # OFFBOARD, armed, no setpoints
            (400, 0),  # disarm, on the ground
        ]:
            answers.append(client.command(*command))
        return answers
    finally:
        client.close()


def test_the_stand_in_answers_commands_as_the_real_px4(real_px4, start_sitl):
    t0 = time.perf_counter()
    px4 = _answers(real_px4.ready(RealPx4.BOOT), PX4_INSTANCE + 1)
    last = px4[-1]  # the disarm on the ground
    if (
        last[1:3] == ("ACCEPTED", "AUTO.LOITER")
        and not last[3] & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    ):
        real_px4.state = RealPx4.HOLD  # as the flight starts: disarmed on the ground in HOLD
    client_port = _free_udp_port()
    proc, _ = start_sitl("--listen", "udpin:127.0.0.1:0", "--send-to", f"127.0.0.1:{client_port}")
    stand_in = _answers(client_port, 1)
    _stop(proc)
    print(f"real PX4: {px4}\nstand-in: {stand_in}\n{time.perf_counter() - t0:.1f} s")
    assert stand_in == px4


def test_the_same_mavsdk_flight_on_the_real_px4(real_px4):
    """After the commands above (PX4 left disarmed in HOLD) or on a fresh PX4."""
    t0 = time.perf_counter()
    port = real_px4.ready(RealPx4.BOOT, RealPx4.HOLD)
    flight = asyncio.run(asyncio.wait_for(_fly(f"udpin://127.0.0.1:{port}", 9.0, 5.0), 80.0))
    print(f"MAVSDK on the real PX4: {flight}, {time.perf_counter() - t0:.1f} s")
    # PX4 takes its time from the ground (spool-up, takeoff detection, a velocity ramp): the
    # climb rate reaches the command some 9 s after offboard starts. Its own LOCAL_POSITION_NED
    # vz (climb_reported) may read up to ~15 % off its position's rate meanwhile; not checked.
    assert flight["climb"] == pytest.approx(CLIMB_M_S, abs=PX4_CLIMB_TOLERANCE_M_S)
    assert flight["mode"] == FlightMode.OFFBOARD
    assert flight["in_air"] == LandedState.IN_AIR
    assert flight["landed"] == LandedState.ON_GROUND
    # The body-frame leg is printed, not checked: on this shared machine PX4's SIH reached only
    # 0.5-0.7 m/s of the 1 m/s within 5 s, its heading drifting by up to 17 degrees.
