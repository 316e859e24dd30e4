"""What a simulated PX4 vehicle tracks: SET_POSITION_TARGET_LOCAL_NED as PX4 reads it, and the
outer position loop that turns a target into the velocity loops' world velocity and yaw rate.

PX4's reading (``MavlinkReceiver::handle_message_set_position_target_local_ned``):

* MAV_FRAME_LOCAL_NED (1): each position, velocity and yaw field is used unless its type-mask
  bit is set, axis by axis.
* MAV_FRAME_BODY_NED (8): the velocity is forward-right-down in the vehicle's *heading* frame
  (rotated by the yaw only, not by roll and pitch); ignored velocity axes count as 0 when any is
  used; the position is never used.
* Other frames are unsupported (MAV_FRAME_BODY_FRD = 12 too). Yaw and yaw rate are absolute /
  world in every frame. A setpoint using no position and no velocity is invalid.

Accelerations cannot be flown by the velocity loops, so a setpoint that uses one (or sets
FORCE_SET) is unsupported here, where PX4 would fly it.

Tracking (:func:`track`), axis by axis: a position-controlled axis flies ``K_p`` times the
position error plus the velocity feed-forward; a velocity-only axis flies its velocity; an axis
with neither holds zero velocity. The result is clamped to the limits (horizontal norm scaled,
vertical clipped). A yaw target gives ``K_psi`` times the wrapped yaw error plus any yaw-rate
feed-forward, then clipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge import InvalidSetpointError, SetpointLimits, UnsupportedSetpointError
from bridge.frames import (
    wrap_angle,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
    yaw_rate_ned_to_enu,
)

__all__ = ["PX4_FRAMES", "Target", "TrackingGains", "decode_target", "track"]

PX4_FRAMES: Final = (mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_NED)
"""The coordinate frames PX4 accepts in SET_POSITION_TARGET_LOCAL_NED."""

_POSITION_BITS: Final = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE,
)
_VELOCITY_BITS: Final = (
    mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
)
_ACCELERATION_BITS: Final = (
    mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
_NAN3: Final = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class Target:
    """What one vehicle flies toward, world ENU; NaN marks what is not controlled."""

    position: tuple[float, float, float] = _NAN3
    """Position per axis (m), ENU; NaN: that axis is not position-controlled."""

    velocity: tuple[float, float, float] = _NAN3
    """Velocity per axis (m/s), ENU: the feed-forward of a position-controlled axis, else the
    axis's velocity; NaN: none."""

    yaw: float = math.nan
    """Yaw (rad), ENU (counter-clockwise from east); NaN: not controlled."""

    yaw_rate: float = math.nan
    """Yaw rate (rad/s), ENU; NaN: none (zero, or the yaw loop's alone)."""

    @property
    def uses_position(self) -> bool:
        """Whether any axis is position-controlled."""
        return not all(math.isnan(p) for p in self.position)


@dataclass(frozen=True)
class TrackingGains:
    """Gains of the outer loop that turns a :class:`Target` into a velocity and yaw rate."""

    K_p: float = 1.0
    """Position gain, velocity per position error (1/s), > 0."""

    K_psi: float = 1.0
    """Yaw gain, yaw rate per yaw error (1/s), > 0."""

    def __post_init__(self) -> None:
        for name in ("K_p", "K_psi"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def _frame_name(frame: int) -> str:
    entry = mavlink2.enums["MAV_FRAME"].get(frame)
    return f"{frame} ({entry.name})" if entry is not None else f"{frame} (unknown)"


def _field(msg: mavlink2.MAVLink_message, name: str) -> float:
    value = float(getattr(msg, name))
    if not math.isfinite(value):
        raise InvalidSetpointError(
            f"SET_POSITION_TARGET_LOCAL_NED field {name}={value!r} is used by type_mask="
            f"0x{msg.type_mask:04X} and must be finite"
        )
    return value


def _ned_to_enu_axes(v: list[float]) -> tuple[float, float, float]:
    """NED -> ENU axis by axis, so that a NaN axis stays on its own (a matrix product would
    spread it)."""
    north, east, down = v
    return (east, north, -down)


def decode_target(msg: mavlink2.MAVLink_message, yaw_enu: float) -> Target:
    """Read a SET_POSITION_TARGET_LOCAL_NED as PX4 does (see the module docstring).

    Args:
        msg: The received message.
        yaw_enu: The vehicle's yaw now (rad), ENU; turns MAV_FRAME_BODY_NED velocities.

    Returns:
        The target, world ENU.

    Raises:
        UnsupportedSetpointError: A frame other than LOCAL_NED / BODY_NED, or an acceleration
            or force is used.
        InvalidSetpointError: A used field is NaN or infinite, or neither a position nor a
            velocity is used.
    """
    frame, mask = msg.coordinate_frame, msg.type_mask
    if frame not in PX4_FRAMES:
        expected = ", ".join(_frame_name(f) for f in PX4_FRAMES)
        raise UnsupportedSetpointError(
            f"coordinate_frame={_frame_name(frame)} is not supported; PX4 takes {expected}"
        )
    if (mask & _ACCELERATION_BITS) != _ACCELERATION_BITS or mask & (
        mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET
    ):
        raise UnsupportedSetpointError(
            f"type_mask=0x{mask:04X} uses an acceleration or force; the velocity-loop vehicles "
            "fly positions, velocities, yaw and yaw rate only (ignore bits 0x01C0 must be set)"
        )
    used_v = [not mask & bit for bit in _VELOCITY_BITS]
    if frame == mavlink2.MAV_FRAME_LOCAL_NED:
        used_p = [not mask & bit for bit in _POSITION_BITS]
        p_ned = [_field(msg, n) if u else math.nan for n, u in zip("xyz", used_p, strict=True)]
        v_ned = [
            _field(msg, n) if u else math.nan
            for n, u in zip(("vx", "vy", "vz"), used_v, strict=True)
        ]
        position = _ned_to_enu_axes(p_ned)
        velocity = _ned_to_enu_axes(v_ned)
    else:
        position = _NAN3
        if any(used_v):
            forward, right, down = (
                _field(msg, n) if u else 0.0
                for n, u in zip(("vx", "vy", "vz"), used_v, strict=True)
            )
            yaw_ned = float(yaw_enu_to_ned(yaw_enu))
            c, s = math.cos(yaw_ned), math.sin(yaw_ned)
            v_ned = [c * forward - s * right, s * forward + c * right, down]
            velocity = _ned_to_enu_axes(v_ned)
        else:
            velocity = _NAN3
    if all(math.isnan(p) for p in position) and all(math.isnan(v) for v in velocity):
        raise InvalidSetpointError(
            f"SET_POSITION_TARGET_LOCAL_NED with coordinate_frame={_frame_name(frame)} and "
            f"type_mask=0x{mask:04X} uses neither a position nor a velocity"
        )
    yaw = math.nan
    if not mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE:
        yaw = float(yaw_ned_to_enu(_field(msg, "yaw")))
    yaw_rate = math.nan
    if not mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE:
        yaw_rate = float(yaw_rate_ned_to_enu(_field(msg, "yaw_rate")))
    return Target(position=position, velocity=velocity, yaw=yaw, yaw_rate=yaw_rate)


def track(
    target: Target,
    position: np.ndarray,
    yaw: float,
    limits: SetpointLimits,
    gains: TrackingGains,
) -> tuple[np.ndarray, float]:
    """The velocity and yaw rate that fly toward a target (see the module docstring).

    Args:
        target: What to fly toward, ENU.
        position: The vehicle's position now, world ENU, (3,) (m).
        yaw: Its yaw now (rad), ENU.
        limits: Bounds on the result.
        gains: Position and yaw gains.

    Returns:
        World ENU velocity (3,) (m/s) and ENU yaw rate (rad/s), within ``limits``.
    """
    p_sp, v_sp = np.asarray(target.position), np.asarray(target.velocity)
    velocity = np.where(np.isnan(v_sp), 0.0, v_sp)
    controlled = ~np.isnan(p_sp)
    velocity[controlled] += gains.K_p * (p_sp[controlled] - position[controlled])
    speed_xy = math.hypot(velocity[0], velocity[1])
    if speed_xy > limits.v_xy_max:
        velocity[:2] *= limits.v_xy_max / speed_xy
    velocity[2] = min(max(velocity[2], -limits.v_z_max), limits.v_z_max)
    yaw_rate = 0.0 if math.isnan(target.yaw_rate) else target.yaw_rate
    if not math.isnan(target.yaw):
        yaw_rate += gains.K_psi * float(wrap_angle(target.yaw - yaw))
    yaw_rate = min(max(yaw_rate, -limits.yaw_rate_max), limits.yaw_rate_max)
    return velocity, yaw_rate
