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
