"""Offboard control of a vehicle: the background setpoint streamer. May import ``bridge.codec``
and ``bridge.transport``."""
