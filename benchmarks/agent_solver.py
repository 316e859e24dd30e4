"""One agent's solve, by solver, and a team's batch by threads (prints figures).

The same random agent problems (safe preset unless --preset; --neighbours of them each, placed
as in tests/test_gauss_newton.py) are solved by IPOPT (the reference), the Python
Gauss-Newton and the compiled one; then batches of 100 and 500 such problems by the compiled
solver on one thread and on all cores. Medians of repeated runs, all in this one process.

    python benchmarks/agent_solver.py [--preset safe] [--neighbours 4] [--count 200]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.mpc import formulation  # noqa: E402
from controllers.mpc.agent_problem import AgentProblem  # noqa: E402
from controllers.solvers.gauss_newton_native import NativeGaussNewton, available_cores  # noqa: E402
from controllers.solvers.nlp import Solver  # noqa: E402
from mjdmpc import presets  # noqa: E402
from tests.test_gauss_newton import random_case  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="safe", choices=sorted(presets.PRESETS))
    ap.add_argument("--neighbours", type=int, default=4)
    ap.add_argument("--count", type=int, default=200)
    args = ap.parse_args()
    preset = presets.get(args.preset)
    p, lim = preset.mpc, preset.limits
    rng = np.random.default_rng(0)
    cases = [random_case(rng, p, args.neighbours) for _ in range(args.count)]
    x0, goal, u_prev = (np.array([c[i] for c in cases]) for i in range(3))
    lb, ub = formulation.move_bounds(u_prev, p, lim)
    others = [c[3] for c in cases]

    times = {}
    for name, solver in (("IPOPT", Solver.IPOPT), ("Python Gauss-Newton", Solver.GAUSS_NEWTON)):
        problem = AgentProblem(p, lim, args.neighbours, solver=solver)
        t = []
        for c in cases:
            t0 = time.perf_counter()
            problem.solve(c[0], c[1], c[2], c[3])
            t.append(time.perf_counter() - t0)
        times[name] = np.median(t)
    native = NativeGaussNewton(p, threads=1)
    native.solve(x0, goal, u_prev, lb, ub, u_prev, others)  # warm the library
    t = []
    for i in range(len(cases)):
        s = slice(i, i + 1)
        t0 = time.perf_counter()
        native.solve(x0[s], goal[s], u_prev[s], lb[s], ub[s], u_prev[s], [others[i]])
        t.append(time.perf_counter() - t0)
    times["compiled, one call per agent"] = np.median(t)
    sol = native.solve(x0, goal, u_prev, lb, ub, u_prev, others)
    times["compiled, inside the C (per agent)"] = np.median(sol.time_s)
    print(
        f"one agent's solve, {args.preset} preset, {args.neighbours} neighbours, median of "
        f"{args.count} random problems:"
    )
    base = times["IPOPT"]
    for name, value in times.items():
        print(f"  {name:36} {value * 1e3:8.3f} ms   ({base / value:6.0f}x IPOPT)")

    cores = available_cores()
    print(f"a team's batch (compiled), median of 20 calls; this machine has {cores} cores:")
    for n in (100, 500):
        idx = rng.integers(0, len(cases), n)
        args_n = (x0[idx], goal[idx], u_prev[idx], lb[idx], ub[idx], u_prev[idx])
        rows = [others[i] for i in idx]
        medians = {}
        for threads in sorted({1, cores}):
            solver = NativeGaussNewton(p, threads=threads)
            t = []
            for _ in range(20):
                t0 = time.perf_counter()
                solver.solve(*args_n, rows)
                t.append(time.perf_counter() - t0)
            medians[threads] = np.median(t)
            print(f"  {n} agents, {threads} thread(s): {medians[threads] * 1e3:7.2f} ms")
        if cores > 1:
            print(f"  {n} agents: {medians[1] / medians[cores]:.2f}x faster on {cores} cores")


if __name__ == "__main__":
    main()
