"""Streaming a run's setpoints: decoded by an independent pymavlink receiver on 127.0.0.1."""

import math
import socket
import threading
import time
from collections import Counter

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    TYPE_MASK_POSITION_VELOCITY_YAW_RATE,
    TYPE_MASK_VELOCITY_YAW_RATE,
    GeoPoint,
    SetpointMode,
    TakeoverSettings,
)
from bridge.frames import enu_to_ned, flu_to_frd
from controllers import kinematics
from mjdmpc import runner, scenario
from mjdmpc.mavlink.stream import (
    MavlinkStreamObserver,
    RealtimePacer,
    StreamSettings,
    split_urls,
)
from tests.test_bridge_handshake import FakeVehicle, east_north

RATE_HZ = 20.0


class Receiver:
    """A UDP socket on 127.0.0.1 parsed by pymavlink's own MAVLink 2 parser, in a thread."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.url = f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"
        self.messages = []  # (arrival time, message)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        parser = mavlink2.MAVLink(None)
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            for msg in parser.parse_buffer(data) or []:
                self.messages.append((time.monotonic(), msg))

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        time.sleep(0.1)  # the last frames in flight
        self._stop.set()
        self._thread.join()
        self.sock.close()

    def of(self, kind, system_id):
        return [
            (t, m)
            for t, m in self.messages
            if m.get_type() == kind and m.get_srcSystem() == system_id
        ]


def _run(observers=(), t_max=2.0):
    request = runner.RunRequest(scenario.load("paper-2"), plant="kinematic", t_max=t_max)
    t0 = time.perf_counter()
    run = runner.execute(request, progress=False, observers=observers)
    return run, time.perf_counter() - t0


def _expected(arrays, k, i, mode):
    """The wire values (float32) of UAV i's setpoint at step k, converted here independently."""
    u, euler = arrays["inputs"][k, i], arrays["states"][k, i, 3:6]
    phi, theta, psi = euler
    yaw_rate_ned = -(math.sin(phi) * u[kinematics.Q] + math.cos(phi) * u[kinematics.R]) / math.cos(
        theta
    )
    if mode is SetpointMode.VELOCITY_BODY_FRD:
        velocity = flu_to_frd(u[:3])
    else:
        velocity = enu_to_ned(kinematics.rotation_matrix(phi, theta, psi) @ u[:3])
    position = enu_to_ned(arrays["predictions"][k, i, 0])
    return np.float32([*velocity, yaw_rate_ned]), np.float32(position)


def _match(arrays, i, msg, mode):
    """The step whose command the message carries (the last one if several agree)."""
    wire = np.float32([msg.vx, msg.vy, msg.vz, msg.yaw_rate])
    hits = []
    for k in range(len(arrays["inputs"])):
        fields, position = _expected(arrays, k, i, mode)
        if np.array_equal(wire, fields) and (
            not mode.uses_position or np.array_equal(np.float32([msg.x, msg.y, msg.z]), position)
        ):
            hits.append(k)
    assert hits, f"UAV {i}: setpoint matches no step's command: {msg}"
    return hits[-1]


def test_realtime_run_streams_every_command_at_rate(tmp_path, realtime):
    tlog = tmp_path / "run.tlog"
    settings = StreamSettings(rate_hz=RATE_HZ, realtime=True, tlog_path=tlog)
    with Receiver() as rx:
        with MavlinkStreamObserver(rx.url, 2, settings) as observer:
            run, wall = _run([observer])
        stats = observer.stats()
    arrays = run.recorder.arrays()
    steps = len(arrays["inputs"])
    # paced: the 10th step's command goes out 9 intervals of T_c after the first, so the run
    # takes at least 1.8 s of wall time (the set-up adds to it)
    assert steps == 10 and wall >= 9 * 0.2
    sent = rx.of("SET_POSITION_TARGET_LOCAL_NED", 1)
    assert sent[-1][0] - sent[0][0] == pytest.approx(2.0, abs=0.15)
    for i, system_id in enumerate((1, 2)):
        stream = rx.of("SET_POSITION_TARGET_LOCAL_NED", system_id)
        assert len(stream) == stats.setpoints_sent[system_id]
        for _, msg in stream:
            assert (msg.target_system, msg.target_component) == (system_id, 1)
            assert msg.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
            assert msg.type_mask == TYPE_MASK_VELOCITY_YAW_RATE == 1479
            assert all(math.isnan(v) for v in (msg.x, msg.y, msg.z, msg.afx, msg.yaw))
        matched = [_match(arrays, i, msg, SetpointMode.VELOCITY_LOCAL_NED) for _, msg in stream]
        assert matched == sorted(matched)
        assert set(range(steps)) <= set(matched)  # every command reached the wire, in order
        arrival = [t for t, _ in stream]
        rate = (len(arrival) - 1) / (arrival[-1] - arrival[0])
        assert rate == pytest.approx(RATE_HZ, rel=0.1)
        beats = rx.of("HEARTBEAT", system_id)
        assert len(beats) in (2, 3)
        assert np.diff([t for t, _ in beats]) == pytest.approx(1.0, abs=0.1)
        assert all(m.autopilot == mavlink2.MAV_AUTOPILOT_INVALID for _, m in beats)

    log = mavutil.mavlink_connection(str(tlog))
    logged = []
    while (msg := log.recv_match()) is not None:
        logged.append((msg.get_type(), msg.get_srcSystem(), msg.get_seq()))
    log.close()
    on_wire = [(m.get_type(), m.get_srcSystem(), m.get_seq()) for _, m in rx.messages]
    assert Counter(logged) == Counter(on_wire) and len(logged) > 80


@pytest.mark.parametrize(
    "mode", [SetpointMode.POSITION_VELOCITY_LOCAL_NED, SetpointMode.VELOCITY_BODY_FRD]
)
def test_link_per_uav_and_other_modes(tmp_path, mode, realtime):
    tlog = tmp_path / "run.tlog"
    settings = StreamSettings(rate_hz=100.0, mode=mode, realtime=True, speed=4.0, tlog_path=tlog)
    with Receiver() as rx1, Receiver() as rx2:
        with MavlinkStreamObserver([rx1.url, rx2.url], 2, settings) as observer:
            run, _ = _run([observer])
    arrays = run.recorder.arrays()
    for i, (rx, other) in enumerate(((rx1, 2), (rx2, 1))):
        system_id = i + 1
        stream = rx.of("SET_POSITION_TARGET_LOCAL_NED", system_id)
        assert len(stream) > 20 and not rx.of("SET_POSITION_TARGET_LOCAL_NED", other)
        expected_mask = TYPE_MASK_POSITION_VELOCITY_YAW_RATE if mode.uses_position else 1479
        assert all(m.type_mask == expected_mask for _, m in stream)
        assert all(m.coordinate_frame == mode.frame for _, m in stream)
        matched = [_match(arrays, i, msg, mode) for _, msg in stream]
        assert matched == sorted(matched) and len(set(matched)) >= 8
        assert (tmp_path / f"run-sys{system_id}.tlog").stat().st_size > 0


def test_an_absent_consumer_does_not_slow_the_run(realtime):
    # The port stays held (a socket closed at once could be bound again by a test running
    # beside this one) by a socket that takes datagrams only from another peer: the kernel
    # answers the stream's with port unreachable, as for a port nobody has.
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as hold,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer,
    ):
        peer.bind(("127.0.0.1", 0))
        hold.bind(("127.0.0.1", 0))
        hold.connect(peer.getsockname())
        nobody = f"udpout:127.0.0.1:{hold.getsockname()[1]}"
        _, bare = _run(t_max=10.0)
        with MavlinkStreamObserver(nobody, 2) as observer:
            run, streamed = _run([observer], t_max=10.0)
            time.sleep(0.2)
            stats = observer.stats()
    print(f"as fast as possible: {bare:.2f} s bare, {streamed:.2f} s streamed to nobody")
    assert run.error is None and len(run.recorder.steps) > 40
    assert streamed < 1.5 * bare + 0.2
    assert stats.send_errors > 0  # ECONNREFUSED, counted by the link


def test_pacer_holds_each_step_until_its_wall_clock_time():
    now = [100.0]
    sleeps = []

    def sleep(seconds):
        sleeps.append(seconds)
        now[0] += seconds

    pacer = RealtimePacer(2.0, clock=lambda: now[0], sleep=sleep)
    pacer.wait(0.0)
    now[0] += 0.05  # 50 ms of work
    pacer.wait(0.2)  # due at 100.1
    now[0] += 0.3  # a slow step
    pacer.wait(0.4)  # due at 100.2, now 100.4
    assert sleeps == pytest.approx([0.05])
    assert pacer.late_max_s == pytest.approx(0.2)


def test_urls_and_counts_are_checked():
    assert split_urls("udpout:127.0.0.1:1,/dev/ttyACM0,921600") == (
        "udpout:127.0.0.1:1",
        "/dev/ttyACM0,921600",
    )
    with pytest.raises(ValueError, match="empty"):
        split_urls("udpout:127.0.0.1:1,")
    with pytest.raises(ValueError, match=r"one per UAV \(2\), got 3"):
        MavlinkStreamObserver(["udpout:127.0.0.1:1"] * 3, 2)
    with pytest.raises(ValueError, match="speed"):
        StreamSettings(speed=0.0)


def test_position_setpoints_go_out_in_each_vehicles_own_frame(realtime):
    """Two vehicles whose local frames sit at different world points (their GPS origins 30 m
    apart): each one's position setpoints are the run's predictions less its own origin."""
    home = GeoPoint(47.397742, 8.545594, 488.0)
    generic = mavlink2.MAV_AUTOPILOT_GENERIC  # not an autopilot: streamed to, never commanded
    a = FakeVehicle(1, generic, local_enu=(0.5, -0.5, 0.0), origin=home, armed=True)
    b = FakeVehicle(2, generic, local_enu=(-10.0, 0.0, 0.0), origin=east_north(home, 30.0, 0.0))
    mode = SetpointMode.POSITION_VELOCITY_LOCAL_NED
    settings = StreamSettings(rate_hz=50.0, mode=mode, realtime=True, speed=4.0)
    with a, b:
        with MavlinkStreamObserver([a.url, b.url], 2, settings) as observer:
            run, _ = _run([observer])
            tracks = observer.vehicle_tracks()
        summary = observer.summary()
    arrays = run.recorder.arrays()
    # paper-2 starts at (0, 0, 0) and (20, 0, 0): vehicle 0 is placed there, its origin at
    # -local; vehicle 1's origin 30 m east of vehicle 0's, whatever its own start says.
    origins = np.array([[-0.5, 0.5, 0.0], [29.5, 0.5, 0.0]])
    np.testing.assert_allclose(summary["origins_m"], origins, atol=0.03)
    assert summary["origin_source"] == "home" and summary["handshakes"] == []
    for i, vehicle in enumerate((a, b)):
        assert vehicle.commands == [] and len(vehicle.setpoints) > 20
        predicted = enu_to_ned(arrays["predictions"][:, i, 0] - origins[i])
        for msg in vehicle.setpoints:
            wire = np.array([msg.x, msg.y, msg.z])
            assert np.min(np.linalg.norm(predicted - wire, axis=1)) < 0.03
        np.testing.assert_allclose(tracks[i][1][-1], vehicle.local_enu + origins[i], atol=0.03)


def test_each_link_streams_to_the_system_id_its_vehicle_says():
    """Two PX4s on links of their own, system ids 7 and 3 (neither is its link's place): each
    link carries setpoints and commands for its own vehicle only, as the MAVLink plant does."""
    fast = TakeoverSettings(stream_first_s=0.1, command_timeout_s=1.0, retry_s=0.2)
    settings = StreamSettings(rate_hz=50.0, realtime=True, speed=4.0, takeover=fast)
    with FakeVehicle(7) as a, FakeVehicle(3) as b:
        with MavlinkStreamObserver([a.url, b.url], 2, settings) as observer:
            assert observer.system_ids == (7, 3)
            _run([observer])
        summary = observer.summary()
    assert [h["system_id"] for h in summary["handshakes"]] == [7, 3]
    assert summary["end"]["accepted"] == {"7": True, "3": True}
    for vehicle in (a, b):
        assert len(vehicle.setpoints) > 20
        assert {m.target_system for m in vehicle.setpoints} == {vehicle.system_id}
        assert {m.get_srcSystem() for m in vehicle.setpoints} == {vehicle.system_id}
        assert mavlink2.MAV_CMD_COMPONENT_ARM_DISARM in [c[0] for c in vehicle.commands]


def test_one_system_id_on_two_links_is_refused():
    with FakeVehicle(4) as a, FakeVehicle(4) as b:
        observer = MavlinkStreamObserver([a.url, b.url], 2)
        with pytest.raises(ValueError, match=r"system id 4 answers on 'udpout:127.0.0.1:\d+'"):
            observer.open()
        observer.close()
