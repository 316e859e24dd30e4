"""Offboard control of vehicles: the background setpoint streamer, the vehicles' reported status,
the offboard handshake (mode, arming, watch, hold or land) and the placement of their local
frames. May import ``bridge.frames``, ``bridge.codec`` and ``bridge.transport``."""
