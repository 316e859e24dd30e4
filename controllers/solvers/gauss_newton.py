"""A projected Gauss-Newton solver for small box-constrained least-squares problems.

Every agent problem here with N_c = 1 is ``min ||r(u; p)||^2`` over six inputs with box bounds
only (the rate bound of a single move is a box). Such a problem is solved in a few
Gauss-Newton steps: H = J^T J is positive semidefinite, the free variables take the Newton
step, variables at a bound whose gradient points outward stay there (Bertsekas' projected
Newton), and a backtracking line search along the projection arc keeps the cost decreasing.
Where the Gauss-Newton step makes no progress (a collision term about to switch on, which the
model cannot see), the projected Cauchy step along the gradient is taken instead; after
MAX_CAUCHY_STEPS such steps in a row the solver stops unconverged, since it is crawling along
a kink, and the caller's reference solver (IPOPT) finishes from there in a few iterations.
The residual and its Jacobian are one compiled CasADi function, built once.

It finds the same point as IPOPT on the same problem (the tests compare them); it is about
ten times faster because it has no barrier, no general constraints and no setup per call.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from controllers.solvers.nlp import SolveOutcome

TOL = 1e-9
"""Convergence (as scipy's least_squares): the largest component of the projected gradient of
||r||^2 / 2 below TOL max(1, ||r||^2); or a step that moves no input by more than TOL; or one
that lowers ||r||^2 by less than FTOL of itself (at a kink of the collision term, where the
gradient does not vanish but no step improves the cost)."""
FTOL = 1e-15
MAX_ITER = 20
MAX_CAUCHY_STEPS = 2
"""Consecutive iterations without a usable Gauss-Newton step before giving up (crawling)."""
ARMIJO = 1e-4
NEWTON_MIN_STEP = 1e-3
"""Smallest step tried along the Gauss-Newton direction before the Cauchy fallback."""
CAUCHY_MIN_STEP = 1e-12
"""Smallest step tried along the Cauchy (projected gradient) direction."""
REGULARISATION = 1e-10
"""Added to the diagonal of J^T J (relative to its largest diagonal entry)."""


class BoxGaussNewton:
    """Solves min ||r(x; p)||^2 subject to lb <= x <= ub.

    Args:
        name: for messages.
        x, p: CasADi decision and parameter vectors.
        r: CasADi residual vector.
    """

    def __init__(self, name: str, x: ca.SX, p: ca.SX, r: ca.SX):
        self.name = name
        self.nx = x.numel()
        self._f = ca.Function(name, [x, p], [r, ca.jacobian(r, x)])
        self._cost = ca.Function(f"{name}_cost", [x, p], [ca.sumsqr(r)])

    def _eval(self, x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, j = self._f(x, p)
        return r.full().ravel(), j.full()

    def _line_search(self, x, f, g, direction, p, lbx, ubx, min_step):
        """Backtracking (Armijo) along the projection arc; None if no step >= min_step."""
        step = 1.0
        while step >= min_step:
            xn = np.clip(x + step * direction, lbx, ubx)
            fn = float(self._cost(xn, p))  # the cost alone: its Jacobian only once accepted
            if fn < f and fn <= f + 2 * ARMIJO * (g @ (xn - x)):
                rn, jn = self._eval(xn, p)
                return xn, rn, jn, rn @ rn
            step *= 0.5
        return None

    def solve(
        self,
        x0: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        lbg: object = None,
        ubg: object = None,
    ) -> SolveOutcome:
        """Solves from x0 (clipped into the box); lbg/ubg are accepted and must be empty."""
        t0 = time.perf_counter()
        x = np.clip(np.asarray(x0, dtype=float), lbx, ubx)
        r, jac = self._eval(x, p)
        f = r @ r
        success = False
        it = cauchy_steps = 0
        while it < MAX_ITER:
            it += 1
            g = jac.T @ r
            projected = x - np.clip(x - g, lbx, ubx)
            if np.max(np.abs(projected)) <= TOL * max(1.0, f):
                success = True
                break
            free = ~(((x <= lbx) & (g > 0)) | ((x >= ubx) & (g < 0)))
            h = jac.T @ jac
            h[np.diag_indices_from(h)] += REGULARISATION * max(1.0, float(np.max(np.diag(h))))
            newton = np.zeros_like(x)
            newton[free] = -np.linalg.solve(h[np.ix_(free, free)], g[free])
            found = self._line_search(x, f, g, newton, p, lbx, ubx, min_step=NEWTON_MIN_STEP)
            cauchy_steps = 0 if found is not None else cauchy_steps + 1
            if cauchy_steps > MAX_CAUCHY_STEPS:
                break  # crawling along a kink: not converged, the caller's reference takes over
            if found is None:
                # The Gauss-Newton model misses collision terms about to switch on (their
                # residual is zero, so is their Jacobian): fall back to the Cauchy step.
                d = np.where(free, -g, 0.0)
                curvature = d @ h @ d
                t = (d @ d) / curvature if curvature > 0 else 1.0
                found = self._line_search(x, f, g, t * d, p, lbx, ubx, min_step=CAUCHY_MIN_STEP)
            if found is None:  # no descent along either direction: a kink at a minimum
                success = True
                break
            xn, rn, jn, fn = found
            moved = np.max(np.abs(xn - x))
            decrease = f - fn
            x, r, jac, f = xn, rn, jn, fn
            if moved <= TOL or decrease <= FTOL * max(1.0, f):
                success = True
                break
        return SolveOutcome(
            x=x,
            success=success,
            status="converged" if success else "max iterations",
            iterations=it,
            time_s=time.perf_counter() - t0,
        )
