"""What decides the commands: the paper's UAV model and parameters, the MPCs, their solvers, the
vehicle's low-level loops.

Flat modules hold what every room shares: ``kinematics`` (the 6-DOF kinematic model),
``parameters`` (Table I, vehicle limits), ``step`` (what a controller step returns). Rooms:
``mpc/`` (centralized, distributed, decentralized), ``solvers/`` (IPOPT, the compiled Gauss-Newton
and interior-point methods with their C), ``vehicle/`` (MJCF-derived vehicle model, control
allocation, velocity loops). Imports numpy, casadi and mujoco only; never ``mjdmpc`` or ``bridge``.
"""
