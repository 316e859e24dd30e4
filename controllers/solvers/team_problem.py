"""The centralized MPC's NLP, evaluated from compiled per-agent derivatives.

The problem of ``controllers.mpc.centralized`` (eq. 7 with eq. 13 as hard constraints), for the
team's stacked moves x = (u_1, ..., u_n), u_i the N_c moves of UAV i:

    minimise   f(x) = sum_i sum_{k <= N_p} (X_ik - x_d,i)^T W (X_ik - x_d,i) + w_u ||D u_i - o_i||^2
    subject to lb <= x <= ub                                   (|u| <= u_max, first move's rate)
               c(x) >= 0:  du - (u_ij - u_ij-1) (every UAV), then du + (...)   j >= 1
                           ||X_ik - X_jk - s_ij||^2 - D_eff^2               pairs i < j, k <= N_D

Every nonlinear term is built from one UAV's predicted positions p_i(u_i), so the values,
gradient, constraint Jacobian and Hessian of the Lagrangian f - z^T c come from one compiled
prediction per UAV and dense algebra (``team_derivatives.c``, after CasADi's C of
``formulation.predict``: the model is written once). The values are those of the CasADi
problem of ``CentralizedMPC`` to rounding (the tests compare them).
"""

from __future__ import annotations

import ctypes
import functools
import numbers
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from controllers import kinematics
from controllers.mpc import formulation
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers import interior_point, native
from controllers.solvers.interior_point import InteriorPointSettings
from controllers.solvers.nlp import SolveOutcome

_SOURCES = ("interior_point.c", "team_derivatives.c")


def _functions(T_c: float, horizon: int, N_c: int) -> list:
    """The per-UAV prediction functions the team problem's C calls."""
    params = MPCParameters(T_c=T_c, N_p=horizon, N_c=N_c, N_D=horizon)
    x0 = ca.SX.sym("x0", kinematics.NX)
    u = ca.SX.sym("u", kinematics.NU * N_c)
    mu = ca.SX.sym("mu", 3 * horizon)
    moves = [u[6 * j : 6 * j + 6] for j in range(N_c)]
    pos = ca.vertcat(*[s[0:3] for s in formulation.predict(x0, moves, params)])
    return [
        ca.Function("tp_pos", [x0, u], [pos]),
        ca.Function("tp_sens", [x0, u], [pos, ca.densify(ca.jacobian(pos, u))]),
        ca.Function("tp_hmu", [x0, u, mu], [ca.densify(ca.hessian(ca.dot(mu, pos), u)[0])]),
    ]


@functools.lru_cache(maxsize=8)
def library(T_c: float, horizon: int, N_c: int) -> ctypes.CDLL:
    """The compiled team problem and its interior-point solver for a prediction of
    ``horizon`` RK4 steps of T_c under N_c moves (built once, cached on disk).

    Raises:
        controllers.solvers.native.CompilerError: no C compiler, or the build failed.
    """
    source = "\n".join(Path(__file__).with_name(f).read_text() for f in _SOURCES)
    name = f"mjdmpc_team_h{horizon}_c{N_c}"
    factory = functools.partial(_functions, T_c, horizon, N_c)
    lib = native.load_generated(
        name, factory, source, generator="mjd_team", built_from=(T_c, horizon, N_c)
    )
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    head = [ip, dp, ip, ip] + [dp] * 5  # dims, consts, pairs, x0, goal, s, u_prev, du
    lib.mjd_team_values.argtypes = head + [dp, ctypes.c_int, dp, dp, dp, dp]
    lib.mjd_team_hessian.argtypes = head + [dp, ctypes.c_double, dp, ctypes.c_int, dp]
    lib.mjd_team_solve.argtypes = head + [dp, dp, dp, ctypes.c_double, dp, ip]
    for fn in (lib.mjd_team_values, lib.mjd_team_hessian, lib.mjd_team_solve):
        fn.restype = ctypes.c_int
    lib.mjd_ipm_cholesky.argtypes = [ctypes.c_int, dp, ctypes.c_int]
    lib.mjd_ipm_condense.argtypes = (
        [ctypes.c_int, ctypes.c_int, ip, ip] + [dp] * 4 + [ctypes.c_double, dp, dp]
    )
    if lib.mjd_ipm_settings_count() != len(interior_point.as_array(InteriorPointSettings())):
        raise native.CompilerError(f"{name}: interior_point.c and its settings disagree")
    return lib


@dataclass(frozen=True)
class TeamStep:
    """What one control step's problem depends on.

    Attributes:
        x0: (n, 6) measured states.
        goals: (n, 3) destinations [m].
        u_prev: (n, 6) inputs applied last step.
        shift: (n, 3) right-hand-rule offsets: pair (i, j) keeps D_eff around
            (shift_i - shift_j) / 2 [m].
    """

    x0: np.ndarray
    goals: np.ndarray
    u_prev: np.ndarray
    shift: np.ndarray

    @classmethod
    def from_parameters(cls, p: np.ndarray, n: int) -> TeamStep:
        """From ``CentralizedMPC``'s parameter vector [vec(x0) (6, n), vec(goal) (3, n),
        vec(u_prev) (6, n), vec(shift) (3, n)] (each UAV's block contiguous)."""
        p = np.asarray(p, dtype=float)
        nx_, nu = kinematics.NX, kinematics.NU
        if p.shape != ((2 * nx_ + 6) * n,):
            raise ValueError(
                f"the parameter vector of {n} UAVs must have shape ({(2 * nx_ + 6) * n},), "
                f"got {p.shape}"
            )
        return cls(
            x0=p[: nx_ * n].reshape(n, nx_),
            goals=p[nx_ * n : (nx_ + 3) * n].reshape(n, 3),
            u_prev=p[(nx_ + 3) * n : (nx_ + 3 + nu) * n].reshape(n, nu),
            shift=p[(nx_ + 3 + nu) * n :].reshape(n, 3),
        )


class TeamProblem:
    """The centralized problem of n UAVs, built once; :meth:`at` binds one step's data.

    Raises:
        controllers.solvers.native.CompilerError: no C compiler, or the build failed.
    """

    def __init__(self, n: int, params: MPCParameters, limits: VehicleLimits):
        self.n, self.params = n, params
        self.nm = kinematics.NU * params.N_c
        self.nx = n * self.nm
        self.lib = library(params.T_c, params.horizon, params.N_c)
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        self.pi = np.array([i for i, _ in pairs], dtype=np.intc)
        self.pj = np.array([j for _, j in pairs], dtype=np.intc)
        self.n_collisions = len(pairs) * params.N_D
        self.dims = np.array(
            [n, self.nm, params.horizon, params.N_p, params.N_D, len(pairs)], dtype=np.intc
        )
        self.consts = np.concatenate([params.tracking_weights, [params.D_eff**2, params.w_u]])
        self.du = np.ascontiguousarray(limits.du_max(params.T_c), dtype=float)
        self.n_rate = 2 * n * (self.nm - kinematics.NU)
        """Rows of c before the collisions: du - (u_ij - u_ij-1), then du + (...), j >= 1."""
        self.m = self.n_rate + self.n_collisions

    def at(self, step: TeamStep, pairs: np.ndarray | None = None) -> TeamInstance:
        """The problem of one control step, with the collision rows of every pair or, given
        ``pairs``, of those pairs only (indices into the pairs i < j in order, increasing)."""
        return TeamInstance(self, step, pairs)


def _c(array: np.ndarray, kind=ctypes.c_double):
    return native.pointer(array, kind)


class TeamInstance:
    """One step's problem: its values and derivatives (as the C solver sees them) and its
    interior-point solve.

    Attributes:
        pairs: (P,) the pairs whose collision rows it has (indices into the problem's pairs).
        n_collisions: P N_D, its collision rows.
        m: its rows of c, rate rows first.
    """

    def __init__(self, problem: TeamProblem, step: TeamStep, pairs: np.ndarray | None = None):
        pr = self.pr = problem
        n = pr.n
        n_pairs = len(pr.pi)
        if pairs is None:
            pairs = np.arange(n_pairs)
        pairs = np.asarray(pairs)
        if pairs.ndim != 1 or (
            len(pairs)
            and (
                not np.issubdtype(pairs.dtype, np.integer)
                or pairs[0] < 0
                or pairs[-1] >= n_pairs
                or np.any(np.diff(pairs) <= 0)
            )
        ):
            raise ValueError(
                f"pairs must be increasing indices into the {n_pairs} pairs, got {pairs!r}"
            )
        self.pairs = pairs
        self.n_collisions = len(pairs) * pr.params.N_D
        self.m = pr.n_rate + self.n_collisions
        self._dims = pr.dims.copy()
        self._dims[5] = len(pairs)
        pi = np.ascontiguousarray(pr.pi[pairs], dtype=np.intc)
        pj = np.ascontiguousarray(pr.pj[pairs], dtype=np.intc)
        shift = np.asarray(step.shift, dtype=float)
        self._arrays = [
            np.ascontiguousarray(step.x0, dtype=float).reshape(n, kinematics.NX),
            np.ascontiguousarray(step.goals, dtype=float).reshape(n, 3),
            np.ascontiguousarray(0.5 * (shift[pi] - shift[pj])).reshape(-1, 3),
            np.ascontiguousarray(step.u_prev, dtype=float).reshape(n, kinematics.NU),
        ]
        self._index = (pi, pj)  # kept alive: the C reads them through _head
        self._head = [_c(self._dims, ctypes.c_int), _c(pr.consts), _c(pi, ctypes.c_int)]
        self._head += [_c(pj, ctypes.c_int)] + [_c(a) for a in self._arrays] + [_c(pr.du)]

    def _x(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=float)
        if x.shape != (self.pr.nx,):
            raise ValueError(f"x must have shape ({self.pr.nx},), got {x.shape}")
        return x

    def _check(self, rc: int, what: str) -> None:
        if rc:
            raise RuntimeError(
                f"the team problem's {what} failed for {self.pr.n} UAVs (out of memory, or "
                "the compiled prediction failed)"
            )

    def values(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """f(x) and the (m,) constraints c(x) (>= 0 where satisfied)."""
        x = self._x(x)
        f, c = np.empty(1), np.empty(self.m)
        rc = self.pr.lib.mjd_team_values(*self._head, _c(x), 0, _c(f), None, _c(c), None)
        self._check(rc, "values")
        return float(f[0]), c

    def derivatives(self, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """f, its (nx,) gradient, c and the (m, nx) constraint Jacobian at x."""
        x, pr = self._x(x), self.pr
        f, g, c, a = np.empty(1), np.empty(pr.nx), np.empty(self.m), np.empty((self.m, pr.nx))
        rc = pr.lib.mjd_team_values(*self._head, _c(x), 1, _c(f), _c(g), _c(c), _c(a))
        self._check(rc, "derivatives")
        return float(f[0]), g, c, a

    def hessian(
        self, x: np.ndarray, lam_f: float, lam_col: np.ndarray, gauss_newton: bool = False
    ) -> np.ndarray:
        """(nx, nx) Hessian of lam_f f + sum lam_col,r c_r over its collision rows (IPOPT's
        convention: its g's multipliers; the rate rows are linear), or with ``gauss_newton``
        its Gauss-Newton model: lam_f times the tracking terms' 2 J^T W J and the smoothness
        term's Hessian, the positions' second derivatives and the collision terms left out
        (positive semi-definite for lam_f >= 0)."""
        x, pr = self._x(x), self.pr
        lam = np.ascontiguousarray(lam_col, dtype=float)
        if lam.shape != (self.n_collisions,):
            raise ValueError(f"lam_col must have shape ({self.n_collisions},), got {lam.shape}")
        out = np.empty((pr.nx, pr.nx))
        rc = pr.lib.mjd_team_hessian(
            *self._head, _c(x), float(lam_f), _c(lam), int(gauss_newton), _c(out)
        )
        self._check(rc, "Hessian")
        return out

    def solve(
        self,
        guess: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        settings: InteriorPointSettings | None = None,
        elastic: float = 0.0,
    ) -> SolveOutcome:
        """The compiled interior-point method (``controllers.solvers.interior_point``) from guess
        (moved inside [lb, ub]; the bounds finite, lb < ub).

        Args:
            elastic: 0: the hard problem. > 0: its elastic version, every collision row
                c_r >= 0 relaxed to c_r + t_r >= 0, t_r >= 0, at the price ``elastic`` per
                unit of t_r [1/m^2] added to the cost (``CentralizedMPC``'s elastic problem);
                the outcome's ``violation`` is then the largest violation of a collision row
                at the solution, max(0, -c_r) [m^2].

        Raises:
            ValueError: an array of the wrong shape, bounds that are not finite with lb < ub
                (the index and values named), or a price that is not finite and >= 0.
        """
        t0 = time.perf_counter()
        x = self._x(guess).copy()
        lb, ub = self._x(lb), self._x(ub)
        bad = ~(np.isfinite(lb) & np.isfinite(ub) & (lb < ub))
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"bounds must be finite with lb < ub: lb[{i}] = {float(lb[i])!r}, "
                f"ub[{i}] = {float(ub[i])!r}"
            )
        real = isinstance(elastic, numbers.Real) and not isinstance(elastic, bool)
        if not (real and np.isfinite(elastic) and elastic >= 0):
            raise ValueError(f"elastic must be a finite price >= 0, got {elastic!r}")
        iterations = np.zeros(1, dtype=np.intc)
        st = interior_point.as_array(settings or InteriorPointSettings())
        rc = self.pr.lib.mjd_team_solve(
            *self._head,
            _c(st),
            _c(lb),
            _c(ub),
            float(elastic),
            _c(x),
            _c(iterations, ctypes.c_int),
        )
        violation = 0.0
        if elastic > 0 and self.n_collisions:
            _, c = self.values(x)
            violation = max(0.0, -float(c[self.pr.n_rate :].min()))
        return SolveOutcome(
            x=x,
            success=rc == 0,
            status=interior_point.STATUS.get(rc, f"status {rc}"),
            iterations=int(iterations[0]),
            time_s=time.perf_counter() - t0,
            violation=violation,
        )
