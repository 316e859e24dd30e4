"""One agent's own MPC problem (distributed and decentralized MPC), built once.

minimise   sum_k T_i + w_u ||Delta u_i||^2 + G_D      (eq. 18; G_D absent with no neighbours)
subject to |u| <= u_max, |Delta u| <= du_max

With :class:`controllers.mpc.safe_parameters.SafeMPCParameters` the cost also carries the
levelling terms (w_att on roll and pitch, w_omega on the body rates) and the pitch guard
(w_theta on a predicted |pitch| beyond theta_max), and with half-plane
separation G_D is joined by the hard constraints n_jk' X_k >= b_jk, each with a slack
s >= 0 priced w_slack per metre (an exact penalty: used only where no input meets them).

The problem sees only the agent's own state, goal and previous input, plus the positions its
neighbours shared (held fixed during the solve).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controllers import kinematics
from controllers.mpc import formulation, safe_parameters
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers.gauss_newton import BoxGaussNewton
from controllers.solvers.nlp import NlpSolver, SolveOutcome, Solver


@dataclass(frozen=True)
class _Solvers:
    """The solvers of one cost: the Python Gauss-Newton (or None), the objective, IPOPT."""

    fast: BoxGaussNewton | None
    objective: ca.Function
    reference: NlpSolver


def _build_solvers(
    w: ca.SX,
    p: ca.SX,
    xs: ca.SX,
    g: ca.SX | None,
    slack_cost: ca.SX | None,
    fast: bool,
    options: dict | None,
    *residuals: ca.SX,
) -> _Solvers:
    """The solvers of the cost ||r||^2 (r: the residuals stacked), plus the slacks' price."""
    r = ca.vertcat(*residuals)
    f = ca.sumsqr(r) if slack_cost is None else ca.sumsqr(r) + slack_cost
    return _Solvers(
        BoxGaussNewton("agent", w, p, r) if fast else None,
        ca.Function("objective", [w, p], [ca.sumsqr(r)]),
        NlpSolver("agent", xs, p, f, g, options),
    )


def _pitch_reach(params: MPCParameters, limits: VehicleLimits) -> float:
    """The most the pitch can change over the look-ahead [rad]: theta' = Q cos(phi) - R sin(phi)
    is at most sqrt(2) omega_max, over H steps of T_c (each RK4 stage within that bound)."""
    return float(np.sqrt(2.0) * limits.omega_max * params.horizon * params.T_c)


@dataclass(frozen=True)
class AgentSolution:
    """Moves (N_c, 6) and the solver's outcome."""

    moves: np.ndarray
    outcome: SolveOutcome


class AgentProblem:
    """The NLP of one agent with ``n_neighbours`` neighbour slots.

    The cost is one residual vector r, ||r||^2 = T_i + w_u ||Delta u||^2 + G_D, solved by the
    projected Gauss-Newton solver (N_c = 1, box bounds only) or by IPOPT on ||r||^2 (the
    reference, any N_c). Where Gauss-Newton does not converge, IPOPT solves the same problem
    from the same guess (counted in ``reference_solves``). ``solver_options`` go to
    ``casadi.nlpsol`` over
    :data:`controllers.solvers.nlp.IPOPT_OPTIONS`.

    Parameter vector: [x0 (6), goal (3), u_prev (6), neighbours (K x 3 N_D), active (K)],
    then with the levelling terms sqrt(w_R,i), the agent's yaw-rate weight of this step;
    with half-plane separation each neighbour's row holds, per step, its position and then
    its plane (K x 7 N_D), and IPOPT's decision vector carries one slack per plane after the
    moves.
    """

    def __init__(
        self,
        params: MPCParameters,
        limits: VehicleLimits,
        n_neighbours: int,
        solver_options: dict | None = None,
        solver: Solver = Solver.AUTO,
    ):
        self.params, self.limits, self.n_neighbours = params, limits, n_neighbours
        nk = n_neighbours
        self.half_planes = planes = safe_parameters.half_planes(params)
        self.row = 7 if planes else 3
        w = ca.SX.sym("u", kinematics.NU * params.N_c)
        x0 = ca.SX.sym("x0", kinematics.NX)
        goal = ca.SX.sym("goal", 3)
        u_prev = ca.SX.sym("u_prev", kinematics.NU)
        others = ca.SX.sym("others", nk, self.row * params.N_D)
        active = ca.SX.sym("active", nk)
        moves = [w[6 * j : 6 * j + 6] for j in range(params.N_c)]
        states = formulation.predict(x0, moves, params)
        r = [
            formulation.tracking_residual(states, goal, params),
            formulation.smoothness_residual(moves, u_prev, params),
        ]
        w_att = safe_parameters.attitude_weight(params)
        w_omega = safe_parameters.rate_weight(params)
        self.levelling = w_att > 0.0 or w_omega > 0.0
        sqrt_w_R = ca.SX.sym("sqrt_w_R", int(self.levelling))
        if w_att > 0.0:
            r.append(formulation.attitude_residual(states, w_att, params))
        if self.levelling:
            r.append(formulation.rate_residual(moves, w_omega, sqrt_w_R))
        nd = params.N_D
        seen = others
        if planes:
            seen = ca.horzcat(*[others[:, 7 * k : 7 * k + 3] for k in range(nd)])
            plane_rows = ca.horzcat(*[others[:, 7 * k + 3 : 7 * k + 7] for k in range(nd)])
        if nk:
            r.append(formulation.collision_residual(states, seen, active, params))
        theta_max, w_theta = safe_parameters.pitch_guard(params)
        guard = formulation.pitch_guard_residual(states, theta_max, w_theta) if w_theta else None
        # The guard is zero over the whole look-ahead for an agent whose pitch cannot reach
        # theta_max within it; such an agent solves the problem without it (the same problem,
        # and the same arithmetic as without the guard), the others the one with it.
        self._guard_from = theta_max - _pitch_reach(params, limits)
        r = ca.vertcat(*r)
        g = formulation.rate_constraints(moves)
        p = ca.vertcat(x0, goal, u_prev, ca.vec(others), active, sqrt_w_R)
        self._lbg, self._ubg = formulation.rate_bounds(params, limits)
        self.n_slack = nk * params.N_D if planes else 0
        slack = ca.SX.sym("s", self.n_slack)
        self._separation = None
        if self.n_slack:
            c = formulation.half_plane_constraints(states, plane_rows, active, nd)
            self._separation = ca.Function("separation", [w, p], [c])
            g = g + [c + slack]
            self._lbg = np.concatenate([self._lbg, np.zeros(self.n_slack)])
            self._ubg = np.concatenate([self._ubg, np.full(self.n_slack, np.inf)])
        if solver in (Solver.AUTO, Solver.NATIVE):
            # NATIVE batches a team's agents (solvers.gauss_newton_native); alone, an agent solves
            # with the same algorithm in Python.
            solver = Solver.GAUSS_NEWTON if params.N_c == 1 else Solver.IPOPT
        if solver is Solver.GAUSS_NEWTON and self.n_slack:
            solver = Solver.IPOPT  # the Python Gauss-Newton takes box bounds only
        if solver is Solver.GAUSS_NEWTON and g:
            raise ValueError(
                "the Gauss-Newton solver takes box bounds only: N_c must be 1, got "
                f"{params.N_c!r} (use the IPOPT solver)"
            )
        g = ca.vertcat(*g) if g else None
        xs = ca.vertcat(w, slack)

        slack_cost = params.w_slack * ca.sum1(slack) if self.n_slack else None
        fast = solver is Solver.GAUSS_NEWTON
        build = functools.partial(_build_solvers, w, p, xs, g, slack_cost, fast, solver_options)
        self._plain = build(r)
        # Not a closure over self: a problem given up by its team must not live on in a
        # reference cycle (its IPOPT solvers are 20 to 50 MiB each).
        self._guarded_build = None if guard is None else functools.partial(build, r, guard)
        self._guarded: _Solvers | None = None
        self.solver = solver
        self.reference_solves = 0
        """Solves where the fast solver did not converge and IPOPT took over."""

    def build(self) -> None:
        """Builds its IPOPT solver now rather than at its first solve (the one without the
        pitch guard: the guarded one is built when an agent first comes near theta_max)."""
        self._plain.reference.build()

    @property
    def solvers_built(self) -> int:
        """IPOPT solvers built (0 to 2: without the pitch guard and with it)."""
        return sum(v is not None and v.reference.built for v in (self._plain, self._guarded))

    def _solvers(self, x0: np.ndarray) -> _Solvers:
        """The solvers for an agent at state x0: with the pitch guard where its pitch can
        reach theta_max within the look-ahead."""
        if self._guarded_build is None or abs(x0[4]) < self._guard_from:
            return self._plain
        if self._guarded is None:
            self._guarded = self._guarded_build()
        return self._guarded

    def _parameter_vector(
        self, x0, goal, u_prev, neighbours, active=None, yaw_weight=None
    ) -> np.ndarray:
        p, nk = self.params, self.n_neighbours
        others = np.zeros((nk, self.row * p.N_D))
        flags = np.zeros(nk)
        if neighbours is not None and len(neighbours):
            k = len(neighbours)
            if k > nk:
                raise ValueError(f"{k} neighbours given, the problem has {nk} slots")
            others[:k] = np.asarray(neighbours)[:, : p.N_D].reshape(k, -1)
            flags[:k] = 1.0 if active is None else np.asarray(active, dtype=float)
        if yaw_weight is None:
            yaw_weight = safe_parameters.yaw_weight(p, formation=False)
        sqrt_w_R = [np.sqrt(yaw_weight)] if self.levelling else []
        return np.concatenate([x0, goal, u_prev, others.ravel(order="F"), flags, sqrt_w_R])

    def cost(
        self,
        x0: np.ndarray,
        goal: np.ndarray,
        u_prev: np.ndarray,
        neighbours: np.ndarray | None,
        moves: np.ndarray,
    ) -> float:
        """The objective ||r||^2 at the given (N_c, 6) moves (arguments as in :meth:`solve`)."""
        pv = self._parameter_vector(x0, goal, u_prev, neighbours)
        return float(self._solvers(x0).objective(np.ravel(moves), pv))

    def solve(
        self,
        x0: np.ndarray,
        goal: np.ndarray,
        u_prev: np.ndarray,
        neighbours: np.ndarray | None = None,
        warm: np.ndarray | None = None,
        active: np.ndarray | None = None,
        yaw_weight: float | None = None,
    ) -> AgentSolution:
        """Solves the agent's problem.

        Args:
            x0: (6,) the agent's state.
            goal: (3,) its destination, ENU [m].
            u_prev: (6,) its previous applied input.
            neighbours: (k, N_D, 3) positions shared by k <= n_neighbours neighbours (already
                shifted by the right-hand rule); unused slots are inactive.
            warm: (N_c, 6) initial guess (default: u_prev held).
            active: (k,) 0/1 flags for the k neighbours given (default: all 1); a 0 row takes
                no part in the cost.
            yaw_weight: w_R,i on the yaw rate [s^2/rad^2] (default w_omega; with levelling
                terms only, ``safe_parameters.yaw_weight``).
        """
        p = self.params
        pv = self._parameter_vector(x0, goal, u_prev, neighbours, active, yaw_weight)
        lbx, ubx = formulation.move_bounds(u_prev, p, self.limits)
        guess = np.tile(u_prev, p.N_c) if warm is None else np.ravel(warm)
        guess = np.clip(guess, lbx, ubx)
        solvers = self._solvers(x0)
        if solvers.fast is None:
            out = self._solve_reference(solvers.reference, guess, pv, lbx, ubx)
            return AgentSolution(moves=out.x.reshape(p.N_c, 6), outcome=out)
        out = solvers.fast.solve(guess, pv, lbx, ubx)
        if out.success:
            return AgentSolution(moves=out.x.reshape(p.N_c, 6), outcome=out)
        return self.refine(
            x0, goal, u_prev, neighbours, out.x, active, spent_s=out.time_s, yaw_weight=yaw_weight
        )

    def refine(
        self,
        x0: np.ndarray,
        goal: np.ndarray,
        u_prev: np.ndarray,
        neighbours: np.ndarray | None,
        start: np.ndarray,
        active: np.ndarray | None = None,
        spent_s: float = 0.0,
        yaw_weight: float | None = None,
    ) -> AgentSolution:
        """IPOPT from ``start`` (the last iterate of a fast solver that did not converge);
        ``spent_s`` is added to the solve time. Counted in ``reference_solves``."""
        p = self.params
        pv = self._parameter_vector(x0, goal, u_prev, neighbours, active, yaw_weight)
        lbx, ubx = formulation.move_bounds(u_prev, p, self.limits)
        self.reference_solves += 1
        start = np.clip(np.ravel(start), lbx, ubx)
        out = self._solve_reference(self._solvers(x0).reference, start, pv, lbx, ubx)
        out = dataclasses.replace(out, time_s=out.time_s + spent_s)
        return AgentSolution(moves=out.x.reshape(p.N_c, 6), outcome=out)

    def _solve_reference(self, reference: NlpSolver, guess, pv, lbx, ubx):
        """IPOPT on the problem (with its slacks, started at the least that makes the guess
        feasible); the outcome's x holds the moves only, its violation the largest slack."""
        if not self.n_slack:
            return reference.solve(guess, pv, lbx, ubx, self._lbg, self._ubg)
        c = np.asarray(self._separation(guess, pv)).ravel()
        s0 = np.maximum(0.0, -c)
        lbs, ubs = np.zeros(self.n_slack), np.full(self.n_slack, np.inf)
        out = reference.solve(
            np.concatenate([guess, s0]),
            pv,
            np.concatenate([lbx, lbs]),
            np.concatenate([ubx, ubs]),
            self._lbg,
            self._ubg,
        )
        x = out.x[: len(guess)]
        violation = max(0.0, float(-np.min(np.asarray(self._separation(x, pv)))))
        return dataclasses.replace(out, x=x, violation=violation)

    def separation(self, neighbours: np.ndarray, moves: np.ndarray, x0, goal, u_prev):
        """(K N_D,) the half-plane constraint values c >= 0 at the given moves (arguments as
        in :meth:`solve`; inactive slots give 0)."""
        pv = self._parameter_vector(x0, goal, u_prev, neighbours)
        return np.asarray(self._separation(np.ravel(moves), pv)).ravel()
