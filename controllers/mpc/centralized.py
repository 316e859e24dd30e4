"""The paper's centralized MPC (Section III-A): one NLP over every agent's input.

minimise   sum_i sum_k T_i + w_u ||Delta u_i||^2                     (eq. 7)
subject to ||X_i,k - X_j,k|| >= D  for every pair i < j, k <= N_D    (eq. 13, hard)
           |u_i| <= u_max, |Delta u_i| <= du_max

The paper evaluates the collision constraint at the first prediction step (N_D = 1). With the
right-hand rule on (``right_hand > 0``), pair (i, j) keeps D_eff around the point shifted by
right_hand (left_i - left_j) / 2, antisymmetric in i and j, so the pair passes right side to
right side (the same rule the distributed agents apply one-sidedly).

Hard constraints can be infeasible: the rate bound may leave no input that restores D within N_D
steps once two UAVs are close. The step then solves the elastic version of the same problem --
each collision constraint gets a slack s >= 0, ||.||^2 >= D_eff^2 - s, paid for with
RELAX_WEIGHT * s -- which applies the input that violates D least, and counts it as relaxed.
Beyond EXACT_MAX_UAVS, where the compiled solver does not converge on the hard problem, it
solves the elastic one itself, on which it converges where on the hard problem it ran out of
iterations; a solution that needs no relaxation keeps the hard constraints and is not counted as
relaxed; after a relaxed step it tries the elastic problem first (docs/centralized.md, "The
elastic problem, compiled"). When that also fails, both are tried once more with a quasi-Newton
(L-BFGS, positive definite) Hessian from a guess that turns every UAV toward its goal -- with
the exact Hessian IPOPT can creep for its 200 iterations along the negative curvature that the
body-velocity box puts in the body rates, e.g. two UAVs swapping places along one axis -- and
only then is the safe fallback applied.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import casadi as ca
import numpy as np

from controllers import kinematics
from controllers.mpc import formulation
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers import native
from controllers.solvers.centralized_hessian import CentralizedHessian
from controllers.solvers.interior_point import InteriorPointSettings
from controllers.solvers.nlp import NlpSolver, SolveOutcome, Solver
from controllers.solvers.team_problem import TeamProblem, TeamStep
from controllers.step import ControllerStep

RELAX_WEIGHT = 1e5
"""Price of one m^2 of collision-constraint violation in the elastic problem."""
HELD_M2 = 1e-8
"""[m^2] An elastic solution that violates no collision row by more than this holds the hard
constraints, and the step is not counted as relaxed. It is the bound that the hard problem's
convergence test puts on a row's c - s (``InteriorPointSettings.tol``, with s > 0)."""
STRUCTURED_MIN_SIZE = 1000
"""With two UAVs or more, the structured Hessian replaces CasADi's automatic one from this
size on, in units of n (6 N_c)^2 H, the per-UAV second-order work (n UAVs, N_c moves, H
predicted steps); below it the callback's fixed cost dominates. Measured (median step,
kinematic closed loop): safe preset (N_c = 2, H = 7: size 1008 n) 1.1x faster on paper-2 to
1.6x on paper-5; paper preset (N_c = 1, H = 3: size 108 n) 0.84-0.95x, i.e. slower, on
paper-2, -3 and -5, and faster at n = 10 (size 1080; swap-10: 20.6 ms with CasADi's in one
bench, 15.7-16.4 ms with the structured one in two others on the same machine). A single UAV has
no pairs, and there CasADi's is faster (4.9 against 6.0 ms, safe preset, two A/B runs)."""


EXACT_MAX_UAVS = 20
"""Up to this many UAVs the compiled solver takes INTERIOR_POINT (the exact Hessian with
IPOPT's inertia correction) and IPOPT the exact Hessian first; beyond it LARGE_TEAM's
Gauss-Newton model where the exact one is not positive definite, and IPOPT its
limited-memory Hessian first. Measured with the exact Hessian (median step, `swap-N`, first
3-4 s): 10 UAVs 26 against IPOPT's 92 ms, 20 UAVs 121 against 564 ms (safe preset) and 7.0
against 41 ms (paper preset); 50 UAVs 10.7 against 7.4 s (safe) and 677 against 513 ms
(paper): there the crossing puts many collision constraints near activity at once while each
UAV's cost is strongly non-convex in its body rates (the Hessian's smallest eigenvalue about
-500 at 20 m from the goals), the inertia correction keeps the steps short, and the method
runs out of iterations on most steps. The paper cases (up to 20 UAVs) keep the exact
Hessian's local minima."""
NATIVE_MAX_UAVS = 50
"""Solver.AUTO takes the compiled solver up to this many UAVs (the largest team measured),
IPOPT alone beyond. Measured beyond EXACT_MAX_UAVS with LARGE_TEAM against IPOPT alone with
the exact Hessian first (median step, safe preset, docs/centralized.md "Beyond 20 UAVs"):
swap-30 215 against 1679 ms over the whole flight, swap-50 2.2 against 16.2 s over its first
3 s."""
INTERIOR_POINT = InteriorPointSettings()
"""The compiled solver's settings up to EXACT_MAX_UAVS (IPOPT's tolerance, 60 iterations
before IPOPT takes over)."""
LARGE_TEAM = InteriorPointSettings(gauss_newton=True, max_iter=200)
"""... and beyond it: the Gauss-Newton model where the exact Hessian is not positive definite
(docs/centralized.md, "Beyond 20 UAVs": in the crossing the steps take 70 to 190 iterations,
each a fifth of an IPOPT iteration's time)."""


PRUNE_MARGIN = 1e-3
"""Distance [m] a pair must clear beyond D_eff and the reach of both before its collision rows
are left out: it covers the solvers' tolerance on the rate rows (1e-8) many times over."""


def reach(lbx: np.ndarray, ubx: np.ndarray, params: MPCParameters, limits: VehicleLimits):
    """(n,) how far [m] each UAV's predicted position can move from its state by the last
    collision step N_D, for any moves within this step's box and rate bounds.

    RK4 moves a position by T_c times a weighted mean (weights summing to 1) of R v at its
    stages, R a rotation: at most T_c |v| per step. |v| is bounded component-wise by the first
    move's box (|u_prev| + du) and by du more per later move (the rate rows), within v_max.

    Args:
        lbx, ubx: (n 6 N_c,) the moves' box bounds (``formulation.move_bounds``).
    """
    N_c = params.N_c
    lb = np.asarray(lbx, dtype=float).reshape(-1, N_c, kinematics.NU)[:, 0, :3]
    ub = np.asarray(ubx, dtype=float).reshape(-1, N_c, kinematics.NU)[:, 0, :3]
    first = np.maximum(np.abs(lb), np.abs(ub))
    dv = limits.du_max(params.T_c)[:3]
    speed = np.stack(
        [np.linalg.norm(np.minimum(first + j * dv, limits.v_max), axis=1) for j in range(N_c)],
        axis=1,
    )  # (n, N_c) bound on |v| of each move
    held = [min(k, N_c - 1) for k in range(params.N_D)]
    return params.T_c * speed[:, held].sum(axis=1)


def pairs_that_can_meet(
    positions: np.ndarray,
    shift: np.ndarray,
    reach_m: np.ndarray,
    pairs: tuple[np.ndarray, np.ndarray],
    D_eff: float,
) -> np.ndarray:
    """Indices of the pairs whose collision constraint can be active within the look-ahead.

    Pair (i, j) keeps ||p_ik - p_jk - s_ij|| >= D_eff, s_ij = (shift_i - shift_j) / 2; each
    position moves by at most its reach, so a pair with ||p_i - p_j - s_ij|| > D_eff +
    reach_i + reach_j + PRUNE_MARGIN now keeps it at every step of every feasible input: its
    rows are inactive on the whole feasible set, and leaving them out changes no solution.

    Args:
        positions: (n, 3) positions now [m]; shift: (n, 3) right-hand offsets [m].
        reach_m: (n,) :func:`reach`; pairs: the (P,) first and second UAVs of each pair.

    Returns:
        (P',) increasing indices into the pairs.
    """
    i, j = pairs
    gap = np.linalg.norm(positions[i] - positions[j] - 0.5 * (shift[i] - shift[j]), axis=1)
    return np.flatnonzero(gap <= D_eff + reach_m[i] + reach_m[j] + PRUNE_MARGIN)


STRUCTURED_MAX_HORIZON_MOVES = 14
"""... and up to this H N_c: the generated C grows with it, and so does its one-time build
(measured with gcc -O2 here: 25 s for H = 7, N_c = 2; 56 s for H = 14, N_c = 1, the time
growing faster than H)."""


def _team_problem(
    n: int, params: MPCParameters, limits: VehicleLimits, solver: Solver
) -> TeamProblem | None:
    """The compiled problem for Solver.NATIVE (errors propagate) and Solver.AUTO (up to
    NATIVE_MAX_UAVS and STRUCTURED_MAX_HORIZON_MOVES, else, or without a compiler, None:
    IPOPT alone)."""
    if solver is Solver.NATIVE:
        return TeamProblem(n, params, limits)
    too_long = params.horizon * params.N_c > STRUCTURED_MAX_HORIZON_MOVES
    if solver is Solver.IPOPT or too_long or n > NATIVE_MAX_UAVS:
        return None
    try:
        return TeamProblem(n, params, limits)
    except native.CompilerError as e:
        warnings.warn(f"the compiled solver is unavailable, using IPOPT: {e}", stacklevel=3)
        return None


def _structured_hessian(
    n: int, params: MPCParameters, limits: VehicleLimits, n_rate: int
) -> CentralizedHessian | None:
    try:
        return CentralizedHessian(n, params, limits, n_rate)
    except native.CompilerError as e:
        warnings.warn(f"the compiled Hessian is unavailable, using CasADi's: {e}", stacklevel=3)
        return None


class CentralizedMPC:
    """One problem for all n UAVs, built once, warm-started every step.

    Args:
        goals: (n, 3) destinations, ENU [m].
        solver_options: options for ``casadi.nlpsol`` (IPOPT), over the quiet defaults.
        structured_hessian: True: IPOPT takes the Hessian of the Lagrangian from
            ``solvers.centralized_hessian`` (compiled per-UAV derivatives, the same matrix
            to rounding) where a C compiler works (else, with a warning, CasADi's). False:
            CasADi's automatic Hessian. None (default): the structured one from
            STRUCTURED_MIN_SIZE on, up to STRUCTURED_MAX_HORIZON_MOVES.
        solver: NATIVE: the compiled interior-point method first (beyond EXACT_MAX_UAVS with
            the LARGE_TEAM settings), IPOPT where it does not converge (needs a C compiler).
            IPOPT: IPOPT alone (the reference). AUTO (default): NATIVE up to NATIVE_MAX_UAVS
            and STRUCTURED_MAX_HORIZON_MOVES where a compiler works (else IPOPT; without a
            compiler with a warning).
        prune: True (default): the compiled solver gets the collision rows of the pairs that
            can come within D_eff in the look-ahead only (:func:`pairs_that_can_meet`).
            False: every pair's (the same solutions; for comparisons).
        quasi_newton_first: True: IPOPT solves the hard problem with its limited-memory
            Hessian first and with the exact one only where that fails. False: the exact
            one first. None (default): True beyond EXACT_MAX_UAVS UAVs.
    """

    def __init__(
        self,
        goals: np.ndarray,
        params: MPCParameters = MPCParameters(),
        limits: VehicleLimits = VehicleLimits(),
        solver_options: dict | None = None,
        structured_hessian: bool | None = None,
        solver: Solver = Solver.AUTO,
        prune: bool = True,
        quasi_newton_first: bool | None = None,
    ):
        if structured_hessian is not None and not isinstance(structured_hessian, bool):
            raise ValueError(
                f"structured_hessian must be True, False or None, got {structured_hessian!r}"
            )
        if quasi_newton_first is not None and not isinstance(quasi_newton_first, bool):
            raise ValueError(
                f"quasi_newton_first must be True, False or None, got {quasi_newton_first!r}"
            )
        if solver not in (Solver.AUTO, Solver.NATIVE, Solver.IPOPT):
            raise ValueError(
                f"solver must be Solver.AUTO, NATIVE or IPOPT for the centralized MPC, got "
                f"{solver!r}"
            )
        self.goals = np.asarray(goals, dtype=float)
        self.params, self.limits = params, limits
        n = self.n = len(self.goals)
        nm = kinematics.NU * params.N_c
        w = ca.SX.sym("u", n * nm)
        x0 = ca.SX.sym("x0", kinematics.NX, n)
        goal = ca.SX.sym("goal", 3, n)
        u_prev = ca.SX.sym("u_prev", kinematics.NU, n)
        shift = ca.SX.sym("shift", 3, n)
        f = 0
        g, lbg, ubg = [], [], []
        positions = []
        rate_lb, rate_ub = formulation.rate_bounds(params, limits)
        for i in range(n):
            moves = [w[i * nm + 6 * j : i * nm + 6 * j + 6] for j in range(params.N_c)]
            states = formulation.predict(x0[:, i], moves, params)
            f += ca.sumsqr(formulation.tracking_residual(states, goal[:, i], params))
            f += ca.sumsqr(formulation.smoothness_residual(moves, u_prev[:, i], params))
            g += formulation.rate_constraints(moves)
            lbg.append(rate_lb)
            ubg.append(rate_ub)
            positions.append([s[0:3] for s in states])
        self.pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        self._pair_index = (
            np.array([i for i, _ in self.pairs], dtype=int),
            np.array([j for _, j in self.pairs], dtype=int),
        )
        d2 = params.D_eff**2
        collide = []
        for i, j in self.pairs:
            s_ij = 0.5 * (shift[:, i] - shift[:, j])
            for k in range(params.N_D):
                collide.append(ca.sumsqr(positions[i][k] - positions[j][k] - s_ij))
        p = ca.vertcat(ca.vec(x0), ca.vec(goal), ca.vec(u_prev), ca.vec(shift))
        n_col = len(collide)
        self._lbg = np.concatenate([np.ravel(b) for b in lbg] + [np.full(n_col, d2)])
        self._ubg = np.concatenate([np.ravel(b) for b in ubg] + [np.full(n_col, np.inf)])
        slack = ca.SX.sym("s", n_col)
        g_elastic = ca.vertcat(*g, ca.vertcat(*collide) + slack) if n_col else ca.vertcat(*g)
        self.problem = (w, p, f, ca.vertcat(*g, *collide))
        """The hard problem's CasADi decision vector, parameters, objective and constraints."""
        elastic = (ca.vertcat(w, slack), p, f + RELAX_WEIGHT * ca.sum1(slack), g_elastic)
        n_rate = sum(int(r.numel()) for r in g)
        if structured_hessian is None:
            size = n * nm**2 * params.horizon
            compiles = params.horizon * params.N_c <= STRUCTURED_MAX_HORIZON_MOVES
            structured_hessian = n >= 2 and size >= STRUCTURED_MIN_SIZE and compiles
        self.hessian = None
        if structured_hessian:
            self.hessian = _structured_hessian(n, params, limits, n_rate)
        """The compiled structured Hessian IPOPT uses on the hard problem (None: CasADi's)."""
        elastic_hessian = None  # kept on self: CasADi does not own a Python callback
        if self.hessian is not None and n_col:
            elastic_hessian = CentralizedHessian(n, params, limits, n_rate, n_slack=n_col)
        self._elastic_hessian = elastic_hessian
        self._solvers = {}
        for name, exact in (("exact", True), ("bfgs", False)):
            options = dict(solver_options or {})
            if not exact:  # positive definite: no creeping along negative curvature
                options["ipopt.hessian_approximation"] = "limited-memory"
            hard_options, elastic_options = options, options
            if exact and self.hessian is not None:
                hard_options = dict(options, cache={"nlp_hess_l": self.hessian})
            if exact and elastic_hessian is not None:
                elastic_options = dict(options, cache={"nlp_hess_l": elastic_hessian})
            self._solvers[name] = (
                NlpSolver(f"centralized_{name}", *self.problem, hard_options),
                NlpSolver(f"centralized_{name}_elastic", *elastic, elastic_options),
            )
        self._n_slack = n_col
        self.team = _team_problem(n, params, limits, solver)
        """The compiled problem and solver (None: IPOPT alone)."""
        self.solver = Solver.IPOPT if self.team is None else Solver.NATIVE
        self.prune = prune
        """Whether the compiled solver leaves out the pairs :func:`pairs_that_can_meet` rules
        out (their rows are inactive on the whole feasible set)."""
        if quasi_newton_first is None:
            quasi_newton_first = n > EXACT_MAX_UAVS
        self.quasi_newton_first = quasi_newton_first
        """Whether IPOPT tries its limited-memory Hessian before the exact one."""
        self.reference_solves = 0
        """Hard problems the compiled solver did not converge on, handed to IPOPT."""
        self.u_prev = np.zeros((n, 6))
        self._warm: np.ndarray | None = None
        self._relaxed_last = False
        """Whether the last step was relaxed (beyond EXACT_MAX_UAVS the next one then tries
        the elastic problem first)."""

    def _solve_compiled(self, guess, pv, lbx, ubx, pairs=None) -> tuple[SolveOutcome, int]:
        """The compiled solver on the hard problem (with the collision rows of ``pairs`` only,
        those that can be active) and, beyond EXACT_MAX_UAVS where that does not converge, on
        its elastic version; beyond EXACT_MAX_UAVS after a relaxed step, the elastic version
        first and the hard problem only where it does not converge (docs/centralized.md, "The
        elastic problem, compiled"). Returns (outcome, relaxed 0/1): relaxed where the elastic
        solution violates a row by more than HELD_M2; the outcome unconverged where none
        converged (its time all the solves')."""
        problem = self.team.at(TeamStep.from_parameters(pv, self.n), pairs)
        large = self.n > EXACT_MAX_UAVS
        spent = 0.0
        if large and self._relaxed_last:
            out = problem.solve(guess, lbx, ubx, LARGE_TEAM, elastic=RELAX_WEIGHT)
            if out.success:
                return out, int(out.violation > HELD_M2)
            spent = out.time_s
        hard = problem.solve(guess, lbx, ubx, LARGE_TEAM if large else INTERIOR_POINT)
        hard = dataclasses.replace(hard, time_s=spent + hard.time_s)
        if hard.success or not large or spent:
            return hard, 0
        out = problem.solve(guess, lbx, ubx, LARGE_TEAM, elastic=RELAX_WEIGHT)
        out = dataclasses.replace(out, time_s=hard.time_s + out.time_s)
        return out, int(out.success and out.violation > HELD_M2)

    def _solve_hard(self, guess, pv, lbx, ubx, hessian, spent=0.0) -> SolveOutcome:
        """The hard problem with IPOPT, each Hessian of :meth:`_ipopt_order` in turn until one
        converges (``spent``: the time already spent on the step's problem [s])."""
        for name in self._ipopt_order(hessian):
            out = self._solvers[name][0].solve(guess, pv, lbx, ubx, self._lbg, self._ubg)
            spent += out.time_s
            if out.success:
                break
        return dataclasses.replace(out, time_s=spent)

    def _ipopt_order(self, hessian: str) -> tuple[str, ...]:
        """The IPOPT Hessians tried in turn on the hard problem: "bfgs" alone, or for
        "exact" the exact one and then the limited-memory one -- the other way round with
        :attr:`quasi_newton_first`."""
        if hessian != "exact":
            return (hessian,)
        return ("bfgs", "exact") if self.quasi_newton_first else ("exact", "bfgs")

    def _solve(self, guess, pv, lbx, ubx, hessian="exact", pairs=None):
        """The hard problem, then its elastic version if that fails: (outcome, relaxed 0/1).

        With the exact Hessian the compiled solver comes first (:meth:`_solve_compiled`,
        beyond EXACT_MAX_UAVS with the elastic problem after the hard one); what it does not
        converge on is handed to IPOPT. Where the exact Hessian's solves run out of
        iterations, the hard problem is solved once more with IPOPT's limited-memory Hessian
        (positive definite) before any constraint is relaxed: an exact-Hessian interior point
        can creep for hundreds of iterations along negative curvature (a wall flying abreast,
        no constraint near active) where the quasi-Newton one converges in ~20."""
        soft = self._solvers[hessian][1]
        spent = 0.0
        if self.team is not None and hessian == "exact":
            fast, relaxed = self._solve_compiled(guess, pv, lbx, ubx, pairs)
            if fast.success:
                return fast, relaxed
            self.reference_solves += 1
            spent = fast.time_s
        out = self._solve_hard(guess, pv, lbx, ubx, hessian, spent)
        if out.success or not self._n_slack:
            return out, 0
        z = np.zeros(self._n_slack)
        elastic = soft.solve(
            np.concatenate([guess, z]),
            pv,
            np.concatenate([lbx, z]),
            np.concatenate([ubx, np.full_like(z, np.inf)]),
            self._lbg,
            self._ubg,
        )
        x = elastic.x[: len(guess)]
        return dataclasses.replace(elastic, x=x, time_s=out.time_s + elastic.time_s), 1

    def _toward_goals(self, state, lbx, ubx):
        """A second initial guess: every UAV's linear velocity turned toward its goal (body
        frame), as far as the rate bound allows; body rates held. It moves IPOPT off the
        saddle at which a still, level team can start (the body-velocity box makes the cost
        non-convex in the body rates), where it otherwise runs out of iterations."""
        guess = np.tile(self.u_prev, (1, self.params.N_c)).reshape(self.n, self.params.N_c, 6)
        for i in range(self.n):
            d = self.goals[i] - state[i, :3]
            rot = kinematics.rotation_matrix(*state[i, 3:6])
            guess[i, :, :3] = rot.T @ d / max(float(np.linalg.norm(d)), 1e-9) * self.limits.v_max
        return np.clip(guess.ravel(), lbx, ubx)

    def prepare(self, realtime: bool = True) -> None:
        """Before a run on the wall clock: its IPOPT solvers built now rather than in the
        first step that hands a problem to them (0.3-0.5 s each). ``realtime`` is taken as
        :meth:`DistributedMPC.prepare` takes it; its solves are not bounded in time (a
        centralized step beyond 20 UAVs takes seconds, and a bound would only fail it)."""
        for solvers in self._solvers.values():
            for solver in solvers:
                solver.build()

    def step(self, state: np.ndarray) -> ControllerStep:
        """One control step from the measured (n, 6) states."""
        t0 = time.perf_counter()
        p, n = self.params, self.n
        bounds = [formulation.move_bounds(self.u_prev[i], p, self.limits) for i in range(n)]
        lbx = np.concatenate([b[0] for b in bounds])
        ubx = np.concatenate([b[1] for b in bounds])
        guess = np.tile(self.u_prev, (1, p.N_c)).ravel() if self._warm is None else self._warm
        shift = p.right_hand * formulation.left_unit(state[:, :3], self.goals)
        pv = np.concatenate([state.ravel(), self.goals.ravel(), self.u_prev.ravel(), shift.ravel()])
        guess = np.clip(guess, lbx, ubx)
        pairs = None
        if self.team is not None and self.prune:
            reach_m = reach(lbx, ubx, p, self.limits)
            pairs = pairs_that_can_meet(state[:, :3], shift, reach_m, self._pair_index, p.D_eff)
        out, relaxed = self._solve(guess, pv, lbx, ubx, pairs=pairs)
        if not out.success:  # start again away from the guess, toward the goals
            guess = self._toward_goals(state, lbx, ubx)
            retry, relaxed = self._solve(guess, pv, lbx, ubx, hessian="bfgs")
            out = dataclasses.replace(retry, time_s=out.time_s + retry.time_s)
        self._relaxed_last = bool(relaxed)
        if out.success:
            moves = out.x.reshape(n, p.N_c, 6)
            self._warm = out.x
            fallback = np.zeros(n, dtype=bool)
        else:
            fb = formulation.safe_fallback(self.u_prev, p, self.limits)
            moves = np.repeat(fb[:, None], p.N_c, axis=1)
            self._warm = None
            fallback = np.ones(n, dtype=bool)
        self.u_prev = moves[:, 0].copy()
        elapsed = time.perf_counter() - t0
        return ControllerStep(
            u=self.u_prev.copy(),
            predictions=formulation.predict_positions(state, moves, p),
            solve_time_s=elapsed,
            agent_time_max_s=elapsed,
            iterations=None,
            failures=0 if out.success else 1,
            fallback=fallback,
            relaxed=relaxed,
        )
