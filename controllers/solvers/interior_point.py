"""A primal-dual interior-point method for small NLPs with inequality constraints.

    minimise f(x)  subject to  lb <= x <= ub,  c(x) >= 0

The centralized MPC's problem is of this kind and small (6 N_c inputs per UAV, a few hundred
constraints). IPOPT solves it, but spends about 1 ms an iteration on it in work that does not
depend on its size (its general sparse machinery and CasADi's calls around it). This is the
textbook method (Nocedal & Wright, *Numerical Optimization*, 2nd ed., ch. 19; IPOPT's
choices where there are several) on a dense condensed matrix and a constraint Jacobian stored
by its rows' nonzeros, for a problem that supplies its own derivatives and the Jacobian's
pattern. It is written in C (``interior_point.c``, compiled with the problem that calls it:
``controllers.solvers.team_problem``); this module holds its description and settings.

- slacks s > 0 turn c(x) >= 0 into c(x) = s; the bounds keep x strictly inside;
- Newton steps on the perturbed KKT conditions, condensed to the (n, n) system
  (H + Sigma_x + A^T Sigma_s A) dx = r, with H the Hessian of the Lagrangian f - z^T c, made
  positive definite where it is not by adding delta I (IPOPT's inertia correction: a
  Cholesky factorisation succeeds exactly when the uncondensed KKT matrix has the inertia of
  a descent step); with ``gauss_newton`` the step takes the problem's positive
  semi-definite Gauss-Newton model of H there instead, with which the matrix is positive
  definite (no correction: an inertia correction that keeps growing shortens the steps to
  a crawl along negative curvature);
- the barrier parameter from the LOQO rule each iteration (mu = sigma times the mean of the
  m + 2n complementarity products, the bounds' included, with sigma from their spread;
  IPOPT's ``mu_oracle loqo``);
- fraction-to-the-boundary step limits and a backtracking (Armijo) line search on the merit
  function f - mu (sum ln s + sum ln(x - lb) + sum ln(ub - x)) + nu ||c(x) - s||_1, the
  penalty nu raised as needed for a descent direction (Nocedal & Wright, eq. 18.36);
- IPOPT's overall stopping test: the dual infeasibility and the complementarity, both divided
  by IPOPT's s_d (from the mean multiplier), and the primal infeasibility all at most ``tol``
  (IPOPT's separate unscaled tolerances and its constraint scaling are not reproduced);
- a non-finite value anywhere in an evaluation ends the solve ("evaluation failed");
- a point that passes the stopping test is a minimum only where the condensed matrix there
  is positive definite as it is, with no regularisation (H positive definite on the active
  constraints' null space, the second-order condition, as mu -> 0): elsewhere it is a
  saddle ("saddle point", unconverged). From a team at rest the first moves can meet one:
  every UAV's body rates at zero, a stationary point of a cost that is concave in them.

It has no feasibility restoration and no second-order correction. Where the line search
fails or the iterations run out it returns unconverged, and the caller's reference (IPOPT)
takes over.

Its elastic mode relaxes a set of rows (the collision rows) to c_r + t_r >= 0, t_r >= 0, at a
price W per unit of t_r in the objective (the l1 exact penalty): each row's relaxation t_r and
its multiplier y_r (with z_r + y_r = W at a solution) are eliminated from the Newton system
row by row, so the condensed matrix keeps its n unknowns and only the rows' weights and
right-hand sides change; the step's pieces are recovered from the better-conditioned of the
row's two complementarity conditions. A row violated at the start takes z_r = y_r = W / 2.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

STATUS = {
    0: "converged",
    1: "maximum iterations",
    2: "line search failed",
    3: "singular KKT system",
    4: "evaluation failed",
    5: "out of memory",
    6: "saddle point",
}
"""The C solver's return codes (``IPM_*`` in ``interior_point.c``)."""


@dataclass(frozen=True)
class InteriorPointSettings:
    """Constants of the method (IPOPT's names and defaults where it has them)."""

    tol: float = 1e-8
    """Stop when the scaled KKT error is at most this (IPOPT's ``tol``)."""
    max_iter: int = 60
    """Iterations before giving up (unconverged)."""
    tau_min: float = 0.99
    """The fraction-to-the-boundary factor is max(tau_min, 1 - mu)."""
    armijo: float = 1e-4
    """Sufficient decrease of the merit function."""
    min_step: float = 1e-10
    """Smallest line-search step before giving up."""
    bound_push: float = 1e-2
    """The start is moved this far inside its bounds (relative to max(1, |bound|), at most
    bound_frac of the interval; IPOPT's bound_push)."""
    bound_frac: float = 1e-2
    """... (IPOPT's bound_frac)."""
    slack_push: float = 1e-2
    """Smallest initial slack of a constraint, relative to max(1, |c(x0)|)."""
    mu_init: float = 0.1
    """The first barrier parameter: initial multipliers are mu_init / slack."""
    delta_first: float = 1e-4
    """First Hessian regularisation tried when the condensed matrix is not positive definite
    (IPOPT's first_hessian_perturbation); later ones start from a third of the last."""
    kappa_sigma: float = 1e10
    """Multipliers are kept within [mu / (kappa s), kappa mu / s] (IPOPT's kappa_sigma)."""
    rho: float = 0.1
    """Share of the infeasibility decrease the merit penalty leaves to the rest."""
    scaling_max_gradient: float = 100.0
    """The objective is scaled so its gradient at the start is at most this (IPOPT's
    nlp_scaling_max_gradient)."""
    s_max: float = 100.0
    """Scaling threshold of the dual infeasibility and complementarity (IPOPT's s_max)."""
    gauss_newton: bool = False
    """False: where the condensed matrix with the exact Hessian of the Lagrangian is not
    positive definite, the inertia correction adds delta I until it is (IPOPT's rule). True:
    there the step takes the problem's positive semi-definite Gauss-Newton model of the
    Hessian instead (``team_derivatives.c``: the positions' second derivatives and the
    collision terms left out), with which the matrix is positive definite; the exact Hessian
    wherever the matrix is, and for the second-order test at a stationary point."""

    def __post_init__(self) -> None:
        def check(name: str, ok: bool, rule: str) -> None:
            if not ok:
                value = getattr(self, name)
                raise ValueError(f"InteriorPointSettings.{name} must be {rule}, got {value!r}")

        positive = ("tol", "min_step", "bound_push", "slack_push", "mu_init", "delta_first")
        for name in (*positive, "scaling_max_gradient", "s_max"):
            value = getattr(self, name)
            check(name, isinstance(value, (int, float)) and np.isfinite(value) and value > 0,
                  "> 0 and finite")  # fmt: skip
        mi = self.max_iter
        check("max_iter", isinstance(mi, int) and not isinstance(mi, bool) and mi >= 0,
              "an integer >= 0")  # fmt: skip
        check("tau_min", 0 < self.tau_min < 1, "in (0, 1)")
        check("armijo", 0 < self.armijo < 1, "in (0, 1)")
        check("bound_frac", 0 < self.bound_frac <= 0.5, "in (0, 0.5]")
        check("rho", 0 <= self.rho < 1, "in [0, 1)")
        check("kappa_sigma", self.kappa_sigma > 1, "> 1")
        check("gauss_newton", isinstance(self.gauss_newton, bool), "True or False")


def as_array(settings: InteriorPointSettings) -> np.ndarray:
    """The settings as the C solver reads them: the fields in order, as doubles."""
    return np.array([float(getattr(settings, f.name)) for f in dataclasses.fields(settings)])
