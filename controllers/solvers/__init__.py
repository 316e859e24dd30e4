"""Solvers of the MPC problems: IPOPT (the reference), Gauss-Newton and an interior-point method
compiled from C at first use.

May import ``controllers.kinematics``, ``controllers.parameters`` and ``mpc.formulation``.
"""
