"""The messages a PX4 vehicle publishes, built from one simulated vehicle's state.

Frames and units at this edge: positions and velocities NED (m, m/s; GLOBAL_POSITION_INT in
degE7, mm and cm/s), attitude NED/FRD (rad; quaternion ``[w, x, y, z]`` body FRD to NED), body
rates FRD (rad/s). Every builder takes values already in NED/FRD except :func:`global_position`
and :func:`home_position`, which take world ENU and map it through the geodetic origin.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge.codec.modes import Px4MainMode, Px4Mode
from bridge.frames import enu_to_ned
from mjdmpc.mavlink.commander import LandedState
from mjdmpc.mavlink.geodetic import GeodeticOrigin

__all__ = [
    "AUTOPILOT_CAPABILITIES",
    "FLIGHT_SW_VERSION",
    "SENSORS",
    "autopilot_version",
    "command_ack",
    "extended_sys_state",
    "global_position",
    "gps_global_origin",
    "heartbeat",
    "home_position",
    "quaternion_from_euler",
    "sys_status",
]

AUTOPILOT_CAPABILITIES: Final = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
"""What AUTOPILOT_VERSION claims: float and bytewise-encoded params, COMMAND_INT, local
position targets, MAVLink 2 (no missions, no FTP, no attitude targets)."""

FLIGHT_SW_VERSION: Final = (
    (1 << 24) | (15 << 16) | (0 << 8) | mavlink2.FIRMWARE_VERSION_TYPE_OFFICIAL
)
"""AUTOPILOT_VERSION.flight_sw_version: the PX4 release whose conventions it follows, 1.15.0."""

SENSORS: Final = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink2.MAV_SYS_STATUS_AHRS
    | mavlink2.MAV_SYS_STATUS_PREARM_CHECK
)
"""SYS_STATUS sensor bits: all present, enabled and healthy (a simulation has no faults)."""

_BATTERY_MV: Final = 16200
_MANUAL_INPUT: Final = (Px4MainMode.MANUAL, Px4MainMode.ALTCTL, Px4MainMode.POSCTL)


def heartbeat(
    mode: Px4Mode, armed: bool, stabilized: bool = True
) -> mavlink2.MAVLink_heartbeat_message:
    """HEARTBEAT of a PX4 quadrotor in ``mode``; ``stabilized``: the attitude is under control.

    base_mode as PX4 sets it (measured: HOLD 29, OFFBOARD 17, OFFBOARD before any setpoint 1,
    +128 armed): CUSTOM_MODE_ENABLED always, STABILIZE_ENABLED when ``stabilized``,
    AUTO_ENABLED and GUIDED_ENABLED in AUTO modes,
    MANUAL_INPUT_ENABLED in MANUAL/ALTCTL/POSCTL, SAFETY_ARMED only when armed; system_status is
    ACTIVE when armed, else STANDBY.
    """
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if stabilized:
        base |= mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode.main == Px4MainMode.AUTO:
        base |= mavlink2.MAV_MODE_FLAG_AUTO_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    elif mode.main in _MANUAL_INPUT:
        base |= mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if armed:
        base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return mavlink2.MAVLink_heartbeat_message(
        type=mavlink2.MAV_TYPE_QUADROTOR,
        autopilot=mavlink2.MAV_AUTOPILOT_PX4,
        base_mode=base,
        custom_mode=mode.custom_mode,
        system_status=mavlink2.MAV_STATE_ACTIVE if armed else mavlink2.MAV_STATE_STANDBY,
        mavlink_version=3,
    )


def sys_status() -> mavlink2.MAVLink_sys_status_message:
    """SYS_STATUS: every sensor healthy, a full battery."""
    return mavlink2.MAVLink_sys_status_message(
        SENSORS, SENSORS, SENSORS, 0, _BATTERY_MV, -1, 100, 0, 0, 0, 0, 0, 0
    )


def extended_sys_state(landed: LandedState) -> mavlink2.MAVLink_extended_sys_state_message:
    """EXTENDED_SYS_STATE of a multicopter (no VTOL state)."""
    return mavlink2.MAVLink_extended_sys_state_message(
        mavlink2.MAV_VTOL_STATE_UNDEFINED, int(landed)
    )


def _lat_lon_alt(origin: GeodeticOrigin, enu: np.ndarray) -> tuple[int, int, int]:
    lat, lon, alt = origin.to_global(enu)
    return round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0)


def gps_global_origin(origin: GeodeticOrigin, time_usec: int) -> mavlink2.MAVLink_message:
    """GPS_GLOBAL_ORIGIN: the geodetic point of the world ENU origin."""
    lat, lon, alt = _lat_lon_alt(origin, np.zeros(3))
    return mavlink2.MAVLink_gps_global_origin_message(lat, lon, alt, time_usec)


def home_position(
    origin: GeodeticOrigin, home_enu: np.ndarray, time_usec: int
) -> mavlink2.MAVLink_home_position_message:
    """HOME_POSITION of a home at world ENU ``home_enu`` (3,) (m)."""
    lat, lon, alt = _lat_lon_alt(origin, home_enu)
    x, y, z = (float(v) for v in enu_to_ned(home_enu))
    return mavlink2.MAVLink_home_position_message(
        lat, lon, alt, x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_usec
    )


def global_position(
    origin: GeodeticOrigin,
    time_boot_ms: int,
    position_enu: np.ndarray,
    velocity_enu: np.ndarray,
    home_enu: np.ndarray,
    yaw_ned: float,
) -> mavlink2.MAVLink_global_position_int_message:
    """GLOBAL_POSITION_INT of a vehicle at world ENU ``position_enu`` (3,) moving at
    ``velocity_enu`` (3,), ``relative_alt`` above its home, heading from the NED yaw (rad)."""
    lat, lon, alt = _lat_lon_alt(origin, position_enu)
    vx, vy, vz = (round(float(v) * 100.0) for v in enu_to_ned(velocity_enu))
    heading = round(math.degrees(yaw_ned) % 360.0 * 100.0) % 36000
    relative = round((float(position_enu[2]) - float(home_enu[2])) * 1000.0)
    return mavlink2.MAVLink_global_position_int_message(
        time_boot_ms, lat, lon, alt, relative, vx, vy, vz, heading
    )


def quaternion_from_euler(euler: np.ndarray) -> np.ndarray:
    """``[w, x, y, z]`` of Z-Y-X Euler angles ``(phi, theta, psi)`` (rad), (..., 3) -> (..., 4)."""
    half = 0.5 * np.asarray(euler, dtype=float)
    cr, cp, cy = np.cos(half[..., 0]), np.cos(half[..., 1]), np.cos(half[..., 2])
    sr, sp, sy = np.sin(half[..., 0]), np.sin(half[..., 1]), np.sin(half[..., 2])
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def autopilot_version(system_id: int) -> mavlink2.MAVLink_autopilot_version_message:
    """AUTOPILOT_VERSION: :data:`AUTOPILOT_CAPABILITIES`, PX4 1.15.0, uid = the system id."""
    return mavlink2.MAVLink_autopilot_version_message(
        AUTOPILOT_CAPABILITIES,
        FLIGHT_SW_VERSION,
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        0,
        0,
        system_id,
    )


def command_ack(
    command: int, result: int, target_system: int, target_component: int
) -> mavlink2.MAVLink_command_ack_message:
    """COMMAND_ACK of ``command`` with a MAV_RESULT, addressed to the sender."""
    return mavlink2.MAVLink_command_ack_message(
        command, result, 0, 0, target_system, target_component
    )
