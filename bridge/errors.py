"""Exception types raised by the MAVLink bridge.

Each error subclasses :class:`BridgeError`; the setpoint errors also subclass ``ValueError`` so
that callers validating input generically still catch them.
"""


class BridgeError(Exception):
    """Base class of every error the bridge raises on purpose."""


class SetpointError(BridgeError, ValueError):
    """A received setpoint cannot be turned into a command."""


class UnsupportedSetpointError(SetpointError):
    """A setpoint uses a message type, coordinate frame or type mask this bridge does not handle."""


class InvalidSetpointError(SetpointError):
    """A setpoint field that the type mask marks as used holds NaN or infinity."""


class MessageEncodeError(BridgeError, ValueError):
    """A message's field values do not fit its wire types (a caller bug, not a link fault)."""


class LinkError(BridgeError):
    """A link cannot be opened, or is used while closed."""


class StreamerError(BridgeError):
    """The setpoint streamer was misused, or its thread stopped on an unexpected error."""


class CommandError(BridgeError):
    """A COMMAND_LONG was not carried out.

    Attributes:
        system_id: The vehicle's system id.
        command: The MAV_CMD number.
        result: The last MAV_RESULT the vehicle answered, or None if it never answered.
    """

    def __init__(self, message: str, *, system_id: int, command: int, result: int | None) -> None:
        super().__init__(message)
        self.system_id = system_id
        self.command = command
        self.result = result


class CommandRejectedError(CommandError):
    """The vehicle answered a command with a MAV_RESULT other than ACCEPTED."""


class CommandTimeoutError(CommandError, TimeoutError):
    """The vehicle did not acknowledge a command within its time, resent as it was."""


class TakeoverError(BridgeError):
    """The offboard handshake failed: no heartbeat, or the vehicle did not reach the mode and
    armed state it acknowledged."""


class OffboardLostError(TakeoverError):
    """During the flight a vehicle left offboard control, disarmed or stopped its heartbeat."""


class OriginError(BridgeError, ValueError):
    """The vehicles' local frames cannot be placed in the world from what is known."""
