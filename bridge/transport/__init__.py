"""Links: MAVLink connections over UDP/TCP/serial, their statistics, signing and .tlog
recording; commands resent until acknowledged. May import ``bridge.codec`` and ``bridge.errors``."""
