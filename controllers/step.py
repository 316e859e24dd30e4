"""What a controller step returns: the applied inputs plus what the step learned."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ControllerStep:
    """One control step of any of the MPCs here.

    Attributes:
        u: (n, 6) inputs to apply, body frame FLU [m/s, rad/s].
        predictions: (n, H, 3) predicted positions under ``u``, H = max(N_p, N_D) (for the
            distributed MPC: the positions each agent last shared), ENU [m].
        solve_time_s: wall time of the whole step on this machine [s].
        agent_time_max_s: the largest compute time one agent spent in the step [s] (what each
            UAV's own computer would spend; equals solve_time_s for the centralized MPC).
        iterations: distributed iterations performed (None for the others).
        failures: solves in this step that did not converge.
        fallback: (n,) True where the applied input is the safe fallback.
        relaxed: solves whose hard separation constraints could not all be kept: the
            centralized MPC's infeasible collision constraints replaced by their elastic
            (least-violation) version, or an agent's half-planes (safe preset) left by a slack.
        agent_solve_median_s: the median wall time of one agent's solve in the step [s]
            (distributed and decentralized MPC; None for the centralized).
    """

    u: np.ndarray
    predictions: np.ndarray
    solve_time_s: float
    agent_time_max_s: float
    iterations: int | None
    failures: int
    fallback: np.ndarray
    relaxed: int = 0
    agent_solve_median_s: float | None = None
