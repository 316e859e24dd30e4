"""The MPCs: each problem's formulation (eqs. 15-23), the centralized, distributed and
decentralized controllers, the neighbour exchange.

May import ``controllers`` and its ``solvers``.
"""
