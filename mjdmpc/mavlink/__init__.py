"""The testbed's MAVLink side: the SITL vehicle endpoint (MuJoCo vehicles behind MAVLink), the
plant that flies vehicles over a link, setpoint streaming.

May import ``bridge``, ``controllers`` and ``mjdmpc.sim``.
"""
