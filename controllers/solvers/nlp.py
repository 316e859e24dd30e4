"""A CasADi NLP solver built once and called every control step, with its outcome."""

from __future__ import annotations

import ctypes
import ctypes.util
import enum
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

IPOPT_OPTIONS = {
    "print_time": False,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.max_iter": 200,
    "ipopt.tol": 1e-8,
    "ipopt.mu_strategy": "adaptive",
}
"""Quiet IPOPT; the tolerance is tight enough for inputs to agree to ~1e-6 across runs. The
adaptive barrier update takes ~15 % fewer iterations on the centralized problem here."""


def release_freed_memory() -> None:
    """Hands the C heap's freed pages back to the system (glibc's ``malloc_trim``; nothing
    where the C library has none). An IPOPT solver given up frees its 20 to 50 MiB into the
    heap, where the next solvers' smaller blocks fragment it: a crowd that builds and gives up
    dozens of them otherwise keeps hundreds of MiB it no longer uses."""
    if _LIBC is not None:
        _LIBC.malloc_trim(0)


def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim.argtypes, libc.malloc_trim.restype = [ctypes.c_size_t], ctypes.c_int
    except (OSError, AttributeError):
        return None
    return libc


_LIBC = _libc()


class Solver(enum.Enum):
    """Which solver an agent problem uses.

    IPOPT: the reference (any N_c). GAUSS_NEWTON: the projected Gauss-Newton in Python
    (``controllers.solvers.gauss_newton``, N_c = 1 only). NATIVE: the same Gauss-Newton compiled
    to C, all the agents of a Jacobi iteration in one call
    (``controllers.solvers.gauss_newton_native``, N_c = 1, needs a C compiler). AUTO: NATIVE
    where it applies and a compiler works, else GAUSS_NEWTON where N_c = 1, else IPOPT.
    """

    AUTO = "auto"
    IPOPT = "ipopt"
    GAUSS_NEWTON = "gauss-newton"
    NATIVE = "native"


@dataclass(frozen=True)
class SolveOutcome:
    """One NLP solve.

    Attributes:
        x: (nx,) primal solution (the solver's last iterate when it failed).
        success: whether the solver reported convergence.
        status: the solver's return status text.
        iterations: solver iterations.
        time_s: wall time of the call [s].
        violation: the largest violation of the agents' half-plane separation constraints at
            x [m]; above zero only where they could not be met and their slack was used.
    """

    x: np.ndarray
    success: bool
    status: str
    iterations: int
    time_s: float
    violation: float = 0.0


class NlpSolver:
    """``ca.nlpsol`` around a problem {x, p, f, g}, built once, on its first solve.

    Most of these solvers stand behind a compiled one and are never called in a run, and
    building one takes 0.1-0.5 s (the centralized MPC holds four), so the build waits for the
    first :meth:`solve` (and its time is counted there); :meth:`build` builds at once.

    Args:
        name: solver name for messages.
        x, p, f, g: CasADi decision vector, parameter vector, objective and constraints.
        options: CasADi/IPOPT options (default: :data:`IPOPT_OPTIONS`).
    """

    def __init__(
        self,
        name: str,
        x: ca.SX,
        p: ca.SX,
        f: ca.SX,
        g: ca.SX | None = None,
        options: dict | None = None,
    ):
        nlp = {"x": x, "p": p, "f": f}
        if g is not None and g.numel() > 0:
            nlp["g"] = g
        self.name = name
        self.nx = x.numel()
        self.ng = 0 if g is None else g.numel()
        self._nlp, self._options = nlp, dict(IPOPT_OPTIONS, **(options or {}))
        self._solver: ca.Function | None = None

    @property
    def built(self) -> bool:
        """Whether the CasADi solver (20 to 50 MiB for an agent problem) is built."""
        return self._solver is not None

    def build(self) -> ca.Function:
        """The CasADi solver, built on the first call."""
        if self._solver is None:
            self._solver = ca.nlpsol(self.name, "ipopt", self._nlp, self._options)
        return self._solver

    def solve(
        self,
        x0: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        lbg: np.ndarray | None = None,
        ubg: np.ndarray | None = None,
    ) -> SolveOutcome:
        """Solves from the initial guess x0 (a warm start: pass the last solution)."""
        args = {"x0": x0, "p": p, "lbx": lbx, "ubx": ubx}
        if self.ng:
            args["lbg"], args["ubg"] = lbg, ubg
        t0 = time.perf_counter()
        solver = self.build()
        sol = solver(**args)
        elapsed = time.perf_counter() - t0
        stats = solver.stats()
        return SolveOutcome(
            x=np.asarray(sol["x"], dtype=float).ravel(),
            success=bool(stats["success"]),
            status=str(stats["return_status"]),
            iterations=int(stats.get("iter_count", 0)),
            time_s=elapsed,
        )
