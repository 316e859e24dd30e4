"""The gate that holds a streamed run for the vehicles following it (mjdmpc.mavlink.follow)."""

import argparse

import numpy as np
import pytest

from mjdmpc.mavlink import stream
from mjdmpc.mavlink.follow import VehicleGate, VehicleLagError


class Clock:
    """A simulated monotonic clock; sleeping advances it."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now

    def sleep(self, dt):
        self.now += dt


class Approaching:
    """Vehicle 0 closes on (0, 0, 0) along x at 1 m/s from x = -1 m; vehicle 1 sits at
    (10, 0.8, 0): 0.8 m to the side of its target (10, 0, 0), not behind it."""

    def __init__(self, clock):
        self.clock = clock

    def __call__(self):
        x = min(-1.0 + self.clock(), 0.0)
        return np.array([[x, 0.0, 0.0], [10.0, 0.8, 0.0]])


TARGETS = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
HEADING = np.array([[0.5, 0.0, 0.0], [0.0, 0.0, 0.0]])  # UAV 1 kept still by the run


def _gate(positions, clock, tolerance=0.25, timeout=5.0):
    return VehicleGate(positions, tolerance, timeout_s=timeout, clock=clock, sleep=clock.sleep)


def test_a_step_waits_until_the_vehicle_is_within_the_tolerance_behind_it():
    clock = Clock()
    held = []
    gate = _gate(Approaching(clock), clock)
    waited = gate.wait(1.0, TARGETS, HEADING, [0, 1], on_hold=lambda: held.append(clock()))
    # 1 m behind at 1 m/s, 0.25 m allowed: 0.75 s (to the 10 ms poll)
    assert waited == pytest.approx(0.75, abs=0.011)
    assert held == [0.0]  # called once, before waiting
    assert gate.stats.held_steps == 1 and gate.stats.gap_max_m <= 0.25
    # caught up: the next step goes at once, and the side offset of UAV 1 never held it
    assert gate.wait(1.2, TARGETS, HEADING, [0, 1]) == 0.0
    assert gate.stats.as_dict()["steps"] == 2 and gate.stats.held_steps == 1


def test_lag_is_measured_along_the_runs_direction_not_as_a_distance():
    clock = Clock()
    ahead = lambda: np.array([[1.5, 0.4, 0.0], [10.0, 0.0, 0.0]])  # noqa: E731
    gate = _gate(ahead, clock)
    assert gate.wait(0.0, TARGETS, HEADING, [0, 1]) == 0.0  # 1.5 m ahead, 0.4 m aside


def test_a_vehicle_not_followed_or_not_reporting():
    clock = Clock()
    silent = lambda: np.array([[np.nan] * 3, [10.0, 0.0, 0.0]])  # noqa: E731
    gate = _gate(silent, clock, timeout=0.5)
    assert gate.wait(0.0, TARGETS, HEADING, [1]) == 0.0  # UAV 0 is not followed
    assert gate.wait(0.0, TARGETS, HEADING, []) == 0.0
    with pytest.raises(VehicleLagError, match=r"uav0 at \[nan, nan, nan\] is inf m behind"):
        gate.wait(0.0, TARGETS, HEADING, [0])


def test_a_vehicle_that_does_not_come_ends_the_run_with_a_clear_error():
    clock = Clock()
    stuck = lambda: np.array([[-3.0, 0.0, 0.0], [10.0, 0.0, 0.0]])  # noqa: E731
    gate = _gate(stuck, clock, timeout=2.0)
    with pytest.raises(VehicleLagError) as e:
        gate.wait(4.2, TARGETS, HEADING, [0, 1])
    message = str(e.value)
    for part in ("uav0", "3.00 m behind", "t = 4.20 s", "0.25 m", "--max-lag"):
        assert part in message
    assert clock() == pytest.approx(2.0, abs=0.02)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_the_tolerance_and_timeout_are_checked(bad):
    with pytest.raises(ValueError, match="tolerance_m"):
        VehicleGate(lambda: TARGETS, bad)
    with pytest.raises(ValueError, match="timeout_s"):
        VehicleGate(lambda: TARGETS, 1.0, timeout_s=bad)


def _args(*argv):
    parser = argparse.ArgumentParser()
    stream.add_arguments(parser)
    return parser.parse_args(argv)


def test_max_lag_from_the_command_line():
    url = ["--mavlink", "udpout:127.0.0.1:14599"]
    pv = ["--mavlink-mode", "position-velocity-ned", "--realtime"]
    s = stream.observer_from_args(_args(*url, *pv), 2).settings
    assert s.follow_m == stream.FOLLOW_M
    s = stream.observer_from_args(_args(*url, *pv, "--max-lag", "0.7"), 2).settings
    assert s.follow_m == 0.7
    off = stream.observer_from_args(_args(*url, *pv, "--max-lag", "off"), 2).settings
    assert off.follow_m is None
    velocities = stream.observer_from_args(_args(*url, "--realtime"), 2).settings
    assert velocities.follow_m is None
    for argv, match in [
        ((*url, *pv, "--max-lag", "-1"), r"a distance in m > 0 or 'off', got '-1'"),
        ((*url, *pv, "--max-lag", "far"), "got 'far'"),
        ((*url, "--realtime", "--max-lag", "1"), "needs --mavlink-mode position-velocity-ned"),
        ((*url, "--mavlink-mode", "position-velocity-ned", "--max-lag", "1"), "and --realtime"),
        (("--max-lag", "1"), "give --mavlink URL too"),
    ]:
        with pytest.raises(ValueError, match=match):
            stream.observer_from_args(_args(*argv), 2)


def test_settings_refuse_follow_where_it_cannot_work():
    with pytest.raises(ValueError, match="follow_m needs a mode that sends positions"):
        stream.StreamSettings(follow_m=1.0)
    pv = stream.SetpointMode.POSITION_VELOCITY_LOCAL_NED
    with pytest.raises(ValueError, match="follow_m must be a finite number > 0"):
        stream.StreamSettings(mode=pv, follow_m=0.0)
