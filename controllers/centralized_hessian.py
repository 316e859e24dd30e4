"""The Hessian of the centralized problem's Lagrangian, from compiled per-agent derivatives.

IPOPT needs, every iteration, H = lam_f d^2 f + sum lam_g,i d^2 g_i for the problem of
``controllers.centralized``. CasADi's automatic Hessian of that Lagrangian is one SX function
that differentiates through every pair (840 000 instructions for five UAVs with the safe
preset: 1.7 ms a call, more than half of the whole solve). The problem's structure gives the
same matrix far cheaper: every term is built from one UAV's predicted positions p_i(u_i), so

    d^2 L / du_i^2   = sum_k J_ik^T (2 lam_f W + 2 sum_j lam_ijk I) J_ik + lam_f S
                       + d^2 (mu_i^T p_i) / du_i^2
    d^2 L / du_i du_j = -2 sum_k lam_ijk J_ik^T J_jk                      (pair i < j)

with J_ik = dp_ik/du_i, S the smoothness term's constant Hessian, and the weights mu_i
gathering the tracking residuals 2 lam_f W (p_ik - x_d,i) and the collision terms
+-2 lam_ijk (p_ik - p_jk - s_ij). One compiled call per UAV gives p_i and J_i, one more the
second-order term (``team_derivatives.c``, after CasADi's C of ``formulation.predict``); the
rest is dense algebra. The values equal CasADi's to rounding (the tests compare them).
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import casadi as ca
import numpy as np

from controllers import formulation, kinematics, native
from controllers.parameters import MPCParameters

_SOURCE = Path(__file__).with_name("team_derivatives.c")


@functools.lru_cache(maxsize=8)
def _library(T_c: float, horizon: int, N_c: int) -> ctypes.CDLL:
    """Per-agent positions, Jacobian and weighted second derivative for a prediction of
    ``horizon`` RK4 steps of T_c under N_c moves, compiled once (cached on disk)."""
    nm = kinematics.NU * N_c
    params = MPCParameters(T_c=T_c, N_p=horizon, N_c=N_c, N_D=horizon)
    x0 = ca.SX.sym("x0", kinematics.NX)
    u = ca.SX.sym("u", nm)
    mu = ca.SX.sym("mu", 3 * horizon)
    moves = [u[6 * j : 6 * j + 6] for j in range(N_c)]
    pos = ca.vertcat(*[s[0:3] for s in formulation.predict(x0, moves, params)])
    functions = [
        ca.Function("tp_sens", [x0, u], [pos, ca.densify(ca.jacobian(pos, u))]),
        ca.Function("tp_hmu", [x0, u, mu], [ca.densify(ca.hessian(ca.dot(mu, pos), u)[0])]),
    ]
    name = f"mjdmpc_team_h{horizon}_c{N_c}"
    lib = native.load_generated(name, functions, _SOURCE.read_text(), generator="mjd_team")
    dp, i = ctypes.POINTER(ctypes.c_double), ctypes.c_int
    lib.mjd_team_sens.argtypes = [i, i, i, dp, dp, dp, dp]
    lib.mjd_team_hmu.argtypes = [i, i, i, dp, dp, dp, dp]
    lib.mjd_team_sens.restype = lib.mjd_team_hmu.restype = ctypes.c_int
    return lib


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
        controllers.native.CompilerError: no C compiler, or the build failed.
    """

    def __init__(self, n: int, params: MPCParameters, n_rate: int, n_slack: int = 0):
        ca.Callback.__init__(self)
        self.n, self.params = n, params
        self.nm = kinematics.NU * params.N_c
        self.nx = n * self.nm
        self._nw = self.nx + n_slack
        self._lib = _library(params.T_c, params.horizon, params.N_c)
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        self._pi = np.array([i for i, _ in pairs], dtype=int)
        self._pj = np.array([j for _, j in pairs], dtype=int)
        self._n_rate = n_rate
        self._ng = n_rate + len(pairs) * params.N_D
        diff = np.eye(self.nm) - np.eye(self.nm, k=-kinematics.NU)  # u_j - u_j-1 (u_-1 given)
        self._smooth = 2 * params.w_u * diff.T @ diff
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
        n, nm, pr = self.n, self.nm, self.params
        ptr = native.pointer
        h, n_pairs = pr.horizon, len(self._pi)
        nx_, nu = kinematics.NX, kinematics.NU
        x0 = np.ascontiguousarray(p[: nx_ * n].reshape(n, nx_))
        goal = p[nx_ * n : (nx_ + 3) * n].reshape(n, 3)
        shift = p[(nx_ + 3 + nu) * n :].reshape(n, 3)
        u = np.ascontiguousarray(x.reshape(n, nm))
        pos, jac = np.empty((n, 3 * h)), np.empty((n, nm, 3 * h))
        if self._lib.mjd_team_sens(n, nm, 3 * h, ptr(x0), ptr(u), ptr(pos), ptr(jac)):
            raise MemoryError(f"the team derivatives ran out of memory for {n} UAVs")
        pos = pos.reshape(n, h, 3)
        jac = jac.transpose(0, 2, 1).reshape(n, h, 3, nm)  # column-major per UAV -> (n, H, 3, nm)
        w = pr.tracking_weights
        lam = lam_g[self._n_rate :].reshape(n_pairs, pr.N_D)
        d = pos[self._pi, : pr.N_D] - pos[self._pj, : pr.N_D]
        d -= 0.5 * (shift[self._pi] - shift[self._pj])[:, None]  # (P, N_D, 3)
        mu = np.zeros((n, h, 3))
        mu[:, : pr.N_p] = 2 * lam_f * w * (pos[:, : pr.N_p] - goal[:, None])
        np.add.at(mu[:, : pr.N_D], self._pi, 2 * lam[:, :, None] * d)
        np.subtract.at(mu[:, : pr.N_D], self._pj, 2 * lam[:, :, None] * d)
        second = np.empty((n, nm, nm))
        mu = np.ascontiguousarray(mu.reshape(n, -1))
        if self._lib.mjd_team_hmu(n, nm, 3 * h, ptr(x0), ptr(u), ptr(mu), ptr(second)):
            raise MemoryError(f"the team derivatives ran out of memory for {n} UAVs")
        jt = jac[:, : pr.N_p]
        diag = 2 * lam_f * np.einsum("nkcm,c,nkcl->nml", jt, w, jt) + lam_f * self._smooth
        diag += second
        ji, jj = jac[self._pi, : pr.N_D], jac[self._pj, : pr.N_D]  # (P, N_D, 3, nm)
        np.add.at(diag, self._pi, 2 * np.einsum("pk,pkcm,pkcl->pml", lam, ji, ji))
        np.add.at(diag, self._pj, 2 * np.einsum("pk,pkcm,pkcl->pml", lam, jj, jj))
        hess = np.zeros((n, nm, n, nm))
        agents = np.arange(n)
        hess[agents, :, agents] = diag
        cross = -2 * np.einsum("pk,pkcm,pkcl->pml", lam, ji, jj)  # block (i, j) of each pair
        hess[self._pi, :, self._pj] = cross
        hess[self._pj, :, self._pi] = cross.transpose(0, 2, 1)
        return hess.reshape(self.nx, self.nx)
