"""Links, identity and streaming over real UDP/TCP sockets on 127.0.0.1, checked by pymavlink."""

import contextlib
import logging
import math
import socket
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    TYPE_MASK_VELOCITY_YAW_RATE,
    BootClock,
    LinkError,
    LinkSigning,
    MavIdentity,
    MavLink,
    MessageEncodeError,
    Setpoint,
    SetpointStreamer,
    StreamerError,
    StreamerSettings,
    encode_setpoint,
    offboard_heartbeat,
    setpoint_from_command,
    vehicle_heartbeat,
)

RATE_HZ = 20.0
PHASE_S = 0.8  # two phases of streaming, one command each


@pytest.fixture
def receiver():
    """An independent pymavlink receiver bound to a free port on 127.0.0.1."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0")
    try:
        yield conn, conn.port.getsockname()[1]
    finally:
        conn.close()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _collect(conn, duration: float) -> list:
    """(arrival time, message) pairs a pymavlink connection receives within ``duration``."""
    out = []
    end = time.monotonic() + duration
    while (remaining := end - time.monotonic()) > 0:
        msg = conn.recv_match(blocking=False)
        if msg is None:
            conn.select(min(remaining, 0.005))
        elif msg.get_type() != "BAD_DATA":
            out.append((time.monotonic(), msg))
    return out


def _receive(link: MavLink, count: int, timeout: float = 2.0) -> list:
    got = []
    end = time.monotonic() + timeout
    while len(got) < count and (remaining := end - time.monotonic()) > 0:
        got += link.receive(timeout=remaining)
    return got


def _read_tlog(path) -> list:
    log = mavutil.mavlink_connection(str(path))
    messages = []
    while (msg := log.recv_match()) is not None:
        messages.append(msg)
    log.close()
    return messages


# --- identity ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "field"),
    [((0,), "system_id"), ((256,), "system_id"), ((True,), "system_id"), ((1, 0), "component_id")],
)
def test_identity_checked(args, field):
    with pytest.raises(ValueError, match=field):
        MavIdentity(*args)


def test_boot_clock_is_monotonic_ms_and_wraps():
    times = iter([100.0, 101.2345, 100.0 + 2**32 / 1000.0 + 0.005])
    clock = BootClock(now=lambda: next(times))
    assert clock.time_boot_ms() == 1234
    assert clock.time_boot_ms() == 5  # uint32 wrap after 2**32 ms
    real = BootClock()
    stamps = [real.time_boot_ms() for _ in range(1000)]
    assert stamps == sorted(stamps) and 0 <= stamps[0] < 2**32


def test_heartbeats():
    offboard = offboard_heartbeat()
    assert (offboard.type, offboard.autopilot) == (
        mavlink2.MAV_TYPE_QUADROTOR,
        mavlink2.MAV_AUTOPILOT_INVALID,
    )
    vehicle = vehicle_heartbeat(armed=True)
    assert vehicle.autopilot == mavlink2.MAV_AUTOPILOT_GENERIC
    assert vehicle.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert not vehicle_heartbeat(armed=False).base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


# --- streaming -----------------------------------------------------------------------------

# (u, attitude ENU/FLU) per UAV and phase, chosen so the NED values are known by hand.
COMMANDS = {
    1: [
        (([1.0, 0.0, 0.0, 0.0, 0.0, 0.2], [0.0, 0.0, 0.0]), ([0.0, 1.0, 0.0], -0.2)),
        (([0.0, 1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0]), ([1.0, 0.0, 0.0], 0.0)),
    ],
    2: [
        (([2.0, 0.0, 0.5, 0.0, 0.0, -0.3], [0.0, 0.0, math.pi / 2]), ([2.0, 0.0, -0.5], 0.3)),
        (([0.0, 1.5, 0.0, 0.0, 0.0, 0.1], [0.0, 0.0, math.pi / 2]), ([0.0, -1.5, 0.0], -0.1)),
    ],
}


def _update_phase(streamer: SetpointStreamer, phase: int) -> None:
    for system_id, phases in COMMANDS.items():
        (u, attitude), _ = phases[phase]
        streamer.update(system_id, setpoint_from_command(u, attitude))


def _phase_of(msg, system_id: int) -> int:
    for phase, (_, (velocity, yaw_rate)) in enumerate(COMMANDS[system_id]):
        wire = np.array([msg.vx, msg.vy, msg.vz, msg.yaw_rate])
        # Equal within float32 rounding (cos(pi/2) leaves ~1e-16 where the hand value is 0).
        if np.allclose(wire, np.float32([*velocity, yaw_rate]), rtol=2**-23, atol=1e-7):
            return phase
    raise AssertionError(f"setpoint from {system_id} matches no command: {msg}")


@pytest.mark.parametrize("shared", [True, False], ids=["shared-link", "link-per-uav"])
def test_streamer_sends_every_uav_at_rate(tmp_path, receiver, shared, realtime):
    conn, port = receiver
    identities = [MavIdentity(1), MavIdentity(2)]
    url = f"udpout:127.0.0.1:{port}"
    with contextlib.ExitStack() as stack:
        if shared:
            link = stack.enter_context(MavLink(url, identities[0], tlog_path=tmp_path / "s.tlog"))
            links, tlogs = link, {None: (link, tmp_path / "s.tlog")}
        else:
            links, tlogs = {}, {}
            for ident in identities:
                path = tmp_path / f"uav{ident.system_id}.tlog"
                links[ident.system_id] = stack.enter_context(MavLink(url, ident, tlog_path=path))
                tlogs[ident.system_id] = (links[ident.system_id], path)
        streamer = SetpointStreamer(links, identities, StreamerSettings(rate_hz=RATE_HZ))
        _update_phase(streamer, 0)
        with streamer:
            received = _collect(conn, PHASE_S)
            _update_phase(streamer, 1)
            received += _collect(conn, PHASE_S)
        received += _collect(conn, 0.05)
        stats = streamer.stats()
        link_stats = {key: link.stats() for key, (link, _) in tlogs.items()}

    setpoints = {1: [], 2: []}
    heartbeats = {1: [], 2: []}
    seqs = {1: [], 2: []}
    for arrival, msg in received:
        system_id = msg.get_srcSystem()
        seqs[system_id].append(msg.get_seq())
        if msg.get_type() == "HEARTBEAT":
            heartbeats[system_id].append((arrival, msg))
        else:
            assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
            setpoints[system_id].append((arrival, msg))
    assert set(seqs) == {1, 2}
    for system_id in (1, 2):
        stream = setpoints[system_id]
        assert all(m.get_srcComponent() == mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER for _, m in stream)
        assert all((m.target_system, m.target_component) == (system_id, 1) for _, m in stream)
        assert all(m.coordinate_frame == 1 for _, m in stream)
        assert all(m.type_mask == TYPE_MASK_VELOCITY_YAW_RATE == 1479 for _, m in stream)
        phases = [_phase_of(m, system_id) for _, m in stream]
        assert phases == sorted(phases) and phases.count(0) >= 10 and phases.count(1) >= 10

        boot_ms = [m.time_boot_ms for _, m in stream]
        assert boot_ms == sorted(boot_ms)
        sender_rate = (len(boot_ms) - 1) * 1000.0 / (boot_ms[-1] - boot_ms[0])
        arrival_rate = (len(stream) - 1) / (stream[-1][0] - stream[0][0])
        print(f"system {system_id}: {len(stream)} setpoints, sender {sender_rate:.2f} Hz, "
              f"arrival {arrival_rate:.2f} Hz")  # fmt: skip
        assert sender_rate == pytest.approx(RATE_HZ, rel=0.10)
        # arrival times are the receiving thread's: on a shared machine it is scheduled late
        # and reads several datagrams at once, so only the sender's clock is held to 10 %
        assert arrival_rate == pytest.approx(RATE_HZ, rel=0.25)
        assert len(stream) == stats.setpoints_sent[system_id]

        beats = heartbeats[system_id]
        assert len(beats) == 2 == stats.heartbeats_sent[system_id]  # at t = 0 s and 1 s
        assert beats[1][0] - beats[0][0] == pytest.approx(1.0, abs=0.1)
        assert all(m.type == mavlink2.MAV_TYPE_QUADROTOR for _, m in beats)
        # Each identity has its own sequence numbers, even on a shared socket.
        assert np.all(np.diff(seqs[system_id]) % 256 == 1)
    assert stats.send_errors == 0

    for key, (_, path) in tlogs.items():
        logged = Counter((m.get_type(), m.get_srcSystem()) for m in _read_tlog(path))
        on_wire = Counter(
            (m.get_type(), m.get_srcSystem())
            for _, m in received
            if key is None or m.get_srcSystem() == key
        )
        assert logged == on_wire
        assert sum(logged.values()) == link_stats[key].total_sent == link_stats[key].tlog_records


def test_streamer_withholds_stale_setpoints_and_update_never_blocks(receiver, realtime):
    conn, port = receiver
    settings = StreamerSettings(rate_hz=50.0, stale_after_s=0.15)
    with MavLink(f"udpout:127.0.0.1:{port}", MavIdentity(3)) as link:
        streamer = SetpointStreamer(link, [MavIdentity(3)], settings)
        setpoint = Setpoint(velocity=(1.0, 0.0, 0.0), yaw_rate=0.0)
        t0 = time.perf_counter()
        for _ in range(1000):
            streamer.update(3, setpoint)
        assert time.perf_counter() - t0 < 0.5
        with streamer:
            received = _collect(conn, 0.4)
        stats = streamer.stats()
    sent = stats.setpoints_sent[3]
    assert 0.15 * 50 - 2 <= sent <= 0.15 * 50 + 2  # then the autopilot's failsafe would engage
    assert stats.stale_skips >= 5
    assert sum(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for _, m in received) == sent


def test_streamer_misuse(receiver):
    _, port = receiver
    ids = [MavIdentity(1), MavIdentity(2)]
    link = MavLink(f"udpout:127.0.0.1:{port}", ids[0])
    with pytest.raises(ValueError, match="rate_hz"):
        StreamerSettings(rate_hz=2.0)  # PX4 leaves offboard below 2 Hz
    with pytest.raises(ValueError, match="heartbeat_hz"):
        StreamerSettings(heartbeat_hz=0.0)
    with pytest.raises(ValueError, match="keyed by"):
        SetpointStreamer({1: link}, ids)
    with pytest.raises(ValueError, match="unique"):
        SetpointStreamer(link, [MavIdentity(1), MavIdentity(1, 5)])
    streamer = SetpointStreamer(link, ids)
    with pytest.raises(ValueError, match="system_id=7"):
        streamer.update(7, Setpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=0.0))
    with pytest.raises(TypeError, match="Setpoint"):
        streamer.update(1, [0.0, 0.0, 0.0])
    with pytest.raises(StreamerError, match="not open"):
        streamer.start()
    with link:
        streamer.start()
        with pytest.raises(StreamerError, match="already started"):
            streamer.start()
        streamer.stop()
    assert not streamer.is_running


# --- links ---------------------------------------------------------------------------------


def test_tlog_has_every_frame_sent_and_received(tmp_path):
    path = tmp_path / "vehicle.tlog"
    t_start = time.time()
    with MavLink("udpin:127.0.0.1:0", MavIdentity(1, 1), tlog_path=path) as vehicle:
        port = vehicle.local_address[1]
        with MavLink(f"udpout:127.0.0.1:{port}", MavIdentity(42)) as gcs:
            setpoint = Setpoint(velocity=(1.0, 2.0, 3.0), yaw_rate=0.5)
            for k in range(25):
                gcs.send(encode_setpoint(setpoint, target_system=1, time_boot_ms=k))
            assert len(_receive(vehicle, 25)) == 25
            for _ in range(15):
                assert vehicle.send(vehicle_heartbeat(armed=True))
            assert len(_receive(gcs, 15)) == 15
        stats = vehicle.stats()
    t_end = time.time()

    assert stats.total_received == 25 and stats.total_sent == 15
    logged = _read_tlog(path)
    assert len(logged) == 40 == stats.tlog_records
    assert Counter(m.get_srcSystem() for m in logged) == {42: 25, 1: 15}
    stamps = [m._timestamp for m in logged]
    assert stamps == sorted(stamps) and t_start - 1e-3 <= stamps[0] <= stamps[-1] <= t_end
    dump = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", str(path)],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    lines = [line for line in dump.stdout.splitlines() if ": " in line]
    assert len(lines) == 40
    assert sum("SET_POSITION_TARGET_LOCAL_NED" in line for line in lines) == 25


def _garbage(rng: np.random.Generator, n: int):
    """n datagrams: random bytes, truncated frames, bad CRCs, bit flips and some valid frames."""
    encoder = mavlink2.MAVLink(None, 9, 1)
    setpoint = Setpoint(velocity=(1.0, -2.0, 0.5), yaw_rate=0.1)
    for i in range(n):
        if i % 2:
            msg = encode_setpoint(setpoint, target_system=1, time_boot_ms=i)
        else:
            msg = offboard_heartbeat()
        frame = bytearray(msg.pack(encoder))
        encoder.seq = (encoder.seq + 1) % 256
        kind = rng.integers(5) if i % 50 else -1
        if kind == 0:
            frame = bytearray(rng.bytes(int(rng.integers(1, 281))))
        elif kind == 1:
            frame = frame[: int(rng.integers(1, len(frame)))]
        elif kind == 2:
            frame[-1 - int(rng.integers(2))] ^= 1 << int(rng.integers(8))
        elif kind >= 3:  # any bit after the magic byte: the CRC covers all of them
            frame[int(rng.integers(1, len(frame) - 2))] ^= 1 << int(rng.integers(8))
        yield kind, bytes(frame)


def test_link_survives_garbage():
    rng = np.random.default_rng(7)
    with (
        MavLink("udpin:127.0.0.1:0", MavIdentity(1, 1)) as link,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker,
    ):
        address = link.local_address
        kinds = Counter()
        valid = []
        t0 = time.perf_counter()
        batch = 0
        for kind, datagram in _garbage(rng, 10_000):
            kinds[kind] += 1
            attacker.sendto(datagram, address)
            batch += 1
            if batch == 200:  # drain so the socket buffer never drops datagrams
                end = time.monotonic() + 2.0
                while link.stats().reads < sum(kinds.values()) and time.monotonic() < end:
                    valid += link.receive(timeout=0.05)
                batch = 0
        elapsed = time.perf_counter() - t0
        stats = link.stats()
        attacker.sendto(bytes(offboard_heartbeat().pack(mavlink2.MAVLink(None, 5, 1))), address)
        after = _receive(link, 1)

    print(f"10000 datagrams in {elapsed:.2f} s: {dict(stats.bad_data)}")
    assert stats.reads == 10_000
    assert len(valid) == kinds[-1] == stats.received[9]
    assert stats.bad_data["bad_crc"] >= kinds[2]
    assert stats.bad_data["truncated"] >= kinds[1] // 2
    assert stats.total_bad >= 10_000 - kinds[-1]  # each bad datagram is counted at least once
    assert [m.get_srcSystem() for m in after] == [5]  # the link still works
    assert elapsed < 10.0


def test_send_to_absent_peer_neither_raises_nor_blocks(caplog):
    caplog.set_level(logging.WARNING, logger="bridge.transport.links")
    with MavLink(f"udpout:127.0.0.1:{_free_udp_port()}", MavIdentity(1)) as link:
        t0 = time.perf_counter()
        results = [link.send(offboard_heartbeat()) for _ in range(200)]
        elapsed = time.perf_counter() - t0
        assert link.receive(timeout=0.01) == []
        stats = link.stats()
    assert elapsed < 0.5
    assert stats.send_errors == results.count(False) >= 1  # ECONNREFUSED from ICMP
    assert stats.total_sent + stats.send_errors == 200
    assert len([r for r in caplog.records if "send on" in r.getMessage()]) == 1


def test_udpin_without_peer_does_not_send():
    with MavLink("udpin:127.0.0.1:0", MavIdentity(1)) as link:
        assert link.send(offboard_heartbeat()) is False
        assert link.stats().unsent_no_peer == 1 and link.stats().send_errors == 0


def test_tcp_link_round_trip_and_peer_close():
    with socket.create_server(("127.0.0.1", 0)) as server:
        port = server.getsockname()[1]
        with MavLink(f"tcp:127.0.0.1:{port}", MavIdentity(4)) as link:
            peer, _ = server.accept()
            with peer:
                assert link.send(offboard_heartbeat())
                parser = mavlink2.MAVLink(None)
                peer.settimeout(2.0)
                msg = parser.parse_char(peer.recv(1024))
                assert (msg.get_type(), msg.get_srcSystem()) == ("HEARTBEAT", 4)
                peer.sendall(vehicle_heartbeat(armed=False).pack(mavlink2.MAVLink(None, 1, 1)))
                assert [m.get_srcSystem() for m in _receive(link, 1)] == [1]
            assert link.receive(timeout=0.05) == []  # peer closed: no raise, no busy loop
            for _ in range(5):
                link.send(offboard_heartbeat())  # EPIPE/ECONNRESET are counted, not raised


def test_tcp_refused_fails_fast():
    t0 = time.perf_counter()
    with pytest.raises(LinkError, match="cannot open"):
        MavLink(f"tcp:127.0.0.1:{_free_udp_port()}", MavIdentity(1)).open()
    assert time.perf_counter() - t0 < 1.0


def test_link_misuse(tmp_path):
    link = MavLink("udpin:127.0.0.1:0", MavIdentity(1))
    with pytest.raises(LinkError, match="not open"):
        link.send(offboard_heartbeat())
    with pytest.raises(LinkError, match="not open"):
        link.receive()
    with link:
        with pytest.raises(LinkError, match="already open"):
            link.open()
        bad = mavlink2.MAVLink_heartbeat_message(300, 8, 0, 0, 4, 3)  # type is a uint8
        with pytest.raises(MessageEncodeError, match="HEARTBEAT"):
            link.send(bad)
    link.close()  # idempotent
    log = tmp_path / "x.tlog"
    log.write_bytes(b"")
    for url in (str(log), "udpout:no-port-given"):
        with pytest.raises(LinkError):
            MavLink(url, MavIdentity(1)).open()


def _signed_pair(key_a, key_b, **kwargs):
    """A listening link (key_a) and a link dialling it (key_b; None: unsigned)."""
    server = MavLink("udpin:127.0.0.1:0", MavIdentity(1, 1), signing=LinkSigning(key_a, **kwargs))
    server.open()
    port = server.local_address[1]
    signing = None if key_b is None else LinkSigning(key_b, link_id=1)
    client = MavLink(f"udpout:127.0.0.1:{port}", MavIdentity(2), signing=signing).open()
    return server, client


def _exchange(server, client, count=5):
    for _ in range(count):
        client.send(offboard_heartbeat())
    time.sleep(0.05)
    return server.receive(timeout=0.2)


def test_signing_drops_and_counts_unsigned_and_badly_signed_frames():
    key, other = bytes(range(32)), bytes(32 - i for i in range(32))
    server, client = _signed_pair(key, key)
    with contextlib.closing(server), contextlib.closing(client):
        received = _exchange(server, client)
        assert [m.get_type() for m in received] == ["HEARTBEAT"] * 5
        assert all(m.get_signed() for m in received)
        server.send(vehicle_heartbeat(armed=False))  # signed back, accepted by the client
        answers = client.receive(timeout=0.5)
        assert [m.get_type() for m in answers] == ["HEARTBEAT"] and answers[0].get_signed()
        assert server.stats().bad_data == {}
    for sender_key, kind in ((None, "unsigned"), (other, "bad_signature")):
        server, client = _signed_pair(key, sender_key)
        with contextlib.closing(server), contextlib.closing(client):
            assert _exchange(server, client) == []
            assert server.stats().bad_data == {kind: 5}
    server, client = _signed_pair(key, None, allow_unsigned=True)
    with contextlib.closing(server), contextlib.closing(client):
        assert len(_exchange(server, client)) == 5


def test_signing_key_files(tmp_path):
    key = bytes(range(32))
    (tmp_path / "hex").write_text(key.hex() + "\n")
    (tmp_path / "raw").write_bytes(key)
    (tmp_path / "short").write_text("abc")
    assert LinkSigning.from_key_file(tmp_path / "hex").secret_key == key
    assert LinkSigning.from_key_file(tmp_path / "raw").secret_key == key
    with pytest.raises(ValueError, match=r"'.*short' must hold 64 hex digits or 32 raw bytes"):
        LinkSigning.from_key_file(tmp_path / "short")
    with pytest.raises(ValueError, match="No such file"):
        LinkSigning.from_key_file(tmp_path / "absent")
    with pytest.raises(ValueError, match="secret_key must be 32 bytes, got 3"):
        LinkSigning(b"abc")
