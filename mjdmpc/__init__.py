"""The testbed: scenarios, the closed loop, its recording, metrics, plots, the ``mjdmpc`` command.

Rooms: ``sim/`` (plants: kinematic, MuJoCo; the scene), ``mavlink/`` (SITL vehicle endpoint, MAVLink
plant, setpoint streaming), ``render/`` (off-screen frames and videos), ``experiments/`` (paper
tables, benchmarks, validation). Imports ``controllers`` and ``bridge``, which never import it.
"""
