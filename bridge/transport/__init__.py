"""Links: MAVLink connections over UDP/TCP/serial, their statistics and .tlog recording.
May import ``bridge.codec`` and ``bridge.errors``."""
