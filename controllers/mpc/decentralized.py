"""The decentralized baseline (the paper's Fig. 3): every agent optimises alone.

Each agent solves the problem of the distributed MPC without neighbours and without any
exchange: it neither sends nor receives predictions, so nothing keeps the UAVs apart. It is the
comparison that shows what the communication of the distributed MPC buys.
"""

from __future__ import annotations

import time

import numpy as np

from controllers.mpc import formulation
from controllers.mpc.agent_problem import AgentProblem, AgentSolution
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers import gauss_newton_native
from controllers.solvers.nlp import Solver
from controllers.step import ControllerStep


class DecentralizedMPC:
    """n independent single-agent MPCs.

    Args:
        goals: (n, 3) destinations, ENU [m].
        solver_options: options for ``casadi.nlpsol`` (IPOPT), over the quiet defaults.
        solver: the agents' solver (default AUTO, see :class:`controllers.solvers.nlp.Solver`).
    """

    def __init__(
        self,
        goals: np.ndarray,
        params: MPCParameters = MPCParameters(),
        limits: VehicleLimits = VehicleLimits(),
        solver_options: dict | None = None,
        solver: Solver = Solver.AUTO,
    ):
        self.goals = np.asarray(goals, dtype=float)
        self.params, self.limits = params, limits
        self.native = gauss_newton_native.team_solver(params, solver)
        self.problem = AgentProblem(
            params,
            limits,
            n_neighbours=0,
            solver_options=solver_options,
            solver=Solver.IPOPT if self.native is not None else solver,
        )
        n = len(self.goals)
        self.u_prev = np.zeros((n, 6))
        self._warm: list[np.ndarray | None] = [None] * n

    @property
    def reference_solves(self) -> int:
        """Solves the fast solver did not converge on, handed to IPOPT."""
        return self.problem.reference_solves

    def step(self, state: np.ndarray) -> ControllerStep:
        """One control step from the measured (n, 6) states."""
        t0 = time.perf_counter()
        n = len(self.goals)
        moves = np.empty((n, self.params.N_c, 6))
        times = np.zeros(n)
        fallback = np.zeros(n, dtype=bool)
        batch = None
        if self.native is not None:  # all agents in one call; IPOPT finishes the unconverged
            lb, ub = formulation.move_bounds(self.u_prev, self.params, self.limits)
            warm = zip(self.u_prev, self._warm, strict=True)
            guess = np.array([u if w is None else w[0] for u, w in warm])
            batch = self.native.solve(state, self.goals, self.u_prev, lb, ub, guess, [None] * n)
        for i in range(n):
            if batch is not None and batch.success[i]:
                sol = AgentSolution(batch.x[i][None], batch.outcome(i))
            elif batch is not None:
                sol = self.problem.refine(
                    state[i], self.goals[i], self.u_prev[i], None, batch.x[i], None, batch.time_s[i]
                )
            else:
                sol = self.problem.solve(
                    state[i], self.goals[i], self.u_prev[i], None, self._warm[i]
                )
            times[i] = sol.outcome.time_s
            if sol.outcome.success:
                moves[i] = sol.moves
                self._warm[i] = sol.moves
            else:
                fallback[i] = True
                moves[i] = formulation.safe_fallback(self.u_prev[i], self.params, self.limits)
                self._warm[i] = None
        self.u_prev = moves[:, 0].copy()
        return ControllerStep(
            u=self.u_prev.copy(),
            predictions=formulation.predict_positions(state, moves, self.params),
            solve_time_s=time.perf_counter() - t0,
            agent_time_max_s=float(times.max()),
            iterations=None,
            failures=int(fallback.sum()),
            fallback=fallback,
            agent_solve_median_s=float(np.median(times)),
        )
