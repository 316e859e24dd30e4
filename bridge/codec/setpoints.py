"""Setpoint coding: the testbed's MPC command <-> MAVLink SET_POSITION_TARGET_LOCAL_NED.

The testbed commands each UAV with ``u = [U, V, W, P, Q, R]`` (FLU body linear velocities, m/s,
and FLU body rates, rad/s) at attitude ``(phi, theta, psi)`` (ENU/FLU, rad). A PX4-style offboard
interface accepts a linear velocity (optionally with a position) plus a yaw or yaw rate, so:

* ``U, V, W`` are sent as a velocity, rotated into NED (or as FRD body velocities);
* ``P, Q, R`` become the single Euler yaw rate ``psi_dot = (sin(phi) Q + cos(phi) R) / cos(theta)``
  (sign-flipped for NED). The roll and pitch rates cannot be sent and are dropped: the
  autopilot chooses its own roll and pitch to track the velocity;
* accelerations and the yaw angle are never sent (their type-mask bits are set and the fields
  hold NaN, so a receiver that ignores the mask rejects them instead of flying to zero).

Type masks (bit set = field ignored; POSITION_TARGET_TYPEMASK):

* :data:`TYPE_MASK_VELOCITY_YAW_RATE` = ``0x05C7`` = 1479: X/Y/Z, AX/AY/AZ and YAW ignored.
* :data:`TYPE_MASK_POSITION_VELOCITY_YAW_RATE` = ``0x05C0`` = 1472: AX/AY/AZ and YAW ignored.

The decoder (vehicle side) accepts exactly the three (frame, mask) pairs of
:class:`SetpointMode`; fields the mask marks as ignored are not read, so NaN there is fine.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import ArrayLike
from pymavlink.dialects.v20 import common as mavlink2

from bridge.errors import InvalidSetpointError, UnsupportedSetpointError
from bridge.frames import (
    body_to_world,
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    yaw_rate_enu_to_ned,
    yaw_rate_from_body_rates,
    yaw_rate_ned_to_enu,
)

__all__ = [
    "TYPE_MASK_POSITION_VELOCITY_YAW_RATE",
    "TYPE_MASK_VELOCITY_YAW_RATE",
    "Setpoint",
    "SetpointLimits",
    "SetpointMode",
    "VehicleCommand",
    "decode_setpoint",
    "encode_setpoint",
    "setpoint_from_command",
]

logger = logging.getLogger(__name__)

_IGNORE_POSITION: Final = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_IGNORE_ACCELERATION: Final = (
    mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)

TYPE_MASK_VELOCITY_YAW_RATE: Final[int] = (
    _IGNORE_POSITION | _IGNORE_ACCELERATION | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
"""0x05C7 = 1479: velocity and yaw rate used; position, acceleration and yaw ignored."""

TYPE_MASK_POSITION_VELOCITY_YAW_RATE: Final[int] = (
    _IGNORE_ACCELERATION | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
"""0x05C0 = 1472: position, velocity feed-forward and yaw rate used; acceleration, yaw ignored."""

_FLOAT32_MAX: Final = float(np.finfo(np.float32).max)
_UINT32_MAX: Final = 2**32 - 1
_GIMBAL_LOCK_COS: Final = 1e-6


class SetpointMode(enum.Enum):
    """What a SET_POSITION_TARGET_LOCAL_NED carries: a (coordinate frame, type mask) pair."""

    VELOCITY_LOCAL_NED = (mavlink2.MAV_FRAME_LOCAL_NED, TYPE_MASK_VELOCITY_YAW_RATE)
    """World NED velocity + yaw rate (MAV_FRAME_LOCAL_NED = 1, mask 1479). The default."""

    VELOCITY_BODY_FRD = (mavlink2.MAV_FRAME_BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE)
    """FRD body velocity + yaw rate, sent as MAV_FRAME_BODY_NED = 8 (mask 1479), the body frame
    SET_POSITION_TARGET_LOCAL_NED defines (MAV_FRAME_BODY_FRD = 12 is not one of its frames; PX4
    rejects it as unsupported). Despite its name, PX4 reads frame 8 velocities as FRD body
    vectors and rotates them into NED by the full attitude quaternion
    (``mavlink_receiver.cpp``: ``R * velocity_body_sp``); the yaw rate stays the NED one.
    ArduPilot rotates frame 8 by the heading only. The decoder here rotates by full attitude, as
    PX4 does."""

    POSITION_VELOCITY_LOCAL_NED = (
        mavlink2.MAV_FRAME_LOCAL_NED,
        TYPE_MASK_POSITION_VELOCITY_YAW_RATE,
    )
    """NED position + velocity feed-forward + yaw rate (MAV_FRAME_LOCAL_NED = 1, mask 1472)."""

    def __init__(self, frame: int, type_mask: int) -> None:
        self.frame = frame
        self.type_mask = type_mask

    @property
    def uses_position(self) -> bool:
        """Whether the x, y, z fields are used."""
        return not self.type_mask & _IGNORE_POSITION

    @classmethod
    def from_wire(cls, frame: int, type_mask: int) -> SetpointMode:
        """The mode of a received (coordinate_frame, type_mask) pair.

        Raises:
            UnsupportedSetpointError: The frame or the mask is not one this bridge handles.
        """
        modes = [mode for mode in cls if mode.frame == frame]
        if not modes:
            expected = ", ".join(sorted({_frame_name(mode.frame) for mode in cls}))
            raise UnsupportedSetpointError(
                f"coordinate_frame={_frame_name(frame)} is not supported; expected one of "
                f"{expected}"
            )
        for mode in modes:
            if mode.type_mask == type_mask:
                return mode
        expected = ", ".join(f"0x{mode.type_mask:04X}" for mode in modes)
        raise UnsupportedSetpointError(
            f"type_mask=0x{type_mask:04X} ({type_mask}) is not supported with "
            f"coordinate_frame={_frame_name(frame)}; expected one of {expected}"
        )


def _frame_name(frame: int) -> str:
    entry = mavlink2.enums["MAV_FRAME"].get(frame)
    return f"{frame} ({entry.name})" if entry is not None else f"{frame} (unknown)"


def _wire_float(name: str, value: object) -> float:
    number = float(value)
    if not math.isfinite(number) or abs(number) > _FLOAT32_MAX:
        raise ValueError(f"{name} must be finite and fit a float32, got {value!r}")
    return number


def _wire_vector(name: str, value: ArrayLike) -> tuple[float, float, float]:
    array = np.asarray(value, dtype=float)
    if array.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got shape {array.shape}")
    x, y, z = (_wire_float(f"{name}[{i}]", v) for i, v in enumerate(array))
    return (x, y, z)


@dataclass(frozen=True)
class Setpoint:
    """One UAV's setpoint in MAVLink terms, ready to encode.

    Sequences given for ``velocity`` and ``position`` are stored as float tuples.
    """

    velocity: tuple[float, float, float]
    """Linear velocity, m/s: NED world for the LOCAL_NED modes, FRD body for VELOCITY_BODY_FRD."""

    yaw_rate: float
    """NED yaw rate (about the down axis: clockwise seen from above), rad/s."""

    mode: SetpointMode = SetpointMode.VELOCITY_LOCAL_NED
    """Coordinate frame and type mask of the message."""

    position: tuple[float, float, float] | None = None
    """Position, m, NED world; given exactly when ``mode.uses_position``."""

    def __post_init__(self) -> None:
        if not isinstance(self.mode, SetpointMode):
            raise ValueError(f"mode must be a SetpointMode, got {self.mode!r}")
        object.__setattr__(self, "velocity", _wire_vector("velocity", self.velocity))
        object.__setattr__(self, "yaw_rate", _wire_float("yaw_rate", self.yaw_rate))
        if self.mode.uses_position:
            if self.position is None:
                raise ValueError(f"position is required with mode={self.mode.name}, got None")
            object.__setattr__(self, "position", _wire_vector("position", self.position))
        elif self.position is not None:
            raise ValueError(
                f"position must be None with mode={self.mode.name} (it is not sent), "
                f"got {self.position!r}"
            )


def setpoint_from_command(
    u: ArrayLike,
    attitude: ArrayLike,
    *,
    mode: SetpointMode = SetpointMode.VELOCITY_LOCAL_NED,
    position: ArrayLike | None = None,
) -> Setpoint:
    """Convert one UAV's MPC command into a MAVLink setpoint.

    Args:
        u: (6,) command ``[U, V, W, P, Q, R]``: FLU body velocities, m/s, and FLU body rates,
            rad/s. ``P`` and ``Q`` only enter through the yaw rate (see the module docstring).
        attitude: (3,) current attitude ``(phi, theta, psi)``, ENU/FLU, rad.
        mode: What to send; default world NED velocity + yaw rate.
        position: (3,) predicted next position, ENU world, m. Required for
            POSITION_VELOCITY_LOCAL_NED and must be None otherwise.

    Returns:
        The setpoint, in NED (or FRD for VELOCITY_BODY_FRD).

    Raises:
        ValueError: A shape is wrong, a value is not finite, the attitude is at gimbal lock
            (``cos(theta) ~ 0``) or ``position`` does not match ``mode``.
    """
    command = np.asarray(u, dtype=float)
    if command.shape != (6,):
        raise ValueError(f"u must have shape (6,), got shape {command.shape}")
    if not np.all(np.isfinite(command)):
        raise ValueError(f"u must be finite, got {command.tolist()}")
    euler = np.asarray(attitude, dtype=float)
    if euler.shape != (3,):
        raise ValueError(f"attitude must have shape (3,), got shape {euler.shape}")
    if not np.all(np.isfinite(euler)):
        raise ValueError(f"attitude must be finite, got {euler.tolist()}")
    if abs(math.cos(euler[1])) < _GIMBAL_LOCK_COS:
        raise ValueError(f"attitude theta={euler[1]!r} is at gimbal lock; yaw rate undefined")

    v_flu, rates_flu = command[:3], command[3:]
    yaw_rate_ned = float(yaw_rate_enu_to_ned(yaw_rate_from_body_rates(euler, rates_flu)))
    if mode is SetpointMode.VELOCITY_BODY_FRD:
        velocity = flu_to_frd(v_flu)
    else:
        velocity = enu_to_ned(body_to_world(euler, v_flu))
    position_ned = None
    if position is not None:
        position_ned = enu_to_ned(_wire_vector("position", position))
    return Setpoint(velocity=velocity, yaw_rate=yaw_rate_ned, mode=mode, position=position_ned)


def _check_uint(name: str, value: object, maximum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= maximum:
        raise ValueError(f"{name} must be an int in 0..{maximum}, got {value!r}")


def encode_setpoint(
    setpoint: Setpoint,
    *,
    target_system: int,
    target_component: int = mavlink2.MAV_COMP_ID_AUTOPILOT1,
    time_boot_ms: int,
) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    """Build the SET_POSITION_TARGET_LOCAL_NED message for a setpoint.

    Ignored fields (acceleration, yaw, and position unless used) are NaN.

    Args:
        setpoint: What to send.
        target_system: System id of the vehicle, 0..255 (0 = broadcast).
        target_component: Component id of its autopilot, 0..255; default 1 (AUTOPILOT1).
        time_boot_ms: Sender's time since boot, ms, uint32.

    Returns:
        The message; a link packs it with the sender's identity.

    Raises:
        ValueError: An id or the time is out of range.
    """
    _check_uint("target_system", target_system, 255)
    _check_uint("target_component", target_component, 255)
    _check_uint("time_boot_ms", time_boot_ms, _UINT32_MAX)
    nan = math.nan
    x, y, z = setpoint.position if setpoint.position is not None else (nan, nan, nan)
    vx, vy, vz = setpoint.velocity
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        time_boot_ms=time_boot_ms,
        target_system=target_system,
        target_component=target_component,
        coordinate_frame=setpoint.mode.frame,
        type_mask=setpoint.mode.type_mask,
        x=x,
        y=y,
        z=z,
        vx=vx,
        vy=vy,
        vz=vz,
        afx=nan,
        afy=nan,
        afz=nan,
        yaw=nan,
        yaw_rate=setpoint.yaw_rate,
    )


@dataclass(frozen=True)
class SetpointLimits:
    """Bounds the vehicle side applies to decoded commands (ENU world)."""

    v_xy_max: float
    """Largest horizontal speed, m/s (> 0); faster commands are scaled down, keeping direction."""

    v_z_max: float
    """Largest vertical speed up or down, m/s (> 0); larger magnitudes are clipped."""

    yaw_rate_max: float
    """Largest yaw-rate magnitude, rad/s (> 0); larger magnitudes are clipped."""

    def __post_init__(self) -> None:
        for name in ("v_xy_max", "v_z_max", "yaw_rate_max"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class VehicleCommand:
    """A decoded, validated setpoint in the testbed's frames."""

    velocity_enu: tuple[float, float, float]
    """Commanded world velocity, m/s, ENU (after clamping)."""

    yaw_rate_enu: float
    """Commanded yaw rate, rad/s, ENU (counter-clockwise seen from above; after clamping)."""

    mode: SetpointMode
    """Frame and type mask the setpoint arrived with."""

    position_enu: tuple[float, float, float] | None = None
    """Commanded world position, m, ENU; None unless ``mode.uses_position``."""

    clamped: bool = False
    """Whether any limit of :class:`SetpointLimits` cut the command."""

    source_system: int = 0
    """System id of the sender."""

    target_system: int = 0
    """System id the setpoint is addressed to (0 = broadcast)."""

    target_component: int = 0
    """Component id the setpoint is addressed to (0 = all)."""

    time_boot_ms: int = 0
    """Sender's time since boot, ms."""


def _used_field(msg: mavlink2.MAVLink_message, name: str) -> float:
    value = float(getattr(msg, name))
    if not math.isfinite(value):
        raise InvalidSetpointError(
            f"SET_POSITION_TARGET_LOCAL_NED field {name}={value!r} is used by the type mask "
            "and must be finite"
        )
    return value


def _clamp(
    velocity: np.ndarray, yaw_rate: float, limits: SetpointLimits
) -> tuple[np.ndarray, float, bool]:
    clamped = False
    velocity = velocity.copy()
    speed_xy = math.hypot(velocity[0], velocity[1])
    if speed_xy > limits.v_xy_max:
        velocity[:2] *= limits.v_xy_max / speed_xy
        clamped = True
    if abs(velocity[2]) > limits.v_z_max:
        velocity[2] = math.copysign(limits.v_z_max, velocity[2])
        clamped = True
    if abs(yaw_rate) > limits.yaw_rate_max:
        yaw_rate = math.copysign(limits.yaw_rate_max, yaw_rate)
        clamped = True
    return velocity, yaw_rate, clamped


def decode_setpoint(
    msg: mavlink2.MAVLink_message,
    *,
    attitude: ArrayLike | None = None,
    limits: SetpointLimits | None = None,
) -> VehicleCommand:
    """Validate a received SET_POSITION_TARGET_LOCAL_NED and convert it to the testbed's frames.

    Args:
        msg: The received message.
        attitude: (3,) the vehicle's attitude ``(phi, theta, psi)``, ENU/FLU, rad; required for
            MAV_FRAME_BODY_NED setpoints (FRD body velocities, rotated by the full attitude).
        limits: Bounds to clamp to (the result's ``clamped`` says whether they cut); None
            leaves the values as received.

    Returns:
        The command.

    Raises:
        UnsupportedSetpointError: Not a SET_POSITION_TARGET_LOCAL_NED, or its coordinate frame
            or type mask is not one of :class:`SetpointMode`'s.
        InvalidSetpointError: A used field is NaN or infinite (the message names it).
        ValueError: A body-frame setpoint arrived and ``attitude`` is missing or malformed.
    """
    if msg.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
        raise UnsupportedSetpointError(
            f"message type={msg.get_type()} is not supported; expected "
            "SET_POSITION_TARGET_LOCAL_NED"
        )
    mode = SetpointMode.from_wire(msg.coordinate_frame, msg.type_mask)
    velocity = np.array([_used_field(msg, name) for name in ("vx", "vy", "vz")])
    yaw_rate = float(yaw_rate_ned_to_enu(_used_field(msg, "yaw_rate")))
    position = None
    if mode.uses_position:
        position = ned_to_enu([_used_field(msg, name) for name in ("x", "y", "z")])

    if mode is SetpointMode.VELOCITY_BODY_FRD:
        if attitude is None:
            raise ValueError("attitude is required to decode a MAV_FRAME_BODY_NED setpoint")
        euler = np.asarray(attitude, dtype=float)
        if euler.shape != (3,) or not np.all(np.isfinite(euler)):
            raise ValueError(f"attitude must be a finite (3,) array, got {attitude!r}")
        velocity_enu = body_to_world(euler, frd_to_flu(velocity))
    else:
        velocity_enu = ned_to_enu(velocity)

    clamped = False
    if limits is not None:
        velocity_enu, yaw_rate, clamped = _clamp(velocity_enu, yaw_rate, limits)
        if clamped:
            logger.debug("clamped setpoint from system %d", msg.get_srcSystem())

    vx, vy, vz = (float(v) for v in velocity_enu)
    position_enu = None
    if position is not None:
        px, py, pz = (float(p) for p in position)
        position_enu = (px, py, pz)
    return VehicleCommand(
        velocity_enu=(vx, vy, vz),
        yaw_rate_enu=yaw_rate,
        mode=mode,
        position_enu=position_enu,
        clamped=clamped,
        source_system=msg.get_srcSystem(),
        target_system=msg.target_system,
        target_component=msg.target_component,
        time_boot_ms=msg.time_boot_ms,
    )
