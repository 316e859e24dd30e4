"""SitlVehicles in-process over UDP on 127.0.0.1: the plain endpoint (telemetry, setpoints,
failsafe, bad input) and the PX4 face (commands and acks, setpoint forms, offboard rules, access
control, telemetry, reaction time), the latter mostly in lockstep (handle/step) for exact
figures."""

import json
import math
import socket
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    MavIdentity,
    MavLink,
    Setpoint,
    SetpointLimits,
    SetpointMode,
    SetpointStreamer,
    StreamerSettings,
    encode_setpoint,
    offboard_heartbeat,
)
from bridge.codec.modes import CUSTOM_MODE_ENABLED, PX4_HOLD, PX4_OFFBOARD
from bridge.errors import InvalidSetpointError, UnsupportedSetpointError
from mjdmpc.mavlink.access import parse_accept
from mjdmpc.mavlink.commander import CommanderSettings
from mjdmpc.mavlink.geodetic import GeodeticOrigin
from mjdmpc.mavlink.px4_autopilot import Px4Settings
from mjdmpc.mavlink.sitl import (
    SitlAutopilot,
    SitlSettings,
    SitlVehicles,
    VehicleMode,
    limits_for,
)
from mjdmpc.mavlink.sitl_cli import main
from mjdmpc.mavlink.targets import decode_target

STARTS = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0]])  # ENU
YAWS = np.array([0.0, math.pi / 2])
PLAIN = SitlSettings(autopilot=SitlAutopilot.PLAIN)


@pytest.fixture
def sitl(realtime):
    """The plain endpoint (always armed, setpoints from anyone) in its thread."""
    vehicles = SitlVehicles("udpin:127.0.0.1:0", STARTS, YAWS, PLAIN)
    with vehicles:
        vehicles.start()
        yield vehicles


@pytest.fixture
def gcs(sitl):
    """The controller's side: a link to the SITL and a streamer for UAV 1."""
    port = sitl.local_address[1]
    with MavLink(f"udpout:127.0.0.1:{port}", MavIdentity(1)) as link:
        yield link


def _collect(link: MavLink, seconds: float) -> list:
    """(arrival time, message) pairs received within ``seconds``."""
    out = []
    end = time.monotonic() + seconds
    while (remaining := end - time.monotonic()) > 0:
        out += [(time.monotonic(), m) for m in link.receive(timeout=remaining)]
    return out


def _of(messages, kind: str, system_id: int) -> list:
    return [(t, m) for t, m in messages if m.get_type() == kind and m.get_srcSystem() == system_id]


def test_settings_are_checked():
    with pytest.raises(ValueError, match="telemetry_hz must divide f_inner"):
        SitlSettings(telemetry_hz=30.0)
    with pytest.raises(ValueError, match="failsafe_s"):
        SitlSettings(failsafe_s=0.0)
    limits = limits_for(2.5)
    assert limits.v_xy_max == limits.v_z_max == pytest.approx(2.5 * math.sqrt(3.0))


def test_each_vehicle_answers_with_its_system_id(sitl, gcs):
    gcs.send(offboard_heartbeat())  # a udpin vehicle learns where to send
    received = _collect(gcs, 1.3)
    for system_id, start_enu in ((1, STARTS[0]), (2, STARTS[1])):
        beats = _of(received, "HEARTBEAT", system_id)
        assert 1 <= len(beats) <= 2
        assert all(m.get_srcComponent() == mavlink2.MAV_COMP_ID_AUTOPILOT1 for _, m in beats)
        assert all(m.autopilot == mavlink2.MAV_AUTOPILOT_GENERIC for _, m in beats)
        positions = _of(received, "LOCAL_POSITION_NED", system_id)
        attitudes = _of(received, "ATTITUDE", system_id)
        for stream in (positions, attitudes):
            rate = (len(stream) - 1) / (stream[-1][0] - stream[0][0])
            assert rate == pytest.approx(50.0, rel=0.1)
        last = positions[-1][1]
        # ENU (e, n, u) is NED (n, e, -u); the feet stand on the ground at z = 0.
        np.testing.assert_allclose([last.x, last.y, last.z], start_enu[[1, 0, 2]], atol=1e-3)
        yaw_ned = math.pi / 2 - YAWS[system_id - 1]
        assert math.remainder(attitudes[-1][1].yaw - yaw_ned, 2 * math.pi) == pytest.approx(
            0.0, abs=1e-3
        )


def test_velocity_setpoints_fly_the_addressed_uav_and_failsafe_engages_and_releases(sitl, gcs):
    """North (NED x) + up (NED -z) at 1 m/s each moves UAV 1 along +y and +z in ENU."""
    setpoint = Setpoint(velocity=(1.0, 0.0, -1.0), yaw_rate=0.2)
    streamer = SetpointStreamer(gcs, [MavIdentity(1)], StreamerSettings(rate_hz=20.0))
    streamer.update(1, setpoint)
    with streamer:
        flight = _collect(gcs, 2.5)
    stopped = time.monotonic()
    moved = sitl.positions() - STARTS
    assert moved[0, 1] == pytest.approx(2.0, abs=0.5)  # ENU north
    assert moved[0, 2] == pytest.approx(2.0, abs=0.5)  # ENU up
    assert abs(moved[0, 0]) < 0.1
    np.testing.assert_allclose(moved[1], 0.0, atol=1e-3)  # UAV 2 was not addressed
    north = [m.x for _, m in _of(flight, "LOCAL_POSITION_NED", 1)]
    assert north[-1] - north[0] > 1.5
    attitudes = _of(flight, "ATTITUDE", 1)[25:]  # after the yaw rate has built up
    yaw = np.unwrap([m.yaw for _, m in attitudes])
    yaw_rate = (yaw[-1] - yaw[0]) / (attitudes[-1][0] - attitudes[0][0])
    assert yaw_rate == pytest.approx(0.2, abs=0.03)  # NED: clockwise seen from above
    assert sitl.stats().modes[1] is VehicleMode.OFFBOARD

    hover = _collect(gcs, 1.5)
    texts = _of(hover, "STATUSTEXT", 1)
    assert len(texts) == 1 and "Failsafe" in texts[0][1].text
    assert texts[0][1].severity == mavlink2.MAV_SEVERITY_WARNING
    assert 0.45 < texts[0][0] - stopped < 0.7
    stats = sitl.stats()
    assert stats.modes[1] is VehicleMode.FAILSAFE and stats.failsafes[1] == 1
    braked = [m for _, m in _of(hover, "LOCAL_POSITION_NED", 1)][-10:]
    assert all(math.hypot(m.vx, m.vy) < 0.1 and abs(m.vz) < 0.1 for m in braked)  # hovering
    assert stats.modes[2] is VehicleMode.WAITING and stats.failsafes[2] == 0

    streamer = SetpointStreamer(gcs, [MavIdentity(1)], StreamerSettings(rate_hz=20.0))
    streamer.update(1, Setpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=0.0))
    with streamer:
        resumed = _collect(gcs, 0.3)
    assert any("released" in m.text for _, m in _of(resumed, "STATUSTEXT", 1))
    stats = sitl.stats()
    assert stats.releases[1] == 1 and stats.modes[1] is VehicleMode.OFFBOARD


def _frame(encoder: mavlink2.MAVLink, msg: mavlink2.MAVLink_message) -> bytearray:
    frame = bytearray(msg.pack(encoder))
    encoder.seq = (encoder.seq + 1) % 256
    return frame


def _faults(rng: np.random.Generator) -> list[tuple[str, bytes]]:
    """10 000 random datagrams, then 50 of each listed fault, shuffled."""
    encoder = mavlink2.MAVLink(None, 77, 191)
    valid = encode_setpoint(
        Setpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=0.0), target_system=1, time_boot_ms=0
    )
    unsupported = encode_setpoint(
        Setpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=0.0), target_system=1, time_boot_ms=0
    )
    unsupported.type_mask = 0x0FF8  # position only: not one of the bridge's pairs
    not_a_number = encode_setpoint(
        Setpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=0.0), target_system=1, time_boot_ms=0
    )
    not_a_number.vx = math.nan
    faults = [("random", rng.bytes(int(rng.integers(1, 281)))) for _ in range(10_000)]
    for _ in range(50):
        frame = _frame(encoder, valid)
        faults.append(("truncated", bytes(frame[: int(rng.integers(1, len(frame) - 1))])))
        frame = _frame(encoder, valid)
        frame[-1] ^= 0x5A
        faults.append(("bad_crc", bytes(frame)))
        lost = encode_setpoint(
            Setpoint(velocity=(1.0, 0.0, 0.0), yaw_rate=0.0), target_system=9, time_boot_ms=0
        )
        faults.append(("unknown_system", bytes(_frame(encoder, lost))))
        faults.append(("invalid_setpoint", bytes(_frame(encoder, not_a_number))))
        too_fast = encode_setpoint(
            Setpoint(velocity=(0.0, 0.0, -100.0), yaw_rate=0.0), target_system=2, time_boot_ms=0
        )
        faults.append(("clamped", bytes(_frame(encoder, too_fast))))
        faults.append(("unsupported_setpoint", bytes(_frame(encoder, unsupported))))
        other = mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        faults.append(("ignored", bytes(_frame(encoder, other))))
    order = rng.permutation(len(faults))
    return [faults[i] for i in order]


def test_bad_input_is_counted_and_a_valid_stream_still_flies(sitl, gcs):
    settings = StreamerSettings(rate_hz=20.0)
    streamer = SetpointStreamer(gcs, [MavIdentity(1)], settings)
    streamer.update(1, Setpoint(velocity=(0.0, 1.0, -0.5), yaw_rate=0.0))  # NED east, up
    faults = _faults(np.random.default_rng(3))
    kinds = Counter(kind for kind, _ in faults)
    address = sitl.local_address
    with streamer, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        t0 = time.perf_counter()
        reads0 = sitl.stats().link.reads
        for start in range(0, len(faults), 100):
            for _, datagram in faults[start : start + 100]:
                attacker.sendto(datagram, address)
            end = time.monotonic() + 2.0  # wait for the batch: a full socket buffer drops
            while sitl.stats().link.reads - reads0 < start + 100 and time.monotonic() < end:
                gcs.receive(timeout=0.005)
        elapsed = time.perf_counter() - t0
        _collect(gcs, 0.5)
        velocity = sitl.velocities()[0]
    stats = sitl.stats()
    print(f"{len(faults)} bad datagrams in {elapsed:.2f} s: {stats.as_dict()}")
    np.testing.assert_allclose(velocity, [1.0, 0.0, 0.5], atol=0.1)  # ENU: east, up
    assert stats.failsafes[1] == 0 and stats.modes[1] is VehicleMode.OFFBOARD
    for kind in ("unknown_system", "invalid_setpoint", "unsupported_setpoint"):
        assert stats.rejected[kind] == kinds[kind]
    assert stats.clamped[2] == stats.setpoints[2] == kinds["clamped"]
    assert stats.ignored["COMMAND_LONG"] == kinds["ignored"]
    bad = stats.link.bad_data
    assert bad["truncated"] >= kinds["truncated"]
    assert bad["bad_crc"] >= kinds["bad_crc"]
    assert stats.link.total_bad >= kinds["random"]
    # That the valid stream kept the vehicle is the failsafe count above (it engages after the
    # stream's loss timeout). Its overruns (periods it fell 0.1 s behind real time, printed) are
    # the scheduler's: beside another test worker 3 came in 3.65 s, flood or not.


def test_position_setpoint_pulls_toward_the_position(realtime):
    limits = SetpointLimits(v_xy_max=1.0, v_z_max=1.0, yaw_rate_max=1.0)
    settings = SitlSettings(autopilot=SitlAutopilot.PLAIN, limits=limits, K_p=2.0)
    vehicles = SitlVehicles("udpin:127.0.0.1:0", STARTS[:1], YAWS[:1], settings)
    target_ned = (0.0, 1.0, -1.0)  # 1 m east and 1 m up of UAV 1's start
    setpoint = Setpoint(
        velocity=(0.0, 0.0, 0.0),
        yaw_rate=0.0,
        mode=SetpointMode.POSITION_VELOCITY_LOCAL_NED,
        position=target_ned,
    )
    with vehicles, MavLink(f"udpout:127.0.0.1:{vehicles.local_address[1]}", MavIdentity(1)) as gcs:
        vehicles.start()
        streamer = SetpointStreamer(gcs, [MavIdentity(1)], StreamerSettings(rate_hz=20.0))
        streamer.update(1, setpoint)
        with streamer:
            _collect(gcs, 2.5)
        np.testing.assert_allclose(vehicles.positions()[0], [1.0, 0.0, 1.0], atol=0.15)


def test_command_line_runs_for_its_duration_and_prints_counters(capsys, tmp_path):
    tlog = tmp_path / "sitl.tlog"
    argv = ["paper-2", "--listen", "udpin:127.0.0.1:0", "--duration", "0.3", "--tlog", str(tlog)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "paper-2 (px4), system ids 1..2" in out and '"failsafes"' in out
    assert tlog.exists()
    assert main(["paper-2", "--rate-hz", "30", "--duration", "0.1"]) == 2
    short = ["paper-2", "--listen", "udpin:127.0.0.1:0", "--duration", "0.1"]
    assert main([*short, "--autopilot", "plain"]) == 0
    assert "paper-2 (plain)" in capsys.readouterr().out
    px4_options = ["--accept", "245:190,1", "--origin", "47,8,500", "--offboard-loss-s", "2"]
    assert main([*short, *px4_options, "--send-to", "127.0.0.1:9"]) == 0
    assert "sending to 127.0.0.1:9, on 127.0.0.1:" in capsys.readouterr().out
    for bad in (["--accept", "77:0"], ["--origin", "95,8,400"], ["--send-to", "127.0.0.1"]):
        with pytest.raises(SystemExit) as exc:
            main(["paper-2", "--duration", "0.1", *bad])
        assert exc.value.code == 2
    capsys.readouterr()
    (tmp_path / "short.key").write_text("abc")
    assert main([*short, "--signing-key", str(tmp_path / "short.key")]) == 2
    assert "--signing-key: signing key file" in capsys.readouterr().err
    (tmp_path / "raw.key").write_bytes(bytes(range(32)))
    assert main([*short, "--signing-key", str(tmp_path / "raw.key")]) == 0
    assert "system ids 1..2, signed, on 127.0.0.1:" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "--listen udpin:127.0.0.1:14580 --send-to 127.0.0.1:14540" in capsys.readouterr().out


# --- The PX4 face ----------------------------------------------------------------------------

GCS = (245, 190)  # MAVSDK's ground-station identity
ROGUE = (77, 1)
ORIGIN = GeodeticOrigin(47.0, 8.0, 500.0)
NAN = math.nan
ARM, DISARM_FORCE = (400, 1.0), (400, 0.0, 21196.0)


class Lockstep:
    """A PX4-face SITL stepped by hand, with a socket that gets everything it sends.

    ``send`` hands it messages as if received from a source; ``run`` flies whole periods,
    feeding a setpoint stream at 20 Hz if one is set, and collects what came back.
    """

    def __init__(self, starts=STARTS, yaws=YAWS, accept=()):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        px4 = Px4Settings(commander=CommanderSettings(accept=accept), origin=ORIGIN)
        settings = SitlSettings(px4=px4, telemetry_hz=10.0)
        peer = ("127.0.0.1", self.sock.getsockname()[1])
        self.sitl = SitlVehicles("udpin:127.0.0.1:0", starts, yaws, settings, send_to=(peer,))
        self.sitl.open()
        self._parser = mavlink2.MAVLink(None)
        self._encoders = {}
        self.received = []  # (sim time, message)
        self.stream = None  # (source, message) sent every 5 periods
        self.track = []  # positions after every period

    def close(self):
        self.sitl.close()
        self.sock.close()

    def send(self, msg, source=GCS):
        encoder = self._encoders.setdefault(source, mavlink2.MAVLink(None, *source))
        frame = msg.pack(encoder)
        encoder.seq = (encoder.seq + 1) % 256
        self.sitl.handle([mavlink2.MAVLink(None).parse_char(frame)])
        self._drain()

    def command(self, target, command, *params, source=GCS):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink2.MAVLink_command_long_message(target, 1, command, 0, *p), source)
        return self.acks(command, target or 1)[-1]

    def run(self, seconds, every=None):
        for k in range(round(seconds * 100)):
            if self.stream is not None and k % 5 == 0:
                self.send(self.stream[1], self.stream[0])
            if every is not None:
                every(k)
            self.sitl.step()
            self.track.append(self.sitl.positions())
            if k % 10 == 0:
                self._drain()
        self._drain()

    def _drain(self):
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return
            for msg in self._parser.parse_buffer(data) or []:
                self.received.append((self.sitl.stats().sim_time_s, msg))

    def of(self, kind, system_id=1):
        return [
            m for _, m in self.received if m.get_type() == kind and m.get_srcSystem() == system_id
        ]

    def acks(self, command, system_id=1):
        return [m for m in self.of("COMMAND_ACK", system_id) if m.command == command]

    def mode(self, system_id=1):
        return self.sitl.stats().flight_modes[system_id]


@pytest.fixture
def px4():
    lockstep = Lockstep()
    yield lockstep
    lockstep.close()


def _velocity_setpoint(target, v_ned, mask=0x0DC7, frame=1, yaw=0.0, yaw_rate=0.0, p_ned=(0, 0, 0)):
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        0, target, 1, frame, mask, *p_ned, *v_ned, 0.0, 0.0, 0.0, yaw, yaw_rate
    )


def _accepted(ack):
    return (
        ack.result == mavlink2.MAV_RESULT_ACCEPTED
        and (
            ack.target_system,
            ack.target_component,
        )
        == GCS
    )


def test_px4_boots_disarmed_and_answers_every_command(px4):
    px4.run(1.1)
    beats = px4.of("HEARTBEAT")
    assert len(beats) == 2 and len(px4.of("HEARTBEAT", 2)) == 2
    beat = beats[-1]
    assert (beat.autopilot, beat.type) == (mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_TYPE_QUADROTOR)
    assert beat.custom_mode == PX4_HOLD.custom_mode
    assert beat.base_mode == 29 and beat.base_mode & CUSTOM_MODE_ENABLED  # PX4's disarmed HOLD
    assert beat.system_status == mavlink2.MAV_STATE_STANDBY
    assert px4.of("EXTENDED_SYS_STATE")[-1].landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
    # Flat earth: UAV 2 stands 6 m east of the origin.
    east = px4.of("GLOBAL_POSITION_INT", 2)[-1]
    origin = px4.of("GPS_GLOBAL_ORIGIN")[-1]
    assert (origin.latitude, origin.longitude, origin.altitude) == (470000000, 80000000, 500000)
    metres_per_deg_lon = 6378137.0 * math.cos(math.radians(47.0)) * math.pi / 180.0
    assert east.lat == pytest.approx(470000000, abs=2) and east.relative_alt == pytest.approx(
        0, abs=5
    )
    assert east.alt == pytest.approx(500000, abs=5)
    assert (east.lon - 80000000) * 1e-7 * metres_per_deg_lon == pytest.approx(6.0, abs=0.05)

    assert _accepted(px4.command(1, 512, 148))  # REQUEST_MESSAGE AUTOPILOT_VERSION
    version = px4.of("AUTOPILOT_VERSION")[-1]
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert _accepted(px4.command(1, 520, 1))  # REQUEST_AUTOPILOT_CAPABILITIES
    assert _accepted(px4.command(1, 512, 242))  # HOME_POSITION
    assert len(px4.of("AUTOPILOT_VERSION")) == 2 and px4.of("HOME_POSITION")
    assert _accepted(px4.command(1, 511, 245, 1e6))  # EXTENDED_SYS_STATE at 1 Hz
    assert px4.command(1, 512, 9999).result == mavlink2.MAV_RESULT_DENIED
    assert px4.command(1, 31000).result == mavlink2.MAV_RESULT_UNSUPPORTED
    # As PX4 answers (measured on PX4 main): disarmed, OFFBOARD is taken without setpoints,
    # but arming in it then needs them.
    assert _accepted(px4.command(1, 176, 1, PX4_OFFBOARD.main))
    assert px4.mode() == "OFFBOARD"
    assert px4.command(1, *ARM).result == mavlink2.MAV_RESULT_DENIED
    assert "Arming denied" in px4.of("STATUSTEXT")[-1].text
    assert _accepted(px4.command(1, 176, 1, PX4_HOLD.main, PX4_HOLD.sub))

    px4.send(mavlink2.MAVLink_ping_message(1234, 7, 0, 0))
    pongs = px4.of("PING")
    assert {(p.time_usec, p.seq, p.target_system, p.target_component) for p in pongs} == {
        (1234, 7, *GCS)
    }
    px4.send(mavlink2.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
    assert px4.of("PARAM_VALUE")[-1].param_value == pytest.approx(1.0)
    px4.send(mavlink2.MAVLink_param_request_list_message(1, 1))
    values = px4.of("PARAM_VALUE")[1:]
    assert len(values) == values[0].param_count and values[0].param_count >= 10
    real32 = mavlink2.MAV_PARAM_TYPE_REAL32
    px4.send(mavlink2.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 5.0, real32))
    refused = px4.of("PARAM_VALUE")[-1]  # read-only: the unchanged value comes back
    assert refused.param_id == "COM_OF_LOSS_T" and refused.param_value == pytest.approx(1.0)

    assert _accepted(px4.command(1, *ARM))
    px4.run(1.1)
    beat = px4.of("HEARTBEAT")[-1]
    assert beat.base_mode == 157  # PX4's armed HOLD: armed, custom, stabilize, guided, auto
    assert beat.system_status == mavlink2.MAV_STATE_ACTIVE
    later = px4.command(1, 176, 129, PX4_OFFBOARD.main)  # armed, no setpoints streaming
    assert later.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    assert px4.of("STATUSTEXT")[-1].text == "Switching to Offboard is currently not available"
    takeoff = mavlink2.MAVLink_command_int_message(
        1, 1, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 22, 0, 0, NAN, 0, 0, NAN, 0, 0, 3.0
    )
    px4.send(takeoff)
    assert _accepted(px4.acks(22)[-1])
    assert px4.mode() == "AUTO.TAKEOFF"
    start = len(px4.track)
    px4.run(2.5)
    assert px4.mode() == "AUTO.LOITER"  # within NAV_MC_ALT_RAD = 0.8 m, then holding 3 m
    px4.run(4.0)
    assert px4.sitl.positions()[0, 2] == pytest.approx(3.0, abs=0.05)
    climb = np.diff([p[0, 2] for p in px4.track[start:]]) * 100.0
    assert climb.max() == pytest.approx(1.5, abs=0.1)  # MPC_TKO_SPEED

    assert _accepted(px4.command(1, 21, *[NAN] * 7))
    px4.run(8.0)
    stats = px4.sitl.stats()
    assert stats.armed == {1: False, 2: False} and stats.flight_modes[1] == "AUTO.LAND"
    assert px4.sitl.positions()[0, 2] == pytest.approx(0.0, abs=0.05)
    assert px4.of("EXTENDED_SYS_STATE")[-1].landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
    texts = [m.text for m in px4.of("STATUSTEXT")]
    assert "Takeoff detected" in texts and texts[-1] == "Disarmed by landing"
    assert stats.acks["DENIED"] == 2 and stats.acks["UNSUPPORTED"] == 1
    assert stats.acks["TEMPORARILY_REJECTED"] == 1
    assert stats.pings == 1 and stats.rejected == {}


def test_px4_offboard_needs_a_stream_and_holds_when_it_stops(px4):
    assert _accepted(px4.command(2, *ARM))
    px4.stream = (GCS, _velocity_setpoint(2, (0.0, 0.0, -1.0)))
    px4.run(0.3)
    assert _accepted(px4.command(2, 176, 129, PX4_OFFBOARD.main))
    px4.run(2.0)
    assert px4.mode(2) == "OFFBOARD"
    assert px4.sitl.velocities()[1, 2] == pytest.approx(1.0, abs=0.05)
    in_air = px4.command(2, 400, 0)  # disarm while flying: PX4 refuses for now
    assert in_air.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED and px4.sitl.stats().armed[2]
    px4.stream = None
    stopped = len(px4.track)
    px4.run(0.9)
    assert px4.mode(2) == "OFFBOARD"  # COM_OF_LOSS_T = 1 s
    px4.run(0.2)
    stats = px4.sitl.stats()
    assert stats.flight_modes[2] == "AUTO.LOITER" and stats.failsafes[2] == 1
    assert stats.modes[2] is VehicleMode.FAILSAFE
    assert "Failsafe" in px4.of("STATUSTEXT", 2)[-1].text
    px4.run(3.0)
    altitude = px4.track[-1][1, 2]
    assert abs(px4.sitl.velocities()[1]).max() < 0.05  # holding
    assert altitude == pytest.approx(px4.track[stopped + 100][1, 2], abs=0.3)
    np.testing.assert_allclose(px4.track[-1][0], STARTS[0], atol=1e-6)  # UAV 1 never flew


SETPOINT_FORMS = {
    # name: (frame, mask, position NED, velocity NED, yaw NED, yaw rate NED)
    "position": (1, 0x0DF8, (1.0, 2.0, -3.0), (0.0, 0.0, 0.0), 0.0, 0.0),
    "position_yaw": (1, 0x09F8, (1.0, 2.0, -3.0), (0.0, 0.0, 0.0), 0.0, 0.0),
    "velocity": (1, 0x0DC7, (0.0, 0.0, 0.0), (0.5, 0.0, -0.5), 0.0, 0.0),
    "velocity_yaw": (1, 0x09C7, (0.0, 0.0, 0.0), (0.5, 0.0, -0.5), 0.0, 0.0),
    "velocity_yaw_rate": (1, 0x05C7, (0.0, 0.0, 0.0), (0.5, 0.0, -0.5), 0.0, 0.3),
    "position_velocity": (1, 0x0DC0, (1.0, 2.0, -3.0), (0.1, 0.2, -0.3), 0.0, 0.0),
    "body_velocity": (8, 0x0DC7, (0.0, 0.0, 0.0), (0.5, 0.0, -0.5), 0.0, 0.0),
    "body_velocity_yaw_rate": (8, 0x05C7, (0.0, 0.0, 0.0), (0.5, 0.0, -0.5), 0.0, 0.3),
}


@pytest.mark.parametrize("form", SETPOINT_FORMS)
def test_px4_flies_every_multicopter_setpoint_form(form):
    """UAV 1 stands at the origin facing east (ENU yaw 0, NED yaw pi/2)."""
    frame, mask, p_ned, v_ned, yaw, yaw_rate = SETPOINT_FORMS[form]
    px4 = Lockstep()
    try:
        px4.command(1, *ARM)
        px4.stream = (GCS, _velocity_setpoint(1, v_ned, mask, frame, yaw, yaw_rate, p_ned))
        px4.run(0.1)
        assert _accepted(px4.command(1, 176, 1, PX4_OFFBOARD.main))
        px4.run(8.0 if "position" in form or "yaw" in form else 3.0)  # K_p = K_psi = 1/s
        stats = px4.sitl.stats()
    finally:
        px4.close()
    assert stats.flight_modes[1] == "OFFBOARD" and stats.setpoints[1] > 0
    assert stats.rejected == {} and stats.failsafes[1] == 0
    local = px4.of("LOCAL_POSITION_NED")[-1]
    velocity = np.array([local.vx, local.vy, local.vz])
    if form == "position_velocity":  # a fixed position with a feed-forward v: v = K_p (p - p_sp)
        rest = np.add(p_ned, v_ned)  # K_p = 1/s
        np.testing.assert_allclose([local.x, local.y, local.z], rest, atol=0.05)
    elif "position" in form:  # absolute NED positions
        np.testing.assert_allclose([local.x, local.y, local.z], p_ned, atol=0.05)
    elif form == "body_velocity":  # forward is east: PX4 turns it by the heading only
        np.testing.assert_allclose(velocity, [0.0, 0.5, -0.5], atol=0.05)
    elif form == "body_velocity_yaw_rate":  # forward turns with the heading
        assert np.hypot(*velocity[:2]) == pytest.approx(0.5, abs=0.05)
        assert velocity[2] == pytest.approx(-0.5, abs=0.05)
    else:
        np.testing.assert_allclose(velocity, v_ned, atol=0.05)
    yaw_track = np.unwrap([m.yaw for m in px4.of("ATTITUDE")])
    if not mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE:  # turned to north
        assert math.remainder(yaw_track[-1] - yaw, 2 * math.pi) == pytest.approx(0.0, abs=0.02)
    elif not mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE:  # NED: clockwise
        assert yaw_track[-1] - yaw_track[-11] == pytest.approx(yaw_rate, abs=0.02)  # over 1 s
    else:  # the heading holds
        assert yaw_track[-1] == pytest.approx(math.pi / 2, abs=0.01)


def test_decode_target_reads_what_px4_reads():
    def message(frame, mask, yaw=0.0, yaw_rate=0.0, **fields):
        values = dict.fromkeys(("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz"), 0.0)
        values.update(fields)
        return mavlink2.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, mask, *values.values(), yaw, yaw_rate
        )

    # Position x, y and velocity z (an altitude-rate hold): axis by axis, NED -> ENU.
    target = decode_target(message(1, 0x0DC4 | 0x0018, x=1.0, y=2.0, vz=-0.5), yaw_enu=0.0)
    np.testing.assert_array_equal(target.position, [2.0, 1.0, NAN])
    np.testing.assert_array_equal(target.velocity, [NAN, NAN, 0.5])
    assert math.isnan(target.yaw) and math.isnan(target.yaw_rate)
    # Body NED: turned by the heading only (ENU yaw 0 = facing east), vertical as given.
    target = decode_target(message(8, 0x05C7, vx=1.0, vy=0.5, vz=-0.2, yaw_rate=0.1), 0.0)
    np.testing.assert_allclose(target.velocity, [1.0, -0.5, 0.2], atol=1e-12)
    assert target.yaw_rate == pytest.approx(-0.1) and not target.uses_position
    with pytest.raises(
        UnsupportedSetpointError, match=r"coordinate_frame=12 \(MAV_FRAME_BODY_FRD\)"
    ):
        decode_target(message(12, 0x05C7), 0.0)
    with pytest.raises(UnsupportedSetpointError, match="acceleration"):
        decode_target(message(1, 0x0C07), 0.0)
    with pytest.raises(InvalidSetpointError, match="neither a position nor a velocity"):
        decode_target(message(1, 0x0DFF), 0.0)
    with pytest.raises(InvalidSetpointError, match="field vx=nan"):
        decode_target(message(1, 0x0DC7, vx=NAN), 0.0)


def _controlled_flight(accept=(), rogue=False):
    """The controller arms UAV 2, climbs and flies north in offboard, then lands it. A rogue,
    if there, first tries to arm it (only with an allow-list: without one, the first source to
    arm a vehicle is its controller), then streams setpoints toward UAV 1 and sends commands."""
    px4 = Lockstep(accept=accept)
    rogue_setpoint = _velocity_setpoint(2, (0.0, -2.0, 0.0))  # NED west: into UAV 1
    rogue_commands = [
        (176, 1, 4, 6),  # AUTO.LAND
        DISARM_FORCE,
        (511, 32, -1),  # silence LOCAL_POSITION_NED
        (22, NAN, NAN, NAN, NAN, NAN, NAN, 600.0),
    ]
    sent = Counter()

    def interfere(k):
        if k % 5 == 2:
            px4.send(rogue_setpoint, ROGUE)
            sent["setpoints"] += 1
        if k % 50 == 3:
            px4.command(2, *rogue_commands[(k // 50) % len(rogue_commands)], source=ROGUE)
            sent["commands"] += 1

    try:
        if rogue and accept:
            assert px4.command(2, *ARM, source=ROGUE).result == mavlink2.MAV_RESULT_DENIED
            sent["commands"] += 1
        px4.run(0.2)
        assert _accepted(px4.command(2, *ARM))
        px4.stream = (GCS, _velocity_setpoint(2, (0.5, 0.0, -1.0)))
        during = interfere if rogue else None
        px4.run(0.1, during)
        assert _accepted(px4.command(2, 176, 1, PX4_OFFBOARD.main))
        px4.run(3.0, during)
        px4.stream = None
        assert _accepted(px4.command(2, 21))
        px4.run(5.0, during)  # ~3.5 m at 0.7 m/s
        px4.run(3.0)  # COM_DISARM_LAND = 2 s: disarmed, it has no controller any more
        return px4, sent
    finally:
        px4.close()


@pytest.mark.parametrize("accept", [(), parse_accept("245:190")], ids=["first-to-arm", "accept"])
def test_only_the_controller_flies_the_vehicle(accept):
    alone, _ = _controlled_flight(accept)
    with_rogue, sent = _controlled_flight(accept, rogue=True)
    calm, flown = np.array(alone.track), np.array(with_rogue.track)
    np.testing.assert_array_equal(flown, calm)  # bit for bit
    stats = with_rogue.sitl.stats()
    print(f"rogue refused: sent {dict(sent)}, counted {stats.foreign}, acks {stats.acks}")
    assert stats.foreign == {2: {"77:1": sent["setpoints"] + sent["commands"]}}
    rogue_acks = [a for a in with_rogue.of("COMMAND_ACK", 2) if a.target_system == ROGUE[0]]
    assert len(rogue_acks) == sent["commands"] > 4
    assert all(a.result == mavlink2.MAV_RESULT_DENIED for a in rogue_acks)
    assert sum("77:1 may not fly" in m.text for m in with_rogue.of("STATUSTEXT", 2)) == 1
    assert calm[-1][1, 1] > 1.0 and calm[-1][1, 2] < 0.05  # flew north, landed
    assert stats.armed[2] is False and stats.setpoints[2] == alone.sitl.stats().setpoints[2]


def test_px4_reaction_time_from_a_setpoint_to_the_vehicle(realtime):
    """Real time: a step of the commanded climb rate, sent at a known instant, against the first
    LOCAL_POSITION_NED (50 Hz) that shows the vehicle climbing at 10 % of it. The controller
    speaks as the bridge's streamer does (the companion computer of UAV 1: 1:191)."""
    vehicles = SitlVehicles("udpin:127.0.0.1:0", STARTS, YAWS)
    with vehicles:
        url = f"udpout:127.0.0.1:{vehicles.local_address[1]}"
        with MavLink(url, MavIdentity(1)) as gcs:
            vehicles.start()
            gcs.send(offboard_heartbeat())
            gcs.send(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            streamer = SetpointStreamer(gcs, [MavIdentity(1)], StreamerSettings(rate_hz=20.0))
            streamer.update(1, Setpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=0.0))
            with streamer:
                _collect(gcs, 0.3)
                offboard = (1, 1, 176, 0, 1, PX4_OFFBOARD.main, 0, 0, 0, 0, 0)
                gcs.send(mavlink2.MAVLink_command_long_message(*offboard))
                _collect(gcs, 0.5)
                reactions = []
                for k in range(5):
                    climb = Setpoint(velocity=(0.0, 0.0, -1.0 if k % 2 == 0 else 0.0), yaw_rate=0.0)
                    _collect(gcs, 0.7)  # settled at the previous command
                    streamer.update(1, climb)
                    sent = time.monotonic()
                    gcs.send(encode_setpoint(climb, target_system=1, time_boot_ms=0))
                    before = -1.0 - climb.velocity[2]  # the previous command's NED vz
                    for t, m in _collect(gcs, 0.5):
                        own = m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1
                        if own and abs(m.vz - before) >= 0.1:
                            reactions.append(t - sent)
                            break
            stats = vehicles.stats()
    latency = stats.setpoint_latency_ms
    print(
        f"setpoint to reaction (telemetry showing 10 % of a 1 m/s step): "
        f"{[round(1e3 * r, 1) for r in reactions]} ms; arrival to the period that flies it: "
        f"median {latency['median']:.2f} ms, p99 {latency['p99']:.2f} ms, max "
        f"{latency['max']:.2f} ms over {latency['count']} setpoints"
    )
    assert stats.flight_modes[1] == "OFFBOARD" and stats.armed[1]
    assert len(reactions) == 5 and max(reactions) < 0.15
    assert latency["max"] < 1e3 / 100.0 + 20.0  # one 10 ms period, plus scheduling


def test_px4_disarms_when_it_does_not_take_off_and_a_forced_disarm_works_in_the_air(px4):
    assert _accepted(px4.command(1, *ARM))
    px4.run(9.9)
    assert px4.sitl.stats().armed[1]
    px4.run(0.2)  # COM_DISARM_PRFLT = 10 s
    assert not px4.sitl.stats().armed[1]
    assert px4.of("STATUSTEXT")[-1].text == "Disarmed (no takeoff)"
    assert _accepted(px4.command(1, 22, *[NAN] * 7))  # TAKEOFF selected while disarmed
    assert _accepted(px4.command(1, *ARM))
    px4.run(1.5)
    assert px4.sitl.positions()[0, 2] > 1.0
    assert _accepted(px4.command(1, *DISARM_FORCE))
    assert not px4.sitl.stats().armed[1]


def test_a_fleet_beyond_ten_vehicles_answers_with_every_system_id():
    n = 12
    starts = np.zeros((n, 3))
    starts[:, 0] = 3.0 * np.arange(n)
    px4 = Lockstep(starts, np.zeros(n))
    try:
        px4.run(1.1)
        assert _accepted(px4.command(n, *ARM))
        heard = {m.get_srcSystem() for _, m in px4.received if m.get_type() == "HEARTBEAT"}
        stats = px4.sitl.stats()
    finally:
        px4.close()
    assert heard == set(range(1, n + 1))
    assert [sid for sid, armed in stats.armed.items() if armed] == [n]
    with pytest.raises(ValueError, match="1..255 vehicles"):
        SitlVehicles("udpin:127.0.0.1:0", np.zeros((256, 3)), np.zeros(256))


def test_a_hundred_vehicles_start_and_publish_at_their_rates():
    """`mjdmpc sitl swap-100` in a process of its own: every system id 1..100 publishes
    LOCAL_POSITION_NED and ATTITUDE at --rate-hz (25 Hz), GLOBAL_POSITION_INT at PX4's 10 Hz and
    HEARTBEAT at 1 Hz. Rates are read on the vehicles' own clock (time_boot_ms, the simulated
    time), so a machine too busy to keep 100 vehicles in real time still shows every period:
    no sample missing, none twice."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.05)
        sitl = subprocess.Popen(
            [sys.executable, "-m", "mjdmpc.mavlink.sitl_cli", "swap-100", "--rate-hz", "25"]
            + ["--listen", "udpin:127.0.0.1:0", "--duration", "2"]
            + ["--send-to", f"127.0.0.1:{sock.getsockname()[1]}"],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            ready = sitl.stdout.readline()
            parser, received = mavlink2.MAVLink(None), []
            give_up = time.monotonic() + 30.0
            while time.monotonic() < give_up:  # until it has exited and its last datagrams are in
                exited = sitl.poll() is not None
                try:
                    received.extend(parser.parse_buffer(sock.recv(65536)) or [])
                except TimeoutError:
                    if exited:
                        break
            out, _ = sitl.communicate(timeout=10)
        finally:
            sitl.kill()
    stats = json.loads(out[out.index("{") :])
    assert "swap-100 (px4), system ids 1..100" in ready, ready
    by = {}
    for msg in received:
        by.setdefault((msg.get_type(), msg.get_srcSystem()), []).append(msg)
    sim_s = stats["sim_time_s"]
    print(f"100 vehicles: {sim_s:.2f} s simulated in 2 s, overruns {stats['overruns']}")
    assert sim_s > 0.5
    for sid in range(1, 101):
        for kind, period_ms in (
            ("LOCAL_POSITION_NED", 40),
            ("ATTITUDE", 40),
            ("GLOBAL_POSITION_INT", 100),
        ):
            stamps = np.array([m.time_boot_ms for m in by[(kind, sid)]])
            assert np.all(np.diff(stamps) == period_ms), (kind, sid, stamps)
            assert stamps[-1] >= 1e3 * sim_s - period_ms - 10  # up to the end, one tick
        beats = len(by[("HEARTBEAT", sid)])
        assert abs(beats - (math.floor(sim_s) + 1)) <= 1, (sid, beats)
    assert set(stats["link"]["sent"]) == {str(sid) for sid in range(1, 101)}


def test_the_sitl_flies_the_vehicle_asked_for(capsys):
    argv = ["paper-2", "--listen", "udpin:127.0.0.1:0", "--duration", "0.3"]
    assert main(argv + ["--vehicle", "hexarotor"]) == 0
    out = capsys.readouterr().out
    stats = json.loads(out[out.index("{") :])
    assert stats["vehicles"]["vehicle"] == ["hexarotor", "hexarotor"]
    assert main(argv + ["--vehicle", "no-such-vehicle"]) == 2
    assert "no-such-vehicle" in capsys.readouterr().err
