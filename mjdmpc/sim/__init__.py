"""What the MPC flies: the plant protocol, the kinematic plant, MuJoCo vehicles behind velocity
loops, the scene built from the MJCF and its meshes.

May import ``controllers``; not ``mjdmpc.mavlink`` or ``mjdmpc.render``.
"""
