"""One agent's solve, by solver, and a team's batch by threads (prints figures).

The same random agent problems (safe preset unless --preset; --neighbours of them each, placed
as in tests/test_gauss_newton.py; with the safe preset each neighbour's row carries the
half-planes between the agent's held-input prediction and the neighbour's) are solved by IPOPT
(the reference), the Python Gauss-Newton and the compiled one; then batches of such problems
by the compiled solver on one thread and on all cores, from 2 to 500 agents, 1 and 16
neighbours each, the two thread counts interleaved (medians of repeated calls, all in this one
process, under the OpenMP wait policy the solvers set): where the cores pay is where
``gauss_newton_native.PARALLEL_MIN_WORK`` belongs.

    python benchmarks/agent_solver.py [--preset safe] [--neighbours 4] [--count 200]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.mpc import formulation, safe_parameters  # noqa: E402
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
    cases = [_with_planes(random_case(rng, p, args.neighbours), p) for _ in range(args.count)]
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
    print(f"a team's batch (compiled), median of repeated calls; this machine has {cores} cores:")
    for k in (1, 16):
        team = [_with_planes(random_case(rng, p, k), p) for _ in range(500)]
        for n in (2, 4, 8, 16, 32, 64, 100, 500):
            part = team[:n]
            x, g, u = (np.array([c[i] for c in part]) for i in range(3))
            lo, hi = formulation.move_bounds(u, p, lim)
            rows = [c[3] for c in part]
            solvers = {
                t: NativeGaussNewton(p, threads=t, adaptive_threads=False)
                for t in sorted({1, cores})
            }
            t = {threads: [] for threads in solvers}
            for _ in range(max(5, 2000 // n)):
                for threads, solver in solvers.items():
                    t0 = time.perf_counter()
                    solver.solve(x, g, u, lo, hi, u, rows)
                    t[threads].append(time.perf_counter() - t0)
            med = {threads: np.median(v) for threads, v in t.items()}
            work = NativeGaussNewton.work(n, sum(len(r) for r in rows))
            line = f"  {n:4} agents, {k:2} neighbours (work {work:5.0f}): 1 thread "
            line += f"{med[1] * 1e3:7.3f} ms"
            if cores > 1:
                line += f", {cores} threads {med[cores] * 1e3:7.3f} ms"
                line += f" ({med[1] / med[cores]:.2f}x)"
            print(line)


def _with_planes(case, p):
    """A random case with its neighbours' rows as the solvers take them: the positions, and with
    half-plane separation the planes between the agent's held-input prediction and each."""
    x0, goal, u_prev, others = case
    if others is None or not safe_parameters.half_planes(p):
        return case
    own = formulation.predict_positions(x0[None], u_prev[None, None], p)[0]
    planes = formulation.separation_planes(own, others, p)
    return x0, goal, u_prev, np.concatenate([others[:, : p.N_D], planes], axis=-1)


if __name__ == "__main__":
    main()
