"""Setpoint coding: command -> NED setpoint -> wire -> decoded ENU command, and rejections."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge import (
    TYPE_MASK_POSITION_VELOCITY_YAW_RATE,
    TYPE_MASK_VELOCITY_YAW_RATE,
    InvalidSetpointError,
    Setpoint,
    SetpointLimits,
    SetpointMode,
    UnsupportedSetpointError,
    decode_setpoint,
    encode_setpoint,
    setpoint_from_command,
)


def _lead_rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """The testbed's body->world rotation, written out as in the lead's convention."""
    c, s = np.cos, np.sin
    return np.array(
        [
            [c(theta) * c(psi), s(phi) * s(theta) * c(psi) - c(phi) * s(psi),
             c(phi) * s(theta) * c(psi) + s(phi) * s(psi)],
            [c(theta) * s(psi), s(phi) * s(theta) * s(psi) + c(phi) * c(psi),
             c(phi) * s(theta) * s(psi) - s(phi) * c(psi)],
            [-s(theta), s(phi) * c(theta), c(phi) * c(theta)],
        ]
    )  # fmt: skip


def _expected_ned(u: np.ndarray, att: np.ndarray) -> tuple[np.ndarray, float]:
    e, n, up = _lead_rotation(*att) @ u[:3]
    phi, theta = att[0], att[1]
    psi_dot_enu = (np.sin(phi) * u[4] + np.cos(phi) * u[5]) / np.cos(theta)
    return np.array([n, e, -up]), -psi_dot_enu


def _over_the_wire(msg: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
    """Pack with one pymavlink instance and parse with another."""
    frame = msg.pack(mavlink2.MAVLink(None, 7, 191))
    parser = mavlink2.MAVLink(None)
    received = parser.parse_char(frame)
    assert received is not None and received.get_type() == msg.get_type()
    return received


def _random_commands(seed: int, n: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        u = rng.normal(scale=2.0, size=6)
        att = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-3, 3)])
        yield u, att


def test_type_masks_documented_values():
    names = ["X", "Y", "Z", "VX", "VY", "VZ", "AX", "AY", "AZ", "FORCE", "YAW", "YAW_RATE"]
    bits = {name: 1 << i for i, name in enumerate(names)}  # MAVLink bit order, bit 0 first
    velocity = bits["X"] | bits["Y"] | bits["Z"] | bits["AX"] | bits["AY"] | bits["AZ"]
    assert TYPE_MASK_VELOCITY_YAW_RATE == velocity | bits["YAW"] == 0x05C7 == 1479
    position = bits["AX"] | bits["AY"] | bits["AZ"] | bits["YAW"]
    assert TYPE_MASK_POSITION_VELOCITY_YAW_RATE == position == 0x05C0 == 1472
    assert SetpointMode.VELOCITY_LOCAL_NED.frame == mavlink2.MAV_FRAME_LOCAL_NED == 1
    # SET_POSITION_TARGET_LOCAL_NED's body frame is MAV_FRAME_BODY_NED (8); 12 is not defined.
    assert SetpointMode.VELOCITY_BODY_FRD.frame == mavlink2.MAV_FRAME_BODY_NED == 8


@pytest.mark.parametrize(
    ("psi", "u", "velocity_ned", "yaw_rate_ned"),
    [
        (0.0, [1, 0, 0, 0, 0, 0], [0, 1, 0], 0.0),  # facing east, forward = east
        (np.pi / 2, [1, 0, 0, 0, 0, 0], [1, 0, 0], 0.0),  # facing north, forward = north
        (0.0, [0, 1, 0, 0, 0, 0], [1, 0, 0], 0.0),  # facing east, left = north
        (0.3, [0, 0, 1, 0, 0, 0], [0, 0, -1], 0.0),  # up = -down
        (0.0, [0, 0, 0, 0.4, 0.2, 0.5], [0, 0, 0], -0.5),  # level: psi_dot = R, sign flips
    ],
)
def test_known_commands(psi, u, velocity_ned, yaw_rate_ned):
    sp = setpoint_from_command(u, [0.0, 0.0, psi])
    np.testing.assert_allclose(sp.velocity, velocity_ned, atol=1e-12)
    assert sp.yaw_rate == pytest.approx(yaw_rate_ned)
    assert sp.mode is SetpointMode.VELOCITY_LOCAL_NED and sp.position is None


def test_random_commands_match_lead_rotation():
    for u, att in _random_commands(0, 50):
        sp = setpoint_from_command(u, att)
        velocity, yaw_rate = _expected_ned(u, att)
        np.testing.assert_allclose(sp.velocity, velocity, atol=1e-12)
        assert sp.yaw_rate == pytest.approx(yaw_rate, abs=1e-12)


def test_body_frd_and_position_modes():
    u, att = np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.25]), np.array([0.1, 0.2, 0.3])
    body = setpoint_from_command(u, att, mode=SetpointMode.VELOCITY_BODY_FRD)
    assert body.velocity == (1.0, -2.0, -3.0)
    pos = setpoint_from_command(
        u, att, mode=SetpointMode.POSITION_VELOCITY_LOCAL_NED, position=[1.0, 2.0, 3.0]
    )
    assert pos.position == (2.0, 1.0, -3.0)
    np.testing.assert_allclose(pos.velocity, _expected_ned(u, att)[0], atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"u": np.zeros(5)}, "u must have shape"),
        ({"u": [np.nan, 0, 0, 0, 0, 0]}, "u must be finite"),
        ({"attitude": [0.0, np.pi / 2, 0.0]}, "gimbal lock"),
        ({"mode": SetpointMode.POSITION_VELOCITY_LOCAL_NED}, "position is required"),
        ({"position": [1.0, 2.0, 3.0]}, "position must be None"),
    ],
)
def test_command_rejections(kwargs, match):
    args = {"u": np.zeros(6), "attitude": np.zeros(3)} | kwargs
    with pytest.raises(ValueError, match=match):
        setpoint_from_command(args.pop("u"), args.pop("attitude"), **args)


def test_setpoint_checks_fields():
    with pytest.raises(ValueError, match=r"velocity\[1\]"):
        Setpoint(velocity=(0.0, math.inf, 0.0), yaw_rate=0.0)
    with pytest.raises(ValueError, match="yaw_rate"):
        Setpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=1e39)  # beyond float32
    with pytest.raises(ValueError, match="velocity must have shape"):
        Setpoint(velocity=(0.0, 0.0), yaw_rate=0.0)


@pytest.mark.parametrize("mode", list(SetpointMode))
def test_encode_fields_on_the_wire(mode):
    u, att = np.array([0.7, -1.2, 0.4, 0.1, -0.2, 0.3]), np.array([0.2, -0.1, 2.0])
    position = [3.0, -4.0, 5.0] if mode.uses_position else None
    sp = setpoint_from_command(u, att, mode=mode, position=position)
    msg = _over_the_wire(encode_setpoint(sp, target_system=3, target_component=1, time_boot_ms=42))
    assert (msg.target_system, msg.target_component, msg.time_boot_ms) == (3, 1, 42)
    assert (msg.coordinate_frame, msg.type_mask) == (mode.frame, mode.type_mask)
    np.testing.assert_array_equal([msg.vx, msg.vy, msg.vz], np.float32(sp.velocity))
    assert msg.yaw_rate == np.float32(sp.yaw_rate)
    assert all(math.isnan(v) for v in (msg.afx, msg.afy, msg.afz, msg.yaw))
    if mode.uses_position:
        np.testing.assert_array_equal([msg.x, msg.y, msg.z], np.float32([-4.0, 3.0, -5.0]))
    else:
        assert all(math.isnan(v) for v in (msg.x, msg.y, msg.z))


def test_encode_rejects_out_of_range_ids():
    sp = Setpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=0.0)
    with pytest.raises(ValueError, match="target_system"):
        encode_setpoint(sp, target_system=256, time_boot_ms=0)
    with pytest.raises(ValueError, match="time_boot_ms"):
        encode_setpoint(sp, target_system=1, time_boot_ms=-1)


@pytest.mark.parametrize("mode", list(SetpointMode))
def test_decode_round_trip_to_enu(mode):
    for u, att in _random_commands(1, 20):
        position = [1.0, 2.0, 3.0] if mode.uses_position else None
        sp = setpoint_from_command(u, att, mode=mode, position=position)
        wire = _over_the_wire(encode_setpoint(sp, target_system=2, time_boot_ms=7))
        cmd = decode_setpoint(wire, attitude=att)
        np.testing.assert_allclose(cmd.velocity_enu, _lead_rotation(*att) @ u[:3], atol=2e-6)
        psi_dot = (np.sin(att[0]) * u[4] + np.cos(att[0]) * u[5]) / np.cos(att[1])
        assert cmd.yaw_rate_enu == pytest.approx(psi_dot, abs=2e-6)
        assert cmd.mode is mode and not cmd.clamped
        assert (cmd.source_system, cmd.target_system, cmd.time_boot_ms) == (7, 2, 7)
        if mode.uses_position:
            np.testing.assert_allclose(cmd.position_enu, position, atol=1e-6)
        else:
            assert cmd.position_enu is None


def _message(**fields) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    values = dict(
        time_boot_ms=0, target_system=1, target_component=1,
        coordinate_frame=mavlink2.MAV_FRAME_LOCAL_NED, type_mask=TYPE_MASK_VELOCITY_YAW_RATE,
        x=math.nan, y=math.nan, z=math.nan, vx=1.0, vy=2.0, vz=-0.5,
        afx=math.nan, afy=math.nan, afz=math.nan, yaw=math.nan, yaw_rate=0.1,
    )  # fmt: skip
    values.update(fields)
    return _over_the_wire(mavlink2.MAVLink_set_position_target_local_ned_message(**values))


@pytest.mark.parametrize(
    ("fields", "error", "match"),
    [
        ({"vx": math.nan}, InvalidSetpointError, "vx=nan"),
        ({"vz": math.inf}, InvalidSetpointError, "vz=inf"),
        ({"yaw_rate": -math.inf}, InvalidSetpointError, "yaw_rate=-inf"),
        (
            {"type_mask": TYPE_MASK_POSITION_VELOCITY_YAW_RATE, "x": 0.0, "y": math.nan, "z": 0.0},
            InvalidSetpointError,
            "y=nan",
        ),
        ({"type_mask": 0}, UnsupportedSetpointError, r"type_mask=0x0000"),
        ({"type_mask": 0x0DC7}, UnsupportedSetpointError, r"type_mask=0x0DC7 \(3527\)"),
        (
            {"coordinate_frame": 8, "type_mask": TYPE_MASK_POSITION_VELOCITY_YAW_RATE},
            UnsupportedSetpointError,
            "type_mask=0x05C0",
        ),
        (
            {"coordinate_frame": 0},
            UnsupportedSetpointError,
            r"coordinate_frame=0 \(MAV_FRAME_GLOBAL",
        ),
        ({"coordinate_frame": 12}, UnsupportedSetpointError, r"12 \(MAV_FRAME_BODY_FRD\)"),
        ({"coordinate_frame": 99}, UnsupportedSetpointError, r"coordinate_frame=99 \(unknown\)"),
    ],
)
def test_decode_rejections(fields, error, match):
    with pytest.raises(error, match=match):
        decode_setpoint(_message(**fields))


def test_decode_rejects_other_messages_and_missing_attitude():
    heartbeat = mavlink2.MAVLink_heartbeat_message(2, 8, 0, 0, 4, 3)
    with pytest.raises(UnsupportedSetpointError, match="type=HEARTBEAT"):
        decode_setpoint(heartbeat)
    with pytest.raises(ValueError, match="attitude is required"):
        decode_setpoint(_message(coordinate_frame=mavlink2.MAV_FRAME_BODY_NED))


def test_decode_ignores_nan_in_ignored_fields():
    cmd = decode_setpoint(_message(x=math.nan, afx=math.inf, yaw=math.nan))
    np.testing.assert_allclose(cmd.velocity_enu, [2.0, 1.0, 0.5])
    assert cmd.yaw_rate_enu == pytest.approx(-0.1)


def test_decode_clamps_and_flags():
    limits = SetpointLimits(v_xy_max=5.0, v_z_max=1.0, yaw_rate_max=0.5)
    cmd = decode_setpoint(_message(vx=12.0, vy=-16.0, vz=3.0, yaw_rate=-2.0), limits=limits)
    assert cmd.clamped
    np.testing.assert_allclose(cmd.velocity_enu, [-4.0, 3.0, -1.0], atol=1e-6)  # 20 m/s -> 5
    assert cmd.yaw_rate_enu == pytest.approx(0.5)
    within = decode_setpoint(_message(), limits=limits)
    assert not within.clamped
    np.testing.assert_allclose(within.velocity_enu, [2.0, 1.0, 0.5])


@pytest.mark.parametrize("field", ["v_xy_max", "v_z_max", "yaw_rate_max"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_limits_checked(field, value):
    values = {"v_xy_max": 1.0, "v_z_max": 1.0, "yaw_rate_max": 1.0} | {field: value}
    with pytest.raises(ValueError, match=field):
        SetpointLimits(**values)
