"""One agent's part of the Jacobi iteration, computed as the in-process team computes it.

:class:`AgentSolver` wraps a :class:`controllers.mpc.distributed.DistributedAgent` and solves
its problem with the team's solver: where ``DistributedMPC`` batches its agents with the
compiled Gauss-Newton, an agent alone solves a batch of one with the same library (and IPOPT
where it does not converge, from the same start); otherwise ``DistributedAgent.iterate``.
Every array passes through the same expressions as in ``DistributedMPC.step``, so a fault-free
run of agent processes equals the in-process run.
"""

from __future__ import annotations

import numpy as np

from controllers.mpc import formulation, neighbours, safe_parameters
from controllers.mpc.agent_problem import AgentSolution
from controllers.mpc.distributed import DistributedAgent, PredictionMessage, ProblemCache
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers import gauss_newton_native
from controllers.solvers.nlp import Solver


class AgentSolver:
    """Agent ``index`` of a team with these ``goals`` ((n, 3), ENU [m])."""

    def __init__(
        self,
        index: int,
        goals: np.ndarray,
        params: MPCParameters,
        limits: VehicleLimits,
        solver: Solver = Solver.AUTO,
    ):
        goals = np.asarray(goals, dtype=float)
        n = len(goals)
        if not 0 <= index < n:
            raise ValueError(f"agent id: expected 0..{n - 1} for {n} UAVs, got {index!r}")
        self.index, self.n = index, n
        self.params, self.limits = params, limits
        self.native = gauss_newton_native.team_solver(params, solver)
        per_agent = Solver.IPOPT if self.native is not None else solver
        self.problems = ProblemCache(params, limits, n, None, per_agent)
        self.agent = DistributedAgent(index, goals[index], params, limits, n, self.problems)
        self.radius = neighbours.pruning_radius(params, limits)
        self.half_planes = safe_parameters.half_planes(params)
        self.own = np.zeros((params.horizon, 3))
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None
        self.solve_times: list[float] = []

    def begin(self, state: np.ndarray, u_prev: np.ndarray | None = None) -> np.ndarray:
        """Starts a step from the agent's (6,) measured state and the (6,) input its vehicle
        applied last (None: its own last input; they differ when the vehicle's failsafe acted
        on a late input); its iteration-0 (H, 3) positions."""
        a = self.agent
        state = np.asarray(state, dtype=float)
        if u_prev is not None:
            a.u_prev = np.asarray(u_prev, dtype=float).copy()
        self.solve_times = []
        if self.native is None:
            return self._keep(a.begin_step(state))
        lb, ub = formulation.move_bounds(a.u_prev[None], self.params, self.limits)
        self._bounds = (lb, ub)
        positions = self.native.predict(state[None], a.u_prev[None])[0]
        return self._keep(a.begin_step(state, positions))

    def iterate(self, others: dict[int, np.ndarray]) -> tuple[float, np.ndarray]:
        """One Jacobi iteration from the neighbours' (H, 3) positions by sender; returns K_i
        and the agent's new (H, 3) positions."""
        a = self.agent
        inbox = [PredictionMessage(j, others[j]) for j in sorted(others)]
        own0 = self.own[0]
        near = [
            m for m in inbox if ((own0 - m.positions[0]) ** 2).sum() <= self.radius * self.radius
        ]
        if self.native is None:
            sol = a.solve(a.request(near))
        else:
            sol = self._solve_native(near)
        self.solve_times.append(sol.outcome.time_s)
        k_i = a.conclude(sol)
        if self.native is None:
            return k_i, self._keep(a.message())
        positions = self.native.predict(a.state[None], a.moves[0][None])[0]
        return k_i, self._keep(a.message(positions))

    def commit(self) -> np.ndarray:
        """The (6,) input to apply: the first move of the last iterate."""
        return self.agent.commit()

    def _keep(self, message: PredictionMessage) -> np.ndarray:
        self.own = message.positions
        return message.positions

    def _solve_native(self, near: list[PredictionMessage]) -> AgentSolution:
        a, p = self.agent, self.params
        if near:
            rows, yaw = a.view(np.array([m.positions[: p.N_D] for m in near]))
        else:  # what view() gives for no neighbours (it takes at least one)
            rows, yaw = np.zeros((0, p.N_D, 3)), safe_parameters.yaw_weight(p, formation=False)
        guess = a.u_prev if a.warm is None else a.warm[0]
        lb, ub = self._bounds
        batch = self.native.solve(
            a.state[None],
            a.goal[None],
            a.u_prev[None],
            lb,
            ub,
            guess[None],
            [rows if len(rows) else None],
            np.array([yaw]),
        )
        if batch.success[0]:
            return AgentSolution(batch.x[0][None], batch.outcome(0))
        return self._finish(a.request(near), batch.x[0], batch.time_s[0])

    def _finish(self, r, start: np.ndarray, spent_s: float) -> AgentSolution:
        """IPOPT from the compiled solver's last iterate (as ``DistributedMPC._finish``)."""
        rows = r.neighbours
        reach = neighbours.move_box_reach(self.params, self.limits, r.state[4])
        if r.active is None and rows is not None and np.isfinite(reach):
            path = self.native.predict(r.state[None], start[None])[0]
            if self.half_planes:
                nd = self.params.N_D
                c = np.einsum("jkc,kc->jk", rows[..., :3], path[:nd]) - rows[..., 3]
                rows = rows[(c < reach).any(axis=1)]
            else:
                rows = rows[neighbours.reachable(path, rows, self.params.D_eff + reach)]
            rows = rows if len(rows) else None
        k = 0 if rows is None else len(rows)
        problem = self.problems.get(k)
        yaw = r.yaw_weight if problem.levelling else None
        return problem.refine(r.state, r.goal, r.u_prev, rows, start, r.active, spent_s, yaw)
