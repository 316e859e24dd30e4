"""MAVLink message coding: setpoints (SET_POSITION_TARGET_LOCAL_NED) and heartbeat identity.
May import ``bridge.frames`` and ``bridge.errors``."""
