"""MAVLink message coding: setpoints (SET_POSITION_TARGET_LOCAL_NED), heartbeat identity,
COMMAND_LONG/COMMAND_ACK and flight modes. May import ``bridge.frames`` and ``bridge.errors``."""
