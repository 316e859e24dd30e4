"""SitlVehicles in-process over UDP on 127.0.0.1: telemetry, setpoints, failsafe, bad input."""

import math
import socket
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
from mjdmpc.mavlink.sitl import SitlSettings, SitlVehicles, VehicleMode, limits_for
from mjdmpc.mavlink.sitl_cli import main

STARTS = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0]])  # ENU
YAWS = np.array([0.0, math.pi / 2])


@pytest.fixture
def sitl(realtime):
    vehicles = SitlVehicles("udpin:127.0.0.1:0", STARTS, YAWS)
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
    assert stats.overruns == 0


def test_position_setpoint_pulls_toward_the_position(realtime):
    limits = SetpointLimits(v_xy_max=1.0, v_z_max=1.0, yaw_rate_max=1.0)
    settings = SitlSettings(limits, K_p=2.0)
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
    assert "system ids 1..2" in out and '"failsafes"' in out
    assert tlog.exists()
    assert main(["paper-2", "--rate-hz", "30", "--duration", "0.1"]) == 2
