"""MAVLink edge of the testbed: the only place where ENU/FLU meets NED/FRD.

Layers, each using only those before it: ``frames`` (pure conversions) -> ``codec/`` (message
coding: setpoints, heartbeat identity, commands, flight modes) -> ``transport/`` (links, .tlog,
signing, acknowledged commands) -> ``offboard/`` (background setpoint streaming, the vehicles'
status, the offboard handshake, placing the vehicles' local frames). Nothing here imports the
testbed (``mjdmpc``) or ``controllers``.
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
    CommandError,
    CommandRejectedError,
    CommandTimeoutError,
    InvalidSetpointError,
    LinkError,
    MessageEncodeError,
    OffboardLostError,
    OriginError,
    SetpointError,
    StreamerError,
    TakeoverError,
    UnsupportedSetpointError,
)
from bridge.offboard.handshake import EndAction, OffboardTakeover, TakeoverSettings, Vehicle
from bridge.offboard.monitor import GeoPoint, VehicleMonitor, VehicleStatus
from bridge.offboard.origins import OriginSource, Placement, place_origins
from bridge.offboard.streamer import SetpointStreamer, StreamerSettings, StreamerStats
from bridge.transport.links import LinkSigning, LinkStats, MavLink

__all__ = [
    "TYPE_MASK_POSITION_VELOCITY_YAW_RATE",
    "TYPE_MASK_VELOCITY_YAW_RATE",
    "BootClock",
    "BridgeError",
    "CommandError",
    "CommandRejectedError",
    "CommandTimeoutError",
    "EndAction",
    "GeoPoint",
    "InvalidSetpointError",
    "LinkError",
    "LinkSigning",
    "LinkStats",
    "MavIdentity",
    "MavLink",
    "MessageEncodeError",
    "OffboardLostError",
    "OffboardTakeover",
    "OriginError",
    "OriginSource",
    "Placement",
    "Setpoint",
    "SetpointError",
    "SetpointLimits",
    "SetpointMode",
    "SetpointStreamer",
    "StreamerError",
    "StreamerSettings",
    "StreamerStats",
    "TakeoverError",
    "TakeoverSettings",
    "UnsupportedSetpointError",
    "Vehicle",
    "VehicleCommand",
    "VehicleMonitor",
    "VehicleStatus",
    "decode_setpoint",
    "encode_setpoint",
    "offboard_heartbeat",
    "place_origins",
    "setpoint_from_command",
    "vehicle_heartbeat",
]
