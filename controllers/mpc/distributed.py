"""The paper's distributed MPC (Section III-B): one agent per UAV, Jacobi iterations.

Each :class:`DistributedAgent` owns its state, goal, previous input and problem. The only thing
that crosses between agents is a :class:`PredictionMessage` (the sender's id and predicted
positions); the coordinator :class:`DistributedMPC` just runs the iteration and carries
messages, as a radio would::

    P <- 1; K_i <- K_i(initial)
    while max_i K_i > eps and P <= P_max:
        every agent i (Jacobi, from the messages of iteration P - 1): u_i* = argmin J_i
        u_i^P = w_i u_i* + (1 - w_i) u_i^(P-1);  send the positions predicted under u_i^P
        K_i = ||u_i^P - u_i^(P-1)||_inf;  P <- P + 1

u_i^0 is the agent's previous applied input, and the messages of iteration 0 are the positions
predicted by holding it.

With half-plane separation (the safe preset, ``controllers.mpc.safe_parameters``) an agent's
problem keeps, instead of the paper's soft G_D, to the plane that halves the segment between its
own last message and each neighbour's (``formulation.separation_planes``): both agents of a pair
build that plane from the same two messages, so their new iterates keep D_eff between them at
every look-ahead step wherever both constraints hold (docs/safety.md).
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass

import numpy as np

from controllers.mpc import formulation, neighbours, safe_parameters
from controllers.mpc.agent_problem import AgentProblem, AgentSolution
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers import gauss_newton_native, nlp
from controllers.solvers.nlp import Solver
from controllers.step import ControllerStep


@dataclass(frozen=True)
class PredictionMessage:
    """What one agent transmits: its predicted positions, nothing else.

    Attributes:
        sender: the sending agent's index.
        positions: (H, 3) predicted positions X_1 .. X_H, H = max(N_p, N_D), ENU [m].
    """

    sender: int
    positions: np.ndarray


SLOT_CAP = 16
"""Teams of up to SLOT_CAP + 1 agents give every agent one slot per team-mate; larger teams
give it only as many slots as neighbours within the pruning radius (at least SLOT_CAP, rounded
up to a multiple of SLOT_STEP, so that few problems are built)."""
SLOT_STEP = 8
PROBLEMS_KEPT = 12
"""IPOPT solvers of agent problems a team holds at once (:class:`ProblemCache`): one per slot
count, two where the pitch guard's problem is built too."""
REALTIME_SOLVE_SHARE = 0.25
"""On the wall clock, the share of T_c one IPOPT hand-over may take (DistributedMPC.prepare)."""
RELAXED_M = 1e-4
"""A solve whose half-plane constraints are violated by more than this [m] counts as relaxed
(its slack was used: no input met them)."""


class ProblemCache:
    """The agent problems of one team, built once per slot count and shared by its agents
    (each still solves only its own instance). They hold at most PROBLEMS_KEPT IPOPT solvers,
    the least recently used problem given up first: each solver takes 20 to 50 MiB, and a
    crowd of 1000 UAVs asks for dozens of slot counts, near theta_max with the pitch guard too.
    A problem given up is built again when it is next asked for, the same problem (its solves
    are the same bit for bit)."""

    def __init__(
        self,
        params: MPCParameters,
        limits: VehicleLimits,
        n_agents: int,
        solver_options: dict | None = None,
        solver: Solver = Solver.AUTO,
    ):
        self.params, self.limits, self.n_agents = params, limits, n_agents
        self._options, self._solver = solver_options, solver
        self._built: collections.OrderedDict[int, AgentProblem] = collections.OrderedDict()
        self._given_up_solves = 0
        self.builds = 0
        """Problems built so far (the first build of a slot count and any rebuilds)."""

    def _slots(self, n_neighbours: int) -> int:
        """The slot count of the problem that serves ``n_neighbours`` neighbours."""
        if self.n_agents - 1 <= SLOT_CAP:
            return self.n_agents - 1
        return max(SLOT_CAP, SLOT_STEP * -(-n_neighbours // SLOT_STEP))

    def get(self, n_neighbours: int) -> AgentProblem:
        """A problem with at least ``n_neighbours`` slots."""
        slots = self._slots(n_neighbours)
        if slots in self._built:
            self._built.move_to_end(slots)
        else:
            self._built[slots] = AgentProblem(
                self.params, self.limits, slots, self._options, self._solver
            )
            self.builds += 1
        held = sum(max(1, p.solvers_built) for p in self._built.values())
        given_up = False
        while held > PROBLEMS_KEPT and len(self._built) > 1:
            _, oldest = self._built.popitem(last=False)
            held -= max(1, oldest.solvers_built)
            self._given_up_solves += oldest.reference_solves
            given_up = True
        if given_up:
            del oldest  # its IPOPT solvers freed before the heap is trimmed
            nlp.release_freed_memory()
        return self._built[slots]

    @property
    def reference_solves(self) -> int:
        """IPOPT hand-overs of all the problems built."""
        return self._given_up_solves + sum(p.reference_solves for p in self._built.values())

    def slot_counts(self) -> list[int]:
        """Every slot count :meth:`get` can give, smallest first (at most PROBLEMS_KEPT)."""
        return sorted({self._slots(k) for k in range(self.n_agents)})[:PROBLEMS_KEPT]

    def prepare(self, solve_limit_s: float | None = None) -> None:
        """Builds every problem and its IPOPT solver now (the first build of each otherwise
        falls in the step that first asks for it, 0.2-0.5 s), with each IPOPT solve given at
        most ``solve_limit_s`` of wall time (None: no limit; beyond it the solve counts as
        failed and the agent brakes within the rate bound, as for any failed solve)."""
        if solve_limit_s is not None:
            self._options = dict(self._options or {}, **{"ipopt.max_wall_time": solve_limit_s})
            self._given_up_solves += sum(p.reference_solves for p in self._built.values())
            self._built.clear()
        for slots in self.slot_counts():
            self.get(slots).build()


@dataclass(frozen=True)
class AgentRequest:
    """One agent's problem in one Jacobi iteration, as the solvers take it.

    Attributes:
        state: (6,) the agent's measured state.
        goal: (3,) its destination [m].
        u_prev: (6,) its previous applied input.
        neighbours: (k, N_D, 3) the positions its neighbours shared, shifted by the
            right-hand rule; with half-plane separation the (k, N_D, 4) planes
            (``formulation.separation_planes``); or None.
        active: (k,) 0/1 flags (a 0 row is an unused slot), or None when every row is used.
        warm: (N_c, 6) initial guess, or None (u_prev held).
        yaw_weight: w_R,i on its yaw rate this iteration (None: Table I's parameters, no
            levelling terms).
    """

    state: np.ndarray
    goal: np.ndarray
    u_prev: np.ndarray
    neighbours: np.ndarray | None
    active: np.ndarray | None
    warm: np.ndarray | None
    yaw_weight: float | None = None


class DistributedAgent:
    """One UAV's controller: its own problem, costs, bounds and memory.

    Args:
        index: the agent's id (used only to tag its messages).
        goal: (3,) destination, ENU [m].
        params, limits: its MPC parameters and vehicle limits.
        n_agents: the number of agents in the team (it sizes the neighbour slots).
        problems: the team's :class:`ProblemCache`, to share compiled solvers between
            identical agents.
    """

    def __init__(
        self,
        index: int,
        goal: np.ndarray,
        params: MPCParameters,
        limits: VehicleLimits,
        n_agents: int,
        problems: ProblemCache | None = None,
    ):
        self.index = index
        self.goal = np.asarray(goal, dtype=float)
        self.params, self.limits = params, limits
        self.n_agents = n_agents
        self.problems = problems or ProblemCache(params, limits, n_agents)
        self.u_prev = np.zeros(6)
        self._state = np.zeros(6)
        self._shift = np.zeros(3)
        self._moves = np.zeros((params.N_c, 6))
        self._warm: np.ndarray | None = None
        self._shared = np.zeros((params.horizon, 3))
        self.compute_time_s = 0.0
        self.failures = 0
        self.fell_back = False
        self.relaxed = False

    @property
    def moves(self) -> np.ndarray:
        """(N_c, 6) the current iterate of the agent's moves."""
        return self._moves

    @property
    def state(self) -> np.ndarray:
        """(6,) the state measured at the start of the step."""
        return self._state

    @property
    def warm(self) -> np.ndarray | None:
        """(N_c, 6) the initial guess of the next solve (the last solution), or None."""
        return self._warm

    @property
    def shared(self) -> np.ndarray:
        """(H, 3) the positions of the agent's last message."""
        return self._shared

    @property
    def shift(self) -> np.ndarray:
        """(3,) how far the agent sees its neighbours shifted this step (right-hand rule)."""
        return self._shift

    def begin_step(
        self,
        state: np.ndarray,
        positions: np.ndarray | None = None,
        shift: np.ndarray | None = None,
    ) -> PredictionMessage:
        """Takes the agent's own measured (6,) state; returns its iteration-0 message (with
        the (H, 3) ``positions`` a team predicted for it in one batch, if given, and the (3,)
        right-hand ``shift`` a team computed for it, the same numbers)."""
        self._state = np.asarray(state, dtype=float)
        if shift is None:
            shift = self.params.right_hand * formulation.left_unit(self._state[:3], self.goal)
        self._shift = shift
        self._moves = np.tile(self.u_prev, (self.params.N_c, 1))
        self.compute_time_s = 0.0
        self.failures = 0
        self.fell_back = False
        self.relaxed = False
        return self.message(positions)

    def request(self, inbox: list[PredictionMessage]) -> AgentRequest:
        """The agent's problem given the latest messages of (at least) the neighbours within
        the pruning radius. In a team of up to SLOT_CAP + 1 agents each team-mate has its
        own slot, in sender order (unused slots inactive)."""
        p = self.params
        planes = safe_parameters.half_planes(p)
        others = [m for m in inbox if m.sender != self.index]
        shared = np.array([m.positions for m in others]) if others else np.zeros((0, p.N_D, 3))
        seen, yaw = self.view(shared)
        rows, active = None, None
        if self.n_agents - 1 <= SLOT_CAP:
            rows = np.zeros((self.n_agents - 1, p.N_D, 7 if planes else 3))
            active = np.zeros(self.n_agents - 1)
            for m, row in zip(others, seen, strict=True):
                slot = m.sender - (m.sender > self.index)
                rows[slot], active[slot] = row, 1.0
        elif others:
            rows = seen
        if rows is not None and not len(rows):
            rows, active = None, None
        return AgentRequest(self._state, self.goal, self.u_prev, rows, active, self._warm, yaw)

    def view(self, positions: np.ndarray) -> tuple[np.ndarray, float]:
        """What the agent's problem takes of its neighbours' (k, >= N_D, 3) shared positions,
        and its yaw-rate weight.

        Returns:
            The rows: the positions shifted by the right-hand rule (with half-plane
            separation each followed by the plane between it and the agent's own last
            message, tilted by the rule only for the pairs closing in: (k, N_D, 7)); and w_R,i
            (``safe_parameters.yaw_weight``: in formation where a neighbour holds its distance
            and none closes in).
        """
        p = self.params
        positions = np.asarray(positions, dtype=float)[:, : p.N_D]
        change = formulation.distance_change(self._shared, positions, p)
        closes = change < 0
        formation = bool((change == 0).any() and not closes.any())
        yaw = safe_parameters.yaw_weight(p, formation=formation)
        seen = positions + self._shift
        if safe_parameters.half_planes(p):
            planes = formulation.separation_planes(self._shared, positions, p)
            return np.concatenate([seen, planes], axis=-1), yaw
        return seen, yaw

    def solve(self, request: AgentRequest) -> AgentSolution:
        """Solves a request alone (the per-agent path; a team may batch them instead)."""
        k = 0 if request.neighbours is None else len(request.neighbours)
        return self.problems.get(k).solve(
            request.state,
            request.goal,
            request.u_prev,
            request.neighbours,
            request.warm,
            request.active,
            request.yaw_weight if self.problems.get(k).levelling else None,
        )

    def conclude(self, sol: AgentSolution) -> float:
        """Takes the solution of this iteration's problem; returns K_i."""
        p = self.params
        self.compute_time_s += sol.outcome.time_s
        self.relaxed = sol.outcome.success and sol.outcome.violation > RELAXED_M
        if sol.outcome.success:
            moves_star = sol.moves
            self._warm = sol.moves
        else:
            self.failures += 1
            self.fell_back = True
            fallback = formulation.safe_fallback(self.u_prev, p, self.limits)
            moves_star = np.tile(fallback, (p.N_c, 1))
            self._warm = None
        moves_new = p.w_i * moves_star + (1.0 - p.w_i) * self._moves
        k_i = float(np.max(np.abs(moves_new - self._moves)))
        self._moves = moves_new
        return k_i

    def settle(
        self, moves: np.ndarray, warm: np.ndarray | None, time_s: float, relaxed: bool
    ) -> None:
        """What :meth:`conclude` keeps, where a team computed it for all its agents at once:
        the new (N_c, 6) iterate, the next warm start (None: the solve failed and the safe
        fallback was taken), the solve's time [s] and whether its slack was used."""
        self.compute_time_s += time_s
        self.relaxed = relaxed
        if warm is None:
            self.failures += 1
            self.fell_back = True
        self._warm = warm
        self._moves = moves

    def keep(
        self,
        state: np.ndarray,
        shift: np.ndarray,
        shared: np.ndarray,
        moves: np.ndarray,
        warm: np.ndarray | None,
        compute_time_s: float,
        failures: int,
        fell_back: bool,
        relaxed: bool,
    ) -> None:
        """Takes the agent's step so far as a team computed it for all its agents at once:
        what :meth:`begin_step` (the (6,) state, the (3,) right-hand shift), :meth:`message`
        (the (H, 3) positions last shared) and :meth:`settle` (the (N_c, 6) iterate, the warm
        start or None, the step's compute time [s], failures, fallback and relaxed solve)
        would have kept."""
        self._state, self._shift, self._shared = state, shift, shared
        self._moves, self._warm = moves, warm
        self.compute_time_s, self.failures = compute_time_s, failures
        self.fell_back, self.relaxed = fell_back, relaxed

    def iterate(self, inbox: list[PredictionMessage]) -> float:
        """One Jacobi iteration on its own: request, solve, conclude; returns K_i."""
        return self.conclude(self.solve(self.request(inbox)))

    def message(self, positions: np.ndarray | None = None) -> PredictionMessage:
        """The positions predicted under the agent's current iterate of its moves (or the
        (H, 3) ``positions`` a team computed for that iterate in one batch)."""
        if positions is None:
            positions = formulation.predict_positions(
                self._state[None], self._moves[None], self.params
            )[0]
        self._shared = positions
        return PredictionMessage(sender=self.index, positions=positions)

    def commit(self) -> np.ndarray:
        """Ends the step: the first move of the current iterate becomes the applied input."""
        self.u_prev = self._moves[0].copy()
        return self.u_prev


def _can_matter(
    rows: np.ndarray, paths: np.ndarray, reach: np.ndarray, params: MPCParameters
) -> np.ndarray:
    """(M,) whether some move within ``reach`` [m] (M,) of the (M, N_D, 3) paths can enter the
    collision term or the half-plane of each (M, N_D, 7) row: the others are zero, or hold,
    for every such move."""
    nd = params.N_D
    plane = np.einsum("mkc,mkc->mk", rows[..., 3:6], paths[:, :nd]) - rows[..., 6]
    near = np.linalg.norm(rows[..., :3] - paths[:, :nd], axis=-1) < params.D_eff + reach[:, None]
    return ((plane < reach[:, None]) | near).any(axis=1)


@dataclass
class _TeamIterates:
    """What the compiled path keeps of every agent through a step, as arrays over the team
    (each agent's :class:`DistributedAgent` fields of the same names, written into it when
    the step ends): the moves (n, N_c, 6), the warm starts (n, N_c, 6) where ``has_warm``
    (n,), the compute time [s], failures, fallbacks and relaxed solves (n,) of the step."""

    moves: np.ndarray
    warm: np.ndarray
    has_warm: np.ndarray
    compute_time_s: np.ndarray
    failures: np.ndarray
    fell_back: np.ndarray
    relaxed: np.ndarray

    @classmethod
    def start(cls, n: int, n_c: int) -> _TeamIterates:
        """Before the first step: no warm start."""
        flags = [np.zeros(n, dtype=bool) for _ in range(3)]
        moves, warm = np.zeros((n, n_c, 6)), np.zeros((n, n_c, 6))
        return cls(moves, warm, flags[0], np.zeros(n), np.zeros(n, int), flags[1], flags[2])


class DistributedMPC:
    """Runs the agents' Jacobi iteration each control step.

    Where the compiled solver is used (``Solver.NATIVE``, or ``AUTO`` with N_c = 1 and a C
    compiler), the agents' independent problems of one iteration are solved in one batch
    spread over the cores, and their messages predicted in one call; an agent whose
    Gauss-Newton solve does not converge is finished by IPOPT, as on the per-agent path.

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
        goals = np.asarray(goals, dtype=float)
        self.params, self.limits = params, limits
        n = len(goals)
        self.native = gauss_newton_native.team_solver(params, solver)
        per_agent = Solver.IPOPT if self.native is not None else solver
        self.problems = ProblemCache(params, limits, n, solver_options, per_agent)
        if self.native is not None and n - 1 <= SLOT_CAP:
            self.problems.get(n - 1)  # the reference for unconverged solves, built up front
        self.agents = [
            DistributedAgent(i, goals[i], params, limits, n, self.problems) for i in range(n)
        ]
        self.radius = neighbours.pruning_radius(params, limits)
        if self.native is not None:
            neighbours.screen_library()  # built with the solver, not in the first step
        self._goals = goals
        self._team: tuple[np.ndarray, ...] = ()
        self._positions = np.zeros((n, params.horizon, 3))
        """(n, H, 3) the team's last messages, as predicted in one batch (compiled path)."""
        self._reach = np.zeros(n)
        """(n,) each agent's ``neighbours.move_box_reach`` at its pitch this step [m]."""
        self._shift = np.zeros((n, 3))
        """(n, 3) each agent's right-hand shift this step [m] (compiled path)."""
        self._iterates = _TeamIterates.start(n, params.N_c)
        """The agents' iterates and counts through a step (compiled path)."""
        self._rows_out = np.empty((0, params.N_D, 7))
        """Where the team's pair rows are written (``neighbours.pair_rows``' ``out``)."""

    def _iterate_team(
        self, offsets: np.ndarray, indices: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One Jacobi iteration of the whole team on the compiled path: every agent's problem
        in one batch (IPOPT finishing those that did not converge), then every agent's
        conclusion in numpy over the team (:meth:`DistributedAgent.conclude`'s arithmetic,
        element by element: the same numbers), kept in the team's arrays
        (:class:`_TeamIterates`) until the step ends.

        Args:
            offsets, indices: the neighbour lists, flat: agent i's are
                ``indices[offsets[i]:offsets[i + 1]]``.

        Returns:
            (n,) K_i and (n,) each agent's solve time [s].
        """
        agents, p, team = self.agents, self.params, self._iterates
        rows, yaw = self._team_views(self._positions, offsets, indices)
        guess = np.where(team.has_warm[:, None], team.warm[:, 0], self._team[1])
        states, u_prev, lb, ub = self._team
        batch = self.native.solve(states, self._goals, u_prev, lb, ub, guess, rows, yaw)
        x, success = batch.x.copy(), batch.success.copy()
        time_s, violation = batch.time_s.copy(), batch.violation.copy()
        for i in np.flatnonzero(~batch.success):
            near = indices[offsets[i] : offsets[i + 1]]
            self._share_with(agents[i])
            inbox = [PredictionMessage(int(j), self._positions[j]) for j in near]
            sol = self._finish(agents[i].request(inbox), batch.x[i], batch.time_s[i])
            x[i], success[i] = sol.moves[0], sol.outcome.success
            time_s[i], violation[i] = sol.outcome.time_s, sol.outcome.violation
        fallback = formulation.safe_fallback(u_prev, p, self.limits)
        star = np.where(success[:, None], x, fallback)[:, None, :]  # (n, N_c = 1, 6)
        before = team.moves
        after = p.w_i * star + (1.0 - p.w_i) * before
        k = np.max(np.abs(after - before), axis=(1, 2))
        team.compute_time_s += time_s
        team.relaxed = success & (violation > RELAXED_M)
        team.failures += ~success
        team.fell_back |= ~success
        team.warm, team.has_warm = star, success
        team.moves = after
        return k, time_s

    def _share_with(self, a: DistributedAgent) -> None:
        """Writes what the team's arrays hold of agent ``a`` into it (its step so far)."""
        it, i = self._iterates, a.index
        a.keep(
            self._team[0][i],
            self._shift[i],
            self._positions[i],
            it.moves[i],
            it.warm[i] if it.has_warm[i] else None,
            float(it.compute_time_s[i]),
            int(it.failures[i]),
            bool(it.fell_back[i]),
            bool(it.relaxed[i]),
        )

    def _team_views(
        self, shared: np.ndarray, offsets: np.ndarray, indices: np.ndarray
    ) -> tuple[gauss_newton_native.PackedRows, np.ndarray]:
        """Every agent's :meth:`DistributedAgent.view` in one pass over all its pairs (the
        same numbers). With half-plane separation an agent keeps only the planes some move of
        its box can reach from its last shared path (``neighbours.move_box_reach``): the
        others hold for every move, so leaving them out changes nothing. The pairs are
        screened, gathered and the planes of those that pass built, in compiled C
        (``neighbours.screen_pairs``, ``gather_pairs``, ``pair_rows``): in a crowd most of the pairs
        within the pruning radius are left out, and numpy's temporaries for all of them cost
        more than the agents' solves.

        Args:
            shared: (n, H, 3) every agent's last message.
            offsets, indices: each agent's neighbours, flat (:meth:`_iterate_team`).

        Returns:
            Every agent's rows, packed agent after agent (with half-planes a view of the team's
            buffer, overwritten by the next iteration's views: copy what must outlive it), and
            (n,) the yaw-rate weights w_R,i.
        """
        p, n = self.params, len(self.agents)
        nd = p.N_D
        counts = np.diff(offsets)
        mine = np.repeat(np.arange(n), counts)
        theirs = indices
        shift = self._shift
        planes = safe_parameters.half_planes(p)
        # A plane can matter only if c = n'(X_i - X_j) / 2 - D_s / 2 >= |X_i - X_j| / 2 -
        # right_hand - D_s / 2 comes below the reach, the collision term only within
        # D_eff + right_hand + reach: the other pairs are left out before their planes are built.
        reach = self._reach
        d_s = safe_parameters.separation_distance(p)
        radius = np.maximum(d_s + 2.0 * (reach + p.right_hand), p.D_eff + p.right_hand + reach)
        change, close = neighbours.screen_pairs(
            shared, mine, theirs, radius if planes else np.full(n, np.inf), p
        )
        holding, closes, at, near, near_change = neighbours.gather_pairs(
            offsets, theirs, change, close
        )
        formation = holding & ~closes
        yaw = np.where(
            formation,
            safe_parameters.yaw_weight(p, formation=True),
            safe_parameters.yaw_weight(p, formation=False),
        )
        if not planes:
            rows = shared[theirs, :nd] + shift[mine][:, None, :]
            return gauss_newton_native.PackedRows(rows, counts), yaw
        if len(self._rows_out) < len(at):  # kept from iteration to iteration, grown as needed
            self._rows_out = np.empty((int(1.25 * len(at)), nd, 7))
        rows, keep = neighbours.pair_rows(
            shared, at, near, near_change, shift, reach, p, self._rows_out
        )
        return gauss_newton_native.PackedRows(rows, np.bincount(at[keep], minlength=n)), yaw

    def _finish(self, r: AgentRequest, start: np.ndarray, spent_s: float) -> AgentSolution:
        """IPOPT finishes a compiled solve that did not converge, from its last iterate. In a
        large team (no fixed slots) its problem gets only the neighbours the move box can
        reach from there (``neighbours.move_box_reach`` at its pitch), so it stays small."""
        rows = r.neighbours
        reach = neighbours.move_box_reach(self.params, self.limits, r.state[4])
        if r.active is None and rows is not None and np.isfinite(reach):
            path = self.native.predict(r.state[None], start[None])[0]
            if safe_parameters.half_planes(self.params):
                nd = self.params.N_D
                paths = np.broadcast_to(path[:nd], rows.shape[:-1] + (3,))
                rows = rows[_can_matter(rows, paths, np.full(len(rows), reach), self.params)]
            else:
                rows = rows[neighbours.reachable(path, rows, self.params.D_eff + reach)]
            rows = rows if len(rows) else None
        k = 0 if rows is None else len(rows)
        problem = self.problems.get(k)
        yaw = r.yaw_weight if problem.levelling else None
        return problem.refine(r.state, r.goal, r.u_prev, rows, start, r.active, spent_s, yaw)

    def _begin_team(self, state: np.ndarray) -> None:
        """The compiled path's start of a step: every agent's :meth:`DistributedAgent.
        begin_step` in the team's arrays (the same numbers; written into the agents when the
        step ends) and its iteration-0 messages predicted in one batch."""
        p, n = self.params, len(self.agents)
        u_prev = np.array([a.u_prev for a in self.agents])
        lb, ub = formulation.move_bounds(u_prev, p, self.limits)
        self._team = (state, u_prev, lb, ub)  # what the batches of this step share
        self._reach = np.array([neighbours.move_box_reach(p, self.limits, t) for t in state[:, 4]])
        self._positions = self.native.predict(state, u_prev)
        self._shift = p.right_hand * formulation.left_unit(state[:, :3], self._goals)
        team = self._iterates
        team.moves = np.repeat(u_prev[:, None, :], p.N_c, axis=1)
        team.compute_time_s = np.zeros(n)
        team.failures = np.zeros(n, dtype=int)
        team.fell_back = np.zeros(n, dtype=bool)
        team.relaxed = np.zeros(n, dtype=bool)

    def _step_team(self, state: np.ndarray, t0: float) -> ControllerStep:
        """:meth:`step` on the compiled path: the team's arrays through the iterations, the
        agents written once at the end."""
        p = self.params
        self._begin_team(state)
        k = np.full(len(self.agents), p.K_i)
        iteration = 0
        solve_times = []
        while np.max(k) > p.eps and iteration < p.P_max:
            offsets, indices = neighbours.neighbour_arrays(self._positions[:, 0], self.radius)
            k, times = self._iterate_team(offsets, indices)
            solve_times.append(times)
            self._positions = self.native.predict(state, self._iterates.moves[:, 0])
            iteration += 1
        u = np.empty((len(self.agents), 6))
        for a in self.agents:
            self._share_with(a)
            u[a.index] = a.commit()
        times = np.concatenate(solve_times) if solve_times else np.zeros(0)
        return self._outcome(u, self._positions, t0, iteration, times)

    def _outcome(
        self,
        u: np.ndarray,
        predictions: np.ndarray,
        t0: float,
        iterations: int,
        solve_times: np.ndarray | list[float],
    ) -> ControllerStep:
        """The step's :class:`ControllerStep` from what every agent holds once it has
        committed (either path): the inputs, the last predictions, the start of the step
        (``time.perf_counter``), the iterations and every agent solve's time [s]."""
        agents = self.agents
        return ControllerStep(
            u=u,
            predictions=predictions,
            solve_time_s=time.perf_counter() - t0,
            agent_time_max_s=max(a.compute_time_s for a in agents),
            iterations=iterations,
            failures=sum(a.failures for a in agents),
            fallback=np.array([a.fell_back for a in agents]),
            relaxed=int(any(a.relaxed for a in agents)),
            agent_solve_median_s=float(np.median(solve_times)) if len(solve_times) else None,
        )

    def prepare(self, realtime: bool = True) -> None:
        """Before a run on the wall clock (vehicles behind MAVLink): every agent problem and
        its IPOPT solver built now, and each IPOPT hand-over held to REALTIME_SOLVE_SHARE of
        T_c, so that no step spends seconds while the vehicles fly on their last setpoints
        (a hand-over out of time counts as a failed solve: that agent brakes within the rate
        bound). ``realtime=False`` only builds."""
        self.problems.prepare(self.params.T_c * REALTIME_SOLVE_SHARE if realtime else None)

    @property
    def reference_solves(self) -> int:
        """Agent solves the fast solver did not converge on and handed to IPOPT (all agents,
        all steps; the run summary's ``reference_solves``)."""
        return self.problems.reference_solves

    def step(self, state: np.ndarray) -> ControllerStep:
        """One control step from the measured (n, 6) states."""
        t0 = time.perf_counter()
        state = np.asarray(state, dtype=float)
        if self.native is not None:
            return self._step_team(state, t0)
        p = self.params
        inbox = [a.begin_step(state[a.index]) for a in self.agents]
        k = np.full(len(self.agents), p.K_i)
        iteration = 0
        solve_times = []
        while np.max(k) > p.eps and iteration < p.P_max:
            first = np.array([m.positions[0] for m in inbox])
            near = neighbours.neighbours_within(first, self.radius)
            solutions = [a.solve(a.request([inbox[j] for j in near[a.index]])) for a in self.agents]
            solve_times += [s.outcome.time_s for s in solutions]
            k = np.array([a.conclude(s) for a, s in zip(self.agents, solutions, strict=True)])
            inbox = [a.message() for a in self.agents]
            iteration += 1
        u = np.array([a.commit() for a in self.agents])
        predictions = np.array([m.positions for m in inbox])
        return self._outcome(u, predictions, t0, iteration, solve_times)
