"""MAVLink edge of the testbed: the only place where ENU/FLU meets NED/FRD.

Layers, each using only those before it: ``frames`` (pure conversions) -> ``codec/`` (message
coding: setpoints, heartbeat identity) -> ``transport/`` (links, .tlog) -> ``offboard/``
(background setpoint streaming). Nothing here imports the testbed (``mjdmpc``) or ``controllers``.
"""

from bridge.codec.identity import BootClock, MavIdentity, offboard_heartbeat, vehicle_heartbeat
from bridge.codec.setpoints import (
    TYPE_MASK_POSITION_VELOCITY_YAW_RATE,
    TYPE_MASK_VELOCITY_YAW_RATE,
    Setpoint,
    SetpointLimits,
    SetpointMode,
    VehicleCommand,
    decode_setpoint,
    encode_setpoint,
    setpoint_from_command,
)
from bridge.errors import (
    BridgeError,
    InvalidSetpointError,
    LinkError,
    MessageEncodeError,
    SetpointError,
    StreamerError,
    UnsupportedSetpointError,
)
from bridge.offboard.streamer import SetpointStreamer, StreamerSettings, StreamerStats
from bridge.transport.links import LinkStats, MavLink

__all__ = [
    "TYPE_MASK_POSITION_VELOCITY_YAW_RATE",
    "TYPE_MASK_VELOCITY_YAW_RATE",
    "BootClock",
    "BridgeError",
    "InvalidSetpointError",
    "LinkError",
    "LinkStats",
    "MavIdentity",
    "MavLink",
    "MessageEncodeError",
    "Setpoint",
    "SetpointError",
    "SetpointLimits",
    "SetpointMode",
    "SetpointStreamer",
    "StreamerError",
    "StreamerSettings",
    "StreamerStats",
    "UnsupportedSetpointError",
    "VehicleCommand",
    "decode_setpoint",
    "encode_setpoint",
    "offboard_heartbeat",
    "setpoint_from_command",
    "vehicle_heartbeat",
]
