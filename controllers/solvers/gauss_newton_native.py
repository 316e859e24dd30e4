"""The agents' projected Gauss-Newton solver compiled to C, solving many agents in one call.

The same algorithm as :class:`controllers.solvers.gauss_newton.BoxGaussNewton` (``gauss_newton.c``
says how it is split): CasADi generates the C of the prediction (positions over the horizon
and their Jacobian with respect to the held move, from ``controllers.mpc.formulation.predict``,
the one definition of the model), and the least-squares assembly and the iteration are
written in C. Where Gauss-Newton stops unconverged (a collision term about to switch on), a
finishing stage in C (semismooth Gauss-Newton) takes over before IPOPT would: in the safe
preset's paper-5 run it finished 60 of the 66 such solves, 58 of them at the point IPOPT
reaches from there (1e-6). One library per (T_c, horizon), built once and cached
(``controllers.solvers.native``); the weights, D and the neighbours are arguments, so any number of
neighbours fits.

Why: in Python every Gauss-Newton iteration of a 6-variable problem costs ~150 us of CasADi
call overhead and small numpy operations; in C it costs a few microseconds, and the
independent agent solves of a Jacobi iteration go to all the cores (OpenMP).
"""

from __future__ import annotations

import ctypes
import functools
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from controllers import kinematics
from controllers.mpc import formulation, safe_parameters
from controllers.parameters import MPCParameters
from controllers.solvers import gauss_newton, native
from controllers.solvers.nlp import SolveOutcome, Solver

FINISH_MAX_ITER = 100
"""Iterations of the C-only finishing stage (semismooth Gauss-Newton, ``gauss_newton.c``)
where Gauss-Newton stops unconverged; 0 leaves those solves to the second-order stage (and
with SECOND_MAX_ITER 0 too, to IPOPT, as the Python path)."""
SECOND_MAX_ITER = 30
"""Iterations of the C-only second-order stage (Newton steps with the prediction's second
derivatives, ``gauss_newton.c``) where Gauss-Newton and the finishing stage stop
unconverged; 0 leaves those solves to IPOPT."""
SCREEN_RADIUS = 0.2
"""[m] A solve lists the neighbour terms that can be non-zero while its predicted positions stay
within this distance of where it listed them, and evaluates only those until they move
further (``gauss_newton.c``, ``assemble``): the terms left out are zero there, so the
arithmetic is the same."""
AGENT_WORK = 1.0
ROW_WORK = 0.3
"""A batch's work, in units of one agent's solve without neighbours (about 10 us here): each
agent AGENT_WORK, each neighbour row ROW_WORK more (its terms in every evaluation, and the
iterations they add); ``python benchmarks/agent_solver.py`` measures both."""
PARALLEL_MIN_WORK = 64.0
"""Below this much work one thread solves the whole batch: waking the sleeping OpenMP threads
(the passive wait policy, ``controllers.solvers.native``) costs more than they save there, and
above it the cores pay (``benchmarks/agent_solver.py`` prints the crossover)."""
LOADED_MIN_WORK = 300.0
"""Where other processes keep the machine's cores busy, a parallel batch ends only when its
last thread is scheduled again (a time slice, milliseconds) and threads lose below about this
much work: such a batch runs on the cores that are free (one where none is)."""

_SOURCE = Path(__file__).with_name("gauss_newton.c")


class _Settings(ctypes.Structure):
    _fields_ = [
        ("n_p", ctypes.c_int),
        ("n_d", ctypes.c_int),
        ("horizon", ctypes.c_int),
        ("sqrt_w", ctypes.c_double * 3),
        ("sqrt_wu", ctypes.c_double),
        ("sqrt_wij", ctypes.c_double),
        ("d_eff", ctypes.c_double),
        ("distance_eps", ctypes.c_double),
        ("tol", ctypes.c_double),
        ("ftol", ctypes.c_double),
        ("armijo", ctypes.c_double),
        ("regularisation", ctypes.c_double),
        ("newton_min_step", ctypes.c_double),
        ("cauchy_min_step", ctypes.c_double),
        ("max_iter", ctypes.c_int),
        ("max_cauchy_steps", ctypes.c_int),
        ("finish_max_iter", ctypes.c_int),
        ("half_plane", ctypes.c_int),
        ("al_max_iter", ctypes.c_int),
        ("sqrt_watt", ctypes.c_double),
        ("sqrt_womega", ctypes.c_double),
        ("w_slack", ctypes.c_double),
        ("sep_tol", ctypes.c_double),
        ("sqrt_rho", ctypes.c_double),
        ("sqrt_wtheta", ctypes.c_double),
        ("theta_max", ctypes.c_double),
        ("second_max_iter", ctypes.c_int),
        ("screen_radius", ctypes.c_double),
    ]


ROW = 7
"""Numbers per neighbour and look-ahead step in the C solver: a position, then a half-plane
(n, b) (``controllers.mpc.formulation.separation_planes``; zeros without half-planes)."""
AL_MAX_ITER = 6
"""Augmented-Lagrangian (multiplier) updates of the half-plane constraints per solve."""
SEPARATION_TOL = 1e-6
"""The half-plane constraints hold to this [m] in a converged solve (or are relaxed)."""


@dataclass(frozen=True)
class PackedRows:
    """Every agent's neighbour rows in one array, agent after agent (what the C reads), so a
    team need not split them per agent.

    Attributes:
        rows: (M, N_D, 3) shifted positions, or with half-plane separation (M, N_D, ROW)
            positions and planes.
        counts: (n,) each agent's number of rows, in agent order (sum M).
    """

    rows: np.ndarray
    counts: np.ndarray


@dataclass(frozen=True)
class BatchSolution:
    """Solutions of n agent problems.

    Attributes:
        x: (n, 6) moves (the last iterate where unconverged).
        success: (n,) converged.
        iterations: (n,) Gauss-Newton iterations.
        cost: (n,) ||r||^2 at x.
        violation: (n,) the largest half-plane violation at x [m] (0 without them).
        time_s: (n,) wall time of each agent's solve [s] (what its own computer would spend).
    """

    x: np.ndarray
    success: np.ndarray
    iterations: np.ndarray
    cost: np.ndarray
    violation: np.ndarray
    time_s: np.ndarray

    def outcome(self, i: int) -> SolveOutcome:
        """Agent i's solve as the other solvers report theirs."""
        status = "converged" if self.success[i] else "max iterations"
        return SolveOutcome(
            self.x[i],
            bool(self.success[i]),
            status,
            int(self.iterations[i]),
            self.time_s[i],
            violation=float(self.violation[i]),
        )


def _functions(T_c: float, horizon: int) -> list:
    """The prediction functions the solver's C calls, for ``horizon`` RK4 steps of T_c."""
    x0 = ca.SX.sym("x0", kinematics.NX)
    u = ca.SX.sym("u", kinematics.NU)
    params = MPCParameters(T_c=T_c, N_p=horizon, N_D=horizon)
    states = formulation.predict(x0, [u], params)
    pos = ca.vertcat(*[s[0:3] for s in states])
    att = ca.vertcat(*[s[3:5] for s in states])
    sens = [ca.densify(ca.jacobian(pos, u)), att, ca.densify(ca.jacobian(att, u))]
    weights = ca.SX.sym("weights", pos.numel() + att.numel())
    hess, _ = ca.hessian(ca.dot(weights, ca.vertcat(pos, att)), u)
    return [
        ca.Function("mjd_pred", [x0, u], [pos, att]),
        ca.Function("mjd_pred_sens", [x0, u], [pos, *sens]),
        ca.Function("mjd_pred_hess", [x0, u, weights], [ca.densify(hess)]),
    ]


@functools.lru_cache(maxsize=8)
def _library(T_c: float, horizon: int) -> ctypes.CDLL:
    """The compiled solver for a prediction of ``horizon`` RK4 steps of T_c."""
    lib = native.load_generated(
        f"mjdmpc_gn_h{horizon}",
        functools.partial(_functions, T_c, horizon),
        _SOURCE.read_text(),
        generator="mjd_pred",
        preamble="#define _POSIX_C_SOURCE 199309L /* clock_gettime */\n",
        built_from=(T_c, horizon),
    )
    vp = ctypes.c_void_p  # arrays, passed as native.address: doubles, but int for 3 of them
    lib.mjd_solve.argtypes = [ctypes.c_int, ctypes.POINTER(_Settings)] + [vp] * 9
    lib.mjd_solve.argtypes += [vp] * 6 + [ctypes.c_int]
    lib.mjd_solve.restype = ctypes.c_int
    lib.mjd_predict.argtypes = [ctypes.c_int, ctypes.c_int, vp, vp, vp]
    lib.mjd_predict.restype = ctypes.c_int
    return lib


def _c_array(a, shape: tuple[int, ...]) -> np.ndarray:
    """``a`` as a C-contiguous float array of ``shape`` (broadcast where it is smaller)."""
    a = np.asarray(a, dtype=float)
    if a.shape == shape and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(np.broadcast_to(a, shape))


def others_running() -> int | None:
    """How many other tasks are runnable on the machine now (the running count of Linux's
    /proc/loadavg, less this thread), or None where it cannot be read."""
    try:
        with open("/proc/loadavg") as f:
            running = int(f.read().split()[3].split("/")[0])
    except (OSError, IndexError, ValueError):
        return None
    return max(0, running - 1)


def batch_threads(
    work: float,
    threads: int,
    busy: int | None,
    cpus: int,
    min_work: float = PARALLEL_MIN_WORK,
    loaded_min_work: float = LOADED_MIN_WORK,
) -> int:
    """The threads a batch of ``work`` (:meth:`NativeGaussNewton.work`) runs on.

    Args:
        threads: the solver's threads.
        busy: other runnable tasks on the machine (:func:`others_running`; None: unknown,
            taken as none).
        cpus: the machine's CPUs (what ``busy`` is counted against).
        min_work: below this, one thread (waking threads costs more than they save).
        loaded_min_work: below this, only the CPUs the other tasks leave free (at least one).
    """
    if threads <= 1 or work < min_work:
        return 1
    if work >= loaded_min_work or busy is None:
        return threads
    return max(1, min(threads, cpus - busy))


def available_cores() -> int:
    """The cores this process may run on."""
    affinity = getattr(os, "sched_getaffinity", None)  # Linux
    return len(affinity(0)) if affinity else os.cpu_count() or 1


class NativeGaussNewton:
    """Solves the agent problems (N_c = 1) of many agents at once.

    Args:
        params: the agents' MPC parameters (N_c must be 1).
        threads: worker threads (default: the cores this process may use).
        finish_max_iter: iterations of the finishing stage (default FINISH_MAX_ITER; 0: none;
            with ``second_max_iter`` 0 too, exactly the Python solver's algorithm).
        second_max_iter: iterations of the second-order stage (default SECOND_MAX_ITER; 0:
            none, the solves the finishing stage leaves go to IPOPT).
        screen_radius: how far [m] the predicted positions may move before the neighbour
            terms are screened again (default SCREEN_RADIUS; 0: every term at every
            evaluation, the same arithmetic).
        adaptive_threads: each batch on the threads that pay for its :meth:`work`
            (:func:`batch_threads`); False: every batch of two agents or more on ``threads``.

    Raises:
        ValueError: N_c > 1.
        controllers.solvers.native.CompilerError: no C compiler, or the build failed.
    """

    def __init__(
        self,
        params: MPCParameters,
        threads: int | None = None,
        finish_max_iter: int | None = None,
        adaptive_threads: bool = True,
        second_max_iter: int | None = None,
        screen_radius: float | None = None,
    ):
        if params.N_c != 1:
            raise ValueError(
                f"the Gauss-Newton solver takes box bounds only: N_c must be 1, got {params.N_c!r}"
            )
        self.params = params
        self.threads = threads or available_cores()
        self.adaptive_threads = adaptive_threads
        self._lib = _library(params.T_c, params.horizon)
        g = gauss_newton
        theta_max, w_theta = safe_parameters.pitch_guard(params)
        self._settings = _Settings(
            params.N_p,
            params.N_D,
            params.horizon,
            (ctypes.c_double * 3)(*np.sqrt(params.tracking_weights)),
            np.sqrt(params.w_u),
            np.sqrt(params.w_ij),
            params.D_eff,
            formulation.DISTANCE_EPS,
            g.TOL,
            g.FTOL,
            g.ARMIJO,
            g.REGULARISATION,
            g.NEWTON_MIN_STEP,
            g.CAUCHY_MIN_STEP,
            g.MAX_ITER,
            g.MAX_CAUCHY_STEPS,
            FINISH_MAX_ITER if finish_max_iter is None else finish_max_iter,
            int(safe_parameters.half_planes(params)),
            AL_MAX_ITER,
            np.sqrt(safe_parameters.attitude_weight(params)),
            np.sqrt(safe_parameters.rate_weight(params)),
            getattr(params, "w_slack", 0.0),
            SEPARATION_TOL,
            np.sqrt(getattr(params, "rho", 0.0)),
            np.sqrt(w_theta),
            theta_max,
            SECOND_MAX_ITER if second_max_iter is None else second_max_iter,
            SCREEN_RADIUS if screen_radius is None else screen_radius,
        )
        self.half_planes = safe_parameters.half_planes(params)

    def solve(
        self,
        x0: np.ndarray,
        goal: np.ndarray,
        u_prev: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        guess: np.ndarray,
        neighbours: list[np.ndarray | None] | PackedRows,
        yaw_weight: np.ndarray | None = None,
    ) -> BatchSolution:
        """Solves n agents' problems.

        Args:
            x0, u_prev, lb, ub, guess: (n, 6) states, previous inputs, move bounds and
                initial guesses.
            goal: (n, 3) destinations [m].
            neighbours: per agent, the (k_i, >= N_D, 3) positions its neighbours shared
                (already shifted by the right-hand rule), with half-plane separation followed
                by the planes (n, b) of ``formulation.separation_planes``, (k_i, N_D, 7); or
                None; or all of them in one :class:`PackedRows`.
            yaw_weight: (n,) each agent's w_R,i on its yaw rate [s^2/rad^2] (default w_omega;
                ``safe_parameters.yaw_weight``).
        """
        n, nd = len(x0), self.params.N_D
        x0, u_prev = _c_array(x0, (n, 6)), _c_array(u_prev, (n, 6))
        lb, ub, guess = _c_array(lb, (n, 6)), _c_array(ub, (n, 6)), _c_array(guess, (n, 6))
        goal = _c_array(goal, (n, 3))
        base = safe_parameters.rate_weight(self.params)
        sqrt_wr = np.sqrt(_c_array(base if yaw_weight is None else yaw_weight, (n,)))
        if isinstance(neighbours, PackedRows):
            packed = _rows(neighbours.rows, nd, self.half_planes)
            counts = np.asarray(neighbours.counts, dtype=np.intc)
            if counts.shape != (n,) or counts.sum() != len(packed):
                raise ValueError(
                    f"PackedRows.counts must be ({n},) summing to its {len(packed)} rows, "
                    f"got shape {counts.shape} summing to {counts.sum()}"
                )
            others = packed if len(packed) else np.zeros((1, nd, ROW))  # not copied
        else:
            rows = [_rows(o, nd, self.half_planes) for o in neighbours]
            counts = np.array([len(r) for r in rows], dtype=np.intc)
            others = np.concatenate(rows + [np.zeros((1, nd, ROW))])  # one row at least
        offsets = np.zeros(n + 1, dtype=np.intc)
        np.cumsum(counts, out=offsets[1:])
        others = np.ascontiguousarray(others, dtype=float)
        x = np.empty((n, 6))
        success, iterations = np.empty(n, dtype=np.intc), np.empty(n, dtype=np.intc)
        cost, violation, time_s = np.empty(n), np.empty(n), np.empty(n)
        threads = self.threads_for(n, int(offsets[-1]))
        rc = self._lib.mjd_solve(
            n,
            ctypes.byref(self._settings),
            native.address(x0),
            native.address(goal),
            native.address(u_prev),
            native.address(lb),
            native.address(ub),
            native.address(guess),
            native.address(sqrt_wr),
            native.address(offsets),
            native.address(others),
            native.address(x),
            native.address(success),
            native.address(iterations),
            native.address(cost),
            native.address(violation),
            native.address(time_s),
            threads,
        )
        if rc != 0:
            raise MemoryError(f"the native Gauss-Newton solver ran out of memory for {n} agents")
        return BatchSolution(
            x, success.astype(bool), iterations.astype(int), cost, violation, time_s
        )

    def threads_for(self, n: int, rows: int) -> int:
        """The threads a batch of ``n`` agents with ``rows`` neighbour rows runs on."""
        if not self.adaptive_threads:
            return self.threads
        work = self.work(n, rows)
        if self.threads <= 1 or work < PARALLEL_MIN_WORK:
            return 1  # without reading the machine's load
        return batch_threads(work, self.threads, others_running(), os.cpu_count() or 1)

    @staticmethod
    def work(n: int, rows: int) -> float:
        """The estimated work of a batch of ``n`` agents with ``rows`` neighbour rows in all,
        in units of one agent's solve without neighbours (AGENT_WORK, ROW_WORK)."""
        return AGENT_WORK * n + ROW_WORK * rows

    def predict(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(n, H, 3) positions predicted under the held (n, 6) moves (as
        :func:`controllers.mpc.formulation.predict_positions`)."""
        n, h = len(x0), self.params.horizon
        x0, u = _c_array(x0, (n, 6)), _c_array(u, (n, 6))
        out = np.empty((n, h, 3))
        if (
            self._lib.mjd_predict(n, h, native.address(x0), native.address(u), native.address(out))
            != 0
        ):
            raise MemoryError(f"the native prediction ran out of memory for {n} agents")
        return out


def _rows(rows: np.ndarray | None, nd: int, planes: bool) -> np.ndarray:
    """One agent's neighbour rows as the C solver takes them, (k, N_D, ROW)."""
    if rows is None:
        return np.zeros((0, nd, ROW))
    rows = np.asarray(rows, dtype=float)[:, :nd]
    if planes:
        if rows.shape[-1] != ROW:
            raise ValueError(f"half-plane rows are (k, N_D, {ROW}), got {rows.shape}")
        return rows
    return np.concatenate([rows, np.zeros(rows.shape[:-1] + (ROW - 3,))], axis=-1)


def team_solver(params: MPCParameters, solver: Solver) -> NativeGaussNewton | None:
    """The batched solver a team of agents uses, or None for per-agent solves.

    NATIVE: the compiled solver (errors propagate). AUTO: the compiled solver where N_c = 1
    and it builds; otherwise, with a warning that says why, None (per-agent Gauss-Newton).
    """
    if solver is Solver.NATIVE:
        return NativeGaussNewton(params)
    if solver is not Solver.AUTO or params.N_c != 1:
        return None
    try:
        return NativeGaussNewton(params)
    except native.CompilerError as e:
        warnings.warn(f"the compiled solver is unavailable, using Python: {e}", stacklevel=2)
        return None
