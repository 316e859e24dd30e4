"""The Hessian of the centralized problem's Lagrangian, from compiled per-agent derivatives.

IPOPT needs, every iteration, H = lam_f d^2 f + sum lam_g,i d^2 g_i for the problem of
``controllers.mpc.centralized``. CasADi's automatic Hessian of that Lagrangian is one SX function
that differentiates through every pair (840 000 instructions for five UAVs with the safe
preset: 1.7 ms a call, more than half of the whole solve). The problem's structure gives the
same matrix far cheaper: every term is built from one UAV's predicted positions p_i(u_i), so

    d^2 L / du_i^2   = sum_k J_ik^T (2 lam_f W + 2 sum_j lam_ijk I) J_ik + lam_f S
                       + d^2 (mu_i^T p_i) / du_i^2
    d^2 L / du_i du_j = -2 sum_k lam_ijk J_ik^T J_jk                      (pair i < j)

with J_ik = dp_ik/du_i, S the smoothness term's constant Hessian, and the weights mu_i
gathering the tracking residuals 2 lam_f W (p_ik - x_d,i) and the collision terms
+-2 lam_ijk (p_ik - p_jk - s_ij). One compiled call per UAV gives p_i and J_i, one more the
second-order term, and the dense algebra around them is compiled too
(``controllers.solvers.team_problem``, the same code the centralized MPC's own interior-point solver
uses). The values equal CasADi's to rounding (the tests compare them).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from controllers import kinematics
from controllers.parameters import MPCParameters, VehicleLimits
from controllers.solvers.team_problem import TeamProblem, TeamStep


class CentralizedHessian(ca.Callback):
    """``nlp_hess_l(x, p, lam_f, lam_g) -> triu(H)`` of the centralized problem, for IPOPT.

    The layout is ``CentralizedMPC``'s: x holds each UAV's N_c moves in turn; p is
    [vec(x0) (6, n), vec(goal) (3, n), vec(u_prev) (6, n), vec(shift) (3, n)]; g is the
    linear rate constraints (no curvature) and then ||p_ik - p_jk - s_ij||^2 for the pairs
    i < j in order and k = 1..N_D.

    With ``n_slack`` > 0 it is the Hessian of the elastic problem, whose decision vector ends
    with one slack per collision constraint: the slacks enter f and g linearly, so their rows
    and columns are zero (structurally absent from the output).

    Raises:
        controllers.solvers.native.CompilerError: no C compiler, or the build failed.
    """

    def __init__(
        self, n: int, params: MPCParameters, limits: VehicleLimits, n_rate: int, n_slack: int = 0
    ):
        ca.Callback.__init__(self)
        self.n, self.params = n, params
        self.nm = kinematics.NU * params.N_c
        self.nx = n * self.nm
        self._nw = self.nx + n_slack
        self._problem = TeamProblem(n, params, limits)
        self._step = None  # (p, the TeamInstance bound to it)
        self._n_rate = n_rate
        self._ng = n_rate + self._problem.n_collisions
        self._np = (2 * kinematics.NX + 6) * n  # x0, goal, u_prev, shift
        self._upper = ca.Sparsity.upper(self.nx)
        if n_slack:
            self._upper.enlarge(self._nw, self._nw, range(self.nx), range(self.nx))
        self._lower = np.tril_indices(self.nx)
        self.construct("nlp_hess_l", {})  # the name IPOPT's oracle asks for

    # -- the Callback interface ------------------------------------------------------------
    def get_n_in(self) -> int:
        return 4

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ("x", "p", "lam_f", "lam_g")[i]

    def get_name_out(self, i: int) -> str:
        return "hess_gamma_x_x"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense((self._nw, self._np, 1, self._ng)[i], 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self._upper

    def has_eval_buffer(self) -> bool:
        return True  # eval_buffer: CasADi's own buffers, no conversion to DM and back

    def eval_buffer(self, arg, res) -> int:
        if res[0] is None:
            return 0
        sizes = (self._nw, self._np, 1, self._ng)
        # CasADi passes None for an empty input (no constraints: one UAV, N_c = 1).
        x, p, lam_f, lam_g = (
            np.zeros(k) if a is None else np.frombuffer(a, dtype=float)
            for a, k in zip(arg[:4], sizes, strict=True)
        )
        # An exception here reaches IPOPT as a failed evaluation (CasADi catches it): the
        # solve fails and the MPC's fallbacks take over.
        hess = self.hessian(x[: self.nx], p, float(lam_f[0]), lam_g)
        # The upper triangle column by column is, H being symmetric, the lower one row by row.
        np.frombuffer(res[0], dtype=float)[:] = hess[self._lower]
        return 0

    # -- the matrix ------------------------------------------------------------------------
    def hessian(self, x: np.ndarray, p: np.ndarray, lam_f: float, lam_g: np.ndarray):
        """(nx, nx) Hessian of lam_f f + lam_g^T g at x, with the parameters p."""
        if self._step is None or not np.array_equal(self._step[0], p):
            # IPOPT calls this every iteration with the solve's same p: bound once per solve.
            self._step = (p.copy(), self._problem.at(TeamStep.from_parameters(p, self.n)))
        return self._step[1].hessian(x, lam_f, lam_g[self._n_rate :])
