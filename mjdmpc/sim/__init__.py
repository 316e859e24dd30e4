"""What the MPC flies: the plant protocol, the kinematic plant, MuJoCo vehicles behind velocity
loops, the scene built from the vehicles' MJCFs and their meshes, the built-in vehicles
(``vehicles``), the MPC's limits against a vehicle (``vehicle_limits``), step responses and the
``mjdmpc vehicles`` command.

May import ``controllers``; not ``mjdmpc.mavlink`` or ``mjdmpc.render``.
"""
